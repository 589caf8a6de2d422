"""The flight sequence as a specification, driven with explicit times (no sockets).

A tiny kinematic stand-in for the vehicles (a unit of logic, not the simulator:
PX4's rules that matter here — boot disarmed in Hold, OFFBOARD while a setpoint is younger
than COM_OF_LOSS_T (armed or not), motion only when armed, a velocity lag — are modelled in
a few lines) lets each rule be checked alone.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from gcs_bearing.control.controllers import EmbeddedControllers
from gcs_bearing.control.follower import make_controllers
from gcs_bearing.fleet.actions import (
    Action,
    Arm,
    Finished,
    RequestHold,
    RequestLand,
    RequestOffboard,
    SendPosition,
    SendVelocity,
    each_action,
)
from gcs_bearing.fleet.sequence import Coordinator
from gcs_bearing.fleet.views import VehicleView
from gcs_bearing.mission import parse_mission

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def case3(**control) -> object:
    data = yaml.safe_load((CONFIGS / "case3-mavlink.yaml").read_text())
    data["control"].update(control)
    return parse_mission(data, "case3-mavlink.yaml")


class FakeVehicle:
    """Just enough PX4: arm, OFFBOARD with a fresh setpoint, 0.1 s velocity lag, Hold, Land."""

    def __init__(self, p: np.ndarray, *, on_ground: bool = False) -> None:
        self.p = np.array(p, dtype=float)
        self.v = np.zeros(3)
        self.armed = not on_ground
        self.landed = on_ground
        self.mode = "HOLD"  # PX4 boots in Hold (AUTO_LOITER)
        self.first_setpoint: float | None = None
        self.last_setpoint_at: float | None = None
        self.setpoint: tuple[str, np.ndarray] | None = None
        self.offboard_requested_after: float | None = None
        self.hold_point = self.p.copy()
        self.alive = True

    def apply(self, action: Action, now: float) -> None:
        if isinstance(action, (SendPosition, SendVelocity)):
            value = action.position if isinstance(action, SendPosition) else action.velocity
            assert np.isfinite(value).all(), f"non-finite setpoint {action}"
            self.setpoint = ("p" if isinstance(action, SendPosition) else "v", np.array(value))
            if self.first_setpoint is None:
                self.first_setpoint = now
            self.last_setpoint_at = now
        elif isinstance(action, Arm):
            self.armed = True
        elif isinstance(action, RequestOffboard):
            self.offboard_requested_after = now - (
                now if self.first_setpoint is None else self.first_setpoint
            )
            # offboardCheck.cpp: a setpoint younger than COM_OF_LOSS_T (1 s), armed or not.
            if self.last_setpoint_at is not None and now - self.last_setpoint_at < 1.0:
                self.mode = "OFFBOARD"
        elif isinstance(action, RequestLand):
            self.mode = "LAND"
        elif isinstance(action, RequestHold):
            self.mode = "HOLD"
            self.hold_point = self.p.copy()

    def advance(self, dt: float) -> None:
        if not self.armed:
            want = np.zeros(3)
        elif self.mode == "LAND":
            want = np.array([0.0, 0.0, -1.0 if self.p[2] > 0.0 else 0.0])
        elif self.mode == "OFFBOARD" and self.setpoint is not None:
            kind, value = self.setpoint
            want = value if kind == "v" else np.clip(2.0 * (value - self.p), -5, 5)
        elif self.mode == "HOLD" and self.armed and not self.landed:
            want = np.clip(2.0 * (self.hold_point - self.p), -5, 5)
        else:
            want = np.zeros(3)
        self.v += (want - self.v) * min(1.0, dt / 0.1)
        self.p += self.v * dt
        if self.landed and self.p[2] > 0.2:
            self.landed = False


class FakeFleet:
    def __init__(
        self, mission, *, on_ground: bool = False, answering: set[int] | None = None
    ) -> None:
        geo = mission.geometry()
        self.mission = mission
        self.vehicles = {}
        for k, agent in enumerate(mission.agents):
            p = mission.to_enu(geo.p0[k]).copy()
            if on_ground:
                p[2] = 0.0
            self.vehicles[int(agent.id)] = FakeVehicle(p, on_ground=on_ground)
        self.answering = set(self.vehicles) if answering is None else answering
        self.actions: list[tuple[float, Action]] = []

    def views(self, now: float) -> dict[int, VehicleView]:
        out = {}
        for a, v in self.vehicles.items():
            if a in self.answering and v.alive:
                out[a] = VehicleView(True, v.p.copy(), now, v.mode, v.armed, v.landed)
            elif a in self.answering:
                out[a] = VehicleView(False, v.p.copy(), now - 99.0, v.mode, v.armed, v.landed)
        return out

    def apply(self, actions, now: float) -> Finished | None:
        done = None
        for action in each_action(actions):  # the tick's SendVelocities as one SendVelocity each
            self.actions.append((now, action))
            if isinstance(action, Finished):
                done = action
            else:
                self.vehicles[action.agent].apply(action, now)
        return done


def fly(
    mission,
    fleet: FakeFleet,
    *,
    until: float | None = None,
    t_max: float = 120.0,
    bus=None,
    on_tick=None,
) -> tuple[Coordinator, Finished]:
    bus = bus or EmbeddedControllers(make_controllers(mission))
    coord = Coordinator(mission, bus, until=until)
    dt = 1.0 / mission.control.rate_hz
    now = 0.0
    for _ in range(int(t_max / dt)):
        done = fleet.apply(coord.step(now, fleet.views(now)), now)
        if done is not None:
            return coord, done
        if on_tick is not None:
            done = fleet.apply(on_tick(coord, fleet, now), now)
            if done is not None:
                return coord, done
        for v in fleet.vehicles.values():
            v.advance(dt)
        now = round(now + dt, 9)
    raise AssertionError(f"run did not finish within {t_max} s (phase {coord.phase})")


def kinds(fleet: FakeFleet, agent: int | None = None) -> set[type]:
    return {
        type(a) for _, a in fleet.actions if agent is None or getattr(a, "agent", None) == agent
    }
