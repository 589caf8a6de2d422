"""PX4 SITL's rules end to end: numbering, each vehicle's own origin, boot, failsafes.

vehicle-sim runs in its PX4-default configuration here (on the ground, disarmed, in Hold,
an estimator warm-up, each vehicle's origin at its spawn point, PX4's onboard streams,
COM_OBL_RC_ACT 0 and DO_SET_MODE acknowledged twice); the coordinator must fly it as it
would fly PX4, and vehicle-sim measures the result in the world frame from true positions.
"""

from __future__ import annotations

import json
import signal
import time

from support.processes import finish, mission_copy, wait_for


def _report(path) -> dict:
    return json.loads(path.read_text())


def test_twelve_vehicles_on_px4_numbering_form_from_the_ground_each_about_its_own_origin(
    tmp_path, children
):
    mission, data = mission_copy(tmp_path, "px4-sitl-12.yaml")
    report = tmp_path / "report.json"
    sim = children.sim(mission, 1.0, "--report", str(report), log=tmp_path / "sim.err")
    err = tmp_path / "run.err"
    run = children.run(mission, 1.0, "--until", "30", "--json", log=err)
    code, out = finish(run, 150)
    text = err.read_text()
    assert code == 0, text[-3000:]
    summary = json.loads(out)
    # Instances 10 and 11 were reached over udpout from their fixed local ports.
    for agent in (11, 12):
        assert f"agent {agent}: GPS_GLOBAL_ORIGIN" in text
    assert "every vehicle in OFFBOARD at its start point" in text
    sim.send_signal(signal.SIGINT)
    sim.wait(20)
    truth = _report(report)
    tolerance = data["control"]["tolerance"]
    # The coordinator's measure and the truth agree: both under the tolerance when forming
    # ended, and the truth is what the coordinator believed to within a few centimetres.
    assert summary["formation_error"] < tolerance, summary
    assert truth["offboard_formation_error"] is not None, truth
    assert truth["offboard_formation_error"] < tolerance, truth
    assert abs(truth["offboard_formation_error"] - summary["formation_error"]) < 0.1, (
        truth,
        summary,
    )


def test_a_coordinator_that_stops_leaves_the_fleet_in_hold_never_return(tmp_path, children):
    # PX4's default COM_OBL_RC_ACT (0) ends an offboard loss in Return at RTL_RETURN_ALT;
    # the coordinator sets Hold (5) before arming, so a link gap ends where the fleet was.
    mission, _ = mission_copy(tmp_path, "case3-mavlink.yaml")
    report = tmp_path / "report.json"
    sim = children.sim(mission, 1.0, "--report", str(report), log=tmp_path / "sim.err")
    err = tmp_path / "run.err"
    run = children.run(mission, 1.0, "--until", "60", log=err)
    wait_for(err, "forming", 60, run)
    assert "COM_OBL_RC_ACT = 5" in err.read_text()
    time.sleep(2.0)
    run.send_signal(signal.SIGKILL)  # no Hold requested: only PX4's own failsafe acts
    run.wait(10)
    time.sleep(4.0)  # well past COM_OF_LOSS_T (1 s)
    sim.send_signal(signal.SIGINT)
    sim.wait(20)
    heights = [p[2] for p in _report(report)["positions"].values()]
    assert max(heights) < 15.0, heights  # a Return would be climbing to 60 m
    log = (tmp_path / "sim.err").read_text()
    assert "RTL" not in log and "Return" not in log, log[-2000:]
