"""The offline simulator of (6)/(29): the paper's four cases as measured behaviour."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from support.expressions import simpleeval_vector

from gcs_bearing.control import formation
from gcs_bearing.control import laws as protocols
from gcs_bearing.mission import load_mission
from gcs_bearing.offline.simulate import SimulationError, random_starts, simulate, summary

CONFIGS = Path(__file__).resolve().parents[2] / "configs"

#: The --json keys of every run, and in addition those of --runs (docs/getting-started.md).
SINGLE_KEYS = {
    "mission",
    "law",
    "t_end",
    "formation_error",
    "max_follower_error",
    "converged_at",
    "min_distance",
    "max_command",
}
BATCH_KEYS = SINGLE_KEYS | {
    "runs",
    "formation_error_mean",
    "formation_error_max",
    "near_collisions",
}


def mission(name: str):
    return load_mission(CONFIGS / f"{name}.yaml")


@pytest.fixture(scope="module")
def case4_batch():
    m = mission("case4")
    starts = random_starts(m, 50, seed=0)
    return m, starts, simulate(m, starts=starts), simulate(m, starts=starts, law="baseline")


# ----------------------------------------------------------------------------- case 3


def test_case3_continuous_law_reaches_the_formation_without_collisions():
    m = mission("case3")
    r = simulate(m, until=20.0)
    assert r.method == "implicit"
    assert r.xi[0, -1] < 1e-3
    assert r.min_distance.min() > m.protocol.c == 1.2
    assert r.xi[0, 0] == pytest.approx(2.4, abs=1e-3)  # each follower starts 1.2 m off


def test_case3_implicit_step_agrees_with_the_stiff_adaptive_solver():
    m = mission("case3")
    implicit = simulate(m, until=10.0)
    lsoda = simulate(m, until=10.0, method="lsoda")
    assert lsoda.method == "lsoda" and lsoda.dt is None
    np.testing.assert_allclose(implicit.xi[0, ::100], lsoda.xi[0, ::100], rtol=0.02, atol=1e-5)


def test_case3_collision_free_37_converges_too():
    m = mission("case3")
    r = simulate(m, until=10.0, law="collision_free")
    assert r.law == "collision_free"
    assert r.xi[0, -1] < 1e-3
    assert r.min_distance.min() > 1.2


def test_case3_with_the_mission_speed_limit_still_converges_and_never_exceeds_it():
    m = mission("case3")
    r = simulate(m, until=10.0, max_speed="mission")
    assert r.max_speed == 5.0
    assert np.linalg.norm(r.u, axis=-1).max() <= 5.0 + 1e-9
    assert r.xi[0, -1] < 0.05


def test_eq73_sweep_orders_the_final_errors_by_gamma_and_gamma_001_does_not_converge():
    m = mission("case3-sweep")
    final = {g: simulate(m, until=20.0, gain=g).xi[0, -1] for g in (12.0, 2.0, 0.01)}
    assert final[12.0] < final[2.0] < final[0.01]
    assert final[12.0] < m.control.tolerance
    assert final[0.01] > m.control.tolerance


# ----------------------------------------------------------------------------- case 4


def test_case4_every_continuous_run_converges_and_no_baseline_run_does(case4_batch):
    _, starts, proposed, baseline = case4_batch
    assert proposed.p.shape == (50, proposed.t.shape[0], 6, 2)
    assert np.all((starts[:, 2:] >= -5) & (starts[:, 2:] <= 5))
    assert np.all(proposed.xi[:, -1] < 0.05)
    assert np.all(baseline.xi[:, -1] >= 0.05)
    assert baseline.xi[:, -1].mean() > 1.0  # the baseline stalls (mean ≈ 4.8 m from these starts)


def test_case4_summary_counts_near_collisions_instead_of_hiding_them(case4_batch):
    m, _, proposed, baseline = case4_batch
    for result, law in ((proposed, "continuous"), (baseline, "baseline")):
        s = summary(m, result, law)
        assert set(s) >= BATCH_KEYS
        assert s["law"] == law and len(s["runs"]) == 50
        counted = int(np.sum(result.min_distance.min(axis=1) < m.protocol.c))
        assert s["near_collisions"] == counted
        assert s["min_distance"] == pytest.approx(min(run["min_distance"] for run in s["runs"]))
        assert s["formation_error_max"] == pytest.approx(
            max(run["formation_error"] for run in s["runs"])
        )
        json.dumps(s)  # plain JSON
    # random starts break (39): some runs do pass closer than c
    assert summary(m, proposed)["near_collisions"] > 0
    assert summary(m, proposed)["converged_runs"] == 50
    assert summary(m, baseline)["converged_at"] is None


# ----------------------------------------------------------------------------- cases 1 and 2


def test_case1_regularised_9_reaches_the_3d_formation_by_30s():
    m = mission("case1")
    r = simulate(m, until=30.0)
    assert r.p.shape[-1] == 3
    assert r.xi[0, -1] < 0.05
    s = summary(m, r)
    assert s["converged_at"] is not None and s["converged_at"] < 30.0


def test_case2_regularised_9_reaches_the_formation_for_every_delay():
    m = mission("case2")
    delays = [0.5, 1.5, 3.0, 5.0]
    starts = np.repeat(m.geometry().p0[None], len(delays), axis=0)
    r = simulate(m, until=30.0, starts=starts, delay=delays)
    np.testing.assert_array_equal(r.delay, delays)
    assert np.all(r.xi[:, -1] < 0.05)
    assert summary(m, r)["delay"] == delays


def test_literal_9_does_not_converge_its_error_stalls():
    # (9) as written is ill-posed (R ζ/‖ζ‖²): with forward Euler and the mission's
    # 5 m/s limit the error stalls far above the tolerance (near 4 m at t = 5 s).
    m = mission("case1")
    r = simulate(
        m, until=5.0, law="fault_tolerant_literal", method="euler", dt=1e-3, max_speed="mission"
    )
    assert np.isfinite(r.p).all()
    assert r.xi[0, -1] > 1.0
    assert summary(m, r)["converged_at"] is None


# ----------------------------------------------------------------------------- the model itself


def direct_euler(m, starts: np.ndarray, delays: list[float], dt: float, steps: int) -> np.ndarray:
    """(29) stepped by hand from the mission's own evaluator: p(s) = p(0) for s < 0."""
    g = m.geometry()
    pairs, owner = formation.follower_edges(g.edges, g.n_leaders)
    beta_star = formation.bearings(g.p_star, pairs)
    law = protocols.make_law(m.protocol)
    drift, fault = m.simulation.drift(), m.simulation.actuator_fault()
    ids = g.ids[g.n_leaders :]
    out = []
    for run, tau in enumerate(delays):
        p = starts[run].copy()
        p[: g.n_leaders] = g.p_star[: g.n_leaders]
        history = [p[g.n_leaders :].copy()]
        lag = round(tau / dt)
        for n in range(steps):
            t = n * dt
            past = history[max(n - lag, 0)] if tau > 0 else p[g.n_leaders :]
            u = protocols.saturate(
                law(formation.bearings(p, pairs), beta_star, owner, len(ids), t), None
            )
            p[g.n_leaders :] = p[g.n_leaders :] + dt * (
                u + fault(t, ids, p[g.n_leaders :]) + drift(t, ids, past)
            )
            history.append(p[g.n_leaders :].copy())
        out.append(p)
    return np.stack(out)


