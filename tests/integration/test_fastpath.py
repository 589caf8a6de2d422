"""The fast paths agree with their references byte for byte: MAVLink framing (pymavlink),
bus payloads (BearingSample/CommandSample.encode) and batched controllers (FollowerController)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.bus.agent import BatchedControllers
from gcs_bearing.bus.payloads import BearingBatch, BearingSample, CommandBatch, CommandSample
from gcs_bearing.control import formation
from gcs_bearing.fleet.sequence import follower_bearings, make_controllers
from gcs_bearing.mavlink import codec as fastpath
from gcs_bearing.mavlink.link import (
    TYPE_MASK_POSITION,
    TYPE_MASK_VELOCITY,
    FleetSetpoints,
    NonFiniteSetpoint,
    VehicleLink,
)
from gcs_bearing.mission import load_mission


def test_the_fast_path_is_available_with_the_pinned_dependencies():
    # fastcrc is a dependency (pyproject.toml): every test below runs, none is skipped.
    assert fastpath.available()

CASES = Path(__file__).resolve().parents[2] / "configs"
f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
byte = st.integers(0, 255)


def _reference_setpoint(src: tuple[int, int], target: tuple[int, int], seq: int, t_ms: int, mask: int,
                        x: float, y: float, z: float, vx: float, vy: float, vz: float) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    mav.seq = seq
    msg = mavlink2.MAVLink_set_position_target_local_ned_message(
        t_ms, target[0], target[1], 1, mask, x, y, z, vx, vy, vz, 0.0, 0.0, 0.0, 0.0, 0.0)
    return bytes(msg.pack(mav))


@settings(max_examples=300, deadline=None)
@given(src=st.tuples(byte, byte), target=st.tuples(byte, byte), seq=byte, t_ms=st.integers(0, 2**32 - 1),
       mask=st.sampled_from([TYPE_MASK_VELOCITY, TYPE_MASK_POSITION, 0]),
       values=st.lists(st.one_of(st.just(0.0), f32), min_size=6, max_size=6))
def test_setpoint_frames_equal_pymavlink_pack_byte_for_byte(src, target, seq, t_ms, mask, values):
    fast = fastpath.SetpointFrames(src[0], src[1], target[0], target[1], 1)
    assert fast.pack(seq, t_ms, mask, *values) == _reference_setpoint(src, target, seq, t_ms, mask, *values)


def test_setpoint_frame_with_a_zero_tail_is_trimmed_as_pymavlink_trims_it():
    # coordinate frame 0 and target 0/0: MAVLink 2 drops the trailing zero bytes of the payload.
    fast = fastpath.SetpointFrames(255, 190, 0, 0, 0)
    mav = mavlink2.MAVLink(None, 255, 190)
    ref = mavlink2.MAVLink_set_position_target_local_ned_message(
        7, 0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(mav)
    got = fast.pack(0, 7, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert got == bytes(ref) and got[1] < mavlink2.MAVLink_set_position_target_local_ned_message.unpacker.size


@settings(max_examples=100, deadline=None)
@given(targets=st.lists(st.tuples(byte, byte, st.sampled_from([1, 0])), min_size=1, max_size=12),
       seq=byte, t_ms=st.integers(0, 2**32 - 1), data=st.data())
def test_a_setpoint_batch_equals_each_vehicles_own_frames_byte_for_byte(targets, seq, t_ms, data):
    frames = [fastpath.SetpointFrames(255, 190, ts, tc, frame) for ts, tc, frame in targets]
    rows = np.array(data.draw(st.lists(st.integers(0, len(frames) - 1), min_size=1, max_size=12)))
    values = np.array(data.draw(st.lists(st.lists(st.one_of(st.just(0.0), f32), min_size=6, max_size=6),
                                         min_size=len(rows), max_size=len(rows))))
    seqs = (seq + np.arange(len(rows))) % 256
    boot = np.full(len(rows), t_ms, dtype=np.uint32)
    got = fastpath.SetpointBatch(frames).pack(rows, seqs, boot, TYPE_MASK_VELOCITY, values[:, :3], values[:, 3:])
    want = [frames[r].pack(int(s), t_ms, TYPE_MASK_VELOCITY, *v) for r, s, v in zip(rows, seqs, values.tolist())]
    assert got == want  # rows with a zero coordinate frame are trimmed as pymavlink trims them


@pytest.mark.parametrize(("kept", "packed"), [(True, False), (False, False), (True, True)],
                         ids=["one-batch-for-the-run", "a-batch-per-tick", "packed-then-sent-by-the-caller"])
def test_fleet_setpoints_queue_what_each_links_own_setpoint_would_queue(kept, packed):
    key = bytes(range(32))

    def fleet() -> list[VehicleLink]:  # two unsigned links, one signed, sysids reused
        links = [VehicleLink(1, 1), VehicleLink(2, 1), VehicleLink(3, 3, signing_key=key)]
        links[1].poll(0.7311)  # its time_boot_ms origin is set before the batch exists; the others' by it
        for link in links:
            link.datagrams_to_send()  # the first heartbeats
        return links

    batched, single = fleet(), fleet()
    batch = FleetSetpoints(batched)
    v = np.array([[1.5, -2.0, 0.25], [0.0, 0.0, 0.0], [3.0, 1.0, -1.0]])
    for tick in range(260):  # the sequence numbers advance in step, and wrap past 255 alike
        now = 2.0 + 0.0213 * tick
        if not kept:
            batch = FleetSetpoints(batched)
        if packed:  # the daemon's way: the frames handed back, the counts after the wire
            rows, frames, refused = batch.pack_velocity_ned(np.array([2, 0, 1]), v[[2, 0, 1]], now)
            assert refused == [] and rows.tolist() == [0, 1]  # the signed link queued its own
            for r, frame in zip(rows.tolist(), frames, strict=True):
                batched[r].queue_frame(frame)
            if tick % 2:
                batch.settle()  # else the next pack settles first
        else:
            assert batch.set_velocity_ned(np.array([2, 0, 1]), v[[2, 0, 1]], now) == []
        for link, row in zip(single, v, strict=True):
            link.set_velocity_ned(row.tolist(), now)
        if tick % 100 == 0 or tick > 250:
            batched[0].poll(now + 1.0)  # a heartbeat of the link's own in between takes the next seq
            single[0].poll(now + 1.0)
    batch.settle()
    for a, b in zip(batched, single, strict=True):
        if a.signed:  # signatures carry a timestamp of their own: compare what the vehicle decodes
            assert len(a.datagrams_to_send()) == len(b.datagrams_to_send()) >= 260
        else:
            assert a.datagrams_to_send() == b.datagrams_to_send()
        assert a.counters == b.counters


def test_fleet_setpoints_refuse_a_non_finite_row_and_send_the_others():
    links = [VehicleLink(1, 1), VehicleLink(2, 2), VehicleLink(3, 3)]
    for link in links:
        link.datagrams_to_send()
    bad = np.array([[1.0, 0.0, 0.0], [np.nan, 0.0, 0.0], [1e39, 0.0, 0.0]])
    refused = FleetSetpoints(links).set_velocity_ned(np.arange(3), bad, 1.0)
    assert [type(e) for e in refused] == [NonFiniteSetpoint, NonFiniteSetpoint]
    assert "vehicle 2" in str(refused[0]) and "vehicle 3" in str(refused[1])
    assert [len(link.datagrams_to_send()) for link in links] == [1, 0, 0]
    assert [link.counters.setpoints_sent for link in links] == [1, 0, 0]


@settings(max_examples=300, deadline=None)
@given(sysid=byte, compid=byte, seq=byte, t_ms=st.integers(0, 2**32 - 1),
       values=st.lists(st.one_of(st.just(0.0), f32), min_size=6, max_size=6))
def test_local_position_decode_equals_pymavlink_decode(sysid, compid, seq, t_ms, values):
    mav = mavlink2.MAVLink(None, sysid, compid)
    mav.seq = seq
    frame = bytes(mavlink2.MAVLink_local_position_ned_message(t_ms, *values).pack(mav))
    ref = mavlink2.MAVLink(None, 1, 1).decode(bytearray(frame))
    got = fastpath.decode_local_position(frame)
    assert got is not None
    assert got[:2] == (ref._header.srcSystem, ref._header.srcComponent)
    assert got[2] == (ref.time_boot_ms, ref.x, ref.y, ref.z, ref.vx, ref.vy, ref.vz)


def test_local_position_decode_refuses_bad_crc_signed_and_other_messages():
    mav = mavlink2.MAVLink(None, 3, 1)
    frame = bytearray(mavlink2.MAVLink_local_position_ned_message(10, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0).pack(mav))
    bad = bytearray(frame)
    bad[12] ^= 0x40
    assert fastpath.decode_local_position(bytes(bad)) is None
    signed = bytearray(frame)
    signed[2] = 1  # MAVLINK_IFLAG_SIGNED
    assert fastpath.decode_local_position(bytes(signed)) is None
    hb = mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav)
    assert fastpath.decode_local_position(bytes(hb)) is None
    assert fastpath.decode_local_position(bytes(frame[:-1])) is None


def test_link_setpoints_decode_with_pymavlink_to_what_was_asked():
    link = VehicleLink(7, 7)
    link.datagrams_to_send()  # the first heartbeat
    link.set_velocity_ned((1.5, -2.0, 0.25), now=3.0)
    link.set_position_ned((4.0, 5.0, -10.0), now=3.5)
    frames = link.datagrams_to_send()
    parser = mavlink2.MAVLink(None, 7, 1)
    v, p = (parser.decode(bytearray(f)) for f in frames)
    assert (v.target_system, v.type_mask, v.vx, v.vy, v.vz) == (7, TYPE_MASK_VELOCITY, 1.5, -2.0, 0.25)
    assert (p.type_mask, p.x, p.y, p.z, p.vx) == (TYPE_MASK_POSITION, 4.0, 5.0, -10.0, 0.0)
    assert p.time_boot_ms - v.time_boot_ms == 500
    assert (v._header.seq + 1) & 0xFF == p._header.seq  # the codec's sequence kept in step


def test_link_takes_the_same_position_from_the_fast_path_and_from_pymavlink():
    vehicle = mavlink2.MAVLink(None, 5, 1)
    frame = bytes(mavlink2.MAVLink_local_position_ned_message(1234, 1.0, -2.0, -10.0, 0.5, 0.0, -0.1).pack(vehicle))
    fast, slow = VehicleLink(5, 5), VehicleLink(5, 5)
    slow._fast_position = False
    for link in (fast, slow):
        link.receive_datagram(frame, now=1.0)
    assert fast.position == slow.position and fast.position is not None
    assert fast.counters.received == slow.counters.received == 1
    foreign = bytes(mavlink2.MAVLink_local_position_ned_message(1, 9.0, 9.0, 9.0, 0, 0, 0).pack(
        mavlink2.MAVLink(None, 6, 1)))
    fast.receive_datagram(foreign, now=1.1)
    assert fast.counters.foreign_packets == 1 and fast.position.position_ned == (1.0, -2.0, -10.0)


_value = st.one_of(st.sampled_from([0.0, -0.0, math.nan, math.inf]), st.floats(-1e3, 1e3, width=32))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 2_000), st.lists(_value, min_size=6, max_size=6),
                          st.sampled_from(["ok", "ok", "crc", "foreign", "signed-flag", "short"])),
                min_size=1, max_size=25))
def test_a_position_stream_leaves_the_fast_path_and_pymavlink_in_the_same_state(stream):
    """Reordered, trimmed (zero tail), NaN, corrupted, foreign and truncated positions: the
    single-frame fast path must end in the state pymavlink's decode leaves, counter for counter."""
    vehicle, other = mavlink2.MAVLink(None, 5, 1), mavlink2.MAVLink(None, 6, 1)
    fast, slow = VehicleLink(5, 5), VehicleLink(5, 5)
    slow._fast_position = False
    for k, (t_ms, values, kind) in enumerate(stream):
        sender = other if kind == "foreign" else vehicle
        frame = bytearray(mavlink2.MAVLink_local_position_ned_message(t_ms, *values).pack(sender))
        if kind == "crc":
            frame[-1] ^= 0x5A
        elif kind == "signed-flag":
            frame[2] = 1
        elif kind == "short":
            frame = frame[:-3]
        for link in (fast, slow):
            link.receive_datagram(bytes(frame), now=1.0 + 0.02 * k)
        assert fast.position == slow.position
    assert fast.counters == slow.counters
    assert fast.last_heard == slow.last_heard and fast.quality.fraction() == slow.quality.fraction()


