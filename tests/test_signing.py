"""MAVLink 2 signing, as a specification: the key, the timestamps, and intruders that try.

Sans-IO first (gcs_bearing.mavlink.signing, VehicleLink, Px4Vehicle paired in memory), then
real UDP: a rogue *process* on this machine sends unsigned and wrong-key arm, mode and
setpoint packets to a signed ``vehicle-sim`` vehicle while a properly signed client
watches its state; a rogue "vehicle" with the mission's sysid but no valid signature
talks to the coordinator's FleetTransport; and vehicle-sim is restarted (killed) to
show its signature timestamps never go backwards.
"""

from __future__ import annotations

import asyncio
import itertools
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.mavlink.link import (
    Connected,
    SignatureRejected,
    VehicleLink,
)
from gcs_bearing.mission.model import load_mission
from gcs_bearing.mavlink.signing import (
    UNITS_PER_SECOND,
    SignatureClock,
    SigningError,
    SigningKey,
    SigningStateError,
    TimestampStore,
    harden,
    load_key,
    mission_signing,
    parse_key,
    signing_timestamp,
    vehicle_stream,
)
from gcs_bearing.mavlink.transport import AddressConflict, FleetTransport, security_notice
from vehicle_sim.px4.vehicle import MODE_HOLD, MODE_OFFBOARD, Signing
from vehicle_sim.testing import SimProcess, mission_dict, write_mission

KEY = bytes(range(1, 33))
WRONG = bytes(range(101, 133))
KEY_HEX = KEY.hex()
SYSID = 3


def _signed_mav(key: bytes, sysid: int, compid: int, *, timestamp: int | None = None,
                link_id: int = 0) -> mavlink2.MAVLink:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.robust_parsing = True
    harden(mav, key, link_id=link_id)
    mav.signing.timestamp = signing_timestamp(time.time()) if timestamp is None else timestamp
    return mav


def _unsigned_mav(sysid: int, compid: int) -> mavlink2.MAVLink:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.robust_parsing = True
    return mav


def _pack(mav: mavlink2.MAVLink, msg: Any) -> bytes:
    data = msg.pack(mav)
    mav.seq = (mav.seq + 1) & 0xFF
    return bytes(data)


def _frame_timestamp(frame: bytes) -> int:
    """The 48-bit signature timestamp of one signed MAVLink 2 frame."""
    assert frame[0] == 0xFD and frame[2] & 1
    low, high = struct.unpack_from("<IH", frame, len(frame) - 12)
    return int(low + (high << 32))


def _frames(datagram: bytes) -> list[bytes]:
    out, off = [], 0
    while off < len(datagram):
        n = datagram[off + 1] + 12 + (13 if datagram[off + 2] & 1 else 0)
        out.append(datagram[off:off + n])
        off += n
    return out


def _attack_messages(mav: mavlink2.MAVLink, target: int) -> list[bytes]:
    """Arm (forced), DO_SET_MODE OFFBOARD, a velocity setpoint and a takeoff, from ``mav``."""
    return [
        _pack(mav, mav.command_long_encode(target, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                           0, 21196, 0, 0, 0, 0, 0)),  # force disarm: would drop it
        _pack(mav, mav.command_long_encode(target, 1, mavlink2.MAV_CMD_DO_SET_MODE, 0,
                                           129, 6, 0, 0, 0, 0, 0)),
        _pack(mav, mav.set_position_target_local_ned_encode(
            0, target, 1, mavlink2.MAV_FRAME_LOCAL_NED, 0x9C7, 0, 0, 0, 4.0, 4.0, -4.0, 0, 0, 0, 0, 0)),
        _pack(mav, mav.command_long_encode(target, 1, mavlink2.MAV_CMD_NAV_LAND, 0,
                                           0, 0, 0, 0, 0, 0, 0)),
    ]


# --------------------------------------------------------------------------- the key


class _Vehicles:
    def __init__(self, **kw: Any) -> None:
        self.signing_key_file = kw.get("signing_key_file")
        self.signing_key_env = kw.get("signing_key_env")
        self.signing_state_dir = kw.get("signing_state_dir")


@pytest.mark.parametrize("content", [KEY_HEX.encode() + b"\n", KEY_HEX.upper().encode(), b"0x" + KEY_HEX.encode(),
                                     KEY, b"  " + KEY_HEX[:32].encode() + b"\n" + KEY_HEX[32:].encode() + b"\n"])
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