def test_delay_buffer_matches_a_step_by_step_integration_of_29():
    # dt small enough for forward Euler to be stable in the δ layer (R/δ² ≈ 2e3 per edge),
    # so rounding differences are not amplified; two delays in one batch.
    m = mission("case2")
    delays = [0.02, 0.05]
    starts = np.repeat(m.geometry().p0[None], 2, axis=0)
    r = simulate(m, until=0.12, dt=2e-4, method="euler", starts=starts, delay=delays)
    assert r.dt == 2e-4 and r.method == "euler"
    np.testing.assert_allclose(r.p[:, -1], direct_euler(m, starts, delays, 2e-4, 600), atol=1e-10)


def test_delay_free_euler_matches_a_step_by_step_integration_of_6():
    m = mission("case3")
    starts = np.stack([m.geometry().p0, m.geometry().p0 + 0.1])
    r = simulate(m, until=0.1, dt=1e-4, method="euler", starts=starts)
    np.testing.assert_allclose(
        r.p[:, -1], direct_euler(m, starts, [0.0, 0.0], 1e-4, 1000), atol=1e-10
    )


def test_a_delay_stalls_the_drift_at_its_start_value_until_tau():
    # Followers at their targets, no fault, a drift that reads px: until τ the drift
    # sees p(0), so every follower moves on a straight line at constant speed φ(p(0)).
    data = {
        "name": "drift",
        "dimension": 2,
        "altitude": 10.0,
        "agents": [
            {"id": 1, "role": "leader", "target": [0.0, 0.0]},
            {"id": 2, "role": "leader", "target": [4.0, 0.0]},
            {"id": 3, "role": "follower", "target": [2.0, 3.0], "initial": [2.0, 3.0]},
        ],
        "edges": [[1, 3], [2, 3]],
        "protocol": {"law": "baseline", "gain": 1e-9},
        "simulation": {"nonlinearity": ["px/10", "0"], "delay": 0.5},
    }
    from gcs_bearing.mission import parse_mission

    m = parse_mission(data)
    r = simulate(m, until=1.0, dt=1e-3)
    k = int(np.flatnonzero(np.isclose(r.t, 0.5))[0])
    np.testing.assert_allclose(r.p[0, : k + 1, 2, 0], 2.0 + 0.2 * r.t[: k + 1], atol=1e-6)
    assert r.p[0, -1, 2, 0] > 2.0 + 0.2 * 1.0  # after τ the drift sees the moved follower


