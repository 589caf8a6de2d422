"""The flight sequence as a specification, driven with explicit times (no sockets).

A tiny kinematic stand-in for the vehicles (a unit of logic, not the simulator:
PX4's rules that matter here — arm, OFFBOARD only after a setpoint stream, a
velocity lag — are modelled in a few lines) lets each rule be checked alone.
"""

from __future__ import annotations

import numpy as np
import pytest
from support.fakefleet import CONFIGS, FakeFleet, FakeVehicle, case3, fly, kinds

from gcs_bearing.control import formation
from gcs_bearing.control.controllers import EmbeddedControllers
from gcs_bearing.control.follower import CommandRows, FollowerLayout, make_controllers
from gcs_bearing.exit_codes import EXIT_INTERRUPTED, EXIT_LOST
from gcs_bearing.fleet.actions import (
    Arm,
    Finished,
    RequestHold,
    RequestOffboard,
    SendPosition,
    SendVelocity,
    each_action,
)
from gcs_bearing.fleet.sequence import Coordinator
from gcs_bearing.fleet.states import Phase
from gcs_bearing.fleet.views import FleetViews, VehicleView
from gcs_bearing.mission import load_mission


def test_nothing_is_commanded_until_every_vehicle_answers_and_a_missing_one_is_named():
    m = case3()
    fleet = FakeFleet(m, answering={1, 2, 3, 5, 6})
    coord, done = fly(m, fleet)
    assert done.code == EXIT_LOST
    assert "agent 4" in done.reason and "sysid 4" in done.reason and ":14543" in done.reason
    assert kinds(fleet) == {Finished}, "nothing may be armed or moved"
    assert coord.phase is Phase.DONE


def test_wrong_sysid_is_an_error_before_anything_moves():
    m = case3()
    coord = Coordinator(m, EmbeddedControllers(make_controllers(m)))
    assert coord.step(0.0, {}) == []
    actions = coord.wrong_sysid(4, 44, 0.1)
    assert len(actions) == 1 and isinstance(actions[0], Finished)
    assert actions[0].code == EXIT_LOST
    assert "agent 4" in actions[0].reason and "expected MAVLink sysid 4" in actions[0].reason
    assert "heard sysid 44" in actions[0].reason


def test_a_sysid_of_another_vehicle_of_the_mission_is_dropped_not_a_failure():
    # PX4 SITL instances above 9 send to instance 9's port until their own GCS is heard.
    m = case3()
    coord = Coordinator(m, EmbeddedControllers(make_controllers(m)))
    assert coord.step(0.0, {}) == []
    assert coord.wrong_sysid(4, 6, 0.1) == []
    assert coord.phase is Phase.DISCOVERY
    notes = coord.drain_events()
    assert any("heard sysid 6 (agent 6's" in n and "dropped" in n for n in notes), notes


def test_grounded_vehicles_stream_a_second_go_offboard_then_arm_and_climb():
    m = case3()
    fleet = FakeFleet(m, on_ground=True)
    _, done = fly(m, fleet, until=1.0)
    assert done.code == 0
    for a, v in fleet.vehicles.items():
        assert Arm in kinds(fleet, a)
        assert v.offboard_requested_after is not None and v.offboard_requested_after >= 1.0
        order = [type(x) for _, x in fleet.actions if getattr(x, "agent", None) == a]
        # OFFBOARD is asked (PX4 takes it while disarmed) before the vehicle is armed.
        assert order.index(RequestOffboard) < order.index(Arm)
        assert v.p[2] > 9.0, f"agent {a} did not climb to the 10 m altitude"
    # The first command to any vehicle is a position setpoint, never a velocity.
    first = {}
    for _, a in fleet.actions:
        if isinstance(a, (SendPosition, SendVelocity)):
            first.setdefault(a.agent, a)
    assert all(isinstance(a, SendPosition) for a in first.values())


class _Refusing(FakeVehicle):
    """A grounded vehicle that takes no ``refused`` action (OFFBOARD or arming)."""

    def __init__(self, p: np.ndarray, refused: type) -> None:
        super().__init__(p, on_ground=True)
        self.refused = refused
        self.asked = 0

    def apply(self, action, now: float) -> None:
        if isinstance(action, self.refused):
            self.asked += 1
        else:
            super().apply(action, now)


