"""Followers' controllers on the bus, in any process: ``gcs-bearing agent MISSION --id IDS``.

:class:`AgentHost` is the sans-IO part: it hosts one or more followers' controllers, is
offered ``<prefix>/bearings/<i>`` payloads, and gives back the ``<prefix>/cmd/<i>``
payload of every follower whose bearings of a new tick arrived, none older than two
control periods. A controller knows its own id, its neighbours, their target bearings
β*_ij and its law; it never sees a position. Payloads are filed on zenoh's receive
thread; the laws of every follower that came due are evaluated together in one
vectorised call (:class:`~gcs_bearing.control.follower.BatchedControllers`).

:func:`run_agent` is the process: one zenoh session, one subscription for all hosted
followers' bearings, a publisher per command key and a status heartbeat 4 times a second.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from gcs_bearing.bus.controllers import STATUS_PERIOD
from gcs_bearing.bus.payloads import Bearings, BusPayloadError, CommandEncoder, StatusSample
from gcs_bearing.bus.session import Keys, open_session
from gcs_bearing.control.follower import BatchedControllers, FollowerController, make_controllers
from gcs_bearing.exit_codes import EXIT_DONE
from gcs_bearing.mission import Mission

__all__ = ["AgentDispatch", "AgentHost", "StaleBearing", "run_agent"]

log = logging.getLogger("gcs_bearing.bus.agent")

#: Seconds (wall) a host of many followers waits for more to come due before computing
#: fewer than a chunk.
STRAGGLER_WAIT = 0.0005


@dataclass(frozen=True, slots=True)
class StaleBearing:
    """Bearings a controller refused: too old to compute from."""

    follower: int
    age: float  # wall seconds
    limit: float

    def __str__(self) -> str:
        return (
            f"agent {self.follower}: bearings are {self.age * 1e3:.0f} ms old (limit "
            f"{self.limit * 1e3:.0f} ms, two control periods); not computing from them"
        )


class AgentHost:
    """Several followers' controllers in one process (sans-IO, thread-safe).

    :meth:`offer` files a follower's bearings payload (validated: schema, follower and
    neighbours, finite unit vectors, a tick newer than the last); :meth:`compute` evaluates
    every follower that came due since and returns their command payloads, refusing those
    whose bearings are older than ``stale_after`` (wall s).
    """

    def __init__(self, controllers: Sequence[FollowerController], stale_after: float) -> None:
        self.batch = BatchedControllers(controllers)
        layout = self.batch.layout
        self.followers = list(layout.followers)
        self.stale_after = float(stale_after)
        self._index = {f: k for k, f in enumerate(self.followers)}
        self._neighbours = list(layout.neighbours)
        self._commands = CommandEncoder(self.followers, self.batch.beta_star.shape[1])
        self._held: dict[int, Bearings] = {}  # follower index -> its due bearings
        self._last_t = [-np.inf] * len(self.followers)
        self._lock = threading.Lock()
        self.refused: dict[int, list[StaleBearing]] = {f: [] for f in self.followers}
        self.computed = dict.fromkeys(self.followers, 0)
        self.bad_samples = 0

    def count_bad_sample(self) -> None:
        """A sample this host cannot even attribute to a follower (a malformed key)."""
        with self._lock:
            self.bad_samples += 1

    @property
    def pending(self) -> int:
        """Followers due and not computed yet."""
        return len(self._held)

    def offer(self, follower: int, data: bytes) -> bool:
        """A payload received on ``bearings/<follower>``; True when that follower just came due."""
        k = self._index.get(follower)
        try:
            bearings = Bearings.decode(data)
        except BusPayloadError:
            bearings = None
        if (
            k is None
            or bearings is None
            or bearings.i != follower
            or bearings.neighbours != self._neighbours[k]
            or bearings.beta.shape[1] != self.batch.beta_star.shape[1]
        ):
            with self._lock:
                self.bad_samples += 1
            return False
        with self._lock:
            if bearings.t <= self._last_t[k]:
                return False  # an older tick, or one already computed (duplicate delivery)
            self._last_t[k] = bearings.t
            self._held[k] = bearings
            return True

    def compute(self, now_wall: float) -> tuple[list[tuple[int, float, bytes]], list[StaleBearing]]:
        """``(follower, t, command payload)`` of every follower due since the last call, and
        the refusals."""
        with self._lock:
            held, self._held = self._held, {}
        refusals: list[StaleBearing] = []
        by_t: dict[float, list[int]] = {}
        for k, b in held.items():
            age = now_wall - b.wall
            if age > self.stale_after:
                refusal = StaleBearing(self.followers[k], age, self.stale_after)
                refusals.append(refusal)
                self.refused[self.followers[k]].append(refusal)
                del self.refused[self.followers[k]][:-16]
            else:
                by_t.setdefault(b.t, []).append(k)
        out: list[tuple[int, float, bytes]] = []
        wall = time.time()
        for t, ks in by_t.items():
            ks.sort()
            beta = np.concatenate([held[k].beta for k in ks])
            u = (
                self.batch.rows(beta, t)
                if len(ks) == len(self.followers)
                else self.batch.subset(beta, ks, t)
            )
            full = np.zeros((len(self.followers), beta.shape[1]))
            full[ks] = u
            payloads = self._commands.encode(full, t, wall)
            for k in ks:
                self.computed[self.followers[k]] += 1
                out.append((self.followers[k], t, payloads[k]))
        return out, refusals


class AgentDispatch:
    """What a process does with an :class:`AgentHost` between zenoh and the commands it puts.

    :meth:`on_bearings` (on zenoh's receive thread) offers each payload; once ``chunk``
    followers are due (at once for a host of one) it computes them there and hands each
    command payload to ``publish(follower, t, payload)``. Fewer than a chunk are left for
    :meth:`flush_stragglers`, which a second thread calls when :attr:`straggling` is set.
    """

    def __init__(
        self, host: AgentHost, publish: Callable[[int, float, bytes], None], chunk: int = 64
    ) -> None:
        self.host = host
        self.publish = publish
        self.chunk = max(1, min(int(chunk), len(host.followers)))
        self.straggling = threading.Event()

    def on_bearings(self, follower: int, data: bytes) -> None:
        if self.host.offer(follower, data):
            if self.host.pending >= self.chunk:
                self.flush()
            else:
                self.straggling.set()

    def flush(self) -> None:
        commands, refusals = self.host.compute(time.time())
        for refusal in refusals:
            log.warning("%s", refusal)
        for follower, t, payload in commands:
            self.publish(follower, t, payload)

    def flush_stragglers(self) -> None:
        """Wait a moment for more followers to come due, then compute whatever is due."""
        time.sleep(STRAGGLER_WAIT)
        self.straggling.clear()
        self.flush()


def _controllers_for(mission: Mission, agent_ids: Sequence[int]) -> list[FollowerController]:
    controllers = {c.follower: c for c in make_controllers(mission)}
    for agent_id in agent_ids:
        if agent_id not in controllers:
            roles = {a.id: a.role for a in mission.agents}
            why = (
                f"agent {agent_id} is a {roles[agent_id]}"
                if agent_id in roles
                else f"no agent {agent_id} in the mission"
            )
            raise ValueError(
                f"{why}; `agent` runs followers' controllers "
                f"(followers: {', '.join(map(str, controllers))})"
            )
    return [controllers[i] for i in agent_ids]


async def _agent_main(
    mission: Mission, agent_ids: Sequence[int], speed: float, stop: asyncio.Event
) -> int:
    host = AgentHost(_controllers_for(mission, agent_ids), 2.0 / (mission.control.rate_hz * speed))
    keys = Keys(mission.bus.prefix)
    session = open_session(
        mission.bus,
        role="agent",
        followers=[a.id for a in mission.agents if a.role == "follower"],
        agent_ids=agent_ids,
    )
    cmd_pubs = {i: session.declare_publisher(keys.cmd(i)) for i in agent_ids}
    last_t = dict.fromkeys(agent_ids, 0.0)

    def publish(follower: int, t: float, payload: bytes) -> None:
        cmd_pubs[follower].put(payload)
        last_t[follower] = t

    dispatch = AgentDispatch(host, publish)
    done = threading.Event()

    def compute_loop() -> None:
        while not done.is_set():
            if dispatch.straggling.wait(0.1):
                dispatch.flush_stragglers()

    worker = threading.Thread(target=compute_loop, name="agent-laws", daemon=True)
    worker.start()
    hosted = frozenset(agent_ids)
    last_id = keys.last_id

    def on_sample(sample: object) -> None:
        try:
            follower = last_id(str(sample.key_expr))  # type: ignore[attr-defined]
        except ValueError:
            host.count_bad_sample()
            return
        if follower in hosted:
            dispatch.on_bearings(follower, sample.payload.to_bytes())  # type: ignore[attr-defined]

    # One subscription for every hosted follower: zenoh runs each subscription's callbacks on
    # a thread of its own, and many threads would contend for the GIL.
    key = keys.bearings(agent_ids[0]) if len(agent_ids) == 1 else keys.all_bearings()
    subs = [session.declare_subscriber(key, on_sample)]
    for i in agent_ids:
        log.info("agent %d: listening on %s, commands on %s", i, keys.bearings(i), keys.cmd(i))
    seq = 0
    refusals_seen = dict.fromkeys(agent_ids, 0)
    state = dict.fromkeys(agent_ids, "ready")
    try:
        while not stop.is_set():
            now = time.time()
            for i in agent_ids:
                note = ""
                refused = host.refused[i]
                if len(refused) != refusals_seen[i]:
                    refusals_seen[i] = len(refused)
                    note = str(refused[-1]) if refused else ""
                    state[i] = "stale"
                elif host.computed[i]:
                    state[i] = "ready"
                session.put(
                    keys.status(i), StatusSample(i, state[i], last_t[i], now, seq, note).encode()
                )
            seq += 1
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), STATUS_PERIOD)
        now = time.time()
        for i in agent_ids:
            session.put(keys.status(i), StatusSample(i, "stopping", last_t[i], now, seq).encode())
    finally:
        done.set()
        worker.join(timeout=1.0)
        for sub in subs:
            sub.undeclare()
        for pub in cmd_pubs.values():
            pub.undeclare()
        session.close()
    for i in agent_ids:
        log.info(
            "agent %d: stopped after %d commands (%d refusals)",
            i,
            host.computed[i],
            len(host.refused[i]),
        )
    if host.bad_samples:
        log.warning(
            "agents %s: %d malformed or foreign bearings payloads dropped",
            ",".join(map(str, agent_ids)),
            host.bad_samples,
        )
    return EXIT_DONE


def run_agent(mission: Mission, agent_ids: int | Sequence[int], *, speed: float = 1.0) -> int:
    """Run these followers' controllers until SIGINT/SIGTERM; returns the exit code."""
    ids = [agent_ids] if isinstance(agent_ids, int) else sorted({int(i) for i in agent_ids})

    async def main() -> int:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        return await _agent_main(mission, ids, speed, stop)

    return asyncio.run(main())
