"""PX4's flight modes as its commander keeps them and its MAVLink module reports them.

vehicle-sim keeps these numbers itself, from PX4's source, apart from the coordinator's
PX4 personality: a wrong number on either side then shows as a disagreement in the tests
(``tests/unit/test_px4_mode_numbers.py`` holds each side against the other).

- PX4's commander flies a *navigation state* (``vehicle_status.nav_state``,
  :class:`NavState`, from ``msg/VehicleStatus.msg``).
- The MAVLink module reports it as HEARTBEAT ``custom_mode``, a ``union px4_custom_mode``
  of a 16-bit reserved field, an 8-bit main mode and an 8-bit sub mode
  (``commander/px4_custom_mode.h``, ``get_px4_custom_mode``): :func:`custom_mode_of`.
- MAV_CMD_DO_SET_MODE names a mode by main and sub mode in params 2 and 3 when param 1 has
  MAV_MODE_FLAG_CUSTOM_MODE_ENABLED; the commander turns that into the navigation state
  the user asks for (``Commander::handle_command``): :func:`requested_nav_state`.
- HEARTBEAT ``base_mode`` is built from the vehicle's control-mode flags
  (``streams/HEARTBEAT.hpp`` over ``ModeUtil/control_mode.cpp``): the custom-mode bit
  always, SAFETY_ARMED when armed, MANUAL_INPUT when the mode takes sticks, STABILIZE when
  attitude is controlled, and AUTO | GUIDED | STABILIZE in the AUTO modes. Offboard is not
  an AUTO mode there: flown by velocity or position it reports STABILIZE only.
- COMPONENT_ARM_DISARM's param 2 of :data:`FORCE_ARM_DISARM` skips the checks
  (``Commander.cpp``).
"""

from __future__ import annotations

import enum
from collections.abc import Mapping, Sequence
from types import MappingProxyType
from typing import Final

from pymavlink.dialects.v20 import common as mavlink2

__all__ = [
    "FORCE_ARM_DISARM",
    "LABELS",
    "MODE_HOLD",
    "MODE_LAND",
    "MODE_MISSION",
    "MODE_OFFBOARD",
    "MODE_RTL",
    "MODE_TAKEOFF",
    "NavState",
    "custom_mode_of",
    "heartbeat_base_mode",
    "requested_nav_state",
]

#: COMPONENT_ARM_DISARM param 2 that forces an arm or a disarm.
FORCE_ARM_DISARM: Final[int] = 21196


class NavState(enum.IntEnum):
    """``vehicle_status.nav_state``: what PX4's commander is flying."""

    MANUAL = 0
    ALTCTL = 1
    POSCTL = 2
    AUTO_MISSION = 3
    AUTO_LOITER = 4  # Hold
    AUTO_RTL = 5  # Return
    POSITION_SLOW = 6
    ACRO = 10
    DESCEND = 12
    TERMINATION = 13
    OFFBOARD = 14
    STAB = 15
    AUTO_TAKEOFF = 17
    AUTO_LAND = 18
    AUTO_FOLLOW_TARGET = 19
    AUTO_PRECLAND = 20
    ORBIT = 21


# px4_custom_mode.h: the main modes (custom_mode bits 16..23) ...
_MAIN_MANUAL, _MAIN_ALTCTL, _MAIN_POSCTL, _MAIN_AUTO, _MAIN_ACRO = 1, 2, 3, 4, 5
_MAIN_OFFBOARD, _MAIN_STABILIZED = 6, 7
# ... AUTO's sub modes (bits 24..31) ...
_AUTO_READY, _AUTO_TAKEOFF, _AUTO_LOITER, _AUTO_MISSION, _AUTO_RTL, _AUTO_LAND = 1, 2, 3, 4, 5, 6
_AUTO_FOLLOW_TARGET, _AUTO_PRECLAND = 8, 9
# ... and POSCTL's.
_POSCTL_POSCTL, _POSCTL_ORBIT, _POSCTL_SLOW = 0, 1, 2

# get_px4_custom_mode(): (main, sub) of each navigation state.
_MAIN_SUB: Final[Mapping[NavState, tuple[int, int]]] = MappingProxyType(
    {
        NavState.MANUAL: (_MAIN_MANUAL, 0),
        NavState.ALTCTL: (_MAIN_ALTCTL, 0),
        NavState.POSCTL: (_MAIN_POSCTL, _POSCTL_POSCTL),
        NavState.ORBIT: (_MAIN_POSCTL, _POSCTL_ORBIT),
        NavState.POSITION_SLOW: (_MAIN_POSCTL, _POSCTL_SLOW),
        NavState.AUTO_MISSION: (_MAIN_AUTO, _AUTO_MISSION),
        NavState.AUTO_LOITER: (_MAIN_AUTO, _AUTO_LOITER),
        NavState.AUTO_RTL: (_MAIN_AUTO, _AUTO_RTL),
        NavState.AUTO_TAKEOFF: (_MAIN_AUTO, _AUTO_TAKEOFF),
        NavState.AUTO_LAND: (_MAIN_AUTO, _AUTO_LAND),
        NavState.DESCEND: (_MAIN_AUTO, _AUTO_LAND),
        NavState.AUTO_FOLLOW_TARGET: (_MAIN_AUTO, _AUTO_FOLLOW_TARGET),
        NavState.AUTO_PRECLAND: (_MAIN_AUTO, _AUTO_PRECLAND),
        NavState.ACRO: (_MAIN_ACRO, 0),
        NavState.TERMINATION: (_MAIN_MANUAL, 0),
        NavState.OFFBOARD: (_MAIN_OFFBOARD, 0),
        NavState.STAB: (_MAIN_STABILIZED, 0),
    }
)


