"""Foreign traffic never changes the fleet's state (issue 6, item 2).

Packets from unknown sysids, other components, or another endpoint reach the
coordinator's links and the stub's vehicles; they are counted and change nothing.
A second source address that starts answering as a vehicle already connected from
another address is refused, and the coordinator daemon says so naming both
addresses (real UDP).
"""

from __future__ import annotations

import asyncio
import socket
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.fleet.sequence import Daemon, SequenceConfig
from gcs_bearing.mavlink.link import VehicleLink, WrongSysid
from gcs_bearing.mission.model import load_mission, parse_mission
from vehicle_sim.fleet import SimFleet
from vehicle_sim.px4.vehicle import MODE_HOLD
from vehicle_sim.testing import SimProcess, mission_dict, write_mission

HOLD = (4 << 16) | (3 << 24)
THREE = [("leader", (0.0, 0.0, 3.0), None), ("leader", (6.0, 0.0, 3.0), None),
         ("follower", (3.0, 4.0, 3.0), (3.0, 3.0, 3.0))]
EDGES = [(1, 3), (2, 3)]


def _mav(sysid: int, compid: int) -> mavlink2.MAVLink:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.robust_parsing = True
    return mav


def _pack(mav: mavlink2.MAVLink, msg: Any) -> bytes:
    data = bytes(msg.pack(mav))
    mav.seq = (mav.seq + 1) & 0xFF
    return data


def _vehicle_burst(mav: mavlink2.MAVLink, x: float, t_ms: int) -> bytes:
    """What a vehicle says: HEARTBEAT (armed, OFFBOARD), position, ACK of an arm, EXTENDED_SYS_STATE."""
    return (_pack(mav, mavlink2.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3))
            + _pack(mav, mavlink2.MAVLink_local_position_ned_message(t_ms, x, x, -x, 1.0, 1.0, 1.0))
            + _pack(mav, mavlink2.MAVLink_command_ack_message(400, 0, 0, 0, 255, 190))
            + _pack(mav, mavlink2.MAVLink_extended_sys_state_message(0, 2)))


# --------------------------------------------------------------------------- the coordinator's link


def test_link_state_is_untouched_by_other_sysids_and_components() -> None:
    link = VehicleLink(3, 3)
    link.arm(0.0)
    strangers = [_mav(9, 1), _mav(3, 2), _mav(3, 0), _mav(200, 1), _mav(255, 190)]
    fed = 0
    events = []
    for k in range(10):
        for mav in strangers:
            events += link.receive_datagram(_vehicle_burst(mav, 50.0 + k, 10 * k), 0.01 * k)
            fed += 4
    assert link.position is None and link.status is None and not link.connected
    assert link.last_heard is None and link.pending(400)  # the stranger's ACK did not answer our arm
    assert link.counters.foreign_packets == fed and link.counters.received == 0
    # A vehicle-type heartbeat from another sysid is worth one WrongSysid per sysid, not per packet.
    assert [e for e in events if isinstance(e, WrongSysid)] == [WrongSysid(9), WrongSysid(200), WrongSysid(255)]


def test_an_ack_from_our_vehicle_for_another_gcs_does_not_settle_our_command() -> None:
    link = VehicleLink(3, 3)
    vehicle = _mav(3, 1)
    link.receive_datagram(_pack(vehicle, mavlink2.MAVLink_heartbeat_message(2, 12, 1, HOLD, 3, 3)), 0.0)
    link.arm(0.1)
    link.receive_datagram(_pack(vehicle, mavlink2.MAVLink_command_ack_message(400, 0, 0, 0, 77, 190)), 0.2)
    assert link.pending(400)
    link.receive_datagram(_pack(vehicle, mavlink2.MAVLink_command_ack_message(400, 0, 0, 0, 255, 190)), 0.3)
    assert not link.pending(400)


# --------------------------------------------------------------------------- the stub


def _snapshot(fleet: SimFleet) -> list[tuple[Any, ...]]:
    return [(v.armed, v.mode, v.stats.setpoints, v.stats.commands, v._setpoint is None,
             tuple(np.round(fleet.position_enu(a), 6))) for a, v in fleet.vehicles.items()]


def test_stub_ignores_commands_and_setpoints_addressed_to_other_systems_or_components() -> None:
    fleet = SimFleet(parse_mission(mission_dict(THREE, EDGES)), spawn="air")
    fleet.datagrams_to_send(0.0)
    before = _snapshot(fleet)
    gcs = _mav(255, 190)
    frames = []
    for target, comp in ((2, 1), (9, 1), (3, 5), (3, 190), (1, 100)):
        frames += [
            _pack(gcs, gcs.command_long_encode(target, comp, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                               0, 21196, 0, 0, 0, 0, 0)),
            _pack(gcs, gcs.command_long_encode(target, comp, mavlink2.MAV_CMD_DO_SET_MODE, 0,
                                               129, 6, 0, 0, 0, 0, 0)),
            _pack(gcs, gcs.set_position_target_local_ned_encode(
                0, target, comp, mavlink2.MAV_FRAME_LOCAL_NED, 0x9C7, 0, 0, 0, 3.0, 3.0, -3.0, 0, 0, 0, 0, 0)),
        ]
    for k, f in enumerate(frames):  # all into vehicle 3's socket, one per datagram
        fleet.receive(3, f, 0.01 * (k + 1))
    fleet.datagrams_to_send(0.5)
    assert fleet.vehicle(3).stats.other_system == len(frames)
    after = _snapshot(fleet)
    assert [b[:5] for b in before] == [a[:5] for a in after]
    assert all(np.allclose(b[5], a[5], atol=0.02) for b, a in zip(before, after, strict=True))


