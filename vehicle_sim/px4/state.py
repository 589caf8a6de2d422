"""What one simulated PX4 vehicle knows: the state it shares with the fleet, and its own.

The fleet integrates every vehicle's physics at once; a vehicle sees its slice through
live views (:class:`Kinematics`, ENU) and writes what its controllers want into others
(:class:`Demand`). :class:`VehicleCore` is the rest of a vehicle's state, which every part of
the personality (modes, streams, commands) reads and writes, with the output helpers they
share: :class:`vehicle_sim.px4.vehicle.Px4Vehicle` is built on it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import pymap3d
from pymavlink.dialects.v20 import common as mavlink2

if TYPE_CHECKING:
    from vehicle_sim.px4.commands import Command
    from vehicle_sim.px4.params import Param
    from vehicle_sim.px4.streams import Stream

__all__ = [
    "GROUND_EPS",
    "Demand",
    "Home",
    "Kinematics",
    "Refusals",
    "Setpoint",
    "Signing",
    "VehicleCore",
    "VehicleStats",
    "local_frame",
]

#: Below this altitude (m up), with no upward demand, a vehicle counts as on the ground.
GROUND_EPS = 0.02


@dataclass(slots=True)
class Kinematics:
    """Live views of one vehicle's physical state (ENU), written by the fleet.

    ``position`` (3,) m, ``velocity`` (3,) m/s, ``acceleration`` (3,) m/s² (of the
    velocity reference; gives the tilt), ``landed`` (1,) bool.
    """

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    landed: np.ndarray

    @classmethod
    def standalone(
        cls, position: Sequence[float] = (0.0, 0.0, 0.0), landed: bool | None = None
    ) -> Kinematics:
        """A vehicle of its own, not in a fleet: at ``position`` (ENU), at rest, landed if
        ``landed`` (by default: if it is on the ground)."""
        p = np.array(position, dtype=float)
        on_ground = bool(p[2] <= GROUND_EPS) if landed is None else landed
        return cls(p, np.zeros(3), np.zeros(3), np.array([on_ground]))


@dataclass(slots=True)
class Demand:
    """Live views of what one vehicle's controllers want, read by the fleet.

    ``velocity`` (3,) ENU feed-forward m/s; ``target`` (3,) ENU position m; ``mask`` (3,)
    1 where the axis is position-controlled; ``limits`` (3,) [horizontal, up, down] m/s;
    ``armed`` (1,) bool.
    """

    velocity: np.ndarray
    target: np.ndarray
    mask: np.ndarray
    limits: np.ndarray
    armed: np.ndarray

    @classmethod
    def standalone(cls) -> Demand:
        """A demand of its own, not a view of a fleet's arrays: nothing wanted, disarmed."""
        return cls(
            np.zeros(3), np.zeros(3), np.zeros(3), np.full(3, np.inf), np.zeros(1, dtype=bool)
        )


@dataclass(slots=True)
class VehicleStats:
    """Counters of one vehicle's link (never raise: count)."""

    datagrams: int = 0
    messages: int = 0
    garbage: int = 0  # datagrams or frames that did not decode
    other_system: int = 0  # addressed to another sysid/component
    unhandled: int = 0  # valid messages we do not act on
    unsigned: int = 0  # signing on: frames without a signature, dropped
    bad_signature: int = 0  # signing on: wrong key, replayed or stale timestamp, dropped
    timesync_answers: int = 0  # TIMESYNC replies (tc1 > 0) to the vehicle's own requests
    commands: int = 0
    arms: int = 0  # arming commands taken
    setpoints: int = 0
    sent_datagrams: int = 0
    sent_messages: int = 0


@dataclass(frozen=True, slots=True)
class Refusals:
    """What one vehicle will not do, as a real PX4 may refuse it.

    ``arming``: its preflight checks never pass (every arming request DENIED after PX4's
    "Arming denied" STATUSTEXT); ``offboard``: the commander never allows OFFBOARD (the
    second ACK of each DO_SET_MODE to it TEMPORARILY_REJECTED); ``params``: names whose
    PARAM_SET is not taken (answered with the value it keeps, as a locked parameter).
    """

    arming: bool = False
    offboard: bool = False
    params: frozenset[str] = frozenset()

    @property
    def any(self) -> bool:
        return self.arming or self.offboard or bool(self.params)


@dataclass(frozen=True, slots=True)
class Signing:
    """MAVLink 2 signing configuration (the hook a later issue fills in).

    Applied to pymavlink's ``MAVLink.signing``: ``secret_key`` (32 bytes), ``link_id``,
    ``initial_timestamp`` (10 µs units since 2015-01-01), ``allow_unsigned`` (accept
    unsigned packets too).
    """

    secret_key: bytes = field(repr=False)  # never in a repr, log or message
    link_id: int = 0
    initial_timestamp: int = 0
    allow_unsigned: bool = False


@dataclass(slots=True)
class Setpoint:
    """The last SET_POSITION_TARGET_LOCAL_NED, converted to ENU."""

    target: np.ndarray
    mask: np.ndarray  # position-controlled axes (ENU)
    velocity: np.ndarray
    uses_position: bool
    yaw: float | None  # NED yaw, rad
    yaw_rate: float | None


@dataclass(slots=True)
class Home:
    """Geodetic position of the local ENU origin: deg, deg, m AMSL."""

    lat: float
    lon: float
    alt: float


