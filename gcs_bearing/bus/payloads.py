"""The zenoh bearing bus: session setup, key layout and payload schemas.

Keys (DESIGN.md, "Bus"), under the mission's ``bus.prefix``:

- ``<prefix>/bearing/<i>/<j>``  β_ij measured for follower i toward neighbour j
- ``<prefix>/cmd/<i>``          follower i's velocity command (mission frame, ENU)
- ``<prefix>/status/<i>``       heartbeats of agent i's controller (or of the coordinator, ``i = 0``)

Payloads are small, versioned binary records (``struct``), validated when they
arrive: the bus carries 3 × N_f bearings per control tick, so JSON would cost
more than the control law itself. Every payload carries two times:

- ``t``     the mission clock of the coordinator (s since the run started, scaled
            by ``--speed``), which the laws use for R(t)/Q(t);
- ``wall``  UNIX time when it was produced, from which receivers compute the
            age; distributed hosts must have synchronised clocks (NTP/PTP).

zenoh delivers samples on its own threads. :class:`Inbox` hands them to an
asyncio loop safely: latest-wins per key under a lock, and at most one pending
``call_soon_threadsafe`` wake-up however many samples arrive.
"""

from __future__ import annotations

import asyncio
import json
import math
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from gcs_bearing.mission import Bus

__all__ = [
    "SCHEMA_VERSION",
    "BusPayloadError",
    "BearingSample",
    "BearingRows",
    "CommandSample",
    "StatusSample",
    "Keys",
    "zenoh_config",
    "open_session",
    "Inbox",
    "BearingBatch",
    "CommandBatch",
]

SCHEMA_VERSION = 1

_KIND_BEARING = 1
_KIND_COMMAND = 2
_KIND_STATUS = 3
# version, kind, dimension, pad | i, j | t, wall | components
_HEADER = struct.Struct("<BBBxii dd")
_MAX_DIM = 3


class BusPayloadError(ValueError):
    """A payload on the bus that does not match its schema (it is counted and dropped)."""


def _pack(kind: int, i: int, j: int, t: float, wall: float, values: tuple[float, ...]) -> bytes:
    return _HEADER.pack(SCHEMA_VERSION, kind, len(values), i, j, t, wall) + struct.pack(
        f"<{len(values)}d", *values
    )


def _unpack(data: bytes, kind: int) -> tuple[int, int, float, float, tuple[float, ...]]:
    if len(data) < _HEADER.size:
        raise BusPayloadError(f"payload of {len(data)} bytes is shorter than the {_HEADER.size}-byte header")
    version, got_kind, d, i, j, t, wall = _HEADER.unpack_from(data)
    if version != SCHEMA_VERSION:
        raise BusPayloadError(f"schema version {version}, this build speaks {SCHEMA_VERSION}")
    if got_kind != kind:
        raise BusPayloadError(f"payload kind {got_kind}, expected {kind}")
    if not 1 <= d <= _MAX_DIM or len(data) != _HEADER.size + 8 * d:
        raise BusPayloadError(f"dimension {d} does not match a payload of {len(data)} bytes")
    values = struct.unpack_from(f"<{d}d", data, _HEADER.size)
    if not all(math.isfinite(v) for v in (t, wall, *values)):
        raise BusPayloadError("non-finite value in payload")
    return i, j, t, wall, values


def _records(n: int, d: int, kind: int) -> np.ndarray:
    """``n`` payloads of ``d`` values as one packed structured array laid out like ``_HEADER``."""
    dtype = np.dtype({"names": ["version", "kind", "d", "pad", "i", "j", "t", "wall", "values"],
                      "formats": ["u1", "u1", "u1", "u1", "<i4", "<i4", "<f8", "<f8", ("<f8", (d,))],
                      "offsets": [0, 1, 2, 3, 4, 8, 12, 20, 28], "itemsize": _HEADER.size + 8 * d})
    rec = np.zeros(n, dtype=dtype)
    rec["version"], rec["kind"], rec["d"] = SCHEMA_VERSION, kind, d
    return rec


class BearingBatch:
    """Every β_ij payload of one tick encoded at once (fast path of :meth:`BearingSample.encode`).

    ``ij`` ``(E, 2)`` agent ids (follower i, neighbour j) of the rows; :meth:`encode`
    takes ``beta (E, d)`` and returns E payloads, byte for byte what
    ``BearingSample(i, j, beta[e], t, wall).encode()`` gives (the tests cross-check).
    """

    def __init__(self, ij: np.ndarray, d: int) -> None:
        ij = np.asarray(ij, dtype=np.int64).reshape(-1, 2)
        self.size = _HEADER.size + 8 * d
        self._rec = _records(ij.shape[0], d, _KIND_BEARING)
        self._rec["i"], self._rec["j"] = ij[:, 0], ij[:, 1]

    def encode(self, beta: np.ndarray, t: float, wall: float) -> list[bytes]:
        rec = self._rec
        rec["t"], rec["wall"], rec["values"] = t, wall, beta
        buf = rec.tobytes()
        s = self.size
        return [buf[k:k + s] for k in range(0, len(buf), s)]


