"""PX4's personality on MAVLink: its flight modes, how DO_SET_MODE asks for them, how it answers.

The coordinator's link decodes a PX4 vehicle's HEARTBEAT and asks it for modes through
:data:`PX4`. vehicle-sim keeps PX4's numbers itself (``vehicle_sim/px4/custom_mode.py``),
so the tests see where the two disagree. The facts, from PX4's own source (main branch,
early 2026):

- ``custom_mode`` is PX4's ``union px4_custom_mode`` (``px4_custom_mode.h``): bits 0..15
  reserved, bits 16..23 the main mode, bits 24..31 the sub mode (AUTO's, or POSCTL's);
  :class:`MainMode`, :class:`AutoSubMode` and :class:`PosctlSubMode` are its enums.
- MAV_CMD_DO_SET_MODE: param 1 the base mode, whose MAV_MODE_FLAG_CUSTOM_MODE_ENABLED bit
  says params 2 and 3 are the main and sub mode (``Commander.cpp``). PX4 ignores the armed
  bit there (arming is COMPONENT_ARM_DISARM's); a GCS sets it when the vehicle is armed, as
  MAVSDK does.
- HEARTBEAT's ``base_mode`` has the armed bit when armed (``streams/HEARTBEAT.hpp``); the
  link reads nothing else from it.
- COMPONENT_ARM_DISARM: param 1 rounded is 1 (arm) or 0 (disarm), anything else is refused;
  param 2 rounded to :data:`FORCE_DISARM` (21196) forces it: checks skipped, a disarm in
  the air allowed.
- Every command gets a COMMAND_ACK; one PX4 has no handler for is UNSUPPORTED. DO_SET_MODE is
  acknowledged twice on PX4 main: ACCEPTED at once by the MAVLink module, then the
  commander's own result (TEMPORARILY_REJECTED when the mode cannot be entered), so the mode
  a HEARTBEAT reports, not the ACK, confirms a mode change. IN_PROGRESS means a command is
  still running and a final ACK follows.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.mavlink.autopilots.base import AckOutcome

__all__ = [
    "COMMANDS",
    "FORCE_DISARM",
    "MAV_AUTOPILOT_PX4",
    "MODES",
    "MODE_HOLD",
    "MODE_LAND",
    "MODE_MISSION",
    "MODE_OFFBOARD",
    "MODE_RTL",
    "MODE_TAKEOFF",
    "PX4",
    "VELOCITY_LIMITS",
    "VELOCITY_LIMIT_PARAMS",
    "AutoSubMode",
    "MainMode",
    "Mode",
    "PosctlSubMode",
    "Px4",
    "custom_mode",
    "main_mode",
    "sub_mode",
]

#: ``HEARTBEAT.autopilot`` of a PX4 vehicle.
MAV_AUTOPILOT_PX4: Final[int] = mavlink2.MAV_AUTOPILOT_PX4


class MainMode(enum.IntEnum):
    """PX4_CUSTOM_MAIN_MODE: ``custom_mode`` bits 16..23."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE_LEGACY = 8
    SIMPLE = 9  # reserved, unused
    TERMINATION = 10
    ALTITUDE_CRUISE = 11


