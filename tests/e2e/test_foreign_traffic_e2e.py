"""Foreign traffic never changes the fleet's state.

Packets from unknown sysids, other components, or another endpoint reach the
coordinator's links and the stub's vehicles; they are counted and change nothing.
As with PX4, the first sender of any datagram gets a vehicle's replies for good, so an
intruder that speaks first captures them: signing keeps it from commanding the vehicle,
and a GCS that speaks first keeps the replies. A second source address that starts
answering as a vehicle already connected from another address is refused, and the
coordinator daemon says so naming both addresses (real UDP).
"""

from __future__ import annotations

import asyncio
import socket
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2
from support.mav import EDGES, THREE, pack, unsigned_mav, vehicle_burst

from gcs_bearing.fleet.daemon import Daemon
from gcs_bearing.fleet.progress import SequenceConfig
from gcs_bearing.mission import load_mission
from vehicle_sim.numbering import px4_ports
from vehicle_sim.px4 import MODE_HOLD
from vehicle_sim.testing import SimProcess, mission_dict, write_mission


class _Udp:
    def __init__(self, port: int = 0) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.mav = unsigned_mav(255, 190)

    def collect(self, seconds: float) -> tuple[list[Any], set[tuple[str, int]]]:
        out: list[Any] = []
        senders: set[tuple[str, int]] = set()
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            senders.add(addr)
            out += [m for m in self.mav.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
        return out, senders

    def close(self) -> None:
        self.sock.close()


@pytest.mark.timeout(60)
def test_vehicle_sim_replies_stay_with_the_first_client_whatever_a_second_endpoint_sends(
    tmp_path: Path,
) -> None:
    path = write_mission(tmp_path / "m.yaml", mission_dict(THREE, EDGES))
    mission = load_mission(path)
    port = mission.endpoint(3).port
    vehicle_addr = ("127.0.0.1", px4_ports(mission, 3).bind)
    # Spawned in the air, armed in Hold: the second endpoint's disarm or mode change would show.
    with SimProcess(path, "--spawn", "air"):
        first, second = _Udp(port), _Udp()
        try:
            first.sock.sendto(
                pack(first.mav, first.mav.heartbeat_encode(6, 8, 0, 0, 4, 3)), vehicle_addr
            )
            msgs, _ = first.collect(0.3)
            assert any(m.get_type() == "LOCAL_POSITION_NED" for m in msgs)
            junk = [b"\x00" * 40, bytes(range(256)), b"\xfd\x09" + b"\xff" * 30]
            foreign = [
                pack(
                    second.mav,
                    second.mav.command_long_encode(
                        9, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0
                    ),
                ),
                pack(
                    second.mav,
                    second.mav.command_long_encode(
                        3, 7, mavlink2.MAV_CMD_DO_SET_MODE, 0, 129, 6, 0, 0, 0, 0, 0
                    ),
                ),
            ]
            for _ in range(20):
                for d in junk + foreign:
                    second.sock.sendto(d, vehicle_addr)
            got_first, _ = first.collect(1.3)  # heartbeats come at 1 Hz
            got_second, senders = second.collect(0.2)
            beats = [m for m in got_first if m.get_type() == "HEARTBEAT"]
            assert beats and all(m.custom_mode == MODE_HOLD and m.base_mode & 128 for m in beats)
            assert sum(m.get_type() == "LOCAL_POSITION_NED" for m in got_first) > 10
            assert got_second == [] and senders == set()  # nothing diverted to the second endpoint
        finally:
            first.close()
            second.close()


@pytest.mark.timeout(60)
def test_an_intruder_that_speaks_first_gets_a_signed_vehicles_replies_but_cannot_command_it(
    tmp_path: Path,
) -> None:
    """PX4's rule: the first datagram of any content, from anyone, sets a vehicle's reply
    address for good, signed link or not (mavlink_receiver.cpp locks before it parses). The
    defences: signing keeps the captured vehicle's state, speaking first keeps the replies."""
    from gcs_bearing.mavlink.signing import harden, signing_timestamp

    key = bytes(range(1, 33))
    (tmp_path / "k").write_text(key.hex())
    path = write_mission(
        tmp_path / "m.yaml",
        mission_dict(
            THREE,
            EDGES,
            vehicles={"signing_key_file": str(tmp_path / "k"), "signing_state_dir": str(tmp_path)},
        ),
    )
    mission = load_mission(path)
    captured = ("127.0.0.1", px4_ports(mission, 3).bind)
    kept = ("127.0.0.1", px4_ports(mission, 2).bind)
    # Spawned in the air, armed in Hold: the intruder's disarm or mode change would show.
    with SimProcess(path, "--spawn", "air"):
        intruder = _Udp()
        late, first = _Udp(mission.endpoint(3).port), _Udp(mission.endpoint(2).port)
        for gcs in (late, first):
            harden(gcs.mav, key)
            gcs.mav.signing.timestamp = signing_timestamp(time.time())
        try:
            # Vehicle 2: the signed GCS speaks first.
            first.sock.sendto(pack(first.mav, first.mav.heartbeat_encode(6, 8, 0, 0, 4, 3)), kept)
            time.sleep(0.2)
            unsigned = [
                b"\xfe\x05garbage-garbage",
                pack(intruder.mav, intruder.mav.heartbeat_encode(6, 8, 0, 0, 4, 3)),
                pack(
                    intruder.mav,
                    intruder.mav.command_long_encode(
                        3, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0
                    ),
                ),
                pack(
                    intruder.mav,
                    intruder.mav.command_long_encode(
                        3, 1, mavlink2.MAV_CMD_DO_SET_MODE, 0, 129, 6, 0, 0, 0, 0, 0
                    ),
                ),
            ]
            for _ in range(5):  # vehicle 3: the intruder speaks first; vehicle 2: after the GCS
                for d in unsigned:
                    intruder.sock.sendto(d, captured)
                    intruder.sock.sendto(d, kept)
            time.sleep(0.2)
            late.sock.sendto(pack(late.mav, late.mav.heartbeat_encode(6, 8, 0, 0, 4, 3)), captured)
            late.collect(0.3)  # what vehicle 3 sent before the intruder spoke
            stolen, stolen_from = intruder.collect(1.3)  # heartbeats come at 1 Hz
            lost, _ = late.collect(0.5)
            got, senders = first.collect(1.0)
            # Vehicle 3 answers the intruder only, for good, and did none of what it asked.
            assert sum(m.get_type() == "LOCAL_POSITION_NED" for m in stolen) > 10
            assert stolen_from == {captured} and lost == []
            beats = [m for m in stolen if m.get_type() == "HEARTBEAT"]
            assert beats and all(m.custom_mode == MODE_HOLD and m.base_mode & 128 for m in beats)
            assert not [m for m in stolen if m.get_type() == "COMMAND_ACK"]
            # Vehicle 2 stays with the GCS that spoke first.
            assert sum(m.get_type() == "LOCAL_POSITION_NED" for m in got) > 10
            assert senders == {kept}
        finally:
            intruder.close()
            late.close()
            first.close()


class _Recorder:
    """A live view that keeps the daemon's log lines."""

    def __init__(self) -> None:
        self.lines: list[str] = []

    def start(self) -> None:
        pass

    def event(self, text: str) -> None:
        self.lines.append(text)

    def update(self, coord: Any, views: Any, now: float) -> None:
        pass

    def stop(self) -> None:
        pass


@pytest.mark.timeout(30)
def test_daemon_refuses_and_reports_a_second_address_answering_as_a_connected_vehicle(
    tmp_path: Path,
) -> None:
    path = write_mission(tmp_path / "m.yaml", mission_dict(THREE, EDGES))
    mission = load_mission(path)
    view = _Recorder()
    daemon = Daemon(mission, view=view, config=SequenceConfig(discovery_timeout=1.5))
    _, host, port, _ = mission.endpoint(3)

    async def scenario() -> tuple[Any, tuple[str, int], tuple[str, int]]:
        run = asyncio.ensure_future(daemon.run())
        await asyncio.sleep(0.2)  # sockets open
        a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        a.bind(("127.0.0.1", 0))
        b.bind(("127.0.0.1", 0))
        mav_a, mav_b = unsigned_mav(3, 1), unsigned_mav(3, 1)
        addr_a, addr_b = a.getsockname(), b.getsockname()
        try:
            for k in range(40):
                a.sendto(vehicle_burst(mav_a, 1.0, 20 * k), (host, port))
                if k >= 10:  # an impostor starts answering as vehicle 3
                    b.sendto(vehicle_burst(mav_b, 42.0, 20 * k + 5), (host, port))
                await asyncio.sleep(0.02)
            summary = await asyncio.wait_for(run, 10.0)
        finally:
            a.close()
            b.close()
        return summary, addr_a, addr_b

    summary, addr_a, addr_b = asyncio.run(scenario())
    assert summary.exit_code == 3  # vehicles 1 and 2 never showed up: the run ends, no flight
    link = daemon.links[3]
    assert link.position is not None and link.position.position_ned == (
        1.0,
        1.0,
        -1.0,
    )  # A's, never B's
    conflicts = [line for line in view.lines if "refused datagrams from" in line]
    assert len(conflicts) == 1, view.lines
    assert f"{addr_b[0]}:{addr_b[1]}" in conflicts[0] and f"{addr_a[0]}:{addr_a[1]}" in conflicts[0]
    assert conflicts[0].startswith("agent 3:")
