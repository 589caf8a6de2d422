"""The flight sequence of the whole fleet, without I/O.

:class:`Coordinator` is fed what the links know (:class:`~gcs_bearing.fleet.views.FleetViews`),
the links' notable events and the time ``now`` (s, the coordinator's clock), and returns
:mod:`~gcs_bearing.fleet.actions` for the links to carry out. It never reads a clock and
never touches a socket, so tests drive it with explicit times; the asyncio daemon
(:mod:`gcs_bearing.fleet.daemon`) is a thin shell around it. Its phases change only
through the table of :mod:`gcs_bearing.fleet.states`.

One forming tick, in two halves so that the daemon can await remote controllers
between them without blocking its loop::

    begin_tick:  views -> MeasurePoints -> BearingSensor -> beta_ij -> ControllerBus.publish
                                                              (each follower's controller
                                                               sees only its own beta_ij)
    end_tick:    ControllerBus.commands -> saturate(max_speed) -> SendVelocities (ENU)
                 (:func:`gcs_bearing.fleet.forming_tick.forming_tick`)

:meth:`Coordinator.step` is both halves at once, for a bus that answers at publish.

Failsafe choice: a paused follower gets a **position** setpoint at the point where the
pause began rather than a zero velocity, so the autopilot's position loop rejects the
drift and faults instead of letting the vehicle wander.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping

import numpy as np

from gcs_bearing.control import formation
from gcs_bearing.control.controllers import ControllerBus
from gcs_bearing.control.follower import BearingRows, FollowerLayout
from gcs_bearing.exit_codes import EXIT_INTERRUPTED, EXIT_LOST
from gcs_bearing.fleet.actions import (
    Action,
    Finished,
    RequestHold,
    SendPosition,
    SendVelocities,
)
from gcs_bearing.fleet.ending import ending_tick
from gcs_bearing.fleet.forming import MeasurePoints
from gcs_bearing.fleet.forming_tick import Measured, forming_tick
from gcs_bearing.fleet.preflight import (
    discovery_failure,
    discovery_limit,
    prepare_vehicle,
    unanswered,
)
from gcs_bearing.fleet.progress import SequenceConfig, VehicleProgress, fresh
from gcs_bearing.fleet.report import RunStats, Summary, TickReport
from gcs_bearing.fleet.safety import Fence, SafetyMonitor
from gcs_bearing.fleet.sensor import BearingSensor
from gcs_bearing.fleet.shaping import CommandShaping
from gcs_bearing.fleet.states import Phase, Trigger, next_phase
from gcs_bearing.fleet.views import FleetViews, VehicleView
from gcs_bearing.mission import Mission

__all__ = ["Coordinator"]


class Coordinator:
    """The sans-IO flight sequence of the whole fleet.

    Feed it :meth:`step` (or :meth:`begin_tick` then :meth:`end_tick`) every control tick
    with the views of every vehicle; forward notable link events with
    :meth:`command_failed` and :meth:`wrong_sysid`; call :meth:`interrupt` on
    SIGINT/SIGTERM. Each returns the actions to carry out, in order. ``until`` ends the
    run at that mission time (s since forming began); ``control.settle_time`` ends it once
    ‖ξ‖ has stayed below ``control.tolerance`` that long.

    ``owned``: the agents whose links this coordinator drives (``run --owns``; default
    all). The others' views come from their coordinators (:mod:`gcs_bearing.fleet.peers`);
    no action is ever addressed to them, and only the owned followers' bearings go to
    ``bus``, whose layout must be exactly theirs.
    """

    def __init__(
        self,
        mission: Mission,
        bus: ControllerBus,
        *,
        until: float | None = None,
        config: SequenceConfig | None = None,
        sensor: BearingSensor | None = None,
        owned: Collection[int] | None = None,
    ) -> None:
        self.mission = mission
        self.bus = bus
        self.until = until
        self.config = config or SequenceConfig()
        self.geometry = geo = mission.geometry()
        self.law_name = mission.protocol.law
        self.pairs, _ = formation.follower_edges(geo.edges, geo.n_leaders)
        all_ids = frozenset(int(i) for i in geo.ids)
        self.owned = all_ids if owned is None else frozenset(int(a) for a in owned)
        if not self.owned <= all_ids:
            raise ValueError(
                f"owned agent(s) {sorted(self.owned - all_ids)} are not in the mission"
            )
        self.layout = FollowerLayout.of_mission(mission, self.owned)
        if bus.layout != self.layout:
            raise ValueError(
                f"the controllers bus serves followers {list(bus.layout.followers)}; this "
                f"coordinator flies {list(self.layout.followers)}"
            )
        # Rows of the owned followers among all follower edges and among the followers.
        follower_ids = [int(a) for a in geo.ids[geo.n_leaders :]]
        self._own_followers = np.array(
            [follower_ids.index(f) for f in self.layout.followers], dtype=np.intp
        )
        self._own_edges = np.flatnonzero(
            np.isin(self.pairs[:, 0] - geo.n_leaders, self._own_followers)
        )
        self.shaping = CommandShaping(
            mission, [int(a) for a in geo.ids], geo.n_leaders, geo.d, self._own_followers
        )
        self.points = MeasurePoints(mission, [int(a) for a in geo.ids], geo.n_leaders)
        self.points.lead = self.shaping.adapt.lead  # one array: the tuning keeps it current
        self.sensor = sensor if sensor is not None else BearingSensor(geo)
        self.vehicles = [
            VehicleProgress(
                agent=int(a.id),
                index=k,
                role=a.role,
                start=mission.to_enu(geo.p0[k]).copy(),
                target=mission.to_enu(geo.p_star[k]).copy(),
            )
            for k, a in enumerate(mission.agents)
        ]
        self.by_id = {v.agent: v for v in self.vehicles}
        self.agent_ids = tuple(v.agent for v in self.vehicles)
        self._follower_agents = self.agent_ids[geo.n_leaders :]
        # Each agent's latest known position (N, 3) ENU, NaN until one arrives.
        self._last_position = np.full((len(self.vehicles), 3), np.nan)
        self._own_follower_agents = tuple(self.layout.followers)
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
        #: Every vehicle has been armed: those on the ground may climb to their start points.
        self.climbing = False
        self.stats = RunStats()
        self.last_report: TickReport | None = None
        self.events: list[str] = []  # human-readable state changes, drained by the shell
        #: Vehicles whose local frame is not yet known in the mission frame (no
        #: GPS_GLOBAL_ORIGIN yet); their positions are unknown until it is. The shell keeps it.
        self.frames_unknown: set[int] = set()
        #: Vehicles whose offboard-loss parameters are not yet confirmed (the shell keeps it).
        self.params_unset: set[int] = set()
        self._measured: Measured | None = None
        self._sysid_owner = {self.mission.sysid(int(a)): int(a) for a in geo.ids}
        sf = mission.safety
        self.safety = SafetyMonitor(
            [int(i) for i in geo.ids],
            min_separation=sf.min_separation,
            fence=Fence(sf.floor, sf.ceiling, sf.max_distance, sf.fence_horizon),
            min_link_quality=mission.control.min_link_quality,
        )

    # ------------------------------------------------------------------ notices and events

    def note(self, text: str) -> None:
        """Record a human-readable state change (the shell drains them)."""
        self.events.append(text)

    def drain_events(self) -> list[str]:
        out, self.events = self.events, []
        return out

    def _prepare_overdue(self, now: float) -> bool:
        """Whether the fleet has been preparing longer than ``prepare_timeout`` (a start at
        clock 0.0 counts: the in-memory harness's clock starts there)."""
        since = now if self.started_at is None else self.started_at
        return now - since > self.config.prepare_timeout

    def mission_time(self, now: float) -> float:
        return 0.0 if self.forming_since is None else now - self.forming_since

    def wrong_sysid(self, agent: int, sysid: int, now: float) -> list[Action]:
        """A vehicle's heartbeat on ``agent``'s endpoint came from another system id.

        A sysid of another vehicle of this mission is dropped and noted, never a failure:
        PX4 SITL instances above 9 all send to 14549 (instance 9's port) until their own
        ground station is heard, so that port hears them too. Any other sysid before
        anything moved means the numbering is wrong: the run ends (exit 3)."""
        scheme, host, port, _ = self.mission.endpoint(agent)
        reason = (
            f"agent {agent} at {scheme}://{host}:{port}: expected MAVLink sysid "
            f"{self.mission.sysid(agent)}, heard sysid {sysid}"
        )
        owner = self._sysid_owner.get(sysid)
        if owner is not None and owner != agent:
            self.note(f"{reason} (agent {owner}'s, which has its own endpoint): dropped")
            return []
        if self.phase is Phase.DISCOVERY:
            return self._finish(Trigger.FAILED, EXIT_LOST, reason + "; nothing was armed or moved")
        self.note(f"warning: {reason}")
        return []

    def command_failed(
        self, agent: int, name: str, result: str, message: str, now: float
    ) -> list[Action]:
        """A command to ``agent`` was refused or timed out."""
        v = self.by_id[agent]
        text = f"agent {agent}: {name} refused: {result}" + (f" ({message})" if message else "")
        self.note(text)
        if self.phase is Phase.PREPARE:
            if name.endswith("ARM_DISARM"):
                # Refused while the vehicle gets ready: asked again until health_timeout.
                first = v.arm_first_at if v.arm_first_at is not None else now
                limit = self.mission.vehicles.health_timeout
                if now - first >= limit:
                    why = f" (it says: {v.refusal})" if v.refusal else ""
                    return self._end(
                        now,
                        Trigger.FAILED,
                        EXIT_LOST,
                        f"agent {agent}: arming refused for {limit:g} s{why}: {text}",
                    )
                return []
            if name.endswith("SET_MODE") and v.offboard_attempts >= self.config.max_attempts:
                if result == "TIMEOUT" and v.offboard_seen:
                    return []  # its heartbeat shows OFFBOARD: only the ACKs were lost
                return self._end(now, Trigger.FAILED, EXIT_LOST, text)
        return []

    def vehicle_said(self, agent: int, text: str) -> None:
        """A STATUSTEXT from ``agent``: kept as its reason if it refuses what is asked."""
        v = self.by_id.get(agent)
        if v is not None and ("denied" in text.lower() or "not available" in text.lower()):
            v.refusal = text

    def vehicle_refused(self, agent: int, reason: str, now: float) -> list[Action]:
        """``agent`` will not take a setting the mission needs (a parameter): it must not fly.

        Before anything moved, the run ends at once (exit 3, nothing armed); later, every
        vehicle goes to Hold."""
        text = f"agent {agent}: {reason}"
        if self.phase is Phase.DISCOVERY:
            return self._finish(Trigger.FAILED, EXIT_LOST, text + "; nothing was armed or moved")
        if self.phase in (Phase.ENDING, Phase.DONE):
            self.note(f"warning: {text}")
            return []
        return self._end(now, Trigger.FAILED, EXIT_LOST, text)

    def interrupt(self, now: float, why: str = "interrupted") -> list[Action]:
        """SIGINT/SIGTERM: every vehicle to Hold, exit 130."""
        if self.phase in (Phase.ENDING, Phase.DONE):
            return []
        if self.phase is Phase.DISCOVERY:
            return self._finish(
                Trigger.INTERRUPTED, EXIT_INTERRUPTED, why + " (before anything was commanded)"
            )
        return self._end(now, Trigger.INTERRUPTED, EXIT_INTERRUPTED, why)

    # ------------------------------------------------------------------ transitions

    def _go(self, trigger: Trigger, now: float) -> None:
        phase = next_phase(self.phase, trigger)
        self.note(f"phase {self.phase.value} -> {phase.value} at t={self.mission_time(now):.2f}s")
        self.phase = phase

    def _finish(self, trigger: Trigger, code: int, reason: str) -> list[Action]:
        self.phase = next_phase(self.phase, trigger)
        self.exit_code, self.reason = code, reason
        self.note(f"done: exit {code}: {reason}")
        return [Finished(code, reason)]

    def _end(self, now: float, trigger: Trigger, code: int, reason: str) -> list[Action]:
        """Every vehicle to Hold; :meth:`step` finishes once they report it."""
        self.phase = next_phase(self.phase, trigger)
        self.ending_since = now
        self.exit_code, self.reason = code, reason
        self.note(f"ending (exit {code}): {reason}; switching every vehicle to Hold")
        actions: list[Action] = []
        for v in self.vehicles:
            if v.hold_point is None:
                v.hold_point = self._last_or_start(v)
            actions += [SendPosition(v.agent, v.hold_point), RequestHold(v.agent)]
            v.hold_sent_at = now
        return self._owned_only(actions)

    # ------------------------------------------------------------------ helpers

    def _fresh(self, view: VehicleView, now: float) -> bool:
        return fresh(view, now, self.mission.control.link_timeout)

    def _last_or_start(self, v: VehicleProgress) -> np.ndarray:
        """Where ``v`` was last seen (a copy: the row moves on), else its start point."""
        row = self._last_position[v.index]
        return row.copy() if np.isfinite(row).all() else v.start

    def _owned_only(self, actions: list[Action]) -> list[Action]:
        if len(self.owned) == len(self.vehicles):
            return actions
        return [
            a for a in actions if isinstance(a, (Finished, SendVelocities)) or a.agent in self.owned
        ]

    # ------------------------------------------------------------------ the tick

    def step(self, now: float, views: Mapping[int, VehicleView]) -> list[Action]:
        """One whole control tick at coordinator time ``now`` (:meth:`begin_tick`,
        :meth:`end_tick`)."""
        self.begin_tick(now, views)
        return self.end_tick(now, views)

    def begin_tick(self, now: float, views: Mapping[int, VehicleView]) -> bool:
        """The first half of a tick: while forming (or paused), measure the bearings and publish
        them to the controllers. True when the bus was handed bearings (its answers are read
        by :meth:`end_tick`)."""
        if self.started_at is None:
            self.started_at = now
        fleet = FleetViews.of(views, self.agent_ids)
        known = np.isfinite(fleet.received_at) & np.isfinite(fleet.position).all(axis=1)
        np.copyto(self._last_position, fleet.position, where=known[:, None])
        self._measured = None
        if self.phase not in (Phase.FORMING, Phase.PAUSED):
            return False
        positions = self.points(fleet, now)
        b = self.sensor.measure(positions.ahead, positions.stamp)
        # An undefined bearing (coincident ends, unknown position) is stamped -inf by the
        # sensor, so its follower's command is stale and the fleet holds.
        beta = b.beta if b.all_valid else np.where(b.valid[:, None], b.beta, np.nan)
        own = self._own_edges
        rows = BearingRows(beta[own], b.stamp[own], self.mission_time(now), now)
        self.bus.publish(rows)
        self._measured = Measured(now, fleet, positions, beta)
        return True

    def end_tick(self, now: float, views: Mapping[int, VehicleView]) -> list[Action]:
        """The second half of a tick: the controllers' answers, the checks, and the actions."""
        if self.phase is Phase.DISCOVERY:
            return self._step_discovery(now, views)
        if self.phase is Phase.PREPARE:
            return self._owned_only(self._step_prepare(now, views))
        if self.phase in (Phase.FORMING, Phase.PAUSED):
            return self._owned_only(forming_tick(self, now))
        if self.phase is Phase.ENDING:
            return self._owned_only(self._step_ending(now, views))
        return []

    def _step_discovery(self, now: float, views: Mapping[int, VehicleView]) -> list[Action]:
        missing = unanswered(self.vehicles, views, self.params_unset)
        if not missing:
            self.note(f"every vehicle answered ({len(self.vehicles)})")
            self._go(Trigger.ANSWERED, now)
            return self._owned_only(self._step_prepare(now, views))
        assert self.started_at is not None
        limit = discovery_limit(
            missing,
            views,
            self.frames_unknown | self.params_unset,
            self.config,
            self.mission.vehicles.health_timeout,
        )
        if now - self.started_at <= limit:
            return []
        reason = discovery_failure(
            self.mission,
            missing,
            views,
            owned=self.owned,
            frames_unknown=self.frames_unknown,
            params_unset=self.params_unset,
            limit=limit,
        )
        return self._finish(Trigger.FAILED, EXIT_LOST, reason)

    def _step_prepare(self, now: float, views: Mapping[int, VehicleView]) -> list[Action]:
        cfg = self.config
        actions: list[Action] = []
        # Nothing moves before every vehicle can: none is armed until every one has been in
        # OFFBOARD, and one armed on the ground is held there until every one is armed, so a
        # vehicle that refuses either ends the run with the fleet still on the ground.
        every_offboard = all(
            v.offboard_seen or views.get(v.agent, VehicleView()).mode == "OFFBOARD"
            for v in self.vehicles
        )
        if not self.climbing:
            self.climbing = all(views.get(v.agent, VehicleView()).armed for v in self.vehicles)
        for v in self.vehicles:
            view = views.get(v.agent, VehicleView())
            if not self._fresh(view, now):
                if self._prepare_overdue(now):
                    return self._end(
                        now,
                        Trigger.FAILED,
                        EXIT_LOST,
                        f"agent {v.agent}: telemetry lost while preparing",
                    )
                continue
            actions += prepare_vehicle(
                v,
                view,
                now,
                cfg,
                may_arm=every_offboard,
                may_climb=self.climbing,
                owned=v.agent in self.owned,
                note=self.note,
            )
        if all(v.ready for v in self.vehicles):
            self.forming_since = now
            self.note("every vehicle in OFFBOARD at its start point: forming")
            self._go(Trigger.READY, now)
            # The first forming tick measures and flies at once.
            self.begin_tick(now, views)
            return forming_tick(self, now)
        if self._prepare_overdue(now):
            late = [str(v.agent) for v in self.vehicles if not v.ready]
            return self._end(
                now,
                Trigger.FAILED,
                EXIT_LOST,
                f"agent(s) {', '.join(late)} not armed, in "
                f"OFFBOARD and at their start point within {cfg.prepare_timeout:g} s",
            )
        return actions

    def settle(self) -> None:
        """Finish the last tick's statistics (the closest pair of agents, the largest command).
        Nothing the tick sends depends on them: the daemon calls this once its setpoints are on
        the wire; the next tick and :meth:`summary` call it too. The loop's adaptation
        decides here too, once a second (:mod:`gcs_bearing.fleet.adapt`)."""
        self.stats.settle()
        self._decide()

    def _decide(self) -> None:
        for text in self.shaping.decide():
            self.note(text)

    def _step_ending(self, now: float, views: Mapping[int, VehicleView]) -> list[Action]:
        assert self.ending_since is not None
        tick = ending_tick(
            self.vehicles,
            views,
            now,
            self.ending_since,
            self.config,
            link_timeout=self.mission.control.link_timeout,
            note=self.note,
        )
        if not tick.over:
            return tick.actions
        shaping = self.shaping
        if shaping.stale_commands:
            self.note(
                f"{shaping.stale_commands} follower command(s) were too old to fly "
                f"(> {shaping.command_max_age * 1e3:.0f} ms): zero velocity sent instead"
            )
        code, reason = self.exit_code or 0, self.reason
        return tick.actions + self._finish(Trigger.HELD, code, reason)

    # ------------------------------------------------------------------ results

    def summary(self) -> Summary:
        return self.stats.summary(
            self.mission.name,
            self.law_name,
            self.mission.control.tolerance,
            self.exit_code if self.exit_code is not None else 0,
            self.reason,
        )
