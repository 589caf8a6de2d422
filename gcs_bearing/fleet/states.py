"""The flight sequence's phases and every transition between them, in one table.

Everything that moves the fleet from one phase to the next is a :class:`Trigger`; the
only way the sequence (:mod:`gcs_bearing.fleet.sequence`) changes phase is
:func:`next_phase`, which looks the pair up in :data:`TRANSITIONS` and refuses any
other. ``python -m gcs_bearing.fleet.states`` prints the table as a Mermaid state
diagram (the one in docs/architecture.md, which a test keeps equal to it).
"""

from __future__ import annotations

import enum
from typing import Final

__all__ = [
    "DIAGRAM_BEGIN",
    "DIAGRAM_END",
    "TRANSITIONS",
    "Phase",
    "TransitionError",
    "Trigger",
    "mermaid",
    "next_phase",
]


class Phase(enum.Enum):
    """Where the fleet is in its flight."""

    DISCOVERY = "discovery"  # waiting for every vehicle to answer; nothing is commanded
    PREPARE = "prepare"  # arming, streaming setpoints at the start points, OFFBOARD, climbing
    FORMING = "forming"  # leaders at their targets, followers fly their controllers' commands
    PAUSED = "paused"  # something is not fit to fly: every follower holds where it was
    ENDING = "ending"  # every vehicle is switched to Hold
    DONE = "done"  # the run is over (its exit code is set)


class Trigger(enum.Enum):
    """What can move the fleet to another phase."""

    ANSWERED = "every vehicle answered"
    READY = "every vehicle in OFFBOARD at its start point"
    PROBLEM = "a vehicle or a controller is not fit to fly"
    CLEARED = "every problem cleared within the grace period"
    COMPLETED = "--until reached, or the formation settled"
    FAILED = "a vehicle was lost or failed"
    INTERRUPTED = "SIGINT or SIGTERM"
    HELD = "every vehicle reports Hold, or the hold timeout"


#: (phase, trigger) -> the next phase. Nothing else changes the phase.
TRANSITIONS: Final[dict[tuple[Phase, Trigger], Phase]] = {
    (Phase.DISCOVERY, Trigger.ANSWERED): Phase.PREPARE,
    (Phase.DISCOVERY, Trigger.FAILED): Phase.DONE,
    (Phase.DISCOVERY, Trigger.INTERRUPTED): Phase.DONE,
    (Phase.PREPARE, Trigger.READY): Phase.FORMING,
    (Phase.PREPARE, Trigger.FAILED): Phase.ENDING,
    (Phase.PREPARE, Trigger.INTERRUPTED): Phase.ENDING,
    (Phase.FORMING, Trigger.PROBLEM): Phase.PAUSED,
    (Phase.FORMING, Trigger.COMPLETED): Phase.ENDING,
    (Phase.FORMING, Trigger.INTERRUPTED): Phase.ENDING,
    (Phase.PAUSED, Trigger.CLEARED): Phase.FORMING,
    (Phase.PAUSED, Trigger.COMPLETED): Phase.ENDING,
    (Phase.PAUSED, Trigger.FAILED): Phase.ENDING,
    (Phase.PAUSED, Trigger.INTERRUPTED): Phase.ENDING,
    (Phase.ENDING, Trigger.HELD): Phase.DONE,
}


class TransitionError(RuntimeError):
    """A trigger that the table does not allow in the current phase (a bug, never input)."""


def next_phase(phase: Phase, trigger: Trigger) -> Phase:
    """The phase ``trigger`` leads to from ``phase``; :class:`TransitionError` if none."""
    try:
        return TRANSITIONS[(phase, trigger)]
    except KeyError:
        raise TransitionError(f"no transition from {phase.value} on {trigger.name}") from None


DIAGRAM_BEGIN = "<!-- flight-states:begin (generated: python -m gcs_bearing.fleet.states) -->"
DIAGRAM_END = "<!-- flight-states:end -->"


def mermaid() -> str:
    """:data:`TRANSITIONS` as a Mermaid state diagram, between the docs markers."""
    lines = [DIAGRAM_BEGIN, "```mermaid", "stateDiagram-v2", f"    [*] --> {Phase.DISCOVERY.value}"]
    for (source, trigger), target in TRANSITIONS.items():
        lines.append(f"    {source.value} --> {target.value}: {trigger.value}")
    lines += [f"    {Phase.DONE.value} --> [*]", "```", DIAGRAM_END]
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover
    print(mermaid())
