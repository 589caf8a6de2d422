"""vehicle-sim over real UDP with pymavlink and MAVProxy as clients, many vehicles, impairments."""

from __future__ import annotations

import contextlib
import itertools
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.mission import load_mission
from vehicle_sim.numbering import px4_ports
from vehicle_sim.px4 import MODE_HOLD, MODE_OFFBOARD, MODE_TAKEOFF
from vehicle_sim.px4.params import float_bits_to_int, int_to_float_bits
from vehicle_sim.testing import SimProcess, mission_dict, write_mission

pytestmark = pytest.mark.timeout(90)


def _three(tmp_path: Path, **extra: object) -> Path:
    data = mission_dict(
        [
            ("leader", (0.0, 0.0, 3.0), None),
            ("leader", (6.0, 0.0, 3.0), None),
            ("follower", (3.0, 4.0, 3.0), (3.0, 3.0, 3.0)),
        ],
        [(1, 3), (2, 3)],
        **extra,
    )
    return write_mission(tmp_path / "mission.yaml", data)


def _ten(tmp_path: Path) -> Path:
    followers = [
        (
            "follower",
            (1.0 + k, 4.0 + (k % 3), 3.0 + 0.5 * k),
            (1.0 + k, 3.5 + (k % 3), 3.0 + 0.5 * k),
        )
        for k in range(8)
    ]
    data = mission_dict(
        [("leader", (0.0, 0.0, 3.0), None), ("leader", (10.0, 0.0, 3.0), None), *followers],
        [(1, j) for j in range(3, 11)] + [(2, j) for j in range(3, 11)],
    )
    return write_mission(tmp_path / "ten.yaml", data)


