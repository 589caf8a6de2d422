"""Followers' controllers on the bus: the sans-IO core, and real zenoh sessions."""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from gcs_bearing import formation
from gcs_bearing.agent import AgentCore, AgentNotReady, BusControllers, StaleBearing
from gcs_bearing.bus import BearingSample, CommandSample, Keys, StatusSample, open_session
from gcs_bearing.coordinator import FollowerBearings, make_controllers
from gcs_bearing.mission import load_mission, parse_mission
from gcs_bearing.protocols import make_law

CASE3 = Path(__file__).resolve().parents[1] / "configs" / "case3.yaml"


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def mission_on_port(port: int, prefix: str):
    data = yaml.safe_load(CASE3.read_text())
    data["bus"] = {"prefix": prefix, "zenoh": {"mode": "peer", "listen": [f"tcp/127.0.0.1:{port}"], "connect": []}}
    return parse_mission(data, "case3-test")


def core_for(follower: int, stale_after: float = 0.04) -> AgentCore:
    m = load_mission(CASE3)
    (c,) = [c for c in make_controllers(m) if c.follower == follower]
    return AgentCore(c, stale_after)


def test_agent_waits_for_a_full_tick_then_computes_the_law_on_its_own_bearings():
    core = core_for(5)
    assert core.neighbours == (1, 2, 4, 6)
    beta = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    now = 1000.0
    outs = [core.offer(BearingSample(5, j, tuple(beta[k]), 2.0, now), now) for k, j in enumerate(core.neighbours)]
    assert outs[:-1] == [None, None, None]
    cmd = outs[-1]
    assert isinstance(cmd, CommandSample) and cmd.i == 5 and cmd.basis_t == 2.0
    expected = make_law(load_mission(CASE3).protocol)(beta, core.controller.beta_star, np.zeros(4, int), 1, 2.0)[0]
    np.testing.assert_allclose(cmd.u, expected)


def test_agent_refuses_a_bearing_older_than_two_control_periods():
    core = core_for(3, stale_after=0.04)
    now = 1000.0
    core.offer(BearingSample(3, 1, (1.0, 0.0), 1.0, now - 0.5), now)
    out = core.offer(BearingSample(3, 2, (0.0, 1.0), 1.0, now), now)
    assert isinstance(out, StaleBearing) and out.neighbour == 1
    assert "two control periods" in str(out)
    assert core.computed == 0


def test_agent_ignores_bearings_of_other_followers_and_unknown_neighbours():
    core = core_for(3)
    assert core.offer(BearingSample(4, 1, (1.0, 0.0), 1.0, 0.0), 0.0) is None
    assert core.offer(BearingSample(3, 6, (1.0, 0.0), 1.0, 0.0), 0.0) is None
    assert core.bad_samples == 2


def test_embedded_controllers_answer_through_zenoh_with_the_laws_commands():
    m = mission_on_port(free_tcp_port(), "test/embedded")
    geo = m.geometry()
    pairs, _ = formation.follower_edges(geo.edges, geo.n_leaders)
    rng = np.random.default_rng(1)
    p = geo.p_star + rng.normal(scale=0.5, size=geo.p_star.shape)
    beta = formation.bearings(p, pairs)
    from gcs_bearing.coordinator import follower_bearings


    bus = BusControllers(m, answer_timeout=0.5)
    try:
        deadline = time.monotonic() + 10
        tick = 0
        while time.monotonic() < deadline:
            tick += 1
            rows_k = follower_bearings(geo.ids, pairs, beta, np.full(len(pairs), float(tick)), t=3.0 + tick)
            bus.publish(rows_k, now=float(tick))
            got = dict(bus.commands(float(tick)))
            if len(got) == 4 and all(c.stamp == float(tick) for c in got.values()):
                break
    finally:
        bus.close()
    rows = rows_k
    assert sorted(got) == [3, 4, 5, 6]
    direct = {c.follower: c for c in make_controllers(m)}
    for r in rows:
        np.testing.assert_allclose(got[r.follower].velocity, direct[r.follower].command(r).velocity)


def test_distributed_mode_names_the_missing_agent():
    m = mission_on_port(free_tcp_port(), "test/missing")

    async def scenario():
        bus = BusControllers(m, distributed=True)
        try:
            await bus.wait_for_agents(timeout=0.5)
        finally:
            bus.close()

    with pytest.raises(AgentNotReady, match="follower\\(s\\) 3, 4, 5, 6"):
        asyncio.run(scenario())


@pytest.mark.e2e
def test_agent_process_publishes_status_and_commands_and_stops_on_sigterm(tmp_path):
    port = free_tcp_port()
    m = mission_on_port(port, "test/agentproc")
    path = tmp_path / "m.yaml"
    data = yaml.safe_load(CASE3.read_text())
    data["bus"] = {"prefix": "test/agentproc", "zenoh": {"mode": "peer", "listen": [], "connect": [f"tcp/127.0.0.1:{port}"]}}
    path.write_text(yaml.safe_dump(data))
    keys = Keys("test/agentproc")
    hub = open_session(m.bus)
    statuses, cmds = [], []
    subs = [hub.declare_subscriber(keys.all_status(), lambda s: statuses.append(StatusSample.decode(s.payload.to_bytes()))),
            hub.declare_subscriber(keys.all_cmds(), lambda s: cmds.append(CommandSample.decode(s.payload.to_bytes())))]
    proc = subprocess.Popen([sys.executable, "-m", "gcs_bearing.cli", "agent", str(path), "--id", "3"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not statuses:
            time.sleep(0.05)
        assert statuses and statuses[0].agent == 3 and statuses[0].state == "ready"
        t = 1.0
        while time.monotonic() < deadline and not cmds:
            for j, b in ((1, (1.0, 0.0)), (2, (0.0, 1.0))):
                hub.put(keys.bearing(3, j), BearingSample(3, j, b, t, time.time()).encode())
            t += 0.02
            time.sleep(0.02)
        assert cmds and cmds[0].i == 3 and len(cmds[0].u) == 2
        os.kill(proc.pid, signal.SIGTERM)
        out, err = proc.communicate(timeout=10)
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
    proc = subprocess.run([sys.executable, "-m", "gcs_bearing.cli", "agent", str(CASE3), "--id", "1"],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2
    assert "agent 1 is a leader" in proc.stderr