@pytest.mark.parametrize(
    ("refused", "command", "result"),
    [
        (RequestOffboard, "MAV_CMD_DO_SET_MODE", "TEMPORARILY_REJECTED"),
        (Arm, "MAV_CMD_COMPONENT_ARM_DISARM", "DENIED"),
    ],
)
def test_a_vehicle_refusing_offboard_or_arming_leaves_the_whole_fleet_on_the_ground(
    refused, command, result
):
    m = case3()
    fleet = FakeFleet(m, on_ground=True)
    vehicle = fleet.vehicles[4] = _Refusing(fleet.vehicles[4].p, refused)
    answered = 0

    def refuse(coord, fleet, now):  # each request refused in its ACK, as PX4 does
        nonlocal answered
        out = []
        while answered < vehicle.asked:
            answered += 1
            out += coord.command_failed(4, command, result, "", now)
        return out

    _, done = fly(m, fleet, on_tick=refuse)
    assert done.code == EXIT_LOST and f"agent 4: {command} refused" in done.reason, done.reason
    if refused is RequestOffboard:  # nobody is armed before everybody is in OFFBOARD
        assert Arm not in kinds(fleet)
    else:  # the others are armed, and held where they stand
        assert {a.agent for _, a in fleet.actions if isinstance(a, Arm)} >= {1, 2, 3, 5, 6}
    assert max(float(v.p[2]) for v in fleet.vehicles.values()) < 0.01


def test_case3_forms_with_saturated_finite_commands_and_leaders_held_on_target():
    m = case3()
    fleet = FakeFleet(m)
    coord, done = fly(m, fleet, until=20.0)
    s = coord.summary()
    assert done.code == 0 and s.exit_code == 0
    assert s.formation_error is not None and s.formation_error < 0.15
    assert s.max_command <= m.control.max_speed + 1e-9
    assert s.min_distance is not None and s.min_distance > m.protocol.c
    assert s.converged_at is not None and s.converged_at < 20.0
    for _, a in fleet.actions:
        if isinstance(a, SendVelocity):
            assert a.agent >= 3 and a.velocity.shape == (3,) and a.velocity[2] == 0.0
            assert np.linalg.norm(a.velocity) <= 5.0 + 1e-9
        if isinstance(a, SendPosition) and a.agent <= 2:
            assert a.position[2] == 10.0
    # Ending: every vehicle was asked to Hold.
    assert all(v.mode == "HOLD" for v in fleet.vehicles.values())


def test_stale_telemetry_holds_every_follower_and_the_run_resumes_within_grace():
    m = case3(grace=5.0)
    fleet = FakeFleet(m)
    paused_at = []

    def kill_and_revive(coord, fleet, now):
        t = coord.mission_time(now)
        if coord.phase is Phase.FORMING and 3.0 <= t < 3.05:
            fleet.vehicles[4].alive = False
        if coord.phase is Phase.PAUSED:
            paused_at.append(t)
        if t >= 6.0:
            fleet.vehicles[4].alive = True
        return []

    coord, done = fly(m, fleet, until=15.0, on_tick=kill_and_revive)
    assert done.code == 0
    assert paused_at and 3.0 < paused_at[0] < 5.0
    # While paused, every follower got position setpoints (hold), never velocity.
    t0 = paused_at[0] + 1e-6
    hi = max(paused_at)
    paused_actions = [
        a
        for now, a in fleet.actions
        if coord.forming_since is not None and t0 < now - coord.forming_since < hi
    ]
    assert paused_actions
    assert not any(isinstance(a, SendVelocity) for a in paused_actions)
    assert {a.agent for a in paused_actions if isinstance(a, SendPosition)} >= {3, 5, 6}
    assert coord.summary().formation_error < 0.15


@pytest.mark.parametrize("as_arrays", [False, True], ids=["mapping", "fleet-views"])
def test_a_paused_follower_holds_where_it_was_last_seen_while_it_drifts(as_arrays):
    m = case3(grace=5.0)
    fleet = FakeFleet(m)
    if as_arrays:  # the daemon's views: the arrays, rebuilt every tick
        agents = tuple(int(a.id) for a in m.agents)
        mapping = fleet.views
        fleet.views = lambda now: FleetViews.of(mapping(now), agents)
    seen: dict[
        int, np.ndarray
    ] = {}  # each follower's position in the views of the tick that paused
    holds: dict[int, list[np.ndarray]] = {}

    def kill_then_watch(coord, fleet, now):
        if coord.phase is Phase.FORMING and coord.mission_time(now) >= 3.0:
            fleet.vehicles[4].alive = False
        if coord.phase is Phase.PAUSED and not seen:  # the tick that paused: its views said this
            seen.update({a: fleet.vehicles[a].p.copy() for a in (3, 5, 6)})
        return []

    def record(actions, now):
        for a in each_action(actions):
            if isinstance(a, SendPosition) and a.agent in (3, 5, 6):
                holds.setdefault(a.agent, []).append(np.array(a.position))
        return FakeFleet.apply(fleet, actions, now)

    fleet.apply = record
    fly(m, fleet, until=5.0, on_tick=kill_then_watch)
    assert seen, "the fleet never paused"
    for a in (3, 5, 6):
        # Climb-out setpoints come first; from the pause on, every one is the same point.
        pause = [h for h in holds[a] if np.allclose(h, seen[a], atol=1e-9)]
        assert len(pause) >= 50, f"agent {a}: held at {holds[a][-1]}, last seen at {seen[a]}"
        assert np.array_equal(holds[a][-1], pause[0])


