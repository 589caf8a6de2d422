"""Where one vehicle's local frame is: its GPS_GLOBAL_ORIGIN, asked for until it comes.

PX4 sends GPS_GLOBAL_ORIGIN when its estimator sets or moves the origin and on
REQUEST_MESSAGE, never periodically; a vehicle whose estimator has no global position yet
refuses the request. So the session asks on connecting (and after a silence or a reboot,
when the origin may have moved) and again every ``retry`` seconds until one arrives.
"""

from __future__ import annotations

import math
from typing import Final

from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.mavlink.events import OriginReceived

__all__ = ["ORIGIN_REQUEST", "OriginWatch"]

#: The COMMAND_LONG that asks for it: REQUEST_MESSAGE(GPS_GLOBAL_ORIGIN).
ORIGIN_REQUEST: Final = (
    mavlink2.MAV_CMD_REQUEST_MESSAGE,
    (float(mavlink2.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN),),
)


class OriginWatch:
    """The latest GPS_GLOBAL_ORIGIN of one vehicle and when to ask for it (sans-IO).

    ``retry`` (s): how often to ask until it arrives; 0 never asks (the origin is still
    taken when the vehicle sends it)."""

    __slots__ = ("_due", "origin", "retry")

    def __init__(self, retry: float) -> None:
        self.retry = retry
        self.origin: tuple[int, int, int] | None = None  # (lat, lon deg × 1e7, alt mm AMSL)
        self._due = math.inf

    def restart(self, now: float) -> None:
        """Connected, back after a silence, or rebooted: the origin may have moved."""
        if self.retry > 0:
            self.origin = None
            self._due = now

    def next_deadline(self) -> float:
        """When :meth:`ask` next says yes (``inf``: never, the origin is known)."""
        return math.inf if self.origin is not None else self._due

    def ask(self, now: float) -> bool:
        """Is a request due at ``now``? (It is then scheduled ``retry`` s later.)"""
        if self.origin is not None or now < self._due:
            return False
        self._due = now + self.retry
        return True

    def received(self, latitude: int, longitude: int, altitude: int) -> OriginReceived | None:
        """A GPS_GLOBAL_ORIGIN arrived: the event when it is new or moved, else None."""
        origin = (latitude, longitude, altitude)
        if origin == self.origin:
            return None
        self.origin = origin
        return OriginReceived(*origin)
