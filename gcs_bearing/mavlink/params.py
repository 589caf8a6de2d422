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
class _Wanted:
    value: float
    param_type: int
    attempts: int = 0
    deadline: float = math.inf
    done: bool = False


class ParamWriter:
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
        self.agent_id, self.sysid, self.compid = agent_id, sysid, compid
        self.timeout, self.attempts = timeout, attempts
        self._wanted = {name: _Wanted(float(v), t) for name, v, t in wanted}

    @property
    def settled(self) -> bool:
        """Every wanted value confirmed (or refused)."""
        return all(w.done for w in self._wanted.values())

    def start(self, now: float) -> list[Any]:
        """PARAM_SET of every wanted value (again: after a reconnection or a reboot)."""
        out = []
        for name, w in self._wanted.items():
            w.attempts, w.done = 0, False
            out.append(self._message(name, w, now))
        return out

    def next_deadline(self) -> float:
        return min((w.deadline for w in self._wanted.values() if not w.done), default=math.inf)

    def due(self, now: float) -> tuple[list[Any], list[Event]]:
        """Re-sends due at ``now``, and the parameters that ran out of attempts."""
        resend: list[Any] = []
        failed: list[Event] = []
        for name, w in self._wanted.items():
            if w.done or now < w.deadline:
                continue
            if w.attempts < self.attempts:
                resend.append(self._message(name, w, now))
                continue
            w.done = True
            failed.append(self._refused(name, w, None))
        return resend, failed

    def value(self, msg: Any) -> Event | None:
        """A PARAM_VALUE from the vehicle: the outcome of a wanted value, if it is one."""
        name = param_name(msg.param_id)
        w = self._wanted.get(name)
        if w is None or w.done or w.attempts == 0:
            return None
        got = decode_value(msg.param_value, w.param_type)
        w.done = True
        if got == w.value:
            return ParamConfirmed(name, got)
        return self._refused(name, w, got)

    def _refused(self, name: str, w: _Wanted, got: float | None) -> ParamRefused:
        said = "no PARAM_VALUE" if got is None else f"it reports {got:g}"
        message = (
            f"vehicle {self.agent_id} (sysid {self.sysid}): {name} was set to {w.value:g} but "
            f"{said} after {w.attempts} attempt(s)"
        )
        return ParamRefused(name, w.value, got, message)

    def _message(self, name: str, w: _Wanted, now: float) -> Any:
        w.attempts += 1
        w.deadline = now + self.timeout
        return mavlink2.MAVLink_param_set_message(
            self.sysid,
            self.compid,
            name.encode("ascii"),
            encode_value(w.value, w.param_type),
            w.param_type,
        )


@dataclass(slots=True)
class _Asked:
    attempts: int = 0
    deadline: float = math.inf
    done: bool = False


class ParamReader:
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
        self.sysid, self.compid = sysid, compid
        self.timeout, self.attempts = timeout, attempts
        self._asked = {name: _Asked() for name in names}

    def start(self, now: float) -> list[Any]:
        """PARAM_REQUEST_READ of every name (again: after a reconnection or a reboot)."""
        out = []
        for name, a in self._asked.items():
            a.attempts, a.done = 0, False
            out.append(self._message(name, a, now))
        return out

    def next_deadline(self) -> float:
        return min((a.deadline for a in self._asked.values() if not a.done), default=math.inf)

    def due(self, now: float) -> list[Any]:
        """Re-sends due at ``now`` (a name unanswered after every attempt is given up)."""
        resend: list[Any] = []
        for name, a in self._asked.items():
            if a.done or now < a.deadline:
                continue
            if a.attempts < self.attempts:
                resend.append(self._message(name, a, now))
            else:
                a.done = True
        return resend

    def value(self, msg: Any) -> ParamRead | None:
        """A PARAM_VALUE from the vehicle: the value of a name asked for, if it is one."""
        name = param_name(msg.param_id)
        a = self._asked.get(name)
        if a is None or a.done or a.attempts == 0:
            return None
        a.done = True
        return ParamRead(name, decode_value(msg.param_value, msg.param_type))

    def _message(self, name: str, a: _Asked, now: float) -> Any:
        a.attempts += 1
        a.deadline = now + self.timeout
        return mavlink2.MAVLink_param_request_read_message(
            self.sysid, self.compid, name.encode("ascii"), -1
        )
