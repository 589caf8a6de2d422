"""The coordinator: the flight sequence, the controllers seam and the tick loop.

Everything that decides what the fleet does lives in :class:`Coordinator`, a
sans-IO state machine: it is fed what the links know (:class:`VehicleView` per
vehicle), the link's notable events and the time ``now`` (seconds of the
coordinator clock), and it returns :class:`Action` values for the links to
carry out. It never reads a clock and never touches a socket, so the tests
drive it with explicit times. The asyncio daemon (:mod:`gcs_bearing.fleet.live`'s
:func:`run_daemon`) is a thin shell around it.

Data flow of one tick (DESIGN.md)::

    views (telemetry, ENU) --> BearingSensor --> beta_ij  --> ControllerBus.publish
                                                              (each follower's controller
                                                               sees only its own beta_ij)
    ControllerBus.commands --> saturate(max_speed) --> Velocity action --> link (ENU -> NED)

Fleet phases: ``discovery`` (wait for every vehicle; nothing is commanded) ->
``prepare`` (arm vehicles on the ground, stream position setpoints at the
start point, OFFBOARD after >= 1 s of stream, climb) -> ``forming`` (leaders
held at their targets with position setpoints, followers get the law's
velocity every tick) <-> ``paused`` (a vehicle's telemetry is stale, its link
lost, it left OFFBOARD, or a controller's command is stale: every follower
holds position at the point where the pause began) -> ``ending`` (every
vehicle is switched to Hold) -> ``done``.

Failsafe choice: a paused follower gets a **position** setpoint at its current
point rather than a zero velocity, so the autopilot's position loop rejects
the drift φ_i and faults f_i instead of letting the vehicle wander.
"""

from __future__ import annotations

import enum
import math
import time
from collections.abc import Collection, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final, Literal
from typing import Protocol as TypingProtocol

import numpy as np

from gcs_bearing.control import formation
from gcs_bearing.mavlink.frames import enu_to_ned
from gcs_bearing.fleet.garbage import TickCollector
from gcs_bearing.mavlink.link import (
    UNREAD_STREAMS,
    CommandFailed,
    Event,
    FleetSetpoints,
    LinkLost,
    LinkRestored,
    NonFiniteSetpoint,
    PositionReceived,
    Rebooted,
    StatusChanged,
    StatusText,
    VehicleLink,
    WrongSysid,
)
from gcs_bearing.mission import Mission
from gcs_bearing.fleet.peers import PeerBus, PeerVehicles
from gcs_bearing.control.predict import CommandHistory, horizon_steps, predict
from gcs_bearing.control.laws import Law, make_law, saturate
from gcs_bearing.fleet.safety import Fence, SafetyMonitor
from gcs_bearing.fleet.sensor import BearingSensor
from gcs_bearing.mavlink.signing import link_signing, mission_signing
from gcs_bearing.fleet.telemetry import TelemetryTable
from gcs_bearing.mavlink.transport import FleetTransport, Wire, security_notice

__all__ = [
    "EXIT_DONE",
    "EXIT_LOST",
    "EXIT_INTERRUPTED",
    "Phase",
    "VehicleView",
    "FollowerBearings",
    "Command",
    "ControllerBus",
    "FollowerController",
    "EmbeddedControllers",
    "make_controllers",
    "Action",
    "SendPosition",
    "SendVelocity",
    "SendVelocities",
    "each_action",
    "Arm",
    "RequestOffboard",
    "RequestHold",
    "Finished",
    "TickReport",
    "Summary",
    "Coordinator",
    "SequenceConfig",
    "follower_bearings",
    "follower_slices",
    "BoundMemo",
    "Daemon",
    "DaemonStats",
    "telemetry_rate",
]

EXIT_DONE = 0
EXIT_LOST = 3
EXIT_INTERRUPTED = 130

_NED_TO_ENU_COLUMNS = np.array([1, 0, 2, 4, 3, 5])  # telemetry.py's x y z vx vy vz: NED -> ENU (z negated)


class Phase(enum.Enum):
    DISCOVERY = "discovery"
    PREPARE = "prepare"
    FORMING = "forming"
    PAUSED = "paused"
    ENDING = "ending"
    DONE = "done"


# --------------------------------------------------------------------------- inputs


@dataclass(frozen=True, slots=True)
class VehicleView:
    """What one vehicle's link knows at ``now``, in mission coordinates.

    ``position`` is ``(3,)`` ENU metres (the link's NED converted in frames.py);
    ``received_at`` is the coordinator-clock time that position arrived.
    ``mode`` is PX4's mode name (``"OFFBOARD"``, ``"HOLD"``, ...) or None before
    the first heartbeat; ``landed`` is True on the ground (EXTENDED_SYS_STATE).
    """

    connected: bool = False
    position: np.ndarray | None = None
    received_at: float | None = None
    mode: str | None = None
    armed: bool | None = None
    landed: bool | None = None
    velocity: np.ndarray | None = None  # (3,) ENU m/s, with the position
    link_quality: float | None = None  # fraction of the position stream arriving (safety.TelemetryQuality)
    round_trip: float | None = None  # the link's TIMESYNC round trip, s (link.VehicleLink.round_trip)


class FleetViews(Mapping[int, VehicleView]):
    """Every vehicle's view at one tick, as arrays with one row per agent of ``agents``.

    The forming phase reads the arrays; everything else may use it as the mapping
    ``agent -> VehicleView`` it also is (a view is built when first asked for).
    An unknown value is NaN (``position``, ``velocity``, ``received_at``,
    ``link_quality``, ``round_trip``) or None (``mode``, ``armed``, ``landed``).
    """

    __slots__ = ("agents", "connected", "position", "velocity", "received_at", "mode", "armed", "landed",
                 "link_quality", "round_trip", "_index", "_built", "_offboard", "_disarmed")

    def __init__(self, agents: Sequence[int], *, connected: np.ndarray, position: np.ndarray,
                 velocity: np.ndarray, received_at: np.ndarray, mode: Sequence[str | None],
                 armed: Sequence[bool | None], landed: Sequence[bool | None], link_quality: np.ndarray,
                 round_trip: np.ndarray, index: Mapping[int, int] | None = None,
                 offboard: np.ndarray | None = None, disarmed: np.ndarray | None = None) -> None:
        """``index``: ``{agent: row}`` of ``agents`` when the caller keeps one (it is only read);
        ``offboard``/``disarmed``: :attr:`offboard` and :attr:`disarmed` when the caller has them."""
        self.agents = tuple(agents)
        self.connected = connected  # (N,) bool
        self.position = position  # (N, 3) ENU m
        self.velocity = velocity  # (N, 3) ENU m/s
        self.received_at = received_at  # (N,) coordinator clock
        self.mode = list(mode)
        self.armed = list(armed)
        self.landed = list(landed)
        self.link_quality = link_quality  # (N,)
        self.round_trip = round_trip  # (N,) s
        self._index = {a: k for k, a in enumerate(self.agents)} if index is None else index
        self._built: dict[int, VehicleView] = {}
        self._offboard = offboard
        self._disarmed = disarmed

    @property
    def offboard(self) -> np.ndarray:
        """``(N,)`` bool: the mode is OFFBOARD."""
        if self._offboard is None:
            self._offboard = np.array([m == "OFFBOARD" for m in self.mode], dtype=bool)
        return self._offboard

    @property
    def disarmed(self) -> np.ndarray:
        """``(N,)`` bool: known to be disarmed (an unknown state is not)."""
        if self._disarmed is None:
            self._disarmed = np.array([a is False for a in self.armed], dtype=bool)
        return self._disarmed

    @classmethod
    def of(cls, views: Mapping[int, VehicleView], agents: Sequence[int]) -> FleetViews:
        """``views`` as arrays in ``agents`` order (itself when it already is; a missing agent is ``VehicleView()``)."""
        if isinstance(views, FleetViews) and views.agents == tuple(agents):
            return views
        rows = [views.get(a) or VehicleView() for a in agents]
        nan3 = (math.nan,) * 3

        def vec(x: np.ndarray | None) -> Any:
            return nan3 if x is None else x

        def num(x: float | None) -> float:
            return math.nan if x is None else x

        n = len(rows)
        return cls(agents, connected=np.array([w.connected for w in rows], dtype=bool),
                   position=np.array([vec(w.position) for w in rows], dtype=float).reshape(n, 3),
                   velocity=np.array([vec(w.velocity) for w in rows], dtype=float).reshape(n, 3),
                   received_at=np.array([num(w.received_at) for w in rows], dtype=float),
                   mode=[w.mode for w in rows], armed=[w.armed for w in rows], landed=[w.landed for w in rows],
                   link_quality=np.array([num(w.link_quality) for w in rows], dtype=float),
                   round_trip=np.array([num(w.round_trip) for w in rows], dtype=float))

    @classmethod
    def unknown(cls, agents: Sequence[int]) -> FleetViews:
        """Nothing known of any of ``agents`` yet (every row as ``VehicleView()``)."""
        n = len(agents)
        return cls(agents, connected=np.zeros(n, dtype=bool), position=np.full((n, 3), np.nan),
                   velocity=np.full((n, 3), np.nan), received_at=np.full(n, np.nan), mode=[None] * n,
                   armed=[None] * n, landed=[None] * n, link_quality=np.full(n, np.nan),
                   round_trip=np.full(n, np.nan))

    def __getitem__(self, agent: int) -> VehicleView:
        view = self._built.get(agent)
        if view is None:
            k = self._index[agent]
            pos, vel = self.position[k], self.velocity[k]
            has_pos = bool(np.isfinite(pos).all()) and math.isfinite(self.received_at[k])
            q, rt = float(self.link_quality[k]), float(self.round_trip[k])
            view = VehicleView(
                connected=bool(self.connected[k]),
                position=pos if has_pos else None,
                received_at=float(self.received_at[k]) if has_pos else None,
                mode=self.mode[k], armed=self.armed[k], landed=self.landed[k],
                velocity=vel if has_pos and np.isfinite(vel).all() else None,
                link_quality=None if math.isnan(q) else q,
                round_trip=None if math.isnan(rt) else rt,
            )
            self._built[agent] = view
        return view

    def __iter__(self) -> Iterator[int]:
        return iter(self.agents)

    def __len__(self) -> int:
        return len(self.agents)

    def __contains__(self, agent: object) -> bool:
        return agent in self._index


