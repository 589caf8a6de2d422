"""Each follower's velocity response, identified online from what it was told and what it did.

The sampled loop's stability and accuracy depend on how fast a vehicle's velocity follows
its setpoint: the paper's model (3) follows within about 0.1 s, a PX4 multicopter with its
default gains takes most of a second. The coordinator does not assume either. While the
formation flies it keeps the last few seconds of each follower's flown command ``u`` and
telemetry velocity ``v`` (mission frame, one row per tick) and fits a first-order lag

    v_(k+1) = v_k + α (u_k − v_k),   α = 1 − exp(−T/τ)

by output error: over windows of one second, each restarted at the measured velocity, the
response of every candidate τ to the commands flown is compared with the telemetry, and the
τ with the least squared error wins. A follower whose commands barely moved (no
excitation) keeps its estimate; so does one whose best fit is at the end of the candidates.
An estimate may only go down: what a closed loop shows that a first-order lag does not
(commands near ``max_speed``, where the vehicle's acceleration limit shapes the response;
a fault or drift the fit does not model) makes a slow fit look better, never a fast one,
so the smallest τ seen is the one kept. A vehicle whose response slows during a run is
not followed (the loop keeps the faster assumption, and the run record says which).

The fitted τ folds in everything between a setpoint and the velocity it produces: the
vehicle's velocity loop and attitude, and the telemetry's own delay. The vehicle's fault
and drift are not modelled (a bias term per window is confounded with a slow response
over one second); they add to the error of every candidate alike. On PX4's default gains
the fit gives 0.8-0.9 s; on model (3) with a 0.1 s lag, 0.10 s.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["CANDIDATES", "ResponseFit", "fit_lag"]

#: Candidate time constants τ, s.
CANDIDATES: NDArray[np.float64] = np.geomspace(0.03, 2.5, 32)
#: Seconds per fitting window (each restarted at the measured velocity).
WINDOW_SECONDS = 1.0
#: RMS motion of the commands (m/s) below which a follower's data does not excite its
#: response (near the formation the commands are small and the fault and drift dominate).
MIN_EXCITATION = 0.1
#: Followers fitted per call (the rest wait for the next calls): bounds a tick's cost.
BATCH = 16


def fit_lag(
    u: NDArray[np.float64], v: NDArray[np.float64], period: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """τ ``(N,)`` (s; NaN: none fits) and excitation ``(N,)`` (RMS of the commands' motion
    within a window, m/s) fitted from commands ``u`` and velocities ``v``, both
    ``(K, N, d)`` at ``period`` s (whole windows of the newest rows are used)."""
    window = max(2, round(WINDOW_SECONDS / period))
    k = (u.shape[0] // window) * window
    n = u.shape[1]
    if k == 0:
        return np.full(n, np.nan), np.zeros(n)
    # (W, M, N, d): tick within window, window, follower, axis.
    uw = u[-k:].reshape(k // window, window, *u.shape[1:]).swapaxes(0, 1)
    vw = v[-k:].reshape(k // window, window, *v.shape[1:]).swapaxes(0, 1)
    # How much the commands moved within each window (their RMS about the window's mean).
    excitation = np.sqrt(((uw - uw.mean(axis=0)) ** 2).sum(axis=-1).mean(axis=(0, 1)))
    a = (1.0 - np.exp(-period / CANDIDATES))[:, None, None, None]  # (C, 1, 1, 1)
    x = np.broadcast_to(vw[0], (CANDIDATES.size, *vw[0].shape)).copy()  # (C, M, N, d)
    sse = np.zeros_like(x)
    for step in range(window - 1):
        x += a * (uw[step] - x)
        r = vw[step + 1] - x
        sse += r * r
    best = np.argmin(sse.sum(axis=(1, 3)), axis=0)
    # A best fit at either end of the candidates is no fit: no τ there explains the data.
    tau = np.where((best > 0) & (best < CANDIDATES.size - 1), CANDIDATES[best], np.nan)
    return tau, excitation


class ResponseFit:
    """The last ``seconds`` of ``n`` followers' commands and velocities, and their fitted τ.

    ``tau`` ``(n,)`` is NaN until a follower has been identified.
    """

    def __init__(self, n: int, d: int, period: float, seconds: float = 4.0) -> None:
        self.period = period
        window = max(2, round(WINDOW_SECONDS / period))
        size = max(window, round(seconds / period / window) * window)
        self._u = np.zeros((size, n, d))
        self._v = np.zeros((size, n, d))
        self._count = 0
        self._next = 0  # the first follower of the next batch
        self.tau: NDArray[np.float64] = np.full(n, np.nan)

    def record(self, u: NDArray[np.float64], v: NDArray[np.float64]) -> None:
        """One tick: the commands ``(n, d)`` flown and the velocities ``(n, d)`` measured."""
        row = self._count % self._u.shape[0]
        self._u[row] = u
        self._v[row] = np.nan_to_num(v)
        self._count += 1

    def reset(self) -> None:
        """The series is broken (the fleet held): start collecting again."""
        self._count = 0

    def fit(self) -> NDArray[np.intp]:
        """Fit up to :data:`BATCH` followers from what has been collected; returns the
        indices of those that got a new τ."""
        size, n = self._u.shape[0], self.tau.size
        if self._count < size or n == 0:
            return np.zeros(0, dtype=np.intp)
        order = (np.arange(size) + self._count) % size  # oldest first
        batch = (self._next + np.arange(min(BATCH, n))) % n
        self._next = int(batch[-1] + 1) % n
        u = self._u[order][:, batch]
        v = self._v[order][:, batch]
        tau, excitation = fit_lag(u, v, self.period)
        held = self.tau[batch]
        # What overstates τ (saturated data, a vehicle's fault or drift the lag does not
        # model) is what the closed loop shows most; so an estimate may only go down.
        fresh = np.isfinite(tau) & (excitation >= MIN_EXCITATION) & ~(tau >= held)
        self.tau[batch[fresh]] = tau[fresh]
        return batch[fresh]
