"""The bus's payloads: small versioned binary records, validated on arrival.

Under the mission's ``bus.prefix`` (keys in :mod:`gcs_bearing.bus.session`):

- ``<prefix>/bearings/<i>``  all of follower i's β_ij (j ∈ N_i) of one tick:
  :class:`Bearings`
- ``<prefix>/cmd/<i>``  follower i's velocity command (mission frame, m/s):
  :class:`CommandSample`
- ``<prefix>/status/<i>``  heartbeats of the agent hosting follower i (JSON):
  :class:`StatusSample`

One bearings payload per follower per tick (not one per edge): zenoh's cost is per
sample. Every payload carries two times:

- ``t``     the mission time (s since forming began, on the coordinator's clock, scaled by
            ``--speed``): the laws use it for R(t)/Q(t), and a command echoes the ``t`` of
            the bearings it was computed from, which names the tick it answers;
- ``wall``  UNIX time when it was produced, from which receivers compute its age
            (hosts on different machines need synchronised clocks, NTP/PTP).

Layouts (little-endian)::

    bearings  <BBBx i I 4x d d>  (32 bytes)
              version, kind 1, d, follower i, n neighbours, t, wall,
              then n·d float64 β (row k toward neighbour k), then n int32 neighbour ids
    command   <BBBx i d d>       (24 bytes)
              version, kind 2, d, follower i, t (of its bearings), wall,
              then d float64 u
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np

from gcs_bearing.control.follower import FollowerLayout

__all__ = [
    "SCHEMA_VERSION",
    "Bearings",
    "BearingsEncoder",
    "BusPayloadError",
    "CommandEncoder",
    "CommandSample",
    "StatusSample",
]

SCHEMA_VERSION: Final = 2
_KIND_BEARINGS: Final = 1
_KIND_COMMAND: Final = 2
_BEARINGS_HEAD = struct.Struct("<BBBxiI4xdd")
_COMMAND_HEAD = struct.Struct("<BBBxidd")
_MAX_DIM: Final = 3
_MAX_NEIGHBOURS: Final = 4096
#: How far a received β may be from a unit vector.
UNIT_TOLERANCE: Final = 1e-6


class BusPayloadError(ValueError):
    """A payload on the bus that does not match its schema (it is counted and dropped)."""


def _bearings_size(n: int, d: int) -> int:
    return _BEARINGS_HEAD.size + 8 * n * d + 4 * n


@dataclass(frozen=True, slots=True)
class Bearings:
    """All of follower ``i``'s bearings of one tick: ``beta[k]`` (a unit d-vector, mission frame)
    toward ``neighbours[k]``, at mission time ``t``, produced at UNIX time ``wall``."""

    i: int
    neighbours: tuple[int, ...]
    beta: np.ndarray  # (n, d)
    t: float
    wall: float

    def encode(self) -> bytes:
        beta = np.asarray(self.beta, dtype="<f8")
        n, d = beta.shape
        return (
            _BEARINGS_HEAD.pack(SCHEMA_VERSION, _KIND_BEARINGS, d, self.i, n, self.t, self.wall)
            + beta.tobytes()
            + np.asarray(self.neighbours, dtype="<i4").tobytes()
        )

    @classmethod
    def decode(cls, data: bytes) -> Bearings:
        """Validate and decode; :class:`BusPayloadError` names what is wrong."""
        if len(data) < _BEARINGS_HEAD.size:
            raise BusPayloadError(
                f"bearings payload of {len(data)} bytes is shorter than its "
                f"{_BEARINGS_HEAD.size}-byte header"
            )
        version, kind, d, i, n, t, wall = _BEARINGS_HEAD.unpack_from(data)
        if version != SCHEMA_VERSION:
            raise BusPayloadError(f"schema version {version}, this build speaks {SCHEMA_VERSION}")
        if kind != _KIND_BEARINGS:
            raise BusPayloadError(f"payload kind {kind}, expected bearings ({_KIND_BEARINGS})")
        if (
            not 1 <= d <= _MAX_DIM
            or not 1 <= n <= _MAX_NEIGHBOURS
            or len(data) != _bearings_size(n, d)
        ):
            raise BusPayloadError(
                f"bearings of dimension {d} toward {n} neighbours do not fit {len(data)} bytes"
            )
        if not (math.isfinite(t) and math.isfinite(wall)):
            raise BusPayloadError("non-finite time in bearings")
        start = _BEARINGS_HEAD.size
        beta = (
            np.frombuffer(data, dtype="<f8", count=n * d, offset=start).reshape(n, d).astype(float)
        )
        ids = np.frombuffer(data, dtype="<i4", count=n, offset=start + 8 * n * d)
        with np.errstate(invalid="ignore", over="ignore"):
            norms = np.sqrt((beta * beta).sum(axis=1))
        bad = ~(np.abs(norms - 1.0) <= UNIT_TOLERANCE)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise BusPayloadError(
                f"bearing {i}->{int(ids[k])} is not a unit vector (norm {norms[k]:.6g})"
            )
        return cls(i, tuple(int(j) for j in ids), beta, t, wall)


class BearingsEncoder:
    """Every follower's :class:`Bearings` payload of one tick, encoded at once.

    Built once for a :class:`~gcs_bearing.control.follower.FollowerLayout`: the payloads sit
    back to back in one buffer with their fixed parts (header, neighbour ids) written once;
    a tick writes its t, wall and β rows with three array assignments. :meth:`encode` gives,
    byte for byte, what ``Bearings(...).encode()`` gives per follower (tests cross-check).
    """

    def __init__(self, layout: FollowerLayout, d: int) -> None:
        self.layout = layout
        self.d = int(d)
        sizes = [_bearings_size(len(nb), d) for nb in layout.neighbours]
        padded = [8 * math.ceil(s / 8) for s in sizes]  # each payload starts on an 8-byte boundary
        offsets = (
            np.concatenate(([0], np.cumsum(padded)[:-1])).astype(np.intp)
            if sizes
            else np.zeros(0, np.intp)
        )
        self._buffer = bytearray(int(sum(padded)))
        self._spans = [(int(o), int(o) + s) for o, s in zip(offsets, sizes, strict=True)]
        for (start, _), i, nb in zip(self._spans, layout.followers, layout.neighbours, strict=True):
            _BEARINGS_HEAD.pack_into(
                self._buffer, start, SCHEMA_VERSION, _KIND_BEARINGS, d, i, len(nb), 0.0, 0.0
            )
            ids = np.asarray(nb, dtype="<i4").tobytes()
            at = start + _BEARINGS_HEAD.size + 8 * len(nb) * d
            self._buffer[at : at + len(ids)] = ids
        words = offsets // 8
        self._t = words + 2  # the header's t and wall are its third and fourth words
        self._wall = words + 3
        self._beta = (
            np.concatenate(
                [
                    np.arange(w + 4, w + 4 + len(nb) * d)
                    for w, nb in zip(words.tolist(), layout.neighbours, strict=True)
                ]
            )
            if sizes
            else np.zeros(0, np.intp)
        )
        self._words = np.frombuffer(self._buffer, dtype="<f8")

    def encode(self, beta: np.ndarray, t: float, wall: float) -> list[bytes]:
        """The payloads, one per follower of the layout, for stacked rows ``beta`` ``(E, d)``."""
        words = self._words
        words[self._t] = t
        words[self._wall] = wall
        words[self._beta] = np.asarray(beta, dtype=float).reshape(-1)
        view = memoryview(self._buffer)
        return [bytes(view[a:b]) for a, b in self._spans]


@dataclass(frozen=True, slots=True)
class CommandSample:
    """Follower ``i``'s velocity command u_i (mission frame, m/s), computed from the bearings of
    mission time ``t``, produced at UNIX time ``wall``."""

    i: int
    u: tuple[float, ...]
    t: float
    wall: float

    def encode(self) -> bytes:
        d = len(self.u)
        return _COMMAND_HEAD.pack(
            SCHEMA_VERSION, _KIND_COMMAND, d, self.i, self.t, self.wall
        ) + struct.pack(f"<{d}d", *self.u)

    @classmethod
    def decode(cls, data: bytes) -> CommandSample:
        if len(data) < _COMMAND_HEAD.size:
            raise BusPayloadError(
                f"command payload of {len(data)} bytes is shorter than its "
                f"{_COMMAND_HEAD.size}-byte header"
            )
        version, kind, d, i, t, wall = _COMMAND_HEAD.unpack_from(data)
        if version != SCHEMA_VERSION:
            raise BusPayloadError(f"schema version {version}, this build speaks {SCHEMA_VERSION}")
        if kind != _KIND_COMMAND:
            raise BusPayloadError(f"payload kind {kind}, expected a command ({_KIND_COMMAND})")
        if not 1 <= d <= _MAX_DIM or len(data) != _COMMAND_HEAD.size + 8 * d:
            raise BusPayloadError(f"command of dimension {d} does not fit {len(data)} bytes")
        u = struct.unpack_from(f"<{d}d", data, _COMMAND_HEAD.size)
        if not all(math.isfinite(v) for v in (t, wall, *u)):
            raise BusPayloadError("non-finite value in command")
        return cls(i, u, t, wall)


class CommandEncoder:
    """Many followers' command payloads of one tick at once, byte for byte as
    :class:`CommandSample`."""

    def __init__(self, followers: Sequence[int], d: int) -> None:
        self.d = int(d)
        dtype = np.dtype(
            {
                "names": ["version", "kind", "d", "pad", "i", "t", "wall", "u"],
                "formats": ["u1", "u1", "u1", "u1", "<i4", "<f8", "<f8", ("<f8", (d,))],
                "offsets": [0, 1, 2, 3, 4, 8, 16, 24],
                "itemsize": _COMMAND_HEAD.size + 8 * d,
            }
        )
        self._rec = np.zeros(len(followers), dtype=dtype)
        self._rec["version"], self._rec["kind"], self._rec["d"] = SCHEMA_VERSION, _KIND_COMMAND, d
        self._rec["i"] = np.asarray(followers, dtype=np.int64)

    def encode(self, u: np.ndarray, t: float | np.ndarray, wall: float) -> list[bytes]:
        """Payloads for commands ``u`` ``(F, d)`` answering the bearings of mission time ``t``."""
        rec = self._rec
        rec["t"], rec["wall"], rec["u"] = t, wall, u
        buf = rec.tobytes()
        s = rec.dtype.itemsize
        return [buf[k : k + s] for k in range(0, len(buf), s)]


@dataclass(frozen=True, slots=True)
class StatusSample:
    """A heartbeat: who (``agent``), what state, and a human-readable note (JSON on the wire)."""

    agent: int
    state: str
    t: float
    wall: float
    seq: int = 0
    note: str = ""

    def encode(self) -> bytes:
        return json.dumps(
            {
                "v": SCHEMA_VERSION,
                "agent": self.agent,
                "state": self.state,
                "t": self.t,
                "wall": self.wall,
                "seq": self.seq,
                "note": self.note,
            },
            separators=(",", ":"),
        ).encode()

    @classmethod
    def decode(cls, data: bytes) -> StatusSample:
        if len(data) > 4096:
            raise BusPayloadError(f"status of {len(data)} bytes is too large")
        try:
            obj = json.loads(data)
        except (ValueError, UnicodeDecodeError):
            raise BusPayloadError("status is not JSON") from None
        if not isinstance(obj, dict) or obj.get("v") != SCHEMA_VERSION:
            raise BusPayloadError(f"status is not a v{SCHEMA_VERSION} object")
        try:
            agent, state = obj["agent"], obj["state"]
            t, wall, seq = float(obj["t"]), float(obj["wall"]), obj.get("seq", 0)
            note = obj.get("note", "")
        except (KeyError, TypeError, ValueError):
            raise BusPayloadError("status lacks agent/state/t/wall") from None
        if not (
            isinstance(agent, int)
            and isinstance(state, str)
            and isinstance(seq, int)
            and isinstance(note, str)
            and math.isfinite(t)
            and math.isfinite(wall)
        ):
            raise BusPayloadError("status fields have the wrong types")
        return cls(agent, state, t, wall, seq, note)