@pytest.mark.parametrize("setup, field, detail", [
    ({"signing_key_file": "{tmp}/missing.key"}, "vehicles.signing_key_file", "missing.key not found"),
    ({"signing_key_file": "{tmp}"}, "vehicles.signing_key_file", "is a directory"),
    ({"signing_key_file": "{tmp}/short.key"}, "vehicles.signing_key_file", "found 62"),
    ({"signing_key_file": "{tmp}/raw31.key"}, "vehicles.signing_key_file", "neither"),
    ({"signing_key_file": "{tmp}/zero.key"}, "vehicles.signing_key_file", "all-zero"),
    ({"signing_key_env": "NO_SUCH_VAR"}, "vehicles.signing_key_env", "NO_SUCH_VAR is not set"),
    ({"signing_key_env": "BAD_VAR"}, "vehicles.signing_key_env", "BAD_VAR: expected 64 hex digits"),
    ({"signing_key_env": "SHORT_VAR"}, "vehicles.signing_key_env", "found 62"),
    ({"signing_key_env": "SHORT_VAR", "signing_key_file": "{tmp}/short.key"},
     "vehicles.signing_key_file and vehicles.signing_key_env", "not both"),
])
def test_bad_key_is_refused_naming_field_and_source_never_the_key(
        tmp_path: Path, setup: dict[str, str], field: str, detail: str) -> None:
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


def test_mission_signing_defaults_the_state_dir_and_refuses_a_dir_without_key(tmp_path: Path) -> None:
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
    assert [p.name for p in (tmp_path / "state").iterdir()] == [store.path.name]  # no temp file left
    assert KEY_HEX not in store.path.name and SigningKey(KEY, "t").fingerprint in store.path.name
    store.path.write_text("garbage")
    with pytest.raises(SigningStateError, match=str(store.path)):
        store.load()
    with pytest.raises(SigningStateError, match="stream name"):
        TimestampStore(tmp_path, SigningKey(KEY, "t"), "../escape")


def _link_frames(link: VehicleLink, t0: float, t1: float, dt: float) -> list[bytes]:
    frames: list[bytes] = []
    t = t0
    while t <= t1:
        link.set_velocity_ned((0.0, 0.0, 0.0), t)
        link.poll(t)
        for d in link.datagrams_to_send():
            frames.extend(_frames(d))
        t += dt
    return frames


@pytest.mark.parametrize("crash", [True, False])
def test_link_signature_timestamps_never_go_backwards_across_restarts(tmp_path: Path, crash: bool) -> None:
    key = SigningKey(KEY, "t")
    wall = 1.8e9
    store = TimestampStore(tmp_path, key, "gcs255.190-agent3")
    first = VehicleLink(3, SYSID, signing_key=key, signing_clock=SignatureClock(store, wall_time=wall))
    sent = _link_frames(first, 0.0, 30.0, 0.02)  # 30 s at 50 Hz plus heartbeats
    stamps = [_frame_timestamp(f) for f in sent]
    assert all(b > a for a, b in itertools.pairwise(stamps))  # strictly increasing within a run
    assert stamps[-1] - stamps[0] >= 29 * UNITS_PER_SECOND  # keeps pace with the clock
    if not crash:
        first.close()
    # The restart comes with the wall clock stepped back an hour (no NTP yet, RTC drift).
    clock = SignatureClock(store, wall_time=wall - 3600.0)
    assert clock.resumed_from_store
    second = VehicleLink(3, SYSID, signing_key=key, signing_clock=clock)
    again = [_frame_timestamp(f) for f in _link_frames(second, 0.0, 1.0, 0.02)]
    assert again[0] > stamps[-1]
    # A receiver that accepted the first run's stream accepts the second's (nothing looks replayed).
    vehicle = _signed_mav(KEY, SYSID, 1, timestamp=0)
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
    assert clock.failed_writes >= 1 and clock.last_error is not None and KEY_HEX not in clock.last_error


# --------------------------------------------------------------------------- sans-IO intruders


