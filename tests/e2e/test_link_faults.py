"""Link faults end to end: `gcs-bearing run` against `vehicle-sim` children over real UDP.

Impaired links (vehicle-sim's --loss/--latency/--jitter, both directions), a vehicle
rebooting mid-run (its vehicle-sim process restarted), a coordinator SIGKILLed mid-run
and taken over by a second one, and a separation breach. Every wait is bounded; every
child is killed by pid (the `children` fixture of tests/e2e/conftest.py). The policy these
check is in docs/operations.md, Failsafes.
"""

from __future__ import annotations

import json
import signal
import socket
import time

import numpy as np
import yaml
from pymavlink.dialects.v20 import common as mavlink2
from support.processes import (
    finish,
    mission_copy,
    record,
    tlog_messages,
    two_sims_missions,
    wait_for,
)

from gcs_bearing.mavlink.setpoints import TYPE_MASK_POSITION, TYPE_MASK_VELOCITY

SPEED = 2.0  # both clocks: every rate, timeout and impairment is in simulated seconds
#: Impaired links run at real time: on a loaded 2-core machine a process stalled for half a
#: wall second at speed 2 is a 1 s link timeout, which is not what these tests are about.
IMPAIRED_SPEED = 1.0
HOLD = 50593792  # PX4 custom_mode AUTO.LOITER
OFFBOARD = 6 << 16
#: What a fleet re-formed after a reboot holds, m (the run ends once it held it for 10 s).
REFORMED = 0.4


def test_case3_over_20pc_loss_50ms_latency_20ms_jitter_reaches_the_tolerance(tmp_path, children):
    """configs/case3-lossy-link.yaml: case 3 with the latency predictor (latency: auto, from
    TIMESYNC), a wider layer and the integral term. 20 % loss leaves ~80 % of the stream:
    not stale, so the fleet never holds; it reaches control.tolerance (0.15 m) and stays."""
    mission, data = mission_copy(
        tmp_path, "case3-lossy-link.yaml", control={"min_link_quality": 0.5}
    )
    assert data["control"]["latency"] == "auto"
    logdir = tmp_path / "log"
    children.sim(
        mission,
        IMPAIRED_SPEED,
        "--loss",
        "0.2",
        "--latency",
        "0.05",
        "--jitter",
        "0.02",
        log=tmp_path / "sim.err",
    )
    run = children.run(
        mission,
        IMPAIRED_SPEED,
        "--until",
        "20",
        "--json",
        "--log",
        logdir,
        log=tmp_path / "run.err",
    )
    code, out = finish(run, 90)
    err = (tmp_path / "run.err").read_text()
    assert code == 0, err[-3000:]
    s = json.loads(out)
    rec = record(logdir)
    tol = data["control"]["tolerance"]
    reached = rec["t"][rec["xi_norm"] < tol]
    late = rec["xi_norm"][rec["t"] > 10.0]
    first = "never" if reached.size == 0 else f"t = {reached[0]:.2f} s"
    print(
        f"\n20% loss, 50 ms latency, 20 ms jitter: first below {tol} m at {first}, "
        f"converged_at = {s['converged_at']}, ||xi|| over the last 10 s mean {late.mean():.3f} "
        f"median {np.median(late):.3f} max {late.max():.3f}, "
        f"min distance {s['min_distance']:.2f} m"
    )
    # 80 % of the frames arriving is not stale: the link-quality rule never fires. (A hold
    # for another reason is a real failsafe: on a loaded machine a stalled process can miss
    # COM_OF_LOSS_T, and then the fleet rightly holds.)
    assert "telemetry degraded" not in err and "telemetry stale" not in err
    assert rec["paused"].mean() < 0.5
    assert rec["xi_norm"][0] > 2.0 and reached.size > 0 and reached[0] < 10.0
    # In memory: mean 0.078, max 0.10 over the last 5 s. Judged by the median (a loaded
    # machine's stall shows up as a spike, not as a different steady state).
    assert np.median(late) < tol, np.median(late)
    assert s["min_distance"] > data["protocol"]["c"]


