"""MAVLink 2 signing, as a specification: the key, the timestamps, and intruders that try.

Sans-IO first (gcs_bearing.mavlink.signing, VehicleLink, Px4Vehicle paired in memory), then
real UDP: a rogue *process* on this machine sends unsigned and wrong-key arm, mode and
setpoint packets to a signed ``vehicle-sim`` vehicle while a properly signed client
watches its state; a rogue "vehicle" with the mission's sysid but no valid signature
talks to the coordinator's FleetTransport; and vehicle-sim is restarted (killed) to
show its signature timestamps never go backwards.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import os
import re
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2
from support.mav import (
    KEY,
    KEY_HEX,
    SYSID,
    WRONG,
    frame_timestamp,
    frames,
    pack,
    signed_mav,
    unsigned_mav,
)
from support.processes import finish, mission_copy

from gcs_bearing.mavlink.events import SignatureRejected
from gcs_bearing.mavlink.link import VehicleLink
from gcs_bearing.mavlink.signing import (
    UNITS_PER_SECOND,
    SigningError,
    TimestampStore,
    mission_signing,
    signing_timestamp,
    vehicle_stream,
)
from gcs_bearing.mavlink.transport import FleetTransport
from gcs_bearing.mission import load_mission
from vehicle_sim.px4 import MODE_HOLD, MODE_OFFBOARD
from vehicle_sim.testing import SimProcess, mission_dict, write_mission


def _signed_mission(tmp_path: Path, **vehicles: Any) -> Path:
    (tmp_path / "fleet.key").write_text(KEY_HEX + "\n")
    data = mission_dict(
        [
            ("leader", (0.0, 0.0, 3.0), None),
            ("leader", (6.0, 0.0, 3.0), None),
            ("follower", (3.0, 4.0, 3.0), (3.0, 3.0, 3.0)),
        ],
        [(1, 3), (2, 3)],
        vehicles={
            "signing_key_file": str(tmp_path / "fleet.key"),
            "signing_state_dir": str(tmp_path / "state"),
            **vehicles,
        },
    )
    return write_mission(tmp_path / "mission.yaml", data)


class SignedClient:
    """A properly signed GCS bound where the coordinator would listen for one agent."""

    def __init__(self, port: int, key: bytes = KEY) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.mav = signed_mav(key, 255, 190)
        self.vehicle: tuple[str, int] | None = None
        self.frames: list[bytes] = []  # every signed frame received

    def close(self) -> None:
        self.sock.close()

    def recv(self, timeout: float) -> list[Any]:
        deadline = time.monotonic() + timeout
        out: list[Any] = []
        while time.monotonic() < deadline:
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            self.vehicle = addr
            self.frames.extend(frames(data))
            out.extend(m for m in self.mav.parse_buffer(data) or [] if m.get_type() != "BAD_DATA")
        return out

    def wait_for(self, name: str, timeout: float) -> Any:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for m in self.recv(0.05):
                if m.get_type() == name:
                    return m
        return None

    def send(self, msg: Any) -> None:
        assert self.vehicle is not None
        self.sock.sendto(pack(self.mav, msg), self.vehicle)


_ROGUE = textwrap.dedent("""
    import socket, sys, time
    from pymavlink.dialects.v20 import common as m
    port, wrong_hex, target = int(sys.argv[1]), sys.argv[2], int(sys.argv[3])
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    def mav(key):
        x = m.MAVLink(None, srcSystem=255, srcComponent=190)  # even the coordinator's ids
        if key:
            x.signing.secret_key = bytes.fromhex(key); x.signing.sign_outgoing = True
            x.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        return x
    sent = 0
    for x in (mav(None), mav(wrong_hex)):
        for _ in range(10):
            for msg in (x.command_long_encode(target, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0),
                        x.command_long_encode(target, 1, 176, 0, 129, 6, 0, 0, 0, 0, 0),
                        x.set_position_target_local_ned_encode(0, target, 1, 1, 0x9C7, 0, 0, 0,
                                                               5.0, 5.0, -5.0, 0, 0, 0, 0, 0),
                        x.command_long_encode(target, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0)):
                sock.sendto(msg.pack(x), ("127.0.0.1", port)); x.seq = (x.seq + 1) % 256; sent += 1
            time.sleep(0.02)
    print(sent)