def test_a_link_without_position_events_still_takes_every_position():
    vehicle = mavlink2.MAVLink(None, 5, 1)
    quiet, loud = VehicleLink(5, 5, position_events=False), VehicleLink(5, 5)
    quiet.datagrams_to_send()  # the first heartbeat
    for k in range(3):
        frame = bytes(mavlink2.MAVLink_local_position_ned_message(100 + k, k, 0, -10, 0, 0, 0).pack(vehicle))
        assert quiet.receive_datagram(frame, now=1.0 + k) == []  # nothing to hand the owner, nothing to send
        assert len(loud.receive_datagram(frame, now=1.0 + k)) == 1
        assert not quiet.has_output
        assert quiet.position == loud.position and quiet.last_heard == 1.0 + k
    assert quiet.counters == loud.counters


def test_bearing_and_command_batches_equal_the_sample_encoders():
    rng = np.random.default_rng(3)
    ij = np.array([[3, 1], [3, 2], [4, 1], [4, 3]])
    beta = rng.normal(size=(4, 2))
    beta /= np.linalg.norm(beta, axis=1, keepdims=True)
    got = BearingBatch(ij, 2).encode(beta, 1.25, 1.7e9)
    assert got == [BearingSample(int(i), int(j), tuple(float(x) for x in b), 1.25, 1.7e9).encode()
                   for (i, j), b in zip(ij, beta, strict=True)]
    assert BearingSample.decode(got[2]).beta == tuple(beta[2])
    u = rng.normal(size=(2, 3))
    cmds = CommandBatch(np.array([3, 4]), 3).encode(u, 0.5, 2.0, 1.7e9)
    assert cmds == [CommandSample(k, tuple(float(x) for x in row), 2.0, 1.7e9, 0.5).encode()
                    for k, row in zip((3, 4), u, strict=True)]


