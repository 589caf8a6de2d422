"""PX4's multicopter velocity response, vectorised: what a velocity setpoint becomes on PX4.

The paper's model (3) follows a velocity command after a short first-order lag. A PX4
multicopter does not: ``mc_pos_control`` turns the velocity error into an acceleration
setpoint with a PID, that acceleration into a tilted thrust vector under PX4's tilt and
thrust limits, and the attitude controller tilts the airframe toward it after a lag. With
PX4's default gains the horizontal velocity settles in about a second, several times slower
than model (3)'s 0.1 s lag. This module follows ``PositionControl.cpp``
(``_velocityControl``, ``_accelerationControl``) and the gains and limits of
``multicopter_position_control_gain_params.c`` and ``mc_pos_control_params.c``; the
attitude loop (``mc_att_control``, ``MC_ROLL_P``/``MC_PITCH_P``) is a first-order lag of the
thrust vector's horizontal part, and the motors one of its vertical part.

Everything is ENU (x east, y north, z up), arrays ``(N, 3)``. Thrust is in PX4's normalised
units: ``hover_thrust`` along +z holds the vehicle, ``thrust / hover_thrust * g`` is the
specific force. The velocity the controller feeds back is the vehicle's velocity over the
ground, as PX4's estimator measures it, so PX4's integrator works against any drift.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["GRAVITY", "MulticopterGains", "MulticopterVelocityLoop"]

#: CONSTANTS_ONE_G, m/s².
GRAVITY = 9.80665


@dataclass(frozen=True, slots=True)
class MulticopterGains:
    """PX4's defaults (main, 2026), each named after its parameter."""

    xy_p: float = 1.8  # MPC_XY_VEL_P_ACC, (m/s²) per (m/s)
    xy_i: float = 0.4  # MPC_XY_VEL_I_ACC, (m/s²) per m
    xy_d: float = 0.2  # MPC_XY_VEL_D_ACC, (m/s²) per (m/s²)
    z_p: float = 4.0  # MPC_Z_VEL_P_ACC
    z_i: float = 2.0  # MPC_Z_VEL_I_ACC
    z_d: float = 0.0  # MPC_Z_VEL_D_ACC
    tilt_max_deg: float = 45.0  # MPC_TILTMAX_AIR
    hover_thrust: float = 0.5  # MPC_THR_HOVER
    thrust_min: float = 0.12  # MPC_THR_MIN
    thrust_max: float = 1.0  # MPC_THR_MAX
    thrust_xy_margin: float = 0.3  # MPC_THR_XY_MARG
    attitude_p: float = 6.5  # MC_ROLL_P = MC_PITCH_P, 1/s: the tilt's time constant is 1/this
    motor_tau: float = 0.03  # s: the collective thrust's response (the airframe's, not a param)


