"""The seam between the flight sequence and the controllers: rows out, commands back, over zenoh."""

from __future__ import annotations

import math
import socket
import time
from pathlib import Path

import numpy as np
import pytest

from gcs_bearing.bus.controllers import BusControllers
from gcs_bearing.bus.payloads import Bearings, CommandSample
from gcs_bearing.bus.session import Keys, open_session
from gcs_bearing.control import formation
from gcs_bearing.control.controllers import EmbeddedControllers
from gcs_bearing.control.follower import (
    BatchedControllers,
    BearingRows,
    FollowerLayout,
    make_controllers,
)
from gcs_bearing.fleet.actions import SendPosition, SendVelocities, SendVelocity, each_action
from gcs_bearing.fleet.daemon import Daemon
from gcs_bearing.fleet.sequence import Coordinator
from gcs_bearing.fleet.states import Phase
from gcs_bearing.fleet.views import VehicleView
from gcs_bearing.mission import Bus, ZenohConfig, load_mission

CASES = Path(__file__).resolve().parents[2] / "configs"


def _rows(mission, seed: int, t: float = 3.0) -> BearingRows:
    geo = mission.geometry()
    pairs, _ = formation.follower_edges(geo.edges, geo.n_leaders)
    rng = np.random.default_rng(seed)
    beta = formation.bearings(geo.p_star + rng.normal(scale=0.5, size=geo.p_star.shape), pairs)
    return BearingRows(beta, rng.uniform(9.0, 10.0, size=len(pairs)), t, 10.0)


@pytest.mark.parametrize("case", ["case1.yaml", "case2.yaml", "case3.yaml", "case4.yaml"])
def test_batched_controllers_give_each_followers_own_command(case):
    mission = load_mission(CASES / case)
    controllers = make_controllers(mission)
    batch = BatchedControllers(controllers)
    rows = _rows(mission, 5, t=2.5)
    got = batch.rows(rows.beta, rows.t)
    want = np.array(
        [c.command(b).velocity for c, b in zip(controllers, batch.layout.split(rows), strict=True)]
    )
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    assert all(math.isfinite(x) for x in got.ravel())
    assert batch.layout == FollowerLayout.of_mission(mission)


def test_the_embedded_bus_answers_each_follower_with_its_command_stamped_by_its_oldest_bearing():
    mission = load_mission(CASES / "case3.yaml").model_copy(
        update={"bus": Bus(prefix=f"test/rows{time.monotonic_ns()}")}
    )
    rows = _rows(mission, 8)
    bus = BusControllers(mission)
    try:
        bus.publish(rows)
        got = bus.commands()
    finally:
        bus.close()
    direct = EmbeddedControllers(make_controllers(mission))
    direct.publish(rows)
    want = direct.commands()
    np.testing.assert_array_equal(got.u, want.u)
    np.testing.assert_array_equal(got.stamp, want.stamp)
    np.testing.assert_array_equal(
        got.stamp,
        [min(rows.stamp[bus.layout.rows_of(k)]) for k in range(len(bus.layout.followers))],
    )


@pytest.mark.parametrize("remote", [False, True], ids=["same-session", "over-tcp"])
def test_the_embedded_bus_puts_every_followers_bearings_and_command_once_someone_listens(remote):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    prefix = f"test/embedded{time.monotonic_ns()}"
    listen = [f"tcp/127.0.0.1:{port}"] if remote else []
    mission = load_mission(CASES / "case3.yaml").model_copy(
        update={"bus": Bus(prefix=prefix, zenoh=ZenohConfig(listen=listen))}
    )
    bus = BusControllers(mission)
    watcher = (
        open_session(Bus(prefix=prefix, zenoh=ZenohConfig(connect=listen)))
        if remote
        else bus.session
    )
    keys = Keys(prefix)
    bearings: dict[str, Bearings] = {}
    commands: dict[str, CommandSample] = {}
    try:
        tick = 0.0

        def publish() -> None:
            nonlocal tick
            tick += 1.0
            rows = _rows(mission, 1, t=tick)
            bus.publish(BearingRows(rows.beta, np.full(len(rows.stamp), tick), tick, tick))

        publish()  # nobody listens yet: nothing is encoded or put
        assert bus.published == 0
        subs = [
            watcher.declare_subscriber(
                keys.all_bearings(),
                lambda s: bearings.__setitem__(
                    str(s.key_expr), Bearings.decode(s.payload.to_bytes())
                ),
            ),
            watcher.declare_subscriber(
                keys.all_cmds(),
                lambda s: commands.__setitem__(
                    str(s.key_expr), CommandSample.decode(s.payload.to_bytes())
                ),
            ),
        ]
        deadline = time.monotonic() + 5.0
        followers = bus.layout.followers
        while time.monotonic() < deadline and (
            len(bearings) < len(followers) or len(commands) < len(followers)
        ):
            publish()
            time.sleep(0.02)
        for sub in subs:
            sub.undeclare()
    finally:
        if remote:
            watcher.close()
        bus.close()
    assert set(bearings) == {keys.bearings(f) for f in followers}
    for k, f in enumerate(followers):
        assert bearings[keys.bearings(f)].neighbours == bus.layout.neighbours[k]
    assert set(commands) == {keys.cmd(f) for f in followers}
    assert all(len(c.u) == 2 and all(math.isfinite(x) for x in c.u) for c in commands.values())


