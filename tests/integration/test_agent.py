"""Followers' controllers on the bus: the sans-IO core, and real zenoh sessions."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest
from support.bus import CASE3, free_tcp_port, mission_on_port

from gcs_bearing.bus.agent import AgentGroup, AgentNotReady, BusControllers, StaleBearing
from gcs_bearing.bus.payloads import (
    BearingBatch,
    BearingSample,
    CommandSample,
)
from gcs_bearing.control import formation
from gcs_bearing.control.laws import make_law
from gcs_bearing.fleet.sequence import FollowerBearings, make_controllers
from gcs_bearing.mission import load_mission


def group_for(follower: int, stale_after: float = 0.04) -> AgentGroup:
    m = load_mission(CASE3)
    (c,) = [c for c in make_controllers(m) if c.follower == follower]
    return AgentGroup([c], stale_after, m.dimension)


def test_agent_waits_for_a_full_tick_then_computes_the_law_on_its_own_bearings():
    group = group_for(5)
    (controller,) = group.controllers
    assert controller.neighbours == (1, 2, 4, 6)
    beta = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    now = time.time()
    due = [group.offer(5, BearingSample(5, j, tuple(beta[k]), 2.0, now).encode())
           for k, j in enumerate(controller.neighbours)]
    assert due == [False, False, False, True]
    ((follower, t, payload),), refusals = group.compute(now)
    cmd = CommandSample.decode(payload)
    assert refusals == [] and follower == cmd.i == 5 and t == cmd.basis_t == 2.0
    expected = make_law(load_mission(CASE3).protocol)(beta, controller.beta_star, np.zeros(4, int), 1, 2.0)[0]
    np.testing.assert_allclose(cmd.u, expected)


def test_agent_refuses_a_bearing_older_than_two_control_periods():
    group = group_for(3, stale_after=0.04)
    now = time.time()
    group.offer(3, BearingSample(3, 1, (1.0, 0.0), 1.0, now - 0.5).encode())
    group.offer(3, BearingSample(3, 2, (0.0, 1.0), 1.0, now).encode())
    commands, (refusal,) = group.compute(now)
    assert commands == [] and isinstance(refusal, StaleBearing) and refusal.neighbour == 1
    assert "two control periods" in str(refusal)
    assert group.computed[3] == 0


def test_agent_ignores_bearings_of_other_followers_and_unknown_neighbours():
    group = group_for(3)
    assert not group.offer(3, BearingSample(4, 1, (1.0, 0.0), 1.0, 0.0).encode())
    assert not group.offer(3, BearingSample(3, 6, (1.0, 0.0), 1.0, 0.0).encode())
    assert group.bad_samples == 2


def test_embedded_controllers_answer_through_zenoh_with_the_laws_commands():
    m = mission_on_port(free_tcp_port(), "test/embedded")
    geo = m.geometry()
    pairs, _ = formation.follower_edges(geo.edges, geo.n_leaders)
    rng = np.random.default_rng(1)
    p = geo.p_star + rng.normal(scale=0.5, size=geo.p_star.shape)
    beta = formation.bearings(p, pairs)
    from gcs_bearing.fleet.sequence import follower_bearings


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


def _group_and_payloads(t: float, wall: float, seed: int = 0):
    m = load_mission(CASE3)
    controllers = make_controllers(m)
    ij = np.array([(c.follower, j) for c in controllers for j in c.neighbours])
    rng = np.random.default_rng(seed)
    beta = np.concatenate([c.beta_star for c in controllers]) + rng.normal(scale=0.3, size=(len(ij), 2))
    beta /= np.linalg.norm(beta, axis=1, keepdims=True)
    return controllers, ij, beta, BearingBatch(ij, 2).encode(beta, t, wall)


def _expected(controllers, beta, t):
    out, row = {}, 0
    for c in controllers:
        k = len(c.neighbours)
        out[c.follower] = c.command(FollowerBearings(c.follower, c.neighbours, beta[row:row + k], t, t)).velocity
        row += k
    return out


def test_agent_group_computes_what_each_followers_own_controller_computes():
    now = time.time()
    controllers, ij, beta, payloads = _group_and_payloads(2.0, now)
    group = AgentGroup(controllers, stale_after=0.04, d=2)
    due = [group.offer(int(i), data) for (i, _), data in zip(ij, payloads, strict=True)]
    assert sum(due) == len(controllers)  # each follower comes due once, on its last bearing
    commands, refusals = group.compute(now)
    assert refusals == []
    expected = _expected(controllers, beta, 2.0)
    assert sorted(f for f, _, _ in commands) == sorted(expected)
    for f, t, data in commands:
        cmd = CommandSample.decode(data)
        assert cmd.i == f and t == 2.0 and cmd.basis_t == 2.0
        np.testing.assert_allclose(cmd.u, expected[f], atol=1e-12)


def test_agent_group_computes_a_chunk_of_followers_alone_as_they_come_due():
    now = time.time()
    controllers, ij, beta, payloads = _group_and_payloads(3.0, now, seed=1)
    group = AgentGroup(controllers, stale_after=0.04, d=2)
    expected = _expected(controllers, beta, 3.0)
    got = {}
    for (i, _), data in zip(ij, payloads, strict=True):
        if group.offer(int(i), data):  # compute at once: a chunk of one follower
            commands, _ = group.compute(now)
            assert [f for f, _, _ in commands] == [int(i)]
            got.update({f: CommandSample.decode(d).u for f, _, d in commands})
    assert sorted(got) == sorted(expected)
    for f, u in got.items():
        np.testing.assert_allclose(u, expected[f], atol=1e-12)


def test_agent_group_ignores_repeated_and_older_ticks_and_restarts_on_a_newer_one():
    now = time.time()
    controllers, ij, _, first = _group_and_payloads(2.0, now)
    _, _, _, older = _group_and_payloads(1.0, now)
    _, _, _, newer = _group_and_payloads(2.5, now)
    group = AgentGroup(controllers, stale_after=0.04, d=2)
    rows = list(zip(ij[:, 0].tolist(), first, older, newer, strict=True))
    assert sum(group.offer(i, a) for i, a, _, _ in rows) == len(controllers)
    group.compute(now)
    assert sum(group.offer(i, a) for i, a, _, _ in rows) == 0  # duplicate delivery of tick 2.0
    assert sum(group.offer(i, b) for i, _, b, _ in rows) == 0  # an older tick
    # Half of tick 2.5 of follower 3, then all of it: due once, when complete.
    f3 = [r for r in rows if r[0] == 3]
    assert [group.offer(3, c) for *_, c in f3] == [False] * (len(f3) - 1) + [True]
    commands, _ = group.compute(now)
    assert [(f, t) for f, t, _ in commands] == [(3, 2.5)]


def test_agent_group_refuses_a_set_whose_oldest_bearing_is_too_old():
    now = time.time()
    controllers, ij, _, payloads = _group_and_payloads(2.0, now - 0.5)
    group = AgentGroup(controllers, stale_after=0.04, d=2)
    for (i, _), data in zip(ij, payloads, strict=True):
        group.offer(int(i), data)
    commands, refusals = group.compute(now)
    assert commands == []
    assert sorted(r.follower for r in refusals) == [c.follower for c in controllers]
    assert all(0.45 < r.age < 0.6 and r.limit == 0.04 for r in refusals)
    assert "two control periods" in str(refusals[0]) and group.refused[3]


def test_agent_group_counts_and_drops_bad_payloads_and_a_bad_bearing_costs_only_its_follower():
    now = time.time()
    controllers, ij, beta, payloads = _group_and_payloads(2.0, now)
    group = AgentGroup(controllers, stale_after=0.04, d=2)
    assert not group.offer(3, payloads[0][:-8])  # truncated
    assert not group.offer(4, payloads[0])  # a bearing of follower 3 on follower 4's key
    assert not group.offer(3, BearingSample(3, 99, (1.0, 0.0), 2.0, now).encode())  # not a neighbour
    assert group.bad_samples == 3
    bad_row = int(np.flatnonzero(ij[:, 0] == 5)[0])
    payloads[bad_row] = BearingSample(5, int(ij[bad_row, 1]), (2.0, 0.0), 2.0, now).encode()  # not a unit vector
    for (i, _), data in zip(ij, payloads, strict=True):
        group.offer(int(i), data)
    commands, _ = group.compute(now)
    assert sorted(f for f, _, _ in commands) == [c.follower for c in controllers if c.follower != 5]
    assert group.bad_samples == 4






