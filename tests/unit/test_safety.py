"""Separation, geofence and telemetry quality: the pure functions, then the coordinator using them.

The coordinator half flies case 3 against the kinematic FakeFleet of
tests/support/fakefleet.py with explicit times (no sockets); tests/e2e/test_link_faults.py
repeats the separation case over real UDP.
"""

from __future__ import annotations

import itertools
import random

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from support.fakefleet import CONFIGS, FakeFleet, fly

from gcs_bearing.exit_codes import EXIT_LOST
from gcs_bearing.fleet.actions import Arm, RequestHold, SendPosition, SendVelocity
from gcs_bearing.fleet.safety import (
    EpisodeTracker,
    Fence,
    TelemetryQuality,
    separation_breaches,
)
from gcs_bearing.fleet.states import Phase
from gcs_bearing.fleet.views import VehicleView
from gcs_bearing.mavlink.quality import SequenceLoss
from gcs_bearing.mission import parse_mission


def case3(safety: dict | None = None, **control) -> object:
    data = yaml.safe_load((CONFIGS / "case3-mavlink.yaml").read_text())
    data["control"].update(control)
    if safety is not None:
        data["safety"] = safety
    return parse_mission(data, "case3-mavlink.yaml")


# --------------------------------------------------------------------------- separation


@pytest.mark.parametrize("n", [12, 300])  # all pairs, and the k-d tree path
def test_separation_breaches_are_every_pair_below_the_minimum_closest_first(n):
    rng = np.random.default_rng(n)
    p = rng.uniform(0, 30 if n < 100 else 120, size=(n, 3))
    p[3] = np.nan  # an unknown position is never in a breach
    got = separation_breaches(p, 4.0)
    want = sorted(
        (
            (float(np.linalg.norm(p[i] - p[j])), i, j)
            for i, j in itertools.combinations(range(n), 2)
            if i != 3 and j != 3 and np.linalg.norm(p[i] - p[j]) < 4.0
        )
    )
    assert [(b.i, b.j) for b in got] == [(i, j) for _, i, j in want]
    assert [b.distance for b in got] == pytest.approx([d for d, _, _ in want])
    assert len(got) > 0


def test_no_breach_when_every_pair_is_far_enough():
    p = np.array([[0.0, 0.0], [5.0, 0.0], [0.0, 5.0]])
    assert separation_breaches(p, 5.0) == []  # exactly the minimum is allowed
    assert [(b.i, b.j) for b in separation_breaches(p, 5.01)] == [(0, 1), (0, 2)]


# --------------------------------------------------------------------------- geofence


FENCE = Fence(floor=2.0, ceiling=20.0, max_distance=10.0, horizon=1.0)


def test_points_inside_are_untouched_and_points_outside_are_projected_onto_the_fence():
    q = np.array(
        [[1.0, 2.0, 5.0], [30.0, 40.0, 5.0], [0.0, 0.0, 50.0], [3.0, 0.0, -1.0], [np.nan, 0.0, 5.0]]
    )
    out, moved = FENCE.clip_points(q)
    assert moved.tolist() == [False, True, True, True, False]
    np.testing.assert_allclose(out[0], q[0])
    np.testing.assert_allclose(out[1], [6.0, 8.0, 5.0])  # radially onto the 10 m circle
    np.testing.assert_allclose(out[2], [0.0, 0.0, 20.0])
    np.testing.assert_allclose(out[3], [3.0, 0.0, 2.0])
    assert FENCE.contains(out[:4]).all()


def test_velocity_setpoints_never_carry_a_vehicle_out_within_the_horizon_and_never_speed_up():
    rng = np.random.default_rng(1)
    p = np.column_stack([rng.uniform(-7, 7, 500), rng.uniform(-7, 7, 500), rng.uniform(2, 20, 500)])
    u = rng.normal(0, 4, size=(500, 3))
    out, clipped = FENCE.clip_velocities(p, u)
    assert FENCE.contains(p + out * FENCE.horizon, slack=1e-6).all()
    assert (np.linalg.norm(out, axis=1) <= np.linalg.norm(u, axis=1) + 1e-9).all()
    np.testing.assert_allclose(
        out[~clipped], u[~clipped]
    )  # setpoints that stay inside are untouched
    assert 0 < clipped.sum() < 500


