"""Followers' controllers on the bus: the sans-IO agents host, and real zenoh sessions."""

from __future__ import annotations

import asyncio
import threading
import time
from typing import Any

import numpy as np
import pytest
from support.bus import CASE3, free_tcp_port, mission_on_port

from gcs_bearing.bus.agent import AgentDispatch, AgentHost, StaleBearing
from gcs_bearing.bus.controllers import AgentNotReady, BusControllers
from gcs_bearing.bus.payloads import Bearings, BearingsEncoder, CommandSample
from gcs_bearing.bus.session import Keys, open_session
from gcs_bearing.control import formation
from gcs_bearing.control.follower import (
    BearingRows,
    FollowerBearings,
    FollowerLayout,
    make_controllers,
)
from gcs_bearing.control.laws import make_law
from gcs_bearing.mission import load_mission


def host_for(follower: int, stale_after: float = 0.04) -> AgentHost:
    m = load_mission(CASE3)
    (c,) = [c for c in make_controllers(m) if c.follower == follower]
    return AgentHost([c], stale_after)


def test_a_hosted_follower_computes_the_law_on_its_own_bearings_as_they_arrive():
    host = host_for(5)
    (controller,) = host.batch.controllers
    assert controller.neighbours == (1, 2, 4, 6)
    beta = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    now = time.time()
    assert host.offer(5, Bearings(5, controller.neighbours, beta, 2.0, now).encode())
    ((follower, t, payload),), refusals = host.compute(now)
    cmd = CommandSample.decode(payload)
    assert refusals == [] and follower == cmd.i == 5 and t == cmd.t == 2.0
    expected = make_law(load_mission(CASE3).protocol)(
        beta, controller.beta_star, np.zeros(4, int), 1, 2.0
    )[0]
    np.testing.assert_allclose(cmd.u, expected)


def test_a_follower_refuses_bearings_older_than_two_control_periods():
    host = host_for(3, stale_after=0.04)
    now = time.time()
    host.offer(3, Bearings(3, (1, 2), np.array([[1.0, 0.0], [0.0, 1.0]]), 1.0, now - 0.5).encode())
    commands, (refusal,) = host.compute(now)
    assert commands == [] and isinstance(refusal, StaleBearing) and refusal.follower == 3
    assert 0.45 < refusal.age < 0.6 and "two control periods" in str(refusal)
    assert host.computed[3] == 0 and host.refused[3]


def test_a_follower_ignores_bearings_of_other_followers_and_other_neighbours():
    host = host_for(3)
    beta = np.array([[1.0, 0.0], [0.0, 1.0]])
    assert not host.offer(
        3, Bearings(4, (1, 2), beta, 1.0, 0.0).encode()
    )  # follower 4's, on 3's key
    assert not host.offer(
        3, Bearings(3, (1, 6), beta, 1.0, 0.0).encode()
    )  # 6 is not a neighbour of 3
    assert not host.offer(4, Bearings(3, (1, 2), beta, 1.0, 0.0).encode())  # 4 is not hosted here
    assert host.bad_samples == 3 and host.pending == 0


def _host_and_payloads(t: float, wall: float, seed: int = 0):
    m = load_mission(CASE3)
    controllers = make_controllers(m)
    layout = FollowerLayout(
        tuple(c.follower for c in controllers), tuple(c.neighbours for c in controllers)
    )
    rng = np.random.default_rng(seed)
    beta = np.concatenate([c.beta_star for c in controllers]) + rng.normal(
        scale=0.3, size=(layout.n_rows, 2)
    )
    beta /= np.linalg.norm(beta, axis=1, keepdims=True)
    return controllers, layout, beta, BearingsEncoder(layout, 2).encode(beta, t, wall)


def _expected(controllers, beta, t):
    out, row = {}, 0
    for c in controllers:
        k = len(c.neighbours)
        out[c.follower] = c.command(
            FollowerBearings(c.follower, c.neighbours, beta[row : row + k], t, t)
        ).velocity
        row += k
    return out