def test_the_simulators_expressions_give_simpleevals_values():
    rng = np.random.default_rng(8)
    for name in ("case1", "case2", "case3", "case3-sweep"):
        m = mission(name)
        ids = m.geometry().ids[2:]
        p = rng.normal(scale=5.0, size=(3, len(ids), m.dimension))
        for vec in (m.simulation.drift(), m.simulation.actuator_fault()):
            for t in (0.0, 1.7, np.linspace(0, 9, 3)[:, None]):
                reference = simpleeval_vector(vec, t, ids, p)
                np.testing.assert_allclose(vec(t, ids, p), reference, rtol=1e-14, atol=0)
                np.testing.assert_array_equal(vec(t, ids, p), reference)


def test_random_starts_put_followers_in_the_box_and_leaders_on_target():
    m = mission("case4")
    a = random_starts(m, 20, seed=3)
    g = m.geometry()
    assert a.shape == (20, 6, 2)
    np.testing.assert_array_equal(a[:, :2], np.broadcast_to(g.p_star[:2], (20, 2, 2)))
    assert np.all((a[:, 2:] >= -5) & (a[:, 2:] <= 5)) and a[:, 2:].std() > 2
    np.testing.assert_array_equal(a, random_starts(m, 20, seed=3))
    assert not np.array_equal(a, random_starts(m, 20, seed=4))


def test_one_run_summary_has_every_design_key_and_is_json():
    m = mission("case3")
    r = simulate(m, until=2.0, sample=0.05)
    s = summary(m, r)
    assert set(s) >= SINGLE_KEYS
    assert "runs" not in s
    assert r.t[1] == pytest.approx(0.05) and r.t[-1] == pytest.approx(2.0)
    assert s["t_end"] == pytest.approx(2.0)
    assert s["max_command"] == pytest.approx(np.linalg.norm(r.u, axis=-1).max())
    json.dumps(s)


def test_bad_arguments_are_refused_with_the_reason():
    m = mission("case3")
    with pytest.raises(SimulationError, match=r"starts must have shape \(K, 6, 2\)"):
        simulate(m, until=1.0, starts=np.zeros((2, 5, 2)))
    with pytest.raises(SimulationError, match="delay-free runs only"):
        simulate(mission("case2"), until=1.0, method="lsoda")
    with pytest.raises(SimulationError, match="method"):
        simulate(m, until=1.0, method="rk4")  # type: ignore[arg-type]
    with pytest.raises(SimulationError, match="until"):
        simulate(m, until=-1.0)
    with pytest.raises(SimulationError, match="runs"):
        random_starts(m, 0, seed=1)


def test_progress_reports_the_simulated_time_reached():
    reached: list[float] = []
    simulate(mission("case3"), until=3.0, progress=reached.append)
    assert reached == sorted(reached) and len(reached) >= 3
    assert reached[-1] == pytest.approx(3.0)


def test_adaptive_solver_gives_up_on_a_near_collision_instead_of_crawling():
    # Seed 0's second start sends two followers within 2 mm of each other at t ≈ 0.05 s;
    # LSODA's step collapses there (a start without the pass needs ~3 700 evaluations
    # for this second), while the default implicit step flies through.
    m = mission("case4")
    start = random_starts(m, 2, seed=0)[1:]
    with pytest.raises(SimulationError, match="stalled"):
        simulate(m, until=1.0, starts=start, method="lsoda", max_evaluations=15_000)
    r = simulate(m, until=1.0, starts=start)
    assert r.min_distance.min() < 0.05 and np.isfinite(r.p).all()


def test_radau_agrees_with_lsoda_on_case3():
    m = mission("case3")
    radau = simulate(m, until=3.0, method="radau")
    lsoda = simulate(m, until=3.0, method="lsoda")
    np.testing.assert_allclose(radau.xi[0, ::50], lsoda.xi[0, ::50], rtol=1e-3, atol=1e-6)