def test_outward_speed_falls_to_zero_at_the_boundary_and_a_vehicle_outside_is_sent_back():
    out, clipped = FENCE.clip_velocities(
        np.array([[9.0, 0.0, 10.0], [9.99, 0.0, 10.0], [12.0, 0.0, 10.0]]),
        np.array([[5.0, 0.0, 0.0]] * 3),
    )
    assert clipped.all()
    assert out[0, 0] == pytest.approx(1.0) and out[1, 0] == pytest.approx(0.01)
    assert out[2, 0] < 0  # outside: back toward the fence


def test_an_episode_is_reported_once_when_it_starts():
    t = EpisodeTracker()
    assert t.update([3]) == ([3], [])
    assert t.update([3]) == ([], [])
    assert t.update([3, 4]) == ([4], [])
    assert t.update([]) == ([], [3, 4])
    assert t.update([3]) == ([3], [])
    assert t.episodes == 3


# --------------------------------------------------------------------------- telemetry quality


def _stream(
    rate_hz: float,
    seconds: float,
    loss: float,
    jitter_ms: float = 0.0,
    dup: float = 0.0,
    seed: int = 0,
) -> list[int]:
    rng = random.Random(seed)
    out = []
    for k in range(int(rate_hz * seconds)):
        if rng.random() < loss:
            continue
        t = int(k * 1000 / rate_hz)
        arrive = t + rng.uniform(0, jitter_ms)
        out.append((arrive, t))
        if rng.random() < dup:
            out.append((arrive + rng.uniform(0, jitter_ms), t))
    return [t for _, t in sorted(out)]


@pytest.mark.parametrize(
    "rate,loss,jitter,dup,low,high",
    [
        (100, 0.0, 0.0, 0.0, 0.97, 1.0),
        (50, 0.2, 20.0, 0.1, 0.65, 0.92),  # reordered and duplicated samples count once
        (100, 0.6, 20.0, 0.0, 0.28, 0.52),
        (250, 0.6, 0.0, 0.0, 0.32, 0.48),
    ],
)
def test_telemetry_quality_is_the_fraction_of_the_stream_that_arrives(
    rate, loss, jitter, dup, low, high
):
    q = TelemetryQuality(window=1.0)
    seen = []
    for t in _stream(rate, 6.0, loss, jitter, dup):
        q.sample(t)
        if t > 1100:
            seen.append(q.fraction())
    assert None not in seen
    assert low <= min(seen) and max(seen) <= high, (min(seen), max(seen))


def test_with_the_requested_rate_a_jittery_sender_is_measured_by_what_arrives():
    # Stamps taken at late wake-ups (0..8 ms late), 20 % lost: the requested rate makes it 0.8.
    rng = random.Random(3)
    q = TelemetryQuality(window=1.0, nominal_hz=100)
    seen = []
    for k in range(600):
        if rng.random() < 0.2:
            continue
        q.sample(k * 10 + int(rng.uniform(0, 8)))
        if k > 110:
            seen.append(q.fraction())
    assert min(seen) >= 0.7 and max(seen) <= 0.9, (min(seen), max(seen))


@pytest.mark.parametrize(
    "loss,jitter,dup", [(0.0, 0.0, 0.0), (0.2, 0.02, 0.1), (0.6, 0.02, 0.0), (0.05, 0.0, 0.0)]
)
def test_sequence_numbers_give_the_fraction_of_frames_that_arrive(loss, jitter, dup):
    # 150 frames/s whose seq wraps every 256, some datagrams of three frames, reordered by jitter.
    rng = random.Random(7)
    arrivals = []
    seq = 0
    for k in range(900):
        t = k / 150.0
        n = 3 if k % 5 == 0 else 1
        frames = [(seq + i) & 0xFF for i in range(n)]
        seq = (seq + n) & 0xFF
        if rng.random() < loss:
            continue
        at = t + rng.uniform(0, jitter)
        arrivals += [(at, f) for f in frames]
        if rng.random() < dup:
            arrivals += [(at + 0.001, f) for f in frames]
    q = SequenceLoss(window=1.0)
    seen = []
    for at, f in sorted(arrivals):
        q.frame(f, at)
        if at > 1.2:
            seen.append(q.fraction())
    assert None not in seen
    assert 1 - loss - 0.15 <= min(seen) and max(seen) <= min(1.0, 1 - loss + 0.15), (
        min(seen),
        max(seen),
    )


