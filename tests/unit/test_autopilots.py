"""The PX4 personality against PX4's own source, and the registry the link picks it from."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.mavlink import autopilots
from gcs_bearing.mavlink.autopilots import AckOutcome, Autopilot
from gcs_bearing.mavlink.autopilots.px4 import (
    COMMANDS,
    FORCE_DISARM,
    MODE_HOLD,
    MODE_LAND,
    MODE_MISSION,
    MODE_OFFBOARD,
    MODE_RTL,
    MODE_TAKEOFF,
    MODES,
    PX4,
    AutoSubMode,
    MainMode,
    PosctlSubMode,
    custom_mode,
    main_mode,
    sub_mode,
)


def test_the_mode_numbers_are_those_of_px4_custom_mode_h() -> None:
    # Checked against PX4-Autopilot's src/modules/commander/px4_custom_mode.h (main branch,
    # early 2026): enum PX4_CUSTOM_MAIN_MODE, PX4_CUSTOM_SUB_MODE_AUTO, PX4_CUSTOM_SUB_MODE_POSCTL.
    assert {m.name: int(m) for m in MainMode} == {
        "MANUAL": 1,
        "ALTCTL": 2,
        "POSCTL": 3,
        "AUTO": 4,
        "ACRO": 5,
        "OFFBOARD": 6,
        "STABILIZED": 7,
        "RATTITUDE_LEGACY": 8,
        "SIMPLE": 9,
        "TERMINATION": 10,
        "ALTITUDE_CRUISE": 11,
    }
    assert {m.name: int(m) for m in AutoSubMode} == {
        "READY": 1,
        "TAKEOFF": 2,
        "LOITER": 3,
        "MISSION": 4,
        "RTL": 5,
        "LAND": 6,
        "RESERVED_DO_NOT_USE": 7,
        "FOLLOW_TARGET": 8,
        "PRECLAND": 9,
        "VTOL_TAKEOFF": 10,
        **{f"EXTERNAL{k}": 10 + k for k in range(1, 9)},
    }
    assert {m.name: int(m) for m in PosctlSubMode} == {"POSCTL": 0, "ORBIT": 1, "SLOW": 2}
    # union px4_custom_mode: uint16 reserved, uint8 main_mode, uint8 sub_mode (little-endian).
    assert custom_mode(6) == 393216 == int.from_bytes(bytes((0, 0, 6, 0)), "little")
    assert custom_mode(4, 3) == 50593792 == int.from_bytes(bytes((0, 0, 4, 3)), "little")
    assert (MODE_HOLD, MODE_OFFBOARD) == (50593792, 393216)
    assert (
        custom_mode(4, 2),
        custom_mode(4, 4),
        custom_mode(4, 5),
        custom_mode(4, 6),
    ) == (MODE_TAKEOFF, MODE_MISSION, MODE_RTL, MODE_LAND)
    assert (main_mode(MODE_RTL), sub_mode(MODE_RTL)) == (4, 5)
    assert MainMode.AUTO == 4 and AutoSubMode.LOITER == 3  # Hold is AUTO_LOITER
    assert autopilots.AUTOPILOTS[12] is PX4 and PX4.mav_autopilot == mavlink2.MAV_AUTOPILOT_PX4


@pytest.mark.parametrize(
    "custom, name",
    [
        (393216, "OFFBOARD"),
        (50593792, "HOLD"),
        (custom_mode(4, 2), "TAKEOFF"),
        (custom_mode(4, 6), "LAND"),
        (custom_mode(4, 5), "RTL"),
        (custom_mode(4, 4), "MISSION"),
        (custom_mode(3), "POSCTL"),
        (custom_mode(2), "ALTCTL"),
        (custom_mode(1), "MANUAL"),
        (custom_mode(7), "STABILIZED"),
        (custom_mode(4, 9), f"UNKNOWN({custom_mode(4, 9)})"),
        (0, "UNKNOWN(0)"),
        (custom_mode(9), f"UNKNOWN({custom_mode(9)})"),
    ],
)
def test_px4_custom_mode_is_decoded(custom: int, name: str) -> None:
    assert PX4.decode_mode(custom) == name


def test_every_named_mode_encodes_and_decodes_to_itself() -> None:
    for mode in MODES:
        assert PX4.decode_mode(PX4.encode_mode(mode.name)) == mode.name
        assert PX4.label(mode.custom_mode) == mode.label
    assert PX4.label(MODE_HOLD) == "Hold" and PX4.label(MODE_RTL) == "Return"
    assert PX4.label(custom_mode(4, 9)) is None
    with pytest.raises(KeyError):
        PX4.encode_mode("GUIDED")


def test_do_set_mode_params_carry_the_custom_bit_and_the_armed_bit_only_when_armed() -> None:
    assert PX4.mode_command("OFFBOARD", armed=True) == (129.0, 6.0, 0.0)  # MAVSDK's offboard start
    assert PX4.mode_command("OFFBOARD", armed=False) == (1.0, 6.0, 0.0)
    assert PX4.mode_command("HOLD", armed=True) == (129.0, 4.0, 3.0)  # MAVSDK's offboard stop


def test_arming_params_and_the_force_magic() -> None:
    assert FORCE_DISARM == 21196
    assert PX4.arm_command(True) == (1.0, 0.0)
    assert PX4.arm_command(False) == (0.0, 0.0)
    assert PX4.arm_command(False, force=True) == (0.0, 21196.0)


def test_ack_results_are_accepted_in_progress_or_refused() -> None:
    cmd = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
    assert PX4.ack_outcome(cmd, mavlink2.MAV_RESULT_ACCEPTED) is AckOutcome.ACCEPTED
    assert PX4.ack_outcome(cmd, mavlink2.MAV_RESULT_IN_PROGRESS) is AckOutcome.IN_PROGRESS
    for result in (
        mavlink2.MAV_RESULT_TEMPORARILY_REJECTED,
        mavlink2.MAV_RESULT_DENIED,
        mavlink2.MAV_RESULT_UNSUPPORTED,
        mavlink2.MAV_RESULT_FAILED,
        200,
    ):
        assert PX4.ack_outcome(cmd, result) is AckOutcome.REFUSED
    assert mavlink2.MAV_CMD_DO_SET_MODE in PX4.acked_twice


def test_the_registry_is_keyed_by_heartbeat_autopilot_and_falls_back_to_px4() -> None:
    px4: Autopilot = PX4  # PX4 satisfies the declared interface (mypy checks this line)
    assert autopilots.for_heartbeat(mavlink2.MAV_AUTOPILOT_PX4) is px4
    assert autopilots.for_heartbeat(mavlink2.MAV_AUTOPILOT_INVALID) is autopilots.DEFAULT is PX4
    sentinel = object()
    assert (
        autopilots.for_heartbeat(mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, default=sentinel) is sentinel
    )  # type: ignore[arg-type]


def test_vehicle_sim_models_exactly_the_commands_the_personality_names() -> None:
    from vehicle_sim.px4 import Demand, Kinematics, Px4Vehicle

    vehicle = Px4Vehicle(3, Kinematics.standalone(), Demand.standalone())
    assert set(vehicle._commands) == COMMANDS
    assert mavlink2.MAV_CMD_DO_REPOSITION not in COMMANDS  # answered UNSUPPORTED


def test_every_command_the_link_sends_is_one_px4_answers() -> None:
    from gcs_bearing.mavlink.link import VehicleLink

    link = VehicleLink(3, 3)
    vehicle = mavlink2.MAVLink(None, 3, 1)
    link.receive_datagram(
        bytes(mavlink2.MAVLink_heartbeat_message(2, 12, 0, MODE_HOLD, 3, 3).pack(vehicle)), 0.0
    )  # connected: the stream request
    for k, ask in enumerate(
        (link.arm, link.disarm, link.set_mode_offboard, link.set_mode_hold, link.land)
    ):
        ask(0.1 * k)
    link.takeoff(float("nan"), 1.0)
    parser = mavlink2.MAVLink(None, 255, 190)
    sent = {
        m.command
        for d in link.datagrams_to_send()
        for m in parser.parse_buffer(d) or []
        if m.get_type() == "COMMAND_LONG"
    }
    assert len(sent) == 5 and sent <= COMMANDS
