"""A rogue on the bus: real zenoh sessions, real credentials and certificates, on loopback.

The coordinator's side (:class:`~gcs_bearing.bus.controllers.BusControllers`, distributed)
listens; an authorised agent of follower 3 connects and answers each tick's bearings.
Rogues join the same endpoint and publish ``cmd/3``, ``bearings/3`` and ``vehicles/3``:
one with a wrong password (or a certificate of another CA), one with no credential at all,
one with a valid identity listed for follower 4 only, one valid identity listed for nothing.
What reaches the coordinator is seen by subscribers on the coordinator's own session,
what reaches the agent by the agent's own subscriber: nothing of the rogues' arrives. A
control case runs the same exchange with the access rules off, and the forged commands,
bearings and states reach the coordinator.

zenoh refuses the first two at the handshake and drops the others' publications on arrival
(its access control); it counts neither where a program can read it (its refusals are
trace-level log lines only). What is counted and reported here: the refused sessions (each
raises :class:`BusError` naming why), and the coordinator's audit of who got in, which
names the unlisted identity and is logged when the coordinator closes.
"""

from __future__ import annotations

import logging
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import yaml
from support.bus import CASE3, free_tcp_port

from gcs_bearing.bus import security
from gcs_bearing.bus.controllers import BusControllers
from gcs_bearing.bus.payloads import Bearings, CommandSample, StatusSample
from gcs_bearing.bus.session import BusError, Keys, open_session
from gcs_bearing.control.follower import BearingRows
from gcs_bearing.mission import Bus, Mission, ZenohConfig, parse_mission

FOLLOWERS = [3, 4, 5, 6]
AGENT_U = (0.25, -0.5)
ROGUE_U = (99.0, 99.0)
IDENTITIES = ("coord", "agent3", "agent4", "reader")
PASSWORDS = {name: f"pw-{name}-{k}x7" for k, name in enumerate(IDENTITIES)}


class World:
    """Credential files for every identity, and a mission as seen by each."""

    def __init__(self, tmp_path: Path, mode: str) -> None:
        self.dir, self.mode = tmp_path, mode
        self.port = free_tcp_port()
        host = "localhost" if mode == "tls" else "127.0.0.1"
        self.endpoint = f"{'tls' if mode == 'tls' else 'tcp'}/{host}:{self.port}"
        self.prefix = f"test/sec{mode}{self.port}"
        if mode == "usrpwd":
            for name in IDENTITIES:
                (tmp_path / f"{name}.cred").write_text(f"{name}:{PASSWORDS[name]}\n")
            (tmp_path / "wrong.cred").write_text("agent3:not-the-password\n")
            (tmp_path / "users").write_text(
                "".join(f"{name}:{PASSWORDS[name]}\n" for name in IDENTITIES)
            )
        else:
            make_pki(tmp_path / "pki", "ca", IDENTITIES)
            make_pki(tmp_path / "other", "ca", ("coord",))  # same name, another CA

    def security(self, who: str) -> dict:
        sec: dict = {
            "mode": self.mode,
            "coordinator": "coord",
            "agents": {"agent3": "3", "agent4": "4"},
        }
        if self.mode == "usrpwd":
            sec["credentials_file"] = str(self.dir / f"{who}.cred")
            sec["dictionary_file"] = str(self.dir / "users")
        else:
            pki = self.dir / ("other" if who == "impostor" else "pki")
            name = "coord" if who == "impostor" else who
            sec["root_ca"] = str(pki / "ca.pem")
            sec["certificate"] = str(pki / f"{name}.pem")
            sec["private_key"] = str(pki / f"{name}.key")
        return sec

    def mission(self, who: str, *, listens: bool = False) -> Mission:
        data = yaml.safe_load(CASE3.read_text())
        data["bus"] = {
            "prefix": self.prefix,
            "zenoh": {
                "listen": [self.endpoint] if listens else [],
                "connect": [] if listens else [self.endpoint],
                "connect_timeout": 3.0,
                "security": self.security(who),
            },
        }
        return parse_mission(data, f"{who}.yaml")


def make_pki(where: Path, ca: str, names: tuple[str, ...]) -> None:
    """A CA and a certificate per name (CN = the name, valid for localhost), by openssl."""
    openssl = shutil.which("openssl")
    if openssl is None:
        pytest.fail("openssl is needed to make the test certificates")
    where.mkdir(parents=True)

    def run(*argv: str) -> None:
        subprocess.run([openssl, *argv], cwd=where, check=True, capture_output=True, timeout=60)

    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    run("req", "-x509", *ec, "-keyout", f"{ca}.key", "-out", f"{ca}.pem", "-days", "2",
        "-subj", f"/CN={ca}-{where.name}")  # fmt: skip
    for name in names:
        (where / f"{name}.ext").write_text(
            "subjectAltName=DNS:localhost,IP:127.0.0.1\nextendedKeyUsage=serverAuth,clientAuth\n"
        )
        run("req", *ec, "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj", f"/CN={name}")
        run("x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.pem", "-CAkey", f"{ca}.key",
            "-CAcreateserial", "-out", f"{name}.pem", "-days", "2",
            "-extfile", f"{name}.ext")  # fmt: skip


