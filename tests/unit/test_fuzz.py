"""Fuzzing the packet handling of both sides, bounded in time.

hypothesis feeds :meth:`VehicleLink.receive_datagram` (the coordinator) and
:meth:`Px4Vehicle.receive_datagram` (the stub) random, truncated, bit-flipped and
oversized datagrams and genuine (valid CRC) packets with absurd values. Nothing may
raise, every bad frame must be counted (counters grow by exactly the number of bad
frames fed where that number is well defined, by at least one per bad datagram
otherwise), and the state invariants hold: a vehicle never takes a NaN setpoint as
its demand and never flies faster than its limit; a link's position is never NaN.

Every property is bounded (``max_examples``, ``deadline``) and derandomized, so the
suite is repeatable; ``FUZZ_EXAMPLES=N`` runs more. The live flood tests at the end
measure the telemetry rate of a real vehicle-sim loop while its port, and then the
coordinator transport's socket, are flooded with garbage from another process.
"""

from __future__ import annotations

import math
import os
import time
from typing import Any

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2
from support.mav import SYSID, THREE

from gcs_bearing.mavlink.events import PositionReceived
from gcs_bearing.mavlink.link import VehicleLink
from gcs_bearing.mavlink.signing import codec, signing_timestamp
from gcs_bearing.mission import parse_mission
from vehicle_sim.fleet import SimFleet
from vehicle_sim.px4 import MODE_OFFBOARD
from vehicle_sim.testing import mission_dict

EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "150"))
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=5000,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
KEY = bytes(range(7, 39))
HOLD = (4 << 16) | (3 << 24)


def _mav(sysid: int, compid: int, key: bytes | None = None) -> Any:
    return codec(sysid, compid, key)


def _pack(mav: mavlink2.MAVLink, msg: Any) -> bytes:
    data = bytes(msg.pack(mav))
    mav.seq = (mav.seq + 1) & 0xFF
    return data


def _vehicle_frames(mav: mavlink2.MAVLink) -> list[bytes]:
    """Genuine frames a PX4 sends: handled by the link and skimmed ones."""
    return [
        _pack(mav, mavlink2.MAVLink_heartbeat_message(2, 12, 129, HOLD, 4, 3)),
        _pack(
            mav, mavlink2.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3)
        ),
        _pack(mav, mavlink2.MAVLink_command_ack_message(400, 0, 0, 0, 255, 190)),
        _pack(mav, mavlink2.MAVLink_extended_sys_state_message(0, 2)),
        _pack(mav, mavlink2.MAVLink_statustext_message(6, b"Takeoff detected", 0, 0)),
        _pack(mav, mavlink2.MAVLink_attitude_message(5, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)),
    ]


def _gcs_frames(mav: mavlink2.MAVLink) -> list[bytes]:
    """Genuine frames a GCS sends to vehicle SYSID."""
    return [
        _pack(mav, mav.command_long_encode(SYSID, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)),
        _pack(mav, mav.command_long_encode(SYSID, 1, 176, 0, 129, 6, 0, 0, 0, 0, 0)),
        _pack(
            mav,
            mav.set_position_target_local_ned_encode(
                0, SYSID, 1, 1, 0x9C7, 0, 0, 0, 1.0, 1.0, -1.0, 0, 0, 0, 0, 0
            ),
        ),
        _pack(mav, mav.param_set_encode(SYSID, 1, b"MPC_XY_CRUISE", 3.0, 9)),
        _pack(mav, mav.ping_encode(1, 2, 0, 0)),
        _pack(mav, mav.heartbeat_encode(6, 8, 0, 0, 4, 3)),
    ]


def _connected_link(signed: bool) -> tuple[VehicleLink, mavlink2.MAVLink]:
    link = VehicleLink(3, SYSID, signing_key=KEY if signed else None)
    vehicle = _mav(SYSID, 1, KEY if signed else None)
    link.receive_datagram(b"".join(_vehicle_frames(vehicle)), 0.0)
    assert link.connected and link.position is not None
    return link, vehicle


def _link_state(link: VehicleLink) -> tuple[Any, ...]:
    return (link.position, link.status, link.connected)


