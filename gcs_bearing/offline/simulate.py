"""Offline simulation of the first-order model (6) and, with a state delay, (29).

    ṗ_i(t) = sat(u_i(t)) + f_i(t) + φ_i(p_i(t − τ)),   i ∈ V_f        (6)/(29)

:func:`simulate` integrates it for one mission with no network: the plant and its
bearing sensor are :mod:`gcs_bearing.offline.plant`, the schemes
:mod:`gcs_bearing.offline.integrators`. :func:`summary` is the ``--json`` object of
``simulate``; :func:`random_starts` the Monte Carlo starts of Fig. 11.

Batches: ``K`` runs (e.g. Monte Carlo starts, Fig. 11) are integrated together,
state ``(K, N_f, d)``.

Integrators (``method``, :mod:`gcs_bearing.offline.integrators`): ``"implicit"`` (what
``"auto"`` picks, except for the ill-posed literal (9), which gets ``"euler"``), a
fixed-step linearly implicit scheme whose default dt = 0.01 s reproduces forward Euler
at dt = 1e-4 to about 0.2 % on cases 1–4; ``"euler"``, forward Euler (default dt
1e-4), the reference; ``"lsoda"`` / ``"radau"``, scipy's stiff adaptive solvers
(delay-free only), which stop with :class:`SimulationError` after 200 000 evaluations
instead of hanging on a near-collision.

Outputs are sampled on a fixed grid (``sample`` s, default 0.01), not every step.
``min_distance`` is the smallest pair distance *at the samples*.

Saturation: ``max_speed=None`` (the default) integrates the paper's model with
no limit, which is what the paper's figures and the offline numbers of
docs/theory.md (Numerical facts) use; ``max_speed="mission"`` applies
``control.max_speed`` (what the coordinator sends); a number applies that limit.
Non-finite commands become zero either way.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from gcs_bearing.control import formation
from gcs_bearing.mission import Mission
from gcs_bearing.offline.integrators import SimulationError, adaptive, fixed_step
from gcs_bearing.offline.plant import Plant

__all__ = ["SimResult", "SimulationError", "random_starts", "simulate", "summary"]

Method = Literal["auto", "euler", "implicit", "lsoda", "radau"]

#: Default fixed step for Euler, s: forward Euler needs dt ≲ 1e-4 for (51) at ε = 1e-3
#: (docs/theory.md, Numerical facts).
DEFAULT_DT = 1.0e-4
#: Default step of the linearly implicit scheme, s.
DEFAULT_IMPLICIT_DT = 1.0e-2
#: Default output grid spacing, s.
DEFAULT_SAMPLE = 0.01


@dataclass(frozen=True, slots=True)
class SimResult:
    """A batch of K runs sampled on a fixed grid of T times."""

    t: np.ndarray  # (T,) sample times, s
    p: np.ndarray  # (K, T, N, d) positions, leaders included, m
    u: np.ndarray  # (K, T, N_f, d) commands sent (after saturation), m/s
    xi: np.ndarray  # (K, T) fleet ‖ξ‖, m
    xi_per: np.ndarray  # (K, T, N_f) ‖ξ_i‖ per follower, m
    min_distance: np.ndarray  # (K, T) smallest distance between any two agents, m
    method: str  # "euler" | "lsoda" | "radau"
    dt: float | None  # the fixed step (euler), None for adaptive
    law: str = ""  # the law flown
    delay: np.ndarray | None = None  # (K,) τ per run, s (None: no delay)
    max_speed: float | None = None  # the saturation applied, m/s (None: none)
    wall_time: float = 0.0  # s spent integrating
    evaluations: int = 0  # right-hand-side evaluations (euler: steps)

    @property
    def runs(self) -> int:
        return int(self.p.shape[0])


# --------------------------------------------------------------------------- starts


def random_starts(mission: Mission, runs: int, seed: int) -> np.ndarray:
    """K start states ``(K, N, d)``: followers uniform in ``simulation.initial_box``
    (each coordinate independently), leaders at their targets (Fig. 11)."""
    if runs < 1:
        raise SimulationError(f"runs must be at least 1, got {runs}")
    geo = mission.geometry()
    low, high = mission.simulation.initial_box
    rng = np.random.default_rng(seed)
    starts = np.broadcast_to(geo.p_star, (runs, geo.n, geo.d)).copy()
    starts[:, geo.n_leaders :, :] = rng.uniform(low, high, size=(runs, geo.n_followers, geo.d))
    return starts


# --------------------------------------------------------------------------- sampling


def _grid(until: float, sample: float) -> np.ndarray:
    n = math.floor(until / sample + 1e-9)
    grid = np.arange(n + 1) * sample
    if until - grid[-1] > 1e-9:
        grid = np.append(grid, until)
    return grid


def _min_distance(p: np.ndarray) -> np.ndarray:
    """Smallest distance between any two agents, ``(..., N, d)`` -> ``(...)`` (pairs i < j only)."""
    i, j = np.triu_indices(p.shape[-2], k=1)
    out = np.full(p.shape[:-2], np.inf)
    for start in range(0, i.shape[0], 64):  # bounded memory for large fleets
        diff = p[..., i[start : start + 64], :] - p[..., j[start : start + 64], :]
        out = np.minimum(out, np.sqrt((diff * diff).sum(axis=-1)).min(axis=-1))
    return out


# --------------------------------------------------------------------------- simulate


def _limit(mission: Mission, max_speed: float | Literal["mission"] | None) -> float | None:
    """The saturation ``max_speed`` asks for, m/s (None: no limit)."""
    if max_speed == "mission":
        return float(mission.control.max_speed)
    if max_speed is None:
        return None
    limit = float(max_speed)
    if not (math.isfinite(limit) and limit > 0):
        raise SimulationError(
            f"max_speed must be a positive number, None or 'mission', got {max_speed!r}"
        )
    return limit


def simulate(
    mission: Mission,
    *,
    until: float = 20.0,
    dt: float | None = None,
    method: Method = "auto",
    starts: np.ndarray | None = None,
    law: str | None = None,
    gain: float | None = None,
    delay: float | Sequence[float] | np.ndarray | None = None,
    max_speed: float | Literal["mission"] | None = None,
    sample: float = DEFAULT_SAMPLE,
    rtol: float = 1.0e-7,
    atol: float = 1.0e-9,
    max_evaluations: int = 200_000,
    progress: Callable[[float], None] | None = None,
) -> SimResult:
    """Integrate model (6)/(29) for one mission (K runs at once).

    Parameters
    ----------
    mission : the validated mission (its targets, edges, protocol and simulation).
    until : end time, s.
    dt : fixed step, s; default 0.01 for ``"implicit"`` (and so ``"auto"``), 1e-4
        for ``"euler"``; ignored by the adaptive methods.
    method : ``"auto"`` | ``"implicit"`` | ``"euler"`` | ``"lsoda"`` | ``"radau"``
        (:mod:`gcs_bearing.offline.integrators`).
    starts : ``(K, N, d)`` start positions (leaders' rows are ignored: leaders sit
        at their targets); None: one run from the mission's initial positions.
    law, gain : override ``protocol.law`` / ``protocol.gain``. Overriding the law
        to ``"baseline"`` without a gain uses k = 1 (the ζ-term gain of (37)/(51):
        the proposed law with its compensation removed, as in Fig. 11); any
        other override keeps ``protocol.gain``.
    delay : τ, s, one value or one per run ``(K,)``; None: ``simulation.delay``.
    max_speed : None (no limit, the paper's model), ``"mission"``
        (``control.max_speed``) or a limit in m/s.
    sample : output grid spacing, s.
    rtol, atol : tolerances of the adaptive solvers (positions, m).
    max_evaluations : the adaptive solvers give up (:class:`SimulationError`) after
        this many right-hand-side evaluations instead of crawling on.
    progress : called now and then with the simulated time reached, s.

    Returns
    -------
    :class:`SimResult`.
    """
    if not (math.isfinite(until) and until > 0):
        raise SimulationError(f"until must be a positive number of seconds, got {until}")
    if not (math.isfinite(sample) and sample > 0):
        raise SimulationError(f"sample must be positive, got {sample}")
    if dt is not None and not (math.isfinite(dt) and 0 < dt <= until):
        raise SimulationError(f"dt must be positive and at most until = {until}, got {dt}")
    if method not in ("auto", "euler", "implicit", "lsoda", "radau"):
        raise SimulationError(
            f"method must be auto, euler, implicit, lsoda or radau, got {method!r}"
        )
    if law == "baseline" and gain is None and mission.protocol.law != "baseline":
        gain = 1.0
    plant = Plant.for_mission(mission, law=law, gain=gain, max_speed=_limit(mission, max_speed))
    geo = mission.geometry()
    if starts is None:
        starts = geo.p0[None]
    starts = np.asarray(starts, dtype=float)
    if starts.ndim != 3 or starts.shape[1:] != (geo.n, geo.d):
        raise SimulationError(f"starts must have shape (K, {geo.n}, {geo.d}), got {starts.shape}")
    if not np.isfinite(starts).all():
        raise SimulationError("starts contain non-finite positions")
    K = starts.shape[0]
    x0 = np.ascontiguousarray(starts[:, geo.n_leaders :, :])

    tau = np.broadcast_to(
        np.asarray(mission.simulation.delay if delay is None else delay, dtype=float), (K,)
    ).copy()
    if not np.isfinite(tau).all() or np.any(tau < 0):
        raise SimulationError(f"delay must be finite and non-negative, got {tau.tolist()}")
    delayed = bool(np.any(tau > 0)) and plant.drift is not None
    if delayed and np.any(tau == 0):
        raise SimulationError(
            "a batch must be all delayed or all delay-free (delay has zeros and non-zeros)"
        )

    if method == "auto":
        # The literal (9) is ill-posed: what a scheme makes of it depends on the scheme
        # (the implicit step at dt = 0.01 happens to damp it), so "auto" shows it with
        # forward Euler, the reference scheme.
        method = "euler" if plant.law.name == "fault_tolerant_literal" else "implicit"
    if method in ("lsoda", "radau") and delayed:
        raise SimulationError(
            f"method {method!r} integrates delay-free runs only; use 'euler' "
            f"(or 'auto') for delay {tau.max()} s"
        )
    if method == "euler":
        step: float | None = dt if dt is not None else DEFAULT_DT
    elif method == "implicit":
        step = dt if dt is not None else DEFAULT_IMPLICIT_DT
    else:
        step = None

    grid = _grid(until, sample)
    started = time.perf_counter()
    if method in ("euler", "implicit"):
        assert step is not None
        states, evaluations = fixed_step(
            plant, x0, grid, step, tau if delayed else None, progress, implicit=method == "implicit"
        )
    else:
        states, evaluations = adaptive(
            plant, x0, grid, method, rtol, atol, progress, max_evaluations
        )
    wall = time.perf_counter() - started

    # Commands at the samples (what the law sent then), and the metrics.
    u = plant.commands(states, plant.bounds(grid))
    p = plant.positions(states)
    xi, xi_per = formation.formation_error(p, geo.p_star, geo.n_leaders)
    dmin = _min_distance(p)
    return SimResult(
        t=grid,
        p=p,
        u=u,
        xi=xi,
        xi_per=xi_per,
        min_distance=dmin,
        method=method,
        dt=step,
        law=plant.law.name,
        delay=tau if delayed else None,
        max_speed=plant.max_speed,
        wall_time=wall,
        evaluations=evaluations,
    )


# --------------------------------------------------------------------------- summary


def _converged_at(t: np.ndarray, xi: np.ndarray, tolerance: float) -> float | None:
    """First sample time after which ‖ξ‖ stays below ``tolerance`` to the end, else None."""
    above = np.flatnonzero(~(xi < tolerance))
    if above.size == 0:
        return float(t[0])
    last = int(above[-1])
    return None if last == t.shape[0] - 1 else float(t[last + 1])


def summary(mission: Mission, result: SimResult, law: str | None = None) -> dict[str, Any]:
    """The ``--json`` object of ``simulate`` for a simulation result.

    One run: ``mission, law, t_end, formation_error`` (final ‖ξ‖),
    ``max_follower_error`` (final max_i ‖ξ_i‖), ``converged_at`` (first time
    ‖ξ‖ < control.tolerance after which it stays below, else None),
    ``min_distance`` (smallest pair distance over the run), ``max_command``
    (largest ‖u_i‖ sent).

    K > 1 runs: the same keys describe the worst run (largest final error and
    follower error, smallest distance, largest command; ``converged_at`` is the
    latest run's, None if any run did not converge), plus ``runs`` (one
    ``{formation_error, min_distance, converged_at}`` per run),
    ``formation_error_mean``, ``formation_error_max``, ``converged_runs`` and
    ``near_collisions``: the number of runs whose smallest distance fell below
    ``protocol.c`` (or κ/2 when c is not set), with ``collision_margin`` that
    threshold.
    """
    tol = float(mission.control.tolerance)
    final = result.xi[:, -1]
    per_final = result.xi_per[:, -1].max(axis=-1)
    dmin = result.min_distance.min(axis=-1)
    speeds = np.sqrt((result.u**2).sum(axis=-1)).reshape(result.runs, -1).max(axis=-1)
    conv = [_converged_at(result.t, result.xi[k], tol) for k in range(result.runs)]
    out: dict[str, Any] = {
        "mission": mission.name,
        "law": law if law is not None else (result.law or mission.protocol.law),
        "t_end": float(result.t[-1]),
        "method": result.method,
        "dt": result.dt,
        "max_speed": result.max_speed,
    }
    if result.delay is not None:
        out["delay"] = (
            [float(v) for v in result.delay] if result.runs > 1 else float(result.delay[0])
        )
    if result.runs == 1:
        out.update(
            formation_error=float(final[0]),
            max_follower_error=float(per_final[0]),
            converged_at=conv[0],
            min_distance=float(dmin[0]),
            max_command=float(speeds[0]),
        )
        return out
    margin = mission.protocol.c
    if margin is None:
        margin = formation.kappa(mission.geometry().p_star) / 2.0
    out.update(
        formation_error=float(final.max()),
        max_follower_error=float(per_final.max()),
        converged_at=None
        if any(c is None for c in conv)
        else float(max(c for c in conv if c is not None)),
        min_distance=float(dmin.min()),
        max_command=float(speeds.max()),
        runs=[
            {
                "formation_error": float(final[k]),
                "min_distance": float(dmin[k]),
                "converged_at": conv[k],
            }
            for k in range(result.runs)
        ],
        formation_error_mean=float(final.mean()),
        formation_error_max=float(final.max()),
        converged_runs=int(sum(c is not None for c in conv)),
        near_collisions=int(np.count_nonzero(dmin < margin)),
        collision_margin=float(margin),
    )
    return out
