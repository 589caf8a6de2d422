"""Each vehicle's delivered position rate, measured from its link's counter."""

from __future__ import annotations

import math

from gcs_bearing.fleet.rates import DeliveredRates


def test_rates_come_from_the_counts_between_samples_and_a_shortfall_is_named_once():
    rates = DeliveredRates((1, 2, 3), control_rate_hz=50.0)
    assert rates.sample([0, 0, 0], 10.0) == []  # a first sample only sets the baseline
    assert rates.as_dict() == {1: None, 2: None, 3: None}
    notes = rates.sample([50, 20, 0], 11.0)
    assert rates.as_dict() == {1: 50.0, 2: 20.0, 3: 0.0}
    # Agent 2 is below 80 % of 50 Hz; agent 3 is silent (that is a lost link, not a rate).
    (note,) = notes
    assert "agent 2:" in note and "20.0 Hz" in note and "(50 Hz)" in note and "50 ms" in note
    assert rates.sample([100, 40, 0], 12.0) == []  # named once
    assert math.isclose(rates.hz[1], 20.0)


def test_no_vehicle_is_named_before_the_formation_flies():
    rates = DeliveredRates((1,), control_rate_hz=50.0)
    rates.sample([0], 0.0, judge=False)
    assert rates.sample([10], 1.0, judge=False) == []  # prepare: the stream is still set up
    assert rates.as_dict() == {1: 10.0}
    assert len(rates.sample([20], 2.0)) == 1