def _bad(link: VehicleLink) -> int:
    return link.counters.refused


# The slowest physics the schema allows: each example below flies the vehicle for a while.
_MISSION = parse_mission(mission_dict(THREE, [(1, 3), (2, 3)], simulation={"physics_hz": 250.0}))
SLOW = settings(FUZZ, max_examples=max(10, EXAMPLES // 4))


def _signed_vehicle() -> tuple[Any, SimFleet]:
    fleet = SimFleet(_MISSION, spawn="air")
    fleet.datagrams_to_send(0.0)
    return fleet.vehicle(SYSID), fleet


def _vehicle_bad(v: Any) -> int:
    s = v.stats
    return s.garbage + s.unhandled + s.unsigned + s.bad_signature + s.other_system


def _vehicle_invariants(v: Any, fleet: SimFleet, now: float) -> None:
    d = v.demand
    assert np.isfinite(d.velocity).all() and np.isfinite(d.target).all(), (d.velocity, d.target)
    assert np.isfinite(v.velocity_demand_enu()).all()
    fleet.datagrams_to_send(now)  # physics steps on whatever the vehicle demands
    p, vel = fleet.position_enu(SYSID), fleet.velocity_enu(SYSID)
    assert np.isfinite(p).all() and np.isfinite(vel).all()
    assert np.linalg.norm(vel) <= fleet.mission.simulation.vehicle_max_speed * 1.01 + 1e-6
    assert all(math.isfinite(p.value) for p in v._params), [(p.name, p.value) for p in v._params]


# --------------------------------------------------------------------------- random and oversized


@FUZZ
@given(data=st.binary(min_size=1, max_size=600), signed=st.booleans())
def test_link_survives_random_datagrams_and_counts_each(data: bytes, signed: bool) -> None:
    link, _ = _connected_link(signed)
    state, bad, foreign, received = (
        _link_state(link),
        _bad(link),
        link.counters.foreign_packets,
        link.counters.received,
    )
    link.receive_datagram(data, 0.1)
    link.poll(0.2)
    # Every datagram is accounted for; random bytes are (almost surely) refused.
    assert (
        _bad(link) + link.counters.foreign_packets + link.counters.received
        > bad + foreign + received
    )
    if link.counters.received == received:
        assert _link_state(link) == state


@FUZZ
@given(data=st.binary(min_size=1, max_size=600), signed=st.booleans())
def test_vehicle_survives_random_datagrams_and_counts_each(data: bytes, signed: bool) -> None:
    v, fleet = _signed_vehicle()
    if signed:
        from vehicle_sim.px4 import Signing

        v.configure_signing(Signing(KEY, initial_timestamp=signing_timestamp(time.time())))
    before = _vehicle_bad(v)
    v.receive_datagram(data, 0.1)
    assert _vehicle_bad(v) + v.stats.messages > before
    _vehicle_invariants(v, fleet, 0.2)


@settings(FUZZ, max_examples=max(10, EXAMPLES // 10))
@given(size=st.integers(1500, 65507), seed=st.integers(0, 2**32 - 1))
def test_oversized_garbage_is_refused_on_both_sides(size: int, seed: int) -> None:
    data = np.random.default_rng(seed).bytes(size)
    link, _ = _connected_link(False)
    bad = _bad(link)
    link.receive_datagram(data, 0.1)
    assert _bad(link) > bad and all(map(math.isfinite, link.position.position_ned))  # type: ignore[union-attr]
    v, fleet = _signed_vehicle()
    before = _vehicle_bad(v)
    v.receive_datagram(data, 0.1)
    assert _vehicle_bad(v) > before
    _vehicle_invariants(v, fleet, 0.2)


def test_an_oversized_datagram_of_genuine_frames_is_read_whole() -> None:
    link, vehicle = _connected_link(False)
    frames: list[bytes] = []
    while sum(map(len, frames)) < 60_000:
        k = len(frames)
        frames.append(
            _pack(
                vehicle,
                mavlink2.MAVLink_local_position_ned_message(2000 + k, k, 1.5, -2.5, 0.1, 0.2, 0.3),
            )
        )
    data = b"".join(frames)
    assert 60_000 <= len(data) <= 65_507  # the largest UDP payload
    received = link.counters.received
    events = link.receive_datagram(data, 0.5)
    n = len(frames)
    assert link.counters.received - received == n and len(events) == n
    assert isinstance(events[-1], PositionReceived)
    assert link.position.position_ned == (float(n - 1), 1.5, -2.5)  # type: ignore[union-attr]


# ------------------------------------------------------------------------- bit flips and truncation


@FUZZ
@given(
    picks=st.lists(
        st.tuples(st.integers(0, 5), st.integers(3, 10_000), st.integers(0, 7)),
        min_size=1,
        max_size=6,
    ),
    signed=st.booleans(),
)
def test_link_counts_every_bit_flipped_frame_exactly_once(
    picks: list[tuple[int, int, int]], signed: bool
) -> None:
    """A flip past the framing bytes (magic, length, flags) spoils CRC, msgid or
    signature: one count each."""
    link, vehicle = _connected_link(signed)
    frames = _vehicle_frames(vehicle)
    spoilt = []
    for which, where, bit in picks:
        f = bytearray(frames[which])
        f[3 + where % (len(f) - 3)] ^= 1 << bit
        spoilt.append(bytes(f))
    state, bad, received = _link_state(link), _bad(link), link.counters.received
    link.receive_datagram(b"".join(spoilt), 0.1)
    assert _bad(link) - bad == len(spoilt)
    assert link.counters.received == received and _link_state(link) == state


@FUZZ
@given(
    picks=st.lists(
        st.tuples(st.integers(0, 5), st.integers(3, 10_000), st.integers(0, 7)),
        min_size=1,
        max_size=6,
    ),
    signed=st.booleans(),
)
def test_vehicle_counts_every_bit_flipped_frame_exactly_once(
    picks: list[tuple[int, int, int]], signed: bool
) -> None:
    v, fleet = _signed_vehicle()
    gcs = _mav(255, 190, KEY if signed else None)
    if signed:
        from vehicle_sim.px4 import Signing

        v.configure_signing(Signing(KEY, initial_timestamp=signing_timestamp(time.time())))
    frames = _gcs_frames(gcs)
    spoilt = []
    for which, where, bit in picks:
        f = bytearray(frames[which])
        f[3 + where % (len(f) - 3)] ^= 1 << bit
        spoilt.append(bytes(f))
    armed, mode, commands, setpoints = v.armed, v.mode, v.stats.commands, v.stats.setpoints
    before = _vehicle_bad(v)
    v.receive_datagram(b"".join(spoilt), 0.1)
    assert _vehicle_bad(v) - before == len(spoilt)
    assert (v.armed, v.mode, v.stats.commands, v.stats.setpoints) == (
        armed,
        mode,
        commands,
        setpoints,
    )
    _vehicle_invariants(v, fleet, 0.2)


@FUZZ
@given(which=st.integers(0, 5), flip=st.integers(0, 2), bit=st.integers(0, 7), signed=st.booleans())
def test_a_flipped_framing_byte_is_counted_and_accepts_nothing(
    which: int, flip: int, bit: int, signed: bool
) -> None:
    link, vehicle = _connected_link(signed)
    f = bytearray(_vehicle_frames(vehicle)[which])
    f[flip] ^= 1 << bit
    state, bad, received = _link_state(link), _bad(link), link.counters.received
    link.receive_datagram(bytes(f), 0.1)
    assert _bad(link) > bad and link.counters.received == received and _link_state(link) == state


@FUZZ
@given(cut=st.integers(1, 10_000), signed=st.booleans())
def test_a_truncated_datagram_keeps_its_whole_frames_and_counts_the_cut_one(
    cut: int, signed: bool
) -> None:
    link, vehicle = _connected_link(signed)
    frames = [
        _pack(vehicle, mavlink2.MAVLink_local_position_ned_message(5000 + k, k, 0, 0, 0, 0, 0))
        for k in range(4)
    ]
    data = b"".join(frames)
    cut = cut % (len(data) - 1) + 1  # 1 .. len-1 bytes kept
    whole = sum(1 for k in range(1, 5) if len(b"".join(frames[:k])) <= cut)
    partial = cut not in {len(b"".join(frames[:k])) for k in range(5)}
    bad, received = _bad(link), link.counters.received
    link.receive_datagram(data[:cut], 0.1)
    assert link.counters.received - received == whole
    assert _bad(link) - bad >= (1 if partial else 0)
    if whole:
        assert link.position.position_ned == (float(whole - 1), 0.0, 0.0)  # type: ignore[union-attr]


@FUZZ
@given(cut=st.integers(1, 10_000))
def test_vehicle_ignores_a_truncated_command(cut: int) -> None:
    v, fleet = _signed_vehicle()
    frame = _gcs_frames(_mav(255, 190))[0]  # force disarm
    cut = cut % (len(frame) - 1) + 1
    before = _vehicle_bad(v)
    v.receive_datagram(frame[:cut], 0.1)
    assert _vehicle_bad(v) > before and v.armed and v.stats.commands == 0
    _vehicle_invariants(v, fleet, 0.2)


# ------------------------------------------------------------------- genuine packets, absurd values

ABSURD = st.one_of(
    st.just(math.nan),
    st.just(math.inf),
    st.just(-math.inf),
    st.just(3.4e38),
    st.just(-3.4e38),
    st.floats(width=32, allow_nan=True, allow_infinity=True),
)
U8 = st.integers(0, 255)


@SLOW
@given(
    values=st.lists(ABSURD, min_size=11, max_size=11),
    mask=st.integers(0, 0xFFFF),
    frame=U8,
    target=st.sampled_from([SYSID, 0, 9, 255]),
    comp=st.sampled_from([1, 0, 7]),
)
def test_vehicle_never_takes_a_nan_or_absurd_setpoint_as_its_demand(
    values: list[float], mask: int, frame: int, target: int, comp: int
) -> None:
    v, fleet = _signed_vehicle()
    gcs = _mav(255, 190)
    # A sane stream first, so OFFBOARD is entered and the absurd setpoint would be applied.
    for k in range(25):
        v.receive_datagram(
            _pack(
                gcs,
                gcs.set_position_target_local_ned_encode(
                    0, SYSID, 1, 1, 0x9C7, 0, 0, 0, 0.5, 0.0, 0.0, 0, 0, 0, 0, 0
                ),
            ),
            0.05 * k,
        )
    v.receive_datagram(
        _pack(gcs, gcs.command_long_encode(SYSID, 1, 176, 0, 129, 6, 0, 0, 0, 0, 0)), 1.25
    )
    fleet.datagrams_to_send(1.25)
    assert v.mode == MODE_OFFBOARD  # so an accepted setpoint would become the demand at once
    before_bad, setpoints = _vehicle_bad(v), v.stats.setpoints
    msg = gcs.set_position_target_local_ned_encode(0, target, comp, frame, mask, *values)
    v.receive_datagram(_pack(gcs, msg), 1.3)
    took = v.stats.setpoints - setpoints
    refused = _vehicle_bad(v) - before_bad
    assert took + refused == 1  # accepted or counted, never silently lost
    if target not in (0, SYSID) or comp not in (0, 1):
        assert refused == 1
    for t in (1.35, 1.6, 2.5):  # 2.5: past COM_OF_LOSS_T, the vehicle fell back to Hold
        _vehicle_invariants(v, fleet, t)


@SLOW
@given(
    command=st.one_of(
        st.sampled_from([400, 176, 22, 21, 20, 511, 512, 520]), st.integers(0, 65535)
    ),
    params=st.lists(ABSURD, min_size=7, max_size=7),
    int_frame=st.booleans(),
)
def test_vehicle_survives_commands_with_absurd_params(
    command: int, params: list[float], int_frame: bool
) -> None:
    v, fleet = _signed_vehicle()
    gcs = _mav(255, 190)
    if int_frame:
        xy = [int(p) if math.isfinite(p) and abs(p) < 2**31 else 2**31 - 1 for p in params[4:6]]
        msg = gcs.command_int_encode(
            SYSID, 1, 0, command, 0, 0, *params[:4], xy[0], xy[1], params[6]
        )
    else:
        msg = gcs.command_long_encode(SYSID, 1, command, 0, *params)
    v.receive_datagram(_pack(gcs, msg), 0.1)
    assert v.stats.commands == 1
    acks = [
        m
        for d in v.datagrams_to_send(0.15)
        for m in gcs.parse_buffer(d) or []
        if m.get_type() == "COMMAND_ACK"
    ]
    assert [a.command for a in acks] == [command]  # answered, whatever it was
    for t in (0.5, 1.5):
        _vehicle_invariants(v, fleet, t)


@FUZZ
@given(
    name=st.sampled_from(
        [
            "COM_OF_LOSS_T",
            "MPC_XY_CRUISE",
            "MPC_Z_VEL_MAX_UP",
            "COM_OBL_RC_ACT",
            "MAV_SYS_ID",
            "NO_SUCH",
        ]
    ),
    value=ABSURD,
    ptype=st.integers(0, 12),
)
def test_vehicle_params_stay_finite_whatever_is_set(name: str, value: float, ptype: int) -> None:
    v, fleet = _signed_vehicle()
    gcs = _mav(255, 190)
    v.receive_datagram(_pack(gcs, gcs.param_set_encode(SYSID, 1, name.encode(), value, ptype)), 0.1)
    _vehicle_invariants(v, fleet, 0.5)


@FUZZ
@given(
    values=st.lists(ABSURD, min_size=6, max_size=6),
    t_ms=st.integers(0, 2**32 - 1),
    custom_mode=st.integers(0, 2**32 - 1),
    base_mode=U8,
    landed=U8,
    msgid=st.integers(0, 2**24 - 1),
    text=st.binary(max_size=50),
    ack=st.tuples(st.integers(0, 65535), U8, U8),
    signed=st.booleans(),
)
def test_link_state_stays_finite_under_genuine_packets_with_absurd_values(
    values: list[float],
    t_ms: int,
    custom_mode: int,
    base_mode: int,
    landed: int,
    msgid: int,
    text: bytes,
    ack: tuple[int, int, int],
    signed: bool,
) -> None:
    link, vehicle = _connected_link(signed)
    link.arm(0.05)
    before_invalid = link.counters.invalid_values
    datagram = b"".join(
        [
            _pack(vehicle, mavlink2.MAVLink_local_position_ned_message(t_ms, *values)),
            _pack(vehicle, mavlink2.MAVLink_heartbeat_message(2, 12, base_mode, custom_mode, 4, 3)),
            _pack(vehicle, mavlink2.MAVLink_extended_sys_state_message(0, landed)),
            _pack(vehicle, mavlink2.MAVLink_statustext_message(4, text, 1 + t_ms % 7, t_ms % 3)),
            _pack(vehicle, mavlink2.MAVLink_command_ack_message(ack[0], ack[1], 0, 0, ack[2], 190)),
        ]
    )
    unknown = bytearray(_vehicle_frames(vehicle)[5])  # re-label an ATTITUDE (30) with another msgid
    unknown[7:10] = (msgid if msgid != 30 else 31).to_bytes(3, "little")
    link.receive_datagram(datagram, 0.1)
    unknown_before = (
        link.counters.unknown_packets + link.counters.bad_packets + link.counters.bad_signatures
    )
    link.receive_datagram(bytes(unknown), 0.12)
    link.poll(0.2)
    link.poll(5.0)
    pos = link.position
    assert pos is not None and all(map(math.isfinite, pos.position_ned + pos.velocity_ned))
    finite = all(map(math.isfinite, values))
    assert link.counters.invalid_values - before_invalid == (0 if finite else 1)
    if not finite:
        assert pos.position_ned == (1.0, 2.0, -3.0)  # the last finite sample stays
    # The re-labelled frame is refused (unknown id, or a CRC/signature that no longer fits).
    assert (
        link.counters.unknown_packets + link.counters.bad_packets + link.counters.bad_signatures
        == unknown_before + 1
    )
    assert link.status is not None and isinstance(link.status.mode, str)


# ------------------------------------------------------------------------ a live loop under a flood
