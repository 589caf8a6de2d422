"""vehicle-sim as PX4 boots and flies: ground boot, own origins, warm-up, failsafes, masks."""

from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.mission import parse_mission
from vehicle_sim.fleet import SimFleet
from vehicle_sim.px4 import MODE_HOLD, MODE_OFFBOARD, MODE_RTL, Demand, Kinematics, Px4Vehicle
from vehicle_sim.testing import Gcs, mission_dict

AGENTS = [
    ("leader", (0.0, 0.0, 4.0), None),
    ("leader", (4.0, 0.0, 4.0), None),
    ("follower", (2.0, 3.0, 4.0), (10.0, 20.0, 4.0)),
]
EDGES = [(1, 3), (2, 3)]


def _mission(**extra: Any) -> Any:
    return parse_mission(mission_dict(AGENTS, EDGES, **extra))


def _types(msgs: list[Any], name: str) -> list[Any]:
    return [m for m in msgs if m.get_type() == name]


def _set_int(gcs: Gcs, name: str, value: int, now: float) -> None:
    bits = struct.unpack("<f", struct.pack("<i", value))[0]
    gcs.send(
        gcs.mav.param_set_encode(
            gcs.vehicle.sysid, 1, name.encode(), bits, mavlink2.MAV_PARAM_TYPE_INT32
        ),
        now,
    )


def _run(fleet: SimFleet, gcs: Gcs, t0: float, t1: float, dt: float = 0.02) -> list[Any]:
    out: list[Any] = []
    t = t0
    while t < t1 - 1e-9:
        t = round(t + dt, 6)
        fleet.advance(t)
        out += gcs.drain(t)
    return out


def test_ground_boot_is_disarmed_in_hold_with_its_own_origin_and_true_geodetic() -> None:
    mission = _mission()
    fleet = SimFleet(mission, warmup=0.0)
    v = fleet.vehicle(3)
    gcs = Gcs(v)
    msgs = _run(fleet, gcs, 0.0, 1.0)
    assert not v.armed and v.mode == MODE_HOLD and v.landed
    np.testing.assert_allclose(fleet.position_enu(3), [10.0, 20.0, 0.0], atol=1e-9)
    lpn = _types(msgs, "LOCAL_POSITION_NED")[-1]
    assert abs(lpn.x) < 1e-3 and abs(lpn.y) < 1e-3 and abs(lpn.z) < 1e-3  # about its spawn
    (origin,) = _types(msgs, "GPS_GLOBAL_ORIGIN")  # once, not streamed
    o = mission.origin
    lat, lon, _alt = pymap3d.enu2geodetic(10.0, 20.0, 0.0, o.lat, o.lon, o.alt)
    assert origin.latitude == round(lat * 1e7) and origin.longitude == round(lon * 1e7)
    gpi = _types(msgs, "GLOBAL_POSITION_INT")[-1]
    assert gpi.lat == round(lat * 1e7) and gpi.lon == round(lon * 1e7)
    assert _types(_run(fleet, gcs, 1.0, 3.0), "GPS_GLOBAL_ORIGIN") == []
    # REQUEST_MESSAGE 49: ACK ACCEPTED, then the message.
    gcs.send(gcs.mav.command_long_encode(v.sysid, 1, 512, 0, 49, 0, 0, 0, 0, 0, 0), 3.0)
    reply = gcs.drain(3.0)
    kinds = [m.get_type() for m in reply if m.get_type() in ("COMMAND_ACK", "GPS_GLOBAL_ORIGIN")]
    assert kinds == ["COMMAND_ACK", "GPS_GLOBAL_ORIGIN"] and reply[0].result == 0