def test_a_sender_that_falls_behind_is_not_a_lossy_link_and_silence_restarts_the_count():
    q = SequenceLoss(window=1.0)
    t, seq = 0.0, 0
    for k in range(400):  # frames at irregular, often skipped slots: every one still arrives
        t += 0.01 * (1 + (k % 7 == 0) * 5)
        q.frame(seq, t)
        seq = (seq + 1) & 0xFF
    assert q.fraction() == pytest.approx(1.0)
    q.frame(17, t + 3.0)  # 3 s of silence: seq may have wrapped many times
    assert q.fraction() is None


@settings(max_examples=200, deadline=None)
@given(
    steps=st.lists(st.tuples(st.integers(0, 255), st.floats(0.0, 0.4)), min_size=1, max_size=300)
)
def test_sequence_loss_keeps_its_totals_equal_to_its_buckets(steps):
    # fraction() reads running totals (once a tick per vehicle); they must never drift
    # from the buckets.
    q = SequenceLoss(window=1.0, buckets=10, min_frames=1)
    seq, t = 0, 0.0
    for step, dt in steps:
        seq, t = (seq + step) & 0xFF, t + dt
        q.frame(seq, t)
        assert (q._sent, q._arrived) == (sum(q._exp), sum(q._recv))


def test_telemetry_quality_waits_for_a_full_window_and_restarts_on_a_reboot():
    q = TelemetryQuality(window=1.0)
    for t in range(20_000, 20_900, 10):
        q.sample(t)
    assert q.fraction() is None
    for t in range(20_900, 22_000, 10):
        q.sample(t)
    assert q.fraction() == pytest.approx(1.0, abs=0.02)
    q.sample(5)  # the clock went back by 22 s: a reboot
    assert q.fraction() is None


# --------------------------------------------------------------------------- the coordinator


def _after(fleet: FakeFleet, t0: float, kind: type, agent: int | None = None) -> list:
    return [
        a
        for t, a in fleet.actions
        if t >= t0 and isinstance(a, kind) and (agent is None or getattr(a, "agent", None) == agent)
    ]


def test_a_pair_closer_than_min_separation_holds_the_fleet_and_exits_3_naming_pair_and_distance():
    # Case 3's agents 5 and 6 start 4.12 m apart; the targets are 6 m apart (a valid mission).
    m = case3({"min_separation": 5.0})
    fleet = FakeFleet(m)
    coord, done = fly(m, fleet, until=30.0)
    assert done.code == EXIT_LOST
    assert "agent 5" in done.reason and "agent 6" in done.reason and "4.12 m" in done.reason
    assert "min_separation 5" in done.reason and "grace" in done.reason
    held = coord.paused_since
    assert held is not None
    # From the breach on, followers got position setpoints (holds), never a velocity; all to Hold.
    assert _after(fleet, held, SendVelocity) == []
    assert {a.agent for a in _after(fleet, held, SendPosition)} == {1, 2, 3, 4, 5, 6}
    assert {a.agent for a in _after(fleet, held, RequestHold)} == {1, 2, 3, 4, 5, 6}
    assert (
        coord.safety.worst_separation is not None and coord.safety.worst_separation.distance < 5.0
    )


def test_a_separation_breach_mid_flight_holds_at_once():
    m = case3({"min_separation": 4.0})  # start 4.12 m apart: fine
    fleet = FakeFleet(m)
    moved: list[float] = []

    def push_together(coord, fleet, now):
        if coord.phase is Phase.FORMING and coord.mission_time(now) > 3.0 and not moved:
            moved.append(now)  # a gust: agent 6 pushed 0.5 m next to agent 5
            fleet.vehicles[6].p[:2] = fleet.vehicles[5].p[:2] + np.array([0.0, -3.5])
        return []

    coord, done = fly(m, fleet, until=30.0, on_tick=push_together)
    assert moved and done.code == EXIT_LOST
    assert (
        coord.paused_since is not None and coord.paused_since - moved[0] <= 0.021
    )  # the next tick
    assert "agent 5: 3.50 m from agent 6" in done.reason


