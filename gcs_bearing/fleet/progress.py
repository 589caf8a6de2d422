"""What the flight sequence keeps of each vehicle, and its timings.

:class:`VehicleProgress` is one vehicle's way through the sequence (requests sent, what
it confirmed, where it holds); :class:`SequenceConfig` the sequence's time limits. Both
belong to :class:`~gcs_bearing.fleet.sequence.Coordinator`; the phase procedures in
:mod:`~gcs_bearing.fleet.preflight` and :mod:`~gcs_bearing.fleet.ending` read and update
them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs_bearing.fleet.views import VehicleView

__all__ = ["SequenceConfig", "VehicleProgress", "fresh"]


@dataclass(frozen=True, slots=True)
class SequenceConfig:
    """Timings of the flight sequence (coordinator-clock seconds)."""

    discovery_timeout: float = 10.0  # every vehicle must be heard (position + status) within this
    stream_before_offboard: float = 1.0  # setpoints stream this long before OFFBOARD is asked
    offboard_retry: float = 1.0  # re-request OFFBOARD this often until the vehicle reports it
    arm_retry: float = 2.0
    prepare_timeout: float = 60.0  # every vehicle armed, in OFFBOARD and at its start point
    climb_tolerance: float = 0.3  # m from the start point counts as arrived
    hold_timeout: float = 3.0  # ending: wait this long for every vehicle to report Hold
    land_timeout: float = 10.0  # ending: then this long for the others to report Land
    max_attempts: int = 5  # arm / OFFBOARD requests before the vehicle counts as failed


@dataclass(slots=True)
class VehicleProgress:
    """One vehicle's way through the sequence (times on the coordinator's clock, s)."""

    agent: int
    index: int  # its row in the mission's agent order
    role: str
    start: np.ndarray  # (3,) ENU: where it climbs to (p0)
    target: np.ndarray  # (3,) ENU: p*
    stream_since: float | None = None
    arm_sent_at: float | None = None
    arm_attempts: int = 0
    arm_first_at: float | None = None  # the first arming request (health_timeout runs from it)
    refusal: str = ""  # the vehicle's latest word on why it refuses (a STATUSTEXT)
    offboard_sent_at: float | None = None
    offboard_attempts: int = 0
    offboard_seen: bool = False
    ready: bool = False
    ground_point: np.ndarray | None = None  # where it stands until the whole fleet is armed
    hold_point: np.ndarray | None = None
    hold_sent_at: float | None = None
    land_sent: bool = False


def fresh(view: VehicleView, now: float, link_timeout: float) -> bool:
    """Connected, with a position no older than ``link_timeout`` (s)."""
    return (
        view.connected
        and view.position is not None
        and view.received_at is not None
        and now - view.received_at <= link_timeout
    )