""")


@pytest.mark.timeout(60)
def test_rogue_process_cannot_arm_mode_or_steer_a_signed_vehicle_sim_vehicle(
    tmp_path: Path,
) -> None:
    path = _signed_mission(tmp_path)
    mission = load_mission(path)
    port = mission.endpoint(3).port
    # Spawned in the air, armed in Hold: a disarm, a mode change or a setpoint from the rogue
    # would show in the heartbeats and the position.
    sim = SimProcess(path, "-v", "--spawn", "air")
    with sim:
        assert any("signing key" in line for line in sim.stderr_lines)
        client = SignedClient(port)
        try:
            hb = client.wait_for("HEARTBEAT", 5.0)
            assert hb is not None and hb._signed and client.vehicle is not None
            client.send(
                client.mav.command_long_encode(SYSID, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)
            )  # lock us in
            assert client.wait_for("COMMAND_ACK", 3.0) is not None
            before = client.wait_for("LOCAL_POSITION_NED", 3.0)
            rogue = subprocess.run(
                [sys.executable, "-c", _ROGUE, str(client.vehicle[1]), WRONG.hex(), str(SYSID)],
                capture_output=True,
                text=True,
                timeout=20,
                check=False,
            )
            assert rogue.returncode == 0, rogue.stderr
            tried = int(rogue.stdout)
            assert tried == 80
            seen = client.recv(1.0)
            beats = [m for m in seen if m.get_type() == "HEARTBEAT"]
            assert beats and all(m.custom_mode == MODE_HOLD and m.base_mode & 128 for m in beats)
            after = [m for m in seen if m.get_type() == "LOCAL_POSITION_NED"][-1]
            assert abs(after.z - before.z) < 0.05 and abs(after.vx) < 0.05 and abs(after.vz) < 0.05
            assert not [
                m for m in seen if m.get_type() == "COMMAND_ACK"
            ]  # the rogue got no answers
            assert all(m._signed for m in seen)
        finally:
            client.close()
    code = sim.stop()
    assert code == 130
    summary = next(line for line in sim.stderr_lines if line.startswith("vehicle-sim: t="))
    assert "40 unsigned and 40 wrongly signed frames dropped" in summary, summary


@pytest.mark.timeout(60)
def test_vehicle_sim_signature_timestamps_survive_a_kill_and_a_clock_behind(tmp_path: Path) -> None:
    path = _signed_mission(tmp_path)
    mission = load_mission(path)
    port = mission.endpoint(3).port
    signing = mission_signing(mission)
    assert signing is not None
    # Last run's reservation is an hour ahead of this machine's clock (the clock was set back).
    ahead = signing_timestamp(time.time()) + 3600 * UNITS_PER_SECOND
    TimestampStore(signing.state_dir, signing.key, vehicle_stream(3, SYSID)).save(ahead)
    last = 0
    for run in range(2):
        sim = SimProcess(path)
        client = SignedClient(port)
        try:
            sim.start()
            assert client.wait_for("HEARTBEAT", 5.0) is not None
            client.recv(0.5)
            stamps = [frame_timestamp(f) for f in client.frames]
            assert stamps[0] >= ahead and stamps[0] > last, (run, stamps[0], last)
            assert all(b > a for a, b in itertools.pairwise(stamps))
            last = stamps[-1]
        finally:
            client.close()
            sim.stop(signal.SIGKILL)  # a crash: nothing is written at exit


@pytest.mark.timeout(30)
def test_rogue_vehicle_over_udp_is_ignored_and_the_genuine_one_locks_the_link() -> None:
    async def scenario() -> tuple[VehicleLink, FleetTransport, list[Any], int]:
        link = VehicleLink(3, SYSID, signing_key=KEY)
        events: list[Any] = []
        fleet = FleetTransport(
            {3: link}, {3: ("udpin", "127.0.0.1", 0)}, lambda a, e: events.append(e)
        )
        await fleet.start()
        addr = fleet.local_address(3)
        loop = asyncio.get_running_loop()
        rogue = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        genuine = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        rogue.setblocking(False)
        genuine.bind(("127.0.0.1", 0))
        genuine.setblocking(False)
        try:
            sent = 0
            for mav in (unsigned_mav(SYSID, 1), signed_mav(WRONG, SYSID, 1)):
                for k in range(20):
                    rogue.sendto(
                        pack(
                            mav, mavlink2.MAVLink_heartbeat_message(2, 12, 129, MODE_OFFBOARD, 4, 3)
                        )
                        + pack(
                            mav, mavlink2.MAVLink_local_position_ned_message(k, 9, 9, -9, 0, 0, 0)
                        ),
                        addr,
                    )
                    sent += 2
                    await asyncio.sleep(0.005)
            await asyncio.sleep(0.1)
            assert not link.connected and link.position is None and fleet.remote_address(3) is None
            vehicle = signed_mav(KEY, SYSID, 1)
            for _ in range(5):
                genuine.sendto(
                    pack(vehicle, mavlink2.MAVLink_heartbeat_message(2, 12, 1, MODE_HOLD, 3, 3)),
                    addr,
                )
                await asyncio.sleep(0.02)
            await asyncio.sleep(0.1)
            assert fleet.remote_address(3) == genuine.getsockname()
            data = await asyncio.wait_for(
                loop.sock_recv(genuine, 4096), 3.0
            )  # our signed heartbeat
            assert data[0] == 0xFD and data[2] & 1
        finally:
            rogue.close()
            genuine.close()
            fleet.close()
        return link, fleet, events, sent

    link, _fleet, events, sent = asyncio.run(scenario())
    assert link.connected and link.status is not None and link.status.mode == "HOLD"
    assert link.counters.unsigned_packets + link.counters.bad_signatures == sent == 80
    assert (
        SignatureRejected("unsigned", 10) in events
        and SignatureRejected("bad_signature", 10) in events
    )


@pytest.mark.timeout(90)
def test_coordinator_flies_a_signed_vehicle_sim_and_the_key_is_nowhere_in_logs_or_tlog(
    tmp_path: Path,
) -> None:
    """`gcs-bearing run` and `vehicle-sim` with the same key file: the whole loop, signed."""
    path = _signed_mission(tmp_path)
    log = tmp_path / "log"
    with SimProcess(path, "--speed", "2", "-v") as sim:
        run = subprocess.run(
            [
                sys.executable,
                "-m",
                "gcs_bearing.cli",
                "run",
                str(path),
                "--until",
                "1.5",
                "--speed",
                "2",
                "--log",
                str(log),
                "--quiet",
                "--json",
            ],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
    assert run.returncode == 0, run.stderr[-2000:]
    summary = next(line for line in sim.stderr_lines if line.startswith("vehicle-sim: t="))
    assert "0 unsigned and 0 wrongly signed frames dropped" in summary, summary
    tlog = (log / "mavlink.tlog").read_bytes()
    frames, k = [], 0
    while k < len(tlog):  # records: 8-byte time stamp, one frame
        k += 8
        size = (
            12 + tlog[k + 1] + (13 if tlog[k + 2] & 1 else 0)
            if tlog[k] == 0xFD
            else 8 + tlog[k + 1]
        )
        frames.append(tlog[k : k + size])
        k += size
    assert len(frames) > 200 and all(
        f[0] == 0xFD and f[2] & 1 for f in frames
    )  # both directions, all signed
    gcs = load_mission(path).vehicles.gcs_sysid
    assert {f[5] for f in frames} == {1, 2, 3, gcs}
    texts = {
        "stdout": run.stdout,
        "stderr": run.stderr,
        "vehicle-sim": "\n".join(sim.stderr_lines),
        "summary.json": (log / "summary.json").read_text(),
    }
    for name, text in texts.items():
        assert KEY_HEX not in text.lower() and KEY_HEX[:16] not in text.lower(), name
    for blob in (tlog, (log / "run.npz").read_bytes()):
        assert KEY not in blob and KEY_HEX.encode() not in blob
    state = sorted(p.name for p in (tmp_path / "state").iterdir())
    assert len(state) == 6 and all(
        KEY_HEX[:16] not in n for n in state
    )  # 3 coordinator + 3 vehicle streams


@pytest.mark.timeout(60)
def test_mavsdk_sees_a_signed_vehicle_but_cannot_command_it(tmp_path: Path) -> None:
    """Measured: MAVSDK 4.1 parses signed packets but sends unsigned ones (docs/operations.md,
    MAVLink 2 signing)."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    path = _signed_mission(tmp_path)
    _, host, port, _ = load_mission(path).endpoint(3)

    async def scenario() -> tuple[bool, bool]:
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://{host}:{port}")
            system = await mavsdk.first_autopilot(timeout_s=10.0)
            assert (
                system is not None and await system.get_system_id() == SYSID
            )  # it reads signed frames
            action, telemetry = ActionAsync(system), TelemetryAsync(system)
            refused = False
            try:
                await action.land()
            except ActionError:
                refused = (
                    True  # no COMMAND_ACK ever comes: the vehicle dropped the unsigned command
                )
            await asyncio.sleep(0.5)
            return refused, await telemetry.armed()

    # Spawned in the air, armed: a NAV_LAND the vehicle took would land and disarm it.
    with SimProcess(path, "-v", "--spawn", "air") as sim:
        refused, armed = asyncio.run(scenario())
    assert refused and armed
    summary = next(line for line in sim.stderr_lines if line.startswith("vehicle-sim: t="))
    unsigned = int(re.search(r"(\d+) unsigned and", summary).group(1))  # type: ignore[union-attr]
    assert unsigned >= 4, summary  # MAVSDK's heartbeats and its NAV_LAND attempts, all dropped


