"""The physics: model (3) under the inner loop tracks u + f_i(t) + φ_i(p(t − τ)) (eq. (6))."""

from __future__ import annotations

import bisect
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.mission import parse_mission
from vehicle_sim.dynamics import Dynamics, DynamicsParams, heading_unit
from vehicle_sim.fleet import SimFleet
from vehicle_sim.testing import Gcs, mission_dict

# Case-1-like expressions, eq. (71) and (72) of the paper.
DRIFT = ["t*sin(i*px*pi/8)/(3*(t+1))", "t*cos(i*py*pi/8)/(3*(t+1))", "0.1*sin(t)"]
FAULT = ["(t+2)*cos(t+(i-1)*pi/15)/(6*(t+1))", "(t+2)*sin(t+(i-1)*pi/15)/(6*(t+1))", "0.05"]


def _mission(delay: float, faults: bool = True, **simulation: object):
    sim: dict = {"delay": delay, "velocity_tau": 0.05, "attitude_tau": 0.01, "physics_hz": 500}
    sim.update(simulation)
    if faults:
        sim.update(nonlinearity=DRIFT, fault=FAULT)
    return parse_mission(
        mission_dict(
            [
                ("leader", (0.0, 0.0, 10.0), None),
                ("leader", (6.0, 0.0, 10.0), None),
                ("follower", (3.0, 4.0, 10.0), (3.0, 3.0, 10.0)),
            ],
            [(1, 3), (2, 3)],
            simulation=sim,
        )
    )


def _into_offboard(fleet: SimFleet, gcs: Gcs, ned: tuple[float, float, float]) -> float:
    t = 0.0
    while t < 1.0:
        fleet.advance(t)
        gcs.setpoint_velocity(*ned, t)
        t = round(t + 0.05, 6)
    fleet.advance(t)
    ack = gcs.command(mavlink2.MAV_CMD_DO_SET_MODE, 129, 6, 0, now=t)
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_ACCEPTED
    return t


@pytest.mark.parametrize("delay", [0.0, 0.5])
def test_velocity_matches_command_plus_fault_plus_delayed_drift(delay: float) -> None:
    mission = _mission(delay)
    fleet = SimFleet(mission, spawn="air")
    gcs = Gcs(fleet.vehicle(3))
    u_ned = (0.8, -0.6, -0.3)  # north, east, down
    u_enu = np.array([-0.6, 0.8, 0.3])
    t = _into_offboard(fleet, gcs, u_ned)
    drift, fault = mission.simulation.drift(), mission.simulation.actuator_fault()
    assert drift is not None and fault is not None
    dt = fleet.params.dt
    k = fleet.index[3]
    history: list[tuple[float, np.ndarray]] = []
    errors, undelayed_errors = [], []
    end = t + 3.0
    steps = 0
    while t < end:
        t = round(t + dt, 9)
        if round(t / 0.05) * 0.05 == pytest.approx(t, abs=1e-9):
            gcs.setpoint_velocity(*u_ned, t)  # MAVSDK-like 20 Hz stream
        step_start = fleet.t
        history.append((step_start, fleet.position_enu(3)))
        fleet.advance(t)
        steps += 1
        if t < end - 2.0 or steps % 10:  # let the inner loop settle; sample every 10th step
            continue
        # The step from step_start used phi at p(step_start - tau) (p(0) before the start).
        s = step_start - delay
        delayed = history[0][1] if s < history[0][0] else _interp(history, s)
        ids = np.array([3.0])
        expected = (
            u_enu
            + fault(step_start, ids, delayed[None, :])[0]
            + drift(step_start, ids, delayed[None, :])[0]
        )
        measured = fleet.velocity_enu(3)
        errors.append(np.abs(measured - expected).max())
        now_p = history[-1][1]
        undelayed = (
            u_enu + fault(step_start, ids, now_p[None])[0] + drift(step_start, ids, now_p[None])[0]
        )
        undelayed_errors.append(np.abs(measured - undelayed).max())
    # The residual is the inner loop's lag on a fault that changes in time (tau_v * |f'|).
    assert max(errors) < 0.02, max(errors)
    assert fleet.vehicle(3).mode_name == "Offboard"
    np.testing.assert_allclose(
        fleet.dynamics.fault_applied[k],
        fault(t, np.array([3.0]), fleet.position_enu(3)[None])[0],
        atol=0.01,
    )
    if delay:
        # The delay is really there: the delay-free formula does not fit.
        assert max(undelayed_errors) > 0.05


