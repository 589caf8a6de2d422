"""The interface every autopilot personality offers the link and vehicle-sim.

MAVLink leaves a vehicle's flight modes to its autopilot: HEARTBEAT carries them in
``custom_mode``, MAV_CMD_DO_SET_MODE takes them in its params, and each flight stack numbers
them its own way and answers commands with its own habits. :class:`Autopilot` is the part of
that a ground station needs; one module per flight stack implements it.
"""

from __future__ import annotations

import enum
from typing import Protocol

__all__ = ["AckOutcome", "Autopilot"]


class AckOutcome(enum.Enum):
    """What one COMMAND_ACK means for the command it answers."""

    ACCEPTED = "accepted"  # done: stop resending
    IN_PROGRESS = "in_progress"  # running: stop resending, wait for the final ACK
    REFUSED = "refused"  # any other result: the command failed


class Autopilot(Protocol):
    """One flight stack's modes and command rules, as a GCS sees them on the wire.

    Mode names are the coordinator's (``"OFFBOARD"``, ``"HOLD"``, ...): a personality maps
    them to and from its own ``custom_mode`` numbers.
    """

    @property
    def mav_autopilot(self) -> int:
        """``HEARTBEAT.autopilot`` of this flight stack (MAV_AUTOPILOT)."""
        ...

    @property
    def name(self) -> str:
        """The flight stack's name, for messages."""
        ...

    def decode_mode(self, custom_mode: int) -> str:
        """The mode name of a HEARTBEAT ``custom_mode`` (``"UNKNOWN(<n>)"`` if it has none)."""
        ...

    def encode_mode(self, mode: str) -> int:
        """The ``custom_mode`` a vehicle in ``mode`` reports; KeyError for an unknown name."""
        ...

    def mode_command(self, mode: str, armed: bool) -> tuple[float, float, float]:
        """MAV_CMD_DO_SET_MODE's params 1..3 that ask for ``mode``, sent by a GCS that
        believes the vehicle is ``armed``; KeyError for an unknown name."""
        ...

    def arm_command(self, arm: bool, force: bool = False) -> tuple[float, float]:
        """MAV_CMD_COMPONENT_ARM_DISARM's params 1..2: arm or disarm, ``force`` to skip
        the checks (a disarm in the air)."""
        ...

    @property
    def acked_twice(self) -> frozenset[int]:
        """Commands this autopilot acknowledges twice (an immediate ACK, then the final one)."""
        ...

    def ack_outcome(self, command: int, result: int) -> AckOutcome:
        """What a COMMAND_ACK of ``command`` with MAV_RESULT ``result`` means."""
        ...