def test_setpoints_are_in_the_vehicles_own_frame_and_set_gps_global_origin_moves_it() -> None:
    mission = _mission()
    fleet = SimFleet(mission, warmup=0.0)
    v = fleet.vehicle(3)
    gcs = Gcs(v)
    _run(fleet, gcs, 0.0, 0.2)
    # A local position 1 m north of its own origin is 1 m north of its spawn point.
    target = v._local_to_world(np.array([0.0, 1.0, 2.0]))
    np.testing.assert_allclose(target, [10.0, 21.0, 2.0], atol=1e-3)
    o = mission.origin
    gcs.send(
        gcs.mav.set_gps_global_origin_encode(
            v.sysid, round(o.lat * 1e7), round(o.lon * 1e7), round(o.alt * 1000), 0
        ),
        0.3,
    )
    msgs = _run(fleet, gcs, 0.3, 0.6)
    assert len(_types(msgs, "GPS_GLOBAL_ORIGIN")) == 1  # the new origin, once
    lpn = _types(msgs, "LOCAL_POSITION_NED")[-1]
    assert lpn.x == pytest.approx(20.0, abs=0.01) and lpn.y == pytest.approx(10.0, abs=0.01)


def test_shared_frame_puts_every_origin_at_the_mission_origin_and_row_layout_spawns_a_row() -> None:
    shared = SimFleet(_mission(vehicles={"frame": "shared"}), warmup=0.0)
    v = shared.vehicle(3)
    o = shared.mission.origin
    assert (v.home.lat, v.home.lon, v.home.alt) == (o.lat, o.lon, o.alt)
    row = SimFleet(_mission(simulation={"spawn_layout": "row", "spawn_spacing": 3.0}))
    for k, agent in enumerate((1, 2, 3)):  # instance order = id - 1
        np.testing.assert_allclose(row.position_enu(agent), [3.0 * k, 0.0, 0.0])


def test_arming_is_denied_during_the_warmup_then_allowed() -> None:
    fleet = SimFleet(_mission(), warmup=5.0)
    v = fleet.vehicle(3)
    gcs = Gcs(v)
    msgs = _run(fleet, gcs, 0.0, 1.0)
    assert _types(msgs, "GPS_GLOBAL_ORIGIN") == [] and _types(msgs, "GLOBAL_POSITION_INT") == []
    assert _types(msgs, "LOCAL_POSITION_NED")  # streamed, valid or not
    gcs.send(gcs.mav.command_long_encode(v.sysid, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0), 1.0)
    reply = [m for m in gcs.drain(1.0) if m.get_type() in ("STATUSTEXT", "COMMAND_ACK")]
    assert [m.get_type() for m in reply] == ["STATUSTEXT", "STATUSTEXT", "COMMAND_ACK"]
    assert reply[0].severity == mavlink2.MAV_SEVERITY_CRITICAL
    assert reply[0].id == reply[1].id != 0 and [reply[0].chunk_seq, reply[1].chunk_seq] == [0, 1]
    text = reply[0].text + reply[1].text  # 51 characters: two chunks of one id
    assert text == "Arming denied: Resolve system health failures first"
    assert reply[2].result == mavlink2.MAV_RESULT_DENIED and not v.armed
    assert len(_types(_run(fleet, gcs, 1.0, 5.5), "GPS_GLOBAL_ORIGIN")) == 1
    assert gcs.command(400, 1, now=5.5).result == 0 and v.armed  # type: ignore[union-attr]


def test_do_set_mode_is_acked_twice_and_offboard_needs_only_a_fresh_setpoint() -> None:
    v = Px4Vehicle(3, Kinematics.standalone((0.0, 0.0, 0.0)), Demand.standalone())
    gcs = Gcs(v)
    gcs.drain(0.0)
    gcs.send(gcs.mav.command_long_encode(3, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0), 0.1)
    reply = [m for m in gcs.drain(0.1) if m.get_type() in ("STATUSTEXT", "COMMAND_ACK")]
    assert [m.get_type() for m in reply] == ["COMMAND_ACK", "STATUSTEXT", "COMMAND_ACK"]
    assert reply[0].result == mavlink2.MAV_RESULT_ACCEPTED
    assert reply[1].text.startswith("Switching to Offboard is currently not available")
    assert reply[2].result == mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
    # Disarmed, one velocity setpoint, then Offboard (MAVSDK: set_velocity, offboard.start()).
    gcs.setpoint_velocity(0.0, 0.0, 0.0, 0.2)
    acks = _types(gcs.drain(0.2), "COMMAND_ACK")
    assert gcs.command(176, 1, 6, now=0.3).result == 0 and v.mode == MODE_OFFBOARD  # type: ignore[union-attr]
    assert acks == []
    # COM_OF_LOSS_T later it is not available any more.
    gcs.drain(1.25)
    assert not v.offboard_available(1.25)