@pytest.mark.parametrize("case", ["case1.yaml", "case2.yaml", "case3.yaml", "case4.yaml"])
def test_batched_controllers_give_each_followers_own_command(case):
    path = CASES / case
    if not path.exists():
        pytest.fail(f"missing mission {path}")
    mission = load_mission(path)
    geo = mission.geometry()
    pairs, _ = formation.follower_edges(geo.edges, geo.n_leaders)
    rng = np.random.default_rng(5)
    p = geo.p_star + rng.normal(scale=0.7, size=geo.p_star.shape)
    beta = formation.bearings(p, pairs)
    rows = follower_bearings(geo.ids, pairs, beta, np.zeros(len(pairs)), t=2.5)
    controllers = make_controllers(mission)
    batch = BatchedControllers(controllers)
    got = batch.commands(rows)
    want = np.array([c.command(r).velocity for c, r in zip(controllers, rows, strict=True)])
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    assert all(math.isfinite(x) for x in got.ravel())


def _case3_rows(prefix: str, seed: int):
    """case 3 on a private bus prefix, with measured β of a perturbed formation and edge stamps."""
    from gcs_bearing.mission import Bus

    mission = load_mission(CASES / "case3.yaml").model_copy(
        update={"bus": Bus(prefix=f"test/{prefix}{id(object())}")})
    geo = mission.geometry()
    pairs, _ = formation.follower_edges(geo.edges, geo.n_leaders)
    rng = np.random.default_rng(seed)
    beta = formation.bearings(geo.p_star + rng.normal(scale=0.5, size=geo.p_star.shape), pairs)
    return mission, geo, pairs, beta, rng.uniform(9.0, 10.0, size=len(pairs))


