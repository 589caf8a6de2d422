"""Latency prediction: where each follower is when the next command reaches it.

Over a link with one-way latency L, a LOCAL_POSITION_NED that arrives now describes the
vehicle L ago, and the setpoint sent now acts L from now. Bearings measured from the
telemetry as it is steer a loop with 2L of dead time on top of the vehicle's velocity lag,
and at 50 Hz with L = 50 ms that leaves case 3 near 1 m instead of 0.1 m
(docs/operations.md, "Link latency: prediction and the integral term"). This module
removes the dead time the way a Smith predictor does: it replays the commands already
sent, each delayed by L, through a model of the vehicle's velocity response (a
first-order lag ``velocity_lag``, the model the sampled-loop rule of
:mod:`gcs_bearing.control.sampled` assumes) from the telemetry sample to the instant the
next command arrives.

Arrays, for n vehicles and K remembered ticks: positions and velocities ``(n, 3)`` ENU
(m, m/s), times ``(n,)`` and ``(K,)`` on the coordinator's clock (s), commands
``(K, n, 3)`` ENU m/s with NaN rows for ticks on which the vehicle was not flown by
velocity (holding, before forming): over those the model keeps the velocity it has.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

__all__ = ["CommandHistory", "predict"]

#: Sub-steps of one prediction at most (the horizon is a few control periods).
MAX_STEPS = 400


class CommandHistory:
    """The velocity commands sent to n vehicles on the latest ``size`` ticks (a ring)."""

    def __init__(self, n: int, size: int) -> None:
        if size < 2:
            raise ValueError(f"a command history needs at least 2 ticks, got {size}")
        self.times = np.full(size, -np.inf)
        self.commands = np.full((size, n, 3), np.nan)
        self._next = 0

    def record(self, now: float, commands: NDArray[np.float64] | None) -> None:
        """The commands ``(n, 3)`` sent at ``now`` (None: none was a velocity command)."""
        k = self._next
        self.times[k] = now
        self.commands[k] = np.nan if commands is None else commands
        self._next = (k + 1) % len(self.times)

    def ordered(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Times ``(K,)`` ascending and their commands ``(K, n, 3)``."""
        order = np.roll(np.arange(len(self.times)), -self._next)
        return self.times[order], self.commands[order]

    def clear(self) -> None:
        self.times[:] = -np.inf
        self.commands[:] = np.nan


def predict(
    p: NDArray[np.float64],
    v: NDArray[np.float64],
    t_sample: NDArray[np.float64],
    t_end: float | NDArray[np.float64],
    latency: NDArray[np.float64],
    times: NDArray[np.float64],
    commands: NDArray[np.float64],
    *,
    velocity_lag: float,
    step: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Positions and velocities ``(n, 3)`` at ``t_end``, from samples taken at ``t_sample``.

    Between the two, the command acting on vehicle i at time t is the latest one sent at
    or before ``t - latency[i]``; the velocity follows it with the lag ``velocity_lag``,
    integrated exactly (sub-steps of at most ``step`` s that end where a command starts).
    Rows with no command known for a sub-step keep their velocity (constant-velocity
    extrapolation).
    """
    p = np.array(p, dtype=float)
    v = np.array(v, dtype=float)
    t = np.array(t_sample, dtype=float)
    end = np.broadcast_to(np.asarray(t_end, dtype=float), t.shape)
    latency = np.broadcast_to(np.asarray(latency, dtype=float), t.shape)
    rows = np.arange(len(t))
    # When each command starts acting (arrival), and so where a sub-step must end.
    arrivals = np.append(times, np.inf)
    for _ in range(MAX_STEPS):
        k = np.searchsorted(times, t - latency + 1e-9, side="right") - 1
        next_change = arrivals[k + 1] + latency
        dt = np.clip(np.minimum(end, next_change) - t, 0.0, step)
        if not (dt > 0.0).any():
            break
        u = commands[np.maximum(k, 0), rows]
        u = np.where((k >= 0)[:, None] & np.isfinite(u), u, v)
        decay = np.exp(-dt / velocity_lag)[:, None]
        # (exact for a first-order lag under a held command)
        p += u * dt[:, None] + (v - u) * velocity_lag * (1.0 - decay)
        v = u + (v - u) * decay
        t = t + dt
    return p, v


def horizon_steps(horizon: float, step: float) -> int:
    """Ticks of history a prediction over ``horizon`` s needs (plus a margin of two)."""
    return math.ceil(horizon / step) + 2