def test_a_vehicle_lost_beyond_grace_ends_with_exit_3_naming_it_and_all_to_hold():
    m = case3(grace=2.0)
    fleet = FakeFleet(m)

    def kill(coord, fleet, now):
        if coord.mission_time(now) >= 2.0:
            fleet.vehicles[5].alive = False
        return []

    coord, done = fly(m, fleet, until=30.0, on_tick=kill)
    assert done.code == EXIT_LOST
    assert "agent 5" in done.reason and "grace" in done.reason
    holds = {a.agent for _, a in fleet.actions if isinstance(a, RequestHold)}
    assert holds == {1, 2, 3, 4, 5, 6}
    assert 3.0 <= coord.summary().t_end <= 5.5


def test_a_vehicle_leaving_offboard_by_itself_is_reported_and_the_fleet_holds():
    m = case3(grace=2.0)
    fleet = FakeFleet(m)

    def operator_takes_over(coord, fleet, now):
        if coord.mission_time(now) >= 2.0 and fleet.vehicles[3].mode == "OFFBOARD":
            fleet.vehicles[3].mode = "POSCTL"
            fleet.vehicles[3].hold_point = fleet.vehicles[3].p.copy()
        return []

    coord, done = fly(m, fleet, until=30.0, on_tick=operator_takes_over)
    assert (
        any("agent 3: left OFFBOARD (mode POSCTL)" in e for e in coord.events)
        or "agent 3: left OFFBOARD" in done.reason
    )
    assert done.code == EXIT_LOST and "agent 3" in done.reason


def test_interrupt_switches_every_vehicle_to_hold_and_exits_130():
    m = case3()
    fleet = FakeFleet(m)

    def sigint(coord, fleet, now):
        if coord.phase is Phase.FORMING and coord.mission_time(now) >= 1.0:
            return coord.interrupt(now, "SIGINT")
        return []

    _, done = fly(m, fleet, until=30.0, on_tick=sigint)
    assert done.code == EXIT_INTERRUPTED and "SIGINT" in done.reason
    assert all(v.mode == "HOLD" for v in fleet.vehicles.values())


class PoisonBus:
    """A controller bus whose commands are NaN / inf / huge: they must never reach a link."""

    def __init__(self, mission):
        self.layout = FollowerLayout.of_mission(mission)
        self.k = 0
        self.stamp = np.full(len(self.layout.followers), -np.inf)

    def publish(self, rows):
        self.stamp = self.layout.oldest(rows.stamp)

    def commands(self):
        self.k += 1
        bad = [
            np.array([np.nan, 1.0]),
            np.array([np.inf, 0.0]),
            np.array([1e300, -1e300]),
            np.array([3.0, 4.0]),
        ]
        return CommandRows(
            np.array([bad[(self.k + n) % 4] for n in range(len(self.layout.followers))]), self.stamp
        )

    async def wait(self, timeout):
        return None


def test_no_nan_or_infinite_value_is_ever_sent():
    m = case3()
    fleet = FakeFleet(m)
    fly(m, fleet, until=1.0, bus=PoisonBus(m))
    sent = [a.velocity for _, a in fleet.actions if isinstance(a, SendVelocity)]
    assert len(sent) > 100
    assert all(np.isfinite(v).all() and np.linalg.norm(v) <= 5.0 + 1e-9 for v in sent)