def _interp(history: list[tuple[float, np.ndarray]], s: float) -> np.ndarray:
    j = bisect.bisect_left(history, s, key=lambda h: h[0])
    j = min(max(j, 1), len(history) - 1)
    (t0, p0), (t1, p1) = history[j - 1], history[j]
    a = (s - t0) / (t1 - t0)
    return p0 + a * (p1 - p0)


def test_without_faults_and_drift_the_vehicle_flies_the_command() -> None:
    fleet = SimFleet(_mission(0.0, faults=False), spawn="air")
    gcs = Gcs(fleet.vehicle(3))
    t = _into_offboard(fleet, gcs, (1.0, 2.0, -0.5))
    while t < 3.0:
        t = round(t + 0.05, 6)
        gcs.setpoint_velocity(1.0, 2.0, -0.5, t)
        fleet.advance(t)
    np.testing.assert_allclose(fleet.velocity_enu(3), [2.0, 1.0, 0.5], atol=1e-3)
    # Leaders are never perturbed, even in a mission with faults.
    faulty = SimFleet(_mission(0.0), spawn="air")
    faulty.advance(2.0)
    assert np.all(faulty.dynamics.fault_applied[:2] == 0.0) and np.all(
        faulty.dynamics.drift_applied[:2] == 0.0
    )
    assert np.any(faulty.dynamics.fault_applied[2] != 0.0)


def _dynamics(p0: list[list[float]], **kw: float) -> Dynamics:
    params = DynamicsParams(**{"velocity_tau": 0.1, "attitude_tau": 0.02, **kw})  # type: ignore[arg-type]
    n = len(p0)
    return Dynamics(params, np.arange(1, n + 1), np.zeros(n, bool), np.array(p0, float))


def test_inner_loop_is_a_first_order_lag_with_velocity_tau() -> None:
    dyn = _dynamics([[0.0, 0.0, 10.0]])
    w = np.array([[3.0, 0.0, 0.0]])  # along the initial heading (+x)
    armed = np.ones(1, bool)
    t = 0.0
    while t < 0.1 - 1e-9:  # one time constant
        dyn.step(t, w, armed)
        t += dyn.params.dt
    speed = np.linalg.norm(dyn.velocity[0])
    assert abs(speed - (1.0 - math.exp(-1.0)) * 3.0) < 0.02
    # A 90-degree turn is paced by max_rate (6 rad/s: pi/2 in 0.26 s), then settles.
    w = np.array([[0.0, 3.0, 0.0]])
    for _ in range(round(1.2 / dyn.params.dt)):
        dyn.step(t, w, armed)
        t += dyn.params.dt
    np.testing.assert_allclose(dyn.velocity[0], w[0], atol=1e-3)
    np.testing.assert_allclose(heading_unit(dyn.chi, dyn.gamma)[0], [0.0, 1.0, 0.0], atol=1e-4)


def test_reversal_flies_backwards_without_a_singularity_at_zero_speed() -> None:
    dyn = _dynamics([[0.0, 0.0, 10.0]])
    armed = np.ones(1, bool)
    t = 0.0
    for w in ([2.0, 0.0, 0.0], [-2.0, 0.0, 0.0]):
        for _ in range(round(3.0 / dyn.params.dt)):
            dyn.step(t, np.array([w]), armed)
            t += dyn.params.dt
            assert np.all(np.isfinite(dyn.velocity)) and abs(dyn.speed[0]) <= 15.0
        np.testing.assert_allclose(dyn.velocity[0], w, atol=1e-6)
    assert dyn.speed[0] < 0  # same heading, negative v: flying backwards
    assert abs(dyn.gamma[0]) < 1e-9


def test_speed_and_rate_limits_hold() -> None:
    dyn = _dynamics([[0.0, 0.0, 10.0]], max_speed=4.0, max_rate=1.0)
    armed = np.ones(1, bool)
    t = 0.0
    previous = (dyn.chi.copy(), dyn.gamma.copy())
    for _ in range(round(6.0 / dyn.params.dt)):
        dyn.step(t, np.array([[0.0, 30.0, 30.0]]), armed)
        t += dyn.params.dt
        assert np.linalg.norm(dyn.velocity[0]) <= 4.0 + 1e-9
        rate = max(
            abs(dyn.chi[0] - previous[0][0]),
            abs(math.remainder(dyn.gamma[0] - previous[1][0], 2 * math.pi)),
        )
        assert rate <= 1.0 * dyn.params.dt + 1e-12
        previous = (dyn.chi.copy(), dyn.gamma.copy())
    np.testing.assert_allclose(np.linalg.norm(dyn.velocity[0]), 4.0, rtol=1e-6)


