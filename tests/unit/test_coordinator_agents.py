"""A follower's controller that goes silent is handled like a lost link (issue 5)."""

from __future__ import annotations

from support.fakefleet import FakeFleet, case3, fly

from gcs_bearing.fleet import sequence as co


class SilencingBus:
    """Embedded controllers, except that ``silent`` followers stop answering between two times."""

    def __init__(self, mission, silent: int, since: float, until: float) -> None:
        self.inner = co.EmbeddedControllers(co.make_controllers(mission))
        self.silent, self.since, self.until = silent, since, until
        self.frozen: co.Command | None = None
        self.t = 0.0

    def publish(self, bearings, now):
        self.t = bearings[0].t if bearings else self.t
        self.inner.publish(bearings, now)

    def commands(self, now):
        out = dict(self.inner.commands(now))
        if self.since <= self.t < self.until:
            self.frozen = self.frozen or out[self.silent]
            out[self.silent] = self.frozen  # its last command, growing old
        else:
            self.frozen = None
        return out


def test_a_silent_controller_holds_the_fleet_and_ends_with_exit_3_naming_it():
    m = case3(grace=2.0)
    fleet = FakeFleet(m)
    bus = SilencingBus(m, silent=4, since=2.0, until=1e9)
    coord, done = fly(m, fleet, until=30.0, bus=bus)
    assert done.code == co.EXIT_LOST
    assert "agent 4" in done.reason and "controller" in done.reason and "grace" in done.reason
    assert {a.agent for _, a in fleet.actions if isinstance(a, co.RequestHold)} == {1, 2, 3, 4, 5, 6}


def test_a_controller_back_within_grace_resumes_the_run():
    m = case3(grace=5.0)
    fleet = FakeFleet(m)
    bus = SilencingBus(m, silent=4, since=2.0, until=4.0)
    coord, done = fly(m, fleet, until=15.0, bus=bus)
    assert done.code == 0, done.reason
    assert any("resumed" in e for e in coord.events) or coord.summary().formation_error < 0.15
