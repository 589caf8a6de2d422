"""Each vehicle's local frame in the mission frame: exact against pymap3d's geodesy."""

from __future__ import annotations

import numpy as np
import pymap3d
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_bearing.fleet.origins import FleetFrames, Geodetic, LocalFrame

MISSION = Geodetic(47.397742, 8.545594, 488.0)  # PX4 SITL's default home
offset = st.floats(-0.01, 0.01)  # degrees: about a kilometre


def enu(q: Geodetic, about: Geodetic) -> np.ndarray:
    return np.array(pymap3d.geodetic2enu(q.lat, q.lon, q.alt, about.lat, about.lon, about.alt))


@settings(max_examples=100, deadline=None)
@given(
    dv=st.tuples(offset, offset, st.floats(-20, 20)),
    dq=st.tuples(offset, offset, st.floats(-50, 150)),
)
def test_a_point_of_a_vehicles_frame_is_where_geodesy_puts_it_in_the_mission_frame(dv, dq):
    vehicle = Geodetic(MISSION.lat + dv[0], MISSION.lon + dv[1], MISSION.alt + dv[2])
    point = Geodetic(vehicle.lat + dq[0], vehicle.lon + dq[1], vehicle.alt + dq[2])
    frame = LocalFrame.between(vehicle, MISSION)
    local, mission = enu(point, vehicle), enu(point, MISSION)
    np.testing.assert_allclose(frame.to_mission(local), mission, atol=1e-6)
    np.testing.assert_allclose(frame.to_local(mission), local, atol=1e-6)
    np.testing.assert_allclose(frame.A @ frame.A.T, np.eye(3), atol=1e-12)  # a rotation
    # A velocity turns with the axes and does not move with the origin.
    v = np.array([1.0, -2.0, 0.5])
    np.testing.assert_allclose(frame.velocity_to_local(frame.velocity_to_mission(v)), v)
    np.testing.assert_allclose(np.linalg.norm(frame.velocity_to_mission(v)), np.linalg.norm(v))


def test_the_vehicle_origin_is_b_and_a_shared_frame_changes_nothing():
    vehicle = Geodetic(MISSION.lat + 0.001, MISSION.lon - 0.002, MISSION.alt + 3.0)
    frame = LocalFrame.between(vehicle, MISSION)
    np.testing.assert_allclose(frame.to_mission(np.zeros(3)), enu(vehicle, MISSION), atol=1e-9)
    same = LocalFrame.between(MISSION, MISSION)
    np.testing.assert_allclose(same.A, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(same.b, 0.0, atol=1e-9)
    p = np.array([[1.0, 2.0, 3.0], [-4.0, 5.0, -6.0]])
    np.testing.assert_array_equal(LocalFrame.identity().to_mission(p), p)


def test_gps_global_origin_fields_are_degrees_e7_and_millimetres():
    o = Geodetic.from_mavlink(473977420, 85455940, 488000)
    assert (round(o.lat, 7), round(o.lon, 7), o.alt) == (47.397742, 8.545594, 488.0)


def test_a_fleets_frames_map_each_row_by_its_own_origin_and_unknown_rows_to_nan():
    vehicles = [
        Geodetic(MISSION.lat + 0.0003 * k, MISSION.lon - 0.0002 * k, MISSION.alt) for k in range(3)
    ]
    frames = FleetFrames(3, MISSION, shared=False)
    for k in (0, 2):
        frames.set(k, vehicles[k])
    local = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [-7.0, 8.0, 9.0]])
    mission = frames.to_mission(local)
    for k in (0, 2):
        expected = LocalFrame.between(vehicles[k], MISSION).to_mission(local[k])
        np.testing.assert_allclose(mission[k], expected, atol=1e-9)
    assert np.isnan(mission[1]).all() and np.isnan(frames.velocity_to_mission(local)[1]).all()
    rows = np.array([0, 2])
    np.testing.assert_allclose(frames.to_local(rows, mission[rows]), local[rows], atol=1e-9)
    v = frames.velocity_to_mission(local)
    np.testing.assert_allclose(frames.velocity_to_local(rows, v[rows]), local[rows], atol=1e-12)
    shared = FleetFrames(3, MISSION, shared=True)
    shared.set(1, vehicles[1])  # a shared frame ignores where the vehicle says it is
    np.testing.assert_array_equal(shared.to_mission(local), local)