def test_the_daemon_refuses_a_bad_key_before_opening_a_socket(tmp_path: Path) -> None:
    from gcs_bearing.fleet.daemon import Daemon

    path = _signed_mission(tmp_path)
    (tmp_path / "fleet.key").write_text("00" * 31)
    with pytest.raises(
        SigningError, match=r"vehicles\.signing_key_file: key file .*fleet\.key: a hex key"
    ):
        Daemon(load_mission(path))
    os.remove(tmp_path / "fleet.key")
    proc = subprocess.run(
        [sys.executable, "-m", "vehicle_sim.server", str(path)],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert (
        proc.returncode == 2
        and "vehicles.signing_key_file" in proc.stderr
        and "not found" in proc.stderr
    )


@pytest.mark.timeout(150)
def test_a_fleet_whose_first_signed_frames_are_an_hour_old_still_forms(
    tmp_path: Path, children: Any
) -> None:
    """Vehicles power-cycled since their key was provisioned: their first signed frames are an
    hour behind the coordinator's clock, far outside the minute a new stream may lag. The link
    must not deadlock on it: the fleet forms, signed both ways."""
    key = tmp_path / "fleet.key"
    key.write_text(KEY_HEX + "\n")

    def signed(data: dict[str, Any]) -> None:
        data["vehicles"]["signing_key_file"] = str(key)
        data["vehicles"]["signing_state_dir"] = str(tmp_path / "state")

    mission, data = mission_copy(tmp_path, "case3-mavlink.yaml", mutate=signed)
    sim_log = tmp_path / "sim.err"
    sim = children.sim(
        mission, 1.0, "--spawn", "air", "--signing-timestamp-behind", "3600", "-v", log=sim_log
    )
    err = tmp_path / "run.err"
    run = children.run(mission, 1.0, "--until", "15", "--json", "--log", tmp_path / "log", log=err)
    code, out = finish(run, 90)
    text = err.read_text()
    assert code == 0, text[-3000:]
    assert "every vehicle in OFFBOARD at its start point: forming" in text
    summary = json.loads(out)
    # Formed: ||xi|| came within twice the tolerance (the error it holds is the flights' and
    # the benchmarks' to check; here it is that a signed fleet flies at all).
    xi = np.load(tmp_path / "log" / "run.npz")["xi_norm"]
    assert (xi < 2.0 * data["control"]["tolerance"]).any(), summary
    sim.send_signal(signal.SIGINT)
    sim.wait(20)
    counters = next(
        line for line in sim_log.read_text().splitlines() if line.startswith("vehicle-sim: t=")
    )
    # The vehicles dropped nothing of the coordinator's: it signed everything, in time.
    assert "0 unsigned and 0 wrongly signed frames dropped" in counters, counters
