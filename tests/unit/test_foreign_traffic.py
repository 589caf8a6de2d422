"""Foreign traffic never changes the fleet's state.

Packets from unknown sysids, other components, or another endpoint reach the
coordinator's links and the stub's vehicles; they are counted and change nothing.
A second source address that starts answering as a vehicle already connected from
another address is refused, and the coordinator daemon says so naming both
addresses (real UDP).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2
from support.mav import EDGES, THREE, pack, unsigned_mav, vehicle_burst

from gcs_bearing.mavlink.events import WrongSysid
from gcs_bearing.mavlink.link import VehicleLink
from gcs_bearing.mission import parse_mission
from vehicle_sim.fleet import SimFleet
from vehicle_sim.testing import mission_dict

HOLD = (4 << 16) | (3 << 24)


# --------------------------------------------------------------------------- the coordinator's link


def test_link_state_is_untouched_by_other_sysids_and_components() -> None:
    link = VehicleLink(3, 3)
    link.arm(0.0)
    strangers = [
        unsigned_mav(9, 1),
        unsigned_mav(3, 2),
        unsigned_mav(3, 0),
        unsigned_mav(200, 1),
        unsigned_mav(255, 190),
    ]
    fed = 0
    events = []
    for k in range(10):
        for mav in strangers:
            events += link.receive_datagram(vehicle_burst(mav, 50.0 + k, 10 * k), 0.01 * k)
            fed += 4
    assert link.position is None and link.status is None and not link.connected
    assert link.last_heard is None and link.pending(
        400
    )  # the stranger's ACK did not answer our arm
    assert link.counters.foreign_packets == fed and link.counters.received == 0
    # A vehicle-type heartbeat from another sysid is worth one WrongSysid per sysid, not per packet.
    assert [e for e in events if isinstance(e, WrongSysid)] == [
        WrongSysid(9),
        WrongSysid(200),
        WrongSysid(255),
    ]


def test_an_ack_from_our_vehicle_for_another_gcs_does_not_settle_our_command() -> None:
    link = VehicleLink(3, 3)
    vehicle = unsigned_mav(3, 1)
    link.receive_datagram(
        pack(vehicle, mavlink2.MAVLink_heartbeat_message(2, 12, 1, HOLD, 3, 3)), 0.0
    )
    link.arm(0.1)
    link.receive_datagram(
        pack(vehicle, mavlink2.MAVLink_command_ack_message(400, 0, 0, 0, 77, 190)), 0.2
    )
    assert link.pending(400)
    link.receive_datagram(
        pack(vehicle, mavlink2.MAVLink_command_ack_message(400, 0, 0, 0, 255, 190)), 0.3
    )
    assert not link.pending(400)


# --------------------------------------------------------------------------- the stub


def _snapshot(fleet: SimFleet) -> list[tuple[Any, ...]]:
    return [
        (
            v.armed,
            v.mode,
            v.stats.setpoints,
            v.stats.commands,
            v._setpoint is None,
            tuple(np.round(fleet.position_enu(a), 6)),
        )
        for a, v in fleet.vehicles.items()
    ]


def test_stub_ignores_commands_and_setpoints_addressed_to_other_systems_or_components() -> None:
    fleet = SimFleet(parse_mission(mission_dict(THREE, EDGES)), spawn="air")
    fleet.datagrams_to_send(0.0)
    before = _snapshot(fleet)
    gcs = unsigned_mav(255, 190)
    frames = []
    for target, comp in ((2, 1), (9, 1), (3, 5), (3, 190), (1, 100)):
        frames += [
            pack(
                gcs,
                gcs.command_long_encode(
                    target, comp, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0
                ),
            ),
            pack(
                gcs,
                gcs.command_long_encode(
                    target, comp, mavlink2.MAV_CMD_DO_SET_MODE, 0, 129, 6, 0, 0, 0, 0, 0
                ),
            ),
            pack(
                gcs,
                gcs.set_position_target_local_ned_encode(
                    0,
                    target,
                    comp,
                    mavlink2.MAV_FRAME_LOCAL_NED,
                    0x9C7,
                    0,
                    0,
                    0,
                    3.0,
                    3.0,
                    -3.0,
                    0,
                    0,
                    0,
                    0,
                    0,
                ),
            ),
        ]
    for k, f in enumerate(frames):  # all into vehicle 3's socket, one per datagram
        fleet.receive(3, f, 0.01 * (k + 1))
    fleet.datagrams_to_send(0.5)
    assert fleet.vehicle(3).stats.other_system == len(frames)
    after = _snapshot(fleet)
    assert [b[:5] for b in before] == [a[:5] for a in after]
    assert all(np.allclose(b[5], a[5], atol=0.02) for b, a in zip(before, after, strict=True))


# ------------------------------------------------------------------------ the daemon, over real UDP
