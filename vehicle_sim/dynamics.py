"""The vehicles' physics: model (3) under an inner feedback-linearising loop, vectorised.

Everything here is in ENU (x east, y north, z up, metres, seconds), arrays ``(N, 3)``
for N vehicles; the MAVLink personality converts to NED at its edge.

The paper's kinematics (3), per vehicle::

    p_x' = v cos(chi) cos(gamma)
    p_y' = v cos(chi) sin(gamma)
    p_z' = v sin(chi)
    chi' = omega_chi,   gamma' = omega_gamma

``chi`` is the flight-path elevation and ``gamma`` the azimuth of the velocity (the
paper calls them "yaw and pitch"; what matters is that they orient the velocity).

The inner loop (Remark 1, the "low-level feedback linearisation controller") receives
the commanded velocity *with the actuator fault added*, ``w = u + f_i(t)`` (eq. (5)),
and makes ``v e(chi, gamma)`` follow ``w`` as a first-order lag:

1. a reference velocity ``r`` follows ``w``: ``r' = (w - r) / velocity_tau``
   (discretised exactly, so any step is stable);
2. the attitude ``(chi, gamma)`` turns toward the direction of ``r`` with time constant
   ``attitude_tau`` (faster than translation, Remark 1), each rate clipped to ``max_rate``;
3. the speed is the projection ``v = r . e(chi, gamma)``, clipped to ``vehicle_max_speed``.

Once the attitude has settled, ``v e = r`` exactly, so the closed loop is the first-order
system of (4) with a lag ``velocity_tau``. Then the unknown drift is added to the
translational rate: ``p' = v e + phi_i(t, p_i(t - tau))`` (eq. (4)/(6) with the delay of
section III-B). With the lag removed this is exactly (6): ``p' = u + f + phi``.

With ``model = "px4"`` steps 1-3 are replaced by PX4's multicopter velocity controller and
airframe (:mod:`vehicle_sim.multicopter`): a PID on the velocity error, tilt and thrust
limits, an attitude lag. It feeds back the velocity over the ground, drift included, as
PX4's estimator measures it; faults, drift and delay act as below.

The v = 0 singularity. Exact feedback linearisation of (3) solves
``omega = a_perp / v`` and blows up at v = 0. A multirotor has no such problem: it can fly
backwards. So ``v`` is signed, and the attitude always steers toward whichever of
``+r`` and ``-r`` is within 90 degrees of the current heading (``v < 0`` means flying
backwards along ``e``); while ``|r|`` is below ``1e-3`` m/s the attitude is held still
(``omega = 0``), and when ``r`` is vertical the azimuth ``gamma`` is held. Nothing divides
by ``v``.

The ground is the plane z = 0: positions never go below it; a vehicle on the ground
whose demand does not point up is *landed*: it does not move, and its reference velocity
is reset, so nothing winds up while it sits there.

Faults and drift act on followers only: the paper's (4)-(6) is written for
``i in V_f``; leaders fly the clean model. They act only while a vehicle is armed and
airborne (a disarmed or landed vehicle has no actuator to be biased and sits on the
ground), and either can be absent (a mission without ``nonlinearity``/``fault``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from vehicle_sim.multicopter import MulticopterGains, MulticopterVelocityLoop

__all__ = [
    "Dynamics",
    "DynamicsParams",
    "PositionLimits",
    "VectorField",
    "heading_unit",
    "model3",
    "position_control",
]

#: Below this reference speed the attitude is held (m/s): the direction is undefined.
_MIN_DIRECTION = 1e-3
#: Below this horizontal component the azimuth gamma is held (unit vector component).
_MIN_HORIZONTAL = 1e-6
#: Disarmed in the air: no thrust; we let it sink at this speed (m/s) instead of falling.
DISARMED_SINK_SPEED = 5.0


#: ``(t, ids (n,), p (n, d)) -> (n, d)``: the mission's φ_i or f_i.
VectorField = Callable[[float, np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True, slots=True)
class DynamicsParams:
    """Constants of the vehicles' physics (from ``mission.simulation``).

    Parameters
    ----------
    velocity_tau : float
        Time constant of the velocity lag, s.
    attitude_tau : float
        Time constant of the attitude (chi, gamma) tracking, s.
    max_speed : float
        Airframe speed limit on ``|v|`` and on ``|w|``, m/s.
    max_rate : float
        Limit on ``|omega_chi|`` and ``|omega_gamma|``, rad/s.
    physics_hz : float
        Fixed physics step rate, Hz.
    delay : float
        τ of φ_i(p_i(t − τ)), s.
    dimension : int
        The mission's dimension d (2 or 3): φ and f have d components, z is 0 in 2D.
    model : "paper" or "px4"
        The inner loop: the paper's first-order lag under model (3), or PX4's multicopter
        velocity controller and airframe (:mod:`vehicle_sim.multicopter`, ``multicopter``
        its gains).
    """

    velocity_tau: float = 0.1
    attitude_tau: float = 0.02
    max_speed: float = 15.0
    max_rate: float = 6.0
    physics_hz: float = 250.0
    delay: float = 0.0
    dimension: int = 3
    model: Literal["paper", "px4"] = "paper"
    multicopter: MulticopterGains = field(default_factory=MulticopterGains)

    @property
    def dt(self) -> float:
        return 1.0 / self.physics_hz


def heading_unit(chi: np.ndarray, gamma: np.ndarray) -> np.ndarray:
    """Unit vector ``e(chi, gamma)`` of model (3), ``(N,) x (N,) -> (N, 3)``."""
    c = np.cos(chi)
    return np.stack([c * np.cos(gamma), c * np.sin(gamma), np.sin(chi)], axis=-1)


def model3(v: np.ndarray, chi: np.ndarray, gamma: np.ndarray) -> np.ndarray:
    """Translational rates of model (3): ``p' = v e(chi, gamma)``, shapes ``(N,) -> (N, 3)``."""
    return v[..., None] * heading_unit(chi, gamma)


