"""The coordinator over real UDP: the asyncio shell around the flight sequence.

:class:`Daemon` owns one :class:`~gcs_bearing.mavlink.transport.FleetTransport` (a socket
and a sans-IO link per vehicle) and one tick task. All decisions are the
:class:`~gcs_bearing.fleet.sequence.Coordinator`'s; the daemon turns link state into
:class:`~gcs_bearing.fleet.views.FleetViews`, link events into notices, actions into link
calls, awaits the controllers' answers between the two halves of a forming tick, and
sleeps until the next tick. Its clock is ``speed × loop.time()`` (``vehicle-sim --speed``
runs the same clock), so every rate, timeout and grace period of the mission is in
simulated seconds.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import math
import signal
import time
from collections.abc import Collection
from dataclasses import dataclass, field
from typing import Final

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.control.controllers import ControllerBus, EmbeddedControllers
from gcs_bearing.control.follower import make_controllers
from gcs_bearing.fleet.actions import (
    Action,
    Arm,
    Finished,
    RequestHold,
    RequestLand,
    RequestOffboard,
    SendPosition,
    SendVelocities,
    SendVelocity,
)
from gcs_bearing.fleet.limits import VELOCITY_LIMIT_PARAMS, VelocityLimits
from gcs_bearing.fleet.live import View
from gcs_bearing.fleet.origins import FleetFrames, Geodetic
from gcs_bearing.fleet.peers import PeerBus, PeerVehicles
from gcs_bearing.fleet.progress import SequenceConfig
from gcs_bearing.fleet.rates import DeliveredRates
from gcs_bearing.fleet.report import Summary
from gcs_bearing.fleet.sequence import Coordinator
from gcs_bearing.fleet.states import Phase
from gcs_bearing.fleet.telemetry import TelemetryTable
from gcs_bearing.fleet.views import FleetViews
from gcs_bearing.mavlink.commands import NonFiniteSetpoint
from gcs_bearing.mavlink.events import (
    CommandFailed,
    Connected,
    Event,
    LinkLost,
    LinkRestored,
    OriginReceived,
    ParamConfirmed,
    ParamRead,
    ParamRefused,
    PositionReceived,
    Rebooted,
    RoundTripMeasured,
    StatusChanged,
    StatusText,
    WrongSysid,
)
from gcs_bearing.mavlink.frames import enu_to_ned, ned_to_enu
from gcs_bearing.mavlink.link import VehicleLink
from gcs_bearing.mavlink.setpoints import FleetSetpoints
from gcs_bearing.mavlink.settings import LinkSettings
from gcs_bearing.mavlink.signing import link_signing, mission_signing
from gcs_bearing.mavlink.streams import SLOWED_STREAMS, UNREAD_STREAMS
from gcs_bearing.mavlink.transport import FleetTransport, security_notice
from gcs_bearing.mission import Mission
from gcs_bearing.records.run import RunRecorder, TlogWriter

__all__ = ["PERIODIC_GROUPS", "Daemon", "DaemonStats", "telemetry_rate"]

#: Events the telemetry table keeps and nobody else needs to hear of.
_TABLE_ONLY: Final = frozenset({PositionReceived, RoundTripMeasured, Connected})

#: How many phases of the second the daemon's links' periodic traffic is spread over.
PERIODIC_GROUPS: Final = 10


@dataclass(slots=True)
class DaemonStats:
    """What the benchmarks read: per tick, the cost and the freshness of the loop."""

    ticks: int = 0
    overruns: int = 0  # ticks that ended after the next was due (missed ticks are skipped)
    tick_to_wire: list[float] = field(default_factory=list)  # wall s from tick start to last sendto
    # The same ticks split: wall s in views + step, in packing, in the sends.
    tick_parts: list[tuple[float, float, float]] = field(default_factory=list)
    # The same ticks' start after their due time (clock s): sleeping late, or a loop kept busy.
    tick_lateness: list[float] = field(default_factory=list)
    telemetry_age: list[float] = field(
        default_factory=list
    )  # clock s, per vehicle, at compute time
    setpoints: int = 0
    started_wall: float = 0.0
    forming_wall: float | None = None
    ended_wall: float = 0.0
    forming_ticks: int = 0  # ticks that ran the law
    forming_setpoints: int = 0
    forming_cpu: float | None = None  # process CPU seconds when forming began
    ended_cpu: float = 0.0
    step_s: float = 0.0  # wall s inside the sequence (sensor, controllers, law) while forming
    execute_s: float = 0.0  # wall s packing setpoints while forming
    flush_s: float = 0.0  # wall s in sendto while forming


#: PX4's COM_OBL_RC_ACT: what it does when the offboard setpoints stop (without RC, its
#: default 0, Position, ends in Return: a climb to RTL_RETURN_ALT and a flight home).
COM_OBL_RC_ACT: Final = "COM_OBL_RC_ACT"
_OFFBOARD_LOSS: Final = {"hold": 5, "land": 4}
_PARAM_MEANING: Final = "what PX4 does when the setpoints stop: 5 Hold, 4 Land"


def offboard_loss_param(mission: Mission) -> tuple[str, float, int]:
    """The PARAM_SET that makes an offboard loss end in the mission's ``offboard_loss_action``."""
    value = _OFFBOARD_LOSS[mission.safety.offboard_loss_action]
    return COM_OBL_RC_ACT, float(value), mavlink2.MAV_PARAM_TYPE_INT32