def test_a_host_of_several_computes_what_each_followers_own_controller_computes():
    now = time.time()
    controllers, layout, beta, payloads = _host_and_payloads(2.0, now)
    host = AgentHost(controllers, stale_after=0.04)
    assert all(host.offer(f, data) for f, data in zip(layout.followers, payloads, strict=True))
    commands, refusals = host.compute(now)
    assert refusals == []
    expected = _expected(controllers, beta, 2.0)
    assert sorted(f for f, _, _ in commands) == sorted(expected)
    for f, t, data in commands:
        cmd = CommandSample.decode(data)
        assert cmd.i == f and t == cmd.t == 2.0
        np.testing.assert_allclose(cmd.u, expected[f], atol=1e-12)


def test_a_host_computes_a_chunk_of_followers_alone_as_they_come_due():
    now = time.time()
    controllers, layout, beta, payloads = _host_and_payloads(3.0, now, seed=1)
    host = AgentHost(controllers, stale_after=0.04)
    expected = _expected(controllers, beta, 3.0)
    got = {}
    for f, data in zip(layout.followers, payloads, strict=True):
        assert host.offer(f, data)
        commands, _ = host.compute(now)  # a chunk of one follower
        assert [g for g, _, _ in commands] == [f]
        got.update({g: CommandSample.decode(d).u for g, _, d in commands})
    assert sorted(got) == sorted(expected)
    for f, u in got.items():
        np.testing.assert_allclose(u, expected[f], atol=1e-12)


def test_a_host_ignores_repeated_and_older_ticks_and_takes_a_newer_one():
    now = time.time()
    controllers, layout, _, first = _host_and_payloads(2.0, now)
    *_, older = _host_and_payloads(1.0, now)
    *_, newer = _host_and_payloads(2.5, now)
    host = AgentHost(controllers, stale_after=0.04)
    rows = list(zip(layout.followers, first, older, newer, strict=True))
    assert sum(host.offer(f, a) for f, a, _, _ in rows) == len(controllers)
    host.compute(now)
    assert sum(host.offer(f, a) for f, a, _, _ in rows) == 0  # duplicate delivery of tick 2.0
    assert sum(host.offer(f, b) for f, _, b, _ in rows) == 0  # an older tick
    assert host.offer(3, rows[0][3])  # tick 2.5 of follower 3
    commands, _ = host.compute(now)
    assert [(f, t) for f, t, _ in commands] == [(3, 2.5)]


def test_a_host_counts_and_drops_bad_payloads_and_a_bad_bearing_costs_only_its_follower():
    now = time.time()
    controllers, layout, beta, payloads = _host_and_payloads(2.0, now)
    host = AgentHost(controllers, stale_after=0.04)
    assert not host.offer(3, payloads[0][:-8])  # truncated
    assert not host.offer(4, payloads[0])  # follower 3's bearings on follower 4's key
    bad = beta[layout.rows_of(2)].copy()
    bad[0] = (2.0, 0.0)  # not a unit vector
    payloads[2] = Bearings(layout.followers[2], layout.neighbours[2], bad, 2.0, now).encode()
    for f, data in zip(layout.followers, payloads, strict=True):
        host.offer(f, data)
    commands, _ = host.compute(now)
    assert sorted(f for f, _, _ in commands) == [
        f for f in layout.followers if f != layout.followers[2]
    ]
    assert host.bad_samples == 3


def _rows(m, tick: int, seed: int = 1) -> BearingRows:
    geo = m.geometry()
    pairs, _ = formation.follower_edges(geo.edges, geo.n_leaders)
    p = geo.p_star + np.random.default_rng(seed).normal(scale=0.5, size=geo.p_star.shape)
    beta = formation.bearings(p, pairs)
    return BearingRows(beta, np.full(len(pairs), float(tick)), 3.0 + tick, float(tick))


