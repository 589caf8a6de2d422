"""VehicleLink as a specification: a GCS session paired in memory with a PX4-like peer.

Time is an argument everywhere; nothing sleeps. ``MiniPx4`` below is a small
pymavlink-made peer with PX4's rules that matter to the link (heartbeat,
COMMAND_ACK, SET_MESSAGE_INTERVAL, OFFBOARD refused without a setpoint stream);
the stub's full personality (vehicle_sim.px4) is exercised in its own tests.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2
from support.minipx4 import HOLD, OFFBOARD, MiniPx4

from gcs_bearing.mavlink.commands import NonFiniteSetpoint
from gcs_bearing.mavlink.events import (
    RESULT_TIMEOUT,
    CommandAccepted,
    CommandFailed,
    Connected,
    Event,
    LinkLost,
    LinkRestored,
    PositionReceived,
    StatusChanged,
    StatusText,
    WrongSysid,
)
from gcs_bearing.mavlink.frames import enu_to_ned, ned_to_enu
from gcs_bearing.mavlink.link import FAST_CRC, VehicleLink
from gcs_bearing.mavlink.setpoints import TYPE_MASK_POSITION, TYPE_MASK_VELOCITY
from gcs_bearing.mavlink.settings import LinkConfigError
from gcs_bearing.mission import load_mission


class Pair:
    """The link and the peer joined by a lossless in-memory wire (h11 ConnectionPair)."""

    def __init__(self, link: VehicleLink | None = None, peer: MiniPx4 | None = None) -> None:
        self.link = link or VehicleLink(3, 3)
        self.peer = peer or MiniPx4()
        self.events: list[Event] = []
        self.to_peer: list[bytes] = []  # every datagram the link sent

    def step(self, now: float) -> list[Event]:
        """One round: link polls and sends, peer ticks and answers, link receives."""
        new: list[Event] = []
        new += self.link.poll(now)
        for _ in range(4):  # bounded: a question and its answer settle in a few rounds
            out = self.link.datagrams_to_send()
            for d in out:
                self.to_peer.append(d)
                self.peer.receive(d, now)
            self.peer.tick(now)
            back, self.peer.out = self.peer.out, []
            for d in back:
                new += self.link.receive_datagram(d, now)
            if not out and not back:
                break
        self.events += new
        return new

    def run(
        self, t0: float, t1: float, dt: float = 0.02, stream: Iterable[float] | None = None
    ) -> None:
        for k in range(round((t1 - t0) / dt)):
            now = t0 + k * dt
            if stream is not None:
                self.link.set_velocity_ned(list(stream), now)
            self.peer.advance(dt)
            self.step(now)

    def sent_messages(self, mtype: str) -> list[object]:
        parser = mavlink2.MAVLink(None)
        parser.robust_parsing = True
        msgs = [m for d in self.to_peer for m in (parser.parse_buffer(d) or [])]
        return [m for m in msgs if m.get_type() == mtype]


def of_type(events: Iterable[Event], kind: type) -> list:  # type: ignore[type-arg]
    return [e for e in events if isinstance(e, kind)]


def messages_in(data: bytes) -> list:  # type: ignore[type-arg]
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    return parser.parse_buffer(data) or []


def decode(data: bytes) -> object:
    parser = mavlink2.MAVLink(None)
    msgs = parser.parse_buffer(data)
    assert msgs is not None and len(msgs) == 1
    return msgs[0]


# --------------------------------------------------------------------------- codec


def test_codec_uses_fastcrc() -> None:
    assert FAST_CRC


# --------------------------------------------------------------------------- heartbeat, handshake


def test_gcs_heartbeat_is_queued_at_construction() -> None:
    link = VehicleLink(3, 3, gcs_sysid=250, gcs_compid=191)
    (first,) = link.datagrams_to_send()
    hb = decode(first)
    assert hb.get_type() == "HEARTBEAT"
    assert (hb.type, hb.autopilot) == (6, 8)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (250, 191)


def test_gcs_heartbeat_repeats_at_one_hertz() -> None:
    link = VehicleLink(3, 3)
    link.datagrams_to_send()
    times = []
    for k in range(501):  # 0 .. 10 s
        now = k * 0.02
        link.poll(now)
        if link.datagrams_to_send():
            times.append(now)
    assert len(times) == 10
    assert np.allclose(np.diff(times), 1.0, atol=0.021)


def test_links_spread_over_the_second_send_their_heartbeats_and_timesyncs_apart() -> None:
    # 300 links on one grid would send 600 datagrams in one burst every second.
    phases = (0.0, 0.25, 0.5, 0.75)
    pairs = [Pair(VehicleLink(3, 3, phase=phase)) for phase in phases]
    sent: dict[float, dict[str, list[float]]] = {
        phase: {"HEARTBEAT": [], "TIMESYNC": []} for phase in phases
    }
    for k in range(401):  # 0 .. 4 s, the vehicle answering
        now = round(k * 0.01, 2)
        for phase, pair in zip(phases, pairs, strict=True):
            before = len(pair.to_peer)
            pair.step(now)
            for d in pair.to_peer[before:]:
                msg = decode(d)
                if msg.get_type() in sent[phase]:
                    sent[phase][msg.get_type()].append(now)
    for phase in phases:
        beats = sent[phase]["HEARTBEAT"][1:]  # after the one sent at construction
        assert np.allclose(np.diff(beats), 1.0, atol=0.011)  # still 1 Hz
        assert beats[0] == pytest.approx(phase or 1.0, abs=0.011)  # a phase into the second
        syncs = sent[phase]["TIMESYNC"]
        assert syncs[0] == pytest.approx(phase, abs=0.011) and np.allclose(
            np.diff(syncs), 1.0, atol=0.011
        )
    with pytest.raises(LinkConfigError, match="vehicle 3: phase must be in"):
        VehicleLink(3, 3, phase=1.0)


def test_handshake_connects_and_requests_local_position_at_the_rate() -> None:
    pair = Pair(VehicleLink(3, 3, position_rate_hz=50.0))
    pair.step(0.0)
    connected = of_type(pair.events, Connected)
    assert connected == [Connected(3, 1)]
    assert pair.link.connected
    (req,) = pair.sent_messages("COMMAND_LONG")
    assert req.command == 511 and req.param1 == 32 and req.param2 == pytest.approx(20_000.0)
    assert (req.target_system, req.target_component) == (3, 1)
    assert of_type(pair.events, CommandAccepted) == [
        CommandAccepted(511, "MAV_CMD_SET_MESSAGE_INTERVAL")
    ]
    assert not pair.link.pending(511)
    status = pair.link.status
    assert status is not None and status.mode == "HOLD" and not status.armed


def test_telemetry_is_stamped_with_its_arrival_time() -> None:
    pair = Pair()
    assert pair.link.telemetry_age(0.0) == math.inf
    pair.run(0.0, 1.0)
    positions = of_type(pair.events, PositionReceived)
    assert len(positions) >= 45  # 50 Hz asked
    last = positions[-1].position
    assert pair.link.position == last
    assert pair.link.telemetry_age(last.received_at + 0.25) == pytest.approx(0.25)
    assert last.position_ned == pytest.approx((0.0, 0.0, -10.0))


def test_status_changes_are_reported_once_each() -> None:
    pair = Pair()
    pair.step(0.0)
    pair.link.arm(0.1)
    pair.step(0.1)
    pair.step(1.1)  # next heartbeat shows the vehicle armed
    pair.step(2.1)  # unchanged heartbeat: no event
    changes = of_type(pair.events, StatusChanged)
    assert [c.new.armed for c in changes] == [False, True]
    assert changes[1].old == changes[0].new


# --------------------------------------------------------------------------- commands


def test_offboard_rejected_without_setpoint_stream() -> None:
    pair = Pair(VehicleLink(3, 3))
    pair.step(0.0)
    pair.link.set_mode_offboard(0.5)
    pair.step(0.5)
    (failed,) = of_type(pair.events, CommandFailed)
    assert failed.command == 176 and failed.name == "MAV_CMD_DO_SET_MODE"
    assert failed.result == 1 and failed.result_name == "TEMPORARILY_REJECTED"
    assert (
        failed.message == "vehicle 3 (sysid 3): MAV_CMD_DO_SET_MODE refused: TEMPORARILY_REJECTED"
    )
    assert any("setpoint" in e.text for e in of_type(pair.events, StatusText))
    assert not pair.link.pending(176)
    assert pair.link.status is not None and pair.link.status.mode == "HOLD"


def test_offboard_accepted_with_setpoint_stream() -> None:
    pair = Pair()
    pair.run(0.0, 1.2, dt=0.05, stream=(0.0, 0.0, 0.0))  # 20 Hz for 1.2 s, as MAVSDK does
    pair.link.set_mode_offboard(1.2)
    pair.step(1.2)
    assert CommandAccepted(176, "MAV_CMD_DO_SET_MODE") in pair.events
    (cmd,) = [m for m in pair.sent_messages("COMMAND_LONG") if m.command == 176]
    assert (cmd.param1, cmd.param2, cmd.param3) == (129.0, 6.0, 0.0)  # MAVSDK's offboard start
    pair.run(1.2, 2.3, dt=0.05, stream=(0.0, 0.0, 0.0))
    assert pair.link.status is not None and pair.link.status.mode == "OFFBOARD"


def test_command_retried_with_confirmation_incremented_then_timeout() -> None:
    pair = Pair(VehicleLink(3, 3, command_timeout=0.5, command_attempts=4))
    pair.run(0.0, 1.0)
    pair.peer.mute_acks = 100
    pair.link.arm(1.0)
    pair.run(1.0, 3.1)
    arms = [m for m in pair.sent_messages("COMMAND_LONG") if m.command == 400]
    assert [m.confirmation for m in arms] == [0, 1, 2, 3]
    (failed,) = of_type(pair.events, CommandFailed)
    assert failed.result == RESULT_TIMEOUT and failed.result_name == "TIMEOUT"
    assert "vehicle 3" in failed.message and "MAV_CMD_COMPONENT_ARM_DISARM" in failed.message
    assert "TIMEOUT" in failed.message
    assert not pair.link.pending(400)


def test_timeout_comes_after_the_last_attempt_has_had_its_time() -> None:
    link = VehicleLink(3, 3, command_timeout=0.5, command_attempts=4)
    link.poll(0.0)
    link.arm(0.0)
    failed_at = None
    for k in range(400):
        now = k * 0.01
        if of_type(link.poll(now), CommandFailed):
            failed_at = now
            break
    assert failed_at == pytest.approx(2.0, abs=0.011)


def test_retries_stop_at_the_ack() -> None:
    pair = Pair()
    pair.run(0.0, 1.0)
    pair.peer.mute_acks = 1  # first attempt lost
    pair.link.arm(1.0)
    pair.run(1.0, 3.0)
    arms = [m for m in pair.sent_messages("COMMAND_LONG") if m.command == 400]
    assert [m.confirmation for m in arms] == [0, 1]
    assert of_type(pair.events, CommandAccepted)[-1] == CommandAccepted(
        400, "MAV_CMD_COMPONENT_ARM_DISARM"
    )
    assert not of_type(pair.events, CommandFailed)


def test_next_timer_is_the_retry_when_a_command_is_pending() -> None:
    link = VehicleLink(3, 3, command_timeout=0.5)
    link.poll(10.0)
    assert link.next_timer() == pytest.approx(11.0)  # the next heartbeat
    link.takeoff(5.0, 10.2)
    assert link.next_timer() == pytest.approx(10.7)


def test_ack_for_another_gcs_is_ignored() -> None:
    pair = Pair()
    pair.step(0.0)
    pair.peer.mute_acks = 100
    pair.link.land(0.5)
    pair.link.datagrams_to_send()
    other = mavlink2.MAVLink_command_ack_message(21, 0, 0, 0, 245, 190).pack(
        pair.peer.mav
    )  # MAVSDK's
    assert not of_type(pair.link.receive_datagram(other, 0.6), CommandAccepted)
    assert pair.link.pending(21)


def test_disarm_force_uses_the_magic_number() -> None:
    link = VehicleLink(3, 3)
    link.datagrams_to_send()
    link.disarm(0.0, force=True)
    (d,) = link.datagrams_to_send()
    cmd = decode(d)
    assert (cmd.command, cmd.param1, cmd.param2) == (400, 0.0, 21196.0)


# --------------------------------------------------------------------------- liveness


def test_link_lost_after_timeout_and_restored_when_the_vehicle_speaks() -> None:
    pair = Pair(VehicleLink(3, 3, link_timeout=1.0))
    pair.run(0.0, 1.0)
    last = pair.link.last_heard
    assert last is not None and last >= 0.9
    assert pair.link.poll(last + 0.99) == []
    (lost,) = pair.link.poll(last + 1.0)
    assert isinstance(lost, LinkLost) and lost.silent_for == pytest.approx(1.0)
    assert not pair.link.connected
    assert pair.link.poll(last + 5.0) == []  # reported once
    pair.peer.next_position = 0.0
    events = pair.step(last + 6.0)
    assert of_type(events, LinkRestored) == [LinkRestored()]
    assert pair.link.connected
    # the vehicle may have rebooted: the stream is asked for again
    assert len([m for m in pair.sent_messages("COMMAND_LONG") if m.command == 511]) == 2


def test_no_link_lost_before_the_vehicle_was_ever_heard() -> None:
    link = VehicleLink(3, 3)
    assert not [e for k in range(100) for e in link.poll(k * 0.1)]


# --------------------------------------------------------------------------- foreign, garbage


def test_foreign_sysid_packets_are_counted_and_ignored() -> None:
    pair = Pair()
    pair.step(0.0)
    before = (pair.link.position, pair.link.status)
    impostor = MiniPx4(sysid=7)
    impostor.custom_mode = OFFBOARD
    impostor.armed = True
    events = []
    for now in (0.1, 0.2):
        events += pair.link.receive_datagram(impostor.heartbeat(), now)
        pos = mavlink2.MAVLink_local_position_ned_message(1, 99.0, 99.0, 99.0, 0, 0, 0).pack(
            impostor.mav
        )
        events += pair.link.receive_datagram(pos, now)
    assert events == [WrongSysid(7)]  # once
    assert pair.link.counters.foreign_packets == 4
    assert (pair.link.position, pair.link.status) == before


def test_other_component_of_the_same_vehicle_is_foreign_and_not_wrong_sysid() -> None:
    pair = Pair()
    pair.step(0.0)
    camera = MiniPx4(sysid=3, compid=100)
    camera.armed = True
    assert pair.link.receive_datagram(camera.heartbeat(), 0.1) == []
    assert pair.link.counters.foreign_packets == 1
    assert pair.link.status is not None and not pair.link.status.armed


def test_heartbeat_of_another_gcs_is_not_a_wrong_sysid() -> None:
    link = VehicleLink(3, 3)
    other_gcs = mavlink2.MAVLink(None, 245, 190)
    hb = mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(other_gcs)
    assert link.receive_datagram(hb, 0.0) == []
    assert link.counters.foreign_packets == 1


def test_garbage_is_counted_and_the_next_datagram_still_parses() -> None:
    pair = Pair()
    pair.step(0.0)
    good = mavlink2.MAVLink_local_position_ned_message(5, 1.0, 2.0, 3.0, 0, 0, 0).pack(
        pair.peer.mav
    )
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    link = pair.link
    for n, junk in enumerate(
        [
            b"",
            b"\x00" * 40,
            b"hello world",
            bytes(bad_crc),
            good[:-3],
            good[:5],
            b"\xfd\xff" + bytes(300),
        ],
        start=1,
    ):
        assert link.receive_datagram(junk, 0.1 * n) == []
    assert link.counters.bad_packets >= 6
    (event,) = link.receive_datagram(good, 1.0)
    assert isinstance(event, PositionReceived) and event.position.position_ned == (1.0, 2.0, 3.0)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=400))
def test_no_datagram_makes_the_link_raise(data: bytes) -> None:
    link = VehicleLink(3, 3)
    link.receive_datagram(data, 0.0)
    link.receive_datagram(b"\xfd" + data, 0.0)
    link.poll(1.0)


def test_two_frames_in_one_datagram_are_both_read() -> None:
    peer = MiniPx4()
    a = mavlink2.MAVLink_local_position_ned_message(5, 1.0, 0, 0, 0, 0, 0).pack(peer.mav)
    hb = peer.heartbeat()
    events = VehicleLink(3, 3).receive_datagram(a + hb, 0.0)
    assert [type(e) for e in events] == [PositionReceived, Connected, StatusChanged]


def test_older_position_sample_does_not_overwrite_a_newer_one() -> None:
    link = VehicleLink(3, 3)
    peer = MiniPx4()
    new = mavlink2.MAVLink_local_position_ned_message(2000, 2.0, 0, 0, 0, 0, 0).pack(peer.mav)
    old = mavlink2.MAVLink_local_position_ned_message(1980, 1.0, 0, 0, 0, 0, 0).pack(peer.mav)
    reboot = mavlink2.MAVLink_local_position_ned_message(10, 9.0, 0, 0, 0, 0, 0).pack(peer.mav)
    link.receive_datagram(new, 0.0)
    assert link.receive_datagram(old, 0.01) == []
    assert link.position is not None and link.position.position_ned[0] == 2.0
    link2 = VehicleLink(3, 3)
    link2.receive_datagram(
        mavlink2.MAVLink_local_position_ned_message(60_000, 2.0, 0, 0, 0, 0, 0).pack(peer.mav), 0.0
    )
    link2.receive_datagram(reboot, 0.1)
    assert link2.position is not None and link2.position.position_ned[0] == 9.0


# --------------------------------------------------------------------------- setpoints


@pytest.mark.parametrize("bad", [(math.nan, 0.0, 0.0), (0.0, math.inf, 0.0), (0.0, 0.0, -math.inf)])
def test_non_finite_setpoint_raises_and_nothing_is_sent(bad: tuple[float, float, float]) -> None:
    link = VehicleLink(3, 3)
    link.datagrams_to_send()
    with pytest.raises(NonFiniteSetpoint, match="vehicle 3"):
        link.set_velocity_ned(bad, 0.0)
    with pytest.raises(ValueError):  # NonFiniteSetpoint is a ValueError
        link.set_position_ned(np.array(bad), 0.0)
    assert link.datagrams_to_send() == []
    assert link.counters.setpoints_sent == 0


def test_velocity_setpoint_is_local_ned_velocity_only() -> None:
    link = VehicleLink(3, 3)
    link.poll(100.0)
    link.datagrams_to_send()
    link.set_velocity_ned((1.0, -2.0, 0.5), 100.25)
    (d,) = link.datagrams_to_send()
    sp = decode(d)
    assert sp.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert (sp.target_system, sp.target_component, sp.coordinate_frame) == (3, 1, 1)
    assert sp.type_mask == TYPE_MASK_VELOCITY == 0xDC7
    assert (sp.vx, sp.vy, sp.vz) == (1.0, -2.0, 0.5)
    assert sp.time_boot_ms == 250  # ms since the link's first `now`
    assert link.counters.setpoints_sent == 1


def test_position_setpoint_is_local_ned_position_only() -> None:
    link = VehicleLink(3, 3)
    link.datagrams_to_send()
    link.set_position_ned((4.0, 5.0, -10.0), 0.0)
    sp = decode(link.datagrams_to_send()[0])
    assert sp.type_mask == TYPE_MASK_POSITION == 0xDF8
    assert (sp.x, sp.y, sp.z) == (4.0, 5.0, -10.0)


def test_commanded_up_in_enu_climbs() -> None:
    pair = Pair()
    pair.run(0.0, 0.5)
    start = ned_to_enu(pair.link.position.position_ned)  # type: ignore[union-attr]
    up_ned = enu_to_ned([0.0, 0.0, 1.0])
    assert up_ned[2] < 0  # NED z is down
    pair.run(0.5, 2.5, stream=up_ned)
    sp = pair.sent_messages("SET_POSITION_TARGET_LOCAL_NED")[-1]
    assert sp.vz == -1.0
    end = ned_to_enu(pair.link.position.position_ned)  # type: ignore[union-attr]
    assert end[2] - start[2] == pytest.approx(2.0, abs=0.1)
    np.testing.assert_allclose(end[:2], start[:2])


# --------------------------------------------------------------------------- config


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"sysid": 0}, "sysid"),
        ({"sysid": 256}, "sysid"),
        ({"gcs_sysid": 0}, "gcs_sysid"),
        ({"link_timeout": 0.0}, "link_timeout"),
        ({"position_rate_hz": math.nan}, "position_rate_hz"),
        ({"command_attempts": 0}, "command_attempts"),
        ({"signing_key": b"short"}, "32 bytes"),
    ],
)
def test_bad_configuration_is_refused_naming_the_vehicle_and_field(
    kwargs: dict, field: str
) -> None:  # type: ignore[type-arg]
    args = {"sysid": 3, **kwargs}
    sysid = args.pop("sysid")
    with pytest.raises(LinkConfigError, match=f"vehicle 9: .*{field}|vehicle 9: {field}"):
        VehicleLink(9, sysid, **args)


# --------------------------------------------------------------------------- signing


KEY = bytes(range(32))


def test_signed_link_talks_to_a_signed_vehicle() -> None:
    pair = Pair(VehicleLink(3, 3, signing_key=KEY), MiniPx4(key=KEY))
    pair.run(0.0, 0.5)
    assert pair.link.connected and pair.link.position is not None
    assert pair.link.counters.bad_packets == 0
    assert pair.peer.mav.signing.goodsig_count > 0  # the vehicle checked our signatures


def test_signed_link_drops_unsigned_packets_unless_allowed() -> None:
    strict = Pair(VehicleLink(3, 3, signing_key=KEY), MiniPx4())
    strict.run(0.0, 0.3)
    assert not strict.link.connected and strict.link.counters.unsigned_packets > 0
    lenient = Pair(VehicleLink(3, 3, signing_key=KEY, allow_unsigned=True), MiniPx4())
    lenient.run(0.0, 0.3)
    assert lenient.link.connected


# --------------------------------------------------------------------------- receive path details


def _attitude(peer: MiniPx4) -> bytes:
    return mavlink2.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0, 0, 0).pack(peer.mav)


def test_messages_without_a_handler_still_keep_the_link_alive() -> None:
    pair = Pair(VehicleLink(3, 3, link_timeout=1.0))
    pair.step(0.0)
    assert of_type(pair.link.poll(1.5), LinkLost)
    before = pair.link.counters.received
    events = pair.link.receive_datagram(_attitude(pair.peer), 1.6)
    assert events == [LinkRestored()]
    assert pair.link.counters.received == before + 1 and pair.link.last_heard == 1.6


def test_a_corrupted_unhandled_message_is_bad_and_proves_nothing() -> None:
    pair = Pair(VehicleLink(3, 3, link_timeout=1.0))
    pair.step(0.0)
    pair.link.poll(1.5)
    frame = bytearray(_attitude(pair.peer))
    frame[12] ^= 0x40  # payload bit flip
    assert pair.link.receive_datagram(bytes(frame), 1.6) == []
    assert pair.link.counters.bad_packets == 1 and not pair.link.connected


def test_unhandled_message_from_another_sysid_is_foreign() -> None:
    link = VehicleLink(3, 3)
    link.receive_datagram(_attitude(MiniPx4(sysid=4)), 0.0)
    assert (link.counters.foreign_packets, link.counters.received, link.last_heard) == (1, 0, None)


def test_mavlink1_frames_are_read() -> None:
    peer = MiniPx4()
    hb = mavlink2.MAVLink_heartbeat_message(2, 12, 1, HOLD, 3, 3).pack(
        peer.mav, force_mavlink1=True
    )
    assert hb[0] == 0xFE
    events = VehicleLink(3, 3).receive_datagram(hb, 0.0)
    assert of_type(events, Connected) == [Connected(3, 1)]


def test_handled_and_unhandled_frames_in_one_datagram() -> None:
    peer = MiniPx4()
    pos = mavlink2.MAVLink_local_position_ned_message(7, 1.0, 2.0, 3.0, 0, 0, 0).pack(peer.mav)
    link = VehicleLink(3, 3)
    events = link.receive_datagram(_attitude(peer) + pos + _attitude(peer) + peer.heartbeat(), 0.0)
    assert [type(e) for e in events] == [PositionReceived, Connected, StatusChanged]
    assert link.counters.received == 4


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 200), st.integers(0, 255), st.booleans())
def test_a_flipped_byte_anywhere_never_raises(where: int, value: int, signed: bool) -> None:
    peer = MiniPx4(key=KEY if signed else None)
    frames = [
        peer.heartbeat(),
        _attitude(peer),
        mavlink2.MAVLink_local_position_ned_message(7, 1.0, 2.0, 3.0, 0, 0, 0).pack(peer.mav),
        mavlink2.MAVLink_command_ack_message(400, 0, 0, 0, 255, 190).pack(peer.mav),
    ]
    data = bytearray(b"".join(frames))
    data[where % len(data)] = value
    link = VehicleLink(3, 3, signing_key=KEY if signed else None)
    link.arm(0.0)
    link.receive_datagram(bytes(data), 0.0)
    link.poll(5.0)


# ------------------------------------------------------------ against vehicle_sim's PX4 personality

CASE3 = Path(__file__).resolve().parents[2] / "configs" / "case3.yaml"


class FleetPair:
    """Every link of a mission paired in memory with vehicle_sim's SimFleet."""

    def __init__(self, spawn: str = "air") -> None:
        from vehicle_sim.fleet import SimFleet

        self.mission = load_mission(CASE3)
        self.fleet = SimFleet(self.mission, spawn=spawn, seed=1)  # type: ignore[arg-type]
        self.links = {
            a.id: VehicleLink(a.id, self.mission.sysid(a.id)) for a in self.mission.agents
        }
        self.events: dict[int, list[Event]] = {a: [] for a in self.links}
        self.silent: set[int] = set()  # vehicles whose datagrams are dropped (link cut)
        self.sent: dict[int, list[bytes]] = {a: [] for a in self.links}

    def step(self, now: float) -> None:
        for agent, link in self.links.items():
            self.events[agent] += link.poll(now)
            for d in link.datagrams_to_send():
                self.sent[agent].append(d)
                self.fleet.receive(agent, d, now)
        for agent, d in self.fleet.datagrams_to_send(now):
            if agent not in self.silent:
                self.events[agent] += self.links[agent].receive_datagram(d, now)

    def run(self, t0: float, t1: float, dt: float = 0.02, each: Any = None) -> None:
        for k in range(round((t1 - t0) / dt)):
            now = t0 + k * dt
            if each is not None:
                each(now)
            self.step(now)

    def sent_messages_of(self, agent: int, mtype: str) -> list[Any]:
        return [m for d in self.sent[agent] for m in messages_in(d) if m.get_type() == mtype]