def param_attempts(mission: Mission) -> int:
    """PARAM_SETs (one per command timeout) that span the mission's health_timeout."""
    link = LinkSettings(1, 1)  # the links' own command timeout and attempts
    return max(
        link.command_attempts, math.ceil(mission.vehicles.health_timeout / link.command_timeout)
    )


def telemetry_rate(rate_hz: float, n_vehicles: int, budget: float = 600.0) -> float:
    """LOCAL_POSITION_NED rate to request per vehicle, Hz.

    At least the control rate (and 50 Hz); for small fleets faster, up to 250 Hz, while the
    whole fleet stays under ``budget`` messages/s: a position that is on average half a
    telemetry period old at the tick is a delay inside the loop, and the sampled loop of
    (51) is sensitive to every millisecond of it.
    """
    return float(min(max(250.0, rate_hz), max(rate_hz, 50.0, budget / max(1, n_vehicles))))


class Daemon:
    """The coordinator over real UDP: one :class:`FleetTransport`, one tick task.

    ``owned``: fly only these agents' links (``run --owns``); the others' states come from
    their coordinators over the bus (:mod:`gcs_bearing.fleet.peers`), which needs a zenoh
    ``session``.
    """

    def __init__(
        self,
        mission: Mission,
        *,
        until: float | None = None,
        speed: float = 1.0,
        bus: ControllerBus | None = None,
        config: SequenceConfig | None = None,
        view: View | None = None,
        tlog: TlogWriter | None = None,
        recorder: RunRecorder | None = None,
        keep_stats: bool = False,
        owned: Collection[int] | None = None,
        session: object | None = None,
    ) -> None:
        self.mission = mission
        self.speed = float(speed)
        followers = None if owned is None else {int(a) for a in owned}
        self.bus = (
            bus
            if bus is not None
            else EmbeddedControllers(make_controllers(mission, followers=followers))
        )
        if config is None:
            # Waiting for vehicles is waiting for processes to start: give them 10 s of wall time.
            config = SequenceConfig(discovery_timeout=10.0 * max(1.0, self.speed))
        self.coord = Coordinator(mission, self.bus, until=until, config=config, owned=owned)
        owned_ids = self.coord.owned
        self.peers: PeerBus | None = None
        if len(owned_ids) < len(mission.agents):
            if session is None:
                raise ValueError(
                    "--owns needs the zenoh bus (its peers publish their vehicles there)"
                )
            remote = [int(a.id) for a in mission.agents if int(a.id) not in owned_ids]
            self.peers = PeerBus(
                session,
                mission.bus.prefix,
                sorted(owned_ids),
                PeerVehicles(remote, speed=self.speed, link_timeout=mission.control.link_timeout),
            )
        self.view = view
        self.tlog = tlog
        self.recorder = recorder
        self.keep_stats = keep_stats
        self.stats = DaemonStats()
        self._pending: list[Action] = []
        self._commanded: list[int] = []  # agents given a command by the latest _execute
        self._finished: Finished | None = None
        ctl = mission.control
        rate = telemetry_rate(float(ctl.rate_hz), len(mission.agents))
        # MAVLink 2 signing when the mission names a key (SigningError, a ValueError, if it is bad).
        self.signing = mission_signing(mission)
        wall = time.time()
        mine = [a for a in mission.agents if int(a.id) in owned_ids]
        # The links' heartbeats and timesync requests in PERIODIC_GROUPS groups spread over the
        # second (VehicleLink.phase): a fleet on one grid sends its datagrams in one burst.
        self.links = {
            int(a.id): VehicleLink(
                int(a.id),
                mission.sysid(a.id),
                gcs_sysid=mission.vehicles.gcs_sysid,
                gcs_compid=mission.vehicles.gcs_compid,
                link_timeout=ctl.link_timeout,
                position_rate_hz=rate,
                quiet_streams=UNREAD_STREAMS,
                stream_rates=SLOWED_STREAMS,
                origin_retry=0.0 if mission.vehicles.frame == "shared" else 1.0,
                params=(offboard_loss_param(mission),),
                read_params=VELOCITY_LIMIT_PARAMS,
                # Re-sent until echoed for health_timeout: through a lossy link the read-back
                # takes several tries, and only a vehicle silent that long refuses it.
                param_attempts=param_attempts(mission),
                phase=(k % PERIODIC_GROUPS) / PERIODIC_GROUPS,
                **link_signing(self.signing, int(a.id), wall_time=wall),
            )
            for k, a in enumerate(mine)
        }
        # What each tick reads, written from the links' events (_on_event); row k = link k.
        self.telemetry = TelemetryTable(tuple(self.links))
        self._setpoints = FleetSetpoints(list(self.links.values()))
        # How often each vehicle's position really arrives (measured once a second).
        self.rates = DeliveredRates(tuple(self.links), float(ctl.rate_hz))
        self._rates_due = -math.inf
        # What each vehicle's autopilot clips an offboard velocity to (read from it).
        self.limits = VelocityLimits(len(self.links))
        # Where each vehicle's local frame is in the mission frame (its GPS_GLOBAL_ORIGIN).
        o = mission.origin
        self.frames = FleetFrames(
            len(self.links),
            Geodetic(o.lat, o.lon, o.alt),
            shared=mission.vehicles.frame == "shared",
        )
        self.coord.frames_unknown = {a for a in self.links if mission.vehicles.frame != "shared"}
        self.coord.params_unset = set(self.links)
        self._setpoint_rows = self.telemetry.index
        self._running = False  # the transport's sockets are open (run)
        self._own_rows = np.array(
            [k for k, a in enumerate(self.coord.agent_ids) if a in self.links], dtype=np.intp
        )  # rows of our links in the whole fleet's views
        self.transport = FleetTransport(
            self.links,
            {a: mission.endpoint(a) for a in self.links},
            on_event=self._on_event,
            on_datagram=self._on_datagram if tlog is not None else None,
            speed=self.speed,
        )

    # ------------------------------------------------------------------ callbacks (sync)

    def _on_datagram(self, direction: str, agent: int, data: bytes, now: float) -> None:
        assert self.tlog is not None
        self.tlog.write(data)

    def _on_event(self, agent: int, event: Event) -> None:
        table = self.telemetry
        if table.apply(table.index[agent], event) and type(event) in _TABLE_ONLY:
            return
        now = self.transport.now()
        coord = self.coord
        if isinstance(event, ParamRead):
            row = table.index[agent]
            if self.limits.set(row, event.name, event.value) and self.limits.complete(row):
                xy, up, down = self.limits.values[row].tolist()
                coord.note(
                    f"agent {agent}: velocity limits {xy:g} m/s horizontal, {up:g} up, "
                    f"{down:g} down (MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP, MPC_Z_VEL_MAX_DN)"
                )
            return
        if isinstance(event, ParamConfirmed):
            coord.params_unset.discard(agent)
            coord.note(f"agent {agent}: {event.name} = {event.value:g} ({_PARAM_MEANING})")
            return
        if isinstance(event, ParamRefused):
            self._pending += coord.vehicle_refused(agent, event.message, now)
            return
        if isinstance(event, OriginReceived):
            self._origin(
                agent, Geodetic.from_mavlink(event.latitude, event.longitude, event.altitude)
            )
            return
        if isinstance(event, WrongSysid):
            self._pending += coord.wrong_sysid(agent, event.sysid, now)
        elif isinstance(event, CommandFailed):
            self._pending += coord.command_failed(
                agent, event.name, event.result_name, event.message, now
            )
        elif isinstance(event, LinkLost):
            coord.note(f"agent {agent}: link lost (silent for {event.silent_for:.2f} s)")
        elif isinstance(event, LinkRestored):
            coord.note(f"agent {agent}: link restored")
        elif isinstance(event, Rebooted):
            coord.note(
                f"agent {agent}: vehicle rebooted (time_boot_ms {event.old_boot_ms} -> "
                f"{event.new_boot_ms}): position stream requested again; the fleet holds until it "
                "is back in OFFBOARD and armed, or the grace period ends the run"
            )
        elif isinstance(event, StatusText):
            coord.note(f"agent {agent} says: {event.text}")
            coord.vehicle_said(agent, event.text)
        elif (
            isinstance(event, StatusChanged)
            and event.old is not None
            and event.old.mode != event.new.mode
        ):
            coord.note(f"agent {agent}: mode {event.old.mode} -> {event.new.mode}")
        elif (
            notice := security_notice(agent, event)
        ) is not None:  # address conflicts, signing drops
            coord.note(notice)

    def _origin(self, agent: int, origin: Geodetic) -> None:
        """A vehicle's GPS_GLOBAL_ORIGIN: its positions are in the mission frame from now on."""
        frame = self.frames.set(self.telemetry.index[agent], origin)
        self.coord.frames_unknown.discard(agent)
        east, north, up = frame.b.tolist()
        where = (
            "its local frame is the mission frame (vehicles.frame: shared)"
            if self.frames.shared
            else f"its local origin is {east:.2f} m east, {north:.2f} m north, {up:.2f} m up "
            "of the mission origin"
        )
        self.coord.note(
            f"agent {agent}: GPS_GLOBAL_ORIGIN {origin.lat:.7f}, {origin.lon:.7f}, "
            f"{origin.alt:.2f} m: {where}"
        )

    def interrupt(self, why: str) -> None:
        """SIGINT/SIGTERM (from the signal handler): every vehicle to Hold, exit 130."""
        self._pending += self.coord.interrupt(self.transport.now(), why)

    # ------------------------------------------------------------------ the loop

    def views(self) -> FleetViews:
        """Every vehicle's state now, in the coordinator's agent order."""
        table = self.telemetry
        state = table.state
        fleet = FleetViews(
            table.agents,
            connected=table.connected.copy(),
            # Each vehicle's local NED -> its local ENU -> the mission frame (its own origin).
            position=self.frames.to_mission(ned_to_enu(state[:, 0:3])),
            velocity=self.frames.velocity_to_mission(ned_to_enu(state[:, 3:6])),
            received_at=state[:, 6].copy(),
            mode=table.mode,
            armed=table.armed,
            landed=table.landed,
            link_quality=table.quality.copy(),
            round_trip=table.round_trip.copy(),
        )
        if self.peers is None:
            return fleet
        # The whole fleet in the coordinator's order: our links' rows, then the peers' states.
        self.peers.drain()
        whole = FleetViews.unknown(self.coord.agent_ids)
        rows = self._own_rows
        for name in (
            "connected",
            "position",
            "velocity",
            "received_at",
            "link_quality",
            "round_trip",
        ):
            getattr(whole, name)[rows] = getattr(fleet, name)
        for k, r in enumerate(rows.tolist()):
            whole.mode[r], whole.armed[r], whole.landed[r] = (
                fleet.mode[k],
                fleet.armed[k],
                fleet.landed[k],
            )
        self.peers.peers.fill(whole, self.transport.now(), time.time())
        return whole

    def _execute(self, actions: list[Action], now: float) -> None:
        links = self.links
        # The links given a command: their retry timers may move (run() re-arms just those).
        self._commanded = [
            a.agent
            for a in actions
            if isinstance(a, (Arm, RequestOffboard, RequestLand, RequestHold))
        ]
        # The tick's velocity setpoints (one per follower while forming) ENU -> NED and packed at
        # once; each vehicle's setpoint is queued before any command of the same tick.
        rows: list[int] = []
        enu: list[np.ndarray] = []
        for a in actions:
            if type(a) is SendVelocities:
                rows += [self._setpoint_rows[x] for x in a.agents]
                enu.append(np.asarray(a.velocity, dtype=float).reshape(-1, 3))
            elif type(a) is SendVelocity:
                rows.append(self._setpoint_rows[a.agent])
                enu.append(np.asarray(a.velocity, dtype=float).reshape(-1, 3))
        if rows:
            row_array = np.array(rows, dtype=np.intp)
            mission_v = enu[0] if len(enu) == 1 else np.concatenate(enu)
            ned = self.limits.clip(
                row_array, enu_to_ned(self.frames.velocity_to_local(row_array, mission_v))
            )
            hold_z = self._hold_z(row_array)
            if self._running:  # straight onto the sockets, in one pass
                packed, frames, refused = self._setpoints.pack_velocity_ned(
                    row_array, ned, now, hold_z=hold_z
                )
                agents = self.telemetry.agents
                self.transport.send_frames([agents[r] for r in packed.tolist()], frames)
            else:  # no sockets: queued on the links
                refused = self._setpoints.set_velocity_ned(row_array, ned, now, hold_z=hold_z)
            self.stats.setpoints += len(rows) - len(refused)
            for exc in refused:  # the coordinator never builds one; belt and braces
                self.coord.note(f"warning: {exc}")
        for a in actions:
            if isinstance(a, (SendVelocity, SendVelocities)):
                continue
            if isinstance(a, Finished):
                self._finished = a
                continue
            link = links[a.agent]
            try:
                if isinstance(a, SendPosition):
                    row = np.array([self._setpoint_rows[a.agent]])
                    local = self.frames.to_local(row, np.asarray(a.position, dtype=float)[None])
                    link.set_position_ned(enu_to_ned(local[0]).tolist(), now)
                    self.stats.setpoints += 1
                elif isinstance(a, Arm):
                    link.arm(now)
                elif isinstance(a, RequestOffboard):
                    link.set_mode_offboard(now)
                elif isinstance(a, RequestLand):
                    link.land(now)
                elif isinstance(a, RequestHold):
                    link.set_mode_hold(now)
            except NonFiniteSetpoint as exc:  # the coordinator never builds one; belt and braces
                self.coord.note(f"warning: {exc}")

    def _hold_z(self, rows: np.ndarray) -> np.ndarray | None:
        """A 2-D mission's altitude as each vehicle's own local z (m, NED down), for setpoints
        that fly vx, vy and hold z (None in 3-D: all three velocities are flown)."""
        if self.mission.dimension != 2:
            return None
        frames = self.frames
        here = ned_to_enu(self.telemetry.state[rows, 0:3])  # each in its own frame
        a, b = frames.A[rows], frames.b[rows]
        mission = np.einsum("nij,nj->ni", a, here) + b
        mission[:, 2] = float(self.mission.altitude or 0.0)
        local = np.einsum("nji,nj->ni", a, mission - b)
        z = -local[:, 2]
        z[~np.isfinite(z)] = -float(self.mission.altitude or 0.0)  # no position yet
        return z

    def _drain_events(self) -> None:
        view = self.view
        for text in self.coord.drain_events():
            if view is not None:
                view.event(text)

    def after_wire(self, now: float) -> None:
        """What follows a tick once its setpoints are on the wire: its log lines, its
        statistics and the loop's adaptation (:meth:`Coordinator.settle`), and once a second
        each vehicle's delivered position rate. The in-memory harness
        (``benchmarks/memflight.py``) calls this too, so it flies what the daemon flies."""
        coord = self.coord
        self._drain_events()
        coord.settle()  # the tick's setpoints are on the wire: its statistics now
        if now >= self._rates_due:
            self._rates_due = now + 1.0
            counts = [link.counters.positions for link in self.links.values()]
            flying = coord.phase in (Phase.FORMING, Phase.PAUSED)
            for text in self.rates.sample(counts, now, judge=flying):
                coord.note(text)
            # A vehicle delivering slower than the loop: its samples are extrapolated
            # over its own delivery period (fleet/forming.py).
            coord.points.plan_delivery(self.rates.measured())

    async def _tick(self, now: float, deadline: float) -> tuple[FleetViews, list[Action]]:
        """One tick's views and actions; awaits the controllers' answers (never past
        ``deadline``, wall)."""
        views = self.views()
        coord = self.coord
        if coord.begin_tick(now, views):
            await self.bus.wait(max(0.0, deadline - time.perf_counter()))
        actions = self._pending + coord.end_tick(now, views)
        self._pending = []
        if self.peers is not None:
            self.peers.publish(views, now)
        return views, actions

    async def run(self) -> Summary:
        loop = asyncio.get_running_loop()
        await self.transport.start()
        self._running = True
        installed = []
        for sig in (signal.SIGINT, signal.SIGTERM):
            # Off the main thread (a daemon run inside a test or a host application) signals
            # stay with whoever owns them: the run is then ended by interrupt() or --until.
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, self.interrupt, sig.name)
                installed.append(sig)
        view = self.view
        if view is not None:
            view.start()
        period = 1.0 / float(self.mission.control.rate_hz)
        clock = self.transport.now
        coord = self.coord
        stats = self.stats
        stats.started_wall = time.perf_counter()
        next_tick = clock()
        try:
            while self._finished is None:
                t0 = time.perf_counter()
                now = clock()
                # The controllers answer within half a period (wall) or count as stale.
                views, actions = await self._tick(now, t0 + 0.5 * period / self.speed)
                t1 = time.perf_counter()
                self._execute(actions, now)
                t2 = time.perf_counter()
                self.transport.send_all()
                t3 = time.perf_counter()
                self.transport.arm(self._commanded)  # their retry timers, after the wire
                report = coord.last_report
                if report is not None and report.now == now:
                    if self.recorder is not None:
                        self.recorder.add(report)
                    if stats.forming_wall is None:
                        stats.forming_wall = t0
                        stats.forming_cpu = time.process_time()
                    stats.forming_ticks += 1
                    stats.forming_setpoints += sum(
                        len(a.agents)
                        if type(a) is SendVelocities
                        else isinstance(a, (SendPosition, SendVelocity))
                        for a in actions
                    )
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
                    view.update(coord, views, now)
                self.after_wire(now)
                stats.ticks += 1
                next_tick += period
                late = clock() - next_tick
                if late > 0.0:
                    # Behind schedule: skip the ticks already missed rather than bursting them out
                    # back to back (a burst is a wrong sample time for the law, and floods the
                    # vehicles); stay on the period grid.
                    stats.overruns += 1
                    next_tick += period * math.ceil(late / period)
                await asyncio.sleep(max(0.0, (next_tick - clock()) / self.speed))
            # Give the final Hold commands a moment to be acknowledged on the wire.
            self.transport.flush_all()
            await asyncio.sleep(0.02)
        finally:
            stats.ended_wall = time.perf_counter()
            stats.ended_cpu = time.process_time()
            for sig in installed:
                loop.remove_signal_handler(sig)
            self._drain_events()
            if view is not None:
                view.stop()
            self._running = False
            self.transport.close()
            if self.peers is not None:
                self.peers.close()
        return dataclasses.replace(coord.summary(), position_rate_hz=self.rates.as_dict())
