"""What the links know of every vehicle at one tick, in mission coordinates.

A :class:`VehicleView` is one vehicle's state; :class:`FleetViews` is the whole fleet's
as arrays with one row per agent (what a tick reads), and also a mapping
``agent -> VehicleView`` for everything that handles one vehicle at a time.
Positions and velocities are ENU (z up): the links' NED is converted before it gets here.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["FleetViews", "VehicleView"]


@dataclass(frozen=True, slots=True)
class VehicleView:
    """What one vehicle's link knows at ``now``, in mission coordinates.

    ``position`` is ``(3,)`` ENU metres (the link's NED converted in frames.py);
    ``received_at`` is the coordinator-clock time that position arrived.
    ``mode`` is PX4's mode name (``"OFFBOARD"``, ``"HOLD"``, ...) or None before
    the first heartbeat; ``landed`` is True on the ground (EXTENDED_SYS_STATE).
    """

    connected: bool = False
    position: np.ndarray | None = None
    received_at: float | None = None
    mode: str | None = None
    armed: bool | None = None
    landed: bool | None = None
    velocity: np.ndarray | None = None  # (3,) ENU m/s, with the position
    link_quality: float | None = (
        None  # fraction of the position stream arriving (safety.TelemetryQuality)
    )
    round_trip: float | None = (
        None  # the link's TIMESYNC round trip, s (link.VehicleLink.round_trip)
    )


class FleetViews(Mapping[int, VehicleView]):
    """Every vehicle's view at one tick, as arrays with one row per agent of ``agents``.

    The forming phase reads the arrays; everything else may use it as the mapping
    ``agent -> VehicleView`` it also is (a view is built when first asked for).
    An unknown value is NaN (``position``, ``velocity``, ``received_at``,
    ``link_quality``, ``round_trip``) or None (``mode``, ``armed``, ``landed``).
    """

    __slots__ = (
        "_built",
        "_disarmed",
        "_index",
        "_offboard",
        "agents",
        "armed",
        "connected",
        "landed",
        "link_quality",
        "mode",
        "position",
        "received_at",
        "round_trip",
        "velocity",
    )

    def __init__(
        self,
        agents: Sequence[int],
        *,
        connected: np.ndarray,
        position: np.ndarray,
        velocity: np.ndarray,
        received_at: np.ndarray,
        mode: Sequence[str | None],
        armed: Sequence[bool | None],
        landed: Sequence[bool | None],
        link_quality: np.ndarray,
        round_trip: np.ndarray,
        index: Mapping[int, int] | None = None,
        offboard: np.ndarray | None = None,
        disarmed: np.ndarray | None = None,
    ) -> None:
        """``index``: ``{agent: row}`` of ``agents`` when the caller keeps one (it is only
        read); ``offboard``/``disarmed``: :attr:`offboard` and :attr:`disarmed` when the caller
        has them."""
        self.agents = tuple(agents)
        self.connected = connected  # (N,) bool
        self.position = position  # (N, 3) ENU m
        self.velocity = velocity  # (N, 3) ENU m/s
        self.received_at = received_at  # (N,) coordinator clock
        self.mode = list(mode)
        self.armed = list(armed)
        self.landed = list(landed)
        self.link_quality = link_quality  # (N,)
        self.round_trip = round_trip  # (N,) s
        self._index = {a: k for k, a in enumerate(self.agents)} if index is None else index
        self._built: dict[int, VehicleView] = {}
        self._offboard = offboard
        self._disarmed = disarmed

    @property
    def offboard(self) -> np.ndarray:
        """``(N,)`` bool: the mode is OFFBOARD."""
        if self._offboard is None:
            self._offboard = np.array([m == "OFFBOARD" for m in self.mode], dtype=bool)
        return self._offboard

    @property
    def disarmed(self) -> np.ndarray:
        """``(N,)`` bool: known to be disarmed (an unknown state is not)."""
        if self._disarmed is None:
            self._disarmed = np.array([a is False for a in self.armed], dtype=bool)
        return self._disarmed

    @classmethod
    def of(cls, views: Mapping[int, VehicleView], agents: Sequence[int]) -> FleetViews:
        """``views`` as arrays in ``agents`` order (itself when it already is; a missing agent
        is ``VehicleView()``)."""
        if isinstance(views, FleetViews) and views.agents == tuple(agents):
            return views
        rows = [views.get(a) or VehicleView() for a in agents]
        nan3 = (math.nan,) * 3

        def vec(x: np.ndarray | None) -> Any:
            return nan3 if x is None else x

        def num(x: float | None) -> float:
            return math.nan if x is None else x

        n = len(rows)
        return cls(
            agents,
            connected=np.array([w.connected for w in rows], dtype=bool),
            position=np.array([vec(w.position) for w in rows], dtype=float).reshape(n, 3),
            velocity=np.array([vec(w.velocity) for w in rows], dtype=float).reshape(n, 3),
            received_at=np.array([num(w.received_at) for w in rows], dtype=float),
            mode=[w.mode for w in rows],
            armed=[w.armed for w in rows],
            landed=[w.landed for w in rows],
            link_quality=np.array([num(w.link_quality) for w in rows], dtype=float),
            round_trip=np.array([num(w.round_trip) for w in rows], dtype=float),
        )

    @classmethod
    def unknown(cls, agents: Sequence[int]) -> FleetViews:
        """Nothing known of any of ``agents`` yet (every row as ``VehicleView()``)."""
        n = len(agents)
        return cls(
            agents,
            connected=np.zeros(n, dtype=bool),
            position=np.full((n, 3), np.nan),
            velocity=np.full((n, 3), np.nan),
            received_at=np.full(n, np.nan),
            mode=[None] * n,
            armed=[None] * n,
            landed=[None] * n,
            link_quality=np.full(n, np.nan),
            round_trip=np.full(n, np.nan),
        )

    def __getitem__(self, agent: int) -> VehicleView:
        view = self._built.get(agent)
        if view is None:
            k = self._index[agent]
            pos, vel = self.position[k], self.velocity[k]
            has_pos = bool(np.isfinite(pos).all()) and math.isfinite(self.received_at[k])
            q, rt = float(self.link_quality[k]), float(self.round_trip[k])
            view = VehicleView(
                connected=bool(self.connected[k]),
                position=pos if has_pos else None,
                received_at=float(self.received_at[k]) if has_pos else None,
                mode=self.mode[k],
                armed=self.armed[k],
                landed=self.landed[k],
                velocity=vel if has_pos and np.isfinite(vel).all() else None,
                link_quality=None if math.isnan(q) else q,
                round_trip=None if math.isnan(rt) else rt,
            )
            self._built[agent] = view
        return view

    def __iter__(self) -> Iterator[int]:
        return iter(self.agents)

    def __len__(self) -> int:
        return len(self.agents)

    def __contains__(self, agent: object) -> bool:
        return agent in self._index