def _flying_offboard(fleet: SimFleet, agent: int) -> tuple[Px4Vehicle, Gcs, float]:
    v = fleet.vehicle(agent)
    gcs = Gcs(v)
    t = 0.0
    while t < 1.0:
        t = round(t + 0.05, 6)
        fleet.advance(t)
        gcs.setpoint_velocity(0.0, 1.0, 0.0, t)
        gcs.drain(t)
    assert gcs.command(176, 129, 6, now=t).result == 0  # type: ignore[union-attr]
    return v, gcs, t


def test_offboard_loss_returns_by_default_and_setpoints_bring_offboard_back() -> None:
    fleet = SimFleet(_mission(), spawn="air")
    v, gcs, t = _flying_offboard(fleet, 3)
    _run(fleet, gcs, t, t + 1.2)  # no setpoints: COM_OBL_RC_ACT 0 -> Return without RC
    assert v.mode == MODE_RTL
    assert any("offboard" in s.lower() for s in v.statustexts)
    msgs = _run(fleet, gcs, t + 1.2, t + 3.0)
    assert all(m.custom_mode == MODE_RTL for m in _types(msgs, "HEARTBEAT"))
    assert fleet.position_enu(3)[2] > 5.0  # climbing toward RTL_RETURN_ALT (60 m)
    gcs.setpoint_velocity(0.0, 0.0, 0.0, t + 3.0)  # setpoints again: back in Offboard
    _run(fleet, gcs, t + 3.0, t + 3.1)
    assert v.mode == MODE_OFFBOARD


def test_return_climbs_to_rtl_return_alt_flies_home_and_lands() -> None:
    fleet = SimFleet(_mission(), spawn="air")
    v, _gcs, t = _flying_offboard(fleet, 3)
    top = 0.0
    while v.armed and t < 200.0:
        t = round(t + 0.05, 6)
        fleet.datagrams_to_send(t)
        top = max(top, fleet.position_enu(3)[2])
    assert not v.armed and abs(top - 60.0) < 0.5
    np.testing.assert_allclose(fleet.position_enu(3), [10.0, 20.0, 0.0], atol=0.35)


@pytest.mark.parametrize(
    ("action", "mode"), [(3, MODE_RTL), (5, MODE_HOLD), (1, MODE_RTL), (7, MODE_HOLD)]
)
def test_offboard_loss_action_values(action: int, mode: int) -> None:
    fleet = SimFleet(_mission(), spawn="air")
    v = fleet.vehicle(3)
    _set_int(Gcs(v), "COM_OBL_RC_ACT", action, 0.0)
    v, gcs, t = _flying_offboard(fleet, 3)
    _run(fleet, gcs, t, t + 1.2)
    assert v.mode == mode
    assert v.armed == (action != 7)


def _send_setpoint(gcs: Gcs, mask: int, pos: Any, vel: Any, now: float) -> None:
    gcs.send(
        gcs.mav.set_position_target_local_ned_encode(
            int(now * 1000), gcs.vehicle.sysid, 1, 1, mask, *pos, *vel, 0, 0, 0, 0, 0
        ),
        now,
    )


