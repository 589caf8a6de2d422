"""Px4Vehicle and SimFleet without sockets: MAVLink bytes and explicit times in and out."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2
from support.mav import EDGES, THREE, setpoint_frame

from gcs_bearing.mission import parse_mission
from vehicle_sim.fleet import SimFleet, stream_phase
from vehicle_sim.px4 import (
    MODE_HOLD,
    MODE_LAND,
    MODE_OFFBOARD,
    MODE_TAKEOFF,
    Demand,
    Kinematics,
    Px4Vehicle,
    Refusals,
)
from vehicle_sim.testing import Gcs, mission_dict

SYSID = 7


def hovering(z: float = 10.0, armed: bool = True) -> tuple[Px4Vehicle, Gcs]:
    kin = Kinematics.standalone((1.0, 2.0, z))
    vehicle = Px4Vehicle(SYSID, kin, Demand.standalone(), armed=armed)
    return vehicle, Gcs(vehicle)


def test_every_command_gets_an_ack_and_unknown_ones_unsupported() -> None:
    vehicle, gcs = hovering()
    known = [
        (mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 1e6),
        (mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
        (mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAVLINK_MSG_ID_HOME_POSITION),
        (mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1),
        (mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1),
        (mavlink2.MAV_CMD_DO_SET_MODE, 129, 4, 3),
        (mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH,),
        (mavlink2.MAV_CMD_NAV_LAND,),
    ]
    for k, (cmd, *params) in enumerate(known):
        ack = gcs.command(cmd, *params, now=0.1 * k)
        assert ack is not None and ack.command == cmd
        assert ack.result == mavlink2.MAV_RESULT_ACCEPTED, (cmd, ack.result)
        assert (ack.target_system, ack.target_component) == (245, 190)
    for cmd in (31000, mavlink2.MAV_CMD_DO_REPOSITION, mavlink2.MAV_CMD_PREFLIGHT_CALIBRATION):
        ack = gcs.command(cmd, now=1.0)
        assert ack is not None and ack.result == mavlink2.MAV_RESULT_UNSUPPORTED
    # COMMAND_INT is answered the same way.
    gcs.send(gcs.mav.command_int_encode(SYSID, 1, 0, 31001, 0, 0, 0, 0, 0, 0, 0, 0, 0), 1.1)
    acks = [m for m in gcs.drain(1.1) if m.get_type() == "COMMAND_ACK"]
    assert [a.command for a in acks] == [31001] and acks[
        0
    ].result == mavlink2.MAV_RESULT_UNSUPPORTED
    assert vehicle.stats.commands == len(known) + 4


def test_requested_messages_follow_their_ack() -> None:
    _, gcs = hovering()
    gcs.send(
        gcs.mav.command_long_encode(
            SYSID,
            1,
            mavlink2.MAV_CMD_REQUEST_MESSAGE,
            0,
            mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
            0,
            0,
            0,
            0,
            0,
            0,
        ),
        0.5,
    )
    names = [
        m.get_type() for m in gcs.drain(0.5) if m.get_type() in ("COMMAND_ACK", "AUTOPILOT_VERSION")
    ]
    assert names == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    version = next(m for m in gcs.received if m.get_type() == "AUTOPILOT_VERSION")
    assert version.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    ack = gcs.command(mavlink2.MAV_CMD_REQUEST_MESSAGE, 99999, now=0.6)
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_DENIED


def test_heartbeat_is_px4_quadrotor_with_custom_mode() -> None:
    _vehicle, gcs = hovering()
    beats = [m for m in gcs.drain(0.0) if m.get_type() == "HEARTBEAT"]
    assert len(beats) == 1
    hb = beats[0]
    assert (hb.type, hb.autopilot, hb.mavlink_version) == (2, 12, 3)
    assert hb.custom_mode == MODE_HOLD == 50593792
    assert hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.base_mode & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.system_status == mavlink2.MAV_STATE_ACTIVE
    # 1 Hz: nothing new before t = 1, one more at t = 1.
    assert not [m for m in gcs.drain(0.5) if m.get_type() == "HEARTBEAT"]
    assert len([m for m in gcs.drain(1.0) if m.get_type() == "HEARTBEAT"]) == 1


def test_disarm_refused_in_the_air_unless_forced() -> None:
    vehicle, gcs = hovering(z=10.0)
    ack = gcs.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, now=0.1)
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
    assert vehicle.armed
    ack = gcs.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196, now=0.2)
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_ACCEPTED
    assert not vehicle.armed and not vehicle.demand.armed[0]


def test_disarm_accepted_on_the_ground() -> None:
    vehicle, gcs = hovering(z=0.0)
    ack = gcs.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, now=0.1)
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_ACCEPTED and not vehicle.armed


def _param(gcs: Gcs, name: str, now: float) -> mavlink2.MAVLink_message | None:
    gcs.send(gcs.mav.param_request_read_encode(SYSID, 1, name.encode(), -1), now)
    values = [m for m in gcs.drain(now) if m.get_type() == "PARAM_VALUE"]
    return values[0] if values else None


def test_int32_params_are_bytewise_and_floats_are_floats() -> None:
    vehicle, gcs = hovering()
    act = _param(gcs, "COM_OBL_RC_ACT", 0.1)
    assert act is not None and act.param_type == mavlink2.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", act.param_value))[0] == 0  # Position (PX4)
    sysid = _param(gcs, "MAV_SYS_ID", 0.2)
    assert (
        sysid is not None and struct.unpack("<i", struct.pack("<f", sysid.param_value))[0] == SYSID
    )
    loss = _param(gcs, "COM_OF_LOSS_T", 0.3)
    assert (
        loss is not None
        and loss.param_type == mavlink2.MAV_PARAM_TYPE_REAL32
        and loss.param_value == 1.0
    )
    takeoff = _param(gcs, "MIS_TAKEOFF_ALT", 0.4)
    assert takeoff is not None and takeoff.param_value == 2.5
    # Set an INT32 byte-wise: 4 (Land) in the float field's bits.
    bits = struct.unpack("<f", struct.pack("<i", 4))[0]
    gcs.send(
        gcs.mav.param_set_encode(SYSID, 1, b"COM_OBL_RC_ACT", bits, mavlink2.MAV_PARAM_TYPE_INT32),
        0.5,
    )
    echo = [m for m in gcs.drain(0.5) if m.get_type() == "PARAM_VALUE"]
    assert len(echo) == 1 and struct.unpack("<i", struct.pack("<f", echo[0].param_value))[0] == 4
    assert vehicle.param("COM_OBL_RC_ACT") == 4


def test_unknown_params_get_no_answer_and_the_list_has_every_param() -> None:
    _, gcs = hovering()
    assert _param(gcs, "NO_SUCH_PARAM", 0.1) is None
    gcs.send(gcs.mav.param_request_list_encode(SYSID, 1), 0.2)
    values = [m for m in gcs.drain(0.2) if m.get_type() == "PARAM_VALUE"]
    names = {v.param_id for v in values}
    assert {"MAV_SYS_ID", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MIS_TAKEOFF_ALT"} <= names
    assert all(v.param_count == len(values) for v in values)
    assert sorted(v.param_index for v in values) == list(range(len(values)))


def test_garbage_is_counted_and_never_raises() -> None:
    vehicle, gcs = hovering()
    good = gcs.mav.ping_encode(1, 1, 0, 0).pack(gcs.mav)
    junk = [
        b"",
        b"\x00" * 10,
        b"\xfd",
        b"\xfd\x09\x00\x00\x00\xff\x01\x00\x00\x00",
        good[:-3],
        good[:-1] + bytes([good[-1] ^ 0xFF]),
        bytes(range(256)),
        b"\xfe" * 300,
    ]
    for k, data in enumerate(junk):
        vehicle.receive_datagram(data, 0.1 * k)
    assert vehicle.stats.garbage >= 6
    assert not [m for m in gcs.drain(1.0) if m.get_type() == "PING"]
    # The parser is not left stuck: the next good datagram is answered.
    vehicle.receive_datagram(good, 1.0)
    assert [m for m in gcs.drain(1.0) if m.get_type() == "PING"]


def test_messages_for_another_sysid_are_ignored() -> None:
    vehicle, gcs = hovering()
    ack = gcs.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196, now=0.1, target=SYSID + 1)
    assert ack is None and vehicle.armed
    assert vehicle.stats.other_system == 1
    gcs.send(gcs.mav.ping_encode(5, 9, 0, 0), 0.2)
    pong = [m for m in gcs.drain(0.2) if m.get_type() == "PING"]
    assert len(pong) == 1 and (pong[0].seq, pong[0].time_usec, pong[0].target_system) == (9, 5, 245)


def test_mission_request_list_answers_zero_items() -> None:
    _, gcs = hovering()
    gcs.send(gcs.mav.mission_request_list_encode(SYSID, 1, 0), 0.1)
    counts = [m for m in gcs.drain(0.1) if m.get_type() == "MISSION_COUNT"]
    assert len(counts) == 1 and counts[0].count == 0 and counts[0].target_system == 245


def test_offboard_rejected_without_setpoint_stream() -> None:
    vehicle, gcs = hovering()
    ack = gcs.command(mavlink2.MAV_CMD_DO_SET_MODE, 129, 6, 0, now=0.1)
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
    assert any(m.get_type() == "STATUSTEXT" and "Offboard" in m.text for m in gcs.received)
    assert vehicle.mode == MODE_HOLD
    # offboardCheck.cpp: one setpoint younger than COM_OF_LOSS_T is enough (MAVSDK's flow).
    gcs.setpoint_velocity(1.0, 0.0, 0.0, 0.2)
    ack = gcs.command(mavlink2.MAV_CMD_DO_SET_MODE, 129, 6, 0, now=0.25)
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_ACCEPTED
    assert vehicle.mode == MODE_OFFBOARD


def _stream(gcs: Gcs, t0: float, t1: float, rate: float, vel: tuple[float, float, float]) -> float:
    t = t0
    while t < t1:
        gcs.setpoint_velocity(*vel, t)
        gcs.drain(t)
        t += 1.0 / rate
    return t - 1.0 / rate


def _set_int(gcs: Gcs, name: str, value: int, now: float) -> None:
    bits = struct.unpack("<f", struct.pack("<i", value))[0]
    gcs.send(
        gcs.mav.param_set_encode(
            gcs.vehicle.sysid, 1, name.encode(), bits, mavlink2.MAV_PARAM_TYPE_INT32
        ),
        now,
    )


def test_offboard_accepted_with_a_stream_then_lost_after_com_of_loss_t_into_hold() -> None:
    vehicle, gcs = hovering()
    _set_int(gcs, "COM_OBL_RC_ACT", 5, 0.0)  # Hold (PX4's default is Position -> Return)
    last = _stream(gcs, 0.0, 1.2, 10.0, (1.0, 2.0, -0.5))
    ack = gcs.command(mavlink2.MAV_CMD_DO_SET_MODE, 129, 6, 0, now=last + 0.01)
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_ACCEPTED
    assert vehicle.mode == MODE_OFFBOARD
    # The demand is the setpoint, NED (1, 2, -0.5) -> ENU (2, 1, 0.5).
    np.testing.assert_allclose(vehicle.velocity_demand_enu(), [2.0, 1.0, 0.5])
    last = _stream(gcs, last + 0.1, 3.0, 10.0, (1.0, 2.0, -0.5))
    assert vehicle.mode == MODE_OFFBOARD
    # The stream stops: Offboard is left COM_OF_LOSS_T (1 s) later, within 0.2 s.
    t = last
    while vehicle.mode == MODE_OFFBOARD and t < last + 3.0:
        t = round(t + 0.01, 6)
        gcs.drain(t)
    left = t - last
    assert abs(left - 1.0) <= 0.2, left
    assert vehicle.mode == MODE_HOLD
    np.testing.assert_allclose(vehicle.velocity_demand_enu(), [0.0, 0.0, 0.0], atol=1e-9)
    assert any("offboard" in s.lower() for s in vehicle.statustexts)


def test_offboard_loss_action_follows_com_obl_rc_act() -> None:
    vehicle, gcs = hovering()
    bits = struct.unpack("<f", struct.pack("<i", 4))[0]  # 4 = Land
    gcs.send(
        gcs.mav.param_set_encode(SYSID, 1, b"COM_OBL_RC_ACT", bits, mavlink2.MAV_PARAM_TYPE_INT32),
        0.0,
    )
    last = _stream(gcs, 0.0, 1.5, 20.0, (0.0, 0.0, 0.0))
    assert gcs.command(mavlink2.MAV_CMD_DO_SET_MODE, 129, 6, 0, now=last).result == 0  # type: ignore[union-attr]
    gcs.drain(last + 1.05)
    assert vehicle.mode == MODE_LAND


def test_position_setpoint_flies_to_and_holds_the_point() -> None:
    vehicle, gcs = hovering()
    t = 0.0
    while t < 1.2:
        gcs.send(
            gcs.mav.set_position_target_local_ned_encode(
                int(t * 1000),
                SYSID,
                1,
                mavlink2.MAV_FRAME_LOCAL_NED,
                0xDF8,
                10.0,
                20.0,
                -5.0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
            ),
            t,
        )
        t += 0.1
    assert gcs.command(mavlink2.MAV_CMD_DO_SET_MODE, 129, 6, 0, now=t).result == 0  # type: ignore[union-attr]
    demand = vehicle.velocity_demand_enu()
    # Toward ENU (20, 10, 5) from (1, 2, 10): east, north and down; horizontal limit
    # MPC_XY_VEL_MAX (12 m/s), down MPC_Z_VEL_MAX_DN (1.5 m/s).
    assert demand[0] > 0 and demand[1] > 0 and demand[2] < 0
    assert math.hypot(demand[0], demand[1]) <= 12.0 + 1e-9
    assert demand[2] >= -1.5 - 1e-9
    vehicle.kin.position[:] = (20.0, 10.0, 5.0)
    np.testing.assert_allclose(vehicle.velocity_demand_enu(), 0.0, atol=1e-9)


def test_set_message_interval_changes_and_disables_a_stream() -> None:
    _vehicle, gcs = hovering()
    lpn = mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED

    def count(t0: float, t1: float) -> int:
        n, t = 0, t0
        while t < t1 - 1e-9:
            n += sum(m.get_type() == "LOCAL_POSITION_NED" for m in gcs.drain(t))
            t += 0.001
        return n

    assert 29 <= count(0.0, 1.0) <= 31  # PX4's ONBOARD default, 30 Hz
    assert gcs.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, 100_000, now=1.0).result == 0  # type: ignore[union-attr]
    assert 9 <= count(1.0, 2.0) <= 11
    assert gcs.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, -1, now=2.0).result == 0  # type: ignore[union-attr]
    assert count(2.0, 3.0) == 0
    assert gcs.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, 0, now=3.0).result == 0  # type: ignore[union-attr]
    assert 29 <= count(3.0, 4.0) <= 31
    # Asked for 1 kHz, it streams no faster than the estimator publishes (~100 Hz).
    assert gcs.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, 1000, now=4.0).result == 0  # type: ignore[union-attr]
    assert 99 <= count(4.0, 5.0) <= 101


def test_telemetry_timestamps_are_simulation_time_and_ned() -> None:
    vehicle, gcs = hovering(z=10.0)
    vehicle.kin.velocity[:] = (1.0, 2.0, 3.0)  # ENU
    msgs = gcs.drain(123.456)
    lpn = next(m for m in msgs if m.get_type() == "LOCAL_POSITION_NED")
    assert lpn.time_boot_ms == 123456
    assert (lpn.x, lpn.y, lpn.z) == (2.0, 1.0, -10.0)
    assert (lpn.vx, lpn.vy, lpn.vz) == (2.0, 1.0, -3.0)
    gpi = next(m for m in msgs if m.get_type() == "GLOBAL_POSITION_INT")
    assert gpi.time_boot_ms == 123456 and gpi.relative_alt == 10000
    assert gpi.lat > 47.397742e7 and gpi.lon > 8.545594e7  # north and east of home
    gps = next(m for m in msgs if m.get_type() == "GPS_RAW_INT")
    assert gps.fix_type == 3 and gps.time_usec == 123456000
    ess = next(m for m in msgs if m.get_type() == "EXTENDED_SYS_STATE")
    assert ess.landed_state == mavlink2.MAV_LANDED_STATE_IN_AIR


def test_takeoff_from_the_ground_then_land_and_disarm_in_a_fleet() -> None:
    mission = parse_mission(
        mission_dict(
            [
                ("leader", (0.0, 0.0, 4.0), None),
                ("leader", (4.0, 0.0, 4.0), None),
                ("follower", (2.0, 3.0, 4.0), (2.0, 2.0, 4.0)),
            ],
            [(1, 3), (2, 3)],
        )
    )
    fleet = SimFleet(mission, spawn="ground")
    vehicle = fleet.vehicle(3)
    gcs = Gcs(vehicle)
    assert not vehicle.armed and vehicle.landed and fleet.position_enu(3)[2] == 0.0

    def run(t0: float, t1: float, until: object = None) -> float:
        t = t0
        while t < t1:
            t += 0.01
            fleet.datagrams_to_send(t)
            if until is not None and until():  # type: ignore[operator]
                break
        return t

    ack = gcs.command(mavlink2.MAV_CMD_NAV_TAKEOFF, now=0.0)
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_TEMPORARILY_REJECTED  # disarmed
    assert gcs.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1, now=0.0).result == 0  # type: ignore[union-attr]
    assert gcs.command(mavlink2.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7), now=0.0).result == 0  # type: ignore[union-attr]
    assert vehicle.mode == MODE_TAKEOFF
    t = run(0.0, 10.0, lambda: vehicle.mode == MODE_HOLD)
    assert vehicle.mode == MODE_HOLD
    assert abs(fleet.position_enu(3)[2] - 2.5) < 0.15  # MIS_TAKEOFF_ALT
    assert gcs.command(mavlink2.MAV_CMD_NAV_LAND, now=t).result == 0  # type: ignore[union-attr]
    t = run(t, t + 20.0, lambda: not vehicle.armed)
    assert not vehicle.armed and vehicle.landed and fleet.position_enu(3)[2] == 0.0
    np.testing.assert_allclose(fleet.position_enu(3)[:2], [2.0, 2.0], atol=0.2)


def test_after_offboard_loss_the_fleet_vehicle_holds_its_position() -> None:
    mission = parse_mission(
        mission_dict(
            [
                ("leader", (0.0, 0.0, 4.0), None),
                ("leader", (4.0, 0.0, 4.0), None),
                ("follower", (2.0, 3.0, 4.0), (2.0, 2.0, 4.0)),
            ],
            [(1, 3), (2, 3)],
        )
    )
    fleet = SimFleet(mission, spawn="air")
    vehicle = fleet.vehicle(3)
    gcs = Gcs(vehicle)
    _set_int(gcs, "COM_OBL_RC_ACT", 5, 0.0)  # Hold
    t = 0.0
    while t < 3.0:  # 1 s of stream, then offboard at 1 m/s east for 2 s
        t = round(t + 0.05, 6)
        fleet.advance(t)
        gcs.setpoint_velocity(0.0, 1.0, 0.0, t)
        if abs(t - 1.0) < 1e-9:
            assert gcs.command(mavlink2.MAV_CMD_DO_SET_MODE, 129, 6, 0, now=t).result == 0  # type: ignore[union-attr]
    assert vehicle.mode == MODE_OFFBOARD and fleet.velocity_enu(3)[0] > 0.9
    last = t
    while vehicle.mode == MODE_OFFBOARD and t < last + 3.0:
        t = round(t + 0.01, 6)
        fleet.datagrams_to_send(t)
    assert vehicle.mode == MODE_HOLD and abs(t - last - 1.0) <= 0.2
    fleet.datagrams_to_send(t + 3.0)  # brakes and settles on the point where it lost offboard
    held = fleet.position_enu(3)
    fleet.datagrams_to_send(t + 5.0)
    assert np.linalg.norm(fleet.position_enu(3) - held) < 0.01
    assert np.linalg.norm(fleet.velocity_enu(3)) < 0.01


def test_signing_hook_signs_replies_and_rejects_unsigned_commands() -> None:
    from vehicle_sim.px4 import Signing

    key = bytes(range(32))
    vehicle, gcs = hovering()
    vehicle.configure_signing(Signing(secret_key=key, link_id=1, initial_timestamp=1000))
    unsigned = gcs.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196, now=0.1)
    assert unsigned is None and vehicle.armed and vehicle.stats.unsigned == 1
    signer = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
    signer.signing.secret_key = key
    signer.signing.link_id = 2
    signer.signing.timestamp = 2000
    signer.signing.sign_outgoing = True
    vehicle.receive_datagram(
        signer.command_long_encode(
            SYSID, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0
        ).pack(signer),
        0.2,
    )
    assert not vehicle.armed
    frames = vehicle.datagrams_to_send(0.2)
    assert frames and all(
        f[2] & mavlink2.MAVLINK_IFLAG_SIGNED for f in frames
    )  # first frame's flags
    msgs = [m for f in frames for m in signer.parse_buffer(f) or []]
    assert {m.get_type() for m in msgs} >= {"COMMAND_ACK", "LOCAL_POSITION_NED", "ATTITUDE"}
    assert all(m._signed for m in msgs)


def test_return_to_launch_climbs_flies_home_lands_and_disarms() -> None:
    mission = parse_mission(
        mission_dict(
            [
                ("leader", (0.0, 0.0, 4.0), None),
                ("leader", (4.0, 0.0, 4.0), None),
                ("follower", (2.0, 3.0, 4.0), (3.0, 2.0, 4.0)),
            ],
            [(1, 3), (2, 3)],
        )
    )
    fleet = SimFleet(mission, spawn="air")
    vehicle = fleet.vehicle(3)
    gcs = Gcs(vehicle)
    gcs.send(
        gcs.mav.param_set_encode(3, 1, b"RTL_RETURN_ALT", 6.0, mavlink2.MAV_PARAM_TYPE_REAL32), 0.0
    )
    assert gcs.command(mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH, now=0.0).result == 0  # type: ignore[union-attr]
    top = 0.0
    t = 0.0
    while vehicle.armed and t < 60.0:
        t = round(t + 0.02, 6)
        fleet.datagrams_to_send(t)
        top = max(top, fleet.position_enu(3)[2])
    assert not vehicle.armed and vehicle.landed
    assert abs(top - 6.0) < 0.3  # climbed to RTL_RETURN_ALT first
    np.testing.assert_allclose(
        fleet.position_enu(3), [3.0, 2.0, 0.0], atol=0.35
    )  # home (below where it spawned in the air), on the ground


def test_a_vehicle_flies_the_same_setpoints_through_either_decoder() -> None:
    fast, _ = hovering()
    slow, _ = hovering()
    slow.fast_setpoints = False
    mav = mavlink2.MAVLink(None, 245, 190)
    local, body = mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_BODY_NED
    datagrams = [
        setpoint_frame(mav, SYSID, local, 0xDC7, (0.0, 0.0, 0.0, 1.0, 0.5, -0.2)),
        setpoint_frame(mav, SYSID + 1, local, 0xDC7, (0.0,) * 6),  # another vehicle's
        setpoint_frame(mav, SYSID, body, 0xDC7, (0.0,) * 6),  # a frame PX4 ignores here
        setpoint_frame(mav, SYSID, local, 0xDF8, (3.0, 4.0, -12.0, 0.0, 0.0, 0.0)),
    ]
    for k, data in enumerate(datagrams):
        for vehicle in (fast, slow):
            vehicle.receive_datagram(data, 1.0 + 0.02 * k)
    assert fast.stats == slow.stats
    assert fast.stats.setpoints == 2 and fast.stats.other_system == 1
    assert fast.velocity_demand_enu().tolist() == slow.velocity_demand_enu().tolist()


def test_a_fleet_on_staggered_stream_phases_keeps_every_rate_and_answers_at_once() -> None:
    # SET_MESSAGE_INTERVAL at a different moment per vehicle puts each stream on its own phase,
    # as the coordinator's requests do; the fleet then wakes for whichever vehicle is due.
    mission = parse_mission(
        mission_dict(
            [
                ("leader", (0.0, 0.0, 4.0), None),
                ("leader", (4.0, 0.0, 4.0), None),
                ("follower", (2.0, 3.0, 4.0), (2.0, 2.0, 4.0)),
                ("follower", (2.0, -3.0, 4.0), (2.0, -2.0, 4.0)),
            ],
            [(1, 3), (2, 3), (1, 4), (2, 4)],
        )
    )
    fleet = SimFleet(mission, spawn="air", streams="minimal")
    gcs = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
    lpn = mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    for k, agent in enumerate(fleet.ids):
        ask = gcs.command_long_encode(
            mission.sysid(agent),
            1,
            mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
            0,
            lpn,
            20_000,
            0,
            0,
            0,
            0,
            0,
        ).pack(gcs)
        assert fleet.receive(agent, bytes(ask), 0.0013 + 0.0071 * k)  # an ACK is waiting: flush now
        acks = [
            m
            for a, d in fleet.datagrams_to_send(0.0013 + 0.0071 * k)
            if a == agent
            for m in mavlink2.MAVLink(None).parse_buffer(d) or []
            if m.get_type() == "COMMAND_ACK"
        ]
        assert [m.result for m in acks] == [mavlink2.MAV_RESULT_ACCEPTED]
    setpoint = bytes(
        gcs.set_position_target_local_ned_encode(
            0,
            mission.sysid(3),
            1,
            mavlink2.MAV_FRAME_LOCAL_NED,
            0xDC7,
            0,
            0,
            0,
            0.1,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        ).pack(gcs)
    )
    assert not fleet.receive(3, setpoint, 0.04)  # nothing to answer: it waits for the next tick
    counts = {a: 0 for a in fleet.ids}
    t, end, wakes = 0.05, 2.05, 0
    while t < end:
        for agent, data in fleet.datagrams_to_send(t):
            counts[agent] += sum(
                m.get_msgId() == lpn for m in mavlink2.MAVLink(None).parse_buffer(data) or []
            )
        wakes += 1
        t = max(fleet.next_timer(), t + 1e-4)
    assert all(95 <= n <= 101 for n in counts.values()), counts  # 50 Hz each for 2 s
    assert wakes < 1000  # woken for what is due, not polled


def test_a_fleets_vehicles_send_their_first_heartbeat_at_once_then_each_on_its_own_phase() -> None:
    # Real vehicles booted at different moments: their 1 Hz streams are not in step. In one
    # sim process they would be, and 300 vehicles would send their HEARTBEAT, SYS_STATUS... in
    # one millisecond.
    agents = [("leader", (4.0 * k, 0.0, 4.0), None) for k in range(2)] + [
        ("follower", (4.0 * k, 4.0, 4.0), (4.0 * k, 3.0, 4.0)) for k in range(8)
    ]
    mission = parse_mission(
        mission_dict(agents, [(1, k) for k in range(3, 11)] + [(2, k) for k in range(3, 11)])
    )
    fleet = SimFleet(mission, spawn="air")
    beats: dict[int, list[float]] = {a: [] for a in fleet.ids}
    t = 0.0
    while t < 3.0:
        for agent, data in fleet.datagrams_to_send(t):
            beats[agent] += [t] * sum(
                m.get_type() == "HEARTBEAT" for m in mavlink2.MAVLink(None).parse_buffer(data) or []
            )
        t = max(fleet.next_timer(), t + 1e-4)
    assert all(b[0] == 0.0 for b in beats.values())  # PX4 streams from boot
    for k, agent in enumerate(fleet.ids):
        later = np.array(beats[agent][1:])
        assert len(later) in (2, 3), (agent, later)
        assert np.allclose(np.diff(later), 1.0, atol=2e-3)  # 1 Hz
        phase = stream_phase(k) or 1.0
        assert later[0] == pytest.approx(phase, abs=2e-3)
    seconds = sorted(round(beats[a][1] % 1.0, 3) for a in fleet.ids)
    assert np.diff(seconds).min() > 0.05  # ten vehicles, ten places in the second
    with pytest.raises(ValueError, match="stream_phase must be in"):
        Px4Vehicle(SYSID, Kinematics.standalone(), Demand.standalone(), stream_phase=1.0)


def _refusing(refusals: Refusals) -> tuple[Px4Vehicle, Gcs]:
    kin = Kinematics.standalone((1.0, 2.0, 0.0))
    vehicle = Px4Vehicle(SYSID, kin, Demand.standalone(), refusals=refusals)
    return vehicle, Gcs(vehicle)


def test_a_vehicle_that_refuses_arming_denies_it_in_px4s_words_unless_forced() -> None:
    vehicle, gcs = _refusing(Refusals(arming=True))
    ack = gcs.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1, now=10.0)
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_DENIED and not vehicle.armed
    assert "Arming denied: Resolve system health failures first" in vehicle.statustexts
    assert vehicle.stats.arms == 0
    ack = gcs.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196, now=10.1)
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_ACCEPTED and vehicle.armed
    assert vehicle.stats.arms == 1


def test_a_vehicle_that_refuses_offboard_rejects_it_in_the_second_ack_with_setpoints_fresh() -> (
    None
):
    vehicle, gcs = _refusing(Refusals(offboard=True))
    gcs.setpoint_velocity(0.0, 0.0, 0.0, 0.1)
    gcs.send(
        gcs.mav.command_long_encode(
            SYSID, 1, mavlink2.MAV_CMD_DO_SET_MODE, 0, 129, 6, 0, 0, 0, 0, 0
        ),
        0.2,
    )
    acks = [m.result for m in gcs.drain(0.2) if m.get_type() == "COMMAND_ACK"]
    assert acks == [mavlink2.MAV_RESULT_ACCEPTED, mavlink2.MAV_RESULT_TEMPORARILY_REJECTED]
    assert vehicle.mode == MODE_HOLD
    assert "Switching to Offboard is currently not available" in vehicle.statustexts


def test_a_parameter_the_vehicle_refuses_is_answered_with_the_value_it_keeps() -> None:
    vehicle, gcs = _refusing(Refusals(params=frozenset({"COM_OBL_RC_ACT"})))
    _set_int(gcs, "COM_OBL_RC_ACT", 5, 0.1)
    values = [m for m in gcs.drain(0.1) if m.get_type() == "PARAM_VALUE"]
    assert (
        len(values) == 1 and struct.unpack("<i", struct.pack("<f", values[0].param_value))[0] == 0
    )
    assert vehicle.param("COM_OBL_RC_ACT") == 0
    _set_int(gcs, "MAV_SYS_ID", 9, 0.2)  # another one is taken
    assert vehicle.param("MAV_SYS_ID") == 9


def test_a_fleet_vehicle_without_an_origin_never_sends_one_and_the_report_counts_arms() -> None:
    mission = parse_mission(mission_dict(THREE, EDGES))
    fleet = SimFleet(mission, spawn="ground", no_origin=(3,), refusals={2: Refusals(arming=True)})
    codecs = {a: mavlink2.MAVLink(None) for a in (1, 2, 3)}
    sent: dict[int, set[str]] = {a: set() for a in codecs}
    for now in np.arange(0.0, 3.0, 0.02):
        fleet.advance(float(now))
        for agent, data in fleet.datagrams_to_send(float(now)):
            sent[agent] |= {m.get_type() for m in codecs[agent].parse_buffer(data) or []}
    assert "GPS_GLOBAL_ORIGIN" in sent[1] and "GPS_GLOBAL_ORIGIN" in sent[2]
    assert "GPS_GLOBAL_ORIGIN" not in sent[3] and "GLOBAL_POSITION_INT" not in sent[3]
    report = fleet.report()
    assert report["arms"] == {"1": 0, "2": 0, "3": 0}
    assert max(report["displacement"].values()) == 0.0
    with pytest.raises(ValueError, match="agent"):
        SimFleet(mission, no_origin=(9,))
