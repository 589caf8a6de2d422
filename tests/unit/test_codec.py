"""The hand-made MAVLink framing (gcs_bearing.mavlink.codec) equals pymavlink's byte for byte:
setpoints packed one by one and in batches, any message class packed from its values,
LOCAL_POSITION_NED and SET_POSITION_TARGET_LOCAL_NED decoded, datagrams split into frames
and raw frames' CRCs checked."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2
from support.mav import KEY, pack, setpoint_frame, signed_mav, unsigned_mav

from gcs_bearing.mavlink import codec as fastpath
from gcs_bearing.mavlink.codec import (
    FastPacker,
    check_frame,
    crc_extra,
    decode_setpoint,
    split_frames,
)
from gcs_bearing.mavlink.setpoints import TYPE_MASK_POSITION, TYPE_MASK_VELOCITY

SYSID = 7
f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
byte = st.integers(0, 255)


def test_the_fast_path_is_available_with_the_pinned_dependencies():
    # fastcrc is a dependency (pyproject.toml): every test below runs, none is skipped.
    assert fastpath.available()


# --------------------------------------------------------------------------- setpoints out


def _reference_setpoint(
    src: tuple[int, int],
    target: tuple[int, int],
    seq: int,
    t_ms: int,
    mask: int,
    x: float,
    y: float,
    z: float,
    vx: float,
    vy: float,
    vz: float,
) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    mav.seq = seq
    msg = mavlink2.MAVLink_set_position_target_local_ned_message(
        t_ms, target[0], target[1], 1, mask, x, y, z, vx, vy, vz, 0.0, 0.0, 0.0, 0.0, 0.0
    )
    return bytes(msg.pack(mav))


@settings(max_examples=300, deadline=None)
@given(
    src=st.tuples(byte, byte),
    target=st.tuples(byte, byte),
    seq=byte,
    t_ms=st.integers(0, 2**32 - 1),
    mask=st.sampled_from([TYPE_MASK_VELOCITY, TYPE_MASK_POSITION, 0]),
    values=st.lists(st.one_of(st.just(0.0), f32), min_size=6, max_size=6),
)
def test_setpoint_frames_equal_pymavlink_pack_byte_for_byte(src, target, seq, t_ms, mask, values):
    fast = fastpath.SetpointFrames(src[0], src[1], target[0], target[1], 1)
    assert fast.pack(seq, t_ms, mask, *values) == _reference_setpoint(
        src, target, seq, t_ms, mask, *values
    )


def test_setpoint_frame_with_a_zero_tail_is_trimmed_as_pymavlink_trims_it():
    # coordinate frame 0 and target 0/0: MAVLink 2 drops the trailing zero bytes of the payload.
    fast = fastpath.SetpointFrames(255, 190, 0, 0, 0)
    mav = mavlink2.MAVLink(None, 255, 190)
    ref = mavlink2.MAVLink_set_position_target_local_ned_message(
        7, 0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    ).pack(mav)
    got = fast.pack(0, 7, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    size = mavlink2.MAVLink_set_position_target_local_ned_message.unpacker.size
    assert got == bytes(ref) and got[1] < size


@settings(max_examples=100, deadline=None)
@given(
    targets=st.lists(st.tuples(byte, byte, st.sampled_from([1, 0])), min_size=1, max_size=12),
    seq=byte,
    t_ms=st.integers(0, 2**32 - 1),
    data=st.data(),
)
def test_a_setpoint_batch_equals_each_vehicles_own_frames_byte_for_byte(targets, seq, t_ms, data):
    frames = [fastpath.SetpointFrames(255, 190, ts, tc, frame) for ts, tc, frame in targets]
    rows = np.array(data.draw(st.lists(st.integers(0, len(frames) - 1), min_size=1, max_size=12)))
    values = np.array(
        data.draw(
            st.lists(
                st.lists(st.one_of(st.just(0.0), f32), min_size=6, max_size=6),
                min_size=len(rows),
                max_size=len(rows),
            )
        )
    )
    seqs = (seq + np.arange(len(rows))) % 256
    boot = np.full(len(rows), t_ms, dtype=np.uint32)
    got = fastpath.SetpointBatch(frames).pack(
        rows, seqs, boot, TYPE_MASK_VELOCITY, values[:, :3], values[:, 3:]
    )
    want = [
        frames[r].pack(int(s), t_ms, TYPE_MASK_VELOCITY, *v)
        for r, s, v in zip(rows, seqs, values.tolist(), strict=True)
    ]
    assert got == want  # rows with a zero coordinate frame are trimmed as pymavlink trims them


# --------------------------------------------------------------------------- any message out


@pytest.mark.parametrize(
    "message_class, values",
    [
        (mavlink2.MAVLink_local_position_ned_message, (123456, 1.5, -2.25, -10.0, 0.1, 0.0, -0.3)),
        (mavlink2.MAVLink_local_position_ned_message, (0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)),
        (mavlink2.MAVLink_attitude_message, (99, 0.01, -0.02, 3.0, 0.0, 0.0, 0.5)),
        (
            mavlink2.MAVLink_global_position_int_message,
            (5, 473977420, 85455940, 498000, 10000, -12, 30, 0, 35999),
        ),
        (
            mavlink2.MAVLink_attitude_quaternion_message,
            (7, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.25, [0.0] * 4),
        ),
        (
            mavlink2.MAVLink_attitude_quaternion_message,
            (7, 0.9, 0.1, -0.1, 0.4, 0.01, 0.0, 0.25, [0.5, 0, 0, 1.0]),
        ),
    ],
)
def test_fast_packer_matches_pymavlink_byte_for_byte(message_class: type, values: tuple) -> None:
    fast = mavlink2.MAVLink(None, srcSystem=42, srcComponent=1)
    ref = mavlink2.MAVLink(None, srcSystem=42, srcComponent=1)
    packer = FastPacker(message_class)
    flat: list = []
    for v in values:
        flat.extend(v if isinstance(v, list) else [v])
    for seq in range(300):  # across the sequence wrap
        fast.seq = ref.seq = seq % 256
        expected = message_class(*values).pack(ref)
        assert packer.pack(fast, *flat) == expected
        assert fast.seq == (seq + 1) % 256


@settings(max_examples=200, deadline=None)
@given(
    sysid=byte,
    compid=byte,
    seq=byte,
    t_ms=st.integers(0, 2**32 - 1),
    values=st.lists(st.one_of(st.just(0.0), f32), min_size=6, max_size=6),
)
def test_fast_packer_equals_pymavlink_for_any_position(sysid, compid, seq, t_ms, values):
    cls = mavlink2.MAVLink_local_position_ned_message
    fast, ref = mavlink2.MAVLink(None, sysid, compid), mavlink2.MAVLink(None, sysid, compid)
    fast.seq = ref.seq = seq
    assert FastPacker.wire_order(cls) == ["time_boot_ms", "x", "y", "z", "vx", "vy", "vz"]
    assert FastPacker(cls).pack(fast, t_ms, *values) == cls(t_ms, *values).pack(ref)


# --------------------------------------------------------------------------- positions in


@settings(max_examples=300, deadline=None)
@given(
    sysid=byte,
    compid=byte,
    seq=byte,
    t_ms=st.integers(0, 2**32 - 1),
    values=st.lists(st.one_of(st.just(0.0), f32), min_size=6, max_size=6),
)
def test_local_position_decode_equals_pymavlink_decode(sysid, compid, seq, t_ms, values):
    mav = mavlink2.MAVLink(None, sysid, compid)
    mav.seq = seq
    frame = bytes(mavlink2.MAVLink_local_position_ned_message(t_ms, *values).pack(mav))
    ref = mavlink2.MAVLink(None, 1, 1).decode(bytearray(frame))
    got = fastpath.decode_local_position(frame)
    assert got is not None
    assert got[:3] == (ref._header.srcSystem, ref._header.srcComponent, ref._header.seq)
    assert got[3] == (ref.time_boot_ms, ref.x, ref.y, ref.z, ref.vx, ref.vy, ref.vz)


def test_local_position_decode_refuses_bad_crc_signed_and_other_messages():
    mav = mavlink2.MAVLink(None, 3, 1)
    frame = bytearray(
        mavlink2.MAVLink_local_position_ned_message(10, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0).pack(mav)
    )
    bad = bytearray(frame)
    bad[12] ^= 0x40
    assert fastpath.decode_local_position(bytes(bad)) is None
    signed = bytearray(frame)
    signed[2] = 1  # MAVLINK_IFLAG_SIGNED
    assert fastpath.decode_local_position(bytes(signed)) is None
    hb = mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav)
    assert fastpath.decode_local_position(bytes(hb)) is None
    assert fastpath.decode_local_position(bytes(frame[:-1])) is None


# --------------------------------------------------------------------------- setpoints in


@pytest.mark.parametrize(
    "frame, mask, values",
    [
        (mavlink2.MAV_FRAME_LOCAL_NED, 0xDC7, (0.0, 0.0, 0.0, 1.5, -2.0, 0.25)),  # velocity
        (mavlink2.MAV_FRAME_LOCAL_NED, 0xDF8, (4.0, 5.0, -10.0, 0.0, 0.0, 0.0)),  # position
        (
            mavlink2.MAV_FRAME_LOCAL_NED,
            0x9C7,
            (0.0, 0.0, 0.0, 0.0, 0.0, -1.0),
        ),  # MAVSDK's vel + yaw
        (0, 0, (0.0,) * 6),  # payload trimmed to nothing
    ],
)
def test_the_setpoint_fast_path_decodes_what_pymavlink_decodes(
    frame: int, mask: int, values: tuple
) -> None:
    data = setpoint_frame(mavlink2.MAVLink(None, 245, 190), SYSID, frame, mask, values)
    ref = mavlink2.MAVLink(None).decode(bytearray(data))
    got = decode_setpoint(data)
    assert got is not None
    assert got._asdict() == {name: getattr(ref, name) for name in got._fields}


@settings(max_examples=200, deadline=None)
@given(
    src=st.tuples(byte, byte),
    target=st.tuples(byte, byte),
    seq=byte,
    t_ms=st.integers(0, 2**32 - 1),
    mask=st.integers(0, 0xFFFF),
    frame=byte,
    values=st.lists(st.one_of(st.just(0.0), f32), min_size=11, max_size=11),
)
def test_any_setpoint_decodes_as_pymavlink_decodes_it(src, target, seq, t_ms, mask, frame, values):
    mav = mavlink2.MAVLink(None, *src)
    mav.seq = seq
    data = bytes(
        mavlink2.MAVLink_set_position_target_local_ned_message(
            t_ms, target[0], target[1], frame, mask, *values
        ).pack(mav)
    )
    ref = mavlink2.MAVLink(None).decode(bytearray(data))
    got = decode_setpoint(data)
    assert got is not None
    assert got._fields == tuple(ref.ordered_fieldnames)  # pymavlink's names, its wire order
    assert tuple(got) == tuple(getattr(ref, name) for name in got._fields)


def test_the_setpoint_fast_path_leaves_everything_else_to_pymavlink() -> None:
    mav = mavlink2.MAVLink(None, 245, 190)
    good = setpoint_frame(
        mav, SYSID, mavlink2.MAV_FRAME_LOCAL_NED, 0xDC7, (0.0, 0.0, 0.0, 1.0, 0.0, 0.0)
    )
    assert decode_setpoint(good) is not None
    bad_crc = good[:-1] + bytes([good[-1] ^ 0xFF])
    heartbeat = bytes(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav))
    for data in (bad_crc, good[:-1], good + good, heartbeat + good, heartbeat, b"", b"\xfd" * 40):
        assert decode_setpoint(data) is None
    signed = signed_mav(KEY, 245, 190)
    assert decode_setpoint(setpoint_frame(signed, SYSID, 1, 0xDC7, (0.0,) * 6)) is None


# --------------------------------------------------------------------------- datagrams


def _any_message(kind: int, k: int) -> object:
    return [
        mavlink2.MAVLink_heartbeat_message(2, 12, 129, 393216, 4, 3),
        mavlink2.MAVLink_local_position_ned_message(k, 1.0, -2.0, -3.0, 0.0, 0.0, 0.0),
        mavlink2.MAVLink_attitude_message(k, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0),
        mavlink2.MAVLink_statustext_message(4, b"Hold" * (k % 12), 0, 0),
        mavlink2.MAVLink_command_ack_message(176, 0, 0, 0, 255, 190),
    ][kind]


@settings(max_examples=150, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(0, 4), st.sampled_from(["v2", "v1", "signed"])),
        min_size=1,
        max_size=8,
    )
)
def test_frames_are_split_where_pymavlink_finds_them_and_their_crc_checks(spec):
    v2, signed = unsigned_mav(3, 1), signed_mav(KEY, 3, 1)
    frames, sources = [], []
    for k, (kind, version) in enumerate(spec):
        msg = _any_message(kind, k)
        codec = signed if version == "signed" else v2
        sources.append((3, 1, codec.seq))
        if version == "v1":
            data = bytes(msg.pack(v2, force_mavlink1=True))  # type: ignore[attr-defined]
            v2.seq = (v2.seq + 1) & 0xFF
        else:
            data = pack(codec, msg)
        frames.append(data)
    datagram = b"".join(frames)
    bounds = split_frames(datagram)
    assert bounds is not None and [datagram[a:b] for a, b, _ in bounds] == frames
    assert [msgid for _, _, msgid in bounds] == [
        _any_message(kind, 0).get_msgId() for kind, _ in spec
    ]  # type: ignore[attr-defined]
    checked = []
    parser = mavlink2.MAVLink(None)
    parser.signing.secret_key = KEY  # so pymavlink accepts the signed frames it parses
    parser.signing.allow_unsigned_callback = lambda *_: True
    assert len(parser.parse_buffer(datagram) or []) == len(frames)
    for start, stop, msgid in bounds:
        extra = crc_extra(msgid)
        assert extra is not None
        checked.append(check_frame(datagram, start, stop, extra))
        corrupt = bytearray(datagram)
        corrupt[start + 4] ^= 0x01  # the sequence number: framing intact, CRC wrong
        assert check_frame(bytes(corrupt), start, stop, extra) is None
    assert checked == sources  # (sysid, compid, seq) of each frame, its CRC right


def test_what_is_not_whole_frames_is_not_split() -> None:
    mav = unsigned_mav(3, 1)
    frame = pack(mav, mavlink2.MAVLink_heartbeat_message(2, 12, 129, 393216, 4, 3))
    for data in (
        b"",
        frame[:-1],
        frame + frame[:5],
        frame + frame[:9],
        b"\x00" + frame,
        bytes(range(40)),
        b"\xfd\x09\x04" + frame[3:],
    ):  # an incompat flag nobody knows
        assert split_frames(data) is None, data
    hb = mavlink2.MAVLINK_MSG_ID_HEARTBEAT
    assert split_frames(frame + frame) == [(0, len(frame), hb), (len(frame), 2 * len(frame), hb)]


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=80), st.integers(0, 60))
def test_splitting_never_raises_and_never_splits_a_cut_frame(junk: bytes, cut: int) -> None:
    mav = unsigned_mav(3, 1)
    first = pack(mav, mavlink2.MAVLink_heartbeat_message(2, 12, 129, 393216, 4, 3))
    datagram = first + pack(
        mav, mavlink2.MAVLink_local_position_ned_message(1, 1.0, 2.0, 3.0, 0, 0, 0)
    )
    cut %= len(datagram)
    for data in (junk, datagram[:cut], datagram + junk, junk + datagram):
        bounds = split_frames(data)
        assert bounds is None or (bounds[0][0] == 0 and bounds[-1][1] == len(data))
    # A cut leaves the first frame whole, or nothing.
    want = [(0, len(first), mavlink2.MAVLINK_MSG_ID_HEARTBEAT)] if cut == len(first) else None
    assert split_frames(datagram[:cut]) == want


def test_crc_extra_is_the_dialects_and_unknown_ids_have_none() -> None:
    for msgid, cls in list(mavlink2.mavlink_map.items())[:50]:
        assert crc_extra(msgid) == cls.crc_extra
    assert crc_extra(0xFFFFFF) is None


@settings(max_examples=100, deadline=None)
@given(
    st.integers(0, 255),
    st.integers(-(2**63), 2**63 - 1),
    st.integers(-(2**63), 2**63 - 1),
    st.integers(0, 255),
    st.integers(0, 255),
)
def test_a_targeted_timesync_decodes_as_pymavlink_and_is_its_frame_when_untargeted(
    seq, tc1, ts1, target_system, target_component
):
    frames = fastpath.TimesyncFrames(240, 190)
    frame = frames.pack(seq, tc1, ts1, target_system, target_component)
    (msg,) = unsigned_mav(1, 1).parse_buffer(frame)
    assert (msg.tc1, msg.ts1, msg.get_seq(), msg.get_srcSystem()) == (tc1, ts1, seq, 240)
    payload = frame[10:-2]
    if target_system or target_component:  # the extension bytes follow pymavlink's 16
        assert payload[16:] == bytes([target_system, target_component]).rstrip(b"\0")
    else:
        sender = unsigned_mav(240, 190)
        sender.seq = seq
        assert frame == bytes(mavlink2.MAVLink_timesync_message(tc1, ts1).pack(sender))


def test_only_whole_good_frames_of_other_systems_are_another_vehicles_traffic():
    other = unsigned_mav(12, 1)
    hb = pack(other, other.heartbeat_encode(2, 12, 0, 0, 3))
    assert fastpath.from_others_only(hb + hb, 10)
    assert not fastpath.from_others_only(hb, 12)  # it names the vehicle itself
    damaged = bytearray(hb)
    damaged[12] ^= 0x01
    assert not fastpath.from_others_only(bytes(damaged), 10)  # a bad CRC
    assert not fastpath.from_others_only(hb[:-1], 10)  # not whole frames
    assert not fastpath.from_others_only(
        b"\xfd\x20\x00\x00\x00\x03\x01\xff\xff\xff" + bytes(34), 10
    )
