"""`gcs-bearing run`'s daemon and vehicle_sim's SimFleet paired in memory, on explicit time.

The coordinator side is the real :class:`~gcs_bearing.fleet.daemon.Daemon` without its
sockets: its links (built as `run` builds them: stream requests, the offboard-loss
parameter, the velocity limits read back, each vehicle's origin asked for), its telemetry
table written from the links' events by the daemon's own callback, its views in the mission
frame through each vehicle's own origin, its setpoints (frame conversion, PX4's velocity
limits, a 2-D mission's altitude hold; queued on the links, the daemon's path when its
sockets are not open) and, after each tick's setpoints are on the wire,
:meth:`Daemon.after_wire` (the statistics, the loop's adaptation, the delivered-rate
sampling). What the harness replaces is the transport and the clock: datagrams go to and
from the SimFleet through the real codec at ``exchange_hz`` (a link's replies to a datagram
at once, as the transport flushes them), and time is an argument, so a 60 s mission flies
well under real time. The controllers are the daemon's default, embedded and batched
(`run` puts the same batched commands on the zenoh bus as well; here there is no bus).

Used by tests (tests/support/memfly.py imports it from here) and by benchmarks/family.py.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

import numpy as np

from gcs_bearing.control.controllers import ControllerBus
from gcs_bearing.fleet.actions import Action, Finished, each_action
from gcs_bearing.fleet.daemon import Daemon
from gcs_bearing.fleet.progress import SequenceConfig
from gcs_bearing.fleet.views import FleetViews
from gcs_bearing.mavlink.events import Event
from gcs_bearing.mission import Mission
from vehicle_sim.fleet import SimFleet, Spawn

__all__ = ["EXCHANGE_HZ", "MemoryFlight"]

#: How often datagrams are exchanged between ticks, Hz (a telemetry sample waits up to one
#: exchange period before the link takes it).
EXCHANGE_HZ = 500.0

OnTick = Callable[["MemoryFlight", float], list[Action]]


class MemoryFlight:
    """One mission flown by the daemon's code against a :class:`SimFleet`, in memory.

    ``fleet_mission``: what the vehicles are (default ``mission``; a different one lets a
    test give the coordinator a wrong sysid). ``vehicle_model`` overrides
    ``simulation.vehicle_model`` (vehicle-sim's ``--vehicle-model``).
    """

    def __init__(
        self,
        mission: Mission,
        *,
        spawn: Spawn = "air",
        until: float | None = None,
        seed: int = 0,
        fleet_mission: Mission | None = None,
        bus: ControllerBus | None = None,
        config: SequenceConfig | None = None,
        vehicle_model: Literal["paper", "px4"] | None = None,
    ) -> None:
        self.mission = mission
        self.fleet = SimFleet(
            fleet_mission or mission, spawn=spawn, seed=seed, vehicle_model=vehicle_model
        )
        self.now = 0.0
        self.daemon = Daemon(mission, until=until, bus=bus, config=config)
        # The transport's clock (what the daemon's callbacks read) is this flight's time.
        self.daemon.transport._time = self._clock  # type: ignore[method-assign]
        self.coord = self.daemon.coord
        self.links = self.daemon.links
        self.dead: set[int] = set()  # agents whose datagrams are dropped both ways
        self.sent: list[tuple[float, Action]] = []
        self.log: list[str] = []  # the coordinator's notes, as the daemon's log has them
        self.finished: Finished | None = None

    def _clock(self) -> float:
        return self.now

    def views(self) -> FleetViews:
        return self.daemon.views()

    # ------------------------------------------------------------------ the wire

    def _to_fleet(self, agent: int, now: float) -> None:
        out = self.links[agent].datagrams_to_send()
        if agent not in self.dead:
            for data in out:
                self.fleet.receive(agent, data, now)

    def _events(self, agent: int, events: list[Event]) -> None:
        on_event = self.daemon._on_event
        for event in events:
            on_event(agent, event)

    def _exchange(self, now: float) -> None:
        """Every link's timers, then every datagram the fleet has due, at ``now``."""
        self.now = now
        for agent, link in self.links.items():
            if link.next_timer() <= now:
                self._events(agent, link.poll(now))
            if link.has_output:
                self._to_fleet(agent, now)
        for agent, data in self.fleet.datagrams_to_send(now):
            if agent in self.dead:
                continue
            link = self.links[agent]
            self._events(agent, link.receive_datagram(data, now))
            if link.has_output:  # what the transport flushes at once (ACKs, requests)
                self._to_fleet(agent, now)

    # ------------------------------------------------------------------ one tick

    def tick(self, now: float, on_tick: OnTick | None = None) -> None:
        """One control tick at ``now``, as the daemon's loop runs it."""
        self.now = now
        daemon, coord = self.daemon, self.coord
        views = daemon.views()
        coord.begin_tick(now, views)  # the embedded controllers answer at once
        actions = daemon._pending + coord.end_tick(now, views)
        daemon._pending = []
        if on_tick is not None:
            actions += on_tick(self, now)
        self.sent.extend((now, a) for a in each_action(actions))
        daemon._execute(actions, now)
        for agent in self.links:  # the tick's setpoints and commands on the wire
            self._to_fleet(agent, now)
        if daemon._finished is not None:
            self.finished = daemon._finished
        self.log += coord.drain_events()  # before after_wire, whose own drain has no log
        daemon.after_wire(now)
        self.log += coord.drain_events()  # its statistics' and delivered rates' notes

    def fly(
        self, t_max: float, *, on_tick: OnTick | None = None, exchange_hz: float = EXCHANGE_HZ
    ) -> Finished:
        """Tick at control.rate_hz, exchange datagrams at ``exchange_hz`` in between."""
        period = 1.0 / self.mission.control.rate_hz
        sub = max(1, round(period * exchange_hz))
        now = 0.0
        for _ in range(int(t_max / period) + 1):
            self.tick(now, on_tick)
            if self.finished is not None:
                return self.finished
            for k in range(sub):
                self._exchange(now + k * period / sub)
            now = round(now + period, 9)
        raise AssertionError(f"no Finished within {t_max} s (phase {self.coord.phase})")

    # ------------------------------------------------------------------ results

    def xi_series(self) -> np.ndarray:
        """‖ξ‖ of every forming tick, as the coordinator saw it (telemetry), m."""
        return np.asarray(self.coord.stats.xi_norm)

    def summary(self) -> Any:
        return self.coord.summary()