class MulticopterVelocityLoop:
    """State and one fixed step of N PX4 velocity loops and their airframes.

    ``velocity`` ``(N, 3)`` is each airframe's own velocity (relative to the air it flies
    in); what the vehicle moves over the ground adds the drift, outside this class.
    """

    def __init__(self, n: int, gains: MulticopterGains, dt: float) -> None:
        self.gains = gains
        self.dt = dt
        self.velocity = np.zeros((n, 3))
        self.acceleration = np.zeros((n, 3))  # the airframe's, m/s²
        self.integral = np.zeros((n, 3))  # _vel_int, m/s²
        self.thrust = np.zeros((n, 3))  # the thrust vector the airframe produces
        self.thrust[:, 2] = gains.hover_thrust
        self._p = np.array([gains.xy_p, gains.xy_p, gains.z_p])
        self._i = np.array([gains.xy_i, gains.xy_i, gains.z_i])
        self._d = np.array([gains.xy_d, gains.xy_d, gains.z_d])
        self._tilt_cos = math.cos(math.radians(gains.tilt_max_deg))
        lag = np.array([1.0 / gains.attitude_p, 1.0 / gains.attitude_p, gains.motor_tau])
        self._alpha = 1.0 - np.exp(-dt / lag)

    def step(self, setpoint: np.ndarray, measured: np.ndarray) -> np.ndarray:
        """One step: the velocity setpoints ``(N, 3)`` and the measured ground velocities
        ``(N, 3)`` in, the airframes' new velocities ``(N, 3)`` out (a live array)."""
        g = self.gains
        hover = g.hover_thrust
        error = setpoint - measured
        acc_sp = error * self._p + self.integral - self.acceleration * self._d
        thrust = self._thrust_setpoint(acc_sp)
        # Vertical anti-windup: no integration that would push a saturated thrust further.
        stuck = ((thrust[:, 2] <= g.thrust_min) & (error[:, 2] <= 0.0)) | (
            (thrust[:, 2] >= g.thrust_max) & (error[:, 2] >= 0.0)
        )
        error[stuck, 2] = 0.0
        # Vertical first, keeping a horizontal margin; then what is left for the horizontal.
        xy = np.hypot(thrust[:, 0], thrust[:, 1])
        kept = np.minimum(xy, g.thrust_xy_margin)
        thrust[:, 2] = np.minimum(thrust[:, 2], np.sqrt(g.thrust_max**2 - kept**2))
        xy_max = np.sqrt(np.maximum(g.thrust_max**2 - thrust[:, 2] ** 2, 0.0))
        over = xy > xy_max
        if over.any():
            scale = xy_max[over] / xy[over]
            thrust[over, 0] *= scale
            thrust[over, 1] *= scale
        # Tracking anti-windup on the horizontal: the saturated part unwinds the integrator.
        acc_limited = thrust[:, :2] * (GRAVITY / hover)
        error[:, :2] -= (2.0 / g.xy_p) * (acc_sp[:, :2] - acc_limited)
        self.integral += error * self._i * self.dt
        np.clip(self.integral[:, 2], -GRAVITY, GRAVITY, out=self.integral[:, 2])
        # The airframe: attitude and motors follow the thrust setpoint; gravity pulls.
        self.thrust += self._alpha * (thrust - self.thrust)
        np.multiply(self.thrust, GRAVITY / hover, out=self.acceleration)
        self.acceleration[:, 2] -= GRAVITY
        self.velocity += self.acceleration * self.dt
        return self.velocity

    def _thrust_setpoint(self, acc_sp: np.ndarray) -> np.ndarray:
        """``_accelerationControl``: tilt toward the horizontal acceleration (limited to
        MPC_TILTMAX_AIR), the collective thrust scaled so hover thrust holds gravity."""
        g = self.gains
        body = np.empty_like(acc_sp)
        body[:, 0] = acc_sp[:, 0]
        body[:, 1] = acc_sp[:, 1]
        body[:, 2] = GRAVITY
        body /= np.linalg.norm(body, axis=1)[:, None]
        steep = body[:, 2] < self._tilt_cos
        if steep.any():
            h = np.hypot(body[steep, 0], body[steep, 1])
            sin_max = math.sqrt(1.0 - self._tilt_cos**2)
            body[steep, 0] *= sin_max / h
            body[steep, 1] *= sin_max / h
            body[steep, 2] = self._tilt_cos
        collective = (acc_sp[:, 2] * (g.hover_thrust / GRAVITY) + g.hover_thrust) / body[:, 2]
        collective = np.maximum(collective, g.thrust_min)
        return body * collective[:, None]

    def rest(self, mask: np.ndarray) -> None:
        """The vehicles of ``mask`` sit on the ground (or are disarmed): nothing moves and
        nothing winds up."""
        self.velocity[mask] = 0.0
        self.acceleration[mask] = 0.0
        self.integral[mask] = 0.0
        self.thrust[mask] = (0.0, 0.0, self.gains.hover_thrust)

    def floor(self, mask: np.ndarray) -> None:
        """The vehicles of ``mask`` touched the ground: no velocity into it."""
        self.velocity[mask, 2] = np.maximum(self.velocity[mask, 2], 0.0)