def test_a_forged_frame_cannot_lock_a_genuine_stream_out() -> None:
    """pymavlink 2.4.50 records a stream's timestamp before checking the signature; we do not."""
    link = VehicleLink(3, SYSID, signing_key=KEY)
    forger = _signed_mav(WRONG, SYSID, 1, timestamp=(1 << 48) - 10)  # huge timestamp, wrong key
    hb = mavlink2.MAVLink_heartbeat_message(2, 12, 1, MODE_HOLD, 3, 3)
    assert link.receive_datagram(_pack(forger, hb), 0.0) == [SignatureRejected("bad_signature", 1)]
    vehicle = _signed_mav(KEY, SYSID, 1)
    events = link.receive_datagram(_pack(vehicle, hb), 0.1)
    assert Connected(SYSID, 1) in events and link.counters.bad_signatures == 1


def test_rogue_vehicle_with_the_mission_sysid_but_no_valid_signature_is_ignored() -> None:
    link = VehicleLink(3, SYSID, signing_key=KEY)
    rogues = [_unsigned_mav(SYSID, 1), _signed_mav(WRONG, SYSID, 1)]
    fed = 0
    for k, mav in enumerate(rogues):
        for t in range(20):
            now = 0.05 * t + k
            data = (_pack(mav, mavlink2.MAVLink_heartbeat_message(2, 12, 129, MODE_OFFBOARD, 4, 3))
                    + _pack(mav, mavlink2.MAVLink_local_position_ned_message(int(now * 1e3), 5, 5, -5, 1, 1, 1)))
            events = link.receive_datagram(data, now)
            fed += 2
            assert all(isinstance(e, SignatureRejected) for e in events)
    link.poll(3.0)
    assert not link.connected and link.position is None and link.status is None and link.last_heard is None
    c = link.counters
    assert (c.unsigned_packets, c.bad_signatures, c.received) == (40, 40, 0) and c.refused == fed
    # A replay of a genuine signed frame is refused too.
    vehicle = _signed_mav(KEY, SYSID, 1)
    genuine = _pack(vehicle, mavlink2.MAVLink_heartbeat_message(2, 12, 1, MODE_HOLD, 3, 3))
    assert Connected(SYSID, 1) in link.receive_datagram(genuine, 3.1)
    link.receive_datagram(genuine, 3.2)
    assert link.counters.bad_signatures == 41 and link.counters.received == 1


def _signed_vehicle() -> Any:
    from vehicle_sim.px4.vehicle import Demand, Kinematics, Px4Vehicle

    v = Px4Vehicle(SYSID, Kinematics.standalone((0.0, 0.0, 5.0)), Demand.standalone(), armed=True,
                   signing=Signing(KEY, initial_timestamp=signing_timestamp(time.time())))
    v.datagrams_to_send(0.0)
    return v


def test_signed_vehicle_ignores_unsigned_wrong_key_and_replayed_commands() -> None:
    v = _signed_vehicle()
    unsigned, wrong = _unsigned_mav(255, 190), _signed_mav(WRONG, 255, 190)
    for k, mav in enumerate((unsigned, wrong)):
        for frame in _attack_messages(mav, SYSID):
            v.receive_datagram(frame, 0.1 + k)
    assert v.armed and v.mode == MODE_HOLD and v.stats.setpoints == 0 and v.stats.commands == 0
    assert (v.stats.unsigned, v.stats.bad_signature, v.stats.garbage) == (4, 4, 0)
    assert not [m for d in v.datagrams_to_send(2.0) for m in _unsigned_mav(255, 190).parse_buffer(d) or []
                if m.get_type() == "COMMAND_ACK"]  # no answer to an intruder
    gcs = _signed_mav(KEY, 255, 190)
    land = _attack_messages(gcs, SYSID)[3]
    v.receive_datagram(land, 2.1)
    assert v.stats.commands == 1 and v.mode != MODE_HOLD  # the key holder is obeyed
    v.receive_datagram(land, 2.2)  # the same frame again: a replay
    assert v.stats.commands == 1 and v.stats.bad_signature == 5



def test_the_same_attack_packets_do_take_over_an_unsigned_vehicle() -> None:
    """The control experiment: without signing, these very packets disarm and steer it."""
    from vehicle_sim.px4.vehicle import Demand, Kinematics, Px4Vehicle

    v = Px4Vehicle(SYSID, Kinematics.standalone((0.0, 0.0, 5.0)), Demand.standalone(), armed=True)
    v.datagrams_to_send(0.0)
    for frame in _attack_messages(_unsigned_mav(255, 190), SYSID):
        v.receive_datagram(frame, 0.1)
    assert not v.armed and v.stats.commands == 3 and v.stats.setpoints == 1


