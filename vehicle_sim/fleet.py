"""Every vehicle of a mission, in memory: physics plus one PX4 personality each, without I/O.

:class:`SimFleet` is what ``vehicle-sim`` runs behind its sockets, and what in-memory tests
pair with a link session (h11 ``ConnectionPair`` style)::

    fleet = SimFleet(mission, spawn="ground", seed=1)
    fleet.receive(agent_id, datagram, now)        # a datagram from the coordinator
    fleet.advance(now)                             # physics in fixed steps up to now
    for agent_id, data in fleet.datagrams_to_send(now):
        ...                                        # datagrams toward agent_id's endpoint
    fleet.next_timer()                             # when to call datagrams_to_send again

Time is simulation time in seconds from 0 (boot). Physics runs at ``physics_hz`` on a fixed
step; the autopilots' position controllers are evaluated for all vehicles at once, every
step, from the demands each :class:`~vehicle_sim.px4.vehicle.Px4Vehicle` writes.

Spawn: ``"ground"`` (default) boots each vehicle as PX4 SITL does (``init.d-posix/rcS``,
``Commander.cpp``): on the ground (z = 0), disarmed, in Hold, at its point of the mission's
``simulation.spawn_layout`` ("start": below its agent's start point; "row": along east from
the origin, ``spawn_spacing`` apart, in PX4 instance order). Its estimator's local origin is
that spawn point (``EKF2.cpp``: the first global position), so LOCAL_POSITION_NED is about it,
unless ``vehicles.frame`` is "shared" (one SIH home, motion capture): then every vehicle's
origin is the mission ``origin``. ``warmup`` seconds pass before the estimator has its origin
(arming refused until then). ``"air"`` is the fast option kept from before: each vehicle
hovers armed in Hold at its start (followers at ``initial``, leaders at ``target``, at the
mission altitude in 2D), estimator ready, its local frame the mission frame.

``warmup`` defaults to 0 here (in-memory runs drive explicit times); ``vehicle-sim``'s own
default is PX4's few seconds (``--warmup``). The physics' frame is always the mission
frame (ENU about ``origin``); GLOBAL_POSITION_INT is the true geodetic position.

Impairments (loss/latency/jitter/duplication) apply to both directions of every link when
given; delayed datagrams wait inside the fleet until they are due.
"""

from __future__ import annotations

import atexit
import heapq
import json
import math
import sys
from collections.abc import Callable, Collection, Mapping
from pathlib import Path
from typing import Any, Final, Literal

import numpy as np
import pymap3d

from gcs_bearing.control.formation import formation_error
from gcs_bearing.mission import Mission
from vehicle_sim.dynamics import Dynamics, DynamicsParams, PositionLimits, position_control
from vehicle_sim.impair import ImpairmentSettings, LinkImpairment
from vehicle_sim.numbering import px4_sysid
from vehicle_sim.px4 import Demand, Kinematics, Px4Vehicle, Refusals, Signing
from vehicle_sim.px4.streams import DEFAULT_INTERVALS, MINIMAL_INTERVALS

__all__ = ["SimFleet", "Spawn", "StreamSet", "spawn_points", "stream_phase"]

Spawn = Literal["air", "ground"]
#: "px4": PX4's ONBOARD stream set; "minimal": the cheaper set vehicle-sim had before.
StreamSet = Literal["px4", "minimal"]
_INTERVALS = {"px4": DEFAULT_INTERVALS, "minimal": MINIMAL_INTERVALS}


def _instance(mission: Mission, agent: int) -> int:
    """PX4 SITL instance of ``agent``'s vehicle (``px4 -i``): its vehicles entry, else id - 1."""
    e = mission.vehicle_entry(agent)
    return e.instance if e is not None and e.instance is not None else agent - 1


def spawn_points(mission: Mission, spawn: Spawn = "ground") -> np.ndarray:
    """``(N, 3)`` ENU spawn points of the mission's agents (geometry order), m."""
    geo = mission.geometry()
    ids = [int(i) for i in geo.ids]
    p0 = np.array(mission.to_enu(geo.p0), dtype=float).reshape(len(ids), 3)
    if spawn == "ground":
        sim = mission.simulation
        if sim.spawn_layout == "row":  # a multi-vehicle Gazebo world: a row along east
            order = sorted(range(len(ids)), key=lambda k: (_instance(mission, ids[k]), ids[k]))
            for rank, k in enumerate(order):
                p0[k] = (rank * sim.spawn_spacing, 0.0, 0.0)
        p0[:, 2] = 0.0
    p0[:, 2] = np.maximum(p0[:, 2], 0.0)
    return p0


