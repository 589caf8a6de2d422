"""Flying across link latency: TIMESYNC round trips, the command-replay predictor and the
integral term.

The predictor (gcs_bearing/control/predict.py) is pure; the link's TIMESYNC and the
coordinator's use of both are exercised against vehicle_sim's SimFleet in memory
(tests/support/memfly.py), with the stub's own impairments delaying every datagram.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from pymavlink.dialects.v20 import common as mavlink2
from support.memfly import MemoryFlight

from gcs_bearing.control.predict import CommandHistory, predict
from gcs_bearing.mavlink.link import VehicleLink
from gcs_bearing.mission import MissionError, parse_mission

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def mission(name: str, impairments: dict | None = None, **control):
    data = yaml.safe_load((CONFIGS / name).read_text())
    data["control"].update(control)
    if impairments:
        data["simulation"]["impairments"] = impairments
    return parse_mission(data, name)


# --------------------------------------------------------------------------- the predictor


def test_predict_replays_a_sent_command_through_the_velocity_lag_exactly():
    lag, latency, u = 0.1, 0.05, np.array([2.0, -1.0, 0.5])
    hist = CommandHistory(1, 50)
    for k in range(10):  # u sent on every tick from t = 0 (period 0.02 s)
        hist.record(0.02 * k, u[None, :])
    times, commands = hist.ordered()
    # A sample taken at t = 0 at rest; the command starts acting at t = latency.
    p, v = predict(
        np.zeros((1, 3)),
        np.zeros((1, 3)),
        np.array([0.0]),
        0.25,
        np.array([latency]),
        times,
        commands,
        velocity_lag=lag,
        step=0.02,
    )
    s = 0.25 - latency
    assert np.allclose(v[0], u * (1 - math.exp(-s / lag)), atol=1e-12)
    assert np.allclose(p[0], u * (s - lag * (1 - math.exp(-s / lag))), atol=1e-12)


def test_predict_keeps_the_velocity_where_no_command_was_flown():
    hist = CommandHistory(2, 8)
    hist.record(0.0, None)  # holding (a position setpoint): nothing to replay
    times, commands = hist.ordered()
    v0 = np.array([[1.0, 0.0, 0.0], [0.0, -2.0, 0.0]])
    p, v = predict(
        np.zeros((2, 3)),
        v0,
        np.zeros(2),
        0.3,
        np.zeros(2),
        times,
        commands,
        velocity_lag=0.1,
        step=0.02,
    )
    assert np.allclose(v, v0) and np.allclose(p, v0 * 0.3)


def test_command_history_is_a_ring_of_the_latest_ticks_in_time_order():
    hist = CommandHistory(1, 3)
    for k in range(5):
        hist.record(float(k), np.full((1, 3), float(k)))
    times, commands = hist.ordered()
    assert times.tolist() == [2.0, 3.0, 4.0] and commands[:, 0, 0].tolist() == [2.0, 3.0, 4.0]
    with pytest.raises(ValueError, match="at least 2"):
        CommandHistory(1, 1)


# --------------------------------------------------------------------------- TIMESYNC


def _exchange(flight: MemoryFlight, until: float, dt: float = 0.002) -> None:
    now = 0.0
    while now < until:
        flight._exchange(now)
        now = round(now + dt, 9)


def test_the_link_measures_the_round_trip_across_the_stubs_latency_with_timesync():
    flight = MemoryFlight(mission("case3-mavlink.yaml", {"latency": 0.05}))
    _exchange(flight, 3.5)
    # 2 x 50 ms, to the 2 ms the exchange is sampled at.
    for link in flight.links.values():
        assert link.round_trip == pytest.approx(0.1, abs=0.006), link.round_trip


def test_a_timesync_answer_to_no_request_of_ours_changes_nothing():
    link = VehicleLink(3, 3)
    link.datagrams_to_send()
    forged = mavlink2.MAVLink(None, srcSystem=3, srcComponent=1)
    link.receive_datagram(mavlink2.MAVLink_timesync_message(123, 456).pack(forged), 1.0)
    assert link.round_trip is None and link.datagrams_to_send() == []


def test_the_link_answers_the_vehicles_own_timesync_request():
    link = VehicleLink(3, 3)
    link.datagrams_to_send()
    px4 = mavlink2.MAVLink(None, srcSystem=3, srcComponent=1)
    link.receive_datagram(mavlink2.MAVLink_timesync_message(0, 42).pack(px4), 2.5)
    (out,) = link.datagrams_to_send()
    reply = mavlink2.MAVLink(None).parse_char(out)
    assert reply.get_type() == "TIMESYNC" and reply.ts1 == 42 and reply.tc1 == int(2.5e9)


# --------------------------------------------------------------------------- the coordinator

LOSSY = {"loss": 0.2, "latency": 0.05, "jitter": 0.02}


def test_case3_lossy_link_reaches_the_tolerance_over_20pc_loss_and_120ms_of_round_trip():
    m = mission("case3-lossy-link.yaml", LOSSY)
    flight = MemoryFlight(m, until=20.0)
    done = flight.fly(60.0)
    assert done.code == 0, done.reason
    xi = flight.xi_series()
    late = xi[-5 * int(m.control.rate_hz) :]
    assert xi[0] > 2.0 and late.max() < m.control.tolerance, (late.mean(), late.max())


def test_without_prediction_the_same_link_leaves_the_fleet_far_off():
    # The predictor is what makes the difference (not the wider layer or the integral).
    m = mission("case3-lossy-link.yaml", LOSSY, latency=0.0)
    flight = MemoryFlight(m, until=20.0)
    flight.fly(60.0)
    late = flight.xi_series()[-5 * int(m.control.rate_hz) :]
    assert late.mean() > 2 * m.control.tolerance, late.mean()


def test_the_integral_term_is_emptied_while_the_fleet_holds():
    m = mission("case3-mavlink.yaml", integral=3.0)
    flight = MemoryFlight(m, until=12.0)
    seen: list[tuple[str, float]] = []

    def tick(f: MemoryFlight, now: float) -> list:
        if f.coord.forming_since is not None:
            t = now - f.coord.forming_since
            if 4.0 <= t < 5.5:
                f.dead.add(5)  # silent for 1.5 s: its telemetry goes stale, the fleet holds
            else:
                f.dead.discard(5)
            seen.append((f.coord.phase.value, float(np.abs(f.coord.shaping.integral.value).max())))
        return []

    done = flight.fly(60.0, on_tick=tick)
    assert done.code == 0, done.reason
    forming = [x for ph, x in seen if ph == "forming"]
    paused = [x for ph, x in seen if ph == "paused"]
    assert max(forming) > 0.0  # it integrates while forming
    assert paused and max(paused) == 0.0  # and holds nothing while paused


def test_control_latency_is_auto_or_seconds():
    assert mission("case3-mavlink.yaml", latency="auto").control.latency == "auto"
    with pytest.raises(MissionError, match=r"control\.latency"):
        mission("case3-mavlink.yaml", latency="soon")
    with pytest.raises(MissionError, match=r"control\.latency"):
        mission("case3-mavlink.yaml", latency=-0.1)
