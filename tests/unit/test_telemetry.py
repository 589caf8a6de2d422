"""The telemetry table: each row, kept from its link's events, is what the link knows."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2
from support.minipx4 import HOLD, OFFBOARD, MiniPx4

from gcs_bearing.fleet.telemetry import TelemetryTable
from gcs_bearing.mavlink.events import (
    Connected,
    Event,
    LinkLost,
    LocalPosition,
    PositionReceived,
    RoundTripMeasured,
    StatusChanged,
    VehicleStatus,
)
from gcs_bearing.mavlink.link import VehicleLink


def row_from_link(link: VehicleLink) -> dict[str, object]:
    """The row as read from the link's own state, attribute by attribute."""
    pos, status = link.position, link.status
    return {
        "state": [math.nan] * 7
        if pos is None
        else [*pos.position_ned, *pos.velocity_ned, pos.received_at],
        "connected": link.connected,
        "mode": None if status is None else status.mode,
        "armed": None if status is None else status.armed,
        "landed": None
        if status is None or status.landed_state is None
        else status.landed_state == 1,
        "round_trip": math.nan if link.round_trip is None else link.round_trip,
    }


def row_of(table: TelemetryTable, k: int) -> dict[str, object]:
    return {
        "state": table.state[k, :7].tolist(),
        "connected": bool(table.connected[k]),
        "mode": table.mode[k],
        "armed": table.armed[k],
        "landed": table.landed[k],
        "round_trip": float(table.round_trip[k]),
    }


def same(a: dict[str, object], b: dict[str, object]) -> bool:
    def eq(x: object, y: object) -> bool:
        if isinstance(x, list):
            return len(x) == len(y) and all(eq(p, q) for p, q in zip(x, y, strict=True))  # type: ignore[arg-type]
        if isinstance(x, float) and isinstance(y, float):
            return (math.isnan(x) and math.isnan(y)) or x == y
        return x == y and type(x) is type(y)

    return a.keys() == b.keys() and all(eq(a[k], b[k]) for k in a)


class SyncingPx4(MiniPx4):
    """MiniPx4 that answers TIMESYNC requests (PX4 does), so the link measures round trips."""

    def _on_TIMESYNC(self, msg: object, now: float) -> None:
        if msg.tc1 == 0:  # type: ignore[attr-defined]
            self.send(mavlink2.MAVLink_timesync_message(int(now * 1e9) + 1, msg.ts1))  # type: ignore[attr-defined]


STEPS = st.lists(
    st.one_of(
        st.tuples(st.just("tick"), st.floats(0.005, 0.5)),  # the vehicle streams, time passes
        st.tuples(st.just("stream"), st.integers(10, 60)),  # that many exchanges 20 ms apart
        st.tuples(st.just("lose"), st.integers(1, 5)),  # frames lost on the way (a seq gap)
        st.tuples(st.just("reboot"), st.none()),
        st.tuples(st.just("stale"), st.integers(1, 5000)),  # a reordered, older position: dropped
        st.tuples(st.just("nan"), st.none()),  # a position no vehicle means: dropped
        st.tuples(st.just("silence"), st.floats(1.0, 4.0)),  # long enough to lose the link
        st.tuples(st.just("mode"), st.sampled_from([HOLD, OFFBOARD])),
        st.tuples(st.just("arm"), st.booleans()),
        st.tuples(st.just("landed"), st.sampled_from([1, 2])),
        st.tuples(st.just("move"), st.floats(-50, 50)),
        st.tuples(st.just("timesync"), st.floats(0.001, 0.2)),
        st.tuples(st.just("garbage"), st.binary(min_size=1, max_size=40)),
    ),
    min_size=1,
    max_size=40,
)


@settings(max_examples=60, deadline=None)
@given(steps=STEPS)
# Dropped positions after a loss (the fraction is below 1 and moves with every frame):
@example(steps=[("stream", 60), ("lose", 3), ("stream", 5), ("nan", None)])
@example(steps=[("stream", 60), ("lose", 3), ("stream", 5), ("stale", 100)])
@example(
    steps=[("stream", 60), ("lose", 3), ("stream", 5), ("reboot", None), ("stream", 5)],
)
def test_a_table_row_is_what_its_link_knows_after_any_stream(steps):
    link = VehicleLink(3, 3, link_timeout=1.0)
    peer = SyncingPx4()
    table = TelemetryTable([7, 3, 9])  # the link is row 1 of three
    now = 20.0  # the vehicle's time_boot_ms starts past 10 s: a "reboot" step can go back in it

    def feed(events: list) -> None:
        for event in events:
            table.apply(1, event)
            if isinstance(event, PositionReceived):  # the quality goes with each position
                fraction = link.quality.fraction()
                assert table.quality[1] == fraction or (
                    fraction is None and math.isnan(table.quality[1])
                )

    def check() -> None:
        assert same(row_of(table, 1), row_from_link(link)), (row_of(table, 1), row_from_link(link))

    def receive(data: bytes) -> None:
        feed(link.receive_datagram(data, now))
        check()  # after every datagram, whichever message it was

    def exchange() -> None:
        peer.tick(now)
        for data in peer.out:
            receive(data)
        peer.out.clear()
        feed(link.poll(now))
        for data in link.datagrams_to_send():
            peer.receive(data, now)

    for kind, value in steps:
        if kind == "tick":
            now += value
            exchange()
        elif kind == "stream":
            for _ in range(value):
                now += 0.02
                exchange()
        elif kind == "reboot":  # a position from a vehicle that just came back up (time_boot_ms 5)
            x, y, z = peer.position
            receive(mavlink2.MAVLink_local_position_ned_message(5, x, y, z, 0, 0, 0).pack(peer.mav))
            peer.mav.seq = (peer.mav.seq + 1) % 256
        elif kind in ("stale", "nan"):
            x, y, z = peer.position
            t_ms = max(0, int(now * 1000) - value) if kind == "stale" else int(now * 1000)
            if kind == "nan":
                x = math.nan
            receive(
                mavlink2.MAVLink_local_position_ned_message(t_ms, x, y, z, 0, 0, 0).pack(peer.mav)
            )
            peer.mav.seq = (peer.mav.seq + 1) % 256
        elif kind == "lose":
            peer.mav.seq = (peer.mav.seq + value) % 256
        elif kind == "silence":
            now += value
            feed(link.poll(now))
        elif kind == "mode":
            peer.custom_mode = value
            peer.next_heartbeat = now
        elif kind == "arm":
            peer.armed = value
            peer.next_heartbeat = now
        elif kind == "landed":
            peer.send(mavlink2.MAVLink_extended_sys_state_message(0, value))
        elif kind == "move":
            peer.position = peer.position + value
            peer.velocity = np.array([value / 10, -value / 10, 0.0])
        elif kind == "timesync":  # the vehicle answers our last request after `value` seconds
            now += value
            exchange()
        elif kind == "garbage":
            receive(value)
        check()
    # The other rows are nobody's: still unknown.
    for other in (0, 2):
        assert np.isnan(table.state[other]).all() and not table.connected[other]
        assert table.mode[other] is None and math.isnan(table.quality[other])