#: At most this much simulation time is integrated per advance() call; beyond it the
#: clock jumps (a suspended process must not spin through hours of steps), s.
MAX_CATCH_UP = 5.0


#: How many places in their periods a fleet's default streams are spread over.
STREAM_PHASE_GROUPS = 10


def stream_phase(k: int) -> float:
    """Vehicle ``k``'s place in its default streams' periods, in [0, 1).

    Real vehicles boot at different moments, so their 1 Hz streams (HEARTBEAT, SYS_STATUS…)
    are not in step; a fleet started in one process would send all of them in the same
    millisecond, a burst no real fleet makes. Groups, not a phase per vehicle: each distinct
    moment costs the fleet a wake-up and the GPS messages a geodetic conversion of the fleet
    (pymap3d, ~150 µs however many vehicles): at 300 vehicles a phase each put 5.8 % of the
    stub's samples (py-spy) in that conversion.
    """
    return (k % STREAM_PHASE_GROUPS) / STREAM_PHASE_GROUPS


#: PX4's OFFBOARD custom_mode (main mode 6), and how often the fleet checks it is in it.
OFFBOARD_MODE: Final = 6 << 16
OFFBOARD_SAMPLE: Final = 0.1  # s


class SimFleet:
    """Physics and autopilots of every agent of ``mission``.

    Parameters
    ----------
    mission : Mission
        The validated mission (its ``simulation`` section is the physics' truth).
    spawn : "air" or "ground"
        Hovering armed in Hold, or disarmed on the ground.
    seed : int, optional
        Seeds the impairment RNGs.
    impairments : ImpairmentSettings, optional
        Per-link impairments; default: the mission's ``simulation.impairments``.
    signing : Signing, optional
        MAVLink 2 signing for every vehicle's link (hook for a later issue).
    warmup : float
        Ground spawn: seconds before each estimator has its origin (0: at once).
    streams : "px4" or "minimal"
        The default stream set.
    report : str, optional
        At interpreter exit, write :meth:`report` as JSON to this path.
    no_origin : collection of int
        Agents whose estimator never gets an origin, whatever the spawn: no
        GPS_GLOBAL_ORIGIN, no global position, arming denied.
    refusals : mapping of agent to Refusals, optional
        What each of these agents will not do (arming, OFFBOARD, some parameters).
    exit_summary : bool
        At interpreter exit, print the world-frame formation error to stderr
        (``vehicle-sim`` does).
    """

    def __init__(
        self,
        mission: Mission,
        spawn: Spawn = "ground",
        seed: int | None = None,
        impairments: ImpairmentSettings | None = None,
        signing: Signing | None = None,
        *,
        warmup: float = 0.0,
        streams: StreamSet = "px4",
        report: str | None = None,
        no_origin: Collection[int] = (),
        refusals: Mapping[int, Refusals] | None = None,
        params: Mapping[str, float] | None = None,
        exit_summary: bool = False,
        vehicle_model: Literal["paper", "px4"] | None = None,
    ) -> None:
        if spawn not in ("air", "ground"):
            raise ValueError(f"spawn must be 'air' or 'ground', not {spawn!r}")
        if streams not in _INTERVALS:
            raise ValueError(f"streams must be 'px4' or 'minimal', not {streams!r}")
        if not warmup >= 0.0:
            raise ValueError(f"warmup must be >= 0, got {warmup}")
        self.mission = mission
        sim = mission.simulation
        geo = mission.geometry()
        self.ids: list[int] = [int(i) for i in geo.ids]
        self.index = {a: k for k, a in enumerate(self.ids)}
        n = len(self.ids)
        self.spawn = spawn
        p0 = spawn_points(mission, spawn)
        unknown = sorted((set(no_origin) | set(refusals or {})) - set(self.ids))
        if unknown:
            raise ValueError(f"agent(s) {', '.join(map(str, unknown))} are not in the mission")
        self._spawned_at = p0.copy()
        followers = np.array([a.role == "follower" for a in mission.agents])
        self.params = DynamicsParams(
            velocity_tau=sim.velocity_tau,
            attitude_tau=sim.attitude_tau,
            max_speed=sim.vehicle_max_speed,
            max_rate=sim.max_rate,
            physics_hz=sim.physics_hz,
            delay=sim.delay,
            dimension=mission.dimension,
            model=vehicle_model or sim.vehicle_model,
        )
        self.dynamics = Dynamics(
            self.params, geo.ids, followers, p0, drift=sim.drift(), fault=sim.actuator_fault()
        )
        self.t = 0.0  # physics clock (time of the last completed step)
        self._steps = 0
        # The autopilots' demands, one row per vehicle (Px4Vehicle writes through views).
        self.demand_velocity = np.zeros((n, 3))
        self.demand_target = p0.copy()
        self.demand_mask = np.ones((n, 3))
        self.demand_limits = np.full((n, 3), np.inf)
        self.armed = np.full(n, spawn == "air")
        self._gain = PositionLimits().gain
        #: ``(t, ‖ξ‖)`` in the world frame the last time every vehicle was in OFFBOARD.
        self.offboard_error: tuple[float, float] | None = None
        self._offboard_sampled_at = -math.inf
        self._geo_cache: tuple[int, np.ndarray] | None = None
        o = mission.origin
        world = (o.lat, o.lon, o.alt)
        own = spawn == "ground" and mission.vehicles.frame == "own_origin"
        if own:  # each estimator's origin is its spawn point (EKF2.cpp)
            lat, lon, alt = pymap3d.enu2geodetic(p0[:, 0], p0[:, 1], p0[:, 2], *world)
            origins = [
                (float(a), float(b), float(c))
                for a, b, c in zip(
                    np.atleast_1d(lat), np.atleast_1d(lon), np.atleast_1d(alt), strict=True
                )
            ]
        else:
            origins = [world] * n
        intervals = _INTERVALS[streams]
        dyn = self.dynamics
        self.vehicles: dict[int, Px4Vehicle] = {}
        for k, agent in enumerate(self.ids):
            kin = Kinematics(
                dyn.position[k], dyn.velocity[k], dyn.acceleration[k], dyn.landed[k : k + 1]
            )
            dem = Demand(
                self.demand_velocity[k],
                self.demand_target[k],
                self.demand_mask[k],
                self.demand_limits[k],
                self.armed[k : k + 1],
            )
            self.vehicles[agent] = Px4Vehicle(
                px4_sysid(mission, agent),
                kin,
                dem,
                home=origins[k],
                world_origin=world,
                armed=spawn == "air",
                now=0.0,
                geodetic=self._geodetic_for(k),
                signing=signing,
                max_yaw_rate=sim.max_rate,
                stream_phase=stream_phase(k),
                warmup=(math.inf if agent in no_origin else warmup if spawn == "ground" else 0.0),
                intervals=intervals,
                refusals=None if refusals is None else refusals.get(agent),
                params=params,
            )
        self._vehicle_list = [self.vehicles[a] for a in self.ids]
        settings = (
            impairments
            if impairments is not None
            else ImpairmentSettings(
                loss=sim.impairments.loss,
                latency=sim.impairments.latency,
                jitter=sim.impairments.jitter,
                duplicate=sim.impairments.duplicate,
            )
        )
        self.impairments = settings
        self._up: dict[int, LinkImpairment] = {}
        self._down: dict[int, LinkImpairment] = {}
        if settings.active:
            for a in self.ids:
                self._up[a] = LinkImpairment(settings, f"{seed}:{a}:to-vehicle")
                self._down[a] = LinkImpairment(settings, f"{seed}:{a}:from-vehicle")
        self._inbound: list[tuple[float, int, int, bytes]] = []  # (due, seq, agent, data)
        self._outbound: list[tuple[float, int, int, bytes]] = []
        self._seq = 0
        self._delivered: list[int] | None = None  # inside receive(): delayed datagrams it delivered
        # When each vehicle next has telemetry or a timeout due, in one lazy heap, so a call of
        # datagrams_to_send visits the vehicles that are due, not all of them: after the
        # coordinator's SET_MESSAGE_INTERVALs every vehicle streams on its own phase, and the
        # fleet wakes every ~0.5 ms. An entry is current iff it equals _wake_at[k].
        self._index = {a: k for k, a in enumerate(self.ids)}
        self._wake: list[tuple[float, int]] = []
        self._wake_at = [math.inf] * len(self.ids)
        for k in range(len(self.ids)):
            self._schedule(k)
        if report is not None or exit_summary:
            atexit.register(self._at_exit, report, exit_summary)

    # ------------------------------------------------------------------ sans-IO interface

    def receive(self, agent_id: int, data: bytes, now: float) -> bool:
        """A datagram for vehicle ``agent_id`` arrived at ``now`` (s).

        Returns True when the caller should run its flush (and re-arm its timer) now: a
        vehicle has a reply waiting (a COMMAND_ACK, a PARAM_VALUE…) or the datagram was
        delayed by the link model and is due before anything else. A setpoint on an
        unimpaired link, the common case, needs neither: it waits for the next tick."""
        if agent_id not in self.vehicles:
            raise KeyError(f"no vehicle for agent {agent_id}")
        delivered = self._delivered = []
        self.advance(now)
        vehicle = self.vehicles[agent_id]
        k = self._index[agent_id]
        link = self._up.get(agent_id)
        delayed = False
        if link is None:
            vehicle.receive_datagram(data, now)
        else:
            for due, copy in link.process(data, now):
                if due <= now:
                    vehicle.receive_datagram(copy, now)
                else:
                    self._seq += 1
                    heapq.heappush(self._inbound, (due, self._seq, agent_id, copy))
                    delayed = True
        self._delivered = None
        self._schedule(k)  # a command may have made its streams faster
        if not delivered:
            return delayed or vehicle.has_output()
        for a in delivered:
            self._schedule(self._index[a])
        return True

    def advance(self, now: float) -> None:
        """Step the physics in fixed steps up to ``now`` and deliver delayed inbound datagrams."""
        dt = self.params.dt
        if now - self.t > MAX_CATCH_UP:
            self.t = now - MAX_CATCH_UP
        inbound = self._inbound
        delivered = self._delivered
        while self.t + dt <= now + 1e-9:
            while inbound and inbound[0][0] <= self.t:
                due, _, agent, data = heapq.heappop(inbound)
                self.vehicles[agent].receive_datagram(data, due)
                if delivered is not None:
                    delivered.append(agent)
            self._step()
        while inbound and inbound[0][0] <= now:
            due, _, agent, data = heapq.heappop(inbound)
            self.vehicles[agent].receive_datagram(data, due)
            if delivered is not None:
                delivered.append(agent)
        if self.t - self._offboard_sampled_at >= OFFBOARD_SAMPLE:
            self._offboard_sampled_at = self.t
            if all(v.mode == OFFBOARD_MODE for v in self._vehicle_list):
                self.offboard_error = (self.t, self.formation_error()[0])

    def datagrams_to_send(self, now: float) -> list[tuple[int, bytes]]:
        """Datagrams due by ``now``, as ``(agent_id, bytes)`` toward that agent's endpoint."""
        self.advance(now)
        out: list[tuple[int, bytes]] = []
        vehicles = self._vehicle_list
        wake, wake_at = self._wake, self._wake_at
        due = {k for k, v in enumerate(vehicles) if v.has_output()}  # replies: no timer asked
        while wake and wake[0][0] <= now:
            t, k = heapq.heappop(wake)
            if t == wake_at[k]:
                wake_at[k] = math.inf
                due.add(k)
        ids = self.ids
        for k in sorted(due):
            vehicle = vehicles[k]
            if vehicle.has_output() or now >= vehicle.next_timer():
                agent = ids[k]
                for data in vehicle.datagrams_to_send(now):
                    out.append((agent, data))
            self._schedule(k)
        if self._down:
            ready: list[tuple[int, bytes]] = []
            for agent, data in out:
                for at, copy in self._down[agent].process(data, now):
                    if at <= now:
                        ready.append((agent, copy))
                    else:
                        self._seq += 1
                        heapq.heappush(self._outbound, (at, self._seq, agent, copy))
            while self._outbound and self._outbound[0][0] <= now:
                _, _, agent, data = heapq.heappop(self._outbound)
                ready.append((agent, data))
            out = ready
        return out

    def _schedule(self, k: int) -> None:
        """Make sure vehicle k's next timer is in the heap (an earlier one is enough: popped
        early, the vehicle is asked and rescheduled)."""
        t = self._vehicle_list[k].next_timer()
        if t < self._wake_at[k]:
            self._wake_at[k] = t
            heapq.heappush(self._wake, (t, k))

    def next_timer(self) -> float:
        """Simulation time of the next thing to do (telemetry, a timeout, a delayed datagram)."""
        wake, wake_at = self._wake, self._wake_at
        while wake and wake[0][0] != wake_at[wake[0][1]]:
            heapq.heappop(wake)  # superseded by an earlier entry
        t = wake[0][0] if wake else math.inf
        if any(v.has_output() for v in self._vehicle_list):
            t = -math.inf  # replies wait
        if self._inbound:
            t = min(t, self._inbound[0][0])
        if self._outbound:
            t = min(t, self._outbound[0][0])
        return t

    # ------------------------------------------------------------------ views

    def vehicle(self, agent_id: int) -> Px4Vehicle:
        return self.vehicles[agent_id]

    def position_enu(self, agent_id: int) -> np.ndarray:
        """Current ENU position of ``agent_id`` (a copy), m."""
        return self.dynamics.position[self.index[agent_id]].copy()

    def velocity_enu(self, agent_id: int) -> np.ndarray:
        """Current ENU velocity p' of ``agent_id`` (a copy), m/s."""
        return self.dynamics.velocity[self.index[agent_id]].copy()

    def formation_error(self) -> tuple[float, np.ndarray]:
        """``(‖ξ‖, ‖ξ_i‖ per follower)`` from the true positions in the mission (world) frame,
        against the mission's targets: :func:`gcs_bearing.control.formation.formation_error`."""
        geo = self.mission.geometry()
        p = self.mission.from_enu(self.dynamics.position)
        norm, per = formation_error(p, geo.p_star, geo.n_leaders)
        return float(norm), np.asarray(per, dtype=float)

    def report(self) -> dict[str, Any]:
        """What ``vehicle-sim --report`` writes: time, world-frame formation error, positions,
        and the error the last time every vehicle was in OFFBOARD (the end of the forming, as
        the vehicles saw it: ``offboard_t``, ``offboard_formation_error``; None if never),
        how many times each vehicle was armed (``arms``) and how far each is from where it
        spawned (``displacement``, m)."""
        norm, per = self.formation_error()
        last = self.offboard_error
        geo = self.mission.geometry()
        followers = [int(a) for a in geo.ids[geo.n_leaders :]]
        return {
            "t": self.t,
            "formation_error": norm,
            "offboard_t": None if last is None else last[0],
            "offboard_formation_error": None if last is None else last[1],
            "follower_errors": {str(a): float(e) for a, e in zip(followers, per, strict=True)},
            "positions": {
                str(a): [float(v) for v in self.dynamics.position[k]]
                for k, a in enumerate(self.ids)
            },
            "arms": {str(a): v.stats.arms for a, v in self.vehicles.items()},
            "displacement": {
                str(a): float(np.linalg.norm(self.dynamics.position[k] - self._spawned_at[k]))
                for k, a in enumerate(self.ids)
            },
        }

    def _at_exit(self, path: str | None, summary: bool) -> None:
        out = self.report()
        if summary:
            errors = out["follower_errors"]
            if len(errors) <= 10:
                per = ", ".join(f"{a}: {e:.3f}" for a, e in errors.items())
            else:
                worst = max(errors, key=errors.get)
                per = f"largest: agent {worst} {errors[worst]:.3f} m of {len(errors)} followers"
            print(
                f"vehicle-sim: formation error (mission frame, true positions) at "
                f"t={out['t']:.1f} s: {out['formation_error']:.3f} m ({per})",
                file=sys.stderr,
            )
        if path is not None:
            try:
                Path(path).write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
            except OSError as exc:
                print(f"vehicle-sim: cannot write --report {path}: {exc}", file=sys.stderr)

    def commands(self) -> np.ndarray:
        """Every autopilot's velocity demand now, ``(N, 3)`` ENU m/s (u, before faults)."""
        return position_control(
            self.dynamics.position,
            self.demand_velocity.copy(),
            self.demand_target,
            self.demand_mask,
            self._gain,
            self.demand_limits,
        )

    # ------------------------------------------------------------------ internals

    def _step(self) -> None:
        self.dynamics.step(self.t, self.commands(), self.armed)
        self._steps += 1
        self.t += self.params.dt

    def _geodetic_all(self) -> np.ndarray:
        cache = self._geo_cache
        if cache is not None and cache[0] == self._steps:
            return cache[1]
        p = self.dynamics.position
        o = self.mission.origin
        lat0, lon0, h0 = o.lat, o.lon, o.alt
        lat, lon, alt = pymap3d.enu2geodetic(p[:, 0], p[:, 1], p[:, 2], lat0, lon0, h0)
        arr = np.stack(
            [np.asarray(lat, float), np.asarray(lon, float), np.asarray(alt, float)], axis=-1
        )
        self._geo_cache = (self._steps, arr)
        return arr

    def _geodetic_for(self, k: int) -> Callable[[], tuple[float, float, float]]:
        def geodetic() -> tuple[float, float, float]:
            row = self._geodetic_all()[k]
            return float(row[0]), float(row[1]), float(row[2])

        return geodetic
