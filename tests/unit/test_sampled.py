"""The sampled-loop rule: how thin a boundary layer a control rate can fly."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from gcs_bearing.control import formation as F
from gcs_bearing.control import sampled as S
from gcs_bearing.mission import load_mission

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def spectral_radius(a: float, period: float, lag: float) -> float:
    """ρ of one mode of the ZOH loop, discretised by the matrix exponential (independent of S)."""
    A = np.array([[0.0, 1.0], [0.0, -1.0 / lag]])
    B = np.array([[0.0], [1.0 / lag]])
    M = expm(np.block([[A, B], [np.zeros((1, 3))]]) * period)
    Ad, Bd = M[:2, :2], M[:2, 2:]
    return float(np.abs(np.linalg.eigvals(Ad - Bd @ np.array([[a, 0.0]]))).max())


@pytest.mark.parametrize(
    "period, lag", [(0.02, 0.1), (0.01, 0.1), (0.004, 0.1), (0.02, 0.01), (0.1, 0.05)]
)
def test_critical_gain_is_where_the_sampled_loop_loses_stability(period, lag):
    a = S.zoh_lag_critical_gain(period, lag)
    assert spectral_radius(0.98 * a, period, lag) < 1.0 < spectral_radius(1.02 * a, period, lag)


def test_critical_gain_without_lag_is_the_forward_euler_limit():
    assert S.zoh_lag_critical_gain(0.02, 0.0) == pytest.approx(100.0)


def test_weighted_laplacian_is_the_jacobian_of_the_bearing_sum():
    """B^w_ff = −∂(Σ_j ζ_ij)/∂p_f at p*: the linearisation the rule rests on."""
    g = load_mission(CONFIGS / "case3.yaml").geometry()
    pairs, owner = F.follower_edges(g.edges, g.n_leaders)
    nf, d = g.n_followers, g.d

    def bearing_sum(p: np.ndarray) -> np.ndarray:
        z = F.bearings(p, pairs) - F.bearings(g.p_star, pairs)
        out = np.zeros((nf, d))
        np.add.at(out, owner, z)
        return out.reshape(-1)

    h = 1e-6
    J = np.zeros((nf * d, nf * d))
    for c in range(nf * d):
        p = g.p_star.copy()
        p[g.n_leaders + c // d, c % d] += h
        J[:, c] = bearing_sum(p) / h
    W = S.weighted_follower_laplacian(g.p_star, g.edges, g.n_leaders)
    assert np.allclose(-J, W, atol=1e-5)


def case3_loop(rate_hz: float, epsilon: float, law: str = "continuous") -> S.SampledLoop:
    g = load_mission(CONFIGS / "case3.yaml").geometry()
    return S.sampled_loop(
        g.p_star,
        g.edges,
        g.n_leaders,
        law=law,
        gain=10.0,
        bound_max=2.0,
        epsilon=epsilon,
        delta=epsilon,
        rate_hz=rate_hz,
    )


@pytest.mark.parametrize("rate_hz, epsilon", [(50, 0.1), (100, 0.05), (250, 0.02)])
def test_rule_accepts_the_layers_that_fly_in_the_sampled_data_model(rate_hz, epsilon):
    # Each rate's working point (docs/theory.md, Choosing ε for a sampled loop).
    assert case3_loop(rate_hz, epsilon).ok


@pytest.mark.parametrize("rate_hz, epsilon", [(50, 1e-3), (50, 0.095), (100, 0.045), (250, 0.016)])
def test_rule_refuses_the_layers_that_chatter(rate_hz, epsilon):
    # 1e-3 at 50 Hz chatters (g T ≈ 240); the others are just thinner than each rate's
    # smallest accepted layer, where the measured limit cycles grow.
    assert not case3_loop(rate_hz, epsilon).ok


def test_smallest_accepted_epsilon_sits_on_the_limit_and_grows_with_the_period():
    loops = [case3_loop(rate, 0.1) for rate in (250, 100, 50)]
    mins = [loop.layer_min for loop in loops]
    assert mins == sorted(mins)
    for loop in loops:
        at_min = case3_loop(loop.rate_hz, loop.layer_min)
        assert at_min.loop_gain == pytest.approx(at_min.limit)
        assert loop.layer_stable > loop.layer_min  # linear stability is the stricter line


def test_delta_rule_for_regularised_9_uses_gain_r_over_delta_squared():
    g = load_mission(CONFIGS / "case1.yaml").geometry()
    loop = S.sampled_loop(
        g.p_star,
        g.edges,
        g.n_leaders,
        law="fault_tolerant",
        gain=20.0,
        bound_max=2.0,
        epsilon=1.0,
        delta=0.03,
        rate_hz=50,
    )
    assert loop.edge_gain == pytest.approx(20.0 + 2.0 / 0.03**2)
    assert not loop.ok and loop.layer == "delta"
    fixed = S.sampled_loop(
        g.p_star,
        g.edges,
        g.n_leaders,
        law="fault_tolerant",
        gain=20.0,
        bound_max=2.0,
        epsilon=1.0,
        delta=loop.layer_min * 1.01,
        rate_hz=50,
    )
    assert fixed.ok


@pytest.mark.parametrize("law", ["collision_free", "fault_tolerant_literal"])
def test_discontinuous_laws_have_unbounded_gain(law):
    loop = case3_loop(1000, 0.1, law=law)
    assert math.isinf(loop.edge_gain) and not loop.ok and loop.layer is None
