"""MAVLink 2 signing, as a specification: the key, the timestamps, and intruders that try.

Sans-IO first (gcs_bearing.mavlink.signing, VehicleLink, Px4Vehicle paired in memory), then
real UDP: a rogue *process* on this machine sends unsigned and wrong-key arm, mode and
setpoint packets to a signed ``vehicle-sim`` vehicle while a properly signed client
watches its state; a rogue "vehicle" with the mission's sysid but no valid signature
talks to the coordinator's FleetTransport; and vehicle-sim is restarted (killed) to
show its signature timestamps never go backwards.
"""

from __future__ import annotations

import itertools
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2
from support.mav import (
    KEY,
    KEY_HEX,
    SYSID,
    WRONG,
    frame_timestamp,
    frames,
    pack,
    signed_mav,
    unsigned_mav,
)

from gcs_bearing.mavlink.events import Connected, SignatureRejected
from gcs_bearing.mavlink.link import VehicleLink
from gcs_bearing.mavlink.signing import (
    UNITS_PER_SECOND,
    SignatureClock,
    SigningError,
    SigningKey,
    SigningStateError,
    TimestampStore,
    load_key,
    mission_signing,
    parse_key,
    signing_timestamp,
)
from gcs_bearing.mavlink.transport import AddressConflict, security_notice
from vehicle_sim.px4 import MODE_HOLD, MODE_OFFBOARD, Signing


def _attack_messages(mav: mavlink2.MAVLink, target: int) -> list[bytes]:
    """Arm (forced), DO_SET_MODE OFFBOARD, a velocity setpoint and a takeoff, from ``mav``."""
    return [
        pack(
            mav,
            mav.command_long_encode(
                target, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0
            ),
        ),  # force disarm: would drop it
        pack(
            mav,
            mav.command_long_encode(
                target, 1, mavlink2.MAV_CMD_DO_SET_MODE, 0, 129, 6, 0, 0, 0, 0, 0
            ),
        ),
        pack(
            mav,
            mav.set_position_target_local_ned_encode(
                0,
                target,
                1,
                mavlink2.MAV_FRAME_LOCAL_NED,
                0x9C7,
                0,
                0,
                0,
                4.0,
                4.0,
                -4.0,
                0,
                0,
                0,
                0,
                0,
            ),
        ),
        pack(
            mav,
            mav.command_long_encode(target, 1, mavlink2.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0),
        ),
    ]


# --------------------------------------------------------------------------- the key


class _Vehicles:
    def __init__(self, **kw: Any) -> None:
        self.signing_key_file = kw.get("signing_key_file")
        self.signing_key_env = kw.get("signing_key_env")
        self.signing_state_dir = kw.get("signing_state_dir")


