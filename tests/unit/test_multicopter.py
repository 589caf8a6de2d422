"""PX4's multicopter velocity response in vehicle-sim (PositionControl.cpp's velocity loop)."""

from __future__ import annotations

import math

import numpy as np

from vehicle_sim.dynamics import Dynamics, DynamicsParams
from vehicle_sim.multicopter import GRAVITY, MulticopterGains, MulticopterVelocityLoop

#: vehicle-sim's physics step, s.
DT = DynamicsParams().dt


def _fly(setpoint, seconds: float, drift=(0.0, 0.0, 0.0)):
    loop = MulticopterVelocityLoop(1, MulticopterGains(), DT)
    ground = np.zeros((1, 3))
    trace = []
    for _ in range(round(seconds / DT)):
        ground = loop.step(np.array([setpoint], dtype=float), ground) + np.array([drift])
        trace.append((ground[0].copy(), loop.acceleration[0].copy()))
    return loop, trace


def test_a_horizontal_step_settles_in_about_two_thirds_of_a_second_not_a_tenth():
    _, trace = _fly((1.0, 0.0, 0.0), 10.0)
    vx = np.array([v[0] for v, _ in trace])
    t63 = (np.argmax(vx >= 1.0 - math.exp(-1.0)) + 1) * DT
    assert 0.4 < t63 < 0.9, t63  # model (3)'s default lag is 0.1 s
    assert vx.max() < 1.2  # PX4's D term keeps the overshoot small
    assert abs(vx[-1] - 1.0) < 0.03


def test_the_tilt_limit_bounds_the_horizontal_acceleration():
    _, trace = _fly((12.0, 0.0, 0.0), 3.0)
    a_xy = max(math.hypot(a[0], a[1]) for _, a in trace)
    # MPC_TILTMAX_AIR 45 deg at hover thrust: g tan(45 deg), a little more with excess thrust.
    assert GRAVITY * 0.9 < a_xy < GRAVITY * 1.1, a_xy


def test_hover_holds_altitude_and_a_climb_takes_the_vertical_gains():
    _, trace = _fly((0.0, 0.0, 0.0), 2.0)
    assert max(abs(v[2]) for v, _ in trace) < 1e-9
    _, trace = _fly((0.0, 0.0, 2.0), 6.0)
    vz = np.array([v[2] for v, _ in trace])
    assert abs(vz[-1] - 2.0) < 0.05 and vz.max() < 2.4


def test_the_integrator_works_the_ground_velocity_back_to_the_setpoint_against_drift():
    _, trace = _fly((0.0, 0.0, 0.0), 40.0, drift=(0.5, 0.0, 0.0))
    assert abs(trace[-1][0][0]) < 0.01  # PX4 measures ground velocity and rejects the drift


def test_dynamics_with_the_px4_model_lands_and_rests_without_winding_up():
    params = DynamicsParams(model="px4", dimension=2)
    dyn = Dynamics(params, np.array([1]), np.array([False]), np.zeros((1, 3)))
    armed = np.array([True])
    for k in range(round(1.0 / DT)):  # 1 s on the ground asked to go down: it stays put
        dyn.step(k * DT, np.array([[0.0, 0.0, -1.0]]), armed)
    assert dyn.position[0, 2] == 0.0 and dyn.multicopter is not None
    assert not dyn.multicopter.integral.any()
    for k in range(round(3.0 / DT)):  # then 3 s asked to climb at 1 m/s
        dyn.step(1.0 + k * DT, np.array([[0.0, 0.0, 1.0]]), armed)
    assert 2.0 < dyn.position[0, 2] < 3.2
    assert abs(dyn.velocity[0, 2] - 1.0) < 0.1
