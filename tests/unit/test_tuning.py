"""The loop identifies each follower's velocity response and chooses its lead and integral."""

from __future__ import annotations

import numpy as np
import pytest
from support.fakefleet import case3

from gcs_bearing.control.integral import IntegralTerm
from gcs_bearing.control.tuning import INTEGRAL_MAX, PRIOR_LEAD, LoopTuning
from gcs_bearing.fleet.response import ResponseFit, fit_lag

T = 0.02  # 50 Hz


def _lagged(tau: float, seconds: float = 4.0, bias: float = 0.0, seed: int = 1):
    """Commands ``(K, 1, 2)`` (a new random step every 0.5 s) and the velocities of a
    first-order lag ``tau`` flying them plus a constant ``bias``, sampled at T."""
    rng = np.random.default_rng(seed)
    sub = 10
    a = 1.0 - np.exp(-T / sub / tau)
    v = np.zeros(2)
    us, vs = [], []
    u = np.zeros(2)
    for k in range(round(seconds / T)):
        if k % 25 == 0:
            u = rng.normal(0.0, 1.0, 2)
        us.append(u.copy())
        vs.append(v.copy())
        for _ in range(sub):
            v = v + a * (u + bias - v)
    return np.array(us)[:, None, :], np.array(vs)[:, None, :]


@pytest.mark.parametrize("tau", [0.1, 0.3, 0.8])
def test_a_first_order_lag_is_identified_from_its_commands_and_velocities(tau):
    u, v = _lagged(tau)
    got, excitation = fit_lag(u, v, T)
    assert abs(got[0] - tau) / tau < 0.1, got
    assert excitation[0] > 0.5


def test_commands_that_do_not_move_identify_nothing():
    u = np.full((200, 1, 2), 0.3)
    fit = ResponseFit(1, 2, T)
    for k in range(200):
        fit.record(u[k], u[k] + 0.2)  # a vehicle holding a fault's offset
    assert fit.fit().size == 0 and np.isnan(fit.tau[0])


def test_an_estimate_only_goes_down():
    fit = ResponseFit(1, 2, T)
    for tau, seed, expected in ((0.3, 1, 0.3), (1.5, 2, 0.3), (0.1, 3, 0.1)):
        u, v = _lagged(tau, seed=seed)
        for k in range(u.shape[0]):
            fit.record(u[k], v[k])
        fit.fit()
        assert abs(fit.tau[0] - expected) / expected < 0.1, (tau, fit.tau)


def test_auto_tuning_leads_by_the_identified_lag_and_scales_the_integral_to_it():
    m = case3(lead=None, integral=None)  # neither set: tuning auto chooses them
    ids = [a.id for a in m.agents]
    tuning = LoopTuning(m, ids, 2)
    assert tuning.identifies and tuning.has_integral
    assert (tuning.lead == PRIOR_LEAD).all() and (tuning.k_i == 0).all()
    notes = tuning.choose(np.array([0.85, 0.1, np.nan, 0.05]), np.array([0, 1, 2, 3]))
    np.testing.assert_allclose(tuning.lead[2:], [0.425, 0.05, PRIOR_LEAD, 0.025])
    np.testing.assert_allclose(tuning.k_i, [0.03 / 0.85**2, 3.0, 0.0, INTEGRAL_MAX])
    assert len(notes) == 3 and notes[0].startswith("agent 3: velocity response identified")
    # A small change is chosen but not logged again.
    assert tuning.choose(np.array([0.9, 0.1, np.nan, 0.05]), np.array([0])) == []
    assert tuning.lead[2] == 0.45


def test_explicit_values_win_and_tuning_off_flies_the_paper_law():
    ids = list(range(1, 7))
    explicit = LoopTuning(case3(lead=0.2, integral=1.0), ids, 2)
    assert not explicit.identifies
    assert (explicit.lead == 0.2).all() and (explicit.k_i == 1.0).all()
    off = LoopTuning(case3(tuning="off", lead=None, integral=None), ids, 2)
    assert not off.identifies and not off.has_integral
    assert (off.lead == 0.0).all()


def test_a_follower_with_no_integral_gain_accumulates_nothing():
    term = IntegralTerm(2, 2, np.array([0.0, 2.0]), 0.1, 5.0)
    out = term.apply(np.ones((2, 2)))
    assert term.value[0].tolist() == [0.0, 0.0]
    np.testing.assert_allclose(out[0], [1.0, 1.0])
    np.testing.assert_allclose(out[1], [1.2, 1.2])
    term.k_i[0] = 1.0  # gains may change between periods
    term.apply(np.ones((2, 2)))
    np.testing.assert_allclose(term.value[0], [0.1, 0.1])
