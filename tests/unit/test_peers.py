"""Several coordinators, one fleet: `Coordinator(owned=...)` and the vehicle states they share.

The coordinators are driven in memory over one fake fleet (tests/support/fakefleet.py's
FakeFleet); the state payloads of gcs_bearing/fleet/peers.py are checked as bytes. The real
processes over UDP and zenoh are in tests/e2e/test_owners.py.
"""

from __future__ import annotations

import numpy as np
import pytest
from support.fakefleet import FakeFleet, case3

from gcs_bearing.control.controllers import EmbeddedControllers
from gcs_bearing.control.follower import make_controllers
from gcs_bearing.exit_codes import EXIT_DONE
from gcs_bearing.fleet.actions import Finished, SendVelocity, each_action
from gcs_bearing.fleet.peers import PeerVehicles, parse_owned
from gcs_bearing.fleet.sequence import Coordinator
from gcs_bearing.fleet.views import FleetViews, VehicleView

A, B = frozenset({1, 3, 4}), frozenset({2, 5, 6})


def fly_two(mission, fleet: FakeFleet, *, until: float, t_max: float = 60.0):
    coords = [
        Coordinator(
            mission,
            EmbeddedControllers([c for c in make_controllers(mission) if c.follower in owned]),
            until=until,
            owned=owned,
        )
        for owned in (A, B)
    ]
    done: dict[int, Finished] = {}
    dt = 1.0 / mission.control.rate_hz
    now = 0.0
    for _ in range(int(t_max / dt)):
        views = fleet.views(now)
        for k, c in enumerate(coords):
            if k not in done:
                actions = c.step(now, views)
                assert all(
                    isinstance(a, Finished) or a.agent in c.owned for a in each_action(actions)
                )
                finished = fleet.apply(actions, now)
                if finished is not None:
                    done[k] = finished
        if len(done) == 2:
            return coords, done
        for v in fleet.vehicles.values():
            v.advance(dt)
        now = round(now + dt, 9)
    raise AssertionError("the two coordinators did not both finish")


def test_two_coordinators_owning_halves_form_the_fleet_and_address_only_their_own():
    m = case3()
    fleet = FakeFleet(m)
    coords, done = fly_two(m, fleet, until=10.0)
    assert {d.code for d in done.values()} == {EXIT_DONE}
    for c in coords:  # each measures the whole fleet's error from the shared views
        assert c.stats.xi_norm[0] > 2.0 and c.stats.xi_norm[-1] < 0.1, c.stats.xi_norm[-1]
    by_agent = {a.agent for _, a in fleet.actions if isinstance(a, SendVelocity)}
    assert by_agent == {3, 4, 5, 6}


def test_a_coordinator_refuses_to_own_an_agent_outside_the_mission():
    with pytest.raises(ValueError, match="not in the mission"):
        Coordinator(case3(), EmbeddedControllers([]), owned={1, 99})


def test_parse_owned_reads_ids_and_ranges_and_names_what_is_wrong():
    assert parse_owned("1-3,5", range(1, 7)) == {1, 2, 3, 5}
    with pytest.raises(ValueError, match=r"9.*not in the mission"):
        parse_owned("1,9", range(1, 7))
    with pytest.raises(ValueError, match="backwards"):
        parse_owned("4-2", range(1, 7))
    with pytest.raises(ValueError, match="not an agent id"):
        parse_owned("one", range(1, 7))


def _view(**kw):
    base = {
        "connected": True,
        "position": np.array([1.0, 2.0, 10.0]),
        "received_at": 9.95,
        "mode": "OFFBOARD",
        "armed": True,
        "landed": False,
        "velocity": np.array([0.5, -0.25, 0.0]),
        "link_quality": 0.9,
        "round_trip": 0.004,
    }
    base.update(kw)
    return VehicleView(**base)


def test_a_vehicle_state_crosses_as_bytes_onto_the_peers_clock():
    ours = PeerVehicles([], speed=2.0)
    theirs = PeerVehicles([5], speed=2.0)
    # Ours: coordinator clock 10.0 at wall 1000.0; the position arrived 0.05 s (clock) ago.
    theirs.offer(ours.encode(5, _view(), now=10.0, wall=1000.0))
    (view,) = theirs.views(now=50.0, wall=1000.01, make_view=VehicleView).values()
    assert view.connected and view.mode == "OFFBOARD" and view.armed and view.landed is False
    assert np.allclose(view.position, [1.0, 2.0, 10.0]) and np.allclose(
        view.velocity, [0.5, -0.25, 0.0]
    )
    # 0.05 clock-s old when sent, then 0.01 wall-s (0.02 clock-s at speed 2) on the way.
    assert view.received_at == pytest.approx(50.0 - 0.07)
    assert view.link_quality == pytest.approx(0.9) and view.round_trip == pytest.approx(0.004)