# --------------------------------------------------------------------------- the controllers seam


@dataclass(frozen=True, slots=True)
class FollowerBearings:
    """The bearings of one follower's own edges: what its controller may see.

    ``neighbours`` ``(E_i,)`` agent ids j ∈ N_i; ``beta`` ``(E_i, d)`` measured
    β_ij; ``t`` the mission time (s since forming began) for R(t)/Q(t);
    ``stamp`` the coordinator-clock time of the oldest position used.
    On the bus (issue 5) row k is ``<prefix>/bearing/<follower>/<neighbours[k]>``.
    """

    follower: int
    neighbours: tuple[int, ...]
    beta: np.ndarray
    t: float
    stamp: float


@dataclass(frozen=True, slots=True)
class Command:
    """A follower's velocity command ``(d,)`` m/s (mission axes, ENU), from bearings stamped ``stamp``.

    On the bus (issue 5): ``<prefix>/cmd/<follower>``.
    """

    follower: int
    velocity: np.ndarray
    stamp: float


class ControllerBus(TypingProtocol):
    """Bearing source and command sink between the tick loop and the controllers.

    :class:`EmbeddedControllers` calls in-process controllers synchronously;
    the zenoh bus of issue 5 publishes ``publish``'s rows on
    ``<prefix>/bearing/<i>/<j>`` and returns the latest ``<prefix>/cmd/<i>``
    samples from ``commands``. The tick loop knows nothing else about them.
    """

    def publish(self, bearings: Sequence[FollowerBearings], now: float) -> None:
        """Hand each follower its own bearings."""
        ...

    def commands(self, now: float) -> Mapping[int, Command]:
        """The latest command of each follower that has one."""
        ...


class FollowerController:
    """One follower's controller: its own β*_ij, its law and parameters, nothing else.

    ``command(bearings)`` returns u_i ``(d,)`` for that follower's measured
    bearings at mission time ``bearings.t``. It never sees a position.
    """

    __slots__ = ("follower", "neighbours", "beta_star", "law", "_owner", "_bound")

    def __init__(self, follower: int, neighbours: Sequence[int], beta_star: np.ndarray, law: Law,
                 bound: BoundMemo | None = None) -> None:
        self.follower = int(follower)
        self.neighbours = tuple(int(j) for j in neighbours)
        self.beta_star = np.array(beta_star, dtype=float)
        self.beta_star.setflags(write=False)
        self.law = law
        self._owner = np.zeros(len(self.neighbours), dtype=np.intp)
        self._bound = bound if bound is not None else BoundMemo(law)

    def command(self, bearings: FollowerBearings) -> Command:
        if bearings.follower != self.follower or bearings.neighbours != self.neighbours:
            raise ValueError(f"controller of agent {self.follower} was handed the bearings of "
                             f"agent {bearings.follower} / neighbours {bearings.neighbours}")
        # (9)/(37)/(51)/baseline summed over this follower's own edges only.
        law = self.law.with_bound_value(self._bound(bearings.t))
        u = law(bearings.beta, self.beta_star, self._owner, 1, bearings.t)[0]
        return Command(self.follower, u, bearings.stamp)


class BoundMemo:
    """R(t)/Q(t) of a law, evaluated once per time value (controllers of one process share it)."""

    __slots__ = ("law", "_t", "_value")

    def __init__(self, law: Law) -> None:
        self.law = law
        self._t = math.nan
        self._value = 0.0

    def __call__(self, t: float) -> float:
        if t != self._t:
            self._value = self.law.bound_at(t)
            self._t = t
        return self._value


class EmbeddedControllers:
    """The default :class:`ControllerBus`: every follower's controller in this process."""

    def __init__(self, controllers: Iterable[FollowerController]) -> None:
        self.controllers = {c.follower: c for c in controllers}
        self._latest: dict[int, Command] = {}

    def publish(self, bearings: Sequence[FollowerBearings], now: float) -> None:
        for b in bearings:
            controller = self.controllers.get(b.follower)
            if controller is not None:
                self._latest[b.follower] = controller.command(b)

    def commands(self, now: float) -> Mapping[int, Command]:
        return self._latest


def make_controllers(mission: Mission, law: Law | None = None) -> list[FollowerController]:
    """One :class:`FollowerController` per follower with its own β*_ij (from p*)."""
    geo = mission.geometry()
    law = law or make_law(mission.protocol)
    pairs, _ = formation.follower_edges(geo.edges, geo.n_leaders)
    beta_star = formation.bearings(geo.p_star, pairs)
    bound = BoundMemo(law)
    out = []
    for k in range(geo.n_leaders, geo.n):
        rows = np.flatnonzero(pairs[:, 0] == k)
        out.append(FollowerController(int(geo.ids[k]), [int(geo.ids[j]) for j in pairs[rows, 1]],
                                      beta_star[rows], law, bound))
    return out


def follower_slices(ids: np.ndarray, pairs: np.ndarray) -> list[tuple[int, tuple[int, ...], int, int]]:
    """``(follower id, neighbour ids, first row, end row)`` of each follower's rows of ``pairs``
    (grouped by follower, as follower_edges orders them)."""
    if pairs.shape[0] == 0:
        return []
    starts = np.flatnonzero(np.r_[True, pairs[1:, 0] != pairs[:-1, 0]])
    ends = np.r_[starts[1:], pairs.shape[0]]
    return [(int(ids[pairs[a, 0]]), tuple(int(ids[j]) for j in pairs[a:b, 1]), int(a), int(b))
            for a, b in zip(starts, ends, strict=True)]


def follower_bearings(ids: np.ndarray, pairs: np.ndarray, beta: np.ndarray, edge_stamp: np.ndarray,
                      t: float, slices: list[tuple[int, tuple[int, ...], int, int]] | None = None
                      ) -> list[FollowerBearings]:
    """Split measured rows ``(E, d)`` per follower: each gets its own edges only."""
    if slices is None:
        slices = follower_slices(ids, pairs)
    stamp = edge_stamp.tolist()
    return [FollowerBearings(f, nb, beta[a:b], t, min(stamp[a:b])) for f, nb, a, b in slices]


# --------------------------------------------------------------------------- outputs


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
class Finished:
    """The run is over: exit ``code`` (0 done, 3 lost/failed, 130 interrupted) and why."""

    code: int
    reason: str


Action = SendPosition | SendVelocity | SendVelocities | Arm | RequestOffboard | RequestHold | Finished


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


@dataclass(frozen=True, slots=True)
class TickReport:
    """One sample of the run record (forming and paused ticks)."""

    now: float
    t: float
    phase: Phase
    positions: np.ndarray  # (N, d) mission coordinates, NaN where unknown
    link_age: np.ndarray  # (N,) s since each position arrived (inf if never)
    beta: np.ndarray  # (E, d) measured bearings (follower_edges order), NaN if not measured
    commands: np.ndarray  # (N_f, d) velocity sent, m/s (0 while holding)
    xi: np.ndarray  # (N_f,) ‖ξ_i‖ = ‖p_i − p*_i‖
    xi_norm: float  # ‖ξ‖ over the followers
    # (N_f,) s from the bearings a follower's command was computed from to this tick
    # (inf: no command yet; NaN: another coordinator's follower)
    command_age: np.ndarray


