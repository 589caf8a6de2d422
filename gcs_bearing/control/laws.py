"""The followers' control laws: bearings in, velocity out.

Every law of the paper is a sum over a follower's own edges of a scalar weight times
the bearing error::

    u_i = Σ_{j ∈ N_i} g(‖ζ_ij‖) ζ_ij,      ζ_ij = β_ij − β*_ij

so each law is defined here exactly once, by its weight ``g`` (the ``*_weight``
functions, each citing its equation); :class:`Law` binds a weight to its parameters,
and the public law functions (:func:`continuous`, ...) are that one definition applied.
**No function in this module sees a position**: that is what makes the protocols
bearing-only (Remark 2) and lets the same code run in the coordinator, in a
distributed ``gcs-bearing agent`` and in the offline simulator.

Shapes (``E`` directed follower-edges, see :func:`gcs_bearing.control.formation.follower_edges`):

- ``beta``       ``(..., E, d)``   measured bearings β_ij, row e = (i, j), j ∈ N_i
- ``beta_star``  ``(E, d)``        target bearings β*_ij
- ``owner``      ``(E,)``          follower index (0 .. N_f − 1) of row e's i, or the
                                   :class:`EdgeSum` built from it once
- returns        ``(..., N_f, d)`` velocity commands u_i, m/s

Leading batch dimensions ``...`` (several runs, several times) broadcast.

Sign convention: with β_ij = (p_j − p_i)/‖p_j − p_i‖ the laws read u_i = +Σ_j (…);
the opposite sign diverges.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Final, Protocol

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:  # mission imports pydantic; this module stays importable without it
    from gcs_bearing.mission import Protocol as ProtocolSection

__all__ = [
    "Bound",
    "EdgeSum",
    "Law",
    "UnknownLawError",
    "bearing_error",
    "edge_sum",
    "make_law",
    "saturate",
]

#: A bound R(t) / Q(t): a number or a callable of the time returning a scalar (array).
Bound = float | Callable[[float], "float | NDArray[np.float64]"]


class UnknownLawError(ValueError):
    """A law name that this module does not implement."""


# --------------------------------------------------------------------------- sums over edges


class EdgeSum:
    """Σ_{j ∈ N_i} of per-edge terms for one fixed ``owner`` ``(E,)``.

    ``(..., E, d)`` -> ``(..., N_f, d)``.

    Built once for a set of edges (a controller, a batch, a simulated plant) and applied
    every tick. Each follower's edges are added in edge order, contiguously
    (``np.add.reduceat``): no ``(N_f, E)`` one-hot matrix. A follower without edges
    sums to zero.
    """

    __slots__ = ("_order", "_present", "_starts", "n_followers")

    def __init__(self, owner: NDArray[np.intp], n_followers: int) -> None:
        owner = np.asarray(owner, dtype=np.intp)
        if owner.size and (owner.min() < 0 or owner.max() >= n_followers):
            raise ValueError(
                f"owner indices must lie in 0..{n_followers - 1}, got {owner.min()}..{owner.max()}"
            )
        self.n_followers = int(n_followers)
        order = np.argsort(owner, kind="stable")
        counts = np.bincount(owner, minlength=self.n_followers)
        self._present = np.flatnonzero(counts)
        self._starts = np.concatenate(([0], np.cumsum(counts[self._present])[:-1])).astype(np.intp)
        grouped = bool((order == np.arange(owner.size)).all())
        self._order = None if grouped else order

    def __call__(self, terms: NDArray[np.float64]) -> NDArray[np.float64]:
        terms = np.asarray(terms, dtype=float)
        if self._order is not None:
            terms = terms[..., self._order, :]
        shape = (*terms.shape[:-2], self.n_followers, terms.shape[-1])
        if self._present.size == 0:
            return np.zeros(shape)
        sums = np.add.reduceat(terms, self._starts, axis=-2)
        if self._present.size == self.n_followers:
            return sums
        out = np.zeros(shape)
        out[..., self._present, :] = sums
        return out


def edge_sum(
    terms: NDArray[np.float64], owner: NDArray[np.intp] | EdgeSum, n_followers: int
) -> NDArray[np.float64]:
    """Σ_{j ∈ N_i} of per-edge terms ``(..., E, d)`` -> ``(..., N_f, d)`` (see :class:`EdgeSum`)."""
    plan = owner if isinstance(owner, EdgeSum) else EdgeSum(owner, n_followers)
    return plan(terms)


def bearing_error(beta: NDArray[np.float64], beta_star: NDArray[np.float64]) -> NDArray[np.float64]:
    """ζ_ij = β_ij − β*_ij, ``(..., E, d)``."""
    out: NDArray[np.float64] = np.asarray(beta, dtype=float) - np.asarray(beta_star, dtype=float)
    return out


def _value(bound: Bound, t: float) -> float:
    """R(t) or Q(t) as a float."""
    return float(np.asarray(bound(t) if callable(bound) else bound, dtype=float))


def _norm(z: NDArray[np.float64]) -> NDArray[np.float64]:
    """‖ζ_ij‖, ``(..., E)``."""
    out: NDArray[np.float64] = np.sqrt(np.einsum("...k,...k->...", z, z))
    return out


# --------------------------------------------------------------------------- the laws, by weight
#
# Each weight takes ‖ζ_ij‖ ``(..., E)``, the bound's value (R(t) or Q(t); a number, or an
# array broadcasting against ‖ζ‖) and the :class:`Law` whose parameters (gain, epsilon,
# delta) it reads, and returns g ``(..., E)``.


def fault_tolerant_literal_weight(
    zeta_norm: NDArray[np.float64], bound: float | NDArray[np.float64], law: Law
) -> NDArray[np.float64]:
    """(9) **exactly as written**: g = k_f + R/‖ζ‖² (the R term is 0 at ζ = 0).

    Ill-posed: ‖R ζ/‖ζ‖²‖ = R/‖ζ‖ grows without bound as an edge's bearing error goes
    to zero, so whenever one ζ_ij passes near zero a single integration step throws
    the agent tens of metres; it does not converge under any step size tried, and
    with saturation the error stalls near 4. Kept for the record; fly
    :func:`fault_tolerant_weight` (our regularised (9)).
    """
    n = np.asarray(zeta_norm, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(n > 0.0, law.gain + bound / np.where(n > 0.0, n, 1.0) ** 2, law.gain)


def fault_tolerant_weight(
    zeta_norm: NDArray[np.float64], bound: float | NDArray[np.float64], law: Law
) -> NDArray[np.float64]:
    """(9) with a boundary layer (our addition): g = k_f + R/max(‖ζ‖, δ)².

    Outside the layer ‖ζ‖ > δ this is (9) unchanged; inside it the compensation is the
    linear R ζ/δ², whose size R‖ζ‖/δ² ≤ R/δ stays bounded and goes to zero with ζ, so
    the command is continuous.
    """
    n = np.asarray(zeta_norm, dtype=float)
    return np.asarray(law.gain + bound / np.maximum(n, law.delta) ** 2)


def collision_free_weight(
    zeta_norm: NDArray[np.float64], bound: float | NDArray[np.float64], law: Law
) -> NDArray[np.float64]:
    """(37): g = 1 + ΓQ/‖ζ‖ (the Q term is 0 at ζ = 0).

    The Q term is Γ Q ζ/‖ζ‖, a unit vector: discontinuous at ζ = 0, hence chattering;
    (51) is its continuous version.
    """
    n = np.asarray(zeta_norm, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(n > 0.0, 1.0 + law.gain * bound / np.where(n > 0.0, n, 1.0), 1.0)


def continuous_weight(
    zeta_norm: NDArray[np.float64], bound: float | NDArray[np.float64], law: Law
) -> NDArray[np.float64]:
    """(51) with the boundary layer (52): g = 1 + ΓQ/max(‖ζ‖, ε).

    (52)'s Φ̄_c(ζ) = Q ζ/‖ζ‖ outside the layer and Q ζ/ε inside it is Q ζ/max(‖ζ‖, ε),
    continuous in ζ. Inside the layer the gain is ΓQ/ε (≈ 2e4 for ε = 1e-3), which
    makes the closed loop stiff and a sampled loop chatter unless ε is wide enough.
    """
    n = np.asarray(zeta_norm, dtype=float)
    return np.asarray(1.0 + law.gain * bound / np.maximum(n, law.epsilon))


def baseline_weight(
    zeta_norm: NDArray[np.float64], bound: float | NDArray[np.float64], law: Law
) -> NDArray[np.float64]:
    """The traditional bearing-only law (section V-D): g = k."""
    return np.full(np.shape(zeta_norm), float(law.gain))


class Weight(Protocol):
    """A law's edge weight g(‖ζ_ij‖) (see above)."""

    def __call__(
        self, zeta_norm: NDArray[np.float64], bound: float | NDArray[np.float64], law: Law, /
    ) -> NDArray[np.float64]: ...