class _Udp:
    def __init__(self, port: int = 0) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.mav = _mav(255, 190)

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


@pytest.mark.e2e
@pytest.mark.timeout(60)
def test_vehicle_sim_replies_stay_with_the_first_client_whatever_a_second_endpoint_sends(tmp_path: Path) -> None:
    path = write_mission(tmp_path / "m.yaml", mission_dict(THREE, EDGES))
    mission = load_mission(path)
    _, _, port = mission.endpoint(3)
    vehicle_addr = ("127.0.0.1", mission.sim_port(3))
    with SimProcess(path):
        first, second = _Udp(port), _Udp()
        try:
            first.sock.sendto(_pack(first.mav, first.mav.heartbeat_encode(6, 8, 0, 0, 4, 3)), vehicle_addr)
            msgs, _ = first.collect(0.3)
            assert any(m.get_type() == "LOCAL_POSITION_NED" for m in msgs)
            junk = [b"\x00" * 40, bytes(range(256)), b"\xfd\x09" + b"\xff" * 30]
            foreign = [_pack(second.mav, second.mav.command_long_encode(
                9, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0)),
                _pack(second.mav, second.mav.command_long_encode(
                    3, 7, mavlink2.MAV_CMD_DO_SET_MODE, 0, 129, 6, 0, 0, 0, 0, 0))]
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


@pytest.mark.e2e
@pytest.mark.timeout(60)
def test_signed_vehicle_sim_is_not_captured_by_an_intruder_that_speaks_first(tmp_path: Path) -> None:
    from gcs_bearing.mavlink.signing import harden, signing_timestamp

    key = bytes(range(1, 33))
    (tmp_path / "k").write_text(key.hex())
    path = write_mission(tmp_path / "m.yaml", mission_dict(
        THREE, EDGES, vehicles={"signing_key_file": str(tmp_path / "k"), "signing_state_dir": str(tmp_path)}))
    mission = load_mission(path)
    _, _, port = mission.endpoint(3)
    vehicle_addr = ("127.0.0.1", mission.sim_port(3))
    with SimProcess(path):
        intruder = _Udp()
        gcs = _Udp(port)
        harden(gcs.mav, key)
        gcs.mav.signing.timestamp = signing_timestamp(time.time())
        try:
            for _ in range(5):  # garbage and an unsigned heartbeat, before anyone else
                intruder.sock.sendto(b"\xfe\x05garbage-garbage", vehicle_addr)
                intruder.sock.sendto(_pack(intruder.mav, intruder.mav.heartbeat_encode(6, 8, 0, 0, 4, 3)),
                                     vehicle_addr)
            time.sleep(0.2)
            gcs.sock.sendto(_pack(gcs.mav, gcs.mav.heartbeat_encode(6, 8, 0, 0, 4, 3)), vehicle_addr)
            got, senders = gcs.collect(1.0)
            stolen, _ = intruder.collect(0.3)
            assert sum(m.get_type() == "LOCAL_POSITION_NED" for m in got) > 10 and senders == {vehicle_addr}
            assert stolen == []
        finally:
            intruder.close()
            gcs.close()


# --------------------------------------------------------------------------- the daemon, over real UDP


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


@pytest.mark.e2e
@pytest.mark.timeout(30)
def test_daemon_refuses_and_reports_a_second_address_answering_as_a_connected_vehicle(tmp_path: Path) -> None:
    path = write_mission(tmp_path / "m.yaml", mission_dict(THREE, EDGES))
    mission = load_mission(path)
    view = _Recorder()
    daemon = Daemon(mission, view=view, config=SequenceConfig(discovery_timeout=1.5))
    _, host, port = mission.endpoint(3)

    async def scenario() -> tuple[Any, tuple[str, int], tuple[str, int]]:
        run = asyncio.ensure_future(daemon.run())
        await asyncio.sleep(0.2)  # sockets open
        a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        a.bind(("127.0.0.1", 0))
        b.bind(("127.0.0.1", 0))
        mav_a, mav_b = _mav(3, 1), _mav(3, 1)
        addr_a, addr_b = a.getsockname(), b.getsockname()
        try:
            for k in range(40):
                a.sendto(_vehicle_burst(mav_a, 1.0, 20 * k), (host, port))
                if k >= 10:  # an impostor starts answering as vehicle 3
                    b.sendto(_vehicle_burst(mav_b, 42.0, 20 * k + 5), (host, port))
                await asyncio.sleep(0.02)
            summary = await asyncio.wait_for(run, 10.0)
        finally:
            a.close()
            b.close()
        return summary, addr_a, addr_b

    summary, addr_a, addr_b = asyncio.run(scenario())
    assert summary.exit_code == 3  # vehicles 1 and 2 never showed up: the run ends, no flight
    link = daemon.links[3]
    assert link.position is not None and link.position.position_ned == (1.0, 1.0, -1.0)  # A's, never B's
    conflicts = [line for line in view.lines if "refused datagrams from" in line]
    assert len(conflicts) == 1, view.lines
    assert f"{addr_b[0]}:{addr_b[1]}" in conflicts[0] and f"{addr_a[0]}:{addr_a[1]}" in conflicts[0]
    assert conflicts[0].startswith("agent 3:")
