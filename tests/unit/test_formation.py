"""Formation geometry (section II-A) as properties over random formations.

Random formations: N in 3..8 agents, d in 2..3, distinct points, a random
connected sensing graph (a random spanning tree plus random extra edges, each
edge randomly oriented).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from gcs_bearing.control import formation as F
from gcs_bearing.mission import load_mission

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
PROPERTY = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def formations(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray]:
    """``(p_star (N, d), edges (M, 2))`` with distinct points and a connected graph."""
    n = draw(st.integers(3, 8))
    d = draw(st.integers(2, 3))
    coords = st.floats(-10, 10, allow_nan=False, allow_infinity=False)
    p = np.array(draw(st.lists(st.lists(coords, min_size=d, max_size=d), min_size=n, max_size=n)))
    assume(F.min_distance(p) > 0.5)
    edges = set()
    for k in range(1, n):  # random spanning tree: connected
        edges.add((draw(st.integers(0, k - 1)), k))
    extra = draw(st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)), max_size=2 * n))
    edges |= {(min(a, b), max(a, b)) for a, b in extra if a != b}
    flips = draw(st.lists(st.booleans(), min_size=len(edges), max_size=len(edges)))
    oriented = [(j, i) if f else (i, j) for (i, j), f in zip(sorted(edges), flips, strict=True)]
    return p, np.array(oriented, dtype=int)


@PROPERTY
@given(formations())
def test_bearing_laplacian_is_symmetric_positive_semidefinite(f):
    p, edges = f
    B = F.bearing_laplacian(p, edges)
    assert np.allclose(B, B.T)
    assert np.linalg.eigvalsh(B).min() > -1e-9


@PROPERTY
@given(formations())
def test_bearing_laplacian_annihilates_the_target_and_translations(f):
    p, edges = f
    n, d = p.shape
    B = F.bearing_laplacian(p, edges)
    assert np.allclose(B @ p.reshape(-1), 0.0, atol=1e-9)
    assert np.allclose(B @ np.kron(np.ones((n, 1)), np.eye(d)), 0.0, atol=1e-9)


@PROPERTY
@given(formations())
def test_bearing_laplacian_rank_leaves_translation_and_scale_free(f):
    p, edges = f
    n, d = p.shape
    B = F.bearing_laplacian(p, edges)
    assert np.linalg.matrix_rank(B, tol=1e-8) <= d * n - d - 1


@PROPERTY
@given(formations())
def test_block_definition_and_incidence_form_1_agree(f):
    p, edges = f
    assert np.allclose(F.bearing_laplacian(p, edges), F.bearing_laplacian_incidence(p, edges))


@PROPERTY
@given(formations(), st.integers(0, 2**32 - 1), st.integers(1, 2))
def test_lemma_2_inequalities_11_12_13(f, seed, n_leaders):
    p_star, edges = f
    n, d = p_star.shape
    rng = np.random.default_rng(seed)
    p = p_star.copy()
    p[n_leaders:] += rng.normal(scale=rng.uniform(0.1, 5.0), size=(n - n_leaders, d))
    assume(F.min_distance(p) > 1e-3)  # Assumption 4: no coincident agents
    Hbar = np.kron(F.incidence(edges, n), np.eye(d))
    zeta = (F.bearings(p, edges) - F.bearings(p_star, edges)).reshape(-1)
    xi = (p - p_star).reshape(-1)
    assert p.reshape(-1) @ Hbar.T @ zeta >= -1e-9  # (11)
    assert p_star.reshape(-1) @ Hbar.T @ zeta <= 1e-9  # (12)
    assert xi @ Hbar.T @ zeta >= -1e-9  # (13)


@PROPERTY
@given(formations())
def test_a_follower_with_a_single_bearing_is_named_unpinned(f):
    """A follower seen along one bearing only can slide along it: B_ff is singular."""
    p, edges = f
    n, _d = p.shape
    # Make the last agent a pendant follower: one edge, to agent 0 (a leader).
    kept = np.array([e for e in edges if n - 1 not in e] + [(0, n - 1)], dtype=int)
    others = {int(a) for e in kept[:-1] for a in e}
    assume(others == set(range(n - 1)))  # the rest stays connected to something
    assert n - 1 in F.unpinned_followers(p, kept, n_leaders=1)
    assert F.lambda_min_ff(p, kept, n_leaders=1) < 1e-9


@pytest.mark.parametrize("case, lam", [("case1", 0.0563), ("case3", 0.1972)])
def test_paper_cases_are_unique_with_the_lambda_min_of_cases_md(case, lam):
    g = load_mission(CONFIGS / f"{case}.yaml").geometry()
    assert F.lambda_min_ff(g.p_star, g.edges, g.n_leaders) == pytest.approx(lam, abs=5e-5)
    assert F.unpinned_followers(g.p_star, g.edges, g.n_leaders) == []


def test_case1_hexagon_with_long_diagonals_only_is_flexible():
    """A hexagon braced by its three long diagonals alone is not bearing rigid."""
    g = load_mission(CONFIGS / "case1.yaml").geometry()
    ring = [0, 1, 9, 5, 4, 6]  # the z = 6 hexagon: agents 1, 2, 10, 6, 5, 7
    perimeter = [(ring[k], ring[(k + 1) % 6]) for k in range(6)]
    diagonals = [(ring[k], ring[k + 3]) for k in range(3)]
    p = g.p_star[ring, :2]  # in its own plane (in 3D the off-plane motion is free anyway)
    local = {a: k for k, a in enumerate(ring)}
    edges = np.array([(local[i], local[j]) for i, j in perimeter + diagonals])
    free = F.unpinned_followers(p, edges, n_leaders=2)
    assert free  # B_ff singular: some followers are not pinned
    assert all(k >= 2 for k in free)


def test_gain_bound_40_for_case3_is_9_007():
    g = load_mission(CONFIGS / "case3.yaml").geometry()
    lam = F.lambda_min_ff(g.p_star, g.edges, g.n_leaders)
    assert F.gamma_bound(g.n_followers, lam) == pytest.approx(9.007, abs=1e-3)