def test_at_60pc_loss_the_fleet_holds_on_degraded_telemetry_and_ends_with_exit_3(
    tmp_path, children
):
    # What is tested starts once the fleet forms. Getting there means every vehicle's
    # OFFBOARD request acknowledged through 60 % loss each way (0.16 per try), which fails
    # now and then; such a start (refused, named, exit 3 before any velocity) is flown again
    # on fresh ports (up to twice: two lost starts in a row do happen), and the assertions
    # below apply to the attempt that formed.
    for attempt in range(3):
        work = tmp_path / f"attempt{attempt}"
        work.mkdir()
        # The default control.min_link_quality (mission_copy relaxes it for sped-up runs).
        mission, _ = mission_copy(work, "case3-mavlink.yaml", control={"min_link_quality": 0.5})
        logdir = work / "log"
        sim = children.sim(mission, IMPAIRED_SPEED, "--loss", "0.6", log=work / "sim.err")
        run = children.run(
            mission,
            IMPAIRED_SPEED,
            "--until",
            "40",
            "--json",
            "--log",
            logdir,
            log=work / "run.err",
        )
        code, out = finish(run, 90)
        err = (work / "run.err").read_text()
        formed = "forming" in err
        sim.terminate()
        sim.wait(10)
        if formed:
            break
    assert code == 3, err[-3000:]
    assert "fleet holds" in err and "telemetry degraded" in err
    s = json.loads(out)
    assert "telemetry degraded" in s["reason"] and "grace" in s["reason"]
    rec = record(logdir)
    assert rec["paused"].any()
    # On the wire: after its last velocity setpoint each follower got hold (position)
    # setpoints for at least the 5 s grace period (50 Hz, most of them sent into the loss).
    per: dict[int, list[int]] = {}
    for m in tlog_messages(logdir / "mavlink.tlog"):
        if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            per.setdefault(m.target_system, []).append(m.type_mask)
    for follower in (3, 4, 5, 6):
        masks = per[follower]
        last_velocity = max(
            (k for k, mask in enumerate(masks) if mask == TYPE_MASK_VELOCITY), default=-1
        )
        holds = masks[last_velocity + 1 :]
        assert len(holds) >= 5 * 50 * 0.9 and set(holds) == {TYPE_MASK_POSITION}, (
            follower,
            len(holds),
        )


def _listen(ports: list[int]) -> list[socket.socket]:
    out = []
    for port in ports:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", port))
        s.setblocking(False)
        out.append(s)
    return out


