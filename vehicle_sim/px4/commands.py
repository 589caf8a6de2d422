"""How a simulated PX4 vehicle answers COMMAND_LONG and COMMAND_INT.

Every command gets a COMMAND_ACK, to the sender's system and component; a command with no
handler here is UNSUPPORTED, one whose params do not convert is DENIED. DO_SET_MODE gets two,
as on PX4 main: ACCEPTED at once from the MAVLink module, then the commander's own result
(ACCEPTED, or TEMPORARILY_REJECTED after a STATUSTEXT saying why). Arming is DENIED, after
a CRITICAL STATUSTEXT in PX4's words, until the estimator has its origin (the warm-up after
boot, ``HealthAndArmingChecks``), and for good on a vehicle that refuses it
(:class:`~vehicle_sim.px4.state.Refusals`, as it may refuse OFFBOARD). Any mode may be
chosen while disarmed (``UserModeIntention.cpp``), Offboard when its rule holds.
Handled: arming and disarming (a disarm in the air only with PX4's force magic),
DO_SET_MODE (PX4's main and sub modes, see :mod:`vehicle_sim.px4.custom_mode`),
takeoff, land, return, and the stream commands of :class:`~vehicle_sim.px4.streams.
Px4Streams`. A message a command asks for (REQUEST_MESSAGE) follows its ACK.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from vehicle_sim.px4.custom_mode import FORCE_ARM_DISARM, NavState, requested_nav_state
from vehicle_sim.px4.streams import Px4Streams

__all__ = ["Command", "Px4Commands"]

_ACCEPTED: int = mavlink2.MAV_RESULT_ACCEPTED
_TEMP_REJECTED: int = mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
_DENIED: int = mavlink2.MAV_RESULT_DENIED
_UNSUPPORTED: int = mavlink2.MAV_RESULT_UNSUPPORTED
#: Commands that are a user's mode choice (``UserModeIntention.cpp``).
_MODE_COMMANDS = frozenset(
    {
        mavlink2.MAV_CMD_DO_SET_MODE,
        mavlink2.MAV_CMD_NAV_TAKEOFF,
        mavlink2.MAV_CMD_NAV_LAND,
        mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    }
)
#: The modes that need RC, which vehicle-sim has none of.
_MANUAL_MODES = frozenset(
    {
        NavState.MANUAL,
        NavState.ALTCTL,
        NavState.POSCTL,
        NavState.POSITION_SLOW,
        NavState.ORBIT,
        NavState.ACRO,
        NavState.STAB,
    }
)


@dataclass(frozen=True, slots=True)
class Command:
    """A COMMAND_LONG or COMMAND_INT as the handlers see it (COMMAND_INT's x, y as floats)."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    source_system: int
    source_component: int


class Px4Commands(Px4Streams):
    """The command handlers of :class:`~vehicle_sim.px4.vehicle.Px4Vehicle`."""

    __slots__ = ()

    def _command_handlers(self) -> dict[int, Callable[[Command, float], int]]:
        """MAV_CMD -> handler, each returning the MAV_RESULT of its COMMAND_ACK."""
        return {
            mavlink2.MAV_CMD_COMPONENT_ARM_DISARM: self._command_arm_disarm,
            mavlink2.MAV_CMD_DO_SET_MODE: self._command_do_set_mode,
            mavlink2.MAV_CMD_NAV_TAKEOFF: self._command_nav_takeoff,
            mavlink2.MAV_CMD_NAV_LAND: self._command_nav_land,
            mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._command_nav_return_to_launch,
            mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL: self._command_set_message_interval,
            mavlink2.MAV_CMD_REQUEST_MESSAGE: self._command_request_message,
            mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: (
                self._command_request_autopilot_capabilities
            ),
        }

    def _handle_message_command_long(self, msg: Any, now: float) -> None:
        cmd = Command(
            int(msg.command),
            (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7),
            msg.get_srcSystem(),
            msg.get_srcComponent(),
        )
        self._run_command(cmd, now)

    def _handle_message_command_int(self, msg: Any, now: float) -> None:
        cmd = Command(
            int(msg.command),
            (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z),
            msg.get_srcSystem(),
            msg.get_srcComponent(),
        )
        self._run_command(cmd, now)

    def _run_command(self, cmd: Command, now: float) -> None:
        self.stats.commands += 1
        handler = self._commands.get(cmd.command)
        self._after_ack.clear()
        if cmd.command == mavlink2.MAV_CMD_DO_SET_MODE:  # the MAVLink module's own ACK first
            self._queue(
                self.mav.command_ack_encode(
                    cmd.command, _ACCEPTED, 0, 0, cmd.source_system, cmd.source_component
                )
            )
        if handler is None:
            result = _UNSUPPORTED
        else:
            try:
                result = handler(cmd, now)
            except (ValueError, OverflowError):
                result = _DENIED
        if result == _ACCEPTED and cmd.command in _MODE_COMMANDS:
            self._intention = self.mode  # the user's mode intention; a failsafe ends here
            self._failsafe = False
        self._queue(
            self.mav.command_ack_encode(
                cmd.command, result, 0, 0, cmd.source_system, cmd.source_component
            )
        )
        for mid in self._after_ack:
            self._send_message(mid, now)
        self._after_ack.clear()

    # ------------------------------------------------------------------ command handlers
    # Each returns the MAV_RESULT; messages to send after the ACK go to self._after_ack.

    def _command_arm_disarm(self, cmd: Command, now: float) -> int:
        arm = cmd.params[0] > 0.5
        if arm:
            if self.armed:
                return _ACCEPTED
            unhealthy = now < self._origin_at or self._refusals.arming
            if unhealthy and round(cmd.params[1]) != FORCE_ARM_DISARM:
                # No global position yet, or a check that never passes (HealthAndArmingChecks).
                self._statustext(
                    mavlink2.MAV_SEVERITY_CRITICAL,
                    "Arming denied: Resolve system health failures first",
                )
                return _DENIED
            self._arm(now)
            return _ACCEPTED
        if not self.armed:
            return _ACCEPTED
        forced = round(cmd.params[1]) == FORCE_ARM_DISARM
        if not self.landed and not forced:
            self._statustext(mavlink2.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return _TEMP_REJECTED
        self._disarm(now)
        return _ACCEPTED

    def _command_do_set_mode(self, cmd: Command, now: float) -> int:
        state = requested_nav_state(cmd.params)
        if state is None:  # no custom-mode bit, or a mode PX4 does not know
            return _DENIED
        if state == NavState.OFFBOARD:
            if self._refusals.offboard or not self.offboard_available(now):
                self._statustext(
                    mavlink2.MAV_SEVERITY_CRITICAL,
                    "Switching to Offboard is currently not available",
                )
                return _TEMP_REJECTED
            self._enter_offboard(now)
            return _ACCEPTED
        if state == NavState.AUTO_LOITER:
            self._enter_hold(now)
            return _ACCEPTED
        if state == NavState.AUTO_LAND:
            self._enter_land(now)
            return _ACCEPTED
        if state == NavState.AUTO_RTL:
            self._enter_rtl(now)
            return _ACCEPTED
        if state == NavState.AUTO_TAKEOFF:
            return self._takeoff(now, math.nan)
        if state == NavState.AUTO_MISSION:
            self._statustext(
                mavlink2.MAV_SEVERITY_CRITICAL, "Mission mode not available: no mission"
            )
            return _TEMP_REJECTED
        if state in _MANUAL_MODES:
            self._statustext(
                mavlink2.MAV_SEVERITY_CRITICAL, "Manual control lost: mode not available"
            )
            return _TEMP_REJECTED
        return _DENIED

    def _takeoff(self, now: float, altitude_amsl: float) -> int:
        if not self.armed:
            self._statustext(mavlink2.MAV_SEVERITY_CRITICAL, "Takeoff denied: disarmed")
            return _TEMP_REJECTED
        if math.isfinite(altitude_amsl):
            altitude = altitude_amsl - self._world_origin.alt
        else:  # above home (where it armed)
            altitude = float(self._home_enu[2]) + self.param("MIS_TAKEOFF_ALT")
        altitude = max(altitude, float(self.kin.position[2]))
        self._enter_takeoff(now, altitude)
        return _ACCEPTED

    def _command_nav_takeoff(self, cmd: Command, now: float) -> int:
        return self._takeoff(now, float(cmd.params[6]))

    def _command_nav_land(self, cmd: Command, now: float) -> int:
        self._enter_land(now)
        return _ACCEPTED

    def _command_nav_return_to_launch(self, cmd: Command, now: float) -> int:
        self._enter_rtl(now)
        return _ACCEPTED
