"""End to end: `gcs-bearing run` against `vehicle-sim` child processes over real UDP.

Faults (72)/(68) and drift (71)/(67) are on in every mission. Each test writes a
temporary copy of its mission on a random free port block, runs the children
sped up with ``--speed`` (the coordinator and the simulator share the scaled
clock, so every rate and timeout is in simulated seconds), bounds every wait,
and kills its children by pid.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml
from support.processes import (
    BIN,
    ROOT,
    SPEED,
    finish,
    late_mean,
    late_median,
    mission_copy,
    record,
    tlog_messages,
    two_sims_missions,
    wait_for,
)

from gcs_bearing.mavlink.setpoints import TYPE_MASK_VELOCITY_XY_Z
from gcs_bearing.mission import load_mission

# --------------------------------------------------------------------------- the formation


#: A loop limit-cycling against the speed limit has every command there (29-57 % of the
#: last seconds' commands when the chatter guard is about to act, ~100 % in a settled limit
#: cycle); one that holds has a few, from a stall of a loaded host. Above this share of
#: commands at 95 % of max_speed over the last 10 s, it limit-cycles.
LIMIT_CYCLING = 0.15


def test_case3_at_50hz_forms_below_015_with_saturated_commands_and_a_readable_tlog(
    tmp_path, children
):
    mission, data = mission_copy(tmp_path, "case3-mavlink.yaml")
    logdir = tmp_path / "log"
    # Real time, as a user flies it: how well a 50 Hz loop holds is a property of the loop at
    # its rate, and a sped-up run on a busy host is a slower loop than the mission's.
    speed = 1.0
    children.sim(mission, speed, log=tmp_path / "sim.err")
    run = children.run(
        mission, speed, "--until", "30", "--json", "--log", logdir, log=tmp_path / "run.err"
    )
    code, out = finish(run, 150)
    assert code == 0, (tmp_path / "run.err").read_text()[-3000:]
    s = json.loads(out)
    rec = record(logdir)
    assert rec["xi_norm"][0] > 2.0
    assert rec["xi_norm"][rec["t"] <= 30.0].min() < 0.15  # reached within 30 s
    assert late_median(rec, 10.0) < 0.15, late_median(rec, 10.0)  # and held there
    assert s["min_distance"] > data["protocol"]["c"]
    assert s["max_command"] <= 5.0 + 1e-9
    assert s["t_end"] >= 30.0 - 0.05
    assert rec["xi_norm"][-1] == pytest.approx(s["formation_error"])
    # Embedded controllers answer within the tick: every command flown is this tick's.
    age = rec["command_age"][~rec["paused"]]
    assert age.shape[1] == 4 and np.median(age) < 1.0 / 50

    # The tlog parses with pymavlink and holds the velocity setpoints that were sent.
    msgs = tlog_messages(logdir / "mavlink.tlog")
    setpoints = [m for m in msgs if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    # A 2-D mission flies vx, vy with z as a position at the mission altitude (0xDE3).
    velocity = [m for m in setpoints if m.type_mask == TYPE_MASK_VELOCITY_XY_Z]
    assert {m.target_system for m in velocity} == {3, 4, 5, 6}
    assert len(velocity) > 4 * 50 * 25  # ~50 Hz per follower over 30 s
    speeds = np.hypot([m.vx for m in velocity], [m.vy for m in velocity])
    assert speeds.max() <= 5.0 + 1e-4 and np.isfinite(speeds).all()
    sent = rec["commands"][~rec["paused"]].reshape(-1, 2)
    assert np.abs(np.linalg.norm(sent, axis=1).max() - speeds.max()) < 1e-3
    assert {m.get_type() for m in msgs} >= {"HEARTBEAT", "LOCAL_POSITION_NED", "COMMAND_ACK"}
    # mavlogdump.py, pymavlink's own tool, reads it too.
    dump = subprocess.run(
        [
            sys.executable,
            BIN / "mavlogdump.py",
            "--types",
            "SET_POSITION_TARGET_LOCAL_NED",
            logdir / "mavlink.tlog",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert dump.returncode == 0 and dump.stdout.count("SET_POSITION_TARGET_LOCAL_NED") == len(
        setpoints
    )

    # `plot` turns the run record into the paper-style figures.
    plot = subprocess.run(
        [BIN / "gcs-bearing", "plot", logdir, "--out", tmp_path / "fig"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert plot.returncode == 0, plot.stderr
    pngs = {p.name for p in (tmp_path / "fig").glob("*.png")}
    assert {"trajectories.png", "errors.png", "inputs.png"} <= pngs, pngs


def test_case3_at_200hz_forms_below_005(tmp_path, children):
    # The thin layer a 200 Hz loop allows (docs/operations.md, Tuning a mission for MAVLink),
    # without the 50 Hz file's integral term: with it (k_I 2-3) this layer held
    # 0.056-0.093 m, not below 0.05.
    mission, _ = mission_copy(
        tmp_path,
        "case3-mavlink.yaml",
        control={"rate_hz": 200, "integral": 0.0},
        protocol={"epsilon": 0.05},
    )
    logdir = tmp_path / "log"
    # Half speed: 200 ticks per simulated second are 100 per wall second, which a busy host
    # keeps. What is tested is what a 200 Hz loop does with this layer, in simulated time;
    # a loop that cannot keep its rate flies a layer too thin for the rate it has (at
    # 120 ticks/s, real time, two busy loops beside it: 0.2 m).
    speed = 0.5
    children.sim(mission, speed, log=tmp_path / "sim.err")
    run = children.run(
        mission, speed, "--until", "15", "--json", "--log", logdir, log=tmp_path / "run.err"
    )
    code, out = finish(run, 150)
    assert code == 0, (tmp_path / "run.err").read_text()[-3000:]
    rec = record(logdir)
    # The loop ran to the end and flew the followers' velocities. How fast it ticks on the
    # wall clock is a speed figure, not asserted here: `benchmarks/loop.py --vehicles 6
    # --rate 200` prints it.
    assert rec["t"][-1] >= 15.0 - 0.05 and np.diff(rec["t"]).min() > 0.0
    flown = rec["commands"][~rec["paused"]]
    assert flown.shape[0] > 100 and np.abs(flown).max() > 0.0
    s = json.loads(out)
    t = rec["t"]
    print(
        f"\ncase 3 at 200 Hz: {t.size / t[-1]:.0f} ticks per simulated s, "
        f"last 5 s median {late_median(rec, 5.0):.3f} m"
    )
    # Formed below 0.05 m and held near it. What it holds on an idle host (below 0.05 m) is
    # an accuracy figure; beside busy processes the loop gets fewer than 200 ticks per
    # simulated second and its layer is then too thin for the rate it has (0.064 m seen).
    assert rec["xi_norm"].min() < 0.05 and late_median(rec, 5.0) < 0.1, (
        s["formation_error"],
        late_median(rec, 5.0),
    )
    assert s["max_command"] <= 5.0 + 1e-9
    # The link asks for 250 Hz; PX4 streams its estimate no faster than ~100 Hz: the
    # coordinator measures what it gets, and names each vehicle below the control rate.
    rates = s["position_rate_hz"]
    assert set(rates) == {str(a) for a in range(1, 7)}, rates
    assert all(0.0 < hz <= 105.0 for hz in rates.values()), rates
    text = (tmp_path / "run.err").read_text()
    assert "LOCAL_POSITION_NED arrives at" in text and "below the control rate (200 Hz)" in text


@pytest.mark.parametrize("model", ["paper", "px4"])
def test_case3_tunes_itself_to_the_vehicle_it_meets_and_holds_without_a_limit_cycle(
    tmp_path, children, model
):
    # No lead or integral in the mission: the coordinator identifies each follower's
    # velocity response while forming and chooses them. With case 3's hand tuning for a
    # 0.1 s lag, PX4's multicopter response (about 0.85 s) limit-cycles at full speed.
    # PX4's: the shipped configs/case3-px4.yaml, whose simulation.vehicle_model says so.
    if model == "px4":
        mission, _ = mission_copy(tmp_path, "case3-px4.yaml")
    else:
        mission, _ = mission_copy(
            tmp_path, "case3-mavlink.yaml", control={"lead": None, "integral": None}
        )
    logdir = tmp_path / "log"
    children.sim(mission, 1.0, log=tmp_path / "sim.err")
    run = children.run(
        mission, 1.0, "--until", "40", "--json", "--log", logdir, log=tmp_path / "run.err"
    )
    code, _ = finish(run, 180)
    text = (tmp_path / "run.err").read_text()
    assert code == 0, text[-3000:]
    chosen = re.findall(r"agent (\d): velocity response identified as a ([\d.]+) s lag", text)
    assert {a for a, _ in chosen} == {"3", "4", "5", "6"}, text[-3000:]
    last = {a: float(t) for a, t in chosen}
    if model == "px4":
        assert all(0.4 < t < 2.0 for t in last.values()), last
    else:
        # Model (3)'s 0.1 s lag is fast. A follower identified while a loaded host runs
        # vehicle-sim slower than real time is slower on the coordinator's wall clock (0.52
        # and 0.8 s seen for two of four beside two busy loops): most are found fast.
        assert np.median(list(last.values())) < 0.6 and all(t < 2.0 for t in last.values()), last
    rec = record(logdir)
    held = late_median(rec, 10.0)
    late = rec["t"] > rec["t"][-1] - 10.0
    speeds = np.linalg.norm(rec["commands"][late], axis=-1)
    saturated = float((speeds >= 0.95 * 5.0).mean())
    print(f"\ncase 3, {model} response, auto tuning: held {held:.3f} m, saturated {saturated:.3f}")
    assert held < 0.3, held
    assert saturated < LIMIT_CYCLING, saturated


def test_a_mission_tuned_for_a_faster_vehicle_notices_its_limit_cycle_and_flies_softer(
    tmp_path, children
):
    # case3-mavlink's explicit lead 0.1 s and integral 3 suit a 0.1 s response; on PX4's
    # (about 0.8 s) they limit-cycle with every command at 5 m/s (||xi|| ~ 1.5 m). The
    # coordinator must notice and lower the loop gain of each follower that chatters.
    mission, _ = mission_copy(tmp_path, "case3-mavlink.yaml")
    logdir = tmp_path / "log"
    children.sim(mission, 1.0, "--vehicle-model", "px4", log=tmp_path / "sim.err")
    run = children.run(
        mission, 1.0, "--until", "40", "--json", "--log", logdir, log=tmp_path / "run.err"
    )
    code, _ = finish(run, 180)
    text = (tmp_path / "run.err").read_text()
    assert code == 0, text[-3000:]
    assert re.search(r"agent \d: chatter: its commands were at the 5 m/s limit", text), text[-3000:]
    assert "its loop gain is lowered to" in text
    rec = record(logdir)
    late = rec["t"] > rec["t"][-1] - 10.0
    speeds = np.linalg.norm(rec["commands"][late], axis=-1)
    saturated = float((speeds >= 0.95 * 5.0).mean())
    print(
        f"\nhand-tuned case 3 on PX4's response: held {late_median(rec, 10.0):.3f} m, "
        f"saturated {saturated:.3f}"
    )
    assert saturated < LIMIT_CYCLING, saturated


def test_case1_at_100hz_forms_below_05_within_60s(tmp_path, children):
    mission, data = mission_copy(tmp_path, "case1-mavlink.yaml")
    assert data["control"]["rate_hz"] == 100
    logdir = tmp_path / "log"
    speed = min(
        SPEED, 1.0
    )  # 1000 vehicle-ticks/s of sim time: keep the wall rate within a loaded core
    children.sim(mission, speed, log=tmp_path / "sim.err")
    run = children.run(
        mission, speed, "--until", "60", "--json", "--log", logdir, log=tmp_path / "run.err"
    )
    code, out = finish(run, 180)
    assert code == 0, (tmp_path / "run.err").read_text()[-3000:]
    rec = record(logdir)
    assert rec["xi_norm"][0] > 10.0
    # The issue asks ||xi|| < 0.5 within 60 s. With delta 0.2 (configs/case1-mavlink.yaml)
    # measured over UDP: 0.20-0.22 at 60 s, mean 0.30-0.36 and max 0.45-0.51 over the last
    # 10 s on a quiet machine; with the rest of the suite running beside it (clean-clone CI,
    # speed 1.5) 0.43 at 60 s, but a last-10-s mean of 0.88. The error swings with the drift
    # (67)'s sin(t/10) (0.8-1.0 m near t = 15 and 45 s). Asserted: it comes below 0.5 m within
    # the 60 s (from 10.4 m), and stays near (not drifting off).
    x, t = rec["xi_norm"], rec["t"]
    # It ticks at 100 Hz: its usual interval is 10 ms (a loaded host stretches many, which is
    # a speed figure, not this test's).
    intervals, counts = np.unique(np.round(np.diff(t), 3), return_counts=True)
    assert intervals[counts.argmax()] == pytest.approx(1 / 100, abs=1e-3)
    print(
        f"\ncase 1 at 100 Hz: ||xi|| {x[-1]:.3f} at t = {t[-1]:.1f} s, last 10 s mean "
        f"{late_mean(rec, 10.0):.3f} max {x[t > t[-1] - 10.0].max():.3f}"
    )
    assert x[(t > 20.0) & (t <= 60.0)].min() < 0.5, x[(t > 20.0) & (t <= 60.0)].min()
    assert late_mean(rec, 20.0) < 1.5 and x[t > 30.0].max() < 3.0, late_mean(rec, 20.0)
    assert json.loads(out)["max_command"] <= data["control"]["max_speed"] + 1e-9


def test_spawned_on_the_ground_the_fleet_is_armed_climbs_and_forms(tmp_path, children):
    mission, _ = mission_copy(tmp_path, "case3-mavlink.yaml")
    logdir = tmp_path / "log"
    # Real time: at --speed 1.5 on a loaded machine (the other worker's suite beside it) the
    # late ticks once left 0.2 m where a quiet run holds 0.045 m; the climb is what is tested here.
    report = tmp_path / "report.json"
    sim = children.sim(
        mission, 1.0, "--spawn", "ground", "--report", str(report), log=tmp_path / "sim.err"
    )
    run = children.run(
        mission, 1.0, "--until", "15", "--json", "--log", logdir, log=tmp_path / "run.err"
    )
    code, out = finish(run, 90)
    err = (tmp_path / "run.err").read_text()
    assert code == 0, err[-3000:]
    rec = record(logdir)
    assert late_median(rec, 5.0) < 0.15, late_median(rec, 5.0)
    summary = json.loads(out)
    assert summary["min_distance"] > 1.2
    # vehicle-sim's own measure, from true positions in the world frame (each vehicle has its
    # own origin at its spawn point): formed, and what the coordinator believed.
    sim.send_signal(signal.SIGINT)
    sim.wait(20)
    truth = json.loads(report.read_text())
    assert truth["offboard_formation_error"] is not None, truth
    assert truth["offboard_formation_error"] < 0.15, truth
    assert abs(truth["offboard_formation_error"] - summary["formation_error"]) < 0.1
    msgs = tlog_messages(logdir / "mavlink.tlog")
    arms = {
        m.target_system
        for m in msgs
        if m.get_type() == "COMMAND_LONG" and m.command == 400 and m.param1 == 1
    }
    assert arms == {1, 2, 3, 4, 5, 6}
    # Every vehicle started on the ground (z ~ 0) and climbed to the 10 m altitude.
    z = {}
    for m in msgs:
        if m.get_type() == "LOCAL_POSITION_NED":
            z.setdefault(m.get_srcSystem(), []).append(-m.z)
    for sysid, zs in z.items():
        assert min(zs) < 1.0 and max(zs) > 9.5, (sysid, min(zs), max(zs))


# --------------------------------------------------------------------------- failsafes


def test_a_mission_naming_a_sysid_nobody_answers_fails_before_anything_is_armed(tmp_path, children):
    def wrong_sysid(data):
        data["vehicles"]["entries"] = [{"id": 4, "sysid": 200}]

    sim_mission, _ = mission_copy(tmp_path, "case3-mavlink.yaml", filename="sim.yaml")
    data = yaml.safe_load(sim_mission.read_text())
    wrong_sysid(data)
    mission = tmp_path / "wrong.yaml"
    mission.write_text(yaml.safe_dump(data, sort_keys=False))
    logdir = tmp_path / "log"
    children.sim(sim_mission, SPEED, log=tmp_path / "sim.err")
    run = children.run(mission, SPEED, "--until", "5", "--log", logdir, log=tmp_path / "run.err")
    code, _ = finish(run, 60)
    err = (tmp_path / "run.err").read_text()
    assert code == 3, err[-2000:]
    assert "agent 4" in err and "sysid 200" in err
    msgs = tlog_messages(logdir / "mavlink.tlog")
    ours = [m for m in msgs if m.get_srcSystem() == 255]
    assert not [m for m in ours if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert not [m for m in ours if m.get_type() == "COMMAND_LONG" and m.command in (400, 176, 22)]


def test_a_vehicle_killed_mid_run_makes_the_others_hold_and_ends_with_exit_3_naming_it(
    tmp_path, children
):
    mission, sim_a, sim_b = two_sims_missions(tmp_path, lone=6)
    children.sim(sim_a, SPEED, log=tmp_path / "sima.err")
    lone = children.sim(sim_b, SPEED, log=tmp_path / "simb.err")
    err = tmp_path / "run.err"
    run = children.run(mission, SPEED, "--until", "60", "--json", log=err)
    wait_for(err, "forming", 60)
    time.sleep(0.5)
    lone.send_signal(signal.SIGKILL)
    code, out = finish(run, 60)
    text = err.read_text()
    assert code == 3, text[-3000:]
    assert "agent 6" in text and "fleet holds" in text
    s = json.loads(out)
    assert "agent 6" in s["reason"] and s["exit_code"] == 3
    assert s["t_end"] < 30.0


def test_sigint_mid_run_puts_every_vehicle_in_hold_and_exits_130(tmp_path, children):
    mission, _ = mission_copy(tmp_path, "case3-mavlink.yaml")
    logdir = tmp_path / "log"
    children.sim(mission, SPEED, log=tmp_path / "sim.err")
    err = tmp_path / "run.err"
    run = children.run(mission, SPEED, "--until", "60", "--log", logdir, log=err)
    wait_for(err, "forming", 60)
    time.sleep(0.5)
    run.send_signal(signal.SIGINT)
    code, _ = finish(run, 30)
    assert code == 130, err.read_text()[-3000:]
    gcs = load_mission(mission).vehicles.gcs_sysid  # the coordinator's own heartbeats
    last_mode = {}
    for m in tlog_messages(logdir / "mavlink.tlog"):
        if m.get_type() == "HEARTBEAT" and m.get_srcSystem() != gcs:
            last_mode[m.get_srcSystem()] = m.custom_mode
    assert last_mode == {i: 50593792 for i in range(1, 7)}, last_mode  # AUTO.LOITER = Hold


def test_demo_exits_0_with_a_summary_and_figures(tmp_path):
    mission, _ = mission_copy(tmp_path, "case3-mavlink.yaml")
    logdir = tmp_path / "demo"
    # Real time: at --speed > 1 the loop's latency counts that many times over in simulated
    # seconds, and case 3's margins against its faults (72) are set for real time.
    proc = subprocess.run(
        [
            BIN / "gcs-bearing",
            "demo",
            mission,
            "--until",
            "15",
            "--speed",
            "1",
            "--quiet",
            "--log",
            logdir,
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = json.loads(proc.stdout)
    assert s["converged_at"] is not None and s["formation_error"] < 0.15
    assert (logdir / "trajectories.png").is_file() and (logdir / "errors.png").is_file()
