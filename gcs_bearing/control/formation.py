"""Formation geometry of the paper, section II-A, vectorised.

Shapes, used throughout:

- ``p``      ``(N, d)``  agent positions (leaders first), metres
- ``edges``  ``(M, 2)``  oriented edges as zero-based agent indices; edge k is
  ``(i, j)`` with tail i and head j, so that η_k = p_j − p_i (= H̄ p)
- ``eta``    ``(M, d)``  edge vectors η_k
- ``beta``   ``(M, d)``  bearings β_k = η_k / ‖η_k‖
- ``P``      ``(M, d, d)`` projections P_β = I_d − β βᵀ
- ``B``      ``(dN, dN)`` bearing Laplacian of the target formation

Leading batch dimensions ``(..., N, d)`` are accepted where noted.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "Bounds",
    "bearing_laplacian",
    "bearing_laplacian_incidence",
    "bearings",
    "collision_free",
    "edge_vectors",
    "follower_edges",
    "formation_error",
    "gamma_bound",
    "incidence",
    "kappa",
    "kf_bound",
    "lambda_min_ff",
    "min_distance",
    "omega_radius",
    "partition",
    "projections",
    "psi",
    "scale",
    "unpinned_followers",
]


def follower_edges(
    edges: NDArray[np.intp], n_leaders: int
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """The directed edges each follower senses: ``(pairs (E, 2), owner (E,))``.

    For every undirected edge and each follower end i, one row ``(i, j)`` (j ∈ N_i),
    grouped by follower in index order. ``owner[e]`` is the follower's position
    among the followers (``i − n_leaders``). A law sums its per-edge terms over
    rows with the same owner; this is the only structure a controller needs.
    """
    edges = np.asarray(edges, dtype=int).reshape(-1, 2)
    rows = [(i, j) for i, j in edges if i >= n_leaders] + [
        (j, i) for i, j in edges if j >= n_leaders
    ]
    rows.sort(key=lambda r: (r[0], r[1]))
    pairs = np.array(rows, dtype=int).reshape(-1, 2)
    return pairs, pairs[:, 0] - n_leaders


def incidence(edges: NDArray[np.intp], n: int) -> NDArray[np.float64]:
    """Incidence matrix H ``(M, N)`` of the oriented graph: −1 at the tail i, +1 at the head j.

    With this orientation η = H̄ p, H̄ = H ⊗ I_d, and H 1_N = 0.
    """
    edges = np.asarray(edges, dtype=int).reshape(-1, 2)
    m = edges.shape[0]
    H = np.zeros((m, n))
    rows = np.arange(m)
    H[rows, edges[:, 0]] = -1.0
    H[rows, edges[:, 1]] = 1.0
    return H


def edge_vectors(p: NDArray[np.float64], edges: NDArray[np.intp]) -> NDArray[np.float64]:
    """η_k = p_j − p_i, ``(..., N, d)`` -> ``(..., M, d)``."""
    p = np.asarray(p, dtype=float)
    edges = np.asarray(edges, dtype=int).reshape(-1, 2)
    return p[..., edges[:, 1], :] - p[..., edges[:, 0], :]


def bearings(p: NDArray[np.float64], edges: NDArray[np.intp]) -> NDArray[np.float64]:
    """β_k = η_k / ‖η_k‖, ``(..., N, d)`` -> ``(..., M, d)``. Coincident ends give NaN."""
    eta = edge_vectors(p, edges)
    with np.errstate(invalid="ignore", divide="ignore"):
        beta: NDArray[np.float64] = eta / np.linalg.norm(eta, axis=-1, keepdims=True)
    return beta


def projections(beta: NDArray[np.float64]) -> NDArray[np.float64]:
    """P_β = I_d − β βᵀ for each bearing, ``(..., M, d)`` -> ``(..., M, d, d)``."""
    beta = np.asarray(beta, dtype=float)
    d = beta.shape[-1]
    return np.eye(d) - beta[..., :, None] * beta[..., None, :]


def bearing_laplacian(p_star: NDArray[np.float64], edges: NDArray[np.intp]) -> NDArray[np.float64]:
    """B from its block definition (section II-A): −P_{β*_ij} off the diagonal, Σ_k P_{β*_ik}
    on it."""
    p_star = np.asarray(p_star, dtype=float)
    n, d = p_star.shape
    P = projections(bearings(p_star, edges))
    B = np.zeros((n * d, n * d))
    for (i, j), Pk in zip(np.asarray(edges, dtype=int).reshape(-1, 2), P, strict=True):
        si, sj = slice(i * d, (i + 1) * d), slice(j * d, (j + 1) * d)
        B[si, sj] -= Pk
        B[sj, si] -= Pk  # P_{β_ji} = P_{β_ij}: the graph is undirected
        B[si, si] += Pk
        B[sj, sj] += Pk
    return B


def bearing_laplacian_incidence(
    p_star: NDArray[np.float64], edges: NDArray[np.intp]
) -> NDArray[np.float64]:
    """B = H̄ᵀ diag(P_{β*_k}) H̄, eq. (1)."""
    p_star = np.asarray(p_star, dtype=float)
    n, d = p_star.shape
    edges = np.asarray(edges, dtype=int).reshape(-1, 2)
    Hbar = np.kron(incidence(edges, n), np.eye(d))
    P = projections(bearings(p_star, edges))
    m = edges.shape[0]
    D = np.zeros((m * d, m * d))
    for k in range(m):
        D[k * d : (k + 1) * d, k * d : (k + 1) * d] = P[k]
    B: NDArray[np.float64] = Hbar.T @ D @ Hbar
    return B


def partition(
    B: NDArray[np.float64], n_leaders: int, d: int
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The partition of eq. (2): ``(B_ll, B_lf, B_ff)``."""
    s = n_leaders * d
    return B[:s, :s], B[:s, s:], B[s:, s:]