class CommandBatch:
    """Every follower's command payload of one tick at once (fast path of :meth:`CommandSample.encode`).

    ``followers`` ``(N_f,)`` agent ids; :meth:`encode` takes ``u (N_f, d)`` and
    ``basis_t (N_f,)`` and returns what ``CommandSample(i, u[k], t, wall, basis_t[k]).encode()`` gives.
    """

    def __init__(self, followers: np.ndarray, d: int) -> None:
        self.d = int(d)
        self.size = _HEADER.size + 8 * (d + 1)
        self._rec = _records(len(followers), d + 1, _KIND_COMMAND)
        self._rec["i"] = np.asarray(followers, dtype=np.int64)

    def encode(self, u: np.ndarray, basis_t: np.ndarray | float, t: float, wall: float) -> list[bytes]:
        rec = self._rec
        rec["t"], rec["wall"] = t, wall
        values = rec["values"]
        values[:, :self.d] = u
        values[:, self.d] = basis_t
        buf = rec.tobytes()
        s = self.size
        return [buf[k:k + s] for k in range(0, len(buf), s)]


class BearingRows:
    """Bearing payloads of dimension ``d`` validated in two steps, for a host of many followers.

    :meth:`header` is the cheap per-sample part (length, version, kind, dimension,
    finite times) that decides where a sample goes; :meth:`values` checks and decodes
    the β of many payloads in one array operation (finite, unit norm), with the same
    rules as :meth:`BearingSample.decode`.
    """

    def __init__(self, d: int) -> None:
        self.d = int(d)
        self.size = _HEADER.size + 8 * self.d
        self._dtype = _records(0, self.d, _KIND_BEARING).dtype
        self._unpack = _HEADER.unpack_from

    def header(self, data: bytes) -> tuple[int, int, float, float]:
        """``(i, j, t, wall)``; BusPayloadError if the payload is not a finite-time bearing of dimension d."""
        if len(data) != self.size:
            raise BusPayloadError(f"bearing payload of {len(data)} bytes, expected {self.size} (dimension {self.d})")
        version, kind, d, i, j, t, wall = self._unpack(data)
        if version != SCHEMA_VERSION or kind != _KIND_BEARING or d != self.d:
            raise BusPayloadError(f"expected a v{SCHEMA_VERSION} bearing of dimension {self.d}, "
                                  f"got kind {kind} v{version} dimension {d}")
        if not (math.isfinite(t) and math.isfinite(wall)):
            raise BusPayloadError("non-finite time in bearing")
        return i, j, t, wall

    def values(self, payloads: list[bytes]) -> tuple[np.ndarray, np.ndarray]:
        """β ``(E, d)`` of payloads that passed :meth:`header`, and which rows are valid ``(E,)``."""
        rec = np.frombuffer(b"".join(payloads), dtype=self._dtype)
        beta = np.array(rec["values"], dtype=float).reshape(-1, self.d)
        with np.errstate(invalid="ignore", over="ignore"):
            ok = np.isfinite(beta).all(axis=1) & (np.abs(np.sqrt((beta * beta).sum(axis=1)) - 1.0) <= 1e-6)
        return beta, ok


@dataclass(frozen=True, slots=True)
class BearingSample:
    """β_ij (a unit vector in the mission frame) for follower ``i`` toward ``j``."""

    i: int
    j: int
    beta: tuple[float, ...]
    t: float
    wall: float

    def encode(self) -> bytes:
        return _pack(_KIND_BEARING, self.i, self.j, self.t, self.wall, self.beta)

    @classmethod
    def decode(cls, data: bytes) -> BearingSample:
        i, j, t, wall, beta = _unpack(data, _KIND_BEARING)
        norm = math.sqrt(sum(b * b for b in beta))
        if abs(norm - 1.0) > 1e-6:
            raise BusPayloadError(f"bearing {i}->{j} is not a unit vector (norm {norm:.6g})")
        return cls(i, j, beta, t, wall)


