"""Every vehicle's latest telemetry in contiguous arrays, written as it arrives.

A tick reads the whole fleet's state (``coordinator.FleetViews``). Gathered link by
link, that is a dozen Python objects per vehicle (the link, its LocalPosition and
tuples, its status, its sequence-loss counter), and on this VM whatever a tick
touches is cold after the idle gap between ticks: ``benchmarks/tick.py 300`` cost
1.1 µs per vehicle for the gathering back to back and 3.1-3.6 µs with a 17 ms sleep
between ticks. So each :class:`~gcs_bearing.mavlink.link.VehicleLink` attached to a table
(:meth:`VehicleLink.attach`) also writes what it learns into its row here, on the
receive path, where the link is warm anyway; the tick copies a few arrays.

Rows are the fleet's order (``agents``). ``state`` is ``(N, 8)``: x, y, z (m, NED),
vx, vy, vz (m/s, NED) and the time it arrived (s, the link's clock), NaN until a
position arrives, then the link's received-frame fraction (NaN: not yet known), also
``quality``; a position and the fraction after it are one write (:meth:`row_writer`).
``round_trip`` is the link's timesync median (s, NaN: none yet).
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Callable, Sequence

import numpy as np

__all__ = ["TelemetryTable"]

_ROW = struct.Struct("<8d")


class TelemetryTable:
    """The latest of each vehicle's position, velocity, link state and status, one row each."""

    __slots__ = (
        "_buffer",
        "agents",
        "armed",
        "connected",
        "disarmed",
        "index",
        "landed",
        "mode",
        "offboard",
        "quality",
        "round_trip",
        "state",
    )

    def __init__(self, agents: Sequence[int]) -> None:
        self.agents = tuple(int(a) for a in agents)
        self.index = {a: k for k, a in enumerate(self.agents)}  # agent -> row; never changes
        n = len(self.agents)
        # A bytearray under the array: a row is written with one struct.pack_into (row_writer).
        self._buffer = bytearray(_ROW.size * n)
        self.state: np.ndarray = np.frombuffer(self._buffer, dtype="<f8").reshape(n, 8)
        self.state[:] = np.nan
        self.quality = self.state[:, 7]  # a view: the fraction is written with the position
        self.connected = np.zeros(n, dtype=bool)
        self.round_trip = np.full(n, np.nan)
        self.mode: list[str | None] = [None] * n
        self.armed: list[bool | None] = [None] * n
        self.landed: list[bool | None] = [None] * n
        # The same status as the tick's checks read it: mode == "OFFBOARD", armed is False.
        self.offboard = np.zeros(n, dtype=bool)
        self.disarmed = np.zeros(n, dtype=bool)

    def __len__(self) -> int:
        return len(self.agents)

    def row_writer(self, row: int) -> Callable[..., None]:
        """``write(x, y, z, vx, vy, vz, received_at, quality)`` for row ``row``: one C call
        (struct.pack_into bound to the row), as the receive path runs it 50 times a second."""
        if not 0 <= row < len(self.agents):
            raise IndexError(f"row {row} is outside a table of {len(self.agents)}")
        return functools.partial(_ROW.pack_into, self._buffer, row * _ROW.size)
