"""Is a boundary layer wide enough for a sampled control loop?

The paper's laws are continuous-time. The coordinator runs them as a sampled loop:
the command u_i(kT) is held for one period T = 1/rate_hz (zero-order hold) and
the vehicle's velocity follows it with a first-order lag τ. Inside a boundary
layer the laws are linear in ζ with a large gain, and a large gain sampled too
slowly chatters. This module gives the rule ``check`` applies; docs/theory.md
("Choosing ε for a sampled loop") derives it.

The rule, in three steps:

1. **Peak per-edge gain** κ = sup ‖∂(per-edge term)/∂ζ‖. Inside (52) the
   per-edge term of (51) is ζ + ΓQ ζ/ε, so κ = 1 + ΓQ_max/ε; outside it is
   ζ + ΓQ ζ/‖ζ‖ whose slope ΓQ/‖ζ‖ is smaller. For our regularised (9),
   k_f ζ + R ζ/max(‖ζ‖, δ)², κ = k_f + R_max/δ². Baseline: κ = k. The
   discontinuous (37) and the literal (9) have κ = ∞.
2. **Loop gain** g = κ λ_max(B^w_ff). Near the target, ∂β_ij/∂p_i =
   −P_{β_ij}/‖η_ij‖, so the followers' closed loop linearises to
   ṗ_f = −κ B^w_ff (p_f − p*_f), with B^w the bearing Laplacian whose edge k
   is weighted by 1/‖η*_k‖ (:func:`weighted_follower_laplacian`).
3. **Sampled stability** per mode of B^w_ff: ẋ = v, τ v̇ = u − v,
   u = −a x(kT) held for T. Exactly discretised, the 2×2 loop is stable iff
   a < a_crit(T, τ) (:func:`zoh_lag_critical_gain`; a_crit = 2/T without lag,
   the forward-Euler limit). The rule accepts g ≤ ``MARGIN`` · a_crit.

``MARGIN`` = 1.22 is measured, not derived: in a sampled-data model of the MAVLink
loop (ZOH, 0.1 s lag, 5 m/s limit) case 3 (Γ = 10, Q_max = 2) just past the linear
limit settles into a small limit cycle: g/a_crit ≈ 1.17 (ε = 0.1 at 50 Hz), 1.19
(ε = 0.05 at 100 Hz), 1.20 (ε = 0.02 at 250 Hz) and 1.34 (ε = 0.018 at 250 Hz)
all work, while g/a_crit ≈ 1.24 (ε = 0.095 at 50 Hz), 1.32 (ε = 0.045 at 100 Hz)
and 1.50 (ε = 0.016 at 250 Hz) leave a limit cycle of ‖ξ‖ ≈ 0.1–0.7 m even with no
drift at all. The knee is between 1.20 and 1.24.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gcs_bearing.control import formation

__all__ = [
    "LAYER_LAWS",
    "MARGIN",
    "VEHICLE_LAG",
    "SampledLoop",
    "peak_edge_gain",
    "sampled_loop",
    "weighted_follower_laplacian",
    "zoh_lag_critical_gain",
]

#: Accepted loop gain as a multiple of the linear stability limit (measured, see module doc).
MARGIN = 1.22
#: Default velocity-tracking time constant of a multirotor's velocity loop, s.
VEHICLE_LAG = 0.1
#: Laws whose boundary layer parameter the rule sizes: law -> mission field.
LAYER_LAWS = {"continuous": "epsilon", "fault_tolerant": "delta"}


def weighted_follower_laplacian(
    p_star: NDArray[np.float64], edges: NDArray[np.intp], n_leaders: int
) -> NDArray[np.float64]:
    """B^w_ff ``(d N_f, d N_f)``: the follower block of Σ_k (1/‖η*_k‖) H̄_kᵀ P_{β*_k} H̄_k.

    It is the Jacobian of −Σ_j ζ_ij with respect to the followers' positions at
    p = p* (since ∂β_ij/∂p_j = P_{β_ij}/‖η_ij‖ = −∂β_ij/∂p_i).
    """
    p_star = np.asarray(p_star, dtype=float)
    n, d = p_star.shape
    edges = np.asarray(edges, dtype=int).reshape(-1, 2)
    eta = formation.edge_vectors(p_star, edges)
    length = np.linalg.norm(eta, axis=-1)
    P = formation.projections(eta / length[:, None]) / length[:, None, None]
    B = np.zeros((n * d, n * d))
    for (i, j), Pk in zip(edges, P, strict=True):
        si, sj = slice(i * d, (i + 1) * d), slice(j * d, (j + 1) * d)
        B[si, si] += Pk
        B[sj, sj] += Pk
        B[si, sj] -= Pk
        B[sj, si] -= Pk
    s = n_leaders * d
    return B[s:, s:]


def zoh_lag_critical_gain(period: float, lag: float) -> float:
    """a_crit: the loop ẋ = v, lag·v̇ = u − v, u = −a x(kT) (ZOH, period T) is stable iff
    0 < a < a_crit.

    Exact discretisation with e = exp(−T/τ), b1 = T − τ(1 − e), b2 = 1 − e gives the
    characteristic polynomial z² − (1 + e − a b1) z + e + a (τ(1 − e)² − b1 e). Jury's
    conditions: z = 1 holds for every a > 0; z = −1 needs
    a (b1 (1 + e) − τ (1 − e)²) < 2 (1 + e); |det| < 1 needs a (τ (1 − e)² − b1 e) < 1 − e.
    Without lag this is a < 2/T, the forward-Euler limit. Units: 1/s.
    """
    if period <= 0:
        raise ValueError("period must be positive")
    if lag <= 0:
        return 2.0 / period
    e = math.exp(-period / lag)
    b1 = period - lag * (1.0 - e)
    limits = []
    c_flip = b1 * (1.0 + e) - lag * (1.0 - e) ** 2
    if c_flip > 0:
        limits.append(2.0 * (1.0 + e) / c_flip)
    c_det = lag * (1.0 - e) ** 2 - b1 * e
    if c_det > 0:
        limits.append((1.0 - e) / c_det)
    return min(limits) if limits else math.inf


def peak_edge_gain(law: str, gain: float, bound_max: float, epsilon: float, delta: float) -> float:
    """κ: the largest slope of one edge's term of the law with respect to ζ (1/rad · m/s).

    (51)+(52): 1 + Γ Q_max/ε. Regularised (9): k_f + R_max/δ². Baseline: k.
    (37) and the literal (9): ∞ (their slope is unbounded as ζ → 0).
    """
    if law == "continuous":
        return 1.0 + gain * bound_max / epsilon
    if law == "fault_tolerant":
        return gain + bound_max / delta**2
    if law == "baseline":
        return gain
    return math.inf


@dataclass(frozen=True, slots=True)
class SampledLoop:
    """The sampled-loop rule evaluated for one mission."""

    law: str
    rate_hz: float
    lag: float  # s
    lambda_w: float  # λ_max(B^w_ff), 1/m
    edge_gain: float  # κ
    loop_gain: float  # g = κ λ_w, 1/s
    critical_gain: float  # a_crit(T, lag), 1/s
    limit: float  # MARGIN · a_crit, 1/s
    layer: str | None  # "epsilon" | "delta" | None
    layer_value: float | None
    layer_min: float | None  # smallest accepted epsilon/delta (inf: none works)
    layer_stable: float | None  # smallest linearly stable epsilon/delta

    @property
    def ok(self) -> bool:
        return self.loop_gain <= self.limit

    def to_dict(self) -> dict[str, object]:
        def num(x: float | None) -> float | None:
            return None if x is None or not math.isfinite(x) else float(x)

        return {
            "law": self.law,
            "rate_hz": self.rate_hz,
            "lag": self.lag,
            "margin": MARGIN,
            "lambda_w": self.lambda_w,
            "edge_gain": num(self.edge_gain),
            "loop_gain": num(self.loop_gain),
            "loop_gain_times_period": num(self.loop_gain / self.rate_hz),
            "critical_gain": num(self.critical_gain),
            "limit": num(self.limit),
            "ok": self.ok,
            "layer": self.layer,
            "layer_value": self.layer_value,
            "layer_min": num(self.layer_min),
            "layer_stable": num(self.layer_stable),
        }


def _layer_min(law: str, gain: float, bound_max: float, lam_w: float, allowed: float) -> float:
    """Smallest ε (or δ) whose loop gain κ λ_w stays within ``allowed`` (inf if none does)."""
    if law == "continuous":
        room = allowed - lam_w  # the unit term of (51) takes λ_w
        return gain * bound_max * lam_w / room if room > 0 else math.inf
    room = allowed - gain * lam_w  # the k_f term of (9)
    return math.sqrt(bound_max * lam_w / room) if room > 0 else math.inf


def sampled_loop(
    p_star: NDArray[np.float64],
    edges: NDArray[np.intp],
    n_leaders: int,
    *,
    law: str,
    gain: float,
    bound_max: float,
    epsilon: float,
    delta: float,
    rate_hz: float,
    lag: float = VEHICLE_LAG,
) -> SampledLoop:
    """Evaluate the rule (module doc) for a formation, a law and a control rate."""
    lam_w = float(np.linalg.eigvalsh(weighted_follower_laplacian(p_star, edges, n_leaders))[-1])
    kappa_edge = peak_edge_gain(law, gain, bound_max, epsilon, delta)
    a_crit = zoh_lag_critical_gain(1.0 / rate_hz, lag)
    limit = MARGIN * a_crit
    layer = LAYER_LAWS.get(law)
    value = minimum = stable = None
    if layer is not None:
        value = epsilon if layer == "epsilon" else delta
        minimum = _layer_min(law, gain, bound_max, lam_w, limit)
        stable = _layer_min(law, gain, bound_max, lam_w, a_crit)
    return SampledLoop(
        law=law,
        rate_hz=rate_hz,
        lag=lag,
        lambda_w=lam_w,
        edge_gain=kappa_edge,
        loop_gain=kappa_edge * lam_w,
        critical_gain=a_crit,
        limit=limit,
        layer=layer,
        layer_value=value,
        layer_min=minimum,
        layer_stable=stable,
    )
