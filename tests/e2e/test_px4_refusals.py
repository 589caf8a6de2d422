"""A vehicle that refuses what the flight needs is named, and the run ends 3 before anything moves.

vehicle-sim boots every vehicle on the ground, as PX4 does, with one of them misbehaving the
way a real PX4 can: an estimator that never gets its origin (``--no-origin``), preflight
checks that never pass (``--deny-arming``), a commander that never allows OFFBOARD
(``--refuse-offboard``, the refusal in DO_SET_MODE's second ACK) or a parameter that is not
taken (``--refuse-param``). The coordinator must refuse that vehicle by agent and sysid, say
why, and exit 3 with no vehicle armed or moved; vehicle-sim's ``--report`` says what the
vehicles did, from its own state.
"""

from __future__ import annotations

import json
import signal
import subprocess
from pathlib import Path

import pytest
from support.processes import SPEED, Children, finish, mission_copy

#: The mission's health_timeout for these runs, s: how long a vehicle may refuse while its
#: estimator gets ready (PX4's warm-up is vehicle-sim's --warmup, 5 s by default).
HEALTH_TIMEOUT = 8.0


def _refused_run(
    tmp_path: Path, children: Children, *sim_options: str
) -> tuple[int, dict, str, dict]:
    """Fly case 3 from the ground against a vehicle-sim with ``sim_options``: the run's exit
    code, its summary, its stderr and vehicle-sim's report."""

    def health(data: dict) -> None:
        data["vehicles"]["health_timeout"] = HEALTH_TIMEOUT

    mission, _ = mission_copy(tmp_path, "case3-mavlink.yaml", mutate=health)
    report = tmp_path / "report.json"
    sim = children.sim(
        mission, SPEED, "--report", str(report), *sim_options, log=tmp_path / "sim.err"
    )
    err = tmp_path / "run.err"
    run = children.run(mission, SPEED, "--until", "30", "--json", log=err)
    code, out = finish(run, 90)
    sim.send_signal(signal.SIGINT)
    try:
        sim.wait(20)
    except subprocess.TimeoutExpired:
        pytest.fail("vehicle-sim did not exit on SIGINT within 20 s")
    return code, json.loads(out), err.read_text(), json.loads(report.read_text())


def _nothing_moved(truth: dict, *, armed: bool = False) -> None:
    """No vehicle left its spawn point; none was armed unless ``armed`` (a refusal that only
    arming can reveal: the others were armed, and held on the ground)."""
    if not armed:
        assert set(truth["arms"].values()) == {0}, truth["arms"]
    assert max(truth["displacement"].values()) < 0.05, truth["displacement"]


def test_a_vehicle_whose_estimator_never_gets_an_origin_is_named_and_nothing_moves(
    tmp_path, children
):
    code, summary, text, truth = _refused_run(tmp_path, children, "--no-origin", "4")
    assert code == 3, text[-3000:]
    reason = summary["reason"]
    assert "agent 4 (sysid 4)" in reason and "no GPS_GLOBAL_ORIGIN" in reason, reason
    assert "nothing was armed or moved" in reason
    # The others had their origins: only agent 4 is named.
    assert not any(f"agent {a} " in reason for a in (1, 2, 3, 5, 6)), reason
    for agent in (1, 2, 3, 5, 6):
        assert f"agent {agent}: GPS_GLOBAL_ORIGIN" in text
    _nothing_moved(truth)


def test_a_vehicle_that_does_not_take_the_offboard_loss_parameter_is_named_and_nothing_moves(
    tmp_path, children
):
    code, summary, text, truth = _refused_run(
        tmp_path, children, "--refuse-param", "5:COM_OBL_RC_ACT"
    )
    assert code == 3, text[-3000:]
    reason = summary["reason"]
    assert "agent 5" in reason and "sysid 5" in reason, reason
    assert "COM_OBL_RC_ACT was set to 5 but it reports 0" in reason, reason
    assert "nothing was armed or moved" in reason
    _nothing_moved(truth)


def test_a_vehicle_that_refuses_arming_is_named_with_its_own_words_and_nothing_moves(
    tmp_path, children
):
    code, summary, text, truth = _refused_run(tmp_path, children, "--deny-arming", "3")
    assert code == 3, text[-3000:]
    reason = summary["reason"]
    assert f"agent 3: arming refused for {HEALTH_TIMEOUT:g} s" in reason, reason
    assert "Arming denied: Resolve system health failures first" in reason, reason
    assert truth["arms"]["3"] == 0, truth["arms"]
    _nothing_moved(truth, armed=True)


def test_a_vehicle_that_refuses_offboard_in_the_second_ack_is_named_and_nothing_moves(
    tmp_path, children
):
    code, summary, text, truth = _refused_run(tmp_path, children, "--refuse-offboard", "6")
    assert code == 3, text[-3000:]
    reason = summary["reason"]
    assert "agent 6" in reason and "SET_MODE refused: TEMPORARILY_REJECTED" in reason, reason
    _nothing_moved(truth)
