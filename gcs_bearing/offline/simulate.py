"""Offline simulation of the first-order model (6) and, with a state delay, (29).

    ṗ_i(t) = sat(u_i(t)) + f_i(t) + φ_i(p_i(t − τ)),   i ∈ V_f        (6)/(29)

Leaders are held at their targets and get no φ or f. The commands u_i come from
:mod:`gcs_bearing.control.laws` fed with bearings only: this module is the bearing
sensor of the offline world (it turns positions into β_ij) and the plant.
History for the delay: p(s) = p(0) for s < 0.

Batches: ``K`` runs (e.g. Monte Carlo starts, Fig. 11) are integrated together,
state ``(K, N_f, d)``.

Integrators (``method``):

- ``"implicit"`` (what ``"auto"`` picks, except for the ill-posed literal (9),
  which gets ``"euler"``): a fixed-step linearly implicit
  (Rosenbrock–W, first-order) scheme, Δx = dt (I − dt W)⁻¹ F(x), with W the
  analytic Jacobian of the law's bearing terms (block-diagonal per run, N_f·d
  blocks, solved batched). Model (6) with the (51) boundary layer is stiff
  (gain ΓQ/ε ≈ 2e4 inside the layer in case 3: Γ = 10, Q up to 2, ε = 1e-3);
  this step damps the layer instead of chattering, so dt = 0.01 s (the default)
  reproduces forward Euler at dt = 1e-4 to about 0.2 % on cases 1–4
  (benchmarks/montecarlo.py) and it steps through near-collisions of random
  starts, where the adaptive solvers stall. Delays are handled as for Euler.
- ``"euler"``: forward Euler with a fixed step ``dt`` (default 1e-4): the
  reference, and the honest way to show what the discontinuous (37) and the
  literal (9) do.
- ``"lsoda"`` / ``"radau"``: scipy's stiff adaptive solvers on the whole batch
  (delay-free only). The state is ordered run by run, so the Jacobian is
  block-diagonal; LSODA is told its band (``lband = uband = N_f·d − 1``),
  Radau its sparsity. Fast and accurate on the paper's starts (case 3: 0.6 s),
  but a near-collision (two agents passing within millimetres, common in
  Fig. 11's random starts) makes the step collapse; after 200 000 evaluations
  they stop with :class:`SimulationError` instead of hanging.

The forcing that does not depend on the current state (f_i(t) when it has no
position in it, and φ_i(p_i(t − τ)) when τ > 0, whose argument is already in
the history) is evaluated for a whole block of fixed steps at once. Each call of the
mission's expressions (:class:`VectorExpression`) covers every follower of every run.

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
from scipy.integrate import solve_ivp  # type: ignore[import-untyped]

from gcs_bearing.control import formation
from gcs_bearing.control.laws import Law, make_law, saturate
from gcs_bearing.mission import Mission, VectorExpression

__all__ = ["SimResult", "SimulationError", "random_starts", "simulate", "summary"]

Method = Literal["auto", "euler", "implicit", "lsoda", "radau"]

#: Default fixed step for Euler, s: forward Euler needs dt ≲ 1e-4 for (51) at ε = 1e-3
#: (docs/theory.md, Numerical facts).
DEFAULT_DT = 1.0e-4
#: Default step of the linearly implicit scheme, s.
DEFAULT_IMPLICIT_DT = 1.0e-2
#: Default output grid spacing, s.
DEFAULT_SAMPLE = 0.01
#: Largest edge weight the implicit step's Jacobian uses (the literal (9)'s R/‖ζ‖² is unbounded).
_GAIN_CAP = 1.0e12
#: Largest block of Euler steps whose state-free forcing is evaluated at once.
_BLOCK = 4096


class SimulationError(ValueError):
    """Bad arguments to :func:`simulate` (which one, and why)."""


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


# --------------------------------------------------------------------------- the model


@dataclass(frozen=True, slots=True)
class _Plant:
    """Model (6)/(29) of one mission: the bearing sensor, the law and the forcing."""

    leaders: np.ndarray  # (N_l, d) fixed leader positions (their targets)
    p_star: np.ndarray  # (N, d)
    owner: np.ndarray  # (E,) follower index of the sensing end i
    head: np.ndarray  # (E,) agent index of the sensed end j
    beta_star: np.ndarray  # (E, d)
    ids: np.ndarray  # (N_f,) follower agent ids, float (for i in expressions)
    drift: VectorExpression | None  # φ_i
    fault: VectorExpression | None  # f_i
    law: Law
    max_speed: float | None
    edge_to_owner: np.ndarray  # (N_f, E) one-hot: Σ_{j ∈ N_i} as a matrix product
    pattern: np.ndarray  # (E, N_f·N_f) where edge e enters ∂u/∂x: −1 at (i, i), +1 at (i, j)

    @property
    def n_followers(self) -> int:
        return int(self.ids.shape[0])

    @property
    def d(self) -> int:
        return int(self.p_star.shape[1])

    def positions(self, x: np.ndarray) -> np.ndarray:
        """All agents ``(..., N, d)`` from the followers' state ``(..., N_f, d)``."""
        lead = np.broadcast_to(self.leaders, x.shape[:-2] + self.leaders.shape)
        return np.concatenate([lead, x], axis=-2)

    def bearings(self, x: np.ndarray) -> np.ndarray:
        """The bearing sensor: β_ij ``(..., E, d)`` from the followers' state."""
        p = self.positions(x)
        eta = p[..., self.head, :] - x[..., self.owner, :]
        with np.errstate(invalid="ignore", divide="ignore"):
            beta: np.ndarray = eta / np.sqrt((eta * eta).sum(axis=-1, keepdims=True))
        return beta

    def command(self, x: np.ndarray, t: float, bound: float) -> np.ndarray:
        """sat(u_i) ``(..., N_f, d)``; the law sees bearings only."""
        u = self.law.commands(self.bearings(x), self.beta_star, self.owner, self.n_followers, bound)
        return saturate(u, self.max_speed)

    def commands(self, x: np.ndarray, bounds: np.ndarray) -> np.ndarray:
        """sat(u) for many states at once.

        ``x (..., T, N_f, d)``, ``bounds (T,)`` -> ``(..., T, N_f, d)``.

        Uses the edge weights of :meth:`Law.weights` (u_i = Σ_j g_ij ζ_ij, the
        same commands as the law functions, checked by the tests) so that the
        bound may differ per sample.
        """
        zeta = self.bearings(x) - self.beta_star
        zn = np.sqrt((zeta * zeta).sum(axis=-1))
        g = self.law.weights(zn, np.asarray(bounds, dtype=float)[:, None])
        return saturate(self.edge_to_owner @ (g[..., None] * zeta), self.max_speed)

    def implicit_increment(
        self, x: np.ndarray, t: float, bound: float, forced: np.ndarray | float, dt: float
    ) -> np.ndarray:
        """One linearly implicit (Rosenbrock–W, first order) step: Δx = dt (I − dt W)⁻¹ F(x).

        F(x) = sat(u) + forcing. W approximates ∂ sat(u)/∂x with the edge weights
        frozen: every law is u_i = Σ_j g_ij ζ_ij (:meth:`Law.weights`) and
        ∂ζ_ij/∂p_i = −P_{β_ij}/‖η_ij‖, ∂ζ_ij/∂p_j = +P_{β_ij}/‖η_ij‖, so
        W = Σ_e g_e P_e/‖η_e‖ scattered on the (i, i) and (i, j) blocks, rows
        scaled by the saturation factor v_max/‖u_i‖. (Not the exact ∂ sat/∂u =
        (v_max/‖u‖)(I − û ûᵀ): with it a saturated follower steps v_max·dt along û
        undamped and chatters across the thin layer; the scaled W damps it, at the
        price of a slower saturated approach — case 3 at 5 m/s first reaches
        ‖ξ‖ < 0.05 at 0.32 s with dt = 0.01, 0.27 s with dt = 1e-3, 0.26 s with
        Euler 1e-4; the final error agrees.) Inside the (52) layer g is constant and
        W is the exact Jacobian of the law; elsewhere any W keeps the step
        consistent, and this one is negative semidefinite, so the stiff
        boundary-layer gain ΓQ/ε is damped instead of making the step chatter.
        """
        K, nf, d = x.shape
        p = self.positions(x)
        eta = p[:, self.head, :] - x[:, self.owner, :]
        with np.errstate(invalid="ignore", divide="ignore"):
            r = np.sqrt(np.einsum("kex,kex->ke", eta, eta))
            beta = eta / r[..., None]
            zeta = beta - self.beta_star
            zn = np.sqrt(np.einsum("kex,kex->ke", zeta, zeta))
            g = self.law.weights(zn, bound)
            u = self.edge_to_owner @ (g[..., None] * zeta)
            un = np.sqrt(np.einsum("kix,kix->ki", u, u))
            if self.max_speed is None:
                scale = np.ones_like(un)
            else:
                scale = np.where(un > self.max_speed, self.max_speed / un, 1.0)
            ok = np.isfinite(u).all(axis=-1) & np.isfinite(scale)
            scale = np.where(ok, scale, 0.0)
            u = np.where(ok[..., None], u, 0.0) * scale[..., None]
            # Capped so that dt·W stays representable where R/‖ζ‖² (literal (9)) explodes.
            A = (np.minimum(g, _GAIN_CAP) / r)[..., None, None] * (
                np.eye(d) - beta[..., :, None] * beta[..., None, :]
            )
            A = np.where(np.isfinite(A), A, 0.0)
        Jb = A.reshape(K, -1, d * d).transpose(0, 2, 1) @ self.pattern  # (K, d·d, N_f·N_f)
        J = Jb.reshape(K, d, d, nf, nf).transpose(0, 3, 1, 4, 2)  # (K, N_f, d, N_f, d)
        J = J * scale[:, :, None, None, None]
        M = np.eye(nf * d) - dt * J.reshape(K, nf * d, nf * d)
        F = (u + forced).reshape(K, nf * d, 1)
        return dt * np.linalg.solve(M, F).reshape(K, nf, d)

    def forcing(
        self,
        t: float | np.ndarray,
        x_now: np.ndarray,
        x_delayed: np.ndarray,
        *,
        drift: bool = True,
        fault: bool = True,
    ) -> np.ndarray | float:
        """f_i(t, p_i(t)) + φ_i(p_i(t − τ)), ``(..., N_f, d)`` (0.0 when neither is set)."""
        out: np.ndarray | float = 0.0
        if fault and self.fault is not None:
            out = out + self.fault(t, self.ids, x_now)
        if drift and self.drift is not None:
            out = out + self.drift(t, self.ids, x_delayed)
        return out