def test_a_killed_coordinator_leaves_every_vehicle_in_hold_and_a_new_one_takes_the_fleet_over(
    tmp_path, children
):
    mission, data = mission_copy(tmp_path, "case3-mavlink.yaml")
    ids = [a["id"] for a in data["agents"]]
    children.sim(mission, SPEED, log=tmp_path / "sim.err")
    err = tmp_path / "run.err"
    run = children.run(mission, SPEED, "--until", "60", log=err)
    wait_for(err, "forming", 60)
    time.sleep(1.0)
    run.send_signal(signal.SIGKILL)
    run.wait(5)
    killed = time.monotonic()
    # vehicle-sim keeps answering the address it locked onto (the coordinator's udpin port):
    # an independent listener on those ports sees every vehicle's own HEARTBEAT and STATUSTEXT.
    socks = _listen([data["vehicles"]["base_port"] + i - 1 for i in ids])
    mav = mavlink2.MAVLink(None, 255, 190)
    mav.robust_parsing = True
    hold_at: dict[int, float] = {}
    failsafe_at: dict[int, float] = {}
    try:
        deadline = killed + 6.0
        while time.monotonic() < deadline and len(hold_at) < len(ids):
            for s in socks:
                while True:
                    try:
                        pkt = s.recv(65536)
                    except BlockingIOError:
                        break
                    for m in mav.parse_buffer(pkt) or []:
                        src = m.get_srcSystem()
                        if m.get_type() == "HEARTBEAT" and m.custom_mode == HOLD:
                            hold_at.setdefault(src, time.monotonic() - killed)
                        elif m.get_type() == "STATUSTEXT" and "offboard control lost" in m.text:
                            failsafe_at.setdefault(src, time.monotonic() - killed)
            time.sleep(0.01)
    finally:
        for s in socks:
            s.close()
    assert set(hold_at) == set(ids), hold_at
    assert set(failsafe_at) == set(ids)
    # The failsafe STATUSTEXT goes out when the vehicle switches: COM_OF_LOSS_T = 1 s of
    # simulated time after its last setpoint (sent < one tick before the kill), plus
    # scheduling slack; the 1 Hz HEARTBEAT shows Hold up to one period later.
    switched = max(failsafe_at.values()) * SPEED
    reported = max(hold_at.values()) * SPEED
    print(
        f"\ncoordinator SIGKILL: every vehicle switched to Hold within {switched:.2f} s (sim; "
        f"STATUSTEXT) and reported it in its HEARTBEAT within {reported:.2f} s (sim)"
    )
    assert switched <= 1.0 + 0.3 * SPEED
    assert reported <= switched + 1.0 + 0.2 * SPEED

    # A second coordinator on the same mission binds the same udpin ports (same host:port,
    # the address the vehicles locked onto) and forms the fleet again.
    err2 = tmp_path / "run2.err"
    run2 = children.run(mission, SPEED, "--until", "5", "--json", log=err2)
    code, out = finish(run2, 60)
    assert code == 0, err2.read_text()[-3000:]
    assert "forming" in err2.read_text() and json.loads(out)["t_end"] >= 5.0 - 0.05


def test_a_vehicle_rebooting_mid_run_is_detected_re_handshaken_and_the_fleet_resumes(
    tmp_path, children
):
    # Real time: at speed 2 a busy host's stalls are link losses and spikes of the error
    # every few seconds (median 0.4-0.9 m with two busy loops beside it), which is not what
    # this test is about.
    speed = IMPAIRED_SPEED
    mission, sim_a, sim_b = two_sims_missions(tmp_path, lone=6)
    for path in (mission, sim_a, sim_b):
        d = yaml.safe_load(path.read_text())
        d["control"]["grace"] = 20.0  # a restart takes a couple of wall seconds: room for it
        # The run ends once the fleet has formed again and held it, not at a fixed time that
        # a slow host's re-forming can outlast. Held for longer than the reboot comes after
        # forming (ground spawn: forming starts some 10 s in, the kill 1-2 s later), so the
        # first formation cannot end the run.
        d["control"]["settle_time"] = 10.0
        # Formed again is held within 0.4 m: beside busy processes the two simulators run
        # slower than real time and this hand-tuned loop then holds 0.2-0.4 m, not 0.04 m;
        # what it holds is the flights' and benchmarks' to check, the reboot is this test's.
        tolerance = d["control"]["tolerance"]
        d["control"]["tolerance"] = REFORMED
        path.write_text(yaml.safe_dump(d, sort_keys=False))
    children.sim(sim_a, speed, log=tmp_path / "sima.err")
    lone = children.sim(sim_b, speed, log=tmp_path / "simb.err")
    started = time.monotonic()
    err = tmp_path / "run.err"
    logdir = tmp_path / "log"
    run = children.run(mission, speed, "--until", "90", "--json", "--log", logdir, log=err)
    wait_for(err, "forming", 60)
    # The vehicle's clock must be past 10 s for the reboot to be told from reordering.
    time.sleep(max(1.0, 12.0 / speed - (time.monotonic() - started)))
    lone.send_signal(signal.SIGKILL)
    lone.wait(5)
    # The same ports: a rebooted vehicle, back armed in the air (the autopilot restarted, the
    # vehicle still flying), which the coordinator hands hold setpoints and OFFBOARD again. One
    # back disarmed on the ground, as PX4 boots, is never re-armed mid-mission (the test
    # below).
    children.sim(sim_b, speed, "--spawn", "air", log=tmp_path / "simb2.err")
    code, out = finish(run, 150)
    text = err.read_text()
    assert code == 0, text[-3000:]
    # Whether the link is first lost depends on how fast the new process comes up (under
    # control.link_timeout it is not); the reboot itself is told by time_boot_ms going back.
    assert "fleet holds: agent 6" in text
    assert "agent 6: vehicle rebooted (time_boot_ms" in text
    assert "resumed after" in text
    s = json.loads(out)
    assert "formation held below" in s["reason"], (s["reason"], text[-3000:])
    # Back at its start point, the rebooted follower put the formation error up again; once
    # the fleet resumed, it came back down below the tolerance and stayed there.
    rec = record(logdir)
    t, xi = rec["t"], rec["xi_norm"]
    held, resumed = t[rec["paused"]].min(), t[rec["paused"]].max()
    assert xi[t >= held].max() > 2.0 * tolerance, xi[t >= held].max()
    assert xi[t > resumed].min() < REFORMED and s["formation_error"] < REFORMED, s