def test_ground_stops_descent_and_marks_landed() -> None:
    dyn = _dynamics([[0.0, 0.0, 1.0], [5.0, 0.0, 0.0]])
    armed = np.array([True, False])
    t = 0.0
    for _ in range(round(4.0 / dyn.params.dt)):
        dyn.step(t, np.array([[0.5, 0.0, -2.0], [1.0, 1.0, 0.0]]), armed)
        t += dyn.params.dt
        assert np.all(dyn.position[:, 2] >= 0.0)
    assert dyn.landed.all()
    np.testing.assert_allclose(dyn.velocity, 0.0)
    np.testing.assert_allclose(dyn.position[1], [5.0, 0.0, 0.0])  # disarmed on the ground: still
    # A climb demand takes off again.
    for _ in range(round(0.4 / dyn.params.dt)):
        dyn.step(t, np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]), np.array([True, True]))
        t += dyn.params.dt
    assert not dyn.landed.any() and np.all(dyn.position[:, 2] > 0.0)


def test_delay_history_starts_at_the_initial_position() -> None:
    dyn = _dynamics([[1.0, 2.0, 3.0]], delay=0.1)
    armed = np.ones(1, bool)
    t = 0.0
    for _ in range(round(0.08 / dyn.params.dt)):  # 0.08 s < tau
        dyn.step(t, np.array([[5.0, 0.0, 0.0]]), armed)
        t += dyn.params.dt
    np.testing.assert_allclose(dyn.delayed_position()[0], [1.0, 2.0, 3.0])
    for _ in range(round(0.04 / dyn.params.dt)):
        dyn.step(t, np.array([[5.0, 0.0, 0.0]]), armed)
        t += dyn.params.dt
    assert dyn.delayed_position()[0, 0] > 1.0


def test_two_dimensional_mission_flies_level_at_its_altitude_with_planar_faults() -> None:
    mission = parse_mission(
        mission_dict(
            [
                ("leader", (0.0, 0.0), None),
                ("leader", (6.0, 0.0), None),
                ("follower", (3.0, 4.0), (3.0, 3.0)),
            ],
            [(1, 3), (2, 3)],
            simulation={"nonlinearity": DRIFT[:2], "fault": FAULT[:2]},
        )
    )
    fleet = SimFleet(mission, spawn="air")
    fleet.advance(3.0)
    k = fleet.index[3]
    assert fleet.dynamics.fault_applied[k, 2] == 0.0 and np.any(
        fleet.dynamics.fault_applied[k, :2] != 0.0
    )
    assert abs(fleet.position_enu(3)[2] - 5.0) < 1e-9  # mission altitude, untouched by 2D faults
    # Hold is a P-controller: the follower sits off its point by about (f + φ) / gain.
    offset = np.linalg.norm(fleet.position_enu(3)[:2] - [3.0, 3.0])
    assert 0.05 < offset < 1.0


def test_a_mission_asking_for_the_px4_model_flies_its_setpoints_with_px4s_response():
    # Through the PX4 personality's bytes: SET_POSITION_TARGET_LOCAL_NED in, LOCAL_POSITION_NED
    # out; the velocity reaches 63 % of a 1 m/s step after about 0.65 s, not model (3)'s 0.1 s.
    reached = {}
    for model in ("paper", "px4"):
        fleet = SimFleet(_mission(0.0, faults=False, vehicle_model=model), spawn="air")
        gcs = Gcs(fleet.vehicle(3))
        t = 0.0
        while t < 1.0:  # stream zero velocity, then OFFBOARD
            fleet.advance(t)
            gcs.setpoint_velocity(0.0, 0.0, 0.0, t)
            t = round(t + 0.02, 6)
        fleet.advance(t)
        ack = gcs.command(mavlink2.MAV_CMD_DO_SET_MODE, 129, 6, 0, now=t)
        assert ack is not None and ack.result == mavlink2.MAV_RESULT_ACCEPTED
        start = t
        while t < start + 3.0 and model not in reached:
            t = round(t + 0.02, 6)
            gcs.setpoint_velocity(1.0, 0.0, 0.0, t)  # north 1 m/s
            fleet.advance(t)
            north = [m.vx for m in gcs.drain(t) if m.get_type() == "LOCAL_POSITION_NED"]
            if north and north[-1] >= 1.0 - math.exp(-1.0):
                reached[model] = t - start
    assert reached["paper"] < 0.25, reached
    assert 0.45 < reached["px4"] < 0.95, reached