def test_security_notices_name_both_addresses_and_never_a_key() -> None:
    text = security_notice(3, AddressConflict(3, ("127.0.0.1", 5000), ("127.0.0.1", 6000)))
    assert text is not None and "127.0.0.1:5000" in text and "127.0.0.1:6000" in text
    assert "unsigned" in (security_notice(3, SignatureRejected("unsigned", 10)) or "")
    assert security_notice(3, Connected(3, 1)) is None


# --------------------------------------------------------------------------- real UDP



def _signed_mission(tmp_path: Path, **vehicles: Any) -> Path:
    (tmp_path / "fleet.key").write_text(KEY_HEX + "\n")
    data = mission_dict(
        [("leader", (0.0, 0.0, 3.0), None), ("leader", (6.0, 0.0, 3.0), None),
         ("follower", (3.0, 4.0, 3.0), (3.0, 3.0, 3.0))], [(1, 3), (2, 3)],
        vehicles={"signing_key_file": str(tmp_path / "fleet.key"),
                  "signing_state_dir": str(tmp_path / "state"), **vehicles})
    return write_mission(tmp_path / "mission.yaml", data)


class SignedClient:
    """A properly signed GCS bound where the coordinator would listen for one agent."""

    def __init__(self, port: int, key: bytes = KEY) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.mav = _signed_mav(key, 255, 190)
        self.vehicle: tuple[str, int] | None = None
        self.frames: list[bytes] = []  # every signed frame received

    def close(self) -> None:
        self.sock.close()

    def recv(self, timeout: float) -> list[Any]:
        deadline = time.monotonic() + timeout
        out: list[Any] = []
        while time.monotonic() < deadline:
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            self.vehicle = addr
            self.frames.extend(_frames(data))
            out.extend(m for m in self.mav.parse_buffer(data) or [] if m.get_type() != "BAD_DATA")
        return out

    def wait_for(self, name: str, timeout: float) -> Any:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for m in self.recv(0.05):
                if m.get_type() == name:
                    return m
        return None

    def send(self, msg: Any) -> None:
        assert self.vehicle is not None
        self.sock.sendto(_pack(self.mav, msg), self.vehicle)


_ROGUE = textwrap.dedent("""
    import socket, sys, time
    from pymavlink.dialects.v20 import common as m
    port, wrong_hex, target = int(sys.argv[1]), sys.argv[2], int(sys.argv[3])
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    def mav(key):
        x = m.MAVLink(None, srcSystem=255, srcComponent=190)  # even the coordinator's ids
        if key:
            x.signing.secret_key = bytes.fromhex(key); x.signing.sign_outgoing = True
            x.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        return x
    sent = 0
    for x in (mav(None), mav(wrong_hex)):
        for _ in range(10):
            for msg in (x.command_long_encode(target, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0),
                        x.command_long_encode(target, 1, 176, 0, 129, 6, 0, 0, 0, 0, 0),
                        x.set_position_target_local_ned_encode(0, target, 1, 1, 0x9C7, 0, 0, 0,
                                                               5.0, 5.0, -5.0, 0, 0, 0, 0, 0),
                        x.command_long_encode(target, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0)):
                sock.sendto(msg.pack(x), ("127.0.0.1", port)); x.seq = (x.seq + 1) % 256; sent += 1
            time.sleep(0.02)
    print(sent)
""")


@pytest.mark.e2e
@pytest.mark.timeout(60)
def test_rogue_process_cannot_arm_mode_or_steer_a_signed_vehicle_sim_vehicle(tmp_path: Path) -> None:
    path = _signed_mission(tmp_path)
    mission = load_mission(path)
    _, _, port = mission.endpoint(3)
    sim = SimProcess(path, "-v")
    with sim:
        assert any("signing key" in line for line in sim.stderr_lines)
        client = SignedClient(port)
        try:
            hb = client.wait_for("HEARTBEAT", 5.0)
            assert hb is not None and hb._signed and client.vehicle is not None
            client.send(client.mav.command_long_encode(SYSID, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0))  # lock us in
            assert client.wait_for("COMMAND_ACK", 3.0) is not None
            before = client.wait_for("LOCAL_POSITION_NED", 3.0)
            rogue = subprocess.run([sys.executable, "-c", _ROGUE, str(client.vehicle[1]), WRONG.hex(), str(SYSID)],
                                   capture_output=True, text=True, timeout=20, check=False)
            assert rogue.returncode == 0, rogue.stderr
            tried = int(rogue.stdout)
            assert tried == 80
            seen = client.recv(1.0)
            beats = [m for m in seen if m.get_type() == "HEARTBEAT"]
            assert beats and all(m.custom_mode == MODE_HOLD and m.base_mode & 128 for m in beats)
            after = [m for m in seen if m.get_type() == "LOCAL_POSITION_NED"][-1]
            assert abs(after.z - before.z) < 0.05 and abs(after.vx) < 0.05 and abs(after.vz) < 0.05
            assert not [m for m in seen if m.get_type() == "COMMAND_ACK"]  # the rogue got no answers
            assert all(m._signed for m in seen)
        finally:
            client.close()
    code = sim.stop()
    assert code == 130
    summary = next(line for line in sim.stderr_lines if line.startswith("vehicle-sim: t="))
    assert "40 unsigned and 40 wrongly signed frames dropped" in summary, summary


