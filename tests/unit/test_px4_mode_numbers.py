"""The coordinator's PX4 personality and vehicle-sim's PX4 agree on PX4's mode numbers.

Each side keeps PX4's numbers itself (``gcs_bearing/mavlink/autopilots/px4.py`` and
``vehicle_sim/px4/custom_mode.py``); a wrong number on either side fails here instead of
being shared by both and flying only against vehicle-sim.
"""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.mavlink.autopilots import px4 as coordinator
from vehicle_sim.px4 import custom_mode as sim

#: The coordinator's mode names and the navigation state PX4 flies for each.
NAV_STATES = {
    "MANUAL": sim.NavState.MANUAL,
    "ALTCTL": sim.NavState.ALTCTL,
    "POSCTL": sim.NavState.POSCTL,
    "OFFBOARD": sim.NavState.OFFBOARD,
    "STABILIZED": sim.NavState.STAB,
    "TAKEOFF": sim.NavState.AUTO_TAKEOFF,
    "HOLD": sim.NavState.AUTO_LOITER,
    "MISSION": sim.NavState.AUTO_MISSION,
    "RTL": sim.NavState.AUTO_RTL,
    "LAND": sim.NavState.AUTO_LAND,
}


def test_every_mode_the_coordinator_names_has_a_navigation_state_here() -> None:
    assert {m.name for m in coordinator.MODES} == set(NAV_STATES)


@pytest.mark.parametrize("name", sorted(NAV_STATES))
def test_the_coordinator_decodes_what_vehicle_sim_reports_in_each_mode(name: str) -> None:
    reported = sim.custom_mode_of(NAV_STATES[name])
    assert coordinator.PX4.decode_mode(reported) == name
    assert coordinator.PX4.encode_mode(name) == reported


@pytest.mark.parametrize("armed", [False, True])
@pytest.mark.parametrize("name", sorted(NAV_STATES))
def test_vehicle_sim_reads_the_coordinators_do_set_mode_as_the_mode_it_names(
    name: str, armed: bool
) -> None:
    params = coordinator.PX4.mode_command(name, armed=armed)
    assert sim.requested_nav_state(params) == NAV_STATES[name]


def test_a_do_set_mode_without_the_custom_mode_bit_names_no_px4_mode() -> None:
    assert sim.requested_nav_state((128.0, 6.0, 0.0)) is None
    assert sim.requested_nav_state((1.0, 4.0, 7.0)) is None  # AUTO's retired RTGS
    assert sim.requested_nav_state((1.0, 42.0, 0.0)) is None


def test_the_force_magic_is_the_same_on_both_sides() -> None:
    assert coordinator.FORCE_DISARM == sim.FORCE_ARM_DISARM == 21196
    assert coordinator.PX4.arm_command(False, force=True)[1] == sim.FORCE_ARM_DISARM


def test_offboard_reports_stabilize_only_not_an_auto_mode() -> None:
    # control_mode.cpp: offboard by velocity or position controls attitude but is not "auto".
    base = sim.heartbeat_base_mode(sim.MODE_OFFBOARD, armed=True)
    assert base & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    assert base & mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
    assert not base & mavlink2.MAV_MODE_FLAG_AUTO_ENABLED
    assert not base & mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED


def test_hold_reports_auto_guided_and_stabilize_and_the_armed_bit_only_when_armed() -> None:
    auto = (
        mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        | mavlink2.MAV_MODE_FLAG_AUTO_ENABLED
        | mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
        | mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
    )
    assert sim.heartbeat_base_mode(sim.MODE_HOLD, armed=False) == auto
    assert sim.heartbeat_base_mode(sim.MODE_HOLD, armed=True) == (
        auto | mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    )


def test_position_mode_takes_sticks_and_is_not_guided() -> None:
    base = sim.heartbeat_base_mode(sim.custom_mode_of(sim.NavState.POSCTL), armed=False)
    assert base & mavlink2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    assert not base & (mavlink2.MAV_MODE_FLAG_AUTO_ENABLED | mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED)
