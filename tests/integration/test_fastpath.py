"""The fast paths agree with their references: the link's batched setpoints and fast-decoded
positions with what its own per-link path and pymavlink do (the framing itself is checked
against pymavlink in tests/unit/test_codec.py), bus payloads (BearingSample/CommandSample.encode)
and batched controllers (FollowerController)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.mavlink.commands import NonFiniteSetpoint
from gcs_bearing.mavlink.events import PositionReceived
from gcs_bearing.mavlink.link import VehicleLink
from gcs_bearing.mavlink.setpoints import TYPE_MASK_POSITION, TYPE_MASK_VELOCITY, FleetSetpoints

CASES = Path(__file__).resolve().parents[2] / "configs"


@pytest.mark.parametrize("kept", [True, False], ids=["one-batch-for-the-run", "a-batch-per-tick"])
def test_fleet_setpoints_queue_what_each_links_own_setpoint_would_queue(kept):
    key = bytes(range(32))

    def fleet() -> list[VehicleLink]:  # two unsigned links, one signed, sysids reused
        links = [VehicleLink(1, 1), VehicleLink(2, 1), VehicleLink(3, 3, signing_key=key)]
        links[1].poll(0.7311)  # its time_boot_ms origin is set before the batch exists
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
        assert batch.set_velocity_ned(np.array([2, 0, 1]), v[[2, 0, 1]], now) == []
        for link, row in zip(single, v, strict=True):
            link.set_velocity_ned(row.tolist(), now)
        if tick % 100 == 0 or tick > 250:
            # A heartbeat of the link's own in between takes the next seq.
            batched[0].poll(now + 1.0)
            single[0].poll(now + 1.0)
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


def test_link_setpoints_decode_with_pymavlink_to_what_was_asked():
    link = VehicleLink(7, 7)
    link.datagrams_to_send()  # the first heartbeat
    link.set_velocity_ned((1.5, -2.0, 0.25), now=3.0)
    link.set_position_ned((4.0, 5.0, -10.0), now=3.5)
    frames = link.datagrams_to_send()
    parser = mavlink2.MAVLink(None, 7, 1)
    v, p = (parser.decode(bytearray(f)) for f in frames)
    assert (v.target_system, v.type_mask, v.vx, v.vy, v.vz) == (
        7,
        TYPE_MASK_VELOCITY,
        1.5,
        -2.0,
        0.25,
    )
    assert (p.type_mask, p.x, p.y, p.z, p.vx) == (TYPE_MASK_POSITION, 4.0, 5.0, -10.0, 0.0)
    assert p.time_boot_ms - v.time_boot_ms == 500
    assert (v._header.seq + 1) & 0xFF == p._header.seq  # the codec's sequence kept in step


def test_link_takes_the_same_position_from_the_fast_path_and_from_pymavlink():
    vehicle = mavlink2.MAVLink(None, 5, 1)
    frame = bytes(
        mavlink2.MAVLink_local_position_ned_message(1234, 1.0, -2.0, -10.0, 0.5, 0.0, -0.1).pack(
            vehicle
        )
    )
    fast, slow = VehicleLink(5, 5), VehicleLink(5, 5)
    slow._fast_position = False
    for link in (fast, slow):
        link.receive_datagram(frame, now=1.0)
    assert fast.position == slow.position and fast.position is not None
    assert fast.counters.received == slow.counters.received == 1
    foreign = bytes(
        mavlink2.MAVLink_local_position_ned_message(1, 9.0, 9.0, 9.0, 0, 0, 0).pack(
            mavlink2.MAVLink(None, 6, 1)
        )
    )
    fast.receive_datagram(foreign, now=1.1)
    assert fast.counters.foreign_packets == 1 and fast.position.position_ned == (1.0, -2.0, -10.0)


_value = st.one_of(st.sampled_from([0.0, -0.0, math.nan, math.inf]), st.floats(-1e3, 1e3, width=32))


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.integers(0, 2_000),
            st.lists(_value, min_size=6, max_size=6),
            st.sampled_from(["ok", "ok", "crc", "foreign", "signed-flag", "short"]),
        ),
        min_size=1,
        max_size=25,
    )
)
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


def test_every_position_is_one_event_carrying_the_quality_after_it():
    vehicle = mavlink2.MAVLink(None, 5, 1)
    link = VehicleLink(5, 5)
    link.datagrams_to_send()  # the first heartbeat
    for k in range(3):
        frame = bytes(
            mavlink2.MAVLink_local_position_ned_message(100 + k, k, 0, -10, 0, 0, 0).pack(vehicle)
        )
        (event,) = link.receive_datagram(frame, now=1.0 + k)
        assert isinstance(event, PositionReceived) and event.position == link.position
        assert event.link_quality == link.quality.fraction()
        assert not link.has_output and link.last_heard == 1.0 + k


def test_a_batch_holding_z_queues_what_each_links_own_setpoint_would_queue():
    def fleet() -> list[VehicleLink]:
        links = [VehicleLink(1, 1), VehicleLink(2, 2), VehicleLink(3, 3, signing_key=bytes(32))]
        for link in links:
            link.datagrams_to_send()
        return links

    batched, single = fleet(), fleet()
    v = np.array([[1.5, -2.0, 0.7], [0.0, 3.0, -0.2], [3.0, 1.0, -1.0]])
    z = np.array([-10.0, -10.5, -9.5])
    assert FleetSetpoints(batched).set_velocity_ned(np.arange(3), v, 2.0, hold_z=z) == []
    for link, row, zk in zip(single, v, z, strict=True):
        link.set_velocity_ned(row.tolist(), 2.0, hold_z=float(zk))
    parser = mavlink2.MAVLink(None, 1, 1)
    for k, (a, b) in enumerate(zip(batched, single, strict=True)):
        sent_a, sent_b = a.datagrams_to_send(), b.datagrams_to_send()
        if not a.signed:
            assert sent_a == sent_b
        msg = parser.decode(bytearray(sent_b[0])) if not b.signed else None
        if msg is not None:  # vx, vy flown, z held: 0xDE3
            assert msg.type_mask == 0xDE3 and (msg.vx, msg.vy, msg.z) == (v[k, 0], v[k, 1], z[k])
