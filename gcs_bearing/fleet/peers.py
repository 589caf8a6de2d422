"""Several coordinators flying one fleet: each owns some vehicles' MAVLink links.

``gcs-bearing run MISSION --owns 1-150`` talks MAVLink only to the vehicles it owns. Its
followers' bearings need the other end's position too, so every coordinator publishes
the state of the vehicles it owns each tick (position and velocity in ENU, when the
position arrived, link and mode flags, link quality, round trip), all of them in one
sample on ``<prefix>/vehicles/<k>`` (k: the smallest id it owns; one record per vehicle,
so a tick costs one put and one delivery per peer however many vehicles it owns), and
turns the states its peers publish into the same :class:`VehicleView` its own links give.
The sans-IO part is :class:`PeerVehicles` (bytes and times in, views out); :class:`PeerBus`
is the thin zenoh adapter.

Times cross processes as wall-clock stamps (both ends on one machine, or NTP-synced
hosts); a view's ``received_at`` is converted to the local coordinator clock, which runs
``speed`` times wall time. A peer that stops publishing makes its vehicles' views
disconnected after ``link_timeout``: the fleet holds exactly as for a lost link, and the
run ends with exit 3 if it does not come back within the grace period.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable, Collection, Iterable
from typing import Any, Final

import numpy as np

from gcs_bearing.bus.payloads import SCHEMA_VERSION, BusPayloadError
from gcs_bearing.bus.session import Inbox, Keys
from gcs_bearing.fleet.views import FleetViews
from gcs_bearing.mission.bus import id_spec

__all__ = ["PeerBus", "PeerVehicles", "parse_owned"]

_KIND_VEHICLE: Final = 4
# version, kind, pad | agent, flags | received wall, sent wall | position 3, velocity 3 |
# link quality, round trip (-1: unknown) | mode name (UTF-8, NUL padded)
_STATE = struct.Struct("<BBxx iI dd 3d 3d dd 24s")
_CONNECTED, _POSITION, _VELOCITY, _ARMED, _ARMED_KNOWN, _LANDED, _LANDED_KNOWN = (
    1 << k for k in range(7)
)


# _STATE as a numpy record, to encode a whole fleet's states in one operation.
_STATE_DTYPE = np.dtype(
    {
        "names": [
            "version",
            "kind",
            "agent",
            "flags",
            "received",
            "sent",
            "position",
            "velocity",
            "quality",
            "rtt",
            "mode",
        ],
        "formats": [
            "u1",
            "u1",
            "<i4",
            "<u4",
            "<f8",
            "<f8",
            ("<f8", (3,)),
            ("<f8", (3,)),
            "<f8",
            "<f8",
            "S24",
        ],
        "offsets": [0, 1, 4, 8, 12, 20, 28, 52, 76, 84, 92],
        "itemsize": 116,
    }
)


def parse_owned(spec: str, ids: Collection[int], option: str = "--owns") -> frozenset[int]:
    """``"1-150,301"`` -> those agent ids; every one must be in the mission (ValueError
    naming ``option``)."""
    try:
        out = id_spec(spec)
    except ValueError as e:
        raise ValueError(f"{option} {spec!r}: {e}") from None
    unknown = sorted(out - set(ids))
    if unknown:
        raise ValueError(
            f"{option} {spec!r}: agent(s) {', '.join(map(str, unknown[:10]))} "
            "are not in the mission"
        )
    return frozenset(out)


class PeerVehicles:
    """Vehicle states published by other coordinators, and ours encoded for them (sans-IO)."""

    def __init__(
        self, remote: Iterable[int], *, speed: float = 1.0, link_timeout: float = 1.0
    ) -> None:
        self.remote = frozenset(int(a) for a in remote)
        self.speed = float(speed)
        self.link_timeout = float(link_timeout)
        self._latest: dict[int, tuple[float, tuple[Any, ...]]] = {}  # agent -> (sent wall, fields)
        self.bad_payloads = 0
        self.foreign = 0  # states for agents that are ours or not in the mission
        self.received = 0

    # ------------------------------------------------------------------ ours, out

    def encode(self, agent: int, view: Any, now: float, wall: float) -> bytes:
        """One owned vehicle's :class:`~gcs_bearing.fleet.sequence.VehicleView` as a payload."""
        flags = _CONNECTED if view.connected else 0
        pos: tuple[float, ...] = (0.0, 0.0, 0.0)
        vel: tuple[float, ...] = (0.0, 0.0, 0.0)
        received = 0.0
        if view.position is not None and view.received_at is not None:
            flags |= _POSITION
            pos = tuple(float(x) for x in view.position)
            received = wall - (now - view.received_at) / self.speed
        if view.velocity is not None:
            flags |= _VELOCITY
            vel = tuple(float(x) for x in view.velocity)
        if view.armed is not None:
            flags |= _ARMED_KNOWN | (_ARMED if view.armed else 0)
        if view.landed is not None:
            flags |= _LANDED_KNOWN | (_LANDED if view.landed else 0)
        quality = -1.0 if view.link_quality is None else float(view.link_quality)
        rtt = -1.0 if view.round_trip is None else float(view.round_trip)
        mode = (view.mode or "").encode()[:24]
        return _STATE.pack(
            SCHEMA_VERSION,
            _KIND_VEHICLE,
            int(agent),
            flags,
            received,
            wall,
            *pos,
            *vel,
            quality,
            rtt,
            mode,
        )

    def encode_fleet(self, fleet: Any, agents: Collection[int], now: float, wall: float) -> bytes:
        """The states of ``agents`` from a :class:`~gcs_bearing.fleet.sequence.FleetViews`, as
        one payload: the records :meth:`encode` gives, one after the other (the tests check it
        byte for byte)."""
        index = {a: k for k, a in enumerate(fleet.agents)}
        rows = np.array([index[a] for a in agents], dtype=np.intp)
        rec = np.zeros(len(rows), dtype=_STATE_DTYPE)
        rec["version"], rec["kind"], rec["agent"] = SCHEMA_VERSION, _KIND_VEHICLE, list(agents)
        pos, vel, received = fleet.position[rows], fleet.velocity[rows], fleet.received_at[rows]
        has_pos = np.isfinite(pos).all(axis=1) & np.isfinite(received)
        has_vel = has_pos & np.isfinite(vel).all(axis=1)
        armed = [fleet.armed[k] for k in rows]
        landed = [fleet.landed[k] for k in rows]
        flags = (
            np.where(fleet.connected[rows], _CONNECTED, 0)
            | np.where(has_pos, _POSITION, 0)
            | np.where(has_vel, _VELOCITY, 0)
            | np.array(
                [0 if a is None else _ARMED_KNOWN | (_ARMED if a else 0) for a in armed],
                dtype=np.int64,
            )
            | np.array(
                [0 if x is None else _LANDED_KNOWN | (_LANDED if x else 0) for x in landed],
                dtype=np.int64,
            )
        )
        rec["flags"] = flags
        rec["received"] = np.where(
            has_pos, wall - (now - np.where(has_pos, received, now)) / self.speed, 0.0
        )
        rec["sent"] = wall
        rec["position"] = np.where(has_pos[:, None], pos, 0.0)
        rec["velocity"] = np.where(has_vel[:, None], vel, 0.0)
        quality, rtt = fleet.link_quality[rows], fleet.round_trip[rows]
        rec["quality"] = np.where(np.isfinite(quality), quality, -1.0)
        rec["rtt"] = np.where(np.isfinite(rtt), rtt, -1.0)
        rec["mode"] = [(fleet.mode[k] or "").encode()[:24] for k in rows]
        return rec.tobytes()

    # ------------------------------------------------------------------ theirs, in

    def offer_many(self, data: bytes) -> None:
        """One coordinator's sample: its vehicles' records, each offered (a torn payload is
        counted once)."""
        size = _STATE.size
        if not data or len(data) % size:
            self.bad_payloads += 1
            return
        for k in range(0, len(data), size):
            self.offer(data[k : k + size])

    def offer(self, data: bytes) -> None:
        """One payload from the bus: kept if valid and newer, otherwise counted and dropped."""
        try:
            fields = self._decode(data)
        except BusPayloadError:
            self.bad_payloads += 1
            return
        agent = fields[0]
        if agent not in self.remote:
            self.foreign += 1
            return
        sent = fields[3]
        old = self._latest.get(agent)
        if old is None or sent >= old[0]:
            self._latest[agent] = (sent, fields)
            self.received += 1

    @staticmethod
    def _decode(data: bytes) -> tuple[Any, ...]:
        if len(data) != _STATE.size:
            raise BusPayloadError(f"vehicle state of {len(data)} bytes, expected {_STATE.size}")
        fields = _STATE.unpack(data)
        if fields[0] != SCHEMA_VERSION or fields[1] != _KIND_VEHICLE:
            raise BusPayloadError(f"schema version {fields[0]} / kind {fields[1]}")
        numbers = fields[4:14]
        if not all(math.isfinite(x) for x in numbers):
            raise BusPayloadError("non-finite value in a vehicle state")
        try:
            mode = fields[14].rstrip(b"\0").decode()
        except UnicodeDecodeError:
            raise BusPayloadError("mode name is not UTF-8") from None
        return (
            fields[2],
            fields[3],
            fields[4],
            fields[5],
            fields[6:9],
            fields[9:12],
            fields[12],
            fields[13],
            mode,
        )

    def fill(self, fleet: Any, now: float, wall: float) -> None:
        """Write every remote vehicle heard from into its row of a
        :class:`~gcs_bearing.fleet.sequence.FleetViews` (what :meth:`views` gives, as arrays)."""
        index = {a: k for k, a in enumerate(fleet.agents)}
        for agent, (sent, f) in self._latest.items():
            k = index.get(agent)
            if k is None:
                continue
            _, flags, received, _, pos, vel, quality, rtt, mode = f
            fleet.connected[k] = (
                bool(flags & _CONNECTED) and (wall - sent) * self.speed <= self.link_timeout
            )
            if flags & _POSITION:
                fleet.position[k] = pos
                fleet.received_at[k] = now - (wall - received) * self.speed
                if flags & _VELOCITY:
                    fleet.velocity[k] = vel
            fleet.mode[k] = mode or None
            fleet.armed[k] = bool(flags & _ARMED) if flags & _ARMED_KNOWN else None
            fleet.landed[k] = bool(flags & _LANDED) if flags & _LANDED_KNOWN else None
            fleet.link_quality[k] = math.nan if quality < 0 else quality
            fleet.round_trip[k] = math.nan if rtt < 0 else rtt

    def views(self, now: float, wall: float, make_view: Callable[..., Any]) -> dict[int, Any]:
        """Every remote vehicle heard from, as ``make_view(**fields)`` on the local clock."""
        out: dict[int, Any] = {}
        for agent, (sent, f) in self._latest.items():
            _, flags, received, _, pos, vel, quality, rtt, mode = f
            fresh = (wall - sent) * self.speed <= self.link_timeout
            has_pos = bool(flags & _POSITION)
            out[agent] = make_view(
                connected=bool(flags & _CONNECTED) and fresh,
                position=np.array(pos) if has_pos else None,
                received_at=now - (wall - received) * self.speed if has_pos else None,
                mode=mode or None,
                armed=bool(flags & _ARMED) if flags & _ARMED_KNOWN else None,
                landed=bool(flags & _LANDED) if flags & _LANDED_KNOWN else None,
                velocity=np.array(vel) if flags & _VELOCITY else None,
                link_quality=None if quality < 0 else quality,
                round_trip=None if rtt < 0 else rtt,
            )
        return out


class PeerBus:
    """The zenoh side of :class:`PeerVehicles`: one publisher per owned vehicle, one
    subscription."""

    def __init__(
        self, session: Any, prefix: str, owned: Iterable[int], peers: PeerVehicles
    ) -> None:
        self.peers = peers
        self.owned = sorted(int(a) for a in owned)
        self._inbox = Inbox()
        self.key = Keys(prefix).vehicles(self.owned[0])
        self._pub = session.declare_publisher(self.key)
        self._sub = session.declare_subscriber(Keys(prefix).vehicles("*"), self._inbox.on_sample)

    def publish(self, views: FleetViews, now: float) -> None:
        """The owned vehicles' states of ``views`` (the whole fleet's) in one sample."""
        self._pub.put(self.peers.encode_fleet(views, self.owned, now, time.time()))

    def drain(self) -> None:
        for key, (data, _arrived) in self._inbox.drain().items():
            if key != self.key:  # our own sample comes back on the shared wildcard
                self.peers.offer_many(data)

    def close(self) -> None:
        try:
            self._sub.undeclare()
            self._pub.undeclare()
        except Exception:
            pass