def test_the_batched_bus_gives_the_same_commands_and_stamps_for_rows_as_for_per_follower_bearings():
    from gcs_bearing.bus.agent import BusControllers

    mission, geo, pairs, beta, edge_stamp = _case3_rows("rows", 8)
    bus = BusControllers(mission)
    try:
        bus.publish(follower_bearings(geo.ids, pairs, beta, edge_stamp, t=3.0), 10.0)
        want = {i: (c.velocity.copy(), c.stamp) for i, c in bus.commands(10.0).items()}
        u, stamp = bus.publish_rows(beta, edge_stamp, 3.0, 10.0)
        followers = [int(i) for i in geo.ids[geo.n_leaders:]]
        assert bus.row_layout is not None and [f for f, _ in bus.row_layout] == followers
        np.testing.assert_array_equal(u, np.array([want[f][0] for f in followers]))
        np.testing.assert_array_equal(stamp, [want[f][1] for f in followers])
        # ... and commands() still answers as a mapping after publish_rows.
        got = bus.commands(10.0)
        assert {f: (tuple(c.velocity), c.stamp) for f, c in got.items()} == \
            {f: (tuple(v), st) for f, (v, st) in want.items()}
    finally:
        bus.close()


@pytest.mark.parametrize("via", ["publish", "publish_rows"])
@pytest.mark.parametrize("remote", [False, True], ids=["same-session", "over-tcp"])
def test_batched_bus_puts_every_bearing_and_command_once_someone_listens(remote, via):
    import socket
    import time

    from gcs_bearing.bus.agent import BusControllers
    from gcs_bearing.bus.payloads import Keys, open_session
    from gcs_bearing.mission import Bus, ZenohConfig

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    prefix = f"test/batched{time.monotonic_ns()}"
    listen = [f"tcp/127.0.0.1:{port}"] if remote else []
    mission = load_mission(CASES / "case3.yaml").model_copy(
        update={"bus": Bus(prefix=prefix, zenoh=ZenohConfig(listen=listen))})
    geo = mission.geometry()
    pairs, _ = formation.follower_edges(geo.edges, geo.n_leaders)
    beta = formation.bearings(geo.p_star, pairs)
    bus = BusControllers(mission)
    watcher = open_session(Bus(prefix=prefix, zenoh=ZenohConfig(connect=listen))) if remote else bus.session
    keys = Keys(mission.bus.prefix)
    bearings: dict[str, BearingSample] = {}
    commands: dict[str, CommandSample] = {}
    try:
        tick = 0.0

        def publish() -> None:
            nonlocal tick
            tick += 1.0
            if via == "publish_rows":
                bus.publish_rows(beta, np.full(len(pairs), tick), tick, tick)
            else:
                bus.publish(follower_bearings(geo.ids, pairs, beta, np.full(len(pairs), tick), t=tick), tick)

        publish()  # nobody listens yet: zenoh would drop these puts anyway
        subs = [watcher.declare_subscriber(keys.all_bearings(), lambda s: bearings.__setitem__(
                    str(s.key_expr), BearingSample.decode(s.payload.to_bytes()))),
                watcher.declare_subscriber(keys.all_cmds(), lambda s: commands.__setitem__(
                    str(s.key_expr), CommandSample.decode(s.payload.to_bytes())))]
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and (len(bearings) < len(pairs) or len(commands) < geo.n_followers):
            publish()
            time.sleep(0.02)
        for sub in subs:
            sub.undeclare()
    finally:
        if remote:
            watcher.close()
        bus.close()
    assert set(bearings) == {keys.bearing(int(geo.ids[i]), int(geo.ids[j])) for i, j in pairs}
    assert set(commands) == {keys.cmd(int(i)) for i in geo.ids[geo.n_leaders:]}
    assert all(len(c.u) == geo.d and all(math.isfinite(x) for x in c.u) for c in commands.values())


