"""Parameters a link sets on its vehicle, read back before they count (sans-IO).

PARAM_SET carries the value in a float; PX4 sends INT32 parameters **byte-wise** (the
int's four bytes in the float's place, MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE) and
answers every PARAM_SET with a PARAM_VALUE holding the value it now has. A
:class:`ParamWriter` sends each wanted value, re-sends it every ``timeout`` until a
PARAM_VALUE of that name echoes it, and reports :class:`ParamConfirmed`, or
:class:`ParamRefused` when the vehicle answered another value or never answered
(``attempts`` sends: an unknown parameter draws no answer from PX4). A
:class:`ParamReader` asks for parameters' values (PARAM_REQUEST_READ) until each is heard
and reports :class:`ParamRead`; one never answered is not reported (its reader keeps its
default).
"""

from __future__ import annotations

import abc
import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.mavlink.events import Event, ParamConfirmed, ParamRead, ParamRefused

__all__ = [
    "ParamReader",
    "ParamWriter",
    "decode_value",
    "encode_value",
]

INT32 = mavlink2.MAV_PARAM_TYPE_INT32
REAL32 = mavlink2.MAV_PARAM_TYPE_REAL32


def encode_value(value: float, param_type: int) -> float:
    """The float PARAM_SET carries for ``value``: an INT32's bytes as they are."""
    if param_type == INT32:
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
    return float(value)


def decode_value(carried: float, param_type: int) -> float:
    """The value a PARAM_VALUE's float carries (byte-wise for INT32)."""
    if param_type == INT32:
        return float(struct.unpack("<i", struct.pack("<f", carried))[0])
    return float(carried)


def param_name(raw: Any) -> str:
    """A ``param_id``'s text: at most 16 characters, NUL padded."""
    text = raw if isinstance(raw, str) else bytes(raw).decode("ascii", "replace")
    return str(text).split("\x00", 1)[0]


@dataclass(slots=True)
class _Pending:
    attempts: int = 0
    deadline: float = math.inf
    done: bool = False


class _Retried(abc.ABC):
    """Named parameter requests to one vehicle, each re-sent every ``timeout`` s until it is
    answered or ``attempts`` were sent; subclasses say what a request is and what an answer
    means."""

    def __init__(self, names: Sequence[str], *, timeout: float, attempts: int) -> None:
        self.timeout, self.attempts = timeout, attempts
        self._pending = {name: _Pending() for name in names}

    def start(self, now: float) -> list[Any]:
        """Every request (again: after a reconnection or a reboot)."""
        out = []
        for name, p in self._pending.items():
            p.attempts, p.done = 0, False
            out.append(self._send(name, p, now))
        return out

    def next_deadline(self) -> float:
        return min((p.deadline for p in self._pending.values() if not p.done), default=math.inf)

    def _expired(self, now: float) -> tuple[list[Any], list[str]]:
        """Re-sends due at ``now``, and the names that ran out of attempts (given up)."""
        resend: list[Any] = []
        given_up: list[str] = []
        for name, p in self._pending.items():
            if p.done or now < p.deadline:
                continue
            if p.attempts < self.attempts:
                resend.append(self._send(name, p, now))
            else:
                p.done = True
                given_up.append(name)
        return resend, given_up

    def _answered(self, msg: Any) -> str | None:
        """The name a PARAM_VALUE answers, if it answers a request still open."""
        name = param_name(msg.param_id)
        p = self._pending.get(name)
        if p is None or p.done or p.attempts == 0:
            return None
        p.done = True
        return name

    def _send(self, name: str, p: _Pending, now: float) -> Any:
        p.attempts += 1
        p.deadline = now + self.timeout
        return self._message(name)

    @abc.abstractmethod
    def _message(self, name: str) -> Any:
        """The request for ``name`` (a pymavlink message)."""


class ParamWriter(_Retried):
    """The parameters one vehicle must hold, and how far each one is."""

    def __init__(
        self,
        agent_id: int,
        sysid: int,
        compid: int,
        wanted: Sequence[tuple[str, float, int]],
        *,
        timeout: float,
        attempts: int,
    ) -> None:
        super().__init__([name for name, _, _ in wanted], timeout=timeout, attempts=attempts)
        self.agent_id, self.sysid, self.compid = agent_id, sysid, compid
        self._wanted = {name: (float(v), t) for name, v, t in wanted}

    @property
    def settled(self) -> bool:
        """Every wanted value confirmed (or refused)."""
        return all(p.done for p in self._pending.values())

    def due(self, now: float) -> tuple[list[Any], list[Event]]:
        """Re-sends due at ``now``, and the parameters that ran out of attempts."""
        resend, given_up = self._expired(now)
        return resend, [self._refused(name, None) for name in given_up]

    def value(self, msg: Any) -> Event | None:
        """A PARAM_VALUE from the vehicle: the outcome of a wanted value, if it is one."""
        name = self._answered(msg)
        if name is None:
            return None
        wanted, param_type = self._wanted[name]
        got = decode_value(msg.param_value, param_type)
        if got == wanted:
            return ParamConfirmed(name, got)
        return self._refused(name, got)

    def _refused(self, name: str, got: float | None) -> ParamRefused:
        wanted = self._wanted[name][0]
        said = "no PARAM_VALUE" if got is None else f"it reports {got:g}"
        message = (
            f"vehicle {self.agent_id} (sysid {self.sysid}): {name} was set to {wanted:g} but "
            f"{said} after {self._pending[name].attempts} attempt(s)"
        )
        return ParamRefused(name, wanted, got, message)

    def _message(self, name: str) -> Any:
        value, param_type = self._wanted[name]
        return mavlink2.MAVLink_param_set_message(
            self.sysid,
            self.compid,
            name.encode("ascii"),
            encode_value(value, param_type),
            param_type,
        )


class ParamReader(_Retried):
    """The REAL32 parameters one link reads from its vehicle, and how far each one is."""

    def __init__(
        self,
        sysid: int,
        compid: int,
        names: Sequence[str],
        *,
        timeout: float,
        attempts: int,
    ) -> None:
        super().__init__(names, timeout=timeout, attempts=attempts)
        self.sysid, self.compid = sysid, compid

    def due(self, now: float) -> list[Any]:
        """Re-sends due at ``now`` (a name unanswered after every attempt is given up)."""
        return self._expired(now)[0]

    def value(self, msg: Any) -> ParamRead | None:
        """A PARAM_VALUE from the vehicle: the value of a name asked for, if it is one."""
        name = self._answered(msg)
        if name is None:
            return None
        return ParamRead(name, decode_value(msg.param_value, msg.param_type))

    def _message(self, name: str) -> Any:
        return mavlink2.MAVLink_param_request_read_message(
            self.sysid, self.compid, name.encode("ascii"), -1
        )