class _Spy(EmbeddedControllers):
    def __init__(self, controllers):
        super().__init__(controllers)
        self.rows: list[BearingRows] = []

    def publish(self, rows):
        self.rows.append(rows)
        super().publish(rows)


def _forming(mission, bus, owned=None) -> tuple[Coordinator, dict[int, VehicleView]]:
    coord = Coordinator(mission, bus, owned=owned)
    coord.phase, coord.forming_since = Phase.FORMING, 0.0
    geo = mission.geometry()
    p = mission.to_enu(
        geo.p_star + np.random.default_rng(3).normal(scale=0.3, size=geo.p_star.shape)
    )
    views = {
        int(a): VehicleView(True, p[k], 1.0, "OFFBOARD", True, False, np.zeros(3))
        for k, a in enumerate(geo.ids)
    }
    return coord, views


def test_a_coordinator_owning_some_followers_hands_the_bus_only_their_rows_and_flies_only_them():
    mission = load_mission(CASES / "case3-mavlink.yaml")
    full, part = _Spy(make_controllers(mission)), _Spy(make_controllers(mission, followers={4, 6}))
    everyone, views = _forming(mission, full)
    some, _ = _forming(mission, part, owned={1, 4, 6})
    all_actions, some_actions = everyone.step(1.0, views), some.step(1.0, views)
    (rows_all,), (rows_some,) = full.rows, part.rows
    split_all = {b.follower: b for b in full.layout.split(rows_all)}
    for b in part.layout.split(rows_some):
        np.testing.assert_array_equal(b.beta, split_all[b.follower].beta)
        assert b.stamp == split_all[b.follower].stamp
    (velocities,) = [a for a in some_actions if isinstance(a, SendVelocities)]
    (velocities_all,) = [a for a in all_actions if isinstance(a, SendVelocities)]
    assert velocities.agents == (4, 6)
    np.testing.assert_array_equal(velocities.velocity, velocities_all.velocity[[1, 3]])
    assert {a.agent for a in some_actions if hasattr(a, "agent")} <= {1, 4, 6}
    with pytest.raises(ValueError, match="bus serves followers"):
        Coordinator(mission, full, owned={1, 4, 6})


def test_a_velocity_batch_puts_the_same_bytes_on_every_link_as_one_action_per_vehicle():
    mission = load_mission(CASES / "case3-mavlink.yaml")
    batched, single = Daemon(mission), Daemon(mission)  # embedded controllers, no sockets
    rng = np.random.default_rng(7)
    for tick in range(3):
        now = 1.0 + 0.02 * tick
        v = rng.normal(0.0, 2.0, (4, 3))
        leader = SendPosition(1, np.array([9.0, 9.0, 10.0]))
        # Followers 3-5 in one batch and 6 on its own, as a mixed tick would carry them.
        batched._execute([leader, SendVelocities((3, 4, 5), v[:3]), SendVelocity(6, v[3])], now)
        single._execute([leader, *(SendVelocity(a, v[k]) for k, a in enumerate((3, 4, 5, 6)))], now)
        for agent in (1, 3, 4, 5, 6):
            assert (
                batched.links[agent].datagrams_to_send() == single.links[agent].datagrams_to_send()
            ), agent
    assert batched.stats.setpoints == single.stats.setpoints == 3 * 5
    each = each_action([SendVelocities((3, 4), v[:2]), leader])
    assert [type(a) for a in each] == [SendVelocity, SendVelocity, SendPosition]
    assert [a.agent for a in each] == [3, 4, 1] and np.array_equal(each[1].velocity, v[1])