def test_a_coordinator_owning_some_followers_hands_the_batched_bus_only_their_rows():
    from gcs_bearing.bus.agent import BusControllers
    from gcs_bearing.fleet.sequence import Coordinator

    mission, geo, _pairs, beta, edge_stamp = _case3_rows("ownrows", 9)
    full, part = BusControllers(mission), BusControllers(mission, followers={4, 6})
    try:
        everyone = Coordinator(mission, full)
        some = Coordinator(mission, part, owned={1, 2, 4, 6})
        assert everyone._row_bus and some._row_bus
        u_all, stamp_all = everyone._controllers(beta, edge_stamp, 3.0, 10.0)
        u, stamp = some._controllers(beta, edge_stamp, 3.0, 10.0)
    finally:
        full.close()
        part.close()
    followers = [int(i) for i in geo.ids[geo.n_leaders:]]
    mine = np.array([f in (4, 6) for f in followers])
    np.testing.assert_array_equal(u[mine], u_all[mine])
    np.testing.assert_array_equal(stamp[mine], stamp_all[mine])
    assert np.isnan(stamp[~mine]).all() and (u[~mine] == 0).all()


def test_a_daemon_puts_the_same_bytes_on_every_link_for_a_velocity_batch_as_for_one_action_per_vehicle():
    from gcs_bearing.fleet import sequence as co  # noqa: PLC0415

    mission = load_mission(Path(__file__).resolve().parents[2] / "configs" / "case3-mavlink.yaml")
    batched, single = co.Daemon(mission), co.Daemon(mission)  # embedded controllers, no sockets
    rng = np.random.default_rng(7)
    for tick in range(3):
        now = 1.0 + 0.02 * tick
        v = rng.normal(0.0, 2.0, (4, 3))
        leader = co.SendPosition(1, np.array([9.0, 9.0, 10.0]))
        # Followers 3-5 in one batch and 6 on its own, as a mixed tick would carry them.
        batched._execute([leader, co.SendVelocities((3, 4, 5), v[:3]), co.SendVelocity(6, v[3])], now)
        single._execute([leader, *(co.SendVelocity(a, v[k]) for k, a in enumerate((3, 4, 5, 6)))], now)
        for agent in (1, 3, 4, 5, 6):
            assert batched.links[agent].datagrams_to_send() == single.links[agent].datagrams_to_send(), agent
    assert batched.stats.setpoints == single.stats.setpoints == 3 * 5
    each = co.each_action([co.SendVelocities((3, 4), v[:2]), leader])
    assert [type(a) for a in each] == [co.SendVelocity, co.SendVelocity, co.SendPosition]
    assert [a.agent for a in each] == [3, 4, 1] and np.array_equal(each[1].velocity, v[1])


def test_a_coordinator_owning_part_of_the_fleet_keeps_only_its_own_rows_of_the_velocity_batch():
    from gcs_bearing.fleet import sequence as co  # noqa: PLC0415

    mission = load_mission(Path(__file__).resolve().parents[2] / "configs" / "case3-mavlink.yaml")
    coord = co.Coordinator(mission, co.EmbeddedControllers(make_controllers(mission)), owned={1, 4, 6})
    v = np.arange(12.0).reshape(4, 3)
    coord._step = lambda now, views: [co.SendVelocities((3, 4, 5, 6), v), co.SendPosition(2, v[0])]
    (kept,) = coord.step(0.0, {})
    assert kept.agents == (4, 6) and np.array_equal(kept.velocity, v[[1, 3]])
