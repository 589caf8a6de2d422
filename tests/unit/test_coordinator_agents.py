"""A follower's controller that goes silent is handled like a lost link."""

from __future__ import annotations

import numpy as np
from support.fakefleet import FakeFleet, case3, fly

from gcs_bearing.control.controllers import EmbeddedControllers
from gcs_bearing.control.follower import CommandRows, make_controllers
from gcs_bearing.exit_codes import EXIT_LOST
from gcs_bearing.fleet.actions import RequestHold


class SilencingBus(EmbeddedControllers):
    """Embedded controllers, except that the ``silent`` follower stops answering
    between two times."""

    def __init__(self, mission, silent: int, since: float, until: float) -> None:
        super().__init__(make_controllers(mission))
        self.k = self.layout.followers.index(silent)
        self.since, self.until = since, until
        self.frozen: tuple[np.ndarray, float] | None = None
        self.t = 0.0

    def publish(self, rows):
        self.t = rows.t
        super().publish(rows)

    def commands(self):
        out = super().commands()
        u, stamp = out.u.copy(), out.stamp.copy()
        if self.since <= self.t < self.until:
            self.frozen = self.frozen or (u[self.k].copy(), float(stamp[self.k]))
            u[self.k], stamp[self.k] = self.frozen  # its last command, growing old
        else:
            self.frozen = None
        return CommandRows(u, stamp)


def test_a_silent_controller_holds_the_fleet_and_ends_with_exit_3_naming_it():
    m = case3(grace=2.0)
    fleet = FakeFleet(m)
    bus = SilencingBus(m, silent=4, since=2.0, until=1e9)
    _, done = fly(m, fleet, until=30.0, bus=bus)
    assert done.code == EXIT_LOST
    assert "agent 4" in done.reason and "controller" in done.reason and "grace" in done.reason
    assert {a.agent for _, a in fleet.actions if isinstance(a, RequestHold)} == {1, 2, 3, 4, 5, 6}


def test_a_controller_back_within_grace_resumes_the_run():
    m = case3(grace=5.0)
    fleet = FakeFleet(m)
    bus = SilencingBus(m, silent=4, since=2.0, until=4.0)
    coord, done = fly(m, fleet, until=15.0, bus=bus)
    assert done.code == 0, done.reason
    assert any("resumed" in e for e in coord.events) or coord.summary().formation_error < 0.15