def lambda_min_ff(p_star: NDArray[np.float64], edges: NDArray[np.intp], n_leaders: int) -> float:
    """λ_min(B_ff); positive iff the target formation is unique (Lemma 1)."""
    d = np.asarray(p_star).shape[1]
    _, _, Bff = partition(bearing_laplacian(p_star, edges), n_leaders, d)
    return float(np.linalg.eigvalsh(Bff)[0])


def unpinned_followers(
    p_star: NDArray[np.float64], edges: NDArray[np.intp], n_leaders: int, tol: float = 1e-9
) -> list[int]:
    """Followers left free when B_ff is singular (Lemma 1 / Assumption 3).

    Returns the zero-based agent indices of the followers that move in some null
    vector of B_ff (they can slide without changing any target bearing); empty
    when the target formation is unique.
    """
    p_star = np.asarray(p_star, dtype=float)
    n, d = p_star.shape
    _, _, Bff = partition(bearing_laplacian(p_star, edges), n_leaders, d)
    # Every diagonal block of B is a sum of projections, so max |eig| <= 2 * max degree;
    # a Cholesky factorisation of B_ff - tol*scale*I is the cheap proof of uniqueness.
    scale = max(1.0, float(np.abs(np.diag(Bff)).max(initial=0.0)) * 2.0)
    try:
        np.linalg.cholesky(Bff - tol * scale * np.eye(Bff.shape[0]))
        return []
    except np.linalg.LinAlgError:
        pass
    w, V = np.linalg.eigh(Bff)
    null = V[:, w < tol * scale]
    if null.shape[1] == 0:
        return []
    motion = np.linalg.norm(null.reshape(n - n_leaders, d, -1), axis=(1, 2))
    return [n_leaders + int(k) for k in np.flatnonzero(motion > 1e-6)]


def scale(p: NDArray[np.float64]) -> NDArray[np.float64]:
    """S = ‖p − 1⊗p̄‖ / √N, section II-A; ``(..., N, d)`` -> ``(...)``."""
    p = np.asarray(p, dtype=float)
    centred = p - p.mean(axis=-2, keepdims=True)
    s: NDArray[np.float64] = np.sqrt((centred**2).sum(axis=(-2, -1)) / p.shape[-2])
    return s


def kappa(p_star: NDArray[np.float64]) -> float:
    """κ = min_{i≠j} ‖p*_i − p*_j‖ (Theorem 3)."""
    return float(min_distance(p_star))


@functools.cache
def _kdtree() -> Callable[[NDArray[np.float64]], Any]:
    """scipy's k-d tree class (imported on first use; scipy ships no type information)."""
    from scipy.spatial import cKDTree

    tree: Callable[[NDArray[np.float64]], Any] = cKDTree
    return tree


def min_distance(p: NDArray[np.float64]) -> NDArray[np.float64]:
    """Smallest distance between any two agents, ``(..., N, d)`` -> ``(...)``."""
    p = np.asarray(p, dtype=float)
    if p.ndim == 2 and p.shape[0] > 64 and np.isfinite(p).all():
        # A large fleet, every tick: nearest neighbours from a k-d tree, O(N log N) not O(N^2).
        return np.asarray(_kdtree()(p).query(p, k=2)[0][:, 1].min())
    diff = p[..., :, None, :] - p[..., None, :, :]
    dist = np.linalg.norm(diff, axis=-1)
    n = p.shape[-2]
    dist[..., np.arange(n), np.arange(n)] = np.inf
    smallest: NDArray[np.float64] = dist.min(axis=(-2, -1))
    return smallest