def _ecef_axes(o: Home) -> np.ndarray:
    """Rows: the east, north and up unit vectors at ``o``, in ECEF."""
    return np.array([pymap3d.enu2uvw(*unit, o.lat, o.lon) for unit in np.eye(3)], dtype=float)


def local_frame(origin: Home, world: Home) -> tuple[np.ndarray, np.ndarray] | None:
    """``(A, c)`` with ``local = A @ p + c`` for a point ``p`` of ``world``'s ENU frame seen
    in ``origin``'s; None when the two origins are the same point."""
    if (origin.lat, origin.lon, origin.alt) == (world.lat, world.lon, world.alt):
        return None
    r_v, r_m = _ecef_axes(origin), _ecef_axes(world)
    x_v = np.array(pymap3d.geodetic2ecef(origin.lat, origin.lon, origin.alt), dtype=float)
    x_m = np.array(pymap3d.geodetic2ecef(world.lat, world.lon, world.alt), dtype=float)
    return r_v @ r_m.T, r_v @ (x_m - x_v)


class VehicleCore:
    """The state of one simulated vehicle and the output every part of it uses.

    Its attributes are set by :class:`vehicle_sim.px4.vehicle.Px4Vehicle`; the layers
    between (modes, streams, commands) add behaviour, no state.
    """

    # Slots: 33 attributes are past CPython's shared-key instance dicts (30), and the
    # fleet visits every vehicle at 50 Hz.
    __slots__ = (
        "_after_ack",
        "_airborne_since_arm",
        "_armed_at",
        "_commands",
        "_default_intervals",
        "_failsafe",
        "_frame",
        "_geodetic",
        "_handlers",
        "_home_enu",
        "_intention",
        "_last_setpoint",
        "_max_yaw_rate",
        "_next_state",
        "_next_stream",
        "_origin_at",
        "_origin_sent",
        "_outbox",
        "_param_index",
        "_params",
        "_refusals",
        "_rtl_phase",
        "_setpoint",
        "_stream_heap",
        "_streams",
        "_touchdown_at",
        "_world_origin",
        "_yaw",
        "_yaw_rate",
        "_yaw_time",
        "armed",
        "demand",
        "fast_setpoints",
        "home",
        "kin",
        "mav",
        "mode",
        "signing",
        "stats",
        "statustexts",
        "sysid",
    )

    sysid: int
    kin: Kinematics
    demand: Demand
    home: Home
    mav: Any  # pymavlink's MAVLink codec of this vehicle (sysid, component 1)
    stats: VehicleStats
    signing: Signing | None
    fast_setpoints: bool  # decode_setpoint() first (False: pymavlink parses everything)
    mode: int  # HEARTBEAT custom_mode
    armed: bool
    statustexts: list[str]  # what we told clients (for tests/logs)
    _outbox: list[bytes]  # frames packed, not yet bundled into datagrams
    _params: list[Param]
    _param_index: dict[str, int]
    _refusals: Refusals  # what it will not do (a misbehaving PX4)
    _streams: dict[int, Stream]
    _default_intervals: dict[int, float]  # what SET_MESSAGE_INTERVAL 0 goes back to
    _stream_heap: list[tuple[float, int, int]]  # (due, msg id, generation)
    _next_stream: float
    _next_state: float
    _armed_at: float
    _airborne_since_arm: bool
    _touchdown_at: float | None
    _rtl_phase: str  # RTL's leg: "climb", "return", "land"; "" in any other mode
    _setpoint: Setpoint | None
    _last_setpoint: float | None
    _yaw: float  # NED yaw, rad
    _yaw_rate: float
    _yaw_time: float
    _max_yaw_rate: float
    _intention: int  # the mode the user asked for (UserModeIntention.cpp); a failsafe overrides
    _failsafe: bool  # a failsafe's action is flying instead of the intention
    _home_enu: np.ndarray  # (3,) where it armed (the fleet's ENU): Return's destination
    # The vehicle's local ENU frame from the fleet's: local = A @ world + c; None: the same.
    _frame: tuple[np.ndarray, np.ndarray] | None
    _world_origin: Home  # geodetic point of the fleet's ENU frame (Kinematics)
    _origin_at: float  # when the estimator gets its origin (boot + warm-up), s
    _origin_sent: bool  # GPS_GLOBAL_ORIGIN sent for the current origin
    _after_ack: list[int]  # message ids to send after the current ACK
    _geodetic: Callable[[], tuple[float, float, float]]
    _commands: dict[int, Callable[[Command, float], int]]
    _handlers: dict[str, Callable[[Any, float], None]]

    def param(self, name: str) -> float:
        """The value of parameter ``name`` (KeyError for one the vehicle does not have)."""
        return float(self._params[self._param_index[name]].value)

    @property
    def landed(self) -> bool:
        """On the ground (the fleet's landed flag)."""
        return bool(self.kin.landed[0])

    def _queue(self, msg: mavlink2.MAVLink_message) -> None:
        frame = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        self._outbox.append(frame)

    def _statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT; a text over 50 bytes goes in chunks of one id (PX4's stream does)."""
        self.statustexts.append(text)
        data = text.encode()[:127]
        if len(data) <= 50:
            self._queue(self.mav.statustext_encode(severity, data))
            return
        ident = len(self.statustexts) & 0xFFFF or 1
        chunks = [data[k : k + 50] for k in range(0, len(data), 50)]
        for seq, chunk in enumerate(chunks):
            self._queue(self.mav.statustext_encode(severity, chunk, ident, seq))

    def _time_boot_ms(self, now: float) -> int:
        return int(now * 1000.0) & 0xFFFFFFFF