def test_sim_vehicles_connect_and_stream_local_position_at_the_asked_rate() -> None:
    pair = FleetPair()
    pair.run(0.0, 2.0)
    for agent, link in pair.links.items():
        assert Connected(link.sysid, 1) in pair.events[agent]
        assert CommandAccepted(511, "MAV_CMD_SET_MESSAGE_INTERVAL") in pair.events[agent]
        late = [
            e
            for e in of_type(pair.events[agent], PositionReceived)
            if e.position.received_at >= 1.0
        ]
        assert 45 <= len(late) <= 55  # 50 Hz over the last second
        assert link.status is not None and link.status.armed and link.status.mode == "HOLD"


def test_sim_vehicle_position_arrives_in_ned() -> None:
    pair = FleetPair()
    pair.run(0.0, 0.5)
    link = pair.links[3]
    assert link.position is not None
    np.testing.assert_allclose(
        ned_to_enu(link.position.position_ned), pair.fleet.position_enu(3), atol=0.05
    )
    assert link.position.position_ned[2] == pytest.approx(-10.0, abs=0.05)  # 10 m up is z = -10 NED


def test_sim_refuses_offboard_without_setpoint_stream_naming_vehicle_command_result() -> None:
    pair = FleetPair()
    pair.run(0.0, 0.5)
    pair.links[4].set_mode_offboard(0.5)
    pair.run(0.5, 1.0)
    (failed,) = of_type(pair.events[4], CommandFailed)
    # PX4 main accepts DO_SET_MODE at once and refuses in its second ACK: still a failure.
    assert failed.message.startswith(
        "vehicle 4 (sysid 4): MAV_CMD_DO_SET_MODE refused: TEMPORARILY_REJECTED"
    )
    assert of_type(pair.events[4], StatusText)  # PX4 says why


