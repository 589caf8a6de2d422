"""What `check` predicts: the sampled loop flown offline against a stated vehicle response.

gcs_bearing.offline.held flies the coordinator's forming loop (its measuring points, bearing
sensor, controllers and command shaping: lead, saturation, integral, identification,
tuning, chatter guard) against vehicles of a stated velocity lag, with old telemetry and
the mission's faults and drift; `check` reports it and refuses a loop that limit-cycles.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from gcs_bearing.cli import app
from gcs_bearing.control.tuning import INTEGRAL_TIMES_TAU2, LEAD_SHARE
from gcs_bearing.mission import Mission, load_mission
from gcs_bearing.offline.held import (
    PX4_MULTICOPTER_LAG,
    default_lag,
    default_latency,
    predict_held,
)

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
#: The telemetry's age of case 3 by default: half a period of its 100 Hz stream plus 2 ms.
CASE3_LATENCY = 0.007


def mission(name: str, **sections: dict[str, Any]) -> Mission:
    """A shipped config with some fields of its sections replaced."""
    m = load_mission(CONFIGS / f"{name}.yaml")
    update = {k: getattr(m, k).model_copy(update=v) for k, v in sections.items()}
    return m.model_copy(update=update)


def run(*args: object):
    return CliRunner().invoke(app, [str(a) for a in args])


def test_a_mission_tuned_into_a_limit_cycle_is_refused_with_a_fix():
    # case3-mavlink's lead 0.1 s and integral 3 suit model (3)'s 0.1 s lag; on PX4's
    # multicopter response they limit-cycle (vehicle-sim's PX4 response, before the chatter
    # guard: 1.5 m, 85 % of the commands at the limit; predicted on a 0.65 s lag: 1 m).
    path = CONFIGS / "case3-mavlink.yaml"
    refused = run("check", path, "--lag", PX4_MULTICOPTER_LAG)
    assert refused.exit_code == 2
    assert refused.stdout == ""
    reason = refused.stderr
    assert "limit-cycles" in reason and "vehicle whose velocity lags by 0.65 s" in reason
    assert "fix: unset control.lead and control.integral" in reason
    # The fix is what the prediction flew: it holds within the mission's tolerance.
    fixed = mission("case3-mavlink", control={"lead": None, "integral": None})
    held = predict_held(fixed, lag=PX4_MULTICOPTER_LAG, latency=CASE3_LATENCY)
    assert held.stable and held.held_error < fixed.control.tolerance
    # --force flies past it, as the other refusals; the JSON carries the numbers and the fix.
    forced = run("check", path, "--lag", PX4_MULTICOPTER_LAG, "--json", "--force")
    assert forced.exit_code == 0
    data = json.loads(forced.stdout)
    p = data["prediction"]
    assert p["stable"] is False and p["held_error"] > 0.5
    assert p["lag"] == PX4_MULTICOPTER_LAG and p["lag_source"] == "--lag"
    assert p["fixes"] and p["fixes"][0]["stable"] is True
    assert p["fixes"][0]["held_error"] < 0.15
    assert data["forced"] and any(w.startswith("(--force) control.lead") for w in data["warnings"])


def test_the_same_mission_on_the_vehicle_it_was_tuned_for_passes():
    result = run("check", CONFIGS / "case3-mavlink.yaml")  # simulation.vehicle_model: paper
    assert result.exit_code == 0, result.stderr
    assert (
        "predicted held error at 50 Hz (vehicle lag 0.10 s, latency 0.007 s): 0.028 m, "
        "0 % saturated: ok"
    ) in result.stdout


def test_the_prediction_grows_with_the_vehicle_lag():
    # The law as printed (no lead, no integral): the slower the vehicle, the larger the error.
    plain = mission("case3-mavlink", control={"tuning": "off", "lead": None, "integral": None})
    held = [
        predict_held(plain, lag=lag, latency=CASE3_LATENCY, until=30.0).held_error
        for lag in (0.05, 0.2, 0.45)
    ]
    assert held[0] < held[1] < held[2]
    # A hand-tuned loop holds on its vehicle and swings a metre on one six times slower.
    tuned = mission("case3-mavlink")
    fast = predict_held(tuned, lag=0.1, latency=CASE3_LATENCY, until=30.0)
    slow = predict_held(tuned, lag=PX4_MULTICOPTER_LAG, latency=CASE3_LATENCY, until=30.0)
    assert fast.stable and fast.held_error < 0.05
    assert not slow.stable and slow.held_error > 10 * fast.held_error


def test_tuning_off_predicts_the_law_as_printed():
    off = mission("case3-px4", control={"tuning": "off"})
    p = predict_held(off, lag=PX4_MULTICOPTER_LAG, latency=CASE3_LATENCY, until=30.0)
    assert p.lead == 0.0 and p.integral == 0.0
    # ... which is the same loop as lead 0 and integral 0 written out under tuning auto,
    zero = mission("case3-px4", control={"lead": 0.0, "integral": 0.0})
    q = predict_held(zero, lag=PX4_MULTICOPTER_LAG, latency=CASE3_LATENCY, until=30.0)
    assert q.held_error == p.held_error and q.saturated_share == p.saturated_share
    # ... and not the loop the tuning chooses.
    auto = predict_held(
        mission("case3-px4"), lag=PX4_MULTICOPTER_LAG, latency=CASE3_LATENCY, until=30.0
    )
    assert auto.lead > 0 and auto.integral > 0 and auto.held_error != p.held_error


def test_explicit_values_win_over_the_automatic_tuning():
    p = predict_held(
        mission("case3-mavlink"), lag=PX4_MULTICOPTER_LAG, latency=CASE3_LATENCY, until=20.0
    )
    assert (p.lead, p.integral) == (0.1, 3.0)
    half = predict_held(
        mission("case3-px4", control={"lead": 0.2}), lag=0.65, latency=0.012, until=20.0
    )
    assert half.lead == 0.2 and half.integral > 0  # the integral is still the tuning's


def test_auto_tuning_flies_what_the_coordinator_chooses_for_the_response_it_identifies():
    # The coordinator's own identification sees the first-order response and its choice
    # follows: lead = tau/2, k_I = 0.03/tau^2 for the fitted tau (about the lag).
    lag = PX4_MULTICOPTER_LAG
    p = predict_held(mission("case3-px4"), lag=lag, latency=CASE3_LATENCY, until=30.0)
    assert p.lead == pytest.approx(LEAD_SHARE * lag, rel=0.3)
    assert p.integral == pytest.approx(INTEGRAL_TIMES_TAU2 / lag**2, rel=0.6)
    fast = predict_held(mission("case3-px4"), lag=0.1, latency=CASE3_LATENCY, until=30.0)
    assert fast.lead < p.lead and fast.integral > 10 * p.integral


def test_older_bearings_push_a_marginal_loop_into_a_limit_cycle():
    m = mission("case3-mavlink")
    fresh = predict_held(m, lag=0.1, latency=CASE3_LATENCY, until=30.0)
    old = predict_held(m, lag=0.1, latency=0.03, until=30.0)
    assert fresh.stable and fresh.saturated_share == 0.0 and fresh.gain_cuts == 0
    # 30 ms: 10 ms since the sample arrived, 20 ms on the link that nothing compensates.
    # The followers chatter at max_speed until the coordinator's guard cuts their gain.
    assert not old.stable and old.gain_cuts > 0 and old.loop_gain < 1.0
    assert old.verdict == "limit-cycles at max_speed until the chatter guard lowers its gain"
    assert old.held_error > 3 * fresh.held_error


def test_the_loop_holds_against_the_missions_faults_and_drift():
    kw: dict[str, Any] = {"lag": PX4_MULTICOPTER_LAG, "latency": CASE3_LATENCY, "until": 30.0}
    forced = predict_held(mission("case3-px4"), **kw)
    clean = predict_held(
        mission("case3-px4", simulation={"nonlinearity": None, "fault": None}), **kw
    )
    assert clean.held_error < 0.3 * forced.held_error
    # The state delay reaches the drift phi_i(p_i(t - tau)).
    delayed = predict_held(mission("case3-px4", simulation={"delay": 1.5}), **kw)
    assert delayed.held_error != forced.held_error


def test_the_default_vehicle_is_a_px4_multicopter_unless_the_mission_names_one():
    assert default_lag(load_mission(CONFIGS / "case3.yaml"))[0] == PX4_MULTICOPTER_LAG
    assert default_lag(load_mission(CONFIGS / "case3-px4.yaml"))[0] == PX4_MULTICOPTER_LAG
    lag, source = default_lag(load_mission(CONFIGS / "case3-mavlink.yaml"))
    assert lag == 0.1 and "paper" in source
    # Half a period of the 100 Hz position stream six vehicles get at 50 Hz, plus 2 ms; half
    # of the 50 Hz one twelve vehicles get, plus 2 ms.
    assert default_latency(load_mission(CONFIGS / "case3.yaml")) == pytest.approx(0.007)
    assert default_latency(load_mission(CONFIGS / "px4-sitl-12.yaml")) == pytest.approx(0.012)


def test_check_states_the_vehicle_response_and_json_carries_the_prediction():
    text = run("check", CONFIGS / "case3-px4.yaml")
    assert text.exit_code == 0, text.stderr
    assert "predicted held error at 50 Hz (vehicle lag 0.65 s, latency 0.007 s):" in text.stdout
    assert "0 % saturated: ok" in text.stdout
    data = json.loads(run("check", CONFIGS / "case3-px4.yaml", "--json", "--latency", 0).stdout)
    p = data["prediction"]
    assert p["stable"] and p["held_error"] < 0.15 and p["saturated_share"] == 0.0
    assert p["latency"] == 0.0 and p["rate_hz"] == 50 and p["min_distance"] > 1.2
    assert "px4" in p["lag_source"] and p["fixes"] == []


@pytest.mark.parametrize(
    "name", ["case1-mavlink", "case3-mavlink", "case3-lossy-link", "case3-px4"]
)
def test_the_shipped_flight_configs_pass_check_with_their_prediction(name):
    result = run("check", CONFIGS / f"{name}.yaml", "--json")
    assert result.exit_code == 0, result.stderr
    p = json.loads(result.stdout)["prediction"]
    assert p["stable"] and p["held_error"] <= p["tolerance"], p


def test_px4_sitl_12s_hand_tuning_is_refused_for_px4_and_holds_on_model_3():
    # px4-sitl-12 keeps case3-mavlink's lead 0.1 s and integral 3 (vehicle-sim's model (3)
    # flies it from the ground within its 0.5 m tolerance); for PX4's response, the default,
    # check predicts a limit cycle the chatter guard cannot bring under the tolerance.
    path = CONFIGS / "px4-sitl-12.yaml"
    refused = run("check", path)
    assert refused.exit_code == 2
    assert "vehicle whose velocity lags by 0.65 s" in refused.stderr
    assert "fix: unset control.lead and control.integral" in refused.stderr
    on_model_3 = json.loads(run("check", path, "--lag", 0.1, "--json").stdout)["prediction"]
    assert on_model_3["stable"] and on_model_3["held_error"] < 0.15


def test_a_layer_the_rule_calls_too_stiff_keeps_its_warning_with_the_prediction():
    # The paper's epsilon at 50 Hz: the rule warns, the prediction chatters at max_speed;
    # a warning, as before, not a refusal (case3.yaml is the offline model's mission).
    data = json.loads(run("check", CONFIGS / "case3.yaml", "--json").stdout)
    assert data["refusals"] == [] and not data["sampled_loop"]["ok"]
    assert data["prediction"]["stable"] is False
    assert any(w.startswith("protocol.epsilon") and "too thin" in w for w in data["warnings"])
    assert any(
        w.startswith("protocol.epsilon") and "limit-cycles at max_speed" in w
        for w in data["warnings"]
    )


def test_a_vehicle_response_that_is_not_a_time_is_refused():
    with pytest.raises(ValueError, match="lag"):
        predict_held(mission("case3-px4"), lag=0.0, latency=0.0)
    with pytest.raises(ValueError, match="latency"):
        predict_held(mission("case3-px4"), lag=0.5, latency=-0.01)
    assert run("check", CONFIGS / "case3-px4.yaml", "--lag", "-1").exit_code == 2
    assert run("check", CONFIGS / "case3-px4.yaml", "--latency", "nan").exit_code == 2


def test_the_coordinators_chatter_guard_is_flown_and_a_loop_it_rescues_is_not_stable():
    # case3.yaml keeps the paper's epsilon 1e-3: at 50 Hz the commands flip at max_speed, and
    # the coordinator's guard (fleet/chatter.py) lowers the followers' gain, as in flight.
    p = predict_held(
        load_mission(CONFIGS / "case3.yaml"),
        lag=PX4_MULTICOPTER_LAG,
        latency=CASE3_LATENCY,
        until=30.0,
    )
    assert p.gain_cuts > 0 and p.loop_gain < 1.0
    assert not p.stable and "chatter guard" in p.verdict
    # What the prediction holds is what the coordinator keeps once it has cut the gain.
    assert p.held_error < 0.1


def test_the_latency_predictor_of_the_mission_is_flown():
    # 60 ms of telemetry age: 10 ms since the 100 Hz sample arrived, 50 ms on the link each
    # way, which the coordinator cannot see. control.latency: auto replays the commands
    # across half the round trip and holds; without it the loop does not.
    lossy = mission("case3-lossy-link")
    assert lossy.control.latency == "auto"
    replayed = predict_held(lossy, lag=0.1, latency=0.06, until=30.0)
    blind = predict_held(
        mission("case3-lossy-link", control={"latency": 0.0}), lag=0.1, latency=0.06, until=30.0
    )
    assert replayed.stable and replayed.held_error < lossy.control.tolerance
    assert not blind.stable and blind.held_error > 2 * replayed.held_error


def test_the_prediction_is_deterministic():
    m = mission("case3-px4")
    first = predict_held(m, lag=PX4_MULTICOPTER_LAG, latency=CASE3_LATENCY, until=10.0)
    again = predict_held(m, lag=PX4_MULTICOPTER_LAG, latency=CASE3_LATENCY, until=10.0)
    assert first == again