@dataclass(frozen=True, slots=True)
class PositionLimits:
    """Speed limits of the position controller (PX4's MPC_* defaults), m/s."""

    gain: float = 1.0  # MPC_XY_P / MPC_Z_P, 1/s
    horizontal: float = 5.0  # MPC_XY_CRUISE
    up: float = 3.0  # MPC_Z_VEL_MAX_UP
    down: float = 1.5  # MPC_Z_VEL_MAX_DN


def position_control(
    p: np.ndarray,
    velocity: np.ndarray,
    target: np.ndarray,
    mask: np.ndarray,
    gain: float | np.ndarray,
    limits: np.ndarray,
) -> np.ndarray:
    """The autopilot's velocity demand: feed-forward plus a P-controller on position.

    ``w = velocity + mask * gain * (target - p)``, then the horizontal norm is clipped to
    ``limits[..., 0]`` and the vertical component to ``[-limits[..., 2], limits[..., 1]]``.

    Parameters
    ----------
    p, velocity, target : (N, 3) or (3,)
        ENU position, feed-forward velocity and position target, m and m/s.
    mask : (N, 3) or (3,)
        1 where an axis is position-controlled, 0 where only the feed-forward applies.
    gain : float or (N,)
        Position gain, 1/s.
    limits : (N, 3) or (3,)
        ``[horizontal, up, down]`` speed limits, m/s (``inf`` for none).

    Returns
    -------
    (N, 3) or (3,) ENU velocity demand, m/s.
    """
    g = np.asarray(gain)[..., None] if np.ndim(gain) else gain
    w = velocity + mask * g * (target - p)
    h = np.hypot(w[..., 0], w[..., 1])
    lim_h = limits[..., 0]
    scale = np.divide(lim_h, h, out=np.ones_like(h), where=h > np.maximum(lim_h, 0.0))
    if (lim_h < 0.0).any():  # a negative limit (an absurd parameter) stops the vehicle
        scale = np.where(lim_h < 0.0, 0.0, scale)
    w[..., 0] *= scale
    w[..., 1] *= scale
    w[..., 2] = np.minimum(np.maximum(w[..., 2], -limits[..., 2]), limits[..., 1])
    return w


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class Dynamics:
    """State and fixed-step integration of N vehicles (model (3) + inner loop + f_i + φ_i).

    State arrays are updated in place so that views handed out (``position[k]`` …) stay
    live. Call :meth:`step` once per physics step.

    Parameters
    ----------
    params : DynamicsParams
        Physics constants.
    ids : (N,) int
        Agent ids (the ``i`` of the mission's expressions).
    followers : (N,) bool
        Which vehicles are followers (faults and drift act on them only).
    p0 : (N, 3)
        Initial ENU positions, m. The delay history is ``p(s) = p(0)`` for ``s < 0``.
    drift : VectorField or None
        φ_i of eq. (4), evaluated at the delayed position; None: no drift.
    fault : VectorField or None
        f_i of eq. (5), added to the command; None: no fault.
    """

    def __init__(
        self,
        params: DynamicsParams,
        ids: np.ndarray,
        followers: np.ndarray,
        p0: np.ndarray,
        drift: VectorField | None = None,
        fault: VectorField | None = None,
    ) -> None:
        self.params = params
        self.ids = np.asarray(ids, dtype=float)
        self.followers = np.asarray(followers, dtype=bool)
        n = self.ids.shape[0]
        self.n = n
        self.drift = drift
        self.fault = fault
        self.position = np.array(p0, dtype=float).reshape(n, 3)
        self.position[:, 2] = np.maximum(self.position[:, 2], 0.0)
        self.velocity = np.zeros((n, 3))  # p' actually flown, ENU m/s
        self.acceleration = np.zeros((n, 3))  # of the reference velocity, for attitude
        self.reference = np.zeros((n, 3))  # r: the lagged command
        self.speed = np.zeros(n)  # v of (3), signed
        self.chi = np.zeros(n)
        self.gamma = np.zeros(n)
        self.landed = self.position[:, 2] <= 0.0
        self.fault_applied = np.zeros((n, 3))  # last f_i, padded to 3D (for tests/logs)
        self.drift_applied = np.zeros((n, 3))  # last φ_i(p(t − τ)), padded to 3D
        dt = params.dt
        self._alpha_v = 1.0 - math.exp(-dt / params.velocity_tau)
        self._alpha_a = 1.0 - math.exp(-dt / params.attitude_tau)
        # Delay line for p(t − τ) at physics rate, linearly interpolated between steps.
        steps = params.delay / dt
        self._k = math.floor(steps)
        self._frac = steps - self._k
        size = self._k + 2
        if size * n * 3 > 50_000_000:
            raise ValueError(
                f"simulation.delay {params.delay} s at {params.physics_hz} Hz for {n} vehicles "
                "needs a history too large to keep in memory"
            )
        self._history = np.broadcast_to(self.position, (size, n, 3)).copy()
        self._head = 0  # slot holding p(t)
        self.t = 0.0
        self.multicopter = (
            MulticopterVelocityLoop(n, params.multicopter, dt) if params.model == "px4" else None
        )

    # ------------------------------------------------------------------ delay line

    def delayed_position(self) -> np.ndarray:
        """p(t − τ) ``(N, 3)``, with p(s) = p(0) for s < 0."""
        size = self._history.shape[0]
        a = self._history[(self._head - self._k) % size]
        if self._frac == 0.0:
            return a
        b = self._history[(self._head - self._k - 1) % size]
        return a + self._frac * (b - a)

    # ------------------------------------------------------------------ one step

    def step(self, t: float, command: np.ndarray, armed: np.ndarray) -> None:
        """Advance every vehicle by one physics step from time ``t``.

        Parameters
        ----------
        t : float
            Simulation time at the start of the step, s.
        command : (N, 3)
            The velocity each autopilot demands (u of (5), before the fault), ENU m/s.
        armed : (N,) bool
            Motors on. Disarmed vehicles sink to the ground and sit there.
        """
        prm = self.params
        dt = prm.dt
        d = prm.dimension
        p = self.position
        w = np.array(command, dtype=float)
        on_ground = p[:, 2] <= 0.0
        airborne = armed & ~(on_ground & (w[:, 2] <= 0.0))
        perturbed = self.followers & airborne
        any_perturbed = bool(perturbed.any())
        # Eq. (5): the fault is added to the command the inner loop receives.
        if self.fault is not None and any_perturbed:
            f = np.asarray(self.fault(t, self.ids, p[:, :d]), dtype=float)
            self.fault_applied[:, :d] = f * perturbed[:, None]
            w += self.fault_applied
        elif self.fault is not None:
            self.fault_applied.fill(0.0)
        if not armed.all():
            w[~armed] = 0.0
            w[~armed & ~on_ground, 2] = -DISARMED_SINK_SPEED
        wx, wy, wz = w[:, 0], w[:, 1], w[:, 2]
        norm2 = wx * wx + wy * wy + wz * wz
        vmax = prm.max_speed
        if (norm2 > vmax * vmax).any():
            w *= np.minimum(1.0, vmax / np.sqrt(np.maximum(norm2, 1e-300)))[:, None]
        ref = self.reference
        r_old = ref.copy()
        pdot = self.velocity
        mc = self.multicopter
        if mc is not None:
            # PX4's velocity loop, fed back the ground velocity its estimator measures.
            pdot[:] = mc.step(w, pdot)
            ref[:] = w
            speed = np.linalg.norm(pdot, axis=1)
        else:
            speed = self._model3(w, vmax, pdot)
        # Eq. (4)/(6): the unknown drift, at the delayed position.
        if self.drift is not None and any_perturbed:
            delayed = self.delayed_position()
            phi = np.asarray(self.drift(t, self.ids, delayed[:, :d]), dtype=float)
            self.drift_applied[:, :d] = phi * perturbed[:, None]
            pdot += self.drift_applied
        elif self.drift is not None:
            self.drift_applied.fill(0.0)
        # The ground: landed vehicles stay put, nothing goes below z = 0.
        landed = on_ground & ~airborne
        if landed.any():
            pdot[landed] = 0.0
            ref[landed] = 0.0
            speed[landed] = 0.0
            if mc is not None:
                mc.rest(landed)
        self.speed = speed
        p += pdot * dt
        below = p[:, 2] < 0.0
        if below.any():
            p[below, 2] = 0.0
            pdot[below, 2] = np.maximum(pdot[below, 2], 0.0)
            ref[below, 2] = np.maximum(ref[below, 2], 0.0)
            if mc is not None:
                mc.floor(below)
            landed = landed | below
        if mc is not None:
            self.acceleration[:] = mc.acceleration
        else:
            np.subtract(ref, r_old, out=self.acceleration)
            self.acceleration *= 1.0 / dt
        self.landed[:] = landed
        self.t = t + dt
        size = self._history.shape[0]
        self._head = (self._head + 1) % size
        self._history[self._head] = p

    def _model3(self, w: np.ndarray, vmax: float, pdot: np.ndarray) -> np.ndarray:
        """Steps 1-3 of the module's docstring: the reference velocity lags ``w`` ``(N, 3)``,
        the attitude turns toward it, and ``pdot`` ``(N, 3)`` is set to the speed along the
        new heading (model (3)); returns the signed speeds ``(N,)``."""
        dt = self.params.dt
        # 1. reference velocity: first-order lag (exact discretisation).
        ref = self.reference
        ref += self._alpha_v * (w - ref)
        rx, ry, rz = ref[:, 0], ref[:, 1], ref[:, 2]
        # 2. attitude toward +r or -r, whichever is within 90 degrees of e(chi, gamma).
        chi, gamma = self.chi, self.gamma
        cc, sc, cg, sg = np.cos(chi), np.sin(chi), np.cos(gamma), np.sin(gamma)
        sign = np.where(rx * cc * cg + ry * cc * sg + rz * sc < 0.0, -1.0, 1.0)
        rh = np.hypot(rx, ry)
        rn = np.hypot(rh, rz)
        steer = rn > _MIN_DIRECTION
        chi_d = np.arctan2(sign * rz, rh)  # = asin of the unit direction's z, in [-pi/2, pi/2]
        gamma_d = np.where(rh > _MIN_HORIZONTAL * rn, np.arctan2(sign * ry, sign * rx), gamma)
        gain = self._alpha_a / dt
        rate = self.params.max_rate
        omega_chi = np.minimum(np.maximum(gain * (chi_d - chi), -rate), rate) * steer
        omega_gamma = np.minimum(np.maximum(gain * _wrap(gamma_d - gamma), -rate), rate) * steer
        chi += omega_chi * dt
        gamma += omega_gamma * dt
        self.gamma = gamma = _wrap(gamma)
        # 3. speed along the new heading; model (3).
        cc, sc, cg, sg = np.cos(chi), np.sin(chi), np.cos(gamma), np.sin(gamma)
        ex, ey, ez = cc * cg, cc * sg, sc
        speed = np.minimum(np.maximum(rx * ex + ry * ey + rz * ez, -vmax), vmax)
        pdot[:, 0] = speed * ex
        pdot[:, 1] = speed * ey
        pdot[:, 2] = speed * ez
        return speed
