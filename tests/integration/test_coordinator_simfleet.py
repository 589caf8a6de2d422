"""The flight sequence against vehicle_sim's SimFleet, in memory with explicit times.

Real MAVLink bytes both ways (VehicleLink <-> the PX4 personality), no sockets, no
sleeping: the coordinator's rules are checked against the stub's PX4 rules.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml
from support.memfly import MemoryFlight

from gcs_bearing.exit_codes import EXIT_LOST
from gcs_bearing.fleet.actions import Arm, Finished, RequestOffboard, SendPosition, SendVelocity
from gcs_bearing.fleet.states import Phase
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
        if isinstance(a, (SendPosition, SendVelocity)):
            first_setpoint.setdefault(a.agent, now)
        if isinstance(a, RequestOffboard):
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
    assert {a.agent for _, a in flight.sent if isinstance(a, Arm)} == set(range(1, 7))
    for agent in range(1, 7):
        assert flight.fleet.position_enu(agent)[2] > 9.5
    assert all(link.status.armed for link in flight.links.values())


def test_a_sysid_nobody_answers_is_named_and_nothing_is_armed_or_moved():
    flight = MemoryFlight(case3([{"id": 4, "sysid": 44}]), fleet_mission=case3())
    done = flight.fly(30.0)
    assert done.code == EXIT_LOST
    assert "agent 4" in done.reason and "expected MAVLink sysid 44" in done.reason
    assert "heard sysid 4" in done.reason
    assert not [a for _, a in flight.sent if not isinstance(a, Finished)]
    start = flight.mission.to_enu(flight.mission.geometry().p0)
    for k, agent in enumerate(flight.fleet.ids):
        assert np.linalg.norm(flight.fleet.position_enu(agent) - start[k]) < 0.05
        assert flight.fleet.vehicle(agent).mode_name == "Hold"


def test_a_vehicle_gone_silent_holds_the_fleet_and_ends_with_exit_3_after_grace():
    flight = MemoryFlight(case3(grace=2.0), until=30.0)

    def cut(f, now):
        if f.coord.phase is Phase.FORMING and f.coord.mission_time(now) >= 1.0:
            f.dead.add(6)
        return []

    done = flight.fly(60.0, on_tick=cut)
    assert done.code == EXIT_LOST and "agent 6" in done.reason
    assert any("fleet holds" in e and "agent 6" in e for e in flight.log)
    t_end = flight.coord.summary().t_end
    assert 2.5 < t_end < 6.0
    # Every follower that still answers ended in Hold at its held point.
    for agent in (3, 4, 5):
        assert flight.links[agent].status.mode == "HOLD"