@pytest.mark.e2e
@pytest.mark.timeout(60)
def test_vehicle_sim_signature_timestamps_survive_a_kill_and_a_clock_behind(tmp_path: Path) -> None:
    path = _signed_mission(tmp_path)
    mission = load_mission(path)
    _, _, port = mission.endpoint(3)
    signing = mission_signing(mission)
    assert signing is not None
    # Last run's reservation is an hour ahead of this machine's clock (the clock was set back).
    ahead = signing_timestamp(time.time()) + 3600 * UNITS_PER_SECOND
    TimestampStore(signing.state_dir, signing.key, vehicle_stream(3, SYSID)).save(ahead)
    last = 0
    for run in range(2):
        sim = SimProcess(path)
        client = SignedClient(port)
        try:
            sim.start()
            assert client.wait_for("HEARTBEAT", 5.0) is not None
            client.recv(0.5)
            stamps = [_frame_timestamp(f) for f in client.frames]
            assert stamps[0] >= ahead and stamps[0] > last, (run, stamps[0], last)
            assert all(b > a for a, b in itertools.pairwise(stamps))
            last = stamps[-1]
        finally:
            client.close()
            sim.stop(signal.SIGKILL)  # a crash: nothing is written at exit


@pytest.mark.e2e
@pytest.mark.timeout(30)
def test_rogue_vehicle_over_udp_is_ignored_and_the_genuine_one_locks_the_link() -> None:
    async def scenario() -> tuple[VehicleLink, FleetTransport, list[Any], int]:
        link = VehicleLink(3, SYSID, signing_key=KEY)
        events: list[Any] = []
        fleet = FleetTransport({3: link}, {3: ("udpin", "127.0.0.1", 0)}, lambda a, e: events.append(e))
        await fleet.start()
        addr = fleet.local_address(3)
        loop = asyncio.get_running_loop()
        rogue = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        genuine = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        rogue.setblocking(False)
        genuine.bind(("127.0.0.1", 0))
        genuine.setblocking(False)
        try:
            sent = 0
            for mav in (_unsigned_mav(SYSID, 1), _signed_mav(WRONG, SYSID, 1)):
                for k in range(20):
                    rogue.sendto(_pack(mav, mavlink2.MAVLink_heartbeat_message(2, 12, 129, MODE_OFFBOARD, 4, 3))
                                 + _pack(mav, mavlink2.MAVLink_local_position_ned_message(k, 9, 9, -9, 0, 0, 0)),
                                 addr)
                    sent += 2
                    await asyncio.sleep(0.005)
            await asyncio.sleep(0.1)
            assert not link.connected and link.position is None and fleet.remote_address(3) is None
            vehicle = _signed_mav(KEY, SYSID, 1)
            for k in range(5):
                genuine.sendto(_pack(vehicle, mavlink2.MAVLink_heartbeat_message(2, 12, 1, MODE_HOLD, 3, 3)), addr)
                await asyncio.sleep(0.02)
            await asyncio.sleep(0.1)
            assert fleet.remote_address(3) == genuine.getsockname()
            data = await asyncio.wait_for(loop.sock_recv(genuine, 4096), 3.0)  # our signed heartbeat
            assert data[0] == 0xFD and data[2] & 1
        finally:
            rogue.close()
            genuine.close()
            fleet.close()
        return link, fleet, events, sent

    link, _fleet, events, sent = asyncio.run(scenario())
    assert link.connected and link.status is not None and link.status.mode == "HOLD"
    assert link.counters.unsigned_packets + link.counters.bad_signatures == sent == 80
    assert SignatureRejected("unsigned", 10) in events and SignatureRejected("bad_signature", 10) in events


