"""The bearing bus end to end: vehicle-sim, the coordinator and agents as separate processes.

Every process here is a real one (``vehicle-sim``, ``gcs-bearing run``,
``gcs-bearing agent``), every byte real UDP / zenoh TCP on 127.0.0.1 (or on
a veth link into a network namespace the test makes), every port picked free
by the test, every child killed by its pid.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from gcs_bearing.bus.payloads import Bearings
from gcs_bearing.bus.session import BusError, Keys, open_session
from gcs_bearing.mission import Bus, ZenohConfig
from vehicle_sim.testing import SimProcess, write_mission

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
#: Clock scale of sped-up runs. Runs with one agent process per follower fly in real
#: time: six flight processes share the two cores, and the sampled loop of (51) needs
#: each command back within half a control period.
SPEED = 2.0
REAL_TIME = 1.0


def mission_tolerance(mission: Path) -> float:
    """The mission's ``control.tolerance``."""
    return float(yaml.safe_load(mission.read_text())["control"]["tolerance"])


def longest_hold(log: Path, tolerance: float = 0.15, *, after_resume: bool = False) -> float:
    """The longest stretch of a run record (s) over which ||xi|| stayed below ``tolerance``;
    with ``after_resume``, only after the fleet last resumed from a hold.

    A fleet that formed holds its formation for seconds on end, whatever one scheduler stall
    of a loaded host does to the last second of the run (the summary's converged_at would be
    voided by it)."""
    rec = np.load(log / "run.npz")
    t, xi = rec["t"], rec["xi_norm"]
    if after_resume and rec["paused"].any():
        keep = t > t[rec["paused"]].max()
        t, xi = t[keep], xi[keep]
    best, start = 0.0, None
    for when, below in zip(t, xi < tolerance, strict=True):
        if not below:
            start = None
            continue
        start = when if start is None else start
        best = max(best, float(when - start))
    return best


#: How long a fleet that formed holds its formation below the tolerance in these runs, s.
HOLDS = 5.0


GCS = [sys.executable, "-m", "gcs_bearing.cli"]


def free_tcp_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


#: case3-mavlink flown by agents on the bus. An agent's command that misses its tick is
#: flown one period later, and case3-mavlink's loop, tuned for bearings 7 ms old, does not
#: hold a period's delay (`gcs-bearing check --latency 0.02` predicts the limit cycle, the
#: chatter guard's cut and the 0.17 m a distributed run was seen to hold). Predicting the
#: followers across one period (control.latency) with a wider layer, `check` predicts
#: ||xi|| held at 0.062 m for bearings 7 ms old and 0.064 m for 40 ms.
BUS_TUNING: dict[str, dict] = {"protocol": {"epsilon": 0.375}, "control": {"latency": 0.02}}


def case3_mission(
    tmp_path: Path,
    name: str,
    *,
    listen: list[str],
    connect: list[str] | None = None,
    prefix: str | None = None,
    control: dict | None = None,
    security: dict | None = None,
) -> Path:
    data = yaml.safe_load((CONFIGS / "case3-mavlink.yaml").read_text())
    data["protocol"].update(BUS_TUNING["protocol"])
    data["control"].update(BUS_TUNING["control"])
    data["bus"] = {
        "prefix": prefix or f"test/{name}{os.getpid()}",
        "zenoh": {"mode": "peer", "listen": listen, "connect": connect or []},
    }
    if security is not None:
        data["bus"]["zenoh"]["security"] = security
    data["control"].update(control or {})
    return write_mission(tmp_path / f"{name}.yaml", data)


