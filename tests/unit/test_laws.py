"""The control laws (9), regularised (9), (37), (51)+(52) and the baseline, as pure functions."""

from __future__ import annotations

import inspect
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from gcs_bearing.control import formation
from gcs_bearing.control import laws as protocols
from gcs_bearing.control.laws import Law, make_law, saturate
from gcs_bearing.mission import load_mission

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
LAW_NAMES = list(protocols.WEIGHTS)
PARAMS = {"gain": 10.0, "bound": lambda t: 1.0 + t / (t + 1.0), "epsilon": 1e-3, "delta": 0.03}


def law(name: str) -> Law:
    """``name`` with the test parameters bound (its own, where another law ignores them)."""
    return Law(name, **PARAMS)


@pytest.fixture(scope="module")
def case3():
    m = load_mission(CONFIGS / "case3.yaml")
    g = m.geometry()
    pairs, owner = formation.follower_edges(g.edges, g.n_leaders)
    return m, g, pairs, owner, formation.bearings(g.p_star, pairs)


def measured(g, pairs, rng, runs: tuple[int, ...] = (), spread: float = 0.5) -> np.ndarray:
    p = np.broadcast_to(g.p_star, runs + g.p_star.shape).copy()
    p[..., g.n_leaders :, :] += rng.normal(scale=spread, size=(*runs, g.n_followers, g.d))
    return formation.bearings(p, pairs)


