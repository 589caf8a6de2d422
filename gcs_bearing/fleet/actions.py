"""What the flight sequence asks the links to do: the values it returns each tick."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Action",
    "Arm",
    "Finished",
    "RequestHold",
    "RequestLand",
    "RequestOffboard",
    "SendPosition",
    "SendVelocities",
    "SendVelocity",
    "each_action",
]


@dataclass(frozen=True, slots=True)
class SendPosition:
    """Stream a position setpoint ``(3,)`` ENU to ``agent``."""

    agent: int
    position: np.ndarray


@dataclass(frozen=True, slots=True)
class SendVelocity:
    """Stream a velocity setpoint ``(3,)`` ENU m/s to ``agent`` (finite, saturated)."""

    agent: int
    velocity: np.ndarray


@dataclass(frozen=True, slots=True)
class SendVelocities:
    """The tick's velocity setpoints, ``velocity[k]`` ``(k, 3)`` ENU m/s to ``agents[k]``, at once.

    The same as one :class:`SendVelocity` per agent (:meth:`each`), without building them:
    the daemon packs the rows as they are (``Daemon._execute``)."""

    agents: tuple[int, ...]
    velocity: np.ndarray

    def each(self) -> list[SendVelocity]:
        return [SendVelocity(a, row) for a, row in zip(self.agents, self.velocity, strict=True)]


@dataclass(frozen=True, slots=True)
class Arm:
    agent: int


@dataclass(frozen=True, slots=True)
class RequestOffboard:
    agent: int


@dataclass(frozen=True, slots=True)
class RequestHold:
    agent: int


@dataclass(frozen=True, slots=True)
class RequestLand:
    """Land where it is: a vehicle that would not take Hold at the end of a run."""

    agent: int


@dataclass(frozen=True, slots=True)
class Finished:
    """The run is over: exit ``code`` (0 done, 3 lost/failed, 130 interrupted) and why."""

    code: int
    reason: str


Action = (
    SendPosition
    | SendVelocity
    | SendVelocities
    | Arm
    | RequestOffboard
    | RequestHold
    | RequestLand
    | Finished
)


def each_action(actions: Iterable[Action]) -> list[Action]:
    """``actions`` with every :class:`SendVelocities` as its :class:`SendVelocity` per agent,
    for a driver that handles one vehicle at a time."""
    out: list[Action] = []
    for a in actions:
        if type(a) is SendVelocities:
            out.extend(a.each())
        else:
            out.append(a)
    return out
