"""`gcs-bearing agent` as a process: status, commands, refusals, a clean stop."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml
from support.bus import CASE3, free_tcp_port, mission_on_port

from gcs_bearing.bus.payloads import Bearings, CommandSample, StatusSample
from gcs_bearing.bus.session import Keys, open_session
from gcs_bearing.control.follower import make_controllers


@pytest.mark.parametrize("ids", ["3", "3-6"])
def test_agent_process_publishes_status_and_commands_and_stops_on_sigterm(tmp_path, ids):
    port = free_tcp_port()
    m = mission_on_port(port, "test/agentproc")
    path = tmp_path / "m.yaml"
    data = yaml.safe_load(CASE3.read_text())
    data["bus"] = {
        "prefix": "test/agentproc",
        "zenoh": {"mode": "peer", "listen": [], "connect": [f"tcp/127.0.0.1:{port}"]},
    }
    path.write_text(yaml.safe_dump(data))
    keys = Keys("test/agentproc")
    hub = open_session(m.bus)
    statuses, cmds = [], []
    subs = [
        hub.declare_subscriber(
            keys.all_status(), lambda s: statuses.append(StatusSample.decode(s.payload.to_bytes()))
        ),
        hub.declare_subscriber(
            keys.all_cmds(), lambda s: cmds.append(CommandSample.decode(s.payload.to_bytes()))
        ),
    ]
    hosted = [3] if ids == "3" else [3, 4, 5, 6]
    neighbours = {c.follower: c.neighbours for c in make_controllers(m)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcs_bearing.cli", "agent", str(path), "--id", ids],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and {s.agent for s in statuses} != set(hosted):
            time.sleep(0.05)
        assert {s.agent for s in statuses} == set(hosted) and all(
            s.state == "ready" for s in statuses
        )
        t = 1.0
        while time.monotonic() < deadline and {c.i for c in cmds} != set(hosted):
            for i in hosted:
                beta = np.array([(1.0, 0.0) if j % 2 else (0.0, 1.0) for j in neighbours[i]])
                hub.put(keys.bearings(i), Bearings(i, neighbours[i], beta, t, time.time()).encode())
            t += 0.02
            time.sleep(0.02)
        assert {c.i for c in cmds} == set(hosted) and all(len(c.u) == 2 for c in cmds)
        os.kill(proc.pid, signal.SIGTERM)
        _, err = proc.communicate(timeout=10)
        assert proc.returncode == 0, err
        assert "Traceback" not in err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for s in subs:
            s.undeclare()
        hub.close()


def test_agent_for_a_leader_is_refused_with_exit_2(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "gcs_bearing.cli", "agent", str(CASE3), "--id", "1"],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert proc.returncode == 2
    assert "agent 1 is a leader" in proc.stderr


@pytest.mark.parametrize(
    ("ids", "why"),
    [
        ("1-3", "agent 1 is a leader"),
        ("6-4", "runs backwards"),
        ("3,40", "agent(s) 40 are not in the mission"),
    ],
)
def test_agent_ids_that_name_no_follower_are_refused_with_exit_2(ids, why):
    proc = subprocess.run(
        [sys.executable, "-m", "gcs_bearing.cli", "agent", str(CASE3), "--id", ids],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert proc.returncode == 2
    assert why in proc.stderr and "Traceback" not in proc.stderr