class AutoSubMode(enum.IntEnum):
    """PX4_CUSTOM_SUB_MODE_AUTO: ``custom_mode`` bits 24..31 in :attr:`MainMode.AUTO`."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3  # Hold
    MISSION = 4
    RTL = 5  # Return
    LAND = 6
    RESERVED_DO_NOT_USE = 7  # was RTGS
    FOLLOW_TARGET = 8
    PRECLAND = 9
    VTOL_TAKEOFF = 10
    EXTERNAL1 = 11
    EXTERNAL2 = 12
    EXTERNAL3 = 13
    EXTERNAL4 = 14
    EXTERNAL5 = 15
    EXTERNAL6 = 16
    EXTERNAL7 = 17
    EXTERNAL8 = 18


class PosctlSubMode(enum.IntEnum):
    """PX4_CUSTOM_SUB_MODE_POSCTL: ``custom_mode`` bits 24..31 in :attr:`MainMode.POSCTL`."""

    POSCTL = 0
    ORBIT = 1
    SLOW = 2


def custom_mode(main: int, sub: int = 0) -> int:
    """PX4's HEARTBEAT ``custom_mode`` of a main and sub mode: ``(main << 16) | (sub << 24)``.

    >>> custom_mode(MainMode.OFFBOARD), custom_mode(MainMode.AUTO, AutoSubMode.LOITER)
    (393216, 50593792)
    """
    return (int(main) << 16) | (int(sub) << 24)


def main_mode(custom: int) -> int:
    """The main mode of a ``custom_mode`` (bits 16..23)."""
    return (custom >> 16) & 0xFF


def sub_mode(custom: int) -> int:
    """The sub mode of a ``custom_mode`` (bits 24..31)."""
    return (custom >> 24) & 0xFF


@dataclass(frozen=True, slots=True)
class Mode:
    """A flight mode the coordinator names: its name, PX4's own name for it, its numbers."""

    name: str  # the coordinator's (VehicleStatus.mode): "HOLD"
    label: str  # PX4's (and QGroundControl's): "Hold"
    main: MainMode
    sub: int = 0

    @property
    def custom_mode(self) -> int:
        """The HEARTBEAT ``custom_mode`` of this mode."""
        return custom_mode(self.main, self.sub)


#: The modes a PX4 vehicle reports by name. Any other ``custom_mode`` decodes as
#: ``UNKNOWN(<n>)``.
MODES: Final[tuple[Mode, ...]] = (
    Mode("MANUAL", "Manual", MainMode.MANUAL),
    Mode("ALTCTL", "Altitude", MainMode.ALTCTL),
    Mode("POSCTL", "Position", MainMode.POSCTL),
    Mode("OFFBOARD", "Offboard", MainMode.OFFBOARD),
    Mode("STABILIZED", "Stabilized", MainMode.STABILIZED),
    Mode("TAKEOFF", "Takeoff", MainMode.AUTO, AutoSubMode.TAKEOFF),
    Mode("HOLD", "Hold", MainMode.AUTO, AutoSubMode.LOITER),
    Mode("MISSION", "Mission", MainMode.AUTO, AutoSubMode.MISSION),
    Mode("RTL", "Return", MainMode.AUTO, AutoSubMode.RTL),
    Mode("LAND", "Land", MainMode.AUTO, AutoSubMode.LAND),
)

MODE_HOLD: Final[int] = custom_mode(MainMode.AUTO, AutoSubMode.LOITER)  # 50593792
MODE_TAKEOFF: Final[int] = custom_mode(MainMode.AUTO, AutoSubMode.TAKEOFF)
MODE_LAND: Final[int] = custom_mode(MainMode.AUTO, AutoSubMode.LAND)
MODE_RTL: Final[int] = custom_mode(MainMode.AUTO, AutoSubMode.RTL)
MODE_MISSION: Final[int] = custom_mode(MainMode.AUTO, AutoSubMode.MISSION)
MODE_OFFBOARD: Final[int] = custom_mode(MainMode.OFFBOARD)  # 393216

#: COMPONENT_ARM_DISARM param 2 that forces an arm or disarm.
FORCE_DISARM: Final[int] = 21196

#: The parameters PX4's position controller clips an offboard velocity with
#: (``PositionControl.cpp``): the horizontal norm, the climb and the descent, m/s ...
VELOCITY_LIMIT_PARAMS: Final = ("MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN")
#: ... and their defaults (``mc_pos_control_params.c``).
VELOCITY_LIMITS: Final = (12.0, 3.0, 1.5)