def test_embedded_controllers_put_the_laws_commands_on_the_bus_for_an_observer():
    m = mission_on_port(free_tcp_port(), "test/embedded")
    bus = BusControllers(m)
    watcher = open_session(m.with_endpoints(listen=[], connect=m.bus.zenoh.listen).bus)
    seen: dict[int, CommandSample] = {}
    lock = threading.Lock()

    def on_command(sample) -> None:
        with lock:
            cmd = CommandSample.decode(sample.payload.to_bytes())
            seen[cmd.i] = cmd

    sub = watcher.declare_subscriber(Keys(m.bus.prefix).all_cmds(), on_command)
    try:
        deadline = time.monotonic() + 10
        tick = 0
        while time.monotonic() < deadline:
            tick += 1
            rows = _rows(m, tick)
            bus.publish(rows)
            time.sleep(0.02)
            with lock:
                if len(seen) == 4 and all(c.t == rows.t for c in seen.values()):
                    break
        got = bus.commands()
    finally:
        sub.undeclare()
        watcher.close()
        bus.close()
    direct = {c.follower: c for c in make_controllers(m)}
    for k, b in enumerate(bus.layout.split(rows)):
        want = direct[b.follower].command(b).velocity
        np.testing.assert_allclose(got.u[k], want)
        np.testing.assert_allclose(seen[b.follower].u, want)
    np.testing.assert_array_equal(got.stamp, float(tick))


WAIT = 2.0  # s: the longest the bus may wait for its agents in this test
ANSWER_DELAY = 0.05  # s: how long the agent takes to answer


def test_a_distributed_bus_waits_for_every_agents_answer_without_blocking_the_loop():
    m = mission_on_port(free_tcp_port(), "test/distributed")
    bus = BusControllers(m, distributed=True)  # listens: the agent's session connects to it
    session = open_session(m.with_endpoints(listen=[], connect=m.bus.zenoh.listen).bus)
    keys = Keys(m.bus.prefix)
    host = AgentHost(make_controllers(m), stale_after=1.0)
    pubs = {f: session.declare_publisher(keys.cmd(f)) for f in host.followers}
    dispatch = AgentDispatch(
        host, lambda f, _t, payload: pubs[f].put(payload), chunk=len(host.followers)
    )

    def answer_later(sample: Any) -> None:
        # The agent answers ANSWER_DELAY s after the bearings: a wait that lasts, during which
        # the loop must keep running.
        args = (keys.last_id(str(sample.key_expr)), sample.payload.to_bytes())
        threading.Timer(ANSWER_DELAY, dispatch.on_bearings, args=args).start()

    sub = session.declare_subscriber(keys.all_bearings(), answer_later)

    async def scenario() -> tuple[int, float, BearingRows]:
        ticks = 0

        async def ticker() -> None:  # the loop keeps running while the bus waits
            nonlocal ticks
            while True:
                ticks += 1
                await asyncio.sleep(0.001)

        task = asyncio.create_task(ticker())
        rows = _rows(m, 1)
        for tick in range(1, 40):  # the agent's subscription takes a moment to be matched
            rows = _rows(m, tick)
            bus.publish(rows)
            start = time.perf_counter()
            await bus.wait(timeout=WAIT)
            waited = time.perf_counter() - start
            # Done once a tick's answers all came in before the timeout (the first ticks may
            # go unanswered while the agent's subscription is matched).
            if (bus.commands().stamp == float(tick)).all() and waited < WAIT:
                break
        task.cancel()
        return ticks, waited, rows

    try:
        ticks, waited, rows = asyncio.run(scenario())
        got = bus.commands()
    finally:
        bus.close()
        sub.undeclare()
        for pub in pubs.values():
            pub.undeclare()
        session.close()
    # It woke on the answers, not at the timeout (generous: a busy host answers late), and the
    # loop ran on while it waited (a 1 ms ticker through at least ANSWER_DELAY of waiting).
    assert (got.stamp == rows.stamp[0]).all() and ANSWER_DELAY <= waited < WAIT
    assert ticks > 10, ticks
    direct = {c.follower: c for c in make_controllers(m)}
    for k, b in enumerate(bus.layout.split(rows)):
        np.testing.assert_allclose(got.u[k], direct[b.follower].command(b).velocity)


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