def _plant(
    mission: Mission,
    law: str | None,
    gain: float | None,
    max_speed: float | Literal["mission"] | None,
) -> _Plant:
    geo = mission.geometry()
    pairs, owner = formation.follower_edges(geo.edges, geo.n_leaders)
    beta_star = formation.bearings(geo.p_star, pairs)
    if max_speed == "mission":
        limit: float | None = float(mission.control.max_speed)
    elif max_speed is None:
        limit = None
    else:
        limit = float(max_speed)
        if not (math.isfinite(limit) and limit > 0):
            raise SimulationError(
                f"max_speed must be a positive number, None or 'mission', got {max_speed!r}"
            )
    n_f = geo.n_followers
    owner = np.asarray(owner, dtype=np.intp)
    head_f = np.asarray(pairs[:, 1], dtype=np.intp) - geo.n_leaders
    E = owner.shape[0]
    edge_to_owner = np.zeros((n_f, E))
    edge_to_owner[owner, np.arange(E)] = 1.0
    pattern = np.zeros((E, n_f, n_f))
    pattern[np.arange(E), owner, owner] -= 1.0
    lf = head_f >= 0
    pattern[np.arange(E)[lf], owner[lf], head_f[lf]] += 1.0
    return _Plant(
        edge_to_owner=edge_to_owner,
        pattern=pattern.reshape(E, n_f * n_f),
        leaders=np.array(geo.p_star[: geo.n_leaders], dtype=float),
        p_star=np.array(geo.p_star, dtype=float),
        owner=np.asarray(owner, dtype=np.intp),
        head=np.asarray(pairs[:, 1], dtype=np.intp),
        beta_star=beta_star,
        ids=np.asarray(geo.ids[geo.n_leaders :], dtype=float),
        drift=mission.simulation.drift(),
        fault=mission.simulation.actuator_fault(),
        law=make_law(mission.protocol, law=law, gain=gain),
        max_speed=limit,
    )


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