def test_a_vehicle_rebooting_mid_run_back_on_the_ground_is_never_re_armed_and_the_run_ends_3(
    tmp_path, children
):
    mission, sim_a, sim_b = two_sims_missions(tmp_path, lone=6)
    for path in (mission, sim_a, sim_b):
        d = yaml.safe_load(path.read_text())
        d["control"]["grace"] = 10.0
        path.write_text(yaml.safe_dump(d, sort_keys=False))
    children.sim(sim_a, SPEED, log=tmp_path / "sima.err")
    lone = children.sim(sim_b, SPEED, log=tmp_path / "simb.err")
    started = time.monotonic()
    err = tmp_path / "run.err"
    run = children.run(mission, SPEED, "--until", "60", "--json", log=err)
    wait_for(err, "forming", 60)
    time.sleep(max(1.0, 6.0 - (time.monotonic() - started)))  # past 10 s of vehicle clock
    lone.send_signal(signal.SIGKILL)
    lone.wait(5)
    children.sim(sim_b, SPEED, log=tmp_path / "simb2.err")  # PX4's boot: disarmed, on the ground
    code, out = finish(run, 90)
    text = err.read_text()
    assert code == 3, text[-3000:]
    assert "agent 6: vehicle rebooted (time_boot_ms" in text and "fleet holds: agent 6" in text
    s = json.loads(out)
    assert "agent 6: disarmed" in s["reason"], s["reason"]
    assert "agent 6: arming" not in text.split("vehicle rebooted", 1)[1]


def test_a_pair_closer_than_min_separation_over_udp_holds_the_fleet_naming_the_pair(
    tmp_path, children
):
    def safety(d):
        d["safety"] = {"min_separation": 5.0}  # agents 5 and 6 start 4.12 m apart

    mission, _ = mission_copy(tmp_path, "case3-mavlink.yaml", mutate=safety)
    children.sim(mission, SPEED, log=tmp_path / "sim.err")
    err = tmp_path / "run.err"
    run = children.run(mission, SPEED, "--until", "30", "--json", log=err)
    code, out = finish(run, 60)
    text = err.read_text()
    assert code == 3, text[-3000:]
    s = json.loads(out)
    assert (
        "agent 5" in s["reason"] and "agent 6" in s["reason"] and "min_separation 5" in s["reason"]
    )
    assert "fleet holds" in text
    assert s["t_end"] < 10.0  # held from the first forming tick, ended after the 5 s grace