#: The commands (MAVLink's ids) PX4 answers that the link sends and vehicle-sim models:
#: arming, DO_SET_MODE, NAV_TAKEOFF (param 7 the altitude AMSL; NaN: MIS_TAKEOFF_ALT above
#: home), NAV_LAND, NAV_RETURN_TO_LAUNCH, SET_MESSAGE_INTERVAL (param 1 the message id, param
#: 2 µs, -1 off, 0 default; per link), REQUEST_MESSAGE (param 1 the message id, sent after
#: the ACK) and REQUEST_AUTOPILOT_CAPABILITIES. Any other gets UNSUPPORTED.
COMMANDS: Final[frozenset[int]] = frozenset(
    {
        mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
        mavlink2.MAV_CMD_DO_SET_MODE,
        mavlink2.MAV_CMD_NAV_TAKEOFF,
        mavlink2.MAV_CMD_NAV_LAND,
        mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH,
        mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
        mavlink2.MAV_CMD_REQUEST_MESSAGE,
        mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    }
)

_CUSTOM: Final[int] = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
_ARMED: Final[int] = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
_ACCEPTED: Final[int] = mavlink2.MAV_RESULT_ACCEPTED
_IN_PROGRESS: Final[int] = mavlink2.MAV_RESULT_IN_PROGRESS


class Px4:
    """The :class:`~gcs_bearing.mavlink.autopilots.base.Autopilot` of PX4, with PX4's own
    names of its modes."""

    __slots__ = ("_by_custom", "_by_name", "_by_sub", "_labels")

    mav_autopilot: Final[int] = MAV_AUTOPILOT_PX4
    name: Final[str] = "PX4"
    #: DO_SET_MODE is answered twice by PX4 main (ACCEPTED, then the commander's result).
    acked_twice: Final[frozenset[int]] = frozenset({mavlink2.MAV_CMD_DO_SET_MODE})

    def __init__(self, modes: Sequence[Mode] = MODES) -> None:
        self._by_name = {m.name: m for m in modes}
        self._labels = {m.custom_mode: m.label for m in modes}
        # AUTO modes are told apart by the sub mode alone; the others need the rest zero.
        self._by_sub = {m.sub: m.name for m in modes if m.main == MainMode.AUTO}
        self._by_custom = {m.custom_mode: m.name for m in modes if m.main != MainMode.AUTO}

    def decode_mode(self, custom_mode: int) -> str:
        """The mode name of a PX4 ``custom_mode``, or ``"UNKNOWN(<n>)"``.

        >>> PX4.decode_mode(393216), PX4.decode_mode(50593792)
        ('OFFBOARD', 'HOLD')
        """
        if (custom_mode >> 16) & 0xFF == MainMode.AUTO:
            name = self._by_sub.get((custom_mode >> 24) & 0xFF)
        else:
            name = self._by_custom.get(custom_mode)
        return name if name is not None else f"UNKNOWN({custom_mode})"

    def encode_mode(self, mode: str) -> int:
        """The ``custom_mode`` of mode ``mode`` (a name of :data:`MODES`)."""
        return self._by_name[mode].custom_mode

    def label(self, custom_mode: int) -> str | None:
        """PX4's own name of a ``custom_mode`` ("Hold", "Return"), None if it has none here."""
        return self._labels.get(custom_mode)

    def mode_command(self, mode: str, armed: bool) -> tuple[float, float, float]:
        """DO_SET_MODE params 1..3 for ``mode``: the custom-mode bit (with the armed bit when
        ``armed``), the main mode, the sub mode."""
        m = self._by_name[mode]
        base = _CUSTOM | (_ARMED if armed else 0)
        return float(base), float(m.main), float(m.sub)

    def arm_command(self, arm: bool, force: bool = False) -> tuple[float, float]:
        """COMPONENT_ARM_DISARM params 1..2 (param 2 :data:`FORCE_DISARM` when ``force``)."""
        return (1.0 if arm else 0.0), (float(FORCE_DISARM) if force else 0.0)

    def ack_outcome(self, command: int, result: int) -> AckOutcome:
        """ACCEPTED is done, IN_PROGRESS is still running, every other result a refusal."""
        if result == _ACCEPTED:
            return AckOutcome.ACCEPTED
        if result == _IN_PROGRESS:
            return AckOutcome.IN_PROGRESS
        return AckOutcome.REFUSED


#: PX4, as the link uses it.
PX4: Final = Px4()