@pytest.mark.parametrize(
    "content",
    [
        KEY_HEX.encode() + b"\n",
        KEY_HEX.upper().encode(),
        b"0x" + KEY_HEX.encode(),
        KEY,
        b"  " + KEY_HEX[:32].encode() + b"\n" + KEY_HEX[32:].encode() + b"\n",
    ],
)
def test_key_file_holds_hex_text_or_32_raw_bytes(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "fleet.key"
    path.write_bytes(content)
    key = load_key(_Vehicles(signing_key_file=str(path)))
    assert key is not None and key.secret == KEY and key.source == f"file {path}"


def test_key_from_environment_variable_and_relative_file(tmp_path: Path) -> None:
    key = load_key(_Vehicles(signing_key_env="FLEET_KEY"), environ={"FLEET_KEY": KEY_HEX})
    assert key is not None and key.secret == KEY and "FLEET_KEY" in key.source
    (tmp_path / "k.hex").write_text(KEY_HEX)
    rel = load_key(_Vehicles(signing_key_file="k.hex"), base_dir=tmp_path)
    assert rel is not None and rel.secret == KEY
    assert load_key(_Vehicles()) is None


_SECRET_HEX = "ab" * 16 + "cd" * 15  # 62 digits: one byte short, content that must not leak


@pytest.mark.parametrize(
    "setup, field, detail",
    [
        (
            {"signing_key_file": "{tmp}/missing.key"},
            "vehicles.signing_key_file",
            "missing.key not found",
        ),
        ({"signing_key_file": "{tmp}"}, "vehicles.signing_key_file", "is a directory"),
        ({"signing_key_file": "{tmp}/short.key"}, "vehicles.signing_key_file", "found 62"),
        ({"signing_key_file": "{tmp}/raw31.key"}, "vehicles.signing_key_file", "neither"),
        ({"signing_key_file": "{tmp}/zero.key"}, "vehicles.signing_key_file", "all-zero"),
        ({"signing_key_env": "NO_SUCH_VAR"}, "vehicles.signing_key_env", "NO_SUCH_VAR is not set"),
        (
            {"signing_key_env": "BAD_VAR"},
            "vehicles.signing_key_env",
            "BAD_VAR: expected 64 hex digits",
        ),
        ({"signing_key_env": "SHORT_VAR"}, "vehicles.signing_key_env", "found 62"),
        (
            {"signing_key_env": "SHORT_VAR", "signing_key_file": "{tmp}/short.key"},
            "vehicles.signing_key_file and vehicles.signing_key_env",
            "not both",
        ),
    ],
)
def test_bad_key_is_refused_naming_field_and_source_never_the_key(
    tmp_path: Path, setup: dict[str, str], field: str, detail: str
) -> None:
    (tmp_path / "short.key").write_text(_SECRET_HEX)
    (tmp_path / "raw31.key").write_bytes(bytes(range(200, 231)))
    (tmp_path / "zero.key").write_text("00" * 32)
    env = {"BAD_VAR": "not hex at all, a passphrase?", "SHORT_VAR": _SECRET_HEX}
    kw = {k: v.replace("{tmp}", str(tmp_path)) for k, v in setup.items()}
    with pytest.raises(SigningError) as err:
        load_key(_Vehicles(**kw), environ=env)
    message = str(err.value)
    assert message.startswith(field) and detail in message
    assert _SECRET_HEX[:8] not in message and "not hex at all" not in message


def test_key_repr_shows_a_fingerprint_never_the_secret() -> None:
    key = SigningKey(KEY, "file /k")
    for text in (repr(key), str(key), f"{key}", repr([key])):
        assert KEY_HEX not in text and KEY_HEX[:8] not in text and repr(KEY) not in text
        assert key.fingerprint in text
    assert len(key.fingerprint) == 16 and key.fingerprint != KEY_HEX[:16]
    assert KEY_HEX not in repr(VehicleLink(3, 3, signing_key=key))
    shown = repr(Signing(KEY)) + repr(_signed_vehicle().signing)
    assert repr(KEY) not in shown and KEY_HEX not in shown
    with pytest.raises(SigningError, match="32 bytes, got 5"):
        SigningKey(b"short", "file /k")
    with pytest.raises(SigningError):
        parse_key(b"", "x")


def test_mission_signing_defaults_the_state_dir_and_refuses_a_dir_without_key(
    tmp_path: Path,
) -> None:
    class M:
        vehicles = _Vehicles(signing_key_env="K")

    s = mission_signing(M(), environ={"K": KEY_HEX, "XDG_STATE_HOME": str(tmp_path)})
    assert s is not None and s.state_dir == tmp_path / "gcs-bearing" / "signing"

    class N:
        vehicles = _Vehicles(signing_state_dir=str(tmp_path))

    with pytest.raises(SigningError, match="signing_state_dir is set but no key"):
        mission_signing(N(), environ={})


# --------------------------------------------------------------------------- timestamps


def test_timestamp_store_is_atomic_and_refuses_a_corrupt_file(tmp_path: Path) -> None:
    store = TimestampStore(tmp_path / "state", SigningKey(KEY, "t"), "gcs255.190-agent3")
    assert store.load() is None
    store.save(123456789)
    assert store.load() == 123456789
    assert [p.name for p in (tmp_path / "state").iterdir()] == [
        store.path.name
    ]  # no temp file left
    assert KEY_HEX not in store.path.name and SigningKey(KEY, "t").fingerprint in store.path.name
    store.path.write_text("garbage")
    with pytest.raises(SigningStateError, match=str(store.path)):
        store.load()
    with pytest.raises(SigningStateError, match="stream name"):
        TimestampStore(tmp_path, SigningKey(KEY, "t"), "../escape")


def _link_frames(link: VehicleLink, t0: float, t1: float, dt: float) -> list[bytes]:
    out: list[bytes] = []
    t = t0
    while t <= t1:
        link.set_velocity_ned((0.0, 0.0, 0.0), t)
        link.poll(t)
        for d in link.datagrams_to_send():
            out.extend(frames(d))
        t += dt
    return out


@pytest.mark.parametrize("crash", [True, False])
def test_link_signature_timestamps_never_go_backwards_across_restarts(
    tmp_path: Path, crash: bool
) -> None:
    key = SigningKey(KEY, "t")
    wall = 1.8e9
    store = TimestampStore(tmp_path, key, "gcs255.190-agent3")
    first = VehicleLink(
        3, SYSID, signing_key=key, signing_clock=SignatureClock(store, wall_time=wall)
    )
    sent = _link_frames(first, 0.0, 30.0, 0.02)  # 30 s at 50 Hz plus heartbeats
    stamps = [frame_timestamp(f) for f in sent]
    assert all(b > a for a, b in itertools.pairwise(stamps))  # strictly increasing within a run
    assert stamps[-1] - stamps[0] >= 29 * UNITS_PER_SECOND  # keeps pace with the clock
    if not crash:
        first.close()
    # The restart comes with the wall clock stepped back an hour (no NTP yet, RTC drift).
    clock = SignatureClock(store, wall_time=wall - 3600.0)
    assert clock.resumed_from_store
    second = VehicleLink(3, SYSID, signing_key=key, signing_clock=clock)
    again = [frame_timestamp(f) for f in _link_frames(second, 0.0, 1.0, 0.02)]
    assert again[0] > stamps[-1]
    # A receiver that accepted the first run's stream accepts the second's (nothing looks replayed).
    vehicle = signed_mav(KEY, SYSID, 1, timestamp=0)
    for f in sent[-5:] + _link_frames(second, 1.02, 1.1, 0.02):
        assert vehicle.decode(bytearray(f)) is not None


def test_an_unusable_state_dir_fails_before_anything_is_signed(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    store = TimestampStore(blocker / "sub", SigningKey(KEY, "t"), "s")
    with pytest.raises(SigningStateError, match="cannot be read: Not a directory") as err:
        SignatureClock(store, wall_time=1.8e9)
    assert str(store.path) in str(err.value)
    with pytest.raises(SigningStateError, match="cannot be written"):
        store.save(1)
    # Later, in flight, a failing renewal is counted, never raised into the link.
    good = TimestampStore(tmp_path / "ok", SigningKey(KEY, "t"), "s")
    clock = SignatureClock(good, wall_time=1.8e9)
    link = VehicleLink(3, SYSID, signing_key=KEY, signing_clock=clock)
    good.directory = blocker / "sub"
    good.path = good.directory / "x.timestamp"
    _link_frames(link, 0.0, 12.0, 0.5)
    assert (
        clock.failed_writes >= 1
        and clock.last_error is not None
        and KEY_HEX not in clock.last_error
    )


# --------------------------------------------------------------------------- sans-IO intruders


def test_a_forged_frame_cannot_lock_a_genuine_stream_out() -> None:
    """pymavlink 2.4.50 records a stream's timestamp before checking the signature; we do not."""
    link = VehicleLink(3, SYSID, signing_key=KEY)
    forger = signed_mav(WRONG, SYSID, 1, timestamp=(1 << 48) - 10)  # huge timestamp, wrong key
    hb = mavlink2.MAVLink_heartbeat_message(2, 12, 1, MODE_HOLD, 3, 3)
    assert link.receive_datagram(pack(forger, hb), 0.0) == [SignatureRejected("bad_signature", 1)]
    vehicle = signed_mav(KEY, SYSID, 1)
    events = link.receive_datagram(pack(vehicle, hb), 0.1)
    assert Connected(SYSID, 1) in events and link.counters.bad_signatures == 1


def test_a_vehicle_an_hour_behind_is_refused_until_it_hears_our_time_then_taken() -> None:
    """A vehicle power-cycled since its key was provisioned: its first frames are authentic
    but an hour behind, a new stream outside the minute MAVLink allows. They are refused,
    and the link hands back one signed HEARTBEAT per period for its sender; signing keeps
    the largest timestamp it accepted, so the vehicle's next frames are current and taken."""
    link = VehicleLink(3, SYSID, signing_key=KEY)
    hour_ago = signing_timestamp(time.time() - 3600.0)
    vehicle = signed_mav(KEY, SYSID, 1, timestamp=hour_ago)
    hb = mavlink2.MAVLink_heartbeat_message(2, 12, 1, MODE_HOLD, 3, 3)
    assert link.receive_datagram(pack(vehicle, hb), 0.0) == [SignatureRejected("bad_signature", 1)]
    assert link.catch_up(0.0) is not None
    assert link.catch_up(0.0) is None  # nothing more behind since
    link.receive_datagram(pack(vehicle, hb), 0.1)
    assert link.catch_up(0.1) is None  # within the heartbeat period of the first
    assert link.last_heard is None and link.counters.bad_signatures == 2
    link.receive_datagram(pack(vehicle, hb), 1.1)
    told = link.catch_up(1.1)
    assert told is not None and frame_timestamp(told) > hour_ago + 3000 * UNITS_PER_SECOND
    heard = [m.get_type() for m in vehicle.parse_buffer(told) or []]
    assert heard == ["HEARTBEAT"]  # authentic and ahead of the vehicle: taken
    assert vehicle.signing.timestamp >= frame_timestamp(told)
    assert Connected(SYSID, 1) in link.receive_datagram(pack(vehicle, hb), 1.2)
    assert link.catch_up(1.3) is None  # heard: nothing more to tell


def test_only_authentic_frames_behind_are_told_our_time() -> None:
    link = VehicleLink(3, SYSID, signing_key=KEY)
    hour_ago = signing_timestamp(time.time() - 3600.0)
    hb = mavlink2.MAVLink_heartbeat_message(2, 12, 1, MODE_HOLD, 3, 3)
    for mav in (signed_mav(WRONG, SYSID, 1, timestamp=hour_ago), unsigned_mav(SYSID, 1)):
        link.receive_datagram(pack(mav, hb), 0.0)
        assert link.catch_up(0.0) is None
    assert VehicleLink(3, SYSID).catch_up(0.0) is None  # unsigned link


def test_rogue_vehicle_with_the_mission_sysid_but_no_valid_signature_is_ignored() -> None:
    link = VehicleLink(3, SYSID, signing_key=KEY)
    rogues = [unsigned_mav(SYSID, 1), signed_mav(WRONG, SYSID, 1)]
    fed = 0
    for k, mav in enumerate(rogues):
        for t in range(20):
            now = 0.05 * t + k
            data = pack(
                mav, mavlink2.MAVLink_heartbeat_message(2, 12, 129, MODE_OFFBOARD, 4, 3)
            ) + pack(
                mav, mavlink2.MAVLink_local_position_ned_message(int(now * 1e3), 5, 5, -5, 1, 1, 1)
            )
            events = link.receive_datagram(data, now)
            fed += 2
            assert all(isinstance(e, SignatureRejected) for e in events)
    link.poll(3.0)
    assert (
        not link.connected
        and link.position is None
        and link.status is None
        and link.last_heard is None
    )
    c = link.counters
    assert (c.unsigned_packets, c.bad_signatures, c.received) == (40, 40, 0) and c.refused == fed
    # A replay of a genuine signed frame is refused too.
    vehicle = signed_mav(KEY, SYSID, 1)
    genuine = pack(vehicle, mavlink2.MAVLink_heartbeat_message(2, 12, 1, MODE_HOLD, 3, 3))
    assert Connected(SYSID, 1) in link.receive_datagram(genuine, 3.1)
    link.receive_datagram(genuine, 3.2)
    assert link.counters.bad_signatures == 41 and link.counters.received == 1


def _signed_vehicle() -> Any:
    from vehicle_sim.px4 import Demand, Kinematics, Px4Vehicle

    v = Px4Vehicle(
        SYSID,
        Kinematics.standalone((0.0, 0.0, 5.0)),
        Demand.standalone(),
        armed=True,
        signing=Signing(KEY, initial_timestamp=signing_timestamp(time.time())),
    )
    v.datagrams_to_send(0.0)
    return v


def test_signed_vehicle_ignores_unsigned_wrong_key_and_replayed_commands() -> None:
    v = _signed_vehicle()
    unsigned, wrong = unsigned_mav(255, 190), signed_mav(WRONG, 255, 190)
    for k, mav in enumerate((unsigned, wrong)):
        for frame in _attack_messages(mav, SYSID):
            v.receive_datagram(frame, 0.1 + k)
    assert v.armed and v.mode == MODE_HOLD and v.stats.setpoints == 0 and v.stats.commands == 0
    assert (v.stats.unsigned, v.stats.bad_signature, v.stats.garbage) == (4, 4, 0)
    assert not [
        m
        for d in v.datagrams_to_send(2.0)
        for m in unsigned_mav(255, 190).parse_buffer(d) or []
        if m.get_type() == "COMMAND_ACK"
    ]  # no answer to an intruder
    gcs = signed_mav(KEY, 255, 190)
    land = _attack_messages(gcs, SYSID)[3]
    v.receive_datagram(land, 2.1)
    assert v.stats.commands == 1 and v.mode != MODE_HOLD  # the key holder is obeyed
    v.receive_datagram(land, 2.2)  # the same frame again: a replay
    assert v.stats.commands == 1 and v.stats.bad_signature == 5


def test_the_same_attack_packets_do_take_over_an_unsigned_vehicle() -> None:
    """The control experiment: without signing, these very packets disarm and steer it."""
    from vehicle_sim.px4 import Demand, Kinematics, Px4Vehicle

    v = Px4Vehicle(SYSID, Kinematics.standalone((0.0, 0.0, 5.0)), Demand.standalone(), armed=True)
    v.datagrams_to_send(0.0)
    for frame in _attack_messages(unsigned_mav(255, 190), SYSID):
        v.receive_datagram(frame, 0.1)
    assert not v.armed and v.stats.commands == 3 and v.stats.setpoints == 1


def test_security_notices_name_both_addresses_and_never_a_key() -> None:
    text = security_notice(3, AddressConflict(3, ("127.0.0.1", 5000), ("127.0.0.1", 6000)))
    assert text is not None and "127.0.0.1:5000" in text and "127.0.0.1:6000" in text
    assert "unsigned" in (security_notice(3, SignatureRejected("unsigned", 10)) or "")
    assert security_notice(3, Connected(3, 1)) is None


# --------------------------------------------------------------------------- real UDP