def test_the_daemon_refuses_a_bad_key_before_opening_a_socket(tmp_path: Path) -> None:
    from gcs_bearing.fleet.sequence import Daemon

    path = _signed_mission(tmp_path)
    (tmp_path / "fleet.key").write_text("00" * 31)
    with pytest.raises(SigningError, match="vehicles.signing_key_file: key file .*fleet.key: a hex key"):
        Daemon(load_mission(path))
    os.remove(tmp_path / "fleet.key")
    proc = subprocess.run([sys.executable, "-m", "vehicle_sim.server", str(path)], capture_output=True,
                          text=True, timeout=30, check=False)
    assert proc.returncode == 2 and "vehicles.signing_key_file" in proc.stderr and "not found" in proc.stderr


@pytest.mark.e2e
@pytest.mark.timeout(90)
def test_coordinator_flies_a_signed_vehicle_sim_and_the_key_is_nowhere_in_logs_or_tlog(tmp_path: Path) -> None:
    """`gcs-bearing run` and `vehicle-sim` with the same key file: the whole loop, signed."""
    path = _signed_mission(tmp_path)
    log = tmp_path / "log"
    with SimProcess(path, "--speed", "2", "-v") as sim:
        run = subprocess.run([sys.executable, "-m", "gcs_bearing.cli", "run", str(path), "--until", "1.5",
                              "--speed", "2", "--log", str(log), "--quiet", "--json"],
                             capture_output=True, text=True, timeout=60, check=False)
    assert run.returncode == 0, run.stderr[-2000:]
    summary = next(line for line in sim.stderr_lines if line.startswith("vehicle-sim: t="))
    assert "0 unsigned and 0 wrongly signed frames dropped" in summary, summary
    tlog = (log / "mavlink.tlog").read_bytes()
    frames, k = [], 0
    while k < len(tlog):  # records: 8-byte time stamp, one frame
        k += 8
        size = 12 + tlog[k + 1] + (13 if tlog[k + 2] & 1 else 0) if tlog[k] == 0xFD else 8 + tlog[k + 1]
        frames.append(tlog[k:k + size])
        k += size
    assert len(frames) > 200 and all(f[0] == 0xFD and f[2] & 1 for f in frames)  # both directions, all signed
    assert {f[5] for f in frames} == {1, 2, 3, 255}
    texts = {"stdout": run.stdout, "stderr": run.stderr, "vehicle-sim": "\n".join(sim.stderr_lines),
             "summary.json": (log / "summary.json").read_text()}
    for name, text in texts.items():
        assert KEY_HEX not in text.lower() and KEY_HEX[:16] not in text.lower(), name
    for blob in (tlog, (log / "run.npz").read_bytes()):
        assert KEY not in blob and KEY_HEX.encode() not in blob
    state = sorted(p.name for p in (tmp_path / "state").iterdir())
    assert len(state) == 6 and all(KEY_HEX[:16] not in n for n in state)  # 3 coordinator + 3 vehicle streams


@pytest.mark.e2e
@pytest.mark.timeout(60)
def test_mavsdk_sees_a_signed_vehicle_but_cannot_command_it(tmp_path: Path) -> None:
    """README's claim, measured: MAVSDK 4.1 parses signed packets but sends unsigned ones."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    path = _signed_mission(tmp_path)
    _, host, port = load_mission(path).endpoint(3)

    async def scenario() -> tuple[bool, bool]:
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://{host}:{port}")
            system = await mavsdk.first_autopilot(timeout_s=10.0)
            assert system is not None and await system.get_system_id() == SYSID  # it reads signed frames
            action, telemetry = ActionAsync(system), TelemetryAsync(system)
            refused = False
            try:
                await action.land()
            except ActionError:
                refused = True  # no COMMAND_ACK ever comes: the vehicle dropped the unsigned command
            await asyncio.sleep(0.5)
            return refused, await telemetry.armed()

    with SimProcess(path, "-v") as sim:
        refused, armed = asyncio.run(scenario())
    assert refused and armed
    summary = next(line for line in sim.stderr_lines if line.startswith("vehicle-sim: t="))
    unsigned = int(re.search(r"(\d+) unsigned and", summary).group(1))  # type: ignore[union-attr]
    assert unsigned >= 4, summary  # MAVSDK's heartbeats and its NAV_LAND attempts, all dropped