def test_mask_0xde3_flies_vx_vy_and_holds_a_z_position_and_limits_follow_params() -> None:
    v = Px4Vehicle(3, Kinematics.standalone((0.0, 0.0, 10.0)), Demand.standalone(), armed=True)
    gcs = Gcs(v)
    _send_setpoint(gcs, 0xDE3, (0.0, 0.0, -12.0), (30.0, 0.0, 0.0), 0.0)
    assert gcs.command(176, 129, 6, now=0.0).result == 0  # type: ignore[union-attr]
    demand = v.velocity_demand_enu()
    assert demand[1] == pytest.approx(12.0)  # north clipped to MPC_XY_VEL_MAX
    assert demand[2] > 0  # toward z = 12 m up (NED -12): altitude held by position
    np.testing.assert_array_equal(v.demand.mask, [0.0, 0.0, 1.0])
    gcs.send(gcs.mav.param_set_encode(3, 1, b"MPC_XY_VEL_MAX", 4.0, 9), 0.1)
    assert v.velocity_demand_enu()[1] == pytest.approx(4.0)
    # 0xDC7: velocity only, vz = 0 holds no altitude; up/down clipped per axis.
    _send_setpoint(gcs, 0xDC7, (0.0, 0.0, 0.0), (0.0, 0.0, -9.0), 0.2)
    np.testing.assert_array_equal(v.demand.mask, [0.0, 0.0, 0.0])
    assert v.velocity_demand_enu()[2] == pytest.approx(3.0)  # MPC_Z_VEL_MAX_UP
    _send_setpoint(gcs, 0xDC7, (0.0, 0.0, 0.0), (0.0, 0.0, 9.0), 0.3)
    assert v.velocity_demand_enu()[2] == pytest.approx(-1.5)  # MPC_Z_VEL_MAX_DN
    # 0xDF8: position only.
    _send_setpoint(gcs, 0xDF8, (1.0, 2.0, -10.0), (0.0, 0.0, 0.0), 0.4)
    np.testing.assert_array_equal(v.demand.mask, [1.0, 1.0, 1.0])


def test_params_answer_with_param_value_and_unknown_names_are_ignored() -> None:
    v = Px4Vehicle(9, Kinematics.standalone(), Demand.standalone())
    gcs = Gcs(v)
    gcs.drain(0.0)
    for name in ("COM_OBL_RC_ACT", "COM_OF_LOSS_T", "RTL_RETURN_ALT", "MPC_XY_VEL_MAX"):
        gcs.send(gcs.mav.param_request_read_encode(9, 1, name.encode(), -1), 0.1)
    got = {m.param_id: m for m in _types(gcs.drain(0.1), "PARAM_VALUE")}
    assert got["RTL_RETURN_ALT"].param_value == 60.0 and got["MPC_XY_VEL_MAX"].param_value == 12.0
    assert got["COM_OBL_RC_ACT"].param_type == mavlink2.MAV_PARAM_TYPE_INT32
    gcs.send(gcs.mav.param_set_encode(9, 1, b"NO_SUCH_PARAM", 1.0, 9), 0.2)
    assert _types(gcs.drain(0.2), "PARAM_VALUE") == []


def test_onboard_stream_set_and_timesync_requests() -> None:
    v = Px4Vehicle(3, Kinematics.standalone((0.0, 0.0, 5.0)), Demand.standalone(), armed=True)
    gcs = Gcs(v)
    msgs: list[Any] = []
    t = 0.0
    while t < 2.0 - 1e-9:
        msgs += gcs.drain(t)
        t = round(t + 0.001, 6)
    rate = {n: len(_types(msgs, n)) / 2.0 for n in {m.get_type() for m in msgs}}
    expected = {
        "LOCAL_POSITION_NED": 30,
        "GLOBAL_POSITION_INT": 50,
        "ATTITUDE": 100,
        "ATTITUDE_QUATERNION": 50,
        "HIGHRES_IMU": 50,
        "ALTITUDE": 10,
        "EXTENDED_SYS_STATE": 5,
        "SYS_STATUS": 5,
        "TIMESYNC": 10,
        "HEARTBEAT": 1,
        "HOME_POSITION": 0.5,
    }
    for name, hz in expected.items():
        assert abs(rate[name] - hz) <= 1.0, (name, rate[name])
    assert all(m.tc1 == 0 for m in _types(msgs, "TIMESYNC"))
    gcs.send(gcs.mav.timesync_encode(5, 7), 2.0)
    assert v.stats.timesync_answers == 1


def test_report_has_the_world_frame_formation_error(tmp_path: Path) -> None:
    fleet = SimFleet(_mission(), spawn="air")
    out = fleet.report()
    assert out["formation_error"] == pytest.approx(float(np.hypot(8.0, 17.0)))
    assert out["positions"]["3"] == [10.0, 20.0, 4.0]
    fleet._at_exit(str(tmp_path / "r.json"), False)
    assert json.loads((tmp_path / "r.json").read_text())["formation_error"] == pytest.approx(
        out["formation_error"]
    )