def test_each_controller_sees_only_its_own_bearings():
    m = load_mission(CONFIGS / "case3-mavlink.yaml")
    controllers = make_controllers(m)
    by_id = {c.follower: c for c in controllers}
    assert set(by_id[5].neighbours) == {1, 2, 4, 6}
    assert set(by_id[3].neighbours) == {1, 2}
    seen = []

    class Spy(EmbeddedControllers):
        def publish(self, rows):
            seen.extend(self.layout.split(rows))
            super().publish(rows)

    fleet = FakeFleet(m)
    fly(m, fleet, until=0.2, bus=Spy(controllers))
    assert seen
    for b in seen:
        assert b.beta.shape == (len(by_id[b.follower].neighbours), 2)
        assert b.neighbours == by_id[b.follower].neighbours
    with pytest.raises(ValueError, match="controller of agent 3"):
        by_id[3].command(next(b for b in seen if b.follower == 4))


def test_settle_time_ends_the_run_once_the_formation_holds():
    m = case3(settle_time=2.0)
    fleet = FakeFleet(m)
    coord, done = fly(m, fleet, until=60.0)
    s = coord.summary()
    assert done.code == 0 and "held below" in done.reason
    assert s.converged_at is not None and s.t_end == pytest.approx(s.converged_at + 2.0, abs=0.1)


def test_bearings_are_measured_at_positions_predicted_by_velocity_age_and_lead():
    m = case3(lead=0.1)
    seen = []

    class Spy(EmbeddedControllers):
        def publish(self, rows):
            seen.append(self.layout.split(rows))
            super().publish(rows)

    coord = Coordinator(m, Spy(make_controllers(m)))
    coord.phase, coord.forming_since = Phase.FORMING, 0.0
    geo = m.geometry()
    p = m.to_enu(geo.p_star)
    v = np.zeros((6, 3))
    v[2] = [1.0, 0.0, 0.0]  # agent 3 flies east at 1 m/s; its position is 0.05 s old
    views = {
        int(a): VehicleView(
            True, p[k], 1.0 - (0.05 if a == 3 else 0.0), "OFFBOARD", True, False, v[k]
        )
        for k, a in enumerate(geo.ids)
    }
    coord.step(1.0, views)
    b3 = next(b for b in seen[-1] if b.follower == 3)
    ahead = p[2, :2] + np.array(
        [0.14, 0.0]
    )  # (0.05 s age, capped at 2 periods = 0.04 s, + 0.1 s lead) x 1 m/s
    for j, beta in zip(b3.neighbours, b3.beta, strict=True):
        target = p[int(np.flatnonzero(geo.ids == j)[0]), :2]
        want = (target - ahead) / np.linalg.norm(target - ahead)
        np.testing.assert_allclose(beta, want, atol=1e-12)
    assert coord.last_report.positions[2, 0] == p[2, 0]  # the record keeps the telemetry itself


def test_live_table_shows_every_vehicle_and_log_view_logs_state_changes_once(caplog):
    from rich.console import Console

    from gcs_bearing.fleet.live import LiveView, LogView

    m = case3()
    fleet = FakeFleet(m)
    coord, _ = fly(m, fleet, until=0.5)
    views = fleet.views(10.0)
    console = Console(record=True, width=120)
    console.print(LiveView().table(coord, views, 10.0))
    text = console.export_text()
    assert "phase done" in text and "‖ξ‖" in text
    for agent in range(1, 7):
        assert f"\n│ {agent} " in text or f"│     {agent} │" in text or f" {agent} │" in text
    assert "HOLD" in text and "m/s" in text
    log = LogView()
    with caplog.at_level("INFO", logger="gcs_bearing.fleet"):
        log.update(coord, views, 10.0)
        log.update(coord, views, 10.1)
    assert len([r for r in caplog.records if "vehicle 3: mode=HOLD" in r.getMessage()]) == 1


class LaggingBus(EmbeddedControllers):
    """Commands that stop being refreshed after t = 1 s (a controller that went quiet)."""

    def publish(self, rows):
        if rows.now < 1.0 + 2.74:  # forming starts ~2.7 s in with FakeFleet
            super().publish(rows)


@pytest.mark.parametrize("integral", [0.0, 2.0], ids=["paper-law", "with-integral-term"])
def test_a_stale_command_is_never_flown_the_follower_gets_zero_velocity_then_the_fleet_holds(
    integral,
):
    # With control.integral the integral term is not flown either (it was, once).
    m = case3(link_timeout=0.5, grace=1.0, integral=integral)
    fleet = FakeFleet(m)
    coord, done = fly(m, fleet, until=30.0, bus=LaggingBus(make_controllers(m)))
    assert done.code == EXIT_LOST and "controller command stale" in done.reason
    last_fresh = coord.bus.commands().stamp.max()
    late = [
        (now, a)
        for now, a in fleet.actions
        if isinstance(a, SendVelocity) and now - last_fresh > coord.shaping.command_max_age + 1e-9
    ]
    assert late and all(np.all(a.velocity == 0.0) for _, a in late)
    assert coord.shaping.stale_commands > 0