# --------------------------------------------------------------------------- integrators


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


def _bound_values(law: Law, t: np.ndarray) -> np.ndarray:
    """R(t)/Q(t) at many times at once."""
    if callable(law.bound):
        return np.broadcast_to(np.asarray(law.bound(t), dtype=float), t.shape)  # type: ignore[arg-type]
    return np.full(t.shape, float(law.bound))


class _Stalled(Exception):
    def __init__(self, t: float) -> None:
        self.t = t


def _adaptive(
    plant: _Plant,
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


def _fixed_step(
    plant: _Plant,
    x0: np.ndarray,
    grid: np.ndarray,
    dt: float,
    delay: np.ndarray | None,
    progress: Callable[[float], None] | None,
    implicit: bool,
) -> tuple[np.ndarray, int]:
    """Fixed-step integration with a per-run state delay; returns states ``(K, T, N_f, d)``.

    ``implicit=False``: forward Euler. ``implicit=True``: the linearly implicit
    step of :meth:`_Plant.implicit_increment` (stable for the stiff layers).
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
        bounds = _bound_values(plant.law, times)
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


# --------------------------------------------------------------------------- simulate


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
        (module docstring).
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
    plant = _plant(mission, law, gain, max_speed)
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
        states, evaluations = _fixed_step(
            plant, x0, grid, step, tau if delayed else None, progress, implicit=method == "implicit"
        )
    else:
        states, evaluations = _adaptive(
            plant, x0, grid, method, rtol, atol, progress, max_evaluations
        )
    wall = time.perf_counter() - started

    # Commands at the samples (what the law sent then), and the metrics.
    u = plant.commands(states, _bound_values(plant.law, grid))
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
