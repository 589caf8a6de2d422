"""The coordinator's tick loop, VehicleLinks and vehicle_sim's SimFleet paired in memory.

Bytes go both ways through the real codec; time is an explicit argument (no sockets,
no sleeping), so a 30 s mission flies in well under real time.
"""

from __future__ import annotations

import numpy as np

from gcs_bearing.control.controllers import EmbeddedControllers
from gcs_bearing.control.follower import make_controllers
from gcs_bearing.fleet.actions import (
    Action,
    Arm,
    Finished,
    RequestHold,
    RequestOffboard,
    SendPosition,
    SendVelocity,
    each_action,
)
from gcs_bearing.fleet.daemon import telemetry_rate
from gcs_bearing.fleet.sequence import Coordinator
from gcs_bearing.fleet.views import VehicleView
from gcs_bearing.mavlink.events import CommandFailed, WrongSysid
from gcs_bearing.mavlink.frames import enu_to_ned, ned_to_enu
from gcs_bearing.mavlink.link import VehicleLink
from vehicle_sim.fleet import SimFleet


class MemoryFlight:
    def __init__(
        self,
        mission,
        *,
        spawn: str = "air",
        until: float | None = None,
        seed: int = 0,
        fleet_mission=None,
        bus=None,
        config=None,
    ) -> None:
        self.mission = mission
        self.fleet = SimFleet(fleet_mission or mission, spawn=spawn, seed=seed)
        self.bus = bus or EmbeddedControllers(make_controllers(mission))
        self.coord = Coordinator(mission, self.bus, until=until, config=config)
        ctl = mission.control
        self.links = {
            int(a.id): VehicleLink(
                int(a.id),
                mission.sysid(a.id),
                link_timeout=ctl.link_timeout,
                position_rate_hz=telemetry_rate(ctl.rate_hz, len(mission.agents)),
            )
            for a in mission.agents
        }
        self.dead: set[int] = set()  # agents whose datagrams are dropped both ways
        self.sent: list[tuple[float, Action]] = []
        self.pending: list[Action] = []
        self.finished: Finished | None = None

    def views(self) -> dict[int, VehicleView]:
        out = {}
        for a, link in self.links.items():
            pos, st = link.position, link.status
            out[a] = VehicleView(
                link.connected,
                None if pos is None else ned_to_enu(pos.position_ned),
                None if pos is None else pos.received_at,
                None if st is None else st.mode,
                None if st is None else st.armed,
                None if st is None or st.landed_state is None else st.landed_state == 1,
                None if pos is None else ned_to_enu(pos.velocity_ned),
                round_trip=link.round_trip,
            )
        return out

    def _events(self, agent: int, events, now: float) -> None:
        for e in events:
            if isinstance(e, WrongSysid):
                self.pending += self.coord.wrong_sysid(agent, e.sysid, now)
            elif isinstance(e, CommandFailed):
                self.pending += self.coord.command_failed(
                    agent, e.name, e.result_name, e.message, now
                )

    def _exchange(self, now: float) -> None:
        for a, link in self.links.items():
            self._events(a, link.poll(now), now)
            for d in link.datagrams_to_send():
                if a not in self.dead:
                    self.fleet.receive(a, d, now)
        for a, d in self.fleet.datagrams_to_send(now):
            if a not in self.dead:
                self._events(a, self.links[a].receive_datagram(d, now), now)

    def execute(self, actions, now: float) -> None:
        for act in each_action(actions):
            self.sent.append((now, act))
            if isinstance(act, Finished):
                self.finished = act
                continue
            link = self.links[act.agent]
            if isinstance(act, SendVelocity):
                link.set_velocity_ned(enu_to_ned(act.velocity), now)
            elif isinstance(act, SendPosition):
                link.set_position_ned(enu_to_ned(act.position), now)
            elif isinstance(act, Arm):
                link.arm(now)
            elif isinstance(act, RequestOffboard):
                link.set_mode_offboard(now)
            elif isinstance(act, RequestHold):
                link.set_mode_hold(now)

    def fly(self, t_max: float, *, on_tick=None, exchange_hz: float = 500.0) -> Finished:
        """Tick at control.rate_hz, exchange datagrams at ``exchange_hz`` in between."""
        period = 1.0 / self.mission.control.rate_hz
        sub = max(1, round(period * exchange_hz))
        now = 0.0
        for _ in range(int(t_max / period) + 1):
            actions = self.pending + self.coord.step(now, self.views())
            self.pending = []
            if on_tick is not None:
                actions += on_tick(self, now)
            self.execute(actions, now)
            if self.finished is not None:
                return self.finished
            for k in range(sub):
                self._exchange(now + k * period / sub)
            now = round(now + period, 9)
        raise AssertionError(f"no Finished within {t_max} s (phase {self.coord.phase})")

    def xi_series(self) -> np.ndarray:
        return np.asarray(self.coord.stats.xi_norm)