class Children:
    """Child processes of one test, each stopped by its pid at the end."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []

    def start(self, argv: list[str], **kw) -> subprocess.Popen:
        proc = subprocess.Popen(
            argv,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            **kw,
        )
        self.procs.append(proc)
        return proc

    def stop_all(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in self.procs:
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)


@pytest.fixture
def children():
    c = Children()
    try:
        yield c
    finally:
        c.stop_all()


def agents(
    children: Children,
    mission: Path,
    ids,
    prefix_argv: list[str] | None = None,
    speed: float = REAL_TIME,
    extra: list[str] | None = None,
    env: dict[str, str] | None = None,
) -> dict[int, subprocess.Popen]:
    """``gcs-bearing agent`` processes started with the coordinator's own mission file."""
    return {
        i: children.start(
            [
                *(prefix_argv or []),
                *GCS,
                "agent",
                str(mission),
                "--id",
                str(i),
                "--speed",
                str(speed),
                *(extra or []),
            ],
            env=env,
        )
        for i in ids
    }


def coordinator(
    children: Children,
    mission: Path,
    until: float,
    *extra: str,
    speed: float = SPEED,
    env: dict[str, str] | None = None,
) -> subprocess.Popen:
    return children.start(
        [
            *GCS,
            "run",
            str(mission),
            "--until",
            str(until),
            "--speed",
            str(speed),
            "--json",
            "--quiet",
            *extra,
        ],
        env=env,
    )


class StderrFollower:
    """Reads a child's stderr to the end on a thread, so a test can wait for one line of it
    while the child runs; :func:`finish` then takes what it read."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.lines: list[str] = []
        self._seen = threading.Condition()
        self._thread = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self._thread.start()

    def _read(self, proc: subprocess.Popen) -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            with self._seen:
                self.lines.append(line)
                self._seen.notify_all()

    def wait_for(self, text: str, timeout: float) -> None:
        with self._seen:
            found = self._seen.wait_for(
                lambda: any(text in line for line in self.lines), timeout=timeout
            )
        assert found, f"no {text!r} within {timeout} s; the child said:\n" + "".join(self.lines)

    def text(self, timeout: float) -> str:
        self._thread.join(timeout)
        with self._seen:
            return "".join(self.lines)


_FOLLOWED: dict[int, StderrFollower] = {}


def follow_stderr(proc: subprocess.Popen) -> StderrFollower:
    """Follow ``proc``'s stderr from now on (``finish(proc)`` returns all of it)."""
    follower = _FOLLOWED[proc.pid] = StderrFollower(proc)
    return follower


def finish(proc: subprocess.Popen, timeout: float) -> tuple[int, dict | None, str]:
    follower = _FOLLOWED.pop(proc.pid, None)
    if follower is None:
        out, err = proc.communicate(timeout=timeout)
    else:
        proc.wait(timeout)
        assert proc.stdout is not None
        out, err = proc.stdout.read(), follower.text(10.0)
    lines = [line for line in out.splitlines() if line.startswith("{")]
    return proc.returncode, (json.loads(lines[-1]) if lines else None), err


def test_embedded_run_publishes_every_bearing_on_the_bus(tmp_path, children):
    port = free_tcp_port()
    mission = case3_mission(tmp_path, "observed", listen=[f"tcp/127.0.0.1:{port}"])
    prefix = yaml.safe_load(mission.read_text())["bus"]["prefix"]
    seen: dict[str, Bearings] = {}
    lock = threading.Lock()

    def on_sample(sample) -> None:
        with lock:
            seen[str(sample.key_expr)] = Bearings.decode(sample.payload.to_bytes())

    with SimProcess(mission, "--speed", str(SPEED)):
        run = coordinator(children, mission, 6.0)
        watcher = None
        deadline = time.monotonic() + 30
        while watcher is None and time.monotonic() < deadline:
            try:  # the coordinator's listener appears once it has started
                watcher = open_session(
                    Bus(prefix=prefix, zenoh=ZenohConfig(connect=[f"tcp/127.0.0.1:{port}"]))
                )
            except BusError:
                time.sleep(0.2)
        assert watcher is not None
        sub = watcher.declare_subscriber(Keys(prefix).all_bearings(), on_sample)
        code, _, err = finish(run, 60)
        sub.undeclare()
        watcher.close()
    assert code == 0, err
    neighbours = {3: (1, 2), 4: (1, 2, 5), 5: (1, 2, 4, 6), 6: (1, 2, 5)}
    assert set(seen) == {f"{prefix}/bearings/{i}" for i in neighbours}
    for i, js in neighbours.items():
        b = seen[f"{prefix}/bearings/{i}"]
        assert b.i == i and b.neighbours == js
        np.testing.assert_allclose(np.linalg.norm(b.beta, axis=1), 1.0, atol=1e-9)


