"""The bearing sensor: positions in, per-follower bearings out, never a NaN."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_bearing.control import formation
from gcs_bearing.fleet.sensor import BearingSensor, SensorError
from gcs_bearing.mission import load_mission

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


@pytest.fixture(scope="module")
def case3():  # type: ignore[no-untyped-def]
    return load_mission(CONFIGS / "case3.yaml").geometry()


@pytest.fixture(scope="module")
def case1():  # type: ignore[no-untyped-def]
    return load_mission(CONFIGS / "case1.yaml").geometry()


def test_edges_are_the_followers_directed_edges(case3) -> None:  # type: ignore[no-untyped-def]
    sensor = BearingSensor(case3)
    pairs, owner = formation.follower_edges(case3.edges, case3.n_leaders)
    np.testing.assert_array_equal(sensor.pairs, pairs)
    np.testing.assert_array_equal(sensor.follower_of, owner)
    assert (sensor.pairs[:, 0] >= case3.n_leaders).all()  # tails are followers


def test_bearing_points_from_follower_to_neighbour_with_unit_length(case3) -> None:  # type: ignore[no-untyped-def]
    sensor = BearingSensor(case3)
    rng = np.random.default_rng(1)
    p = rng.uniform(-10, 10, size=(case3.n, case3.d))
    b = sensor.measure(p, np.zeros(case3.n))
    i, j = b.pairs[:, 0], b.pairs[:, 1]
    eta = p[j] - p[i]
    np.testing.assert_allclose(b.beta, eta / np.linalg.norm(eta, axis=1, keepdims=True))
    np.testing.assert_allclose(np.linalg.norm(b.beta, axis=1), 1.0)
    assert b.all_valid


def test_at_the_target_formation_beta_equals_beta_star(case1) -> None:  # type: ignore[no-untyped-def]
    sensor = BearingSensor(case1)  # 3D
    b = sensor.measure(case1.p_star, np.full(case1.n, 3.0))
    for k in range(case1.n_followers):
        beta, star, stamp = sensor.per_follower(b, k)
        assert beta.shape == star.shape == (len(sensor.edges_of(k)), 3)
        np.testing.assert_allclose(beta, star, atol=1e-12)
        assert stamp == 3.0


def test_stamp_is_the_older_end(case3) -> None:  # type: ignore[no-untyped-def]
    sensor = BearingSensor(case3)
    stamps = np.arange(case3.n, dtype=float) * 0.01 + 100.0
    b = sensor.measure(case3.p0, stamps)
    np.testing.assert_allclose(b.stamp, np.minimum(stamps[b.pairs[:, 0]], stamps[b.pairs[:, 1]]))
    k = 0
    _, _, stamp = sensor.per_follower(b, k)
    assert stamp == b.stamp[b.follower_of == k].min()


def test_per_follower_returns_only_its_own_edges(case3) -> None:  # type: ignore[no-untyped-def]
    sensor = BearingSensor(case3)
    b = sensor.measure(case3.p0, np.zeros(case3.n))
    total = 0
    for k in range(case3.n_followers):
        beta, _, _ = sensor.per_follower(b, k)
        own = b.follower_of == k
        np.testing.assert_array_equal(beta, b.beta[own])
        assert (sensor.edges_of(k)[:, 0] == case3.n_leaders + k).all()
        total += beta.shape[0]
    assert total == sensor.n_edges


def test_coincident_ends_are_flagged_not_nan(case3) -> None:  # type: ignore[no-untyped-def]
    sensor = BearingSensor(case3)
    p = case3.p0.copy()
    follower = case3.n_leaders  # first follower
    neighbour = int(sensor.edges_of(0)[0, 1])
    p[follower] = p[neighbour]
    b = sensor.measure(p, np.ones(case3.n))
    assert np.isfinite(b.beta).all()
    bad = (b.pairs == [follower, neighbour]).all(axis=1) | (b.pairs == [neighbour, follower]).all(
        axis=1
    )
    assert bad.any()
    assert not b.valid[bad].any() and b.valid[~bad].all()
    assert np.isneginf(b.stamp[bad]).all()
    beta, _star, stamp = sensor.per_follower(b, 0)
    assert np.isfinite(beta).all() and np.isneginf(stamp)
    assert not sensor.follower_valid(b, 0)


def test_missing_position_makes_its_edges_invalid(case3) -> None:  # type: ignore[no-untyped-def]
    sensor = BearingSensor(case3)
    p = case3.p0.copy()
    p[0] = np.nan  # leader 1 not heard yet
    b = sensor.measure(p, np.zeros(case3.n))
    touches = (b.pairs == 0).any(axis=1)
    assert not b.valid[touches].any() and b.valid[~touches].all()
    assert np.isfinite(b.beta).all()


@pytest.mark.parametrize("shape", [(6, 3), (5, 2), (6,)])
def test_wrong_shapes_are_refused(case3, shape) -> None:  # type: ignore[no-untyped-def]
    sensor = BearingSensor(case3)
    with pytest.raises(SensorError, match="positions: expected shape \\(6, 2\\)"):
        sensor.measure(np.zeros(shape), np.zeros(6))


def test_wrong_stamp_shape_and_follower_index_are_refused(case3) -> None:  # type: ignore[no-untyped-def]
    sensor = BearingSensor(case3)
    with pytest.raises(SensorError, match="stamps"):
        sensor.measure(case3.p0, np.zeros(5))
    b = sensor.measure(case3.p0, np.zeros(6))
    with pytest.raises(SensorError, match="follower index 4"):
        sensor.per_follower(b, 4)


def test_a_measurement_cannot_be_modified_downstream(case3) -> None:  # type: ignore[no-untyped-def]
    b = BearingSensor(case3).measure(case3.p0, np.zeros(case3.n))
    for a in (b.beta, b.stamp, b.valid, b.pairs, b.follower_of):
        with pytest.raises(ValueError):
            a[0] = 0


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_bearings_are_unit_and_follow_the_geometry_for_random_fleets(seed: int) -> None:
    geo = load_mission(CONFIGS / "case1.yaml").geometry()
    sensor = BearingSensor(geo)
    rng = np.random.default_rng(seed)
    p = rng.normal(scale=20.0, size=(geo.n, geo.d))
    b = sensor.measure(p, rng.uniform(0, 10, geo.n))
    assert b.all_valid
    np.testing.assert_allclose(np.linalg.norm(b.beta, axis=1), 1.0)
    # β_ij = −β_ji wherever both ends are followers (each senses the other)
    rows = {(int(i), int(j)): k for k, (i, j) in enumerate(b.pairs)}
    for (i, j), k in rows.items():
        if (j, i) in rows:
            np.testing.assert_allclose(b.beta[k], -b.beta[rows[(j, i)]])


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.0, 1.0))
def test_a_missing_stamp_makes_only_its_agents_edges_stale_and_keeps_their_bearings(
    seed: int, p_nan: float
) -> None:
    geo = load_mission(CONFIGS / "case1.yaml").geometry()
    sensor = BearingSensor(geo)
    rng = np.random.default_rng(seed)
    p = rng.normal(scale=20.0, size=(geo.n, geo.d))
    t = rng.uniform(0, 5, size=geo.n)
    t[rng.random(geo.n) < p_nan] = np.nan  # a stamp not known (an agent never heard)
    b = sensor.measure(p, t)
    assert b.all_valid  # every geometry is fine: the bearings stand
    np.testing.assert_allclose(np.linalg.norm(b.beta, axis=1), 1.0)
    i, j = sensor.pairs[:, 0], sensor.pairs[:, 1]
    unknown = np.isnan(t[i]) | np.isnan(t[j])
    assert np.isneginf(b.stamp[unknown]).all()
    np.testing.assert_array_equal(b.stamp[~unknown], np.minimum(t[i], t[j])[~unknown])