def test_sim_accepts_offboard_with_a_stream_and_commanded_up_climbs() -> None:
    pair = FleetPair()
    link = pair.links[3]
    up = enu_to_ned([0.0, 0.0, 1.0])
    pair.run(0.0, 1.5, each=lambda now: link.set_velocity_ned(up * 0.0, now))
    link.set_mode_offboard(1.5)
    pair.run(1.5, 2.6, each=lambda now: link.set_velocity_ned(up * 0.0, now))
    assert CommandAccepted(176, "MAV_CMD_DO_SET_MODE") in pair.events[3]
    assert link.status is not None and link.status.mode == "OFFBOARD"
    z0 = pair.fleet.position_enu(3)[2]
    pair.run(2.6, 5.6, each=lambda now: link.set_velocity_ned(up, now))
    climbed = pair.fleet.position_enu(3)[2] - z0
    assert 2.0 < climbed < 3.2  # ~1 m/s for 3 s, less the velocity lag
    assert link.position is not None and -link.position.position_ned[2] == pytest.approx(
        z0 + climbed, abs=0.1
    )


def test_sim_ground_vehicle_arms_and_takes_off() -> None:
    pair = FleetPair(spawn="ground")
    link = pair.links[5]
    pair.run(0.0, 0.5)
    assert link.status is not None and not link.status.armed
    link.arm(0.5)
    pair.run(0.5, 1.0)
    assert CommandAccepted(400, "MAV_CMD_COMPONENT_ARM_DISARM") in pair.events[5]
    link.takeoff(math.nan, 1.0)  # NaN: the vehicle's default height (PX4 MIS_TAKEOFF_ALT)
    pair.run(1.0, 1.5)
    assert CommandAccepted(22, "MAV_CMD_NAV_TAKEOFF") in pair.events[5]
    (cmd,) = [m for m in pair.sent_messages_of(5, "COMMAND_LONG") if m.command == 22]
    assert math.isnan(cmd.param7)
    for k in range(13):  # up to 6.5 s more, bounded
        pair.run(1.5 + 0.5 * k, 2.0 + 0.5 * k)
        if pair.fleet.position_enu(5)[2] > 1.0:
            break
    assert pair.fleet.position_enu(5)[2] > 1.0
    modes = [c.new.mode for c in of_type(pair.events[5], StatusChanged)]
    assert "TAKEOFF" in modes
    assert link.status is not None and link.status.armed


def test_sim_link_lost_when_the_vehicle_goes_silent_and_restored_when_back() -> None:
    pair = FleetPair()
    pair.run(0.0, 1.0)
    pair.silent.add(6)
    pair.run(1.0, 2.5)
    lost = of_type(pair.events[6], LinkLost)
    assert len(lost) == 1 and not pair.links[6].connected
    assert all(not of_type(pair.events[a], LinkLost) for a in pair.links if a != 6)
    pair.silent.clear()
    pair.run(2.5, 3.0)
    assert of_type(pair.events[6], LinkRestored) == [LinkRestored()]
    assert pair.links[6].connected


def test_takeoff_and_land_mean_here_not_latitude_zero() -> None:
    link = VehicleLink(3, 3)
    link.datagrams_to_send()
    link.takeoff(500.0, 0.0)
    link.land(0.1)
    takeoff, land = (decode(d) for d in link.datagrams_to_send())
    assert (takeoff.command, takeoff.param7) == (22, 500.0)
    assert all(math.isnan(p) for p in (takeoff.param4, takeoff.param5, takeoff.param6))
    assert land.command == 21
    assert all(math.isnan(p) for p in (land.param4, land.param5, land.param6, land.param7))