def test_unknowns_stay_unknown_and_a_silent_peer_makes_its_vehicles_disconnected():
    p = PeerVehicles([5], link_timeout=1.0)
    p.offer(
        PeerVehicles([]).encode(
            5,
            _view(
                position=None,
                received_at=None,
                armed=None,
                mode=None,
                link_quality=None,
                round_trip=None,
            ),
            now=1.0,
            wall=100.0,
        )
    )
    view = p.views(now=1.0, wall=100.5, make_view=VehicleView)[5]
    assert (
        view.position is None
        and view.received_at is None
        and view.armed is None
        and view.mode is None
    )
    assert view.connected and view.link_quality is None and view.round_trip is None
    assert not p.views(now=3.0, wall=101.5, make_view=VehicleView)[5].connected


def test_bad_foreign_and_older_states_are_counted_and_dropped():
    p = PeerVehicles([5])
    enc = PeerVehicles([]).encode
    p.offer(b"\x01\x04garbage")
    p.offer(enc(3, _view(), now=1.0, wall=100.0))  # agent 3 is not a peer's vehicle
    p.offer(enc(5, _view(mode="OFFBOARD"), now=1.0, wall=100.0))
    p.offer(enc(5, _view(mode="HOLD"), now=1.0, wall=99.0))  # older: reordered on the way
    bad = bytearray(enc(5, _view(), now=1.0, wall=100.0))
    bad[20:28] = np.float64(np.nan).tobytes()  # a NaN where a number must be
    p.offer(bytes(bad))
    assert (p.bad_payloads, p.foreign, p.received) == (2, 1, 1)
    assert p.views(now=1.0, wall=100.0, make_view=VehicleView)[5].mode == "OFFBOARD"


def test_with_endpoints_replaces_the_zenoh_endpoints_and_validates_them():
    m = case3().with_endpoints(["tcp/127.0.0.1:7450"], ["tcp/127.0.0.1:7447"])
    assert m.bus.zenoh.listen == ["tcp/127.0.0.1:7450"] and m.bus.zenoh.connect == [
        "tcp/127.0.0.1:7447"
    ]
    assert (
        case3().with_endpoints(connect=["tcp/127.0.0.1:7447"]).bus.zenoh.listen
        == case3().bus.zenoh.listen
    )
    with pytest.raises(ValueError, match="listen"):  # the same model as a mission file's bus.zenoh
        case3().with_endpoints([7450])


def test_a_fleets_states_encode_at_once_byte_for_byte_as_one_record_each_and_cross_as_one_sample():
    views = {
        1: VehicleView(
            True,
            np.array([1.0, -2.0, 10.0]),
            99.5,
            "OFFBOARD",
            True,
            False,
            np.array([0.5, 0.25, -0.1]),
            0.96,
            0.031,
        ),
        3: VehicleView(False, None, None, None, None, None, None, None, None),
        4: VehicleView(True, np.array([4.0, 5.0, 6.0]), 99.9, "HOLD", False, True, None, None, 0.2),
    }
    fleet = FleetViews.of(views, (1, 2, 3, 4))
    ours = PeerVehicles({2, 5, 6}, speed=2.0)
    batch = ours.encode_fleet(fleet, (1, 3, 4), now=100.0, wall=1.7e9)
    assert batch == b"".join(ours.encode(a, views[a], 100.0, 1.7e9) for a in (1, 3, 4))
    theirs = PeerVehicles({1, 3, 4}, speed=2.0)
    theirs.offer_many(batch)
    got = theirs.views(50.0, 1.7e9, VehicleView)
    assert sorted(got) == [1, 3, 4] and got[3].position is None and got[4].velocity is None
    np.testing.assert_allclose(got[1].position, [1.0, -2.0, 10.0])
    assert got[1].received_at == pytest.approx(50.0 - 0.5)  # 0.5 s old on either clock
    theirs.offer_many(batch[:-1])  # a torn sample: counted once, nothing taken from it
    assert theirs.bad_payloads == 1


def test_peer_states_fill_the_fleet_views_as_their_vehicle_views_read():
    state = VehicleView(
        True,
        np.array([1.0, 2.0, 3.0]),
        9.0,
        "OFFBOARD",
        True,
        False,
        np.array([0.1, 0.0, 0.0]),
        0.9,
        0.02,
    )
    ours = PeerVehicles({2, 5, 6})
    theirs = PeerVehicles({1, 3, 4})
    theirs.offer(ours.encode(1, state, 10.0, 5000.0))
    theirs.offer(ours.encode(3, VehicleView(True, None, None, "HOLD"), 10.0, 5000.0))
    fleet = FleetViews.unknown((1, 2, 3, 4))
    theirs.fill(fleet, 20.0, 5000.5)
    want = theirs.views(20.0, 5000.5, VehicleView)
    for agent in (1, 3):
        got, exp = fleet[agent], want[agent]
        assert (
            got.connected,
            got.received_at,
            got.mode,
            got.armed,
            got.landed,
            got.link_quality,
            got.round_trip,
        ) == (
            exp.connected,
            exp.received_at,
            exp.mode,
            exp.armed,
            exp.landed,
            exp.link_quality,
            exp.round_trip,
        )
        assert (got.position is None) == (exp.position is None)
    np.testing.assert_array_equal(fleet[1].velocity, want[1].velocity)
    assert fleet[4] == VehicleView()  # never heard from