#: Law name (``protocol.law``) -> its edge weight.
WEIGHTS: Final[dict[str, Weight]] = {
    "fault_tolerant_literal": fault_tolerant_literal_weight,
    "fault_tolerant": fault_tolerant_weight,
    "collision_free": collision_free_weight,
    "continuous": continuous_weight,
    "baseline": baseline_weight,
}
#: The laws whose command depends on a bound R(t) / Q(t).
BOUNDED: Final = frozenset(WEIGHTS) - {"baseline"}


@dataclass(frozen=True, slots=True)
class Law:
    """One law with its parameters bound: ``law(beta, beta_star, owner, n_followers, t)``.

    ``gain`` is k_f for (9), Γ for (37)/(51), k for the baseline; ``bound`` is R(t) for
    (9) and Q(t) for (37)/(51) (a number or a callable of t); ``epsilon`` is the layer of
    (52), ``delta`` that of the regularised (9).
    """

    name: str
    gain: float
    bound: Bound = 1.0
    epsilon: float = 1.0e-3
    delta: float = 0.03

    def __post_init__(self) -> None:
        if self.name not in WEIGHTS:
            raise UnknownLawError(f"unknown law {self.name!r}; known: {', '.join(WEIGHTS)}")
        for field in ("gain", "epsilon", "delta"):
            value = getattr(self, field)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(
                    f"law {self.name}: {field} must be a positive finite number, got {value}"
                )

    def bound_at(self, t: float) -> float:
        """R(t) or Q(t)."""
        return _value(self.bound, t)

    def weights(
        self, zeta_norm: NDArray[np.float64], bound: float | NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """The edge weights g(‖ζ_ij‖) ``(..., E)`` at the bound's value ``bound``."""
        return WEIGHTS[self.name](np.asarray(zeta_norm, dtype=float), bound, self)

    def commands(
        self,
        beta: NDArray[np.float64],
        beta_star: NDArray[np.float64],
        owner: NDArray[np.intp] | EdgeSum,
        n_followers: int,
        bound: float,
    ) -> NDArray[np.float64]:
        """u ``(..., N_f, d)`` with R/Q at the value ``bound`` (for callers that evaluate it
        once)."""
        z = bearing_error(beta, beta_star)
        return edge_sum(self.weights(_norm(z), bound)[..., None] * z, owner, n_followers)

    def __call__(
        self,
        beta: NDArray[np.float64],
        beta_star: NDArray[np.float64],
        owner: NDArray[np.intp] | EdgeSum,
        n_followers: int,
        t: float,
    ) -> NDArray[np.float64]:
        """u ``(..., N_f, d)`` for bearings ``beta (..., E, d)`` at time ``t``."""
        return self.commands(beta, beta_star, owner, n_followers, self.bound_at(t))


# --------------------------------------------------------------------------- saturation


def saturate(u: NDArray[np.float64], max_speed: float | None) -> NDArray[np.float64]:
    """Limit each command to ``‖u_i‖ ≤ max_speed`` (direction kept).

    NaN-safe: a command with any non-finite component becomes zero (hover), so no NaN
    or inf is ever returned; norms are taken without overflow, so a huge finite
    command keeps its direction. ``max_speed=None`` only cleans non-finite rows.

    Parameters
    ----------
    u : (..., d) commands, m/s.
    max_speed : the norm limit, m/s (> 0), or None for no limit.

    Returns
    -------
    (..., d) commands, m/s, finite.
    """
    u = np.asarray(u, dtype=float)
    finite = np.isfinite(u).all(axis=-1, keepdims=True)
    u = np.where(finite, u, 0.0)
    if max_speed is None:
        return u
    if not max_speed > 0:
        raise ValueError(f"max_speed must be positive, got {max_speed}")
    # ‖u‖ = m·r with m = max |u_k| and r = ‖u/m‖ in [1, √d]: a huge finite command does not
    # overflow; where even m·r does (within √d of float's limit) the scale comes from r alone.
    m = np.abs(u).max(axis=-1, keepdims=True)
    safe = np.where(m > 0, m, 1.0)
    r = _norm(u / safe)[..., None]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # in rows np.where drops
        n = m * r
        scale = np.where(np.isfinite(n), n / safe, r)  # = r, up to rounding
        factor = np.where(n > max_speed, (max_speed / safe) / np.where(scale > 0, scale, 1.0), 1.0)
    return u * factor


# --------------------------------------------------------------------------- from a mission


def make_law(
    protocol: ProtocolSection,
    *,
    law: str | None = None,
    gain: float | None = None,
    epsilon: float | None = None,
    delta: float | None = None,
) -> Law:
    """The :class:`Law` a mission's ``protocol`` section describes (overrides optional)."""
    return Law(
        name=law if law is not None else protocol.law,
        gain=float(gain if gain is not None else protocol.gain),
        bound=protocol.bound,
        epsilon=float(epsilon if epsilon is not None else protocol.epsilon),
        delta=float(delta if delta is not None else protocol.delta),
    )
