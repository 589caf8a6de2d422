"""The followers' control laws: bearings in, velocity out.

Every law here is a pure, vectorised function of the measured bearings of one
follower's own edges, the target bearings, the time and its parameters. **No
function in this module sees a position**: that is what makes the protocols
bearing-only (Remark 2) and lets the same code run in the coordinator, in a
distributed ``gcs-bearing agent`` and in the offline simulator.

Shapes (``E`` directed follower-edges, see :func:`gcs_bearing.control.formation.follower_edges`):

- ``beta``       ``(..., E, d)``  measured bearings β_ij, row e = (i, j), j ∈ N_i
- ``beta_star``  ``(E, d)``       target bearings β*_ij
- ``owner``      ``(E,)``         follower index (0 .. N_f − 1) of row e's i
- returns        ``(..., N_f, d)`` velocity commands u_i, m/s

Leading batch dimensions ``...`` (several runs, several times) broadcast.

Sign convention: with β_ij = (p_j − p_i)/‖p_j − p_i‖ and ζ_ij = β_ij − β*_ij the
laws read u_i = +Σ_j (…); the opposite sign diverges (CASES.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Final

import numpy as np

if TYPE_CHECKING:  # mission imports pydantic; keep this module importable without it at runtime
    from gcs_bearing.mission import Protocol

__all__ = [
    "LAWS",
    "Bound",
    "Law",
    "UnknownLawError",
    "baseline",
    "bearing_error",
    "collision_free",
    "continuous",
    "edge_sum",
    "fault_tolerant",
    "fault_tolerant_literal",
    "make_law",
    "saturate",
    "velocity_command",
]

#: A bound R(t) / Q(t): a number or a callable of the time returning a scalar (array).
Bound = float | Callable[[float], "float | np.ndarray"]


class UnknownLawError(ValueError):
    """A law name that this module does not implement."""


# --------------------------------------------------------------------------- helpers

_SUM_CACHE: dict[tuple[bytes, int], tuple[np.ndarray | None, np.ndarray, np.ndarray]] = {}
_LAST_PLAN: list[tuple[np.ndarray, int, tuple[np.ndarray | None, np.ndarray, np.ndarray]] | None] = [None]


def _sum_plan(owner: np.ndarray, n_followers: int) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
    """How to sum edges per follower (cached per ``owner``): the edge order that groups them
    by follower (None: already grouped), where each non-empty group starts, and which
    followers have one."""
    last = _LAST_PLAN[0]
    # The same read-only array as last time (a batch's own, every tick): no key to build
    # (hashing the bytes of 900 edges is most of the lookup, and a tick runs it cold).
    if last is not None and last[0] is owner and last[1] == n_followers:
        return last[2]
    array = np.asarray(owner, dtype=np.intp)
    key = (array.tobytes(), int(n_followers))
    owner_in, owner = owner, array
    plan = _SUM_CACHE.get(key)
    if plan is None:
        if owner.size and (owner.min() < 0 or owner.max() >= n_followers):
            raise ValueError(f"owner indices must lie in 0..{n_followers - 1}, got {owner.min()}..{owner.max()}")
        order = np.argsort(owner, kind="stable")
        counts = np.bincount(owner, minlength=int(n_followers))
        present = np.flatnonzero(counts)
        starts = np.concatenate(([0], np.cumsum(counts[present])[:-1])).astype(np.intp)
        grouped = bool((order == np.arange(owner.size)).all())
        plan = (None if grouped else order, starts, present)
        if len(_SUM_CACHE) > 64:
            _SUM_CACHE.clear()
        _SUM_CACHE[key] = plan
    if isinstance(owner_in, np.ndarray) and not owner_in.flags.writeable:
        _LAST_PLAN[0] = (owner_in, n_followers, plan)
    return plan


def edge_sum(terms: np.ndarray, owner: np.ndarray, n_followers: int) -> np.ndarray:
    """Σ_{j ∈ N_i} of per-edge terms: ``(..., E, d)`` -> ``(..., N_f, d)``.

    Each follower's edges are added in edge order, contiguous (``np.add.reduceat``): no
    ``(N_f, E)`` one-hot matrix, which at 300 vehicles is 2 MB read every tick."""
    order, starts, present = _sum_plan(owner, n_followers)
    terms = np.asarray(terms, dtype=float)
    if order is not None:
        terms = terms[..., order, :]
    shape = terms.shape[:-2] + (int(n_followers), terms.shape[-1])
    if present.size == 0:
        return np.zeros(shape)
    sums = np.add.reduceat(terms, starts, axis=-2)
    if present.size == n_followers:
        return sums
    out = np.zeros(shape)
    out[..., present, :] = sums  # a follower without edges sums to zero
    return out


def bearing_error(beta: np.ndarray, beta_star: np.ndarray) -> np.ndarray:
    """ζ_ij = β_ij − β*_ij, ``(..., E, d)``."""
    out: np.ndarray = np.asarray(beta, dtype=float) - np.asarray(beta_star, dtype=float)
    return out


def _value(bound: Bound, t: float) -> float:
    """R(t) or Q(t) as a float."""
    return float(np.asarray(bound(t) if callable(bound) else bound, dtype=float))


def _norm(z: np.ndarray) -> np.ndarray:
    """‖ζ_ij‖ with a trailing axis kept, ``(..., E, 1)``."""
    out: np.ndarray = np.sqrt(np.einsum("...k,...k->...", z, z))[..., None]
    return out


# --------------------------------------------------------------------------- the laws


def fault_tolerant_literal(beta: np.ndarray, beta_star: np.ndarray, owner: np.ndarray,
                           n_followers: int, t: float, *, gain: float, bound: Bound) -> np.ndarray:
    """Eq. (9) **exactly as written** — ill-posed, kept for the record.

    u_i = k_f Σ_j ζ_ij + Σ_j Φ_i(ζ_ij),  Φ_i(ζ) = R(t) ζ/‖ζ‖²  (ζ ≠ 0),  0  (ζ = 0).

    WARNING: this law is ill-posed. ‖Φ_i(ζ)‖ = R/‖ζ‖ grows without bound as an
    edge's bearing error goes to zero, so whenever one ζ_ij passes near zero a
    single integration step throws the agent tens of metres. It does not
    converge under any step size tried (CASES.md); with saturation the error
    stalls near 4. Use :func:`fault_tolerant` (our regularised (9)) to fly.

    Parameters
    ----------
    beta : (..., E, d) measured bearings β_ij.
    beta_star : (E, d) target bearings β*_ij.
    owner : (E,) follower index of each row.
    n_followers : N_f.
    t : time, s (for R(t)).
    gain : k_f, 1/s·m.
    bound : R(t) = φ̃²(t) + f̃², eq. (10), m²/s².

    Returns
    -------
    (..., N_f, d) velocity commands, m/s. Exactly zero when every ζ_ij = 0.
    """
    z = bearing_error(beta, beta_star)
    n2 = np.einsum("...k,...k->...", z, z)[..., None]
    with np.errstate(divide="ignore", invalid="ignore"):
        comp = np.where(n2 > 0.0, z / np.where(n2 > 0.0, n2, 1.0), 0.0)
    return edge_sum(gain * z + _value(bound, t) * comp, owner, n_followers)


def fault_tolerant(beta: np.ndarray, beta_star: np.ndarray, owner: np.ndarray,
                   n_followers: int, t: float, *, gain: float, bound: Bound,
                   delta: float) -> np.ndarray:
    """Eq. (9) with our boundary-layer regularisation (not in the paper).

    u_i = k_f Σ_j ζ_ij + R(t) Σ_j ζ_ij / max(‖ζ_ij‖, δ)².

    Our addition: outside the layer ‖ζ‖ > δ this is (9) unchanged; inside it the
    compensation becomes the linear R ζ/δ², so its size R‖ζ‖/δ² ≤ R/δ stays
    bounded and goes to zero with ζ, and the command is continuous. The literal
    (9) (:func:`fault_tolerant_literal`) is ill-posed: R/‖ζ‖ is unbounded near
    ζ = 0. δ = 0.03 with dt = 1e-4 brings case 1 to ‖ξ‖ ≈ 0.005–0.025 (CASES.md).

    Parameters
    ----------
    beta, beta_star, owner, n_followers, t : as :func:`fault_tolerant_literal`.
    gain : k_f.
    bound : R(t).
    delta : δ > 0, the layer's width in bearing-error units (dimensionless).

    Returns
    -------
    (..., N_f, d) velocity commands, m/s.
    """
    z = bearing_error(beta, beta_star)
    scale = np.maximum(_norm(z), delta) ** 2
    return edge_sum(gain * z + _value(bound, t) * (z / scale), owner, n_followers)


def collision_free(beta: np.ndarray, beta_star: np.ndarray, owner: np.ndarray,
                   n_followers: int, t: float, *, gain: float, bound: Bound) -> np.ndarray:
    """Eq. (37): u_i = Σ_j ζ_ij + Γ Σ_j Φ̄_i(ζ_ij), Φ̄_i(ζ) = Q(t) ζ/‖ζ‖ (0 at ζ = 0).

    Discontinuous at ζ = 0 (a unit-vector term), hence chattering; see
    :func:`continuous` for (51).

    Parameters
    ----------
    beta, beta_star, owner, n_followers, t : as :func:`fault_tolerant_literal`.
    gain : Γ, m/s.
    bound : Q(t) = φ̃(t) + f̃, eq. (38), m/s.

    Returns
    -------
    (..., N_f, d) velocity commands, m/s.
    """
    z = bearing_error(beta, beta_star)
    n = _norm(z)
    with np.errstate(divide="ignore", invalid="ignore"):
        unit = np.where(n > 0.0, z / np.where(n > 0.0, n, 1.0), 0.0)
    return edge_sum(z + (gain * _value(bound, t)) * unit, owner, n_followers)


def continuous(beta: np.ndarray, beta_star: np.ndarray, owner: np.ndarray,
               n_followers: int, t: float, *, gain: float, bound: Bound,
               epsilon: float) -> np.ndarray:
    """Eq. (51) with the boundary layer (52).

    u_i = Σ_j ζ_ij + Γ Σ_j Φ̄_c(ζ_ij), Φ̄_c(ζ) = Q(t) ζ/‖ζ‖ for ‖ζ‖ > ε and
    Q(t) ζ/ε for ‖ζ‖ ≤ ε, i.e. Q(t) ζ / max(‖ζ‖, ε) — the same function, written
    without a branch. Continuous in ζ. Inside the layer the gain is ΓQ/ε (≈ 2e4
    for the paper's ε = 1e-3), which makes the closed loop stiff.

    Parameters
    ----------
    beta, beta_star, owner, n_followers, t : as :func:`fault_tolerant_literal`.
    gain : Γ, m/s.
    bound : Q(t), m/s.
    epsilon : ε > 0, the layer's width (dimensionless).

    Returns
    -------
    (..., N_f, d) velocity commands, m/s.
    """
    z = bearing_error(beta, beta_star)
    comp = z / np.maximum(_norm(z), epsilon)
    return edge_sum(z + (gain * _value(bound, t)) * comp, owner, n_followers)


def baseline(beta: np.ndarray, beta_star: np.ndarray, owner: np.ndarray,
             n_followers: int, t: float, *, gain: float) -> np.ndarray:
    """The traditional bearing-only law of [47] (section V-D): u_i = k Σ_j ζ_ij.

    Parameters
    ----------
    beta, beta_star, owner, n_followers, t : as :func:`fault_tolerant_literal`
        (``t`` is unused; kept so every law has one signature).
    gain : k.

    Returns
    -------
    (..., N_f, d) velocity commands, m/s.
    """
    return edge_sum(gain * bearing_error(beta, beta_star), owner, n_followers)


def saturate(u: np.ndarray, max_speed: float | None) -> np.ndarray:
    """Limit each follower's command to ``‖u_i‖ ≤ max_speed`` (direction kept).

    NaN-safe: a command with any non-finite component becomes zero (hover), so
    no NaN or inf is ever returned. ``max_speed=None`` only cleans non-finite rows.

    Parameters
    ----------
    u : (..., d) commands, m/s.
    max_speed : the norm limit, m/s (> 0), or None for no limit.

    Returns
    -------
    (..., d) commands, m/s, finite.
    """
    u = np.asarray(u, dtype=float)
    if max_speed is not None and max_speed > 0 and u.size:
        # The common case first, in a third of the operations (a tick runs this cold): every
        # ‖u_i‖² is finite, so nothing is NaN or inf and nothing overflows, and the plain
        # norm serves. It agrees with the scaled path to rounding (tests/test_protocols.py).
        n2 = np.einsum("...k,...k->...", u, u)
        if np.isfinite(n2).all():
            n = np.sqrt(n2)
            factor = np.divide(max_speed, n, out=np.ones_like(n), where=n > max_speed)
            return u * factor[..., None]
    return _saturate_scaled(u, max_speed)


def _saturate_scaled(u: np.ndarray, max_speed: float | None) -> np.ndarray:
    """:func:`saturate` for any input: NaN/inf rows to zero, norms taken overflow-safe."""
    finite = np.isfinite(u).all(axis=-1, keepdims=True)
    u = np.where(finite, u, 0.0)
    if max_speed is None:
        return u
    if not max_speed > 0:
        raise ValueError(f"max_speed must be positive, got {max_speed}")
    # ‖u‖ = m·r with m = max |u_k| and r = ‖u/m‖ in [1, √d], so that a huge finite command
    # does not overflow; where even m·r does (within √d of float's limit) the scale is taken
    # from r alone, so the direction is kept there too.
    m = np.abs(u).max(axis=-1, keepdims=True)
    safe = np.where(m > 0, m, 1.0)
    r = _norm(u / safe)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # in rows np.where drops
        n = m * r
        scale = np.where(np.isfinite(n), n / safe, r)  # = r, up to rounding
        factor = np.where(n > max_speed, (max_speed / safe) / np.where(scale > 0, scale, 1.0), 1.0)
    return u * factor


# --------------------------------------------------------------------------- dispatch

#: Law name (``protocol.law``) -> its function.
LAWS: Final[dict[str, Callable[..., np.ndarray]]] = {
    "fault_tolerant_literal": fault_tolerant_literal,
    "fault_tolerant": fault_tolerant,
    "collision_free": collision_free,
    "continuous": continuous,
    "baseline": baseline,
}


@dataclass(frozen=True, slots=True)
class Law:
    """One law with its parameters bound: ``law(beta, beta_star, owner, n_followers, t)``.

    ``bound`` is R(t) for (9) and Q(t) for (37)/(51) (a number or a callable of t);
    ``epsilon`` is used by ``continuous``, ``delta`` by ``fault_tolerant``.
    """

    name: str
    gain: float
    bound: Bound = 1.0
    epsilon: float = 1.0e-3
    delta: float = 0.03

    def __post_init__(self) -> None:
        if self.name not in LAWS:
            raise UnknownLawError(f"unknown law {self.name!r}; known: {', '.join(LAWS)}")
        for field in ("gain", "epsilon", "delta"):
            value = getattr(self, field)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"law {self.name}: {field} must be a positive finite number, got {value}")

    def bound_at(self, t: float) -> float:
        """R(t) or Q(t)."""
        return _value(self.bound, t)

    def edge_gain(self, zeta_norm: np.ndarray, bound: float | np.ndarray) -> np.ndarray:
        """The scalar weight g of each edge: every law here is u_i = Σ_j g(‖ζ_ij‖) ζ_ij.

        ``zeta_norm`` is ‖ζ_ij‖ ``(..., E)``; ``bound`` is R(t) or Q(t) at the time
        (a number, or an array broadcasting against ``zeta_norm``).
        (9): k_f + R/‖ζ‖² (0 at ζ = 0); regularised (9): k_f + R/max(‖ζ‖, δ)²;
        (37): 1 + ΓQ/‖ζ‖ (0 at ζ = 0); (51)/(52): 1 + ΓQ/max(‖ζ‖, ε); baseline: k.
        The simulator's linearly implicit step uses these weights to build its
        Jacobian approximation; tests check Σ g ζ against the law functions.
        """
        n = np.asarray(zeta_norm, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.name == "baseline":
                return np.full(n.shape, self.gain)
            if self.name == "continuous":
                return np.asarray(1.0 + self.gain * bound / np.maximum(n, self.epsilon))
            if self.name == "fault_tolerant":
                return np.asarray(self.gain + bound / np.maximum(n, self.delta) ** 2)
            if self.name == "collision_free":
                return np.where(n > 0, 1.0 + self.gain * bound / np.where(n > 0, n, 1.0), 1.0)
            return np.where(n > 0, self.gain + bound / np.where(n > 0, n, 1.0) ** 2, self.gain)

    def __call__(self, beta: np.ndarray, beta_star: np.ndarray, owner: np.ndarray,
                 n_followers: int, t: float) -> np.ndarray:
        """The commands ``(..., N_f, d)`` for bearings ``beta (..., E, d)`` at time ``t``."""
        return self.with_bound_value(self.bound_at(t))(beta, beta_star, owner, n_followers, t)

    def with_bound_value(self, value: float) -> Callable[..., np.ndarray]:
        """The law with R/Q frozen at ``value`` (callers that evaluate the bound themselves)."""
        fn = LAWS[self.name]
        if self.name == "baseline":
            return lambda b, bs, o, nf, t: fn(b, bs, o, nf, t, gain=self.gain)
        if self.name == "continuous":
            return lambda b, bs, o, nf, t: fn(b, bs, o, nf, t, gain=self.gain, bound=value,
                                              epsilon=self.epsilon)
        if self.name == "fault_tolerant":
            return lambda b, bs, o, nf, t: fn(b, bs, o, nf, t, gain=self.gain, bound=value,
                                              delta=self.delta)
        return lambda b, bs, o, nf, t: fn(b, bs, o, nf, t, gain=self.gain, bound=value)


def make_law(protocol: Protocol, *, law: str | None = None, gain: float | None = None,
             epsilon: float | None = None, delta: float | None = None) -> Law:
    """The :class:`Law` a mission's ``protocol`` section describes (overrides optional)."""
    return Law(
        name=law if law is not None else protocol.law,
        gain=float(gain if gain is not None else protocol.gain),
        bound=protocol.bound,
        epsilon=float(epsilon if epsilon is not None else protocol.epsilon),
        delta=float(delta if delta is not None else protocol.delta),
    )


def velocity_command(protocol: Protocol, beta: np.ndarray, beta_star: np.ndarray,
                     owner: np.ndarray, n_followers: int, t: float) -> np.ndarray:
    """Dispatch on ``protocol.law``: the unsaturated commands ``(..., N_f, d)``."""
    return make_law(protocol)(beta, beta_star, owner, n_followers, t)
