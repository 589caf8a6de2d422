"""PX4's offboard velocity limits: read from the vehicle, applied per axis, warned about."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from gcs_bearing.fleet.limits import VELOCITY_LIMIT_PARAMS, VelocityLimits
from gcs_bearing.mavlink.events import ParamRead
from gcs_bearing.mavlink.link import VehicleLink
from gcs_bearing.mission import load_mission
from gcs_bearing.offline.checks import velocity_limit_warnings
from vehicle_sim.px4 import Demand, Kinematics, Px4Vehicle


def test_until_read_the_limits_are_px4s_defaults_and_a_read_value_replaces_one():
    limits = VelocityLimits(2)
    assert limits.values.tolist() == [[12.0, 3.0, 1.5]] * 2
    assert limits.set(1, "MPC_Z_VEL_MAX_DN", 0.8) and not limits.complete(1)
    assert not limits.set(1, "MPC_XY_CRUISE", 3.0)  # not a limit
    assert limits.set(1, "MPC_XY_VEL_MAX", float("nan"))  # a limit, but the default stands
    assert limits.values[1].tolist() == [12.0, 3.0, 0.8]


@settings(max_examples=200, deadline=None)
@given(arrays(np.float64, (5, 3), elements=st.floats(-50, 50)))
def test_a_clipped_velocity_keeps_its_horizontal_direction_and_respects_each_axis(v):
    limits = VelocityLimits(5)
    limits.values[:] = [2.0, 1.0, 0.5]
    out = limits.clip(np.arange(5), v)
    assert (np.hypot(out[:, 0], out[:, 1]) <= 2.0 + 1e-9).all()
    assert (out[:, 2] >= -1.0).all() and (out[:, 2] <= 0.5).all()  # NED: up is -z
    inside = np.hypot(v[:, 0], v[:, 1]) <= 2.0
    np.testing.assert_allclose(out[inside, :2], v[inside, :2])
    cross = v[:, 0] * out[:, 1] - v[:, 1] * out[:, 0]  # same direction: no cross product
    np.testing.assert_allclose(cross, 0.0, atol=1e-9)


def test_the_link_reads_the_limits_from_the_vehicle():
    sysid = 4
    vehicle = Px4Vehicle(
        sysid,
        Kinematics.standalone((0.0, 0.0, 5.0)),
        Demand.standalone(),
        armed=True,
        params={"MPC_XY_VEL_MAX": 2.5},
    )
    link = VehicleLink(sysid, sysid, read_params=VELOCITY_LIMIT_PARAMS)
    read: dict[str, float] = {}
    t = 0.0
    while t < 2.0 and len(read) < 3:
        for data in vehicle.datagrams_to_send(t):
            for event in link.receive_datagram(data, t):
                if isinstance(event, ParamRead):
                    read[event.name] = event.value
        link.poll(t)
        for data in link.datagrams_to_send():
            vehicle.receive_datagram(data, t)
        t += 0.01
    assert read == {"MPC_XY_VEL_MAX": 2.5, "MPC_Z_VEL_MAX_UP": 3.0, "MPC_Z_VEL_MAX_DN": 1.5}


def test_check_warns_when_max_speed_is_above_px4s_default_limits(tmp_path):
    from pathlib import Path

    configs = Path(__file__).resolve().parents[2] / "configs"
    flat = load_mission(configs / "case3-mavlink.yaml")  # 2-D, max_speed 5: altitude held
    assert velocity_limit_warnings(flat) == []
    fast = flat.model_copy(update={"control": flat.control.model_copy(update={"max_speed": 14.0})})
    (horizontal,) = velocity_limit_warnings(fast)
    assert "MPC_XY_VEL_MAX (12 m/s)" in horizontal
    spatial = load_mission(configs / "case1-mavlink.yaml")  # 3-D, max_speed 5
    (vertical,) = velocity_limit_warnings(spatial)
    assert "MPC_Z_VEL_MAX_DN (1.5 m/s)" in vertical and "MPC_Z_VEL_MAX_UP (3 m/s)" in vertical