@pytest.mark.parametrize(
    "hosts", [(3, 4, 5, 6), ("3-6",)], ids=["a-process-per-follower", "one-agents-host"]
)
def test_distributed_run_with_agent_processes_forms(tmp_path, children, hosts):
    port = free_tcp_port()
    mission = case3_mission(tmp_path, "distributed", listen=[f"tcp/127.0.0.1:{port}"])
    with SimProcess(mission):
        # 30 s: under a loaded CI machine (the other worker's suite beside it) 20 s was once short.
        run = coordinator(
            children,
            mission,
            30.0,
            "--distributed",
            "--log",
            str(tmp_path / "log"),
            speed=REAL_TIME,
        )
        procs = agents(children, mission, hosts)
        code, summary, err = finish(run, 90)
    assert code == 0, err
    assert summary is not None, err
    # Formed: ||xi|| came under the tolerance and held there for seconds on end.
    assert longest_hold(tmp_path / "log", mission_tolerance(mission)) >= HOLDS, summary
    # The coordinator waits (<= half a period) for the agents: what it flies is this tick's answer.
    age = np.load(tmp_path / "log" / "run.npz")["command_age"]
    assert np.median(age[np.isfinite(age)]) < 1.0 / 50
    assert all(p.poll() is None for p in procs.values()), "agents keep running after the run"


def test_distributed_run_without_its_agents_names_them_before_anything_moves(tmp_path, children):
    mission = case3_mission(tmp_path, "noagents", listen=[f"tcp/127.0.0.1:{free_tcp_port()}"])
    with SimProcess(mission, "--speed", str(SPEED)) as sim:
        run = coordinator(children, mission, 5.0, "--distributed", speed=SPEED)
        code, _, err = finish(run, 60)
        assert sim.proc.poll() is None
    assert code == 3
    assert "follower(s) 3, 4, 5, 6" in err and "nothing was armed or moved" in err


@pytest.mark.parametrize("restart", [False, True], ids=["stays-dead", "restarted-within-grace"])
def test_an_agent_killed_mid_run(tmp_path, children, restart):
    port = free_tcp_port()
    mission = case3_mission(
        tmp_path, "killed", listen=[f"tcp/127.0.0.1:{port}"], control={"grace": 6.0}
    )
    with SimProcess(mission):
        run = coordinator(
            children,
            mission,
            25.0,
            "--distributed",
            "--log",
            str(tmp_path / "log"),
            speed=REAL_TIME,
        )
        said = follow_stderr(run)
        procs = agents(children, mission, (3, 4, 5, 6))
        said.wait_for("forming", 60.0)  # discovery, climb, offboard
        time.sleep(3.0)  # some forming
        assert run.poll() is None
        procs[5].kill()
        procs[5].wait(5)
        if restart:
            time.sleep(2.0)
            agents(children, mission, (5,))
        code, summary, err = finish(run, 90)
    if restart:
        assert code == 0, err
        assert "fleet holds" in err and "resumed" in err
        assert longest_hold(tmp_path / "log", after_resume=True) >= HOLDS, summary
    else:
        assert code == 3, err
        assert "agent 5" in err and "controller command stale" in err and "grace" in err