def test_setpoints_that_would_leave_the_fence_are_clipped_and_reported_once_per_episode():
    # Agent 3 flies out from r = 14.2 m to its target at r = 15.4 m; the fence is at 15.5 m.
    m = case3({"max_distance": 15.5})
    fleet = FakeFleet(m)
    radii: list[float] = []

    def watch(coord, fleet, now):
        radii.append(max(float(np.hypot(*v.p[:2])) for v in fleet.vehicles.values()))
        return []

    coord, done = fly(m, fleet, until=20.0, on_tick=watch)
    assert done.code == 0
    assert max(radii) < 15.5 + 0.05
    notes = [e for e in coord.events if "clipped at the geofence" in e]
    assert coord.safety.clipped_setpoints > len(notes) >= 1
    assert (
        notes[0].startswith("agent 3: velocity setpoint clipped")
        and "max_distance 15.5 m" in notes[0]
    )
    assert len(notes) == coord.safety.clipping.episodes
    speeds = [np.linalg.norm(a.velocity) for _, a in fleet.actions if isinstance(a, SendVelocity)]
    assert max(speeds) <= m.control.max_speed + 1e-9


def test_degraded_telemetry_holds_the_fleet_and_names_the_vehicle():
    m = case3()
    fleet = FakeFleet(m)
    views = fleet.views

    def lossy(now):
        out = views(now)
        v = out[4]
        out[4] = VehicleView(
            v.connected,
            v.position,
            v.received_at,
            v.mode,
            v.armed,
            v.landed,
            v.velocity,
            link_quality=0.4 if now > 8.0 else 0.9,
        )
        return out

    fleet.views = lossy  # type: ignore[method-assign]
    _, done = fly(m, fleet, until=60.0)
    assert done.code == EXIT_LOST
    assert "agent 4: telemetry degraded (link quality: 40 %" in done.reason


def test_a_vehicle_that_comes_back_disarmed_is_not_flown_on():
    m = case3()
    fleet = FakeFleet(m)

    def disarm(coord, fleet, now):
        if coord.phase is Phase.FORMING and coord.mission_time(now) > 2.0:
            fleet.vehicles[6].armed = False
        return []

    coord, done = fly(m, fleet, until=60.0, on_tick=disarm)
    assert done.code == EXIT_LOST and "agent 6: disarmed" in done.reason
    assert coord.forming_since is not None
    assert _after(fleet, coord.forming_since, Arm) == []  # never re-armed mid-mission


def test_a_floor_in_3d_clips_the_vertical_speed_of_followers_that_would_dip_below_it():
    # Case 2 (3D): followers 4 and 9 start on the ground (z = 0) and dip ~4 cm below it
    # on their way up without a fence; with safety.floor 0 they never go below it.
    data = yaml.safe_load((CONFIGS / "case2.yaml").read_text())
    data["safety"] = {"floor": 0.0}
    m = parse_mission(data, "case2.yaml")
    fleet = FakeFleet(m)
    lowest: dict[int, float] = {}  # each agent's lowest altitude while forming

    def watch(coord, fleet, now):
        if coord.phase is Phase.FORMING:
            for a, v in fleet.vehicles.items():
                lowest[a] = min(lowest.get(a, np.inf), float(v.p[2]))
        return []

    coord, done = fly(m, fleet, until=15.0, on_tick=watch)
    assert done.code == 0
    assert min(lowest.values()) >= -0.005, lowest
    # Clipped: the two that start on the floor, and only ever followers whose 1 s prediction
    # (fence_horizon) at up to max_speed could reach it: which of those marginal ones is
    # clipped (agent 3 at 1 m, agent 8 at 3 m) turns on rounding in a saturated law.
    clipped = {
        int(e.split(":")[0].split()[1]) for e in coord.events if "clipped at the geofence" in e
    }
    reach = m.safety.fence_horizon * m.control.max_speed
    assert {4, 9} <= clipped, clipped
    assert all(lowest[a] < reach and a not in (1, 2) for a in clipped), (clipped, lowest)
    assert any(lowest[a] >= reach for a in lowest if a not in (1, 2))  # the bound excludes someone
    assert coord.summary().formation_error < 0.1
