"""The integrators of the offline model: fixed-step (implicit, Euler) and scipy's adaptive.

Both take a :class:`~gcs_bearing.offline.plant.Plant`, the followers' start states
``(K, N_f, d)`` and the output grid, and return the states at the grid ``(K, T, N_f, d)``
with the number of right-hand-side evaluations (fixed step: the steps).

- ``"implicit"``: a fixed-step linearly implicit (Rosenbrock–W, first-order) scheme,
  Δx = dt (I − dt W)⁻¹ F(x), with W the analytic Jacobian of the law's bearing terms
  (block-diagonal per run, N_f·d blocks, solved batched;
  :meth:`~gcs_bearing.offline.plant.Plant.implicit_increment`). Model (6) with the (51)
  boundary layer is stiff (gain ΓQ/ε ≈ 2e4 inside the layer in case 3: Γ = 10, Q up to
  2, ε = 1e-3); this step damps the layer instead of chattering, so dt = 0.01 s
  reproduces forward Euler at dt = 1e-4 to about 0.2 % on cases 1–4
  (benchmarks/montecarlo.py) and it steps through near-collisions of random starts,
  where the adaptive solvers stall. Delays are handled as for Euler.
- ``"euler"``: forward Euler with a fixed step: the reference, and the honest way to
  show what the discontinuous (37) and the literal (9) do.
- ``"lsoda"`` / ``"radau"``: scipy's stiff adaptive solvers on the whole batch
  (delay-free only). The state is ordered run by run, so the Jacobian is
  block-diagonal; LSODA is told its band (``lband = uband = N_f·d − 1``), Radau its
  sparsity. Fast and accurate on the paper's starts (case 3: 0.6 s), but a
  near-collision (two agents passing within millimetres, common in Fig. 11's random
  starts) makes the step collapse; after ``max_evaluations`` evaluations they stop
  with :class:`SimulationError` instead of hanging.

The fixed-step schemes evaluate the forcing that does not depend on the current state
(f_i(t) when it has no position in it, and φ_i(p_i(t − τ)) when τ > 0, whose argument
is already in the history) for a whole block of steps at once; each call of the
mission's expressions covers every follower of every run. History for the delay:
p(s) = p(0) for s < 0.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp  # type: ignore[import-untyped]

from gcs_bearing.offline.plant import Plant

__all__ = ["SimulationError", "adaptive", "fixed_step"]

#: Largest block of fixed steps whose state-free forcing is evaluated at once.
_BLOCK = 4096


class SimulationError(ValueError):
    """A simulation refused: bad arguments to :func:`~gcs_bearing.offline.simulate.simulate`
    (which one, and why), or an adaptive solver that stalled or failed."""


class _Stalled(Exception):
    def __init__(self, t: float) -> None:
        self.t = t


def adaptive(
    plant: Plant,
    x0: np.ndarray,
    grid: np.ndarray,
    method: str,
    rtol: float,
    atol: float,
    progress: Callable[[float], None] | None,
    max_evaluations: int = 200_000,
) -> tuple[np.ndarray, int]:
    """Integrate the batch with LSODA or Radau; returns states ``(K, T, N_f, d)``."""
    shape = x0.shape
    block = shape[1] * shape[2]
    calls = 0
    last_report = [-math.inf]

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        nonlocal calls
        calls += 1
        if calls > max_evaluations:
            raise _Stalled(float(t))
        x = y.reshape(shape)
        dx = plant.command(x, t, plant.law.bound_at(t)) + plant.forcing(t, x, x)
        if progress is not None and t - last_report[0] >= 0.5:
            last_report[0] = t
            progress(float(t))
        return np.asarray(dx, dtype=float).reshape(-1)

    options: dict[str, Any] = {}
    if method == "lsoda":
        options = {"lband": block - 1, "uband": block - 1}
        solver = "LSODA"
    else:
        from scipy.sparse import block_diag  # type: ignore[import-untyped]

        options = {"jac_sparsity": block_diag([np.ones((block, block))] * shape[0], format="csc")}
        solver = "Radau"
    try:
        sol = solve_ivp(
            rhs,
            (float(grid[0]), float(grid[-1])),
            x0.reshape(-1),
            method=solver,
            t_eval=grid,
            rtol=rtol,
            atol=atol,
            **options,
        )
    except _Stalled as stall:
        raise SimulationError(
            f"{solver} stalled at t = {stall.t:.4g} s after {max_evaluations} evaluations (a near-"
            "collision or a discontinuous law makes the step collapse); use method='implicit'"
        ) from None
    if not sol.success or sol.y.shape[1] != grid.shape[0]:
        raise SimulationError(
            f"{solver} failed at t = {sol.t[-1] if sol.t.size else 0.0:.4g} s: {sol.message}"
        )
    states = sol.y.T.reshape((grid.shape[0], *shape)).transpose(1, 0, 2, 3)
    return np.ascontiguousarray(states), calls


def fixed_step(
    plant: Plant,
    x0: np.ndarray,
    grid: np.ndarray,
    dt: float,
    delay: np.ndarray | None,
    progress: Callable[[float], None] | None,
    implicit: bool,
) -> tuple[np.ndarray, int]:
    """Fixed-step integration with a per-run state delay; returns states ``(K, T, N_f, d)``.

    ``implicit=False``: forward Euler. ``implicit=True``: the linearly implicit
    step of :meth:`Plant.implicit_increment` (stable for the stiff layers).
    """
    K = x0.shape[0]
    until = float(grid[-1])
    n_steps = round(until / dt)
    sample_steps = np.rint(grid / dt).astype(np.int64)
    out = np.empty((K, grid.shape[0], *x0.shape[1:]))
    out[:, 0] = x0
    next_sample = 1

    fault_free_of_state = plant.fault is not None and not plant.fault.uses_position
    drift_now = plant.drift is not None and delay is None
    fault_now = plant.fault is not None and not fault_free_of_state
    if delay is not None:
        lags = np.rint(delay / dt).astype(np.int64)  # (K,) steps
        if np.any(lags < 1):
            raise SimulationError(
                f"delay {float(delay.min())} s is shorter than the step dt = {dt} s"
            )
        block = int(min(_BLOCK, lags.min(), max(1, round(1.0 / dt))))
        ring_size = int(lags.max()) + 1
        ring = np.empty((ring_size, *x0.shape))
        ring[0] = x0
    else:
        lags = None
        block = min(_BLOCK, max(1, round(1.0 / dt)))  # progress about once per simulated second
    runs = np.arange(K)

    x = x0.copy()
    n = 0
    while n < n_steps:
        c = min(block, n_steps - n)
        steps = n + np.arange(c)
        times = steps * dt
        bounds = plant.bounds(times)
        forced = np.zeros((c, *x0.shape))
        if fault_free_of_state:
            assert plant.fault is not None
            forced += plant.fault(times[:, None, None], plant.ids, np.zeros((c, *x0.shape)))
        if delay is not None and plant.drift is not None:
            assert lags is not None
            back = steps[:, None] - lags[None, :]  # (c, K) step index of p(t − τ)
            past = ring[np.maximum(back, 0) % ring_size, runs[None, :]]
            past = np.where((back < 0)[:, :, None, None], x0[None], past)
            forced += plant.drift(times[:, None, None], plant.ids, past)
        chunk = np.empty((c, *x0.shape)) if delay is not None else None
        for k in range(c):
            t = float(times[k])
            extra = forced[k]
            if drift_now or fault_now:
                extra = extra + plant.forcing(t, x, x, drift=drift_now, fault=fault_now)
            if implicit:
                x = x + plant.implicit_increment(x, t, float(bounds[k]), extra, dt)
            else:
                x = x + dt * (plant.command(x, t, float(bounds[k])) + extra)
            if chunk is not None:
                chunk[k] = x
            m = n + k + 1
            while next_sample < sample_steps.shape[0] and sample_steps[next_sample] <= m:
                out[:, next_sample] = x
                next_sample += 1
        if delay is not None:
            ring[(n + 1 + np.arange(c)) % ring_size] = chunk
        n += c
        if progress is not None:
            progress(n * dt)
    while next_sample < grid.shape[0]:
        out[:, next_sample] = x
        next_sample += 1
    return out, n_steps
