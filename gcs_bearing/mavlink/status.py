"""What a vehicle says of itself: its flight stack, mode, arming, system and landed state.

:class:`StatusTracker` reads HEARTBEAT and EXTENDED_SYS_STATE through the vehicle's
autopilot personality (:mod:`gcs_bearing.mavlink.autopilots`, chosen by the HEARTBEAT's
``autopilot`` field; PX4 until one names another) and reports each change once.
"""

from __future__ import annotations

from typing import Final

from gcs_bearing.mavlink import autopilots
from gcs_bearing.mavlink.autopilots import Autopilot
from gcs_bearing.mavlink.events import StatusChanged, VehicleStatus

__all__ = ["MAV_MODE_FLAG_SAFETY_ARMED", "StatusTracker"]

MAV_MODE_FLAG_SAFETY_ARMED: Final = 128


class StatusTracker:
    """The latest status of one vehicle (sans-IO)."""

    __slots__ = ("autopilot", "landed_state", "status")

    def __init__(self) -> None:
        self.autopilot: Autopilot = autopilots.DEFAULT
        self.status: VehicleStatus | None = None
        self.landed_state: int | None = None  # MAV_LANDED_STATE, None until one is heard

    def heartbeat(
        self, autopilot: int, custom_mode: int, base_mode: int, system_status: int
    ) -> StatusChanged | None:
        """A HEARTBEAT of the vehicle: the change it makes, if any."""
        self.autopilot = autopilots.for_heartbeat(autopilot, self.autopilot)
        armed = bool(base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
        return self._update(custom_mode, armed, system_status, self.landed_state)

    def extended(self, landed_state: int) -> StatusChanged | None:
        """An EXTENDED_SYS_STATE: the landed state joins the status heard last."""
        self.landed_state = landed_state
        old = self.status
        if old is None:
            return None
        return self._update(old.custom_mode, old.armed, old.system_status, landed_state)

    def _update(
        self, custom_mode: int, armed: bool, system_status: int, landed_state: int | None
    ) -> StatusChanged | None:
        old = self.status
        if (
            old is not None
            and old.custom_mode == custom_mode
            and old.armed == armed
            and old.system_status == system_status
            and old.landed_state == landed_state
        ):
            return None
        mode = self.autopilot.decode_mode(custom_mode)
        new = VehicleStatus(custom_mode, mode, armed, system_status, landed_state)
        self.status = new
        return StatusChanged(old, new)