@pytest.mark.parametrize("name", LAW_NAMES)
def test_every_law_maps_edge_bearings_to_one_command_per_follower_with_batch_dims(case3, name):
    _, g, pairs, owner, beta_star = case3
    beta = measured(g, pairs, np.random.default_rng(1), runs=(3, 5))
    u = law(name)(beta, beta_star, owner, g.n_followers, 2.0)
    assert u.shape == (3, 5, g.n_followers, g.d)
    one = law(name)(beta[1, 2], beta_star, owner, g.n_followers, 2.0)
    np.testing.assert_allclose(u[1, 2], one, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", LAW_NAMES)
def test_zero_bearing_error_gives_exactly_the_zero_command(case3, name):
    _, g, _, owner, beta_star = case3
    u = law(name)(beta_star.copy(), beta_star, owner, g.n_followers, 3.0)
    assert np.all(u == 0.0)


@pytest.mark.parametrize("name", LAW_NAMES)
def test_laws_see_bearings_only_never_a_position(name):
    # A law is called with bearings and time; its edge weight sees ‖ζ_ij‖ and parameters.
    called = set(inspect.signature(Law.__call__).parameters)
    assert called == {"self", "beta", "beta_star", "owner", "n_followers", "t"}
    weighed = set(inspect.signature(protocols.WEIGHTS[name]).parameters)
    assert weighed == {"zeta_norm", "bound", "law"}


@settings(max_examples=80, deadline=None)
@given(
    data=st.data(),
    n_followers=st.integers(1, 12),
    edges=st.integers(0, 40),
    batch=st.integers(0, 2),
)
def test_an_edge_sum_is_the_one_hot_matrix_product_for_any_owners(data, n_followers, edges, batch):
    owner = np.array(
        data.draw(st.lists(st.integers(0, n_followers - 1), min_size=edges, max_size=edges)),
        dtype=np.intp,
    )  # unsorted, repeated, some followers without an edge
    shape = (3,) * batch + (edges, 2)
    terms = np.array(
        data.draw(
            st.lists(
                st.floats(-1e6, 1e6), min_size=int(np.prod(shape)), max_size=int(np.prod(shape))
            )
        )
    ).reshape(shape)
    one_hot = np.zeros((n_followers, edges))
    one_hot[owner, np.arange(edges)] = 1.0
    got = protocols.edge_sum(terms, owner, n_followers)
    assert got.shape == (3,) * batch + (n_followers, 2)
    np.testing.assert_allclose(got, one_hot @ terms, rtol=1e-12, atol=1e-6)


def test_an_edge_sum_built_once_gives_each_owners_grouping_every_time():
    first, second = (
        np.array([0, 0, 1, 2, 2, 2], dtype=np.intp),
        np.array([2, 1, 1, 0, 0, 1], dtype=np.intp),
    )
    terms = np.arange(12, dtype=float).reshape(6, 2)
    plans = {0: protocols.EdgeSum(first, 3), 1: protocols.EdgeSum(second, 3)}
    want = {
        k: np.stack([terms[a == i].sum(axis=0) for i in range(3)])
        for k, a in enumerate((first, second))
    }
    for k in (0, 1, 1, 0, 0, 1):
        np.testing.assert_array_equal(plans[k](terms), want[k])
        np.testing.assert_array_equal(protocols.edge_sum(terms, plans[k], 3), want[k])
        np.testing.assert_array_equal(protocols.edge_sum(terms, (first, second)[k], 3), want[k])
    np.testing.assert_array_equal(
        protocols.edge_sum(terms, first, 4)[3], [0.0, 0.0]
    )  # another N_f: its own


def test_a_sum_per_follower_collects_exactly_its_own_edges(case3):
    _, g, _, owner, _ = case3
    E = owner.shape[0]
    terms = np.arange(E * g.d, dtype=float).reshape(E, g.d)
    summed = protocols.edge_sum(terms, owner, g.n_followers)
    for i in range(g.n_followers):
        np.testing.assert_allclose(summed[i], terms[owner == i].sum(axis=0))


def test_baseline_is_k_times_the_sum_of_bearing_errors(case3):
    _, g, pairs, owner, beta_star = case3
    beta = measured(g, pairs, np.random.default_rng(2))
    u = Law("baseline", gain=3.0)(beta, beta_star, owner, g.n_followers, 0.0)
    zeta = beta - beta_star
    expected = np.stack([3.0 * zeta[owner == i].sum(axis=0) for i in range(g.n_followers)])
    np.testing.assert_allclose(u, expected, atol=1e-12)


def test_the_sign_makes_every_law_pull_the_formation_error_down(case3):
    # Lemma 2 (13): ξᵀ H̄ᵀ ζ ≥ 0, and u = −(H̄ᵀ ζ)_f, so Σ_i u_i · (p*_i − p_i) ≥ 0.
    _, g, pairs, owner, beta_star = case3
    rng = np.random.default_rng(3)
    for _ in range(20):
        p = g.p_star.copy()
        p[g.n_leaders :] += rng.normal(scale=0.4, size=(g.n_followers, g.d))
        beta = formation.bearings(p, pairs)
        xi = p[g.n_leaders :] - g.p_star[g.n_leaders :]
        for name in LAW_NAMES:
            u = law(name)(beta, beta_star, owner, g.n_followers, 1.0)
            assert float(np.sum(u * -xi)) > 0.0, name


def test_continuous_law_is_the_two_branch_boundary_layer_of_52(case3):
    _, g, _, owner, beta_star = case3
    rng = np.random.default_rng(4)
    eps, gamma, q = 1e-3, 10.0, 1.5
    for scale in (3e-4, 1e-3, 5e-3, 0.3):
        zeta = rng.normal(size=beta_star.shape)
        zeta *= (
            scale
            / np.linalg.norm(zeta, axis=-1, keepdims=True)
            * rng.uniform(0.5, 1.5, (len(zeta), 1))
        )
        n = np.linalg.norm(zeta, axis=-1, keepdims=True)
        phi_c = np.where(n > eps, q * zeta / n, q * zeta / eps)  # (52), branch by branch
        expected = protocols.edge_sum(zeta + gamma * phi_c, owner, g.n_followers)
        u = Law("continuous", gain=gamma, bound=q, epsilon=eps)(
            beta_star + zeta, beta_star, owner, g.n_followers, 0.0
        )
        np.testing.assert_allclose(u, expected, rtol=1e-10, atol=1e-12)


def test_the_52_boundary_layer_is_continuous_at_its_edge():
    beta_star = np.array([[1.0, 0.0]])
    owner = np.array([0])
    direction = np.array([0.6, 0.8])
    eps = 1e-3

    def u(norm: float) -> np.ndarray:
        law = Law("continuous", gain=10.0, bound=2.0, epsilon=eps)
        return law(beta_star + norm * direction, beta_star, owner, 1, 0.0)

    inside, at, outside = u(eps * (1 - 1e-9)), u(eps), u(eps * (1 + 1e-9))
    np.testing.assert_allclose(inside, at, rtol=1e-6)
    np.testing.assert_allclose(outside, at, rtol=1e-6)
    # and its size there is the Γ Q of the unit-vector branch (plus the ζ term)
    assert np.linalg.norm(at) == pytest.approx(10.0 * 2.0 + eps, rel=1e-9)


def test_regularised_9_equals_the_literal_9_outside_its_layer_and_stays_bounded_inside():
    beta_star = np.array([[0.0, 1.0], [1.0, 0.0]])
    owner = np.array([0, 0])
    far = beta_star + np.array([[0.2, 0.0], [0.0, -0.1]])
    literal = Law("fault_tolerant_literal", gain=20.0, bound=2.0)
    regularised = Law("fault_tolerant", gain=20.0, bound=2.0, delta=0.03)
    lit = literal(far, beta_star, owner, 1, 0.0)
    reg = regularised(far, beta_star, owner, 1, 0.0)
    np.testing.assert_allclose(reg, lit, rtol=1e-12)
    for tiny in (1e-3, 1e-6, 1e-9):
        near = beta_star + np.array([[tiny, 0.0], [0.0, 0.0]])
        reg = regularised(near, beta_star, owner, 1, 0.0)
        lit = literal(near, beta_star, owner, 1, 0.0)
        assert np.linalg.norm(reg) <= 2.0 / 0.03 + 1e-9  # R/δ
        assert np.linalg.norm(lit) == pytest.approx(20.0 * tiny + 2.0 / tiny, rel=1e-9)  # R/‖ζ‖


def test_collision_free_37_adds_a_unit_vector_per_edge(case3):
    beta_star = np.array([[1.0, 0.0]])
    zeta = np.array([[0.0, 1e-7]])
    u = Law("collision_free", gain=10.0, bound=2.0)(
        beta_star + zeta, beta_star, np.array([0]), 1, 0.0
    )
    np.testing.assert_allclose(u, [[0.0, 1e-7 + 20.0]], rtol=1e-9)


@pytest.mark.parametrize("name", LAW_NAMES)
def test_the_edge_weights_reproduce_each_law(case3, name):
    _, g, pairs, owner, beta_star = case3
    beta = measured(g, pairs, np.random.default_rng(5), runs=(4,), spread=0.05)
    beta[0, 0] = beta_star[0]  # one edge exactly at its target bearing
    law = Law(name=name, gain=7.0, bound=1.7, epsilon=0.02, delta=0.03)
    zeta = beta - beta_star
    weights = law.weights(np.linalg.norm(zeta, axis=-1), 1.7)
    np.testing.assert_allclose(
        protocols.edge_sum(weights[..., None] * zeta, owner, g.n_followers),
        law(beta, beta_star, owner, g.n_followers, 0.0),
        rtol=1e-10,
        atol=1e-12,
    )


def test_make_law_takes_the_missions_protocol_and_its_bound_expression(case3):
    m, g, pairs, owner, beta_star = case3
    law = make_law(m.protocol)
    assert (law.name, law.gain, law.epsilon) == ("continuous", 10.0, 1e-3)
    assert law.bound_at(1.0) == pytest.approx(1.5)
    beta = measured(g, pairs, np.random.default_rng(6))
    expected = Law("continuous", gain=10.0, bound=1.5, epsilon=1e-3)(
        beta, beta_star, owner, g.n_followers, 1.0
    )
    np.testing.assert_allclose(
        make_law(m.protocol)(beta, beta_star, owner, g.n_followers, 1.0), expected
    )
    assert make_law(m.protocol, law="baseline", gain=1.0).name == "baseline"


def test_unknown_law_and_bad_parameters_are_refused_by_name():
    with pytest.raises(protocols.UnknownLawError, match="'sliding'"):
        Law(name="sliding", gain=1.0)
    with pytest.raises(ValueError, match="epsilon"):
        Law(name="continuous", gain=1.0, epsilon=0.0)
    with pytest.raises(ValueError, match="owner"):
        protocols.edge_sum(np.zeros((2, 2)), np.array([0, 3]), 2)


def test_saturation_limits_the_norm_and_keeps_the_direction():
    u = np.array([[3.0, 4.0], [30.0, 40.0], [0.0, 0.0]])
    out = saturate(u, 5.0)
    np.testing.assert_allclose(out, [[3.0, 4.0], [3.0, 4.0], [0.0, 0.0]])
    np.testing.assert_allclose(saturate(u, None), u)
    # Near float's limit too, where ‖u‖ itself would overflow: the direction is kept.
    with np.errstate(over="raise", invalid="raise"):
        np.testing.assert_allclose(
            saturate(np.array([[1.7e308, -1.7e308]]), 5.0), [[5 / 2**0.5, -5 / 2**0.5]]
        )


def test_saturation_turns_a_non_finite_command_into_hover():
    u = np.array([[np.nan, 1.0], [np.inf, 0.0], [1e308, 1e308], [1.0, 1.0]])
    out = saturate(u, 5.0)
    assert np.isfinite(out).all()
    np.testing.assert_allclose(out[:2], 0.0)
    assert np.linalg.norm(out[2]) == pytest.approx(5.0)
    np.testing.assert_allclose(out[3], [1.0, 1.0])
    assert np.isfinite(saturate(u, None)).all()


@settings(max_examples=300, deadline=None)
@given(
    arrays(
        np.float64,
        st.tuples(st.integers(1, 6), st.integers(1, 3)),
        elements=st.floats(-1e150, 1e150, allow_nan=False) | st.sampled_from([0.0, 1.0, -2.5]),
    ),
    st.floats(min_value=1e-3, max_value=1e3),
)
def test_saturation_of_finite_commands_keeps_the_direction_and_scales_to_the_limit(u, limit):
    out = saturate(u, limit)
    norm = np.linalg.norm(u, axis=-1, keepdims=True)
    plain = (norm[:, 0] > 1e-100) & (
        norm[:, 0] < 1e100
    )  # where the textbook formula itself is exact
    expected = u * np.minimum(1.0, limit / np.where(norm > 0, norm, 1.0))
    np.testing.assert_allclose(out[plain], expected[plain], rtol=1e-12, atol=0.0)
    inside = norm[:, 0] <= limit
    np.testing.assert_array_equal(
        out[inside], u[inside]
    )  # a command within the limit is flown as is


@settings(max_examples=200, deadline=None)
@given(
    arrays(np.float64, (4, 3), elements=st.floats(allow_nan=True, allow_infinity=True, width=64)),
    st.floats(min_value=1e-3, max_value=1e3),
)
def test_saturation_never_returns_nan_or_inf_and_never_exceeds_the_limit(u, limit):
    out = saturate(u, limit)
    assert np.isfinite(out).all()
    assert np.all(np.linalg.norm(out, axis=-1) <= limit * (1 + 1e-12))