class Client:
    """A raw UDP client bound where the mission says the coordinator listens for one agent."""

    def __init__(self, port: int, sysid: int = 246) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=190)
        self.mav.robust_parsing = True
        self.vehicle: tuple[str, int] | None = None

    def close(self) -> None:
        self.sock.close()

    def recv(self, timeout: float) -> list[mavlink2.MAVLink_message]:
        deadline = time.monotonic() + timeout
        out: list[mavlink2.MAVLink_message] = []
        while time.monotonic() < deadline:
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            self.vehicle = addr
            out.extend(m for m in (self.mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA")
        return out

    def wait_for(
        self, name: str, timeout: float, pred=lambda m: True
    ) -> mavlink2.MAVLink_message | None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for m in self.recv(0.05):
                if m.get_type() == name and pred(m):
                    return m
        return None

    def send(self, msg: mavlink2.MAVLink_message) -> None:
        assert self.vehicle is not None
        data = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sock.sendto(data, self.vehicle)


def test_pymavlink_gcs_arms_streams_enters_offboard_loses_it_and_lands(tmp_path: Path) -> None:
    from pymavlink import mavutil

    path = _three(tmp_path)
    mission = load_mission(path)
    _, host, port, _ = mission.endpoint(3)
    speed = 2.0
    # pymavlink's mavutil parses one message per call in pure Python: with PX4's whole
    # onboard set at twice real time, a busy machine leaves it seconds behind its socket
    # and the ACKs it waits for; the minimal set keeps it current.
    with SimProcess(path, "--speed", str(speed), "--spawn", "ground", "--streams", "minimal"):
        conn = mavutil.mavlink_connection(
            f"udpin:{host}:{port}", source_system=245, source_component=190
        )
        try:
            hb = conn.wait_heartbeat(timeout=5)
            assert hb is not None and conn.target_system == 3
            assert not hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED

            def command(cmd: int, *params: float) -> int:
                """The command's result: for DO_SET_MODE, the commander's (second) ACK after
                the MAVLink module's ACCEPTED, as PX4 answers it."""
                p = list(params) + [0.0] * (7 - len(params))
                conn.mav.command_long_send(3, 1, cmd, 0, *p)
                results = []
                for _ in range(2 if cmd == mavlink2.MAV_CMD_DO_SET_MODE else 1):
                    ack = conn.recv_match(
                        type="COMMAND_ACK",
                        blocking=True,
                        timeout=3,
                        condition=f"COMMAND_ACK.command=={cmd}",
                    )
                    assert ack is not None, (cmd, results)
                    results.append(int(ack.result))
                assert results[0] == mavlink2.MAV_RESULT_ACCEPTED or len(results) == 1, results
                return results[-1]

            def latest(name: str) -> mavlink2.MAVLink_message:
                last = None
                for _ in range(100_000):  # drain what is queued, keep the newest
                    msg = conn.recv_match(type=name, blocking=False)
                    if msg is None:
                        break
                    last = msg
                last = last or conn.recv_match(type=name, blocking=True, timeout=3)
                assert last is not None
                return last

            def heartbeat() -> mavlink2.MAVLink_message:
                msg = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=3)
                assert msg is not None
                return msg

            # As a PX4 user does: offboard loss ends in Hold (PX4's default is Return), set
            # before anything moves and read back.
            conn.mav.param_set_send(
                3, 1, b"COM_OBL_RC_ACT", int_to_float_bits(5), mavlink2.MAV_PARAM_TYPE_INT32
            )
            value = conn.recv_match(
                type="PARAM_VALUE",
                blocking=True,
                timeout=3,
                condition='PARAM_VALUE.param_id=="COM_OBL_RC_ACT"',
            )
            assert value is not None and float_bits_to_int(value.param_value) == 5
            # Arming is denied until the estimator has its origin (the warm-up after boot).
            deadline = time.monotonic() + 15
            result = command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            while result == mavlink2.MAV_RESULT_DENIED and time.monotonic() < deadline:
                time.sleep(0.2)
                result = command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            assert result == mavlink2.MAV_RESULT_ACCEPTED
            assert (
                command(mavlink2.MAV_CMD_DO_SET_MODE, 1, 6, 0)
                == mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
            )
            stop = threading.Event()

            def stream() -> None:  # climb at 1 m/s, 10 Hz real
                while not stop.is_set():
                    conn.mav.set_position_target_local_ned_send(
                        0,
                        3,
                        1,
                        mavlink2.MAV_FRAME_LOCAL_NED,
                        0x9C7,
                        0,
                        0,
                        0,
                        0.0,
                        0.0,
                        -1.0,
                        0,
                        0,
                        0,
                        0,
                        0,
                    )
                    stop.wait(0.1)

            streamer = threading.Thread(target=stream, daemon=True)
            streamer.start()
            try:
                time.sleep(1.0 / speed + 0.3)
                assert (
                    command(mavlink2.MAV_CMD_DO_SET_MODE, 1, 6, 0) == mavlink2.MAV_RESULT_ACCEPTED
                )
                deadline = time.monotonic() + 3
                while heartbeat().custom_mode != MODE_OFFBOARD and time.monotonic() < deadline:
                    pass
                time.sleep(2.0 / speed)
                lpn = latest("LOCAL_POSITION_NED")
                assert lpn.z < -1.0 and abs(lpn.vz + 1.0) < 0.1, (lpn.z, lpn.vz)  # climbing, NED
            finally:
                stop.set()
                streamer.join(2)
            # Stream stopped: offboard loss after COM_OF_LOSS_T -> Hold (COM_OBL_RC_ACT 5).
            deadline = time.monotonic() + 4
            mode = MODE_OFFBOARD
            while mode == MODE_OFFBOARD and time.monotonic() < deadline:
                mode = heartbeat().custom_mode
            assert mode == MODE_HOLD
            texts: list[str] = []
            assert command(mavlink2.MAV_CMD_NAV_LAND) == mavlink2.MAV_RESULT_ACCEPTED
            deadline = time.monotonic() + 15
            armed = True
            while armed and time.monotonic() < deadline:
                msg = conn.recv_match(type=["HEARTBEAT", "STATUSTEXT"], blocking=True, timeout=3)
                if msg is not None and msg.get_type() == "STATUSTEXT":
                    texts.append(msg.text)
                elif msg is not None:
                    armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
            assert not armed
            assert latest("EXTENDED_SYS_STATE").landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND
        finally:
            conn.close()


def test_mavproxy_arms_and_switches_mode(tmp_path: Path) -> None:
    path = _three(tmp_path)
    mission = load_mission(path)
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", 0))
    listener.settimeout(0.1)
    out_port = listener.getsockname()[1]
    mavproxy = Path(sys.executable).with_name("mavproxy.py")
    # MAVProxy runs its --cmd once at start, before PX4's estimator would let it arm: no
    # warm-up, as for a vehicle whose estimator is ready when the client connects.
    with SimProcess(path, "--spawn", "ground", "--warmup", "0", "--speed", "2"):
        proxy = subprocess.Popen(
            [
                sys.executable,
                str(mavproxy),
                f"--master=udpout:127.0.0.1:{px4_ports(mission, 3).bind}",
                f"--out=udpout:127.0.0.1:{out_port}",
                "--daemon",
                "--nowait",
                "--source-system=230",
                "--cmd=arm throttle; long DO_SET_MODE 1 4 2",
            ],
            cwd=tmp_path,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            mav = mavlink2.MAVLink(None)
            mav.robust_parsing = True
            seen: set[tuple[bool, int]] = set()
            deadline = time.monotonic() + 25
            while (
                time.monotonic() < deadline
                and not {(True, MODE_TAKEOFF), (True, MODE_HOLD)} <= seen
            ):
                try:
                    data, _ = listener.recvfrom(65536)
                except TimeoutError:
                    continue
                for m in mav.parse_buffer(data) or []:
                    if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 3:
                        seen.add(
                            (bool(m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED), m.custom_mode)
                        )
            # Disarmed on the ground first; MAVProxy armed it and switched it to Takeoff,
            # which climbs to MIS_TAKEOFF_ALT and then holds.
            assert (True, MODE_TAKEOFF) in seen and (True, MODE_HOLD) in seen, seen
        finally:
            if proxy.poll() is None:
                os.kill(proxy.pid, signal.SIGTERM)
                try:
                    proxy.wait(5)
                except subprocess.TimeoutExpired:
                    os.kill(proxy.pid, signal.SIGKILL)
                    proxy.wait(5)
            listener.close()


def test_ten_vehicles_each_answer_only_for_their_own_sysid(tmp_path: Path) -> None:
    path = _ten(tmp_path)
    mission = load_mission(path)
    ids = [a.id for a in mission.agents]
    clients = {i: Client(mission.endpoint(i)[2]) for i in ids}
    try:
        # Spawned in the air, armed: a disarm another vehicle obeyed would show.
        with SimProcess(path, "--speed", "2", "--spawn", "air"):
            for i, c in clients.items():
                hb = c.wait_for("HEARTBEAT", 5.0)
                assert hb is not None and hb.get_srcSystem() == i and c.vehicle is not None
                assert c.vehicle[1] == px4_ports(mission, i).bind
            for i, c in clients.items():
                other = ids[(ids.index(i) + 1) % len(ids)]
                c.send(
                    c.mav.command_long_encode(
                        other, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0
                    )
                )
                c.send(c.mav.command_long_encode(i, 1, 31000, 0, 0, 0, 0, 0, 0, 0, 0))
            for i, c in clients.items():
                got: list[mavlink2.MAVLink_message] = []
                deadline = time.monotonic() + 5.0
                while time.monotonic() < deadline and not (
                    any(m.get_type() == "COMMAND_ACK" for m in got)
                    and sum(m.get_type() == "HEARTBEAT" for m in got) >= 2
                ):
                    got.extend(c.recv(0.05))
                acks = [m for m in got if m.get_type() == "COMMAND_ACK"]
                assert [(a.command, a.get_srcSystem()) for a in acks] == [(31000, i)], (i, acks)
                beats = [m for m in got if m.get_type() == "HEARTBEAT"]
                assert (
                    beats and beats[-1].base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
                )  # not disarmed
                assert all(m.get_srcSystem() == i for m in got)
    finally:
        for c in clients.values():
            c.close()


def test_replies_stay_locked_on_the_first_client(tmp_path: Path) -> None:
    path = _three(tmp_path)
    mission = load_mission(path)
    first = Client(mission.endpoint(3)[2])
    intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    intruder.bind(("127.0.0.1", 0))
    intruder.settimeout(0.1)
    try:
        with SimProcess(path):
            assert first.wait_for("HEARTBEAT", 5.0) is not None
            first.send(first.mav.ping_encode(1, 1, 0, 0))
            assert first.wait_for("PING", 2.0) is not None
            intruder_mav = mavlink2.MAVLink(None, srcSystem=99, srcComponent=1)
            vehicle = ("127.0.0.1", px4_ports(mission, 3).bind)
            intruder.sendto(b"\x00garbage\xfd\xfd", vehicle)
            intruder.sendto(
                intruder_mav.command_long_encode(3, 1, 31000, 0, 0, 0, 0, 0, 0, 0, 0).pack(
                    intruder_mav
                ),
                vehicle,
            )
            # The intruder's command is parsed (its ACK goes to the first client); nothing goes
            # to the intruder.
            ack = first.wait_for("COMMAND_ACK", 2.0, lambda m: m.command == 31000)
            assert ack is not None and ack.target_system == 99
            # The intruder's ephemeral port may be another running sim's unbound GCS port (tests
            # run in parallel), so what counts is that nothing comes from this vehicle.
            senders = set()
            deadline = time.monotonic() + 0.3
            while time.monotonic() < deadline:
                with contextlib.suppress(TimeoutError):
                    senders.add(intruder.recvfrom(65536)[1])
            assert vehicle not in senders, senders
            assert first.wait_for("LOCAL_POSITION_NED", 1.0) is not None
    finally:
        first.close()
        intruder.close()


def test_no_other_socket_can_bind_a_running_vehicles_port(tmp_path: Path) -> None:
    path = _three(tmp_path)
    mission = load_mission(path)
    c = Client(mission.endpoint(3)[2])
    try:
        with SimProcess(path):
            assert c.wait_for("HEARTBEAT", 5.0) is not None  # up, on uvloop
            for agent in (1, 2, 3):
                for reuse in (0, 1):  # a second vehicle-sim, a GCS binding with SO_REUSEADDR
                    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
                        other.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, reuse)
                        with pytest.raises(OSError, match="in use"):
                            other.bind(("127.0.0.1", px4_ports(mission, agent).bind))
    finally:
        c.close()


def test_twenty_percent_loss_loses_twenty_percent_of_a_counted_stream(tmp_path: Path) -> None:
    path = _three(tmp_path)
    mission = load_mission(path)
    c = Client(mission.endpoint(3)[2])
    try:
        with SimProcess(path, "--loss", "0.2", "--seed", "7"):
            assert c.wait_for("HEARTBEAT", 5.0) is not None
            ack = None
            for _ in range(20):  # the request and its ACK cross the lossy link: retry, like MAVSDK
                c.send(
                    c.mav.command_long_encode(
                        3,
                        1,
                        mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                        0,
                        mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                        2000,
                        0,
                        0,
                        0,
                        0,
                        0,
                    )
                )
                ack = c.wait_for("COMMAND_ACK", 0.25)
                if ack is not None:
                    break
            assert ack is not None and ack.result == mavlink2.MAV_RESULT_ACCEPTED
            # The counted stream: the vehicle's MAVLink sequence numbers (one per frame sent).
            seqs: list[int] = []
            deadline = time.monotonic() + 15.0
            while time.monotonic() < deadline and len(seqs) < 1200:
                seqs.extend(m.get_seq() for m in c.recv(0.05) if m.get_srcSystem() == 3)
            sent = 1 + sum((b - a) % 256 for a, b in itertools.pairwise(seqs))
            lost = 1.0 - len(seqs) / sent
            assert sent >= 1000
            assert 0.15 <= lost <= 0.25, (lost, sent)
    finally:
        c.close()


def _ping_rtt(c: Client, count: int) -> list[float]:
    rtts = []
    for k in range(count):
        t0 = time.monotonic()
        c.send(c.mav.ping_encode(int(t0 * 1e6), k, 0, 0))
        while time.monotonic() < t0 + 2.0:  # stamp the reply as soon as it arrives
            try:
                data, _ = c.sock.recvfrom(65536)
            except TimeoutError:
                continue
            if any(m.get_type() == "PING" and m.seq == k for m in c.mav.parse_buffer(data) or []):
                rtts.append(time.monotonic() - t0)
                break
    return rtts


def test_latency_shows_in_ping_round_trips(tmp_path: Path) -> None:
    path = _three(tmp_path)
    mission = load_mission(path)
    c = Client(mission.endpoint(3)[2])
    try:
        with SimProcess(path):
            assert c.wait_for("HEARTBEAT", 5.0) is not None
            fast = _ping_rtt(c, 5)
        c.close()
        c = Client(mission.endpoint(3)[2])
        with SimProcess(path, "--latency", "0.1"):
            assert c.wait_for("HEARTBEAT", 5.0) is not None
            slow = _ping_rtt(c, 5)
        assert len(fast) == 5 and len(slow) == 5
        assert sorted(fast)[2] < 0.05  # the median, without impairment
        # 0.1 s each way (the upper bound leaves room for a busy machine).
        assert all(0.19 <= r <= 0.6 for r in slow), slow
    finally:
        c.close()


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 0)])
def test_stops_cleanly_on_signals(tmp_path: Path, sig: int, code: int) -> None:
    path = _three(tmp_path)
    sim = SimProcess(path)
    sim.start()
    time.sleep(0.3)
    assert sim.stop(sig) == code
    assert not any("Traceback" in line for line in sim.stderr_lines), sim.stderr_lines


def test_bad_mission_is_refused_with_exit_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\ndimension: 4\n")
    proc = subprocess.run(
        [sys.executable, "-m", "vehicle_sim.server", str(bad)],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert proc.returncode == 2
    assert "bad.yaml" in proc.stderr and "Traceback" not in proc.stderr