def rows_at(bus: BusControllers, t: float) -> BearingRows:
    n = sum(len(nb) for nb in bus.layout.neighbours)
    beta = np.tile([1.0, 0.0], (n, 1))
    return BearingRows(beta, np.full(n, t), t, t)


def real(bearings: list) -> list:
    """The coordinator's bearings among those seen (a rogue sees its own forged ones, at
    half ticks, as every zenoh session sees what it puts itself)."""
    return [b for _, b in bearings if b.t == int(b.t)]


def recorder(into: list, decode: Callable[[bytes], object]) -> Callable[[object], None]:
    def on_sample(sample) -> None:
        into.append((str(sample.key_expr), decode(sample.payload.to_bytes())))

    return on_sample


@pytest.mark.parametrize(
    ("mode", "guarded"),
    [("usrpwd", True), ("tls", True), ("usrpwd", False)],
    ids=["usrpwd", "tls", "control-without-access-rules"],
)
def test_nothing_a_rogue_peer_publishes_reaches_the_coordinator_or_an_agent(
    tmp_path, caplog, monkeypatch, mode, guarded
):
    """The control case runs the same exchange with zenoh's access rules off, and the
    forged commands and bearings arrive: what keeps them out is the access control."""
    if not guarded:
        monkeypatch.setattr(security, "access_control", lambda *a, **k: {"enabled": False})
    world = World(tmp_path, mode)
    keys = Keys(world.prefix)
    coordinator = BusControllers(world.mission("coord", listens=True), distributed=True)
    at_coordinator: list = []
    vehicles_at_coordinator: list = []
    bearings_at_coordinator: list = []
    watch = [
        coordinator.session.declare_subscriber(
            keys.all_cmds(), recorder(at_coordinator, CommandSample.decode)
        ),
        coordinator.session.declare_subscriber(
            f"{world.prefix}/vehicles/**", recorder(vehicles_at_coordinator, bytes)
        ),
        coordinator.session.declare_subscriber(
            keys.all_bearings(), recorder(bearings_at_coordinator, Bearings.decode)
        ),
    ]
    sessions = []
    try:
        # -- refused at the door: each a BusError that says why, none a session
        refused: list[str] = []
        doors = {}
        if mode == "usrpwd":
            wrong = world.mission("agent3")
            sec = wrong.bus.zenoh.security.model_copy(
                update={"credentials_file": str(tmp_path / "wrong.cred")}
            )
            doors["wrong password"] = wrong.bus.model_copy(
                update={"zenoh": wrong.bus.zenoh.model_copy(update={"security": sec})}
            )
        else:
            doors["certificate of another CA"] = world.mission("impostor").bus
        for bus in doors.values():
            with pytest.raises(BusError, match=f"cannot reach a zenoh peer at {world.endpoint}"):
                sessions.append(open_session(bus))
            refused.append("refused")

        # -- the authorised agent of follower 3: answers each tick's bearings
        agent = open_session(
            world.mission("agent3").bus, role="agent", followers=FOLLOWERS, agent_ids=[3]
        )
        sessions.append(agent)
        at_agent: list = []
        answered: set[float] = set()

        def on_bearings(sample) -> None:
            b = Bearings.decode(sample.payload.to_bytes())
            at_agent.append((str(sample.key_expr), b))
            agent.put(keys.cmd(3), CommandSample(3, AGENT_U, b.t, time.time()).encode())
            answered.add(b.t)

        watch.append(agent.declare_subscriber(keys.bearings(3), on_bearings))
        agent.put(keys.status(3), StatusSample(3, "ready", 0.0, time.time(), 0).encode())

        # -- rogues: a valid identity of another follower, one listed for nothing, and a
        # peer with no credential (zenoh opens it, and keeps trying to connect in vain)
        rogues = {name: open_session(world.mission(name).bus) for name in ("agent4", "reader")}
        rogues["anonymous"] = open_session(
            Bus(prefix=world.prefix, zenoh=ZenohConfig(listen=[], connect=[world.endpoint]))
        )
        sessions.extend(rogues.values())
        seen_by_rogue: dict[str, list] = {name: [] for name in rogues}
        for name, rogue in rogues.items():
            watch.append(
                rogue.declare_subscriber(
                    keys.bearings(3), recorder(seen_by_rogue[name], Bearings.decode)
                )
            )
        k3 = coordinator.layout.followers.index(3)
        held: list[tuple[float, ...]] = []
        rogue_puts = 0
        tick = 0.0
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and not (
            len(answered) >= 20
            and all(len(real(seen_by_rogue[n])) >= 5 for n in ("agent4", "reader"))
        ):
            tick += 1.0
            coordinator.publish(rows_at(coordinator, tick))
            for rogue in rogues.values():
                forged = Bearings(
                    3, (1, 2), np.array([[0.0, 1.0], [0.0, -1.0]]), tick + 0.5, time.time()
                )
                rogue.put(keys.cmd(3), CommandSample(3, ROGUE_U, tick, time.time()).encode())
                rogue.put(keys.bearings(3), forged.encode())
                rogue.put(f"{world.prefix}/vehicles/3", b"forged state")
                rogue_puts += 3
            time.sleep(0.02)
            held.append(tuple(coordinator.commands().u[k3]))
        time.sleep(0.5)  # anything still in flight lands
        held.append(tuple(coordinator.commands().u[k3]))
        audit = coordinator.audit()
        anonymous_peers = rogues["anonymous"].info.peers_zid()
    finally:
        for entity in watch:
            entity.undeclare()
        for s in sessions:
            s.close()
        with caplog.at_level(logging.WARNING, logger="gcs_bearing.bus.controllers"):
            coordinator.close()

    # The run happened: the agent answered, and the rogues were in (they read the bearings).
    assert len(answered) >= 20, f"the agent answered {len(answered)} ticks"
    assert len(real(seen_by_rogue["agent4"])) >= 5 and len(real(seen_by_rogue["reader"])) >= 5
    assert rogue_puts >= 3 * 3 * 20
    # The agent listens nowhere and peers do not route between peers: even unguarded, the
    # rogues' bearings could only ever reach the coordinator.
    assert at_agent and all(b.t == int(b.t) for _, b in at_agent)  # no forged tick + 0.5
    if not guarded:
        assert any(cmd.u == ROGUE_U for _, cmd in at_coordinator)
        assert len(real(bearings_at_coordinator)) < len(bearings_at_coordinator)
        assert vehicles_at_coordinator
        return
    # Nothing of theirs arrived: every command at the coordinator is the agent's, every
    # bearing at the agent the coordinator's, no forged vehicle state anywhere.
    assert at_coordinator and all(cmd.u == AGENT_U for _, cmd in at_coordinator)
    assert bearings_at_coordinator and all(b.t == int(b.t) for _, b in bearings_at_coordinator)
    assert vehicles_at_coordinator == []
    assert held[-1] == AGENT_U and all(u == AGENT_U for u in held if any(u))
    assert coordinator.bad_payloads == 0  # nothing even came for its own checks to refuse
    # Counted and reported: the sessions refused at the door, and who got in.
    assert len(refused) == len(doors) == 1
    assert anonymous_peers == [] and real(seen_by_rogue["anonymous"]) == []
    assert audit is not None
    if mode == "tls":  # each link named by its certificate
        assert (audit.coordinator, audit.unnamed) == (0, 0)
        assert audit.agents == {"agent3": 1, "agent4": 1}
        assert audit.unlisted == {"reader": 1}
        assert "1 of unlisted 'reader' (may put nothing)" in caplog.text
    else:  # zenoh checks the users, and names none of them to the program
        assert (audit.coordinator, audit.agents, audit.unlisted) == (0, {}, {})
        assert audit.unnamed == 3  # agent3, agent4, reader; never the one refused
    for password in PASSWORDS.values():
        assert password not in caplog.text


@pytest.mark.parametrize("command", [["run", "--until", "1"], ["agent", "--id", "3"]])
def test_a_missing_credential_stops_run_and_agent_before_anything_moves(tmp_path, command):
    data = yaml.safe_load((CASE3.parent / "case3-mavlink.yaml").read_text())
    missing = tmp_path / "nobody.cred"
    (tmp_path / "users").write_text("coord:pw-coord\n")
    data["bus"] = {
        "prefix": "test/nocred",
        "zenoh": {
            "listen": ["tcp/192.0.2.10:7447"],
            "security": {
                "mode": "usrpwd",
                "coordinator": "coord",
                "agents": {"agent3": "3"},
                "credentials_file": str(missing),
                "dictionary_file": str(tmp_path / "users"),
            },
        },
    }
    path = tmp_path / "m.yaml"
    path.write_text(yaml.safe_dump(data))
    verb, *rest = command
    proc = subprocess.run(
        [sys.executable, "-m", "gcs_bearing.cli", verb, str(path), *rest],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 2, proc.stderr
    assert f"bus.zenoh.security.credentials_file: no file {missing}" in proc.stderr
    assert "armed" not in proc.stderr  # no vehicle was ever spoken to