def test_two_missions_with_different_prefixes_fly_independently_on_one_bus(tmp_path, children):
    port = free_tcp_port()
    a = case3_mission(
        tmp_path, "alpha", listen=[f"tcp/127.0.0.1:{port}"], prefix=f"test/alpha{os.getpid()}"
    )
    b = case3_mission(
        tmp_path,
        "beta",
        listen=[],
        connect=[f"tcp/127.0.0.1:{port}"],
        prefix=f"test/beta{os.getpid()}",
    )
    # Four flight processes share two cores here: real time, not sped up.
    with SimProcess(a), SimProcess(b):
        run_a = coordinator(children, a, 12.0, "--log", str(tmp_path / "log-a"), speed=REAL_TIME)
        time.sleep(1.0)
        run_b = coordinator(children, b, 12.0, "--log", str(tmp_path / "log-b"), speed=REAL_TIME)
        code_a, sum_a, err_a = finish(run_a, 90)
        code_b, sum_b, err_b = finish(run_b, 90)
    assert code_a == 0 and code_b == 0, (err_a, err_b)
    assert longest_hold(tmp_path / "log-a") >= HOLDS, sum_a
    assert longest_hold(tmp_path / "log-b") >= HOLDS, sum_b


def test_an_agent_in_its_own_network_namespace_reaches_the_coordinator_over_tcp(tmp_path, children):
    """Two hosts, one mission file: the endpoint leaves loopback, so the bus is secured
    (usrpwd, each process's own identity in its environment) and nobody logs a password,
    not even with zenoh's debug log asked for."""
    from support.netns import NetnsUnavailable, test_host

    passwords = {"coord": "c-0r5wq", "agents-here": "h-8zk1t", "agent-there": "t-3mv9x"}
    (tmp_path / "users").write_text("".join(f"{u}:{pw}\n" for u, pw in passwords.items()))
    security = {
        "mode": "usrpwd",
        "coordinator": "coord",
        "agents": {"agents-here": "3-5", "agent-there": "6"},
        "credentials_env": "GCS_BEARING_BUS_IDENTITY",
        "dictionary_file": str(tmp_path / "users"),
    }

    def as_identity(user: str) -> dict[str, str]:
        return {
            **os.environ,
            "GCS_BEARING_BUS_IDENTITY": f"{user}:{passwords[user]}",
            "RUST_LOG": "debug",
        }

    try:
        host_cm = test_host()
        host = host_cm.__enter__()
    except NetnsUnavailable as exc:
        pytest.fail(f"cannot make a network namespace for the remote agent: {exc}")
    try:
        local_port, link_port = free_tcp_port(), free_tcp_port(host.host_ip)
        mission = case3_mission(
            tmp_path,
            "netns",
            listen=[f"tcp/127.0.0.1:{local_port}", f"tcp/{host.host_ip}:{link_port}"],
            security=security,
        )
        with SimProcess(mission):
            run = coordinator(
                children,
                mission,
                20.0,
                "--distributed",
                "--log",
                str(tmp_path / "log"),
                speed=REAL_TIME,
                env=as_identity("coord"),
            )
            # One mission file for every process: the local agents connect where it says the
            # coordinator listens; agent 6 runs inside the namespace, whose only route to the
            # coordinator is the veth link, and is pointed there on its command line.
            here = agents(children, mission, (3, 4, 5), env=as_identity("agents-here"))
            there = agents(
                children,
                mission,
                (6,),
                prefix_argv=host.command(),
                extra=["--bus-connect", f"tcp/{host.host_ip}:{link_port}"],
                env=as_identity("agent-there"),
            )
            code, summary, err = finish(run, 90)
        children.stop_all()
        outputs = [err, json.dumps(summary)]
        for proc in [*here.values(), *there.values()]:
            out, agent_err = proc.communicate(timeout=10)
            outputs += [out, agent_err]
        assert code == 0, outputs
        assert longest_hold(tmp_path / "log") >= HOLDS, summary
        for password in passwords.values():
            assert all(password not in text for text in outputs)
    finally:
        children.stop_all()
        host_cm.__exit__(None, None, None)
