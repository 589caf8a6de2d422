"""Autopilot personalities, one module per flight stack, found by ``HEARTBEAT.autopilot``.

A vehicle's HEARTBEAT says which flight stack it runs (MAV_AUTOPILOT); :func:`for_heartbeat`
returns that stack's :class:`Autopilot`: its flight-mode numbers, the DO_SET_MODE and
COMPONENT_ARM_DISARM params that ask for a mode or an arm, and what its COMMAND_ACKs mean.
PX4 (:mod:`gcs_bearing.mavlink.autopilots.px4`) is the one there is. Another flight stack is
one more module beside it whose object satisfies :class:`Autopilot`, added to
:data:`AUTOPILOTS`.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Final

from gcs_bearing.mavlink.autopilots.base import AckOutcome, Autopilot
from gcs_bearing.mavlink.autopilots.px4 import PX4

__all__ = ["AUTOPILOTS", "DEFAULT", "AckOutcome", "Autopilot", "for_heartbeat"]

#: Every personality there is, by the ``HEARTBEAT.autopilot`` (MAV_AUTOPILOT) it answers to.
AUTOPILOTS: Final[Mapping[int, Autopilot]] = MappingProxyType({PX4.mav_autopilot: PX4})

#: The personality of a vehicle not heard from yet, or of one whose HEARTBEAT names a flight
#: stack there is no module for.
DEFAULT: Final[Autopilot] = PX4


def for_heartbeat(autopilot: int, default: Autopilot = DEFAULT) -> Autopilot:
    """The personality of a vehicle whose HEARTBEAT says ``autopilot`` (``default`` when
    there is none for it)."""
    return AUTOPILOTS.get(autopilot, default)
