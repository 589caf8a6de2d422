"""COMMAND_LONG to one vehicle: sends, retries, acknowledgements, timeouts (sans-IO).

A :class:`CommandTracker` holds at most one pending instance of each command id. It builds
the COMMAND_LONG messages (the link packs and queues them), re-sends a command every
``timeout`` seconds with its ``confirmation`` field counting the attempts, and turns the
vehicle's COMMAND_ACK, as the autopilot personality reads it
(:class:`~gcs_bearing.mavlink.autopilots.AckOutcome`), into a
:class:`~gcs_bearing.mavlink.events.CommandAccepted` or
:class:`~gcs_bearing.mavlink.events.CommandFailed`. An IN_PROGRESS answer stops the
re-sends and gives the vehicle the whole retry budget once more to finish.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.mavlink.autopilots import AckOutcome
from gcs_bearing.mavlink.events import RESULT_TIMEOUT, CommandAccepted, CommandFailed, Event

__all__ = ["CommandTracker", "NonFiniteSetpoint", "command_name", "result_name"]


class NonFiniteSetpoint(ValueError):
    """A setpoint or command parameter with a NaN or infinite value; nothing was sent."""


def command_name(command: int) -> str:
    """``MAV_CMD_…`` name of a command id (``MAV_CMD_<n>`` when unknown)."""
    entry = mavlink2.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD_{command}"


def result_name(result: int) -> str:
    """``MAV_RESULT`` name without its prefix (``TIMEOUT`` for :data:`RESULT_TIMEOUT`)."""
    if result == RESULT_TIMEOUT:
        return "TIMEOUT"
    entry = mavlink2.enums["MAV_RESULT"].get(result)
    if entry is None:
        return f"RESULT_{result}"
    return str(entry.name).removeprefix("MAV_RESULT_")


@dataclass(slots=True)
class _Pending:
    command: int
    params: tuple[float, ...]
    attempts: int  # sends so far
    deadline: float  # resend (or fail) at this time
    quiet: bool = False  # its failure is not reported (asked again by whoever sent it)
    in_progress: bool = False


class CommandTracker:
    """The commands sent to one vehicle that still wait for their COMMAND_ACK."""

    __slots__ = (
        "_pending",
        "_settling",
        "agent_id",
        "attempts",
        "sysid",
        "target_compid",
        "timeout",
    )

    def __init__(
        self, agent_id: int, sysid: int, target_compid: int, timeout: float, attempts: int
    ) -> None:
        self.agent_id = agent_id
        self.sysid = sysid
        self.target_compid = target_compid
        self.timeout = timeout
        self.attempts = attempts
        self._pending: dict[int, _Pending] = {}
        # Commands accepted by a first ACK whose second, final ACK may still refuse them:
        # command -> until when a refusal still counts.
        self._settling: dict[int, float] = {}

    def start(
        self, command: int, params: Sequence[float], now: float, *, quiet: bool = False
    ) -> Any:
        """The first COMMAND_LONG of ``command`` (up to 7 params); a pending one is replaced.
        ``quiet``: a refusal or a timeout of this one is not reported (a request its sender
        repeats on its own schedule, such as one a vehicle refuses until it is ready).

        Raises ValueError for more than 7 params, :class:`NonFiniteSetpoint` for an infinite
        one (NaN is MAVLink's "default/unchanged" and goes out as it is).
        """
        if len(params) > 7:
            raise ValueError(
                f"vehicle {self.agent_id}: {command_name(command)} takes at most 7 params, "
                f"got {len(params)}"
            )
        values = tuple(float(p) for p in params) + (0.0,) * (7 - len(params))
        for k, p in enumerate(values):
            if math.isinf(p):
                raise NonFiniteSetpoint(
                    f"vehicle {self.agent_id}: {command_name(command)} param{k + 1} is {p}"
                )
        pending = _Pending(command, values, attempts=0, deadline=now, quiet=quiet)
        self._pending[command] = pending
        return self._message(pending, now)

    def pending(self, command: int) -> bool:
        """Is ``command`` still waiting for its COMMAND_ACK?"""
        return command in self._pending

    def cancel(self, command: int) -> None:
        """Stop re-sending ``command``: what it asked for came by other means."""
        self._pending.pop(command, None)

    def expects(self, command: int) -> bool:
        """Is an ACK of ``command`` still meaningful (pending, or its second ACK due)?"""
        return command in self._pending or command in self._settling

    def next_deadline(self) -> float:
        """When :meth:`due` next has work (``inf``: nothing pending)."""
        return min((p.deadline for p in self._pending.values()), default=math.inf)

    def due(self, now: float) -> tuple[list[Any], list[Event]]:
        """The re-sends due at ``now`` and the commands that ran out of attempts."""
        resend: list[Any] = []
        failed: list[Event] = []
        for pending in list(self._pending.values()):
            if now < pending.deadline:
                continue
            if not pending.in_progress and pending.attempts < self.attempts:
                resend.append(self._message(pending, now))
                continue
            del self._pending[pending.command]
            if pending.quiet:
                continue
            failed.append(
                self.failure(
                    pending.command,
                    RESULT_TIMEOUT,
                    f"no COMMAND_ACK after {pending.attempts} attempt(s)",
                )
            )
        return resend, failed

    def acknowledge(
        self, command: int, outcome: AckOutcome, result: int, now: float, *, twice: bool = False
    ) -> Event | None:
        """A COMMAND_ACK for ``command`` addressed to us; None when it changes nothing.

        ``twice``: the autopilot acknowledges this command twice (PX4 main's DO_SET_MODE:
        ACCEPTED at once, then the commander's answer). The first ACCEPTED reports the
        command accepted; a refusal in the second, within the command's retry budget, is
        reported as a :class:`CommandFailed` all the same.
        """
        pending = self._pending.get(command)
        if pending is None:
            until = self._settling.pop(command, None)
            if until is not None and now <= until and outcome is AckOutcome.REFUSED:
                return self.failure(command, result, "refused in its second acknowledgement")
            return None  # a duplicate ACK of a retried command, or not ours
        if outcome is AckOutcome.IN_PROGRESS:
            pending.in_progress = True
            pending.deadline = now + self.timeout * self.attempts
            return None
        del self._pending[command]
        if outcome is AckOutcome.ACCEPTED:
            if twice:
                self._settling[command] = now + self.timeout * self.attempts
            return CommandAccepted(command, command_name(command))
        return None if pending.quiet else self.failure(command, result)

    def failure(self, command: int, result: int, detail: str = "") -> CommandFailed:
        """The :class:`CommandFailed` naming this vehicle, the command and the result."""
        cname = command_name(command)
        rname = result_name(result)
        verb = "timed out" if result == RESULT_TIMEOUT else "refused"
        message = f"vehicle {self.agent_id} (sysid {self.sysid}): {cname} {verb}: {rname}"
        if detail:
            message += f" ({detail})"
        return CommandFailed(command, cname, result, rname, message)

    def _message(self, pending: _Pending, now: float) -> Any:
        p = pending.params
        msg = mavlink2.MAVLink_command_long_message(
            self.sysid,
            self.target_compid,
            pending.command,
            pending.attempts & 0xFF,
            p[0],
            p[1],
            p[2],
            p[3],
            p[4],
            p[5],
            p[6],
        )
        pending.attempts += 1
        pending.deadline = now + self.timeout
        return msg