@dataclass(frozen=True, slots=True)
class CommandSample:
    """Follower ``i``'s velocity command u_i (mission frame, m/s), computed at ``t``."""

    i: int
    u: tuple[float, ...]
    t: float
    wall: float
    #: the oldest bearing the command was computed from (mission clock)
    basis_t: float

    def encode(self) -> bytes:
        return _pack(_KIND_COMMAND, self.i, 0, self.t, self.wall, (*self.u, self.basis_t))

    @classmethod
    def decode(cls, data: bytes) -> CommandSample:
        # The last component carries basis_t, so a d-vector is d + 1 values.
        if len(data) < _HEADER.size:
            raise BusPayloadError(f"payload of {len(data)} bytes is shorter than the {_HEADER.size}-byte header")
        version, kind, n, i, _, t, wall = _HEADER.unpack_from(data)
        if version != SCHEMA_VERSION or kind != _KIND_COMMAND:
            raise BusPayloadError(f"expected a v{SCHEMA_VERSION} command, got kind {kind} v{version}")
        if not 3 <= n <= _MAX_DIM + 1 or len(data) != _HEADER.size + 8 * n:
            raise BusPayloadError(f"command of {len(data)} bytes does not hold {n} values")
        values = struct.unpack_from(f"<{n}d", data, _HEADER.size)
        if not all(math.isfinite(v) for v in (t, wall, *values)):
            raise BusPayloadError("non-finite value in command")
        return cls(i, values[:-1], t, wall, values[-1])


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
            {"v": SCHEMA_VERSION, "agent": self.agent, "state": self.state, "t": self.t,
             "wall": self.wall, "seq": self.seq, "note": self.note},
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
        if not (isinstance(agent, int) and isinstance(state, str) and isinstance(seq, int)
                and isinstance(note, str) and math.isfinite(t) and math.isfinite(wall)):
            raise BusPayloadError("status fields have the wrong types")
        return cls(agent, state, t, wall, seq, note)


@dataclass(frozen=True, slots=True)
class Keys:
    """The key layout of one mission (its ``bus.prefix``)."""

    prefix: str

    def bearing(self, i: int, j: int) -> str:
        return f"{self.prefix}/bearing/{i}/{j}"

    def bearings_of(self, i: int) -> str:
        """The one wildcard subscription of follower i's controller."""
        return f"{self.prefix}/bearing/{i}/*"

    def all_bearings(self) -> str:
        return f"{self.prefix}/bearing/*/*"

    def follower_of_bearing(self, key: str) -> int:
        """i of ``…/bearing/<i>/<j>``; ValueError if it is not an integer."""
        return int(key.rsplit("/", 2)[1])

    def cmd(self, i: int) -> str:
        return f"{self.prefix}/cmd/{i}"

    def all_cmds(self) -> str:
        return f"{self.prefix}/cmd/*"

    def status(self, i: int) -> str:
        return f"{self.prefix}/status/{i}"

    def all_status(self) -> str:
        return f"{self.prefix}/status/*"

    def last_id(self, key: str) -> int:
        """The trailing integer of a key (``…/cmd/7`` -> 7); ValueError if there is none."""
        return int(key.rsplit("/", 1)[1])


def zenoh_config(bus: Bus) -> zenoh.Config:
    """A zenoh config from the mission's ``bus`` section.

    Multicast scouting is off unless the mission turns it on, so with the
    default (peer mode, loopback endpoints) nothing leaves the machine.
    """
    z = bus.zenoh
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(z.mode))
    config.insert_json5("listen/endpoints", json.dumps(list(z.listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(z.connect)))
    config.insert_json5("scouting/multicast/enabled", json.dumps(bool(z.multicast_scouting)))
    return config


def open_session(bus: Bus) -> zenoh.Session:
    """Open a zenoh session for ``bus``; a bad endpoint raises a clear ``RuntimeError``."""
    try:
        return zenoh.open(zenoh_config(bus))
    except zenoh.ZError as exc:
        z = bus.zenoh
        raise RuntimeError(
            f"cannot open zenoh session (mode {z.mode}, listen {z.listen}, connect {z.connect}): {exc}"
        ) from None


class Inbox:
    """Hands zenoh samples from its threads to one asyncio loop, latest-wins per key.

    ``on_sample`` runs on zenoh's thread and only stores the bytes; ``drain()``
    (on the loop) returns everything new since the last call. ``wakeup`` is
    scheduled on the loop, at most once per batch, when new data arrives.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop | None = None,
                 wakeup: Callable[[], None] | None = None) -> None:
        self._lock = threading.Lock()
        self._latest: dict[str, tuple[bytes, float]] = {}
        self._loop = loop
        self._wakeup = wakeup
        self._pending = False
        self.received = 0

    def on_sample(self, sample: Any) -> None:
        key = str(sample.key_expr)
        data = sample.payload.to_bytes()
        arrived = time.time()
        with self._lock:
            self._latest[key] = (data, arrived)
            self.received += 1
            notify = not self._pending and self._loop is not None and self._wakeup is not None
            self._pending = self._pending or notify
        if notify:
            assert self._loop is not None and self._wakeup is not None
            try:
                self._loop.call_soon_threadsafe(self._wakeup)
            except RuntimeError:  # the loop closed while zenoh was still delivering
                pass

    def drain(self) -> dict[str, tuple[bytes, float]]:
        """Everything new since the last drain: ``{key: (payload, arrival wall time)}``."""
        with self._lock:
            latest, self._latest = self._latest, {}
            self._pending = False
        return latest
