"""benchmarks/family.py's mission generator (no flights): every drawn mission is a valid
mission file that meets the family's conditions, and a seed gives the same family."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
import family

from gcs_bearing.control import formation
from gcs_bearing.mission import Mission
from gcs_bearing.offline.checks import check_mission

COUNT = 40
SEEDS = (1, 2, 3)


@pytest.fixture(scope="module")
def families() -> dict[int, list[dict]]:
    return {seed: family.draw_family(seed, COUNT) for seed in SEEDS}


@pytest.mark.parametrize("seed", SEEDS)
def test_every_drawn_mission_validates_and_meets_the_familys_conditions(families, seed):
    dims, leaders, sizes, delays = set(), set(), set(), []
    for data in families[seed]:
        mission = family.mission_of(data)  # pydantic validation, the cross-section checks
        assert isinstance(mission, Mission)
        geo = mission.geometry()
        assert 4 <= geo.n <= 12, mission.name
        assert geo.n_leaders in (2, 3), mission.name
        lam = formation.lambda_min_ff(geo.p_star, geo.edges, geo.n_leaders)
        assert lam >= 0.03, (mission.name, lam)  # B_ff non-singular, and well so
        assert np.linalg.matrix_rank(_b_ff(geo.p_star, geo.edges, geo.n_leaders)) == (
            (geo.n - geo.n_leaders) * mission.dimension
        )
        report = check_mission(mission)
        b = report.bounds
        assert b.c == mission.protocol.c
        assert b.xi0 <= (b.kappa - b.c) / math.sqrt(b.n_followers), mission.name  # (39)
        assert formation.min_distance(geo.p0) > b.c
        assert not report.refusals, mission.name
        assert family.qualifies(mission) is None
        assert 0.0 <= mission.simulation.delay <= 0.5
        # Default control settings: only the rate (its default, 50 Hz) is stated.
        assert data["control"] == {"rate_hz": 50}
        assert mission.control.rate_hz == 50.0
        assert mission.protocol.law == "continuous" and mission.control.tuning == "auto"
        dims.add(mission.dimension)
        leaders.add(geo.n_leaders)
        sizes.add(geo.n)
        delays.append(mission.simulation.delay)
    assert dims == {2, 3} and leaders == {2, 3}
    assert min(sizes) <= 5 and max(sizes) >= 11  # the range is used, not one size
    assert min(delays) < 0.1 and max(delays) > 0.4


def _b_ff(p_star: np.ndarray, edges: np.ndarray, n_leaders: int) -> np.ndarray:
    """The followers' block of the bearing Laplacian, built here from its definition:
    Σ over edges (i, j) of the projector I − g gᵀ onto the plane normal to the bearing."""
    n, d = p_star.shape
    b = np.zeros((n * d, n * d))
    for i, j in np.asarray(edges).tolist():
        g = (p_star[j] - p_star[i]) / np.linalg.norm(p_star[j] - p_star[i])
        proj = np.eye(d) - np.outer(g, g)
        for a, c, sign in ((i, i, 1), (j, j, 1), (i, j, -1), (j, i, -1)):
            b[a * d : (a + 1) * d, c * d : (c + 1) * d] += sign * proj
    return b[n_leaders * d :, n_leaders * d :]


def test_lambda_min_agrees_with_the_laplacian_built_from_its_definition(families):
    for data in families[1][:8]:
        geo = family.mission_of(data).geometry()
        low = float(np.linalg.eigvalsh(_b_ff(geo.p_star, geo.edges, geo.n_leaders)).min())
        assert low == pytest.approx(
            formation.lambda_min_ff(geo.p_star, geo.edges, geo.n_leaders), abs=1e-9
        )
        assert low >= 0.03


def test_the_drift_and_fault_are_the_papers_kinds_within_its_magnitudes(families):
    kinds = set()
    for data in families[1]:
        drawn = data["family"]
        assert drawn["drift"] in ("67", "70", "71") and drawn["fault"] in ("68", "72")
        kinds.add(drawn["drift"])
        kinds.add(drawn["fault"])
    assert kinds == {"67", "70", "71", "68", "72"}


def test_the_bound_covers_the_drawn_drift_and_fault(families):
    t = np.linspace(0.0, 60.0, 241)
    for data in families[1][:10]:
        mission = family.mission_of(data)
        geo = mission.geometry()
        sim = mission.simulation
        drift, fault = sim.drift(), sim.actuator_fault()
        assert drift is not None and fault is not None
        rng = np.random.default_rng(0)
        q = np.asarray(mission.protocol.bound(t), dtype=float)
        for i in geo.ids[geo.n_leaders :]:
            ids = np.array([float(i)])
            p = rng.uniform(-20.0, 20.0, (t.size, 1, mission.dimension))
            phi = drift(t[:, None], ids, p)[:, 0]
            f = fault(t[:, None], ids, p)[:, 0]
            # The paper's largest drift or fault is 1/3 per component.
            assert (np.abs(phi) <= 1.0 / 3.0 + 1e-9).all(), mission.name
            assert (np.abs(f) <= 1.0 / 3.0 + 1e-9).all(), mission.name
            norms = np.linalg.norm(phi, axis=-1) + np.linalg.norm(f, axis=-1)
            assert (norms <= q + 1e-9).all(), mission.name


def test_the_same_seed_draws_the_same_missions_and_another_seed_others(families):
    drawn = families[1]
    assert family.draw_family(1, 5) == drawn[:5]
    assert family.draw_mission(1, 7) == drawn[7]  # mission k does not depend on the count
    assert family.draw_family(2, 5) != drawn[:5]