def test_the_daemons_views_are_its_links_state_in_enu():
    import yaml
    from support.fakefleet import CONFIGS

    from gcs_bearing.fleet.daemon import Daemon
    from gcs_bearing.fleet.views import FleetViews
    from gcs_bearing.mission import parse_mission

    data = yaml.safe_load((CONFIGS / "case3-mavlink.yaml").read_text())
    data["vehicles"]["frame"] = "shared"  # each local frame is the mission frame
    mission = parse_mission(data, "case3")
    daemon = Daemon(mission)
    agents = list(daemon.links)
    table = daemon.telemetry

    def tell(k: int, event: Event) -> None:  # as the transport hands the daemon a link's event
        table.apply(table.index[agents[k]], event)

    tell(2, PositionReceived(LocalPosition(10, (1.0, 2.0, -3.0), (0.5, -0.5, 0.25), 4.0), 0.9))
    tell(2, Connected(3, 1))
    tell(4, StatusChanged(None, VehicleStatus(OFFBOARD, "OFFBOARD", True, 4, 1)))
    tell(5, RoundTripMeasured(0.01))
    views = daemon.views()
    assert views.agents == tuple(daemon.links)
    np.testing.assert_array_equal(views.position[2], [2.0, 1.0, 3.0])  # NED -> ENU
    np.testing.assert_array_equal(views.velocity[2], [-0.5, 0.5, -0.25])
    assert views.received_at[2] == 4.0 and np.isnan(views.received_at[[0, 1, 3, 4, 5]]).all()
    assert views.connected.tolist() == [False, False, True, False, False, False]
    assert views.mode[4] == "OFFBOARD" and views.armed[4] is True and views.landed[4] is True
    assert views.offboard.tolist() == [False] * 4 + [True, False] and not views.disarmed.any()
    tell(3, StatusChanged(None, VehicleStatus(0, "HOLD", False, 4, 1)))
    assert daemon.views().disarmed.tolist() == [False] * 3 + [True, False, False]
    built = FleetViews.of({a: views[a] for a in views}, views.agents)  # from VehicleViews: the same
    assert built.offboard.tolist() == views.offboard.tolist() and not built.disarmed.any()
    assert views.round_trip[5] == 0.01
    before = views.position.copy()
    tell(2, PositionReceived(LocalPosition(11, (9.0, 9.0, 9.0), (0.0, 0.0, 0.0), 5.0), 0.9))
    np.testing.assert_array_equal(views.position, before)  # a tick's views do not move under it
    assert daemon.views().position[2].tolist() == [9.0, 9.0, -9.0]
    assert daemon.views().link_quality[2] == 0.9
    tell(2, LinkLost(1.5))
    assert not daemon.views().connected.any()


def test_a_vehicles_position_is_unknown_until_its_origin_then_in_the_mission_frame():
    import yaml
    from support.fakefleet import CONFIGS

    from gcs_bearing.fleet.daemon import Daemon
    from gcs_bearing.fleet.origins import Geodetic, LocalFrame
    from gcs_bearing.mission import parse_mission

    mission = parse_mission(yaml.safe_load((CONFIGS / "case3-mavlink.yaml").read_text()), "c3")
    daemon = Daemon(mission)
    table = daemon.telemetry
    row = table.index[3]
    pos = LocalPosition(10, (1.0, 2.0, -3.0), (0.5, -0.5, 0.25), 4.0)  # NED, its own frame
    table.apply(row, PositionReceived(pos, 1.0))
    assert np.isnan(daemon.views().position[row]).all()  # where is its origin?
    o = mission.origin
    spawn = Geodetic(o.lat + 0.0001, o.lon - 0.0002, o.alt + 1.0)
    daemon.frames.set(row, spawn)
    frame = LocalFrame.between(spawn, Geodetic(o.lat, o.lon, o.alt))
    views = daemon.views()
    np.testing.assert_allclose(views.position[row], frame.to_mission([2.0, 1.0, 3.0]))
    np.testing.assert_allclose(views.velocity[row], frame.velocity_to_mission([-0.5, 0.5, -0.25]))