def custom_mode_of(nav_state: NavState) -> int:
    """HEARTBEAT ``custom_mode`` PX4 reports in ``nav_state``.

    >>> custom_mode_of(NavState.OFFBOARD), custom_mode_of(NavState.AUTO_LOITER)
    (393216, 50593792)
    """
    main, sub = _MAIN_SUB[nav_state]
    return (main << 16) | (sub << 24)


MODE_HOLD: Final[int] = custom_mode_of(NavState.AUTO_LOITER)
MODE_TAKEOFF: Final[int] = custom_mode_of(NavState.AUTO_TAKEOFF)
MODE_LAND: Final[int] = custom_mode_of(NavState.AUTO_LAND)
MODE_RTL: Final[int] = custom_mode_of(NavState.AUTO_RTL)
MODE_MISSION: Final[int] = custom_mode_of(NavState.AUTO_MISSION)
MODE_OFFBOARD: Final[int] = custom_mode_of(NavState.OFFBOARD)

#: The name QGroundControl and PX4's own messages give each mode vehicle-sim reports.
LABELS: Final[Mapping[int, str]] = MappingProxyType(
    {
        MODE_HOLD: "Hold",
        MODE_TAKEOFF: "Takeoff",
        MODE_LAND: "Land",
        MODE_RTL: "Return",
        MODE_MISSION: "Mission",
        MODE_OFFBOARD: "Offboard",
    }
)

# Commander::handle_command, DO_SET_MODE: AUTO's sub modes a user may ask for.
_AUTO_REQUESTS: Final[Mapping[int, NavState]] = MappingProxyType(
    {
        _AUTO_LOITER: NavState.AUTO_LOITER,
        _AUTO_MISSION: NavState.AUTO_MISSION,
        _AUTO_RTL: NavState.AUTO_RTL,
        _AUTO_TAKEOFF: NavState.AUTO_TAKEOFF,
        _AUTO_LAND: NavState.AUTO_LAND,
        _AUTO_FOLLOW_TARGET: NavState.AUTO_FOLLOW_TARGET,
        _AUTO_PRECLAND: NavState.AUTO_PRECLAND,
    }
)
_POSCTL_REQUESTS: Final[Mapping[int, NavState]] = MappingProxyType(
    {
        _POSCTL_POSCTL: NavState.POSCTL,
        _POSCTL_ORBIT: NavState.ORBIT,
        _POSCTL_SLOW: NavState.POSITION_SLOW,
    }
)
_MAIN_REQUESTS: Final[Mapping[int, NavState]] = MappingProxyType(
    {
        _MAIN_MANUAL: NavState.MANUAL,
        _MAIN_ALTCTL: NavState.ALTCTL,
        _MAIN_ACRO: NavState.ACRO,
        _MAIN_OFFBOARD: NavState.OFFBOARD,
        _MAIN_STABILIZED: NavState.STAB,
    }
)


def requested_nav_state(params: Sequence[float]) -> NavState | None:
    """The navigation state a DO_SET_MODE with ``params`` (1..3) asks for, or None when it
    names none PX4 knows (no custom-mode bit in param 1, or an unknown main or sub mode)."""
    if not int(params[0]) & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return None
    main, sub = int(params[1]), int(params[2])
    if main == _MAIN_AUTO:
        return _AUTO_REQUESTS.get(sub)
    if main == _MAIN_POSCTL:
        return _POSCTL_REQUESTS.get(sub)
    return _MAIN_REQUESTS.get(main)


_STICKS = mavlink2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
_ATTITUDE = mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
_AUTO = (
    mavlink2.MAV_MODE_FLAG_AUTO_ENABLED
    | mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
    | mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
)
# control_mode.cpp's flags of a multicopter, as HEARTBEAT.hpp turns them into base_mode
# bits (offboard flown by velocity or position, the only offboard vehicle-sim flies).
_FLAGS: Final[Mapping[NavState, int]] = MappingProxyType(
    {
        NavState.MANUAL: _STICKS | _ATTITUDE,
        NavState.STAB: _STICKS | _ATTITUDE,
        NavState.ALTCTL: _STICKS | _ATTITUDE,
        NavState.POSCTL: _STICKS | _ATTITUDE,
        NavState.POSITION_SLOW: _STICKS | _ATTITUDE,
        NavState.ACRO: _STICKS,
        NavState.AUTO_MISSION: _AUTO,
        NavState.AUTO_LOITER: _AUTO,
        NavState.AUTO_RTL: _AUTO,
        NavState.AUTO_TAKEOFF: _AUTO,
        NavState.AUTO_LAND: _AUTO,
        NavState.AUTO_PRECLAND: _AUTO,
        NavState.DESCEND: _AUTO,
        NavState.OFFBOARD: _ATTITUDE,
        NavState.AUTO_FOLLOW_TARGET: _ATTITUDE,
        NavState.ORBIT: _ATTITUDE,
        NavState.TERMINATION: 0,
    }
)
_NAV_STATE_OF: Final[Mapping[int, NavState]] = MappingProxyType(
    # DESCEND and TERMINATION report the custom_mode of AUTO_LAND and MANUAL.
    {custom_mode_of(s): s for s in NavState if s not in (NavState.DESCEND, NavState.TERMINATION)}
)


def heartbeat_base_mode(custom_mode: int, armed: bool) -> int:
    """HEARTBEAT ``base_mode`` of a multicopter reporting ``custom_mode``, armed or not."""
    state = _NAV_STATE_OF.get(custom_mode)
    flags = 0 if state is None else _FLAGS[state]
    base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | flags
    return base | mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if armed else base