@dataclass(frozen=True, slots=True)
class Summary:
    """The DESIGN.md ``--json`` summary, computed from telemetry."""

    mission: str
    law: str
    t_end: float
    formation_error: float | None
    max_follower_error: float | None
    converged_at: float | None
    min_distance: float | None
    max_command: float
    exit_code: int
    reason: str

    def as_dict(self) -> dict[str, object]:
        return {k: getattr(self, k) for k in self.__slots__}  # type: ignore[attr-defined]


@dataclass(frozen=True, slots=True)
class SequenceConfig:
    """Timings of the flight sequence (coordinator-clock seconds)."""

    discovery_timeout: float = 10.0  # every vehicle must be heard (position + status) within this
    stream_before_offboard: float = 1.0  # PX4: setpoints must stream ~1 s before OFFBOARD
    offboard_retry: float = 1.0  # re-request OFFBOARD this often until the vehicle reports it
    arm_retry: float = 2.0
    prepare_timeout: float = 60.0  # every vehicle armed, in OFFBOARD and at its start point
    climb_tolerance: float = 0.3  # m from the start point counts as arrived
    hold_timeout: float = 3.0  # ending: wait this long for every vehicle to report Hold
    max_attempts: int = 5  # arm / OFFBOARD requests before the vehicle counts as failed


# --------------------------------------------------------------------------- the state machine


@dataclass(slots=True)
class _Vehicle:
    agent: int
    index: int
    role: str
    start: np.ndarray  # (3,) ENU: where it climbs to (p0)
    target: np.ndarray  # (3,) ENU: p*
    stream_since: float | None = None
    arm_sent_at: float | None = None
    arm_attempts: int = 0
    offboard_sent_at: float | None = None
    offboard_attempts: int = 0
    offboard_seen: bool = False
    ready: bool = False
    hold_point: np.ndarray | None = None
    hold_sent_at: float | None = None


@dataclass(slots=True)
class _Stats:
    t: list[float] = field(default_factory=list)
    xi_norm: list[float] = field(default_factory=list)
    xi: list[np.ndarray] = field(default_factory=list)
    min_distance: float = math.inf
    max_command: float = 0.0