def formation_error(
    p: NDArray[np.float64], p_star: NDArray[np.float64], n_leaders: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """ξ = p − p* over the followers: ``(‖ξ‖ (...), ‖ξ_i‖ (..., N_f))``."""
    xi = np.asarray(p, dtype=float)[..., n_leaders:, :] - np.asarray(p_star)[n_leaders:, :]
    per = np.linalg.norm(xi, axis=-1)
    return np.sqrt((per**2).sum(axis=-1)), per


def kf_bound(n: int, n_followers: int, m: int, s0: float, lam: float, c: float) -> float:
    """Right-hand side of (23): k_f > 4 N N_f S_0 / (λ_min(B_ff) M c)."""
    return 4.0 * n * n_followers * s0 / (lam * m * c)


def gamma_bound(n_followers: int, lam: float) -> float:
    """Right-hand side of (40): Γ ≥ 2 √(N_f / λ_min(B_ff))."""
    return 2.0 * math.sqrt(n_followers / lam)


def collision_free(xi0_norm: float, kappa_value: float, c: float, n_followers: int) -> bool:
    """Condition (39): ‖ξ(0)‖ ≤ (κ − c) / √N_f."""
    return xi0_norm <= (kappa_value - c) / math.sqrt(n_followers)


def psi(epsilon: float, q: float, m: int, n_followers: int, lam: float, hbar_norm: float) -> float:
    """ψ(ε) of Theorem 4: (ε² Q² M² N_f ‖H̄‖ / λ_min³)^(1/4)."""
    value: float = (epsilon**2 * q**2 * m**2 * n_followers * hbar_norm / lam**3) ** 0.25
    return value


def omega_radius(psi_value: float, p_star_norm: float) -> float:
    """Radius of Ω (Theorem 4): ψ/(1 − ψ) ‖p*‖; infinite when ψ ≥ 1."""
    if psi_value >= 1.0:
        return math.inf
    return psi_value / (1.0 - psi_value) * p_star_norm


@dataclass(frozen=True, slots=True)
class Bounds:
    """The paper's sufficient conditions evaluated on one formation and start."""

    n: int
    n_followers: int
    m: int
    lambda_min: float
    kappa: float
    c: float
    s0: float
    xi0: float
    kf_required: float  # (23)
    gamma_required: float  # (40)
    collision_free_limit: float  # (39): (κ − c)/√N_f
    hbar_norm: float
    psi: float
    omega_radius: float

    @classmethod
    def evaluate(
        cls,
        p_star: NDArray[np.float64],
        p0: NDArray[np.float64],
        edges: NDArray[np.intp],
        n_leaders: int,
        epsilon: float,
        q_max: float,
        c: float | None = None,
    ) -> Bounds:
        """Evaluate every bound.

        ``c`` (the collision margin of Assumption 4) defaults to the smallest
        start-time distance between any two agents or κ/2, whichever is smaller;
        S_0 is taken as the larger of S(p*) and S(p0).
        """
        p_star = np.asarray(p_star, dtype=float)
        p0 = np.asarray(p0, dtype=float)
        n, d = p_star.shape
        nf = n - n_leaders
        m = int(np.asarray(edges).reshape(-1, 2).shape[0])
        lam = lambda_min_ff(p_star, edges, n_leaders)
        kap = kappa(p_star)
        if c is None:
            c = min(float(min_distance(p0)), kap / 2)
        s0 = float(max(scale(p_star), scale(p0)))
        xi0 = float(formation_error(p0, p_star, n_leaders)[0])
        hbar = float(np.linalg.norm(np.kron(incidence(edges, n), np.eye(d)), 2))
        ps = psi(epsilon, q_max, m, nf, lam, hbar)
        return cls(
            n=n,
            n_followers=nf,
            m=m,
            lambda_min=lam,
            kappa=kap,
            c=c,
            s0=s0,
            xi0=xi0,
            kf_required=kf_bound(n, nf, m, s0, lam, c),
            gamma_required=gamma_bound(nf, lam),
            collision_free_limit=(kap - c) / math.sqrt(nf),
            hbar_norm=hbar,
            psi=ps,
            omega_radius=omega_radius(ps, float(np.linalg.norm(p_star))),
        )
