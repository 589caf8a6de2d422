"""Every vehicle's latest telemetry in contiguous arrays, kept from the links' events.

The daemon writes a row each time a link reports (a position, a status change, a silence,
a round trip) and each tick reads the whole fleet from here as a few array copies
(:class:`~gcs_bearing.fleet.views.FleetViews`), touching no link.

Rows are the fleet's order (``agents``). ``state`` is ``(N, 7)``: x, y, z (m, NED),
vx, vy, vz (m/s, NED) and the time the position arrived (s, the link's clock), NaN until
a position arrives. ``quality`` is the link's received-frame fraction after the latest
position (NaN: not yet known); ``round_trip`` the link's TIMESYNC median (s, NaN: none yet).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from typing import cast

import numpy as np
from numpy.typing import NDArray

from gcs_bearing.mavlink.events import (
    Connected,
    Event,
    LinkLost,
    LinkRestored,
    LocalPosition,
    PositionReceived,
    RoundTripMeasured,
    StatusChanged,
    VehicleStatus,
)

__all__ = ["TelemetryTable"]

_ROW = struct.Struct("<8d")


class TelemetryTable:
    """The latest of each vehicle's position, velocity, link state and status, one row each."""

    def __init__(self, agents: Sequence[int]) -> None:
        self.agents = tuple(int(a) for a in agents)
        self.index = {a: k for k, a in enumerate(self.agents)}  # agent -> row; never changes
        n = len(self.agents)
        # A row is x, y, z, vx, vy, vz, the arrival time and the quality: one struct write per
        # position into the bytes under ``state`` (a position arrives 50 times a second).
        self._buffer = bytearray(_ROW.size * n)
        rows: NDArray[np.float64] = np.frombuffer(self._buffer, dtype="<f8").reshape(n, 8)
        rows[:] = np.nan
        self.state = rows[:, :7]
        self.quality = rows[:, 7]
        self.connected = np.zeros(n, dtype=bool)
        self.round_trip: NDArray[np.float64] = np.full(n, np.nan)
        self.mode: list[str | None] = [None] * n
        self.armed: list[bool | None] = [None] * n
        self.landed: list[bool | None] = [None] * n

    def __len__(self) -> int:
        return len(self.agents)

    def apply(self, row: int, event: Event) -> bool:
        """Write what ``event`` of row ``row``'s link says; False if it says nothing kept here."""
        kind = type(event)
        if kind is PositionReceived:  # the common case: 50 times a second per vehicle
            pos = cast(PositionReceived, event).position
            q = cast(PositionReceived, event).link_quality
            (x, y, z), (vx, vy, vz) = pos.position_ned, pos.velocity_ned
            _ROW.pack_into(
                self._buffer,
                row * _ROW.size,
                x,
                y,
                z,
                vx,
                vy,
                vz,
                pos.received_at,
                math.nan if q is None else q,
            )
        elif kind is StatusChanged:
            assert isinstance(event, StatusChanged)
            self.status(row, event.new)
        elif kind is RoundTripMeasured:
            assert isinstance(event, RoundTripMeasured)
            self.round_trip[row] = event.round_trip
        elif kind is Connected or kind is LinkRestored:
            self.connected[row] = True
        elif kind is LinkLost:
            self.connected[row] = False
        else:
            return False
        return True

    def position(self, row: int, pos: LocalPosition, quality: float | None) -> None:
        """A new LOCAL_POSITION_NED for ``row``, and the link's quality after it."""
        (x, y, z), (vx, vy, vz) = pos.position_ned, pos.velocity_ned
        q = math.nan if quality is None else quality
        _ROW.pack_into(self._buffer, row * _ROW.size, x, y, z, vx, vy, vz, pos.received_at, q)

    def status(self, row: int, status: VehicleStatus) -> None:
        """What the vehicle of ``row`` last said of its mode, arming and landed state."""
        self.mode[row] = status.mode
        self.armed[row] = status.armed
        self.landed[row] = None if status.landed_state is None else status.landed_state == 1