class Coordinator:
    """The sans-IO flight sequence of the whole fleet.

    Feed it :meth:`step` every control tick with the views of every vehicle;
    forward notable link events with :meth:`command_failed`,
    :meth:`wrong_sysid`; call :meth:`interrupt` on SIGINT/SIGTERM. Each call
    returns the actions to carry out, in order. ``until`` ends the run at that
    mission time (s since forming began); ``control.settle_time`` ends it once
    ‖ξ‖ has stayed below ``control.tolerance`` that long.
    """

    def __init__(self, mission: Mission, bus: ControllerBus, *, until: float | None = None,
                 config: SequenceConfig | None = None, sensor: BearingSensor | None = None,
                 owned: Collection[int] | None = None) -> None:
        """``owned``: the agents whose links this coordinator drives (``run --owns``; default all).
        The others' views come from their coordinators (peers.py); no action is ever
        addressed to them, and only the owned followers' bearings go to ``bus``."""
        self.mission = mission
        self.bus = bus
        self.until = until
        self.config = config or SequenceConfig()
        self.geometry = mission.geometry()
        geo = self.geometry
        self.ids = geo.ids
        self.law_name = mission.protocol.law
        self.pairs, self.owner = formation.follower_edges(geo.edges, geo.n_leaders)
        all_ids = frozenset(int(i) for i in self.ids)
        self.owned = all_ids if owned is None else frozenset(int(a) for a in owned)
        if not self.owned <= all_ids:
            raise ValueError(f"owned agent(s) {sorted(self.owned - all_ids)} are not in the mission")
        self._slices = [sl for sl in follower_slices(self.ids, self.pairs) if sl[0] in self.owned]
        # A bus whose rows are this coordinator's own layout takes the arrays as they are (publish_rows).
        layout = getattr(bus, "row_layout", None)
        self._row_bus = layout is not None and layout == [(f, nb) for f, nb, _, _ in self._slices]
        # The edge rows and follower rows of the owned followers (all of them unless --owns).
        self._own_edges = (np.concatenate([np.arange(a, b) for _, _, a, b in self._slices])
                           if self._slices else np.zeros(0, dtype=np.intp))
        row_of = {int(a): k - geo.n_leaders for k, a in enumerate(self.ids)}
        self._own_followers = np.array([row_of[f] for f, _, _, _ in self._slices], dtype=np.intp)
        self._owns_all = len(self._slices) == geo.n_followers
        #: A follower's command older than this (s) is replaced by zero velocity for that tick.
        self.command_max_age = min(mission.control.link_timeout, 5.0 / float(mission.control.rate_hz))
        self.stale_commands = 0
        ctl = mission.control
        period = 1.0 / float(ctl.rate_hz)
        # control.integral: each follower's running integral of its controller's commands.
        self._integral = np.zeros((geo.n_followers, geo.d))
        # control.latency: the commands sent, replayed by the predictor (predict.py); 'auto'
        # keeps a second of them (the round trip is measured, not known in advance).
        horizon = 1.0 if ctl.latency == "auto" else 2.0 * float(ctl.latency) + 2.0 * period
        self._history = (CommandHistory(geo.n_followers, horizon_steps(horizon, period))
                         if ctl.latency != 0 else None)
        self.sensor = sensor if sensor is not None else BearingSensor(geo)
        self.vehicles = [
            _Vehicle(agent=int(a.id), index=k, role=a.role,
                     start=mission.to_enu(geo.p0[k]).copy(), target=mission.to_enu(geo.p_star[k]).copy())
            for k, a in enumerate(mission.agents)
        ]
        self.by_id = {v.agent: v for v in self.vehicles}
        # Each agent's latest known position (N, 3) ENU, NaN until one arrives: a row per agent
        # rather than an array per vehicle object, so a tick stores it in one operation.
        self._last_position = np.full((len(self.vehicles), 3), np.nan)
        self.agent_ids = tuple(v.agent for v in self.vehicles)
        self._follower_agents = tuple(v.agent for v in self.vehicles if v.role == "follower")
        self._owned_rows: dict[tuple[int, ...], np.ndarray] = {}  # SendVelocities.agents -> owned rows
        self.phase = Phase.DISCOVERY
        self.started_at: float | None = None
        self.forming_since: float | None = None
        self.paused_since: float | None = None
        self.pause_reason: str = ""
        self.pause_culprits: tuple[int, ...] = ()
        self.ending_since: float | None = None
        self.exit_code: int | None = None
        self.reason: str = ""
        self.below_since: float | None = None
        self.stats = _Stats()
        self._unsettled: np.ndarray | None = None  # positions (N, d) whose min distance settle() takes
        self._unsettled_sent: np.ndarray | None = None  # commands (N_f, d) whose largest norm settle() takes
        self.last_report: TickReport | None = None
        self.events: list[str] = []  # human-readable state changes, drained by the shell
        sf = mission.safety  # separation, geofence, telemetry quality (safety.py; README Failsafes)
        self.safety = SafetyMonitor(
            [int(i) for i in geo.ids], min_separation=sf.min_separation,
            fence=Fence(sf.floor, sf.ceiling, sf.max_distance, sf.fence_horizon),
            min_link_quality=mission.control.min_link_quality)

    # ------------------------------------------------------------------ notices

    def _note(self, text: str) -> None:
        self.events.append(text)

    def drain_events(self) -> list[str]:
        out, self.events = self.events, []
        return out

    def mission_time(self, now: float) -> float:
        return 0.0 if self.forming_since is None else now - self.forming_since

    def wrong_sysid(self, agent: int, sysid: int, now: float) -> list[Action]:
        """A datagram on ``agent``'s endpoint came from another system id."""
        expected = self.mission.sysid(agent)
        scheme, host, port = self.mission.endpoint(agent)
        reason = (f"agent {agent} at {scheme}://{host}:{port}: expected MAVLink sysid {expected}, "
                  f"heard sysid {sysid}")
        if self.phase is Phase.DISCOVERY:
            return self._finish(EXIT_LOST, reason + "; nothing was armed or moved")
        self._note(f"warning: {reason}")
        return []

    def command_failed(self, agent: int, name: str, result: str, message: str, now: float) -> list[Action]:
        """A command to ``agent`` was refused or timed out."""
        v = self.by_id[agent]
        text = f"agent {agent}: {name} refused: {result}" + (f" ({message})" if message else "")
        self._note(text)
        if self.phase is Phase.PREPARE:
            if name.endswith("ARM_DISARM") and v.arm_attempts >= self.config.max_attempts:
                return self._end(now, EXIT_LOST, text)
            if name.endswith("SET_MODE") and v.offboard_attempts >= self.config.max_attempts:
                return self._end(now, EXIT_LOST, text)
        return []

    def interrupt(self, now: float, why: str = "interrupted") -> list[Action]:
        """SIGINT/SIGTERM: every vehicle to Hold, exit 130."""
        if self.phase in (Phase.ENDING, Phase.DONE):
            return []
        if self.phase is Phase.DISCOVERY:
            return self._finish(EXIT_INTERRUPTED, why + " (before anything was commanded)")
        return self._end(now, EXIT_INTERRUPTED, why)

    # ------------------------------------------------------------------ helpers

    def _fresh(self, view: VehicleView, now: float) -> bool:
        return (view.connected and view.position is not None and view.received_at is not None
                and now - view.received_at <= self.mission.control.link_timeout)

    def _finish(self, code: int, reason: str) -> list[Action]:
        self.phase = Phase.DONE
        self.exit_code = code
        self.reason = reason
        self._note(f"done: exit {code}: {reason}")
        return [Finished(code, reason)]

    def _end(self, now: float, code: int, reason: str) -> list[Action]:
        """Every vehicle to Hold; :meth:`step` finishes once they report it."""
        self.phase = Phase.ENDING
        self.ending_since = now
        self.exit_code = code
        self.reason = reason
        self._note(f"ending (exit {code}): {reason}; switching every vehicle to Hold")
        actions: list[Action] = []
        for v in self.vehicles:
            if v.hold_point is None:
                v.hold_point = self._last_or_start(v)
            actions.append(SendPosition(v.agent, v.hold_point))
            actions.append(RequestHold(v.agent))
            v.hold_sent_at = now
        return actions

    def _last_or_start(self, v: _Vehicle) -> np.ndarray:
        """Where ``v`` was last seen (a copy: the row moves on), else its start point."""
        row = self._last_position[v.index]
        return row.copy() if np.isfinite(row).all() else v.start

    def _set_phase(self, phase: Phase, now: float) -> None:
        if phase is not self.phase:
            self._note(f"phase {self.phase.value} -> {phase.value} at t={self.mission_time(now):.2f}s")
            self.phase = phase

    # ------------------------------------------------------------------ the tick

    def step(self, now: float, views: Mapping[int, VehicleView]) -> list[Action]:
        """One control tick at coordinator time ``now``."""
        actions = self._step(now, views)
        if len(self.owned) == len(self.vehicles):
            return actions
        owned = self.owned
        out: list[Action] = []
        for a in actions:
            if type(a) is SendVelocities:
                keep = self._owned_rows.get(a.agents)
                if keep is None:  # the same followers tick after tick: worked out once
                    keep = self._owned_rows[a.agents] = np.array(
                        [k for k, agent in enumerate(a.agents) if agent in owned], dtype=np.intp)
                if keep.size:
                    out.append(SendVelocities(tuple(a.agents[k] for k in keep.tolist()), a.velocity[keep]))
            elif isinstance(a, Finished) or a.agent in owned:
                out.append(a)
        return out

    def _step(self, now: float, views: Mapping[int, VehicleView]) -> list[Action]:
        if self.started_at is None:
            self.started_at = now
        if isinstance(views, FleetViews) and views.agents == self.agent_ids:
            position = views.position
            known = np.isfinite(views.received_at) & np.isfinite(position).all(axis=1)
            np.copyto(self._last_position, position, where=known[:, None])
        else:
            for v in self.vehicles:
                view = views.get(v.agent)
                if view is not None and view.position is not None:
                    self._last_position[v.index] = np.asarray(view.position, dtype=float)
        if self.phase is Phase.DISCOVERY:
            return self._step_discovery(now, views)
        if self.phase is Phase.PREPARE:
            return self._step_prepare(now, views)
        if self.phase in (Phase.FORMING, Phase.PAUSED):
            return self._step_forming(now, views)
        if self.phase is Phase.ENDING:
            return self._step_ending(now, views)
        return []

    def _step_discovery(self, now: float, views: Mapping[int, VehicleView]) -> list[Action]:
        missing = [v.agent for v in self.vehicles
                   if not ((w := views.get(v.agent)) and w.connected and w.position is not None
                           and w.mode is not None)]
        if not missing:
            self._note(f"every vehicle answered ({len(self.vehicles)})")
            self._set_phase(Phase.PREPARE, now)
            return self._step_prepare(now, views)
        assert self.started_at is not None
        if now - self.started_at > self.config.discovery_timeout:
            parts = []
            for agent in missing:
                if agent not in self.owned:
                    parts.append(f"agent {agent} (another coordinator's): no state from it on the bus")
                    continue
                scheme, host, port = self.mission.endpoint(agent)
                w = views.get(agent)
                heard = "nothing" if w is None or not w.connected else "no position/status"
                parts.append(f"agent {agent} (sysid {self.mission.sysid(agent)}) at "
                             f"{scheme}://{host}:{port}: {heard}")
            return self._finish(EXIT_LOST, f"no answer within {self.config.discovery_timeout:g} s from "
                                + "; ".join(parts) + "; nothing was armed or moved")
        return []

    def _step_prepare(self, now: float, views: Mapping[int, VehicleView]) -> list[Action]:
        cfg = self.config
        actions: list[Action] = []
        for v in self.vehicles:
            view = views.get(v.agent, VehicleView())
            if not self._fresh(view, now):
                if now - (self.started_at or now) > cfg.prepare_timeout:
                    return self._end(now, EXIT_LOST, f"agent {v.agent}: telemetry lost while preparing")
                continue
            # Position setpoints at the start point, every tick, from the first tick on.
            actions.append(SendPosition(v.agent, v.start))
            if v.stream_since is None:
                v.stream_since = now
            if not view.armed:
                if (v.arm_sent_at is None or now - v.arm_sent_at >= cfg.arm_retry) \
                        and v.arm_attempts < cfg.max_attempts:
                    v.arm_sent_at = now
                    v.arm_attempts += 1
                    if v.agent in self.owned:  # another coordinator arms its own (and says so)
                        self._note(f"agent {v.agent}: arming (on the ground: {bool(view.landed)})")
                    actions.append(Arm(v.agent))
                continue
            if view.mode == "OFFBOARD":
                if not v.offboard_seen:
                    self._note(f"agent {v.agent}: OFFBOARD")
                v.offboard_seen = True
            elif now - v.stream_since >= cfg.stream_before_offboard - 1e-9:
                if (v.offboard_sent_at is None or now - v.offboard_sent_at >= cfg.offboard_retry) \
                        and v.offboard_attempts < cfg.max_attempts:
                    v.offboard_sent_at = now
                    v.offboard_attempts += 1
                    if v.agent in self.owned:
                        self._note(f"agent {v.agent}: requesting OFFBOARD after "
                                   f"{now - v.stream_since:.2f} s of setpoints")
                    actions.append(RequestOffboard(v.agent))
            arrived = float(np.linalg.norm(np.asarray(view.position) - v.start)) <= cfg.climb_tolerance
            if v.offboard_seen and view.mode == "OFFBOARD" and arrived and not v.ready:
                v.ready = True
                self._note(f"agent {v.agent}: at its start point")
        if all(v.ready for v in self.vehicles):
            self.forming_since = now
            self._note("every vehicle in OFFBOARD at its start point: forming")
            self._set_phase(Phase.FORMING, now)
            return self._step_forming(now, views)
        if now - (self.started_at or now) > cfg.prepare_timeout:
            late = [str(v.agent) for v in self.vehicles if not v.ready]
            return self._end(now, EXIT_LOST, f"agent(s) {', '.join(late)} not armed, in OFFBOARD and at "
                             f"their start point within {cfg.prepare_timeout:g} s")
        return actions

    def _positions(self, views: Mapping[int, VehicleView], now: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Telemetry positions ``(N, d)``, their ages ``(N,)``, and the positions the
        bearings are measured at: each advanced by its velocity over its age (at most two
        control periods) plus ``control.lead`` (all agents at one instant, ahead by the
        vehicle's lag). With ``control.latency``, followers are instead predicted across
        the link's latency by replaying the commands sent (predict.py), then led by
        ``control.lead``."""
        ctl = self.mission.control
        lead = ctl.lead
        # Extrapolating an old sample far is worse than using it as it is: at most two periods.
        max_age = 2.0 / float(ctl.rate_hz)
        fleet = FleetViews.of(views, self.agent_ids)
        received = fleet.received_at
        known = np.isfinite(received) & np.isfinite(fleet.position).all(axis=1)
        has_v = known & np.isfinite(fleet.velocity).all(axis=1)
        enu_p = np.where(known[:, None], fleet.position, np.nan)
        enu_v = np.where(has_v[:, None], fleet.velocity, 0.0)
        received = np.where(known, received, now)
        age = np.where(known, now - received, np.inf)
        p = self.mission.from_enu(enu_p)
        ahead_enu = enu_p
        if lead > 0:
            ahead_enu = enu_p + enu_v * (np.minimum(age, max_age) + lead)[:, None] * has_v[:, None]
        ahead = self.mission.from_enu(ahead_enu).copy()
        history = self._history
        if history is not None:
            latency = self._latencies(fleet)
            f = slice(self.geometry.n_leaders, len(fleet))
            # The sample describes the vehicle one latency before it arrived; a stalled stream
            # is extrapolated over at most two periods beyond that, as above.
            t_sample = np.maximum(received[f] - latency[f], now - 2.0 * latency[f] - max_age)
            times, commands = history.ordered()
            pf, vf = predict(enu_p[f], enu_v[f], t_sample, now + latency[f], latency[f], times, commands,
                             velocity_lag=ctl.velocity_lag, step=1.0 / float(ctl.rate_hz))
            known = np.isfinite(pf).all(axis=1)
            ahead[f] = np.where(known[:, None], self.mission.from_enu(pf + vf * lead), ahead[f])
        return p, age, ahead

    def _latencies(self, fleet: FleetViews) -> np.ndarray:
        """One-way latency (s) assumed for each vehicle's link ``(N,)``: the mission's, or half its round trip."""
        lat = self.mission.control.latency
        if lat == "auto":
            rt = fleet.round_trip
            return np.where(np.isfinite(rt), 0.5 * rt, 0.0)
        return np.full(len(fleet), float(lat))

    def _measure(self, p: np.ndarray, stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """β_ij for every follower edge, from the bearing sensor (sensor.py)."""
        b = self.sensor.measure(p, stamps)
        if b.all_valid:
            return b.beta, b.stamp
        # An undefined bearing (coincident ends, unknown position) is stamped -inf by the
        # sensor, so its follower's command is stale and the fleet holds.
        return np.where(b.valid[:, None], b.beta, np.nan), b.stamp

    def _problems(self, now: float, views: Mapping[int, VehicleView],
                  command_stamp: np.ndarray) -> list[tuple[int, str]]:
        """``command_stamp`` ``(N_f,)``: the stamp of each follower's latest command (-inf: none)."""
        timeout = self.mission.control.link_timeout
        out: list[tuple[int, str]] = []
        fleet = FleetViews.of(views, self.agent_ids)
        age = now - fleet.received_at  # NaN: never received
        offboard, disarmed = fleet.offboard, fleet.disarmed
        flagged = ~fleet.connected | ~(age <= timeout) | ~offboard | disarmed
        for k in np.flatnonzero(flagged).tolist():  # the first reason of each, in agent order
            agent = fleet.agents[k]
            if not fleet.connected[k]:
                out.append((agent, "link lost"))
            elif not age[k] <= timeout:
                out.append((agent, f"telemetry stale ({math.inf if math.isnan(age[k]) else age[k]:.2f} s old)"))
            elif not offboard[k]:
                out.append((agent, f"left OFFBOARD (mode {fleet.mode[k]})"))
            else:  # e.g. rebooted on the ground: never re-armed mid-mission
                out.append((agent, "disarmed"))
        if not out:
            # Checked while paused too: a silent controller must keep the fleet holding
            # (and run out the grace period), not flap between pause and resume.
            nl = self.geometry.n_leaders
            # Another coordinator's followers are watched by that coordinator (their stamps are NaN).
            for k in np.flatnonzero(now - command_stamp > timeout).tolist():
                out.append((self.vehicles[nl + k].agent, "controller command stale"))
        return out

    def rehearse(self, now: float, views: Mapping[int, VehicleView]) -> None:
        """Run a forming tick's arithmetic on ``views`` at ``now`` and throw it away.

        It changes nothing. The daemon calls it just before each tick: on this VM a tick's
        numpy and Python run 2-10x slower when nothing has run them for the 17 ms since the
        last tick, and the real tick then finds them warm (Daemon, ``rehearse_lead``).
        Only the pure parts: positions, bearings, the law (when the bus computes it in
        this process, :meth:`BusControllers.rehearse_rows`), saturation, the checks and
        the formation error."""
        if self.phase is not Phase.FORMING:
            return
        ctl = self.mission.control
        geo = self.geometry
        views = FleetViews.of(views, self.agent_ids)
        p, age, ahead = self._positions(views, now)
        beta, edge_stamp = self._measure(ahead, now - np.maximum(age - 2.0 / float(ctl.rate_hz), 0.0))
        rehearse_rows = getattr(self.bus, "rehearse_rows", None)
        if self._row_bus and self._owns_all and rehearse_rows is not None:
            u = rehearse_rows(beta, self.mission_time(now))
            if u is not None:
                saturate(u, ctl.max_speed)
        self._problems(now, views, np.full(geo.n_followers, now))
        formation.formation_error(p, geo.p_star, geo.n_leaders)

    def _step_forming(self, now: float, views: Mapping[int, VehicleView]) -> list[Action]:
        ctl = self.mission.control
        geo = self.geometry
        t = self.mission_time(now)
        views = FleetViews.of(views, self.agent_ids)  # the arrays once; the helpers below share them
        p, age, ahead = self._positions(views, now)
        # The measured positions are extrapolated to `now` over up to two periods of age, so a
        # bearing is stamped `now` minus only the age left uncompensated (a stalled stream).
        stamps = now - np.maximum(age - 2.0 / float(ctl.rate_hz), 0.0)
        beta, edge_stamp = self._measure(ahead, stamps)
        u, command_stamp = self._controllers(beta, edge_stamp, t, now)
        problems = self._problems(now, views, command_stamp)
        problems += self.safety.problems(p, views.link_quality)
        actions: list[Action] = []
        if problems:
            if self.phase is Phase.FORMING:
                self.paused_since = now
                self.pause_culprits = tuple(a for a, _ in problems)
                self.pause_reason = "; ".join(f"agent {a}: {why}" for a, why in problems)
                self._note(f"fleet holds: {self.pause_reason}")
                self._set_phase(Phase.PAUSED, now)
                for v in self.vehicles[geo.n_leaders:]:
                    v.hold_point = self._last_or_start(v)
                self._fence_hold_points()
            else:
                self.pause_reason = "; ".join(f"agent {a}: {why}" for a, why in problems)
            assert self.paused_since is not None
            if now - self.paused_since > ctl.grace:
                return self._end(now, EXIT_LOST, f"{self.pause_reason} (not back within the "
                                 f"{ctl.grace:g} s grace period)")
            # A vehicle back from a lost link may have failed over to Hold: re-enter OFFBOARD.
            for a, why in problems:
                w = views.get(a, VehicleView())
                if why.startswith("left OFFBOARD") and a in self.pause_culprits and self._fresh(w, now):
                    v = self.by_id[a]
                    if v.offboard_sent_at is None or now - v.offboard_sent_at >= self.config.offboard_retry:
                        v.offboard_sent_at = now
                        actions.append(RequestOffboard(a))
        elif self.phase is Phase.PAUSED:
            self._note(f"resumed after {now - (self.paused_since or now):.2f} s ({self.pause_reason})")
            self._set_phase(Phase.FORMING, now)
            self.paused_since = None
            self.pause_culprits = ()
            for v in self.vehicles:
                v.hold_point = None
        sent = np.zeros((geo.n_followers, geo.d))
        if self.phase is Phase.FORMING:
            nl = geo.n_leaders
            # A command computed from bearings more than a few periods old is not flown (it
            # would steer from where the fleet was): that follower gets zero velocity this tick.
            # Only staleness beyond control.link_timeout holds the fleet (see _problems).
            fresh = now - command_stamp <= self.command_max_age
            if fresh.all():
                sent = u
            else:
                sent = np.where(fresh[:, None], u, 0.0)
                # -inf: no command yet; NaN: another coordinator's follower, nothing is sent to it from here.
                self.stale_commands += int((np.isfinite(command_stamp) & ~fresh).sum())
            sent = saturate(sent, ctl.max_speed)  # ||u_i|| <= max_speed; non-finite rows become 0
            if ctl.integral > 0:
                # A stale follower flies nothing, its integral term included (which it keeps).
                sent = np.where(fresh[:, None], self._integrate(sent), 0.0)
            if self.safety.fence.active:
                sent = self._fence_velocities(sent)
        else:
            self._integral[:] = 0.0  # holding: nothing accumulates across a pause
        nl, d = geo.n_leaders, geo.d
        # A 2D formation flies level: vz = 0 (the position loop keeps the altitude).
        flown = np.zeros((geo.n_followers, 3))
        flown[:, :d] = sent
        paused = self.phase is Phase.PAUSED
        for v in self.vehicles[:nl]:
            actions.append(SendPosition(v.agent, v.target))
        if paused:
            for v in self.vehicles[nl:]:
                actions.append(SendPosition(v.agent, v.hold_point if v.hold_point is not None else v.start))
        else:
            actions.append(SendVelocities(self._follower_agents, flown))
        if self._history is not None:
            self._history.record(now, None if paused else flown)
        self._record(now, t, p, age, beta, sent, now - command_stamp)
        return actions + self._check_end(now, t)

    def _controllers(self, beta: np.ndarray, edge_stamp: np.ndarray, t: float, now: float
                     ) -> tuple[np.ndarray, np.ndarray]:
        """Hand every owned follower its bearings; its latest command u ``(N_f, d)`` and the
        command's stamp ``(N_f,)`` back (-inf: no command yet; NaN: a follower not owned here)."""
        geo = self.geometry
        if self._row_bus:  # the bus speaks arrays (BusControllers, batched)
            publish_rows = self.bus.publish_rows  # type: ignore[attr-defined]
            if self._owns_all:
                return publish_rows(beta, edge_stamp, t, now)
            u_own, stamp_own = publish_rows(beta[self._own_edges], edge_stamp[self._own_edges], t, now)
            u = np.zeros((geo.n_followers, geo.d))
            stamp = np.full(geo.n_followers, np.nan)  # NaN: another coordinator's follower
            u[self._own_followers], stamp[self._own_followers] = u_own, stamp_own
            return u, stamp
        self.bus.publish(follower_bearings(self.ids, self.pairs, beta, edge_stamp, t, self._slices), now)
        commands = self.bus.commands(now)
        u = np.zeros((geo.n_followers, geo.d))
        stamp = np.full(geo.n_followers, np.nan)
        nl = geo.n_leaders
        for v in self.vehicles[nl:]:
            if v.agent not in self.owned:
                continue
            c = commands.get(v.agent)
            if c is None:
                stamp[v.index - nl] = -np.inf
            else:
                u[v.index - nl] = c.velocity
                stamp[v.index - nl] = c.stamp
        return u, stamp

    def _integrate(self, sent: np.ndarray) -> np.ndarray:
        """``control.integral``: commands ``(N_f, d)`` plus k_I times their running integral."""
        ctl = self.mission.control
        k_i = float(ctl.integral)
        self._integral += sent / float(ctl.rate_hz)
        # Anti-windup: the integral term never asks more than half the speed limit.
        self._integral = saturate(self._integral, 0.5 * float(ctl.max_speed) / k_i)
        return saturate(sent + k_i * self._integral, ctl.max_speed)

    def _fence_velocities(self, sent: np.ndarray) -> np.ndarray:
        """Followers' velocities ``(N_f, d)`` clipped so that each stays inside the geofence."""
        geo = self.geometry
        followers = self.vehicles[geo.n_leaders:]
        p = self._last_position[geo.n_leaders:].copy()
        u = np.zeros((len(followers), 3))
        u[:, :geo.d] = sent
        u, notes = self.safety.fence_velocities([v.agent for v in followers], p, u)
        for text in notes:
            self._note(text)
        return u[:, :geo.d]

    def _fence_hold_points(self) -> None:
        """Hold points (where a paused follower stops) moved inside the geofence."""
        followers = [v for v in self.vehicles[self.geometry.n_leaders:] if v.hold_point is not None]
        if not followers or not self.safety.fence.active:
            return
        q, notes = self.safety.fence_points([v.agent for v in followers],
                                            np.array([v.hold_point for v in followers]))
        for v, row in zip(followers, q, strict=True):
            v.hold_point = row
        for text in notes:
            self._note(text)

    def _record(self, now: float, t: float, p: np.ndarray, age: np.ndarray, beta: np.ndarray,
                sent: np.ndarray, command_age: np.ndarray) -> None:
        self.settle()
        geo = self.geometry
        xi_norm, xi = formation.formation_error(p, geo.p_star, geo.n_leaders)
        xi_norm_f = float(xi_norm)
        s = self.stats
        s.t.append(t)
        s.xi_norm.append(xi_norm_f)
        s.xi.append(xi)
        if np.isfinite(p).all():
            self._unsettled = p  # its min distance is taken in settle(), off the tick's critical path
        if sent.size:
            self._unsettled_sent = sent  # its largest norm is taken in settle(), too
        self.last_report = TickReport(now, t, self.phase, p, age, beta, sent, xi, xi_norm_f, command_age)
        tol = self.mission.control.tolerance
        if math.isfinite(xi_norm_f) and xi_norm_f < tol:
            if self.below_since is None:
                self.below_since = t
        else:
            self.below_since = None

    def settle(self) -> None:
        """Finish the last tick's statistics (the closest pair of agents: ~0.15-0.6 ms at 300).

        Nothing the tick sends depends on them, so the daemon calls this once the tick's
        setpoints are on the wire; the next tick and :meth:`summary` call it too."""
        p, sent = self._unsettled, self._unsettled_sent
        s = self.stats
        if p is not None:
            self._unsettled = None
            s.min_distance = min(s.min_distance, float(formation.min_distance(p)))
        if sent is not None:
            self._unsettled_sent = None
            s.max_command = max(s.max_command, float(np.linalg.norm(sent, axis=1).max()))

    def _check_end(self, now: float, t: float) -> list[Action]:
        ctl = self.mission.control
        if self.until is not None and t >= self.until - 1e-9:
            return self._end(now, EXIT_DONE, f"--until {self.until:g} s reached")
        if (ctl.settle_time is not None and self.below_since is not None
                and t - self.below_since >= ctl.settle_time):
            return self._end(now, EXIT_DONE, f"formation held below {ctl.tolerance:g} m for "
                             f"{ctl.settle_time:g} s")
        return []

    def _step_ending(self, now: float, views: Mapping[int, VehicleView]) -> list[Action]:
        actions: list[Action] = []
        waiting = []
        for v in self.vehicles:
            w = views.get(v.agent, VehicleView())
            actions.append(SendPosition(v.agent, v.hold_point if v.hold_point is not None else v.start))
            if self._fresh(w, now) and w.mode != "HOLD":
                waiting.append(v.agent)
        assert self.ending_since is not None
        if not waiting or now - self.ending_since > self.config.hold_timeout:
            if waiting:
                self._note(f"agent(s) {', '.join(map(str, waiting))} did not report Hold within "
                           f"{self.config.hold_timeout:g} s")
            code, reason = self.exit_code or 0, self.reason
            if self.stale_commands:
                self._note(f"{self.stale_commands} follower command(s) were too old to fly "
                           f"(> {self.command_max_age * 1e3:.0f} ms): zero velocity sent instead")
            self.phase = Phase.DONE
            self._note(f"done: exit {code}: {reason}")
            return actions + [Finished(code, reason)]
        # Re-send Hold to those not there yet, once a second.
        for a in waiting:
            v = self.by_id[a]
            if v.hold_sent_at is None or now - v.hold_sent_at >= 1.0:
                v.hold_sent_at = now
                actions.append(RequestHold(a))
        return actions

    # ------------------------------------------------------------------ results

    def summary(self, now: float | None = None) -> Summary:
        self.settle()
        s = self.stats
        tol = self.mission.control.tolerance
        converged = None
        if s.xi_norm:
            x = np.asarray(s.xi_norm)
            above = np.flatnonzero(~(x < tol))
            if above.size == 0:
                converged = s.t[0]
            elif above[-1] + 1 < len(x):
                converged = s.t[above[-1] + 1]
        final = s.xi_norm[-1] if s.xi_norm else None
        return Summary(
            mission=self.mission.name,
            law=self.law_name,
            t_end=s.t[-1] if s.t else 0.0,
            formation_error=None if final is None or not math.isfinite(final) else final,
            max_follower_error=(float(np.max(s.xi[-1])) if s.xi and np.isfinite(s.xi[-1]).all() else None),
            converged_at=converged,
            min_distance=None if not math.isfinite(s.min_distance) else s.min_distance,
            max_command=s.max_command,
            exit_code=self.exit_code if self.exit_code is not None else 0,
            reason=self.reason,
        )


# --------------------------------------------------------------------------- the asyncio shell


@dataclass(slots=True)
class DaemonStats:
    """What the benchmark reads: per tick, the cost and the freshness of the loop."""

    ticks: int = 0
    rehearsals: int = 0  # ticks rehearsed before they ran (Daemon.rehearse_lead)
    rehearsals_skipped: int = 0  # forming ticks not rehearsed: the loop woke too late for it
    overruns: int = 0  # ticks that ended after the next was due (missed ticks are skipped)
    tick_to_wire: list[float] = field(default_factory=list)  # wall s from tick start to last sendto
    # The same ticks split: wall s in views + step, in _execute (packing), in the sends.
    tick_parts: list[tuple[float, float, float]] = field(default_factory=list)
    # The same ticks' start after their due time (clock s): sleeping late, or a loop kept busy.
    tick_lateness: list[float] = field(default_factory=list)
    telemetry_age: list[float] = field(default_factory=list)  # clock s, per vehicle, at compute time
    setpoints: int = 0
    started_wall: float = 0.0
    forming_wall: float | None = None
    ended_wall: float = 0.0
    forming_ticks: int = 0  # ticks that ran the law
    forming_setpoints: int = 0
    forming_cpu: float | None = None  # process CPU seconds when forming began
    ended_cpu: float = 0.0
    step_s: float = 0.0  # wall s inside Coordinator.step (sensor, controllers, law) while forming
    execute_s: float = 0.0  # wall s packing setpoints (codec) while forming
    flush_s: float = 0.0  # wall s in sendto while forming
    gc_collections: list[int] = field(default_factory=list)  # per generation, between ticks (garbage.py)
    gc_s: float = 0.0  # wall s in those collections


#: How many phases of the second the daemon's links' periodic traffic is spread over.
PERIODIC_GROUPS: Final = 10
#: How long before a tick ``run`` rehearses it (s, wall): the rehearsal takes ~1.5 ms at 300 vehicles.
REHEARSE_LEAD: Final = 0.002
#: The fleet size from which ``run`` rehearses its ticks by default (Daemon ``rehearse_lead="auto"``).
REHEARSE_FROM: Final = 150


def telemetry_rate(rate_hz: float, n_vehicles: int, budget: float = 600.0) -> float:
    """LOCAL_POSITION_NED rate to request per vehicle, Hz.

    At least the control rate (and PX4's usual 50 Hz); for small fleets faster, up to
    250 Hz, while the whole fleet stays under ``budget`` messages/s: a position that is
    on average half a telemetry period old at the tick is a delay inside the loop, and
    the sampled loop of (51) is sensitive to every millisecond of it.
    """
    return float(min(max(250.0, rate_hz), max(rate_hz, 50.0, budget / max(1, n_vehicles))))


class Daemon:
    """The coordinator over real UDP: one :class:`FleetTransport`, one tick task.

    All logic is in :class:`Coordinator`; this class turns link state into
    :class:`VehicleView`, link events into notices, actions into link calls,
    and sleeps until the next tick. Its clock is ``speed × loop.time()``
    (``vehicle-sim --speed`` runs the same clock), so every rate, timeout and
    grace period of the mission is in simulated seconds.
    """

    def __init__(self, mission: Mission, *, until: float | None = None, speed: float = 1.0,
                 bus: ControllerBus | None = None, config: SequenceConfig | None = None,
                 view: object | None = None, tlog: object | None = None, recorder: object | None = None,
                 keep_stats: bool = False, owned: Collection[int] | None = None,
                 rehearse_lead: float | Literal["auto"] | None = "auto") -> None:
        """``owned``: fly only these agents' links (``run --owns``); the others' states come
        from their coordinators over the bus (peers.py), which needs ``bus.session``.
        ``rehearse_lead``: this many seconds (wall) before each forming tick, run the tick's
        arithmetic once on the latest telemetry and discard it (Coordinator.rehearse), so the
        tick itself runs on warm caches; None: never; "auto": :data:`REHEARSE_LEAD` for a fleet
        of :data:`REHEARSE_FROM` links or more, else never; never with peers (``owned``). It
        costs about one warm tick of CPU per tick (~10 % of the coordinator's CPU at 100
        vehicles here) and takes 40-50 % off the Python part of the tick's latency; below ~150
        vehicles that part is under a millisecond, so the CPU is not spent there unless asked."""
        self.mission = mission
        self.speed = float(speed)
        self.bus = bus if bus is not None else EmbeddedControllers(make_controllers(mission))
        if config is None:
            # Waiting for vehicles is waiting for processes to start: give them 10 s of wall time.
            config = SequenceConfig(discovery_timeout=10.0 * max(1.0, self.speed))
        self.coord = Coordinator(mission, self.bus, until=until, config=config, owned=owned)
        owned_ids = self.coord.owned
        self.peers: PeerBus | None = None
        self._own_rows: np.ndarray | None = None  # rows of our links in the whole fleet's views
        if len(owned_ids) < len(mission.agents):
            session = getattr(self.bus, "session", None)
            if session is None:
                raise ValueError("--owns needs the zenoh bus (its peers publish their vehicles there)")
            remote = [int(a.id) for a in mission.agents if int(a.id) not in owned_ids]
            self.peers = PeerBus(session, mission.bus.prefix, sorted(owned_ids),
                                 PeerVehicles(remote, speed=self.speed, link_timeout=mission.control.link_timeout))
        self.view = view
        self.tlog = tlog
        self.recorder = recorder
        self.keep_stats = keep_stats
        if rehearse_lead == "auto":
            rehearse_lead = REHEARSE_LEAD if len(owned_ids) >= REHEARSE_FROM else None
        elif rehearse_lead is not None and not (isinstance(rehearse_lead, (int, float))
                                                and math.isfinite(rehearse_lead) and rehearse_lead > 0):
            raise ValueError(f"rehearse_lead must be a positive number of seconds or None, got {rehearse_lead}")
        # With peers, views() drains their bus, so a rehearsal would not be pure: none.
        self.rehearse_lead = rehearse_lead if self.peers is None else None
        self.stats = DaemonStats()
        self._pending: list[Action] = []
        self._finished: Finished | None = None
        self._wake: object | None = None
        ctl = mission.control
        rate = telemetry_rate(float(ctl.rate_hz), len(mission.agents))
        # MAVLink 2 signing when the mission names a key (SigningError, a ValueError, if it is bad).
        self.signing = mission_signing(mission)
        wall = time.time()
        mine = [a for a in mission.agents if int(a.id) in owned_ids]
        # The links' heartbeats and timesync requests in PERIODIC_GROUPS groups spread over the
        # second (VehicleLink.phase): 300 links on one grid held the loop 15-20 ms once a second,
        # and every link on a phase of its own woke the loop 600 times a second (~0.09 of a core).
        self.links = {
            int(a.id): VehicleLink(int(a.id), mission.sysid(a.id), link_timeout=ctl.link_timeout,
                                   position_rate_hz=rate, quiet_streams=UNREAD_STREAMS, position_events=False,
                                   phase=(k % PERIODIC_GROUPS) / PERIODIC_GROUPS,
                                   **link_signing(self.signing, int(a.id), wall_time=wall))
            for k, a in enumerate(mine)
        }
        # What each tick reads, kept by the links as it arrives (telemetry.py), row k = link k.
        self.telemetry = TelemetryTable(tuple(self.links))
        for k, link in enumerate(self.links.values()):
            link.attach(self.telemetry, k)
        self._setpoints = FleetSetpoints(list(self.links.values()))
        self._setpoint_rows = {a: k for k, a in enumerate(self.links)}
        self._batch_rows: dict[tuple[int, ...], np.ndarray] = {}  # SendVelocities.agents -> link rows
        self._wire: Wire | None = None  # the links' sockets in row order, once the transport runs
        self.transport = FleetTransport(
            self.links, {a: mission.endpoint(a) for a in self.links},
            on_event=self._on_event, on_datagram=self._on_datagram if tlog is not None else None,
            speed=self.speed)

    # ------------------------------------------------------------------ callbacks (sync)

    def _on_datagram(self, direction: str, agent: int, data: bytes, now: float) -> None:
        self.tlog.write(data)  # type: ignore[union-attr]

    def _on_event(self, agent: int, event: Event) -> None:
        if type(event) is PositionReceived:  # 50 per vehicle per second: the views read the link
            return
        now = self.transport.now()
        coord = self.coord
        if isinstance(event, WrongSysid):
            self._pending += coord.wrong_sysid(agent, event.sysid, now)
        elif isinstance(event, CommandFailed):
            self._pending += coord.command_failed(agent, event.name, event.result_name, event.message, now)
        elif isinstance(event, LinkLost):
            coord._note(f"agent {agent}: link lost (silent for {event.silent_for:.2f} s)")
        elif isinstance(event, LinkRestored):
            coord._note(f"agent {agent}: link restored")
        elif isinstance(event, Rebooted):
            coord._note(f"agent {agent}: vehicle rebooted (time_boot_ms {event.old_boot_ms} -> "
                        f"{event.new_boot_ms}): position stream requested again; the fleet holds until it "
                        "is back in OFFBOARD and armed, or the grace period ends the run")
        elif isinstance(event, StatusText):
            coord._note(f"agent {agent} says: {event.text}")
        elif isinstance(event, StatusChanged) and event.old is not None and event.old.mode != event.new.mode:
            coord._note(f"agent {agent}: mode {event.old.mode} -> {event.new.mode}")
        elif (notice := security_notice(agent, event)) is not None:  # address conflicts, signing drops
            coord._note(notice)

    def interrupt(self, why: str) -> None:
        """SIGINT/SIGTERM (from the signal handler): every vehicle to Hold, exit 130."""
        self._pending += self.coord.interrupt(self.transport.now(), why)

    # ------------------------------------------------------------------ the loop

    def views(self) -> FleetViews:
        table = self.telemetry
        # The links wrote their rows as telemetry arrived: here a few array copies, the
        # positions and velocities NED -> ENU at once (frames.py's swap, for the fleet).
        state = table.state
        enu = state[:, _NED_TO_ENU_COLUMNS]  # a copy: the table moves on as datagrams arrive
        enu[:, 2] *= -1.0
        enu[:, 5] *= -1.0
        fleet = FleetViews(
            table.agents, connected=table.connected.copy(), position=enu[:, :3], velocity=enu[:, 3:],
            received_at=state[:, 6].copy(), mode=table.mode, armed=table.armed, landed=table.landed,
            link_quality=table.quality.copy(), round_trip=table.round_trip.copy(), index=table.index,
            offboard=table.offboard.copy(), disarmed=table.disarmed.copy())
        if self.peers is None:
            return fleet
        # The whole fleet in the coordinator's order: our links' rows, then the peers' states.
        self.peers.drain()
        agents = self.coord.agent_ids
        whole = FleetViews.unknown(agents)
        rows = self._own_rows
        if rows is None:
            where = {a: k for k, a in enumerate(agents)}
            rows = self._own_rows = np.array([where[a] for a in fleet.agents], dtype=np.intp)
        for name in ("connected", "position", "velocity", "received_at", "link_quality", "round_trip"):
            getattr(whole, name)[rows] = getattr(fleet, name)
        for k, r in enumerate(rows.tolist()):
            whole.mode[r], whole.armed[r], whole.landed[r] = fleet.mode[k], fleet.armed[k], fleet.landed[k]
        self.peers.peers.fill(whole, self.transport.now(), time.time())
        return whole

    def _execute(self, actions: list[Action], now: float) -> None:
        links = self.links
        # The tick's velocity setpoints (one per follower while forming) ENU -> NED and packed at
        # once; each vehicle's setpoint is queued before any command of the same tick.
        rows_parts: list[np.ndarray] = []
        enu_parts: list[np.ndarray] = []
        for a in actions:  # a SendVelocity is a batch of one
            if type(a) is SendVelocities:
                agents, velocity = a.agents, a.velocity
            elif type(a) is SendVelocity:
                agents, velocity = (a.agent,), a.velocity
            else:
                continue
            rows = self._batch_rows.get(agents)
            if rows is None:  # the same followers tick after tick: looked up once
                row_of = self._setpoint_rows
                rows = self._batch_rows[agents] = np.array([row_of[x] for x in agents], dtype=np.intp)
            rows_parts.append(rows)
            enu_parts.append(np.asarray(velocity, dtype=float).reshape(-1, 3))
        if rows_parts:
            rows = rows_parts[0] if len(rows_parts) == 1 else np.concatenate(rows_parts)
            ned = enu_to_ned(enu_parts[0] if len(enu_parts) == 1 else np.concatenate(enu_parts))
            wire = self._wire
            if wire is None:  # no sockets (not running): queued on the links
                refused = self._setpoints.set_velocity_ned(rows, ned, now)
            else:  # straight onto the sockets; the links' counters after the wire (run)
                packed, frames, refused = self._setpoints.pack_velocity_ned(rows, ned, now)
                wire.send(packed.tolist(), frames)
            self.stats.setpoints += len(rows) - len(refused)
            for exc in refused:  # the coordinator never builds one; belt and braces
                self.coord._note(f"warning: {exc}")
        for a in actions:
            if type(a) is SendVelocity or type(a) is SendVelocities:
                continue
            if isinstance(a, Finished):
                self._finished = a
                continue
            link = links[a.agent]
            try:
                if isinstance(a, SendPosition):
                    link.set_position_ned(enu_to_ned(a.position), now)
                    self.stats.setpoints += 1
                elif isinstance(a, Arm):
                    link.arm(now)
                elif isinstance(a, RequestOffboard):
                    link.set_mode_offboard(now)
                elif isinstance(a, RequestHold):
                    link.set_mode_hold(now)
            except NonFiniteSetpoint as exc:  # the coordinator never builds one; belt and braces
                self.coord._note(f"warning: {exc}")

    def _rehearse(self, now: float) -> None:
        """The coming tick's work, done once and discarded (see ``rehearse_lead``)."""
        self.coord.rehearse(now, self.views())

    def _drain_events(self) -> None:
        view = self.view
        for text in self.coord.drain_events():
            if view is not None:
                view.event(text)  # type: ignore[attr-defined]

    async def run(self) -> Summary:
        import asyncio  # noqa: PLC0415
        import signal  # noqa: PLC0415
        import time  # noqa: PLC0415

        loop = asyncio.get_running_loop()
        await self.transport.start()
        self._wire = self.transport.wire(list(self.links))
        installed = []
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, self.interrupt, sig.name)
                installed.append(sig)
            except (NotImplementedError, RuntimeError):  # not the main thread
                pass
        view = self.view
        if view is not None:
            view.start()  # type: ignore[attr-defined]
        period = 1.0 / float(self.mission.control.rate_hz)
        clock = self.transport.now
        coord = self.coord
        stats = self.stats
        stats.started_wall = time.perf_counter()
        next_tick = clock()
        garbage = TickCollector()
        try:
            with garbage:
                while self._finished is None:
                    t0 = time.perf_counter()
                    now = clock()
                    views = self.views()
                    actions = self._pending + coord.step(now, views)
                    self._pending = []
                    if self.peers is not None:
                        self.peers.publish(views, now)
                    t1 = time.perf_counter()
                    self._execute(actions, now)
                    t2 = time.perf_counter()
                    self.transport.send_all()
                    t3 = time.perf_counter()
                    self.transport.arm_all()  # the tick's commands' retry timers, after the wire
                    self._setpoints.settle()  # and the links' counters
                    report = coord.last_report
                    if self.recorder is not None and report is not None and report.now == now:
                        self.recorder.add(report)  # type: ignore[attr-defined]
                    if report is not None and report.now == now:
                        if stats.forming_wall is None:
                            stats.forming_wall = t0
                            stats.forming_cpu = time.process_time()
                        stats.forming_ticks += 1
                        stats.forming_setpoints += sum(len(a.agents) if type(a) is SendVelocities else
                                                       isinstance(a, (SendPosition, SendVelocity)) for a in actions)
                        if self.keep_stats:
                            stats.tick_to_wire.append(t3 - t0)
                            stats.tick_parts.append((t1 - t0, t2 - t1, t3 - t2))
                            stats.tick_lateness.append(now - next_tick)
                            stats.step_s += t1 - t0
                            stats.execute_s += t2 - t1
                            stats.flush_s += t3 - t2
                            received = views.received_at
                            stats.telemetry_age.extend((now - received[np.isfinite(received)]).tolist())
                    if view is not None:
                        view.update(coord, views, now)  # type: ignore[attr-defined]
                    self._drain_events()
                    coord.settle()  # the tick's setpoints are on the wire: its statistics now
                    garbage.after_tick()  # and the garbage, not inside the tick
                    stats.ticks += 1
                    next_tick += period
                    late = clock() - next_tick
                    if late > 0.0:
                        # Behind schedule: skip the ticks already missed rather than bursting them
                        # out back to back (a burst is a wrong sample time for the law, and floods
                        # the vehicles); stay on the period grid.
                        stats.overruns += 1
                        next_tick += period * math.ceil(late / period)
                    lead = self.rehearse_lead
                    if lead is not None and coord.phase is Phase.FORMING:
                        wait = (next_tick - clock()) / self.speed - lead
                        if wait > 0.0:
                            await asyncio.sleep(wait)
                        # Not when woken late (a busy loop, a stalled host): then the tick goes first.
                        if wait > 0.0 and (next_tick - clock()) / self.speed > 0.25 * lead:
                            try:
                                self._rehearse(next_tick)
                                stats.rehearsals += 1
                            except Exception as exc:  # an optimisation: never worth a flight
                                self.rehearse_lead = None
                                coord._note(f"warning: tick rehearsal off ({type(exc).__name__}: {exc})")
                        else:
                            stats.rehearsals_skipped += 1
                    await asyncio.sleep(max(0.0, (next_tick - clock()) / self.speed))
            # Give the final Hold commands a moment to be acknowledged on the wire.
            self.transport.flush_all()
            await asyncio.sleep(0.02)
        finally:
            stats.gc_collections = list(garbage.collections)
            stats.gc_s = garbage.seconds
            stats.ended_wall = time.perf_counter()
            stats.ended_cpu = time.process_time()
            for sig in installed:
                loop.remove_signal_handler(sig)
            self._drain_events()
            if view is not None:
                view.stop()  # type: ignore[attr-defined]
            self._setpoints.settle()
            self._wire = None
            self.transport.close()
            if self.peers is not None:
                self.peers.close()
        return coord.summary()