def test_fleet_views_are_the_vehicle_views_they_were_built_from_as_arrays_and_as_a_mapping():
    from gcs_bearing.fleet.views import FleetViews, VehicleView

    views = {
        1: VehicleView(
            True,
            np.array([1.0, 2.0, 3.0]),
            5.0,
            "OFFBOARD",
            True,
            False,
            np.array([0.1, 0.2, 0.3]),
            0.97,
            0.012,
        ),
        2: VehicleView(False),  # nothing heard yet
        3: VehicleView(True, np.array([4.0, 5.0, 6.0]), 5.5, "HOLD", False, True, None, None, None),
    }
    fleet = FleetViews.of(views, (1, 2, 3, 4))  # 4: no view at all
    assert list(fleet) == [1, 2, 3, 4] and len(fleet) == 4 and 4 in fleet and 5 not in fleet
    np.testing.assert_array_equal(fleet.connected, [True, False, True, False])
    np.testing.assert_array_equal(fleet.position[0], [1.0, 2.0, 3.0])
    assert np.isnan(fleet.position[1]).all() and np.isnan(fleet.velocity[2]).all()
    np.testing.assert_array_equal(np.isnan(fleet.received_at), [False, True, False, True])
    assert fleet.mode == ["OFFBOARD", None, "HOLD", None] and fleet.armed == [
        True,
        None,
        False,
        None,
    ]
    for agent in (1, 2, 3):
        got, want = fleet[agent], views[agent]
        assert (
            got.connected,
            got.received_at,
            got.mode,
            got.armed,
            got.landed,
            got.link_quality,
            got.round_trip,
        ) == (
            want.connected,
            want.received_at,
            want.mode,
            want.armed,
            want.landed,
            want.link_quality,
            want.round_trip,
        )
        for a, b in ((got.position, want.position), (got.velocity, want.velocity)):
            assert (a is None) == (b is None) and (a is None or np.array_equal(a, b))
    assert fleet[4] == VehicleView() and fleet.get(9) is None
    assert FleetViews.of(fleet, (1, 2, 3, 4)) is fleet  # already in that order: no copy
    assert FleetViews.of(fleet, (3, 1)).agents == (3, 1)


@pytest.mark.parametrize(
    "settle_each_tick", [False, True], ids=["never-settled", "settled-like-the-daemon"]
)
def test_the_summary_min_distance_is_over_every_tick_however_often_settle_is_called(
    settle_each_tick,
):
    # The closest pair is taken off the tick's critical path (settle()); whoever drives the
    # coordinator, the summary still sees every forming tick's positions.
    m = case3()
    fleet = FakeFleet(m)
    seen: list[float] = []

    def watch(coord, fleet, now):
        r = coord.last_report
        if r is not None and r.now == now and np.isfinite(r.positions).all():
            seen.append(float(formation.min_distance(r.positions)))
        if settle_each_tick:
            coord.settle()
        return []

    coord, done = fly(m, fleet, until=5.0, on_tick=watch)
    assert done.code == 0 and len(seen) > 100
    assert coord.summary().min_distance == pytest.approx(min(seen), rel=0, abs=0)


def test_a_mode_command_timing_out_after_offboard_was_seen_is_lost_acks_not_a_refusal():
    # Through a lossy link every ACK of the last OFFBOARD request may be lost while the
    # vehicle's heartbeat already shows OFFBOARD: the run goes on. Unseen, it ends (exit 3).
    m = case3()
    for seen in (True, False):
        coord = Coordinator(m, EmbeddedControllers(make_controllers(m)))
        coord.phase = Phase.PREPARE
        v = coord.by_id[4]
        v.offboard_attempts, v.offboard_seen = coord.config.max_attempts, seen
        actions = coord.command_failed(4, "MAV_CMD_DO_SET_MODE", "TIMEOUT", "no ACK", 1.0)
        if seen:
            assert actions == [] and coord.phase is Phase.PREPARE
        else:
            assert RequestHold in {type(a) for a in actions} and coord.exit_code == EXIT_LOST


def test_the_offboard_loss_parameter_is_re_sent_for_the_whole_health_timeout():
    from gcs_bearing.fleet.daemon import param_attempts
    from gcs_bearing.mavlink.settings import LinkSettings

    m = case3()
    link = LinkSettings(1, 1)
    assert param_attempts(m) * link.command_timeout >= m.vehicles.health_timeout
    assert param_attempts(m) >= link.command_attempts
