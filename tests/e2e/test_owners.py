"""Two coordinators fly one fleet (`run --owns`): each owns half the MAVLink links, and the
vehicles' states cross between them on the zenoh bus (gcs_bearing/fleet/peers.py).

Real processes over real UDP and zenoh TCP on 127.0.0.1: one vehicle-sim, two
`gcs-bearing run` children. Every child is killed by pid at the end (the `children`
fixture of tests/e2e/conftest.py).
"""

from __future__ import annotations

import json
import socket
import time

from support.processes import (
    finish,
    late_median,
    mission_copy,
    record,
    tlog_messages,
    wait_for,
)

SPEED = 1.5


def _free_tcp() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _second(data: dict) -> tuple[str, str]:
    """(--bus-listen, --bus-connect) for the second coordinator: its own port, the first's."""
    return f"tcp/127.0.0.1:{_free_tcp()}", data["bus"]["zenoh"]["listen"][0]


def test_two_coordinators_each_owning_half_the_fleet_form_case3(tmp_path, children):
    mission, data = mission_copy(tmp_path, "case3-mavlink.yaml")
    listen, connect = _second(data)
    # Real time, as the demo test: case 3's margins against its faults are set for it.
    children.sim(mission, 1.0, log=tmp_path / "sim.err")
    a = children.run(
        mission,
        1.0,
        "--owns",
        "1,3,4",
        "--until",
        "15",
        "--json",
        "--log",
        tmp_path / "la",
        log=tmp_path / "a.err",
    )
    b = children.run(
        mission,
        1.0,
        "--owns",
        "2,5-6",
        "--until",
        "15",
        "--json",
        "--log",
        tmp_path / "lb",
        "--bus-listen",
        listen,
        "--bus-connect",
        connect,
        log=tmp_path / "b.err",
    )
    code_a, out_a = finish(a, 90)
    code_b, _ = finish(b, 90)
    assert code_a == 0, (tmp_path / "a.err").read_text()[-3000:]
    assert code_b == 0, (tmp_path / "b.err").read_text()[-3000:]
    for name in ("la", "lb"):
        rec = record(tmp_path / name)
        assert rec["xi_norm"][0] > 2.0 and late_median(rec, 5.0) < 0.15, (
            name,
            late_median(rec, 5.0),
        )
    # Each spoke MAVLink to its own vehicles only: setpoints in its tlog go to its sysids.
    for name, mine in (("la", {1, 3, 4}), ("lb", {2, 5, 6})):
        targets = {
            m.target_system
            for m in tlog_messages(tmp_path / name / "mavlink.tlog")
            if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
        }
        assert targets == mine, (name, targets)
    assert json.loads(out_a)["min_distance"] > data["protocol"]["c"]


def test_a_coordinator_killed_mid_run_holds_the_other_half_and_it_ends_with_exit_3(
    tmp_path, children
):
    mission, data = mission_copy(tmp_path, "case3-mavlink.yaml", control={"grace": 3.0})
    listen, connect = _second(data)
    children.sim(mission, SPEED, log=tmp_path / "sim.err")
    a = children.run(
        mission, SPEED, "--owns", "1-4", "--until", "40", "--json", log=tmp_path / "a.err"
    )
    b = children.run(
        mission,
        SPEED,
        "--owns",
        "5,6",
        "--until",
        "40",
        "--bus-listen",
        listen,
        "--bus-connect",
        connect,
        log=tmp_path / "b.err",
    )
    wait_for(tmp_path / "a.err", "forming", 60, a)
    time.sleep(2.0)
    b.kill()  # SIGKILL: its vehicles fail over to Hold by themselves (COM_OF_LOSS_T)
    b.wait(10)
    code, out = finish(a, 90)
    err = (tmp_path / "a.err").read_text()
    assert code == 3, err[-3000:]
    assert "fleet holds" in err
    reason = json.loads(out)["reason"]
    assert "agent 5" in reason and "agent 6" in reason and "grace" in reason, reason


def test_owns_naming_an_agent_outside_the_mission_is_refused_before_anything_moves(
    tmp_path, children
):
    mission, _ = mission_copy(tmp_path, "case3-mavlink.yaml")
    run = children.run(mission, SPEED, "--owns", "1-3,9", "--until", "5", log=tmp_path / "run.err")
    code, _ = finish(run, 30)
    err = (tmp_path / "run.err").read_text()
    assert code == 2 and "--owns" in err and "9" in err and "not in the mission" in err, err[-2000:]
