"""The named commands a link sends: arm, disarm, the modes, takeoff, land.

Each is one COMMAND_LONG with the parameters the vehicle's autopilot personality gives
(:mod:`gcs_bearing.mavlink.autopilots`), sent and retried by the link's
``send_command`` until acknowledged. :class:`gcs_bearing.mavlink.link.VehicleLink` speaks
this vocabulary; a class that has ``send_command`` and an ``autopilot`` can too.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Sequence

from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.mavlink.autopilots import Autopilot

__all__ = ["CommandVocabulary"]


class CommandVocabulary(abc.ABC):
    """Arm, disarm, OFFBOARD, Hold, takeoff and land over ``send_command``."""

    __slots__ = ()

    @property
    @abc.abstractmethod
    def autopilot(self) -> Autopilot:
        """The vehicle's autopilot personality (what its HEARTBEAT said it is)."""

    @abc.abstractmethod
    def send_command(
        self, command: int, params: Sequence[float], now: float, *, quiet: bool = False
    ) -> None:
        """Send ``command`` with ``params`` (COMMAND_LONG), retried until acknowledged."""

    def arm(self, now: float) -> None:
        self.send_command(
            mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, self.autopilot.arm_command(True), now
        )

    def disarm(self, now: float, force: bool = False) -> None:
        """Disarm; ``force`` with the autopilot's magic (PX4: 21196), which lands no one."""
        self.send_command(
            mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, self.autopilot.arm_command(False, force), now
        )

    def set_mode_offboard(self, now: float) -> None:
        """DO_SET_MODE (129, 6, 0) on PX4, as MAVSDK's offboard start."""
        self._set_mode("OFFBOARD", now)

    def set_mode_hold(self, now: float) -> None:
        """DO_SET_MODE (129, 4, 3) on PX4: AUTO.LOITER, its Hold."""
        self._set_mode("HOLD", now)

    def takeoff(self, altitude: float, now: float) -> None:
        """NAV_TAKEOFF; ``altitude`` is param 7, metres **AMSL** as MAVLink defines it.

        ``math.nan`` lets the vehicle use its default (PX4: MIS_TAKEOFF_ALT above home).
        Yaw, latitude and longitude are NaN, MAVLink's "current value": zeros would
        name a place (0°, 0°), not "here".
        """
        nan = math.nan
        self.send_command(
            mavlink2.MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, nan, nan, nan, altitude), now
        )

    def land(self, now: float) -> None:
        """NAV_LAND where the vehicle is (yaw, latitude, longitude, altitude NaN)."""
        nan = math.nan
        self.send_command(mavlink2.MAV_CMD_NAV_LAND, (0.0, 0.0, 0.0, nan, nan, nan, nan), now)

    def _set_mode(self, mode: str, now: float) -> None:
        # The armed bit is always set (129): PX4 ignores it in DO_SET_MODE, arming is
        # COMPONENT_ARM_DISARM's.
        params = self.autopilot.mode_command(mode, armed=True)
        self.send_command(mavlink2.MAV_CMD_DO_SET_MODE, params, now)
