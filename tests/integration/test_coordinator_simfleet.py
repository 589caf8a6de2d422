"""The flight sequence against vehicle_sim's SimFleet, in memory with explicit times.

Real MAVLink bytes both ways (VehicleLink <-> the PX4 personality), no sockets, no
sleeping: the coordinator's rules are checked against the stub's PX4 rules.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml
from support.memfly import MemoryFlight

from gcs_bearing.fleet import sequence as co
from gcs_bearing.mission import parse_mission

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def case3(entries=None, **control):
    data = yaml.safe_load((CONFIGS / "case3-mavlink.yaml").read_text())
    data["control"].update(control)
    if entries:
        data["vehicles"]["entries"] = entries
    return parse_mission(data, "case3-mavlink.yaml")


def test_offboard_is_requested_after_a_second_of_setpoints_and_the_fleet_forms():
    flight = MemoryFlight(case3(), until=5.0)
    done = flight.fly(40.0)
    assert done.code == 0, done.reason
    first_setpoint: dict[int, float] = {}
    first_offboard: dict[int, float] = {}
    for now, a in flight.sent:
        if isinstance(a, (co.SendPosition, co.SendVelocity)):
            first_setpoint.setdefault(a.agent, now)
        if isinstance(a, co.RequestOffboard):
            first_offboard.setdefault(a.agent, now)
    assert set(first_offboard) == set(range(1, 7))
    assert all(first_offboard[a] - first_setpoint[a] >= 1.0 - 1e-9 for a in first_offboard)
    xi = flight.xi_series()
    assert xi[0] > 2.0 and xi[-1] < 0.5, (xi[0], xi[-1])
    # The run ends with every vehicle in Hold (the stub's own report).
    assert {link.status.mode for link in flight.links.values()} == {"HOLD"}


def test_a_fleet_spawned_on_the_ground_is_armed_and_climbs_before_forming():
    flight = MemoryFlight(case3(), spawn="ground", until=0.5)
    done = flight.fly(60.0)
    assert done.code == 0, done.reason
    assert {a.agent for _, a in flight.sent if isinstance(a, co.Arm)} == set(range(1, 7))
    for agent in range(1, 7):
        assert flight.fleet.position_enu(agent)[2] > 9.5
    assert all(link.status.armed for link in flight.links.values())


def test_a_sysid_nobody_answers_is_named_and_nothing_is_armed_or_moved():
    flight = MemoryFlight(case3([{"id": 4, "sysid": 44}]), fleet_mission=case3())
    done = flight.fly(30.0)
    assert done.code == co.EXIT_LOST
    assert "agent 4" in done.reason and "expected MAVLink sysid 44" in done.reason
    assert "heard sysid 4" in done.reason
    assert not [a for _, a in flight.sent if not isinstance(a, co.Finished)]
    start = flight.mission.to_enu(flight.mission.geometry().p0)
    for k, agent in enumerate(flight.fleet.ids):
        assert np.linalg.norm(flight.fleet.position_enu(agent) - start[k]) < 0.05
        assert flight.fleet.vehicle(agent).mode_name == "Hold"


def test_a_vehicle_gone_silent_holds_the_fleet_and_ends_with_exit_3_after_grace():
    flight = MemoryFlight(case3(grace=2.0), until=30.0)

    def cut(f, now):
        if f.coord.phase is co.Phase.FORMING and f.coord.mission_time(now) >= 1.0:
            f.dead.add(6)
        return []

    done = flight.fly(60.0, on_tick=cut)
    assert done.code == co.EXIT_LOST and "agent 6" in done.reason
    assert any("fleet holds" in e and "agent 6" in e for e in flight.coord.events)
    t_end = flight.coord.summary().t_end
    assert 2.5 < t_end < 6.0
    # Every follower that still answers ended in Hold at its held point.
    for agent in (3, 4, 5):
        assert flight.links[agent].status.mode == "HOLD"


def test_rehearsing_every_tick_changes_nothing_the_fleet_is_sent():
    # The daemon runs each tick's arithmetic once before the tick (to warm it) and throws
    # it away: two flights, one rehearsed before every tick, send the same bytes' worth.
    import time

    from gcs_bearing.bus.agent import BusControllers
    from gcs_bearing.mission import Bus

    def flight(rehearse: bool):  # batched controllers: the law itself is rehearsed too
        mission = case3().model_copy(update={"bus": Bus(prefix=f"test/rehearse{time.monotonic_ns()}")})
        bus = BusControllers(mission, batched=True)
        try:
            f = MemoryFlight(mission, until=5.0, bus=bus)
            done = f.fly(40.0, rehearse=rehearse)
            return f, done
        finally:
            bus.close()

    (plain, done_plain), (rehearsed, done_rehearsed) = flight(False), flight(True)
    assert done_plain.code == done_rehearsed.code == 0
    assert len(plain.sent) == len(rehearsed.sent) > 100
    for (t1, a1), (t2, a2) in zip(plain.sent, rehearsed.sent, strict=True):
        assert t1 == t2 and type(a1) is type(a2) and getattr(a1, "agent", None) == getattr(a2, "agent", None)
        for field in ("velocity", "position"):
            if hasattr(a1, field):
                np.testing.assert_array_equal(getattr(a1, field), getattr(a2, field))
    assert plain.coord.summary().as_dict() == rehearsed.coord.summary().as_dict()


def test_a_rehearsal_lead_that_is_not_a_positive_time_is_refused():
    import pytest

    for bad in (0.0, -0.002, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="rehearse_lead must be a positive number of seconds or None"):
            co.Daemon(case3(), rehearse_lead=bad)
    assert co.Daemon(case3(), rehearse_lead=None).rehearse_lead is None
    assert co.Daemon(case3()).rehearse_lead is None  # "auto": six vehicles are not worth the CPU
    assert co.Daemon(case3(), rehearse_lead=0.003).rehearse_lead == 0.003
    # A coordinator with peers (`run --owns`) reads their bus in views(): it never rehearses.
    from gcs_bearing.bus.agent import BusControllers

    mission = case3()
    bus = BusControllers(mission, batched=True, followers={3, 4})
    try:
        assert co.Daemon(mission, bus=bus, owned={1, 3, 4}, rehearse_lead=0.003).rehearse_lead is None
    finally:
        bus.close()
    import sys

    sys.path.insert(0, str(CONFIGS.parent / "benchmarks"))
    from swarm import swarm_mission

    big = parse_mission(swarm_mission(co.REHEARSE_FROM, prefix="test/rehearse-auto"), "swarm")
    daemon = co.Daemon(big)
    assert daemon.rehearse_lead == co.REHEARSE_LEAD  # from REHEARSE_FROM vehicles: on
    # ... and its links' heartbeats fall in PERIODIC_GROUPS equal groups over the second.
    phases = [link.phase for link in daemon.links.values()]
    assert sorted(set(phases)) == [k / co.PERIODIC_GROUPS for k in range(co.PERIODIC_GROUPS)]
    assert max(phases.count(p) for p in phases) - min(phases.count(p) for p in phases) <= 1
