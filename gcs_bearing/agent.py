"""Followers' controllers on the zenoh bus: one per follower, in any process.

Two sides of one bus (keys in :mod:`gcs_bearing.bus`):

- :class:`AgentCore` is follower i's controller, sans-IO: it is offered bearing
  samples ``<prefix>/bearing/i/<j>`` and returns the command for
  ``<prefix>/cmd/i`` once it holds a bearing of every neighbour from the same
  tick, none older than two control periods. It knows its own id, its
  neighbours, their target bearings β*_ij and its law; it never sees a position.
- :class:`BusControllers` is the coordinator's :class:`~gcs_bearing.coordinator.ControllerBus`:
  it publishes every β_ij and reads back every follower's command. Embedded
  (the default) it also hosts one :class:`AgentCore` per follower on the same
  zenoh session, each behind its own wildcard subscription — exactly the path a
  distributed ``gcs-bearing agent`` takes, so every run exercises it.

:func:`run_agent` is the ``gcs-bearing agent MISSION --id I`` process.
"""

from __future__ import annotations

import asyncio
import logging
import signal
import threading
import time
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from gcs_bearing.bus import (
    BearingBatch,
    BearingSample,
    BusPayloadError,
    CommandBatch,
    CommandSample,
    Inbox,
    Keys,
    StatusSample,
    open_session,
)
from gcs_bearing.coordinator import (
    BoundMemo,
    Command,
    FollowerBearings,
    FollowerController,
    make_controllers,
)
from gcs_bearing.mission import Mission

__all__ = ["AgentCore", "StaleBearing", "BatchedControllers", "BusControllers", "AgentNotReady", "run_agent",
           "STATUS_PERIOD"]

log = logging.getLogger("gcs_bearing.agent")

#: Seconds (wall) between status heartbeats of an agent.
STATUS_PERIOD = 0.25


@dataclass(frozen=True, slots=True)
class StaleBearing:
    """A bearing the controller refused: too old to compute from."""

    follower: int
    neighbour: int
    age: float  # wall seconds
    limit: float

    def __str__(self) -> str:
        return (f"agent {self.follower}: bearing from {self.neighbour} is {self.age * 1e3:.0f} ms old "
                f"(limit {self.limit * 1e3:.0f} ms, two control periods); not computing from it")


class AgentCore:
    """Follower i's controller between bus samples and a command (sans-IO, thread-safe).

    ``stale_after`` is the age limit in wall seconds: two control periods
    (divided by the clock ``speed`` of a sped-up simulation).
    """

    def __init__(self, controller: FollowerController, stale_after: float) -> None:
        self.controller = controller
        self.follower = controller.follower
        self.neighbours = controller.neighbours
        self.stale_after = float(stale_after)
        self._slot = {j: k for k, j in enumerate(self.neighbours)}
        self._latest: dict[int, BearingSample] = {}
        self._last_t: float | None = None
        self._lock = threading.Lock()
        self.refused: list[StaleBearing] = []
        self.bad_samples = 0
        self.computed = 0

    def offer(self, sample: BearingSample, now_wall: float) -> CommandSample | StaleBearing | None:
        """Take one bearing; return a command when a full, fresh set of one tick is here.

        Returns a :class:`StaleBearing` when the set is complete but some bearing is
        older than ``stale_after`` (the refusal is also kept in ``refused``).
        """
        if sample.i != self.follower or sample.j not in self._slot:
            self.bad_samples += 1
            return None
        with self._lock:
            self._latest[sample.j] = sample
            if len(self._latest) < len(self.neighbours):
                return None
            t = sample.t
            if any(b.t != t for b in self._latest.values()):
                return None  # the tick is not complete yet
            if self._last_t is not None and t <= self._last_t:
                return None  # duplicate delivery
            self._last_t = t
            oldest = min(self._latest.values(), key=lambda b: b.wall)
            age = now_wall - oldest.wall
            if age > self.stale_after:
                refusal = StaleBearing(self.follower, oldest.j, age, self.stale_after)
                self.refused.append(refusal)
                del self.refused[:-16]
                return refusal
            beta = np.array([self._latest[j].beta for j in self.neighbours])
        cmd = self.controller.command(FollowerBearings(self.follower, self.neighbours, beta, t, oldest.wall))
        self.computed += 1
        return CommandSample(self.follower, tuple(float(x) for x in cmd.velocity), t, time.time(), t)


class BatchedControllers:
    """Every embedded follower's controller evaluated in one vectorised call.

    Each follower's law (9)/(37)/(51)/baseline is a sum over its own edges only
    (protocols.py), so stacking all followers' rows ``(E, d)`` with their owner index
    and evaluating the law once gives, row for row, what each
    :class:`FollowerController` computes alone (the tests check it): the controllers
    still see nothing but their own bearings β_ij and their own β*_ij, only the
    Python per-follower overhead (~50 µs each per tick) is gone.
    """

    def __init__(self, controllers: Sequence[FollowerController]) -> None:
        self.controllers = list(controllers)
        self.layout = [(c.follower, c.neighbours) for c in self.controllers]
        self.followers = np.array([c.follower for c in self.controllers], dtype=np.int64)
        rows = [c.beta_star for c in self.controllers]
        self.beta_star = np.concatenate(rows) if rows else np.zeros((0, 1))
        self.owner = np.concatenate([np.full(len(c.neighbours), k, dtype=np.intp)
                                     for k, c in enumerate(self.controllers)]) if rows else np.zeros(0, np.intp)
        self.ij = np.array([(c.follower, j) for c in self.controllers for j in c.neighbours],
                           dtype=np.int64).reshape(-1, 2)
        self.law = self.controllers[0].law if self.controllers else None
        self._bound = BoundMemo(self.law) if self.law is not None else None

    def commands(self, bearings: Sequence[FollowerBearings]) -> np.ndarray:
        """u ``(N_f, d)`` for ``bearings`` laid out as :attr:`layout` (one row block per follower)."""
        if [(b.follower, b.neighbours) for b in bearings] != self.layout:
            # Not the layout this batch was built for: each controller on its own (it checks its rows).
            by_id = {c.follower: c for c in self.controllers}
            return np.array([by_id[b.follower].command(b).velocity for b in bearings])
        assert self.law is not None and self._bound is not None
        t = bearings[0].t
        beta = np.concatenate([b.beta for b in bearings])
        law = self.law.with_bound_value(self._bound(t))
        return law(beta, self.beta_star, self.owner, len(self.controllers), t)


def bearing_handler(core: AgentCore, publish: Callable[[CommandSample], None]) -> Callable[[object], None]:
    """The zenoh callback of one follower's controller: decode, offer, publish or refuse."""

    def on_sample(sample: object) -> None:
        try:
            bearing = BearingSample.decode(sample.payload.to_bytes())  # type: ignore[attr-defined]
        except BusPayloadError:
            core.bad_samples += 1
            return
        out = core.offer(bearing, time.time())
        if isinstance(out, CommandSample):
            publish(out)
        elif isinstance(out, StaleBearing):
            log.warning("%s", out)

    return on_sample


class AgentNotReady(RuntimeError):
    """Distributed mode: a follower's agent did not announce itself on the bus."""


class BusControllers:
    """The coordinator's side of the bus (a ``ControllerBus``), embedded or distributed.

    ``publish`` puts each β_ij on ``<prefix>/bearing/<i>/<j>``; ``commands``
    returns the latest command each follower's agent put on ``<prefix>/cmd/<i>``,
    stamped with the coordinator-clock time of the bearings it was computed
    from (so a command computed from old bearings looks old to the tick loop).
    """

    def __init__(self, mission: Mission, *, distributed: bool = False, speed: float = 1.0,
                 answer_timeout: float | None = None, batched: bool | None = None,
                 followers: Collection[int] | None = None) -> None:
        """``followers``: the followers this coordinator flies (``run --owns``; default all)."""
        self.mission = mission
        self.keys = Keys(mission.bus.prefix)
        self.distributed = distributed
        # Embedded controllers default to one vectorised evaluation per tick (BatchedControllers):
        # every bearing and every command still goes on the bus, but no per-follower
        # subscription callback competes with the tick loop for the GIL.
        # ``batched=False`` hosts one AgentCore per follower behind its own subscription.
        self.batched = (not distributed) if batched is None else bool(batched)
        if distributed and self.batched:
            raise ValueError("batched controllers run embedded; a distributed run has one agent per follower")
        self.speed = float(speed)
        owned = None if followers is None else {int(f) for f in followers}
        self.followers = [a.id for a in mission.followers if owned is None or a.id in owned]
        self.session = open_session(mission.bus)
        # Commands arrive on zenoh's threads; ``commands()`` waits for the current
        # tick's answers on this condition (the laws take microseconds, so the
        # wait is about one bus round trip, bounded by ``answer_timeout``).
        self._cond = threading.Condition()
        self._arrivals = 0
        self.answer_timeout = (0.5 / (mission.control.rate_hz * self.speed)
                               if answer_timeout is None else float(answer_timeout))
        self._cmd_inbox = Inbox()
        self._status_inbox = Inbox()
        self._subs = [self.session.declare_subscriber(self.keys.all_status(), self._status_inbox.on_sample)]
        if not self.batched:
            self._subs.append(self.session.declare_subscriber(self.keys.all_cmds(), self._on_command))
        self._publishers: dict[tuple[int, int], object] = {}
        self._stamps: dict[int, dict[float, float]] = {i: {} for i in self.followers}
        self._latest: dict[int, Command] = {}
        self._awaited: dict[int, float] = {}  # follower -> stamp of the bearings last published
        self.status: dict[int, StatusSample] = {}
        self.status_arrived: dict[int, float] = {}
        self.bad_payloads = 0
        self.published = 0
        #: wall time each follower's latest command arrived (for latency figures)
        self.last_arrivals: dict[int, float] = {}
        self.cores: list[AgentCore] = []
        self.batch: BatchedControllers | None = None
        if self.batched:
            self.batch = BatchedControllers(self._controllers())
            d = mission.dimension
            # Declared publishers: a put on one costs a third of a session.put of the key string.
            self._bearing_pubs = [self.session.declare_publisher(self.keys.bearing(int(i), int(j)))
                                  for i, j in self.batch.ij]
            self._cmd_pubs = [self.session.declare_publisher(self.keys.cmd(int(i))) for i in self.batch.followers]
            # zenoh drops a put that no subscriber matches; the matching listeners tell us
            # which keys someone listens to, so the tick encodes and puts only those (a
            # subscriber that appears gets every sample from the listener's call on).
            self._observed: set[int] = set()  # indices into bearing pubs, then cmd pubs
            self._observed_lock = threading.Lock()
            self._listeners = [pub.declare_matching_listener(self._matching_callback(k))
                               for k, pub in enumerate((*self._bearing_pubs, *self._cmd_pubs))]
            self._bearing_batch = BearingBatch(self.batch.ij, d)
            self._cmd_batch = CommandBatch(self.batch.followers, d)
        elif not distributed:
            stale = 2.0 / (mission.control.rate_hz * self.speed)
            for controller in self._controllers():
                core = AgentCore(controller, stale)
                self.cores.append(core)
                self._subs.append(self.session.declare_subscriber(
                    self.keys.bearings_of(core.follower), self._agent_callback(core)))

    def _controllers(self) -> list[FollowerController]:
        mine = set(self.followers)
        return [c for c in make_controllers(self.mission) if c.follower in mine]

    def _on_command(self, sample: object) -> None:
        self._cmd_inbox.on_sample(sample)
        with self._cond:
            self._arrivals += 1
            self._cond.notify_all()

    def _agent_callback(self, core: AgentCore):  # noqa: ANN202 - a zenoh callback
        key = self.keys.cmd(core.follower)
        return bearing_handler(core, lambda cmd: self.session.put(key, cmd.encode()))

    # ------------------------------------------------------------------ ControllerBus

    def publish(self, bearings: Sequence[FollowerBearings], now: float) -> None:
        if self.batch is not None and bearings:
            self._publish_batched(bearings)
            return
        wall = time.time()
        for b in bearings:
            stamps = self._stamps.setdefault(b.follower, {})
            stamps[b.t] = b.stamp
            self._awaited[b.follower] = b.stamp
            if len(stamps) > 8:
                del stamps[min(stamps)]
            for k, j in enumerate(b.neighbours):
                sample = BearingSample(b.follower, j, tuple(float(x) for x in b.beta[k]), b.t, wall)
                self.session.put(self.keys.bearing(b.follower, j), sample.encode())
                self.published += 1

    def _matching_callback(self, index: int):  # noqa: ANN202 - a zenoh callback
        def on_status(status: object) -> None:
            with self._observed_lock:
                if status.matching:  # type: ignore[attr-defined]
                    self._observed.add(index)
                else:
                    self._observed.discard(index)

        return on_status

    def _publish_batched(self, bearings: Sequence[FollowerBearings]) -> None:
        """Embedded, batched: every β_ij on its key, the laws in one call, every u_i on ``cmd/<i>``."""
        assert self.batch is not None
        wall = time.time()
        t = bearings[0].t
        beta = np.concatenate([b.beta for b in bearings])
        put = self.session.put
        with self._observed_lock:
            observed = sorted(self._observed)
        n_b = len(self._bearing_pubs)
        if beta.shape[0] == n_b:
            if observed and observed[0] < n_b:
                payloads = self._bearing_batch.encode(beta, t, wall)
                pubs = self._bearing_pubs
                for k in observed:
                    if k >= n_b:
                        break
                    pubs[k].put(payloads[k])
        else:  # a layout the batch was not built for: sample by sample
            for b in bearings:
                for k, j in enumerate(b.neighbours):
                    put(self.keys.bearing(b.follower, j),
                        BearingSample(b.follower, j, tuple(float(x) for x in b.beta[k]), b.t, wall).encode())
        self.published += beta.shape[0]
        u = self.batch.commands(bearings)
        stamps = [b.stamp for b in bearings]
        latest = self._latest
        for b, row, stamp in zip(bearings, u, stamps, strict=True):
            latest[b.follower] = Command(b.follower, row, stamp)
        if len(bearings) == len(self._cmd_pubs) and observed and observed[-1] >= n_b:
            finite = np.isfinite(u).all(axis=1).tolist()
            payloads = self._cmd_batch.encode(u, t, t, wall)
            for k in observed:
                if k >= n_b and finite[k - n_b]:  # a command from an undefined bearing is never put
                    self._cmd_pubs[k - n_b].put(payloads[k - n_b])
        now_wall = time.time()
        for b in bearings:
            self.last_arrivals[b.follower] = now_wall

    def commands(self, now: float) -> Mapping[int, Command]:
        """The latest command of each follower, after waiting (≤ ``answer_timeout``) for this tick's."""
        if self.batch is not None:
            return self._latest  # computed by publish in this tick
        deadline = time.monotonic() + self.answer_timeout
        while True:
            with self._cond:
                seen = self._arrivals
            self._take_commands()
            if self._answered():
                break
            left = deadline - time.monotonic()
            if left <= 0:
                break
            with self._cond:
                if self._arrivals == seen:
                    self._cond.wait(left)
        return self._latest

    def _answered(self) -> bool:
        latest = self._latest
        return all(i in latest and latest[i].stamp == stamp for i, stamp in self._awaited.items())

    # ------------------------------------------------------------------ helpers for the shell

    def _take_commands(self) -> None:
        for key, (data, arrived) in self._cmd_inbox.drain().items():
            try:
                cmd = CommandSample.decode(data)
                follower = self.keys.last_id(key)
            except (BusPayloadError, ValueError):
                self.bad_payloads += 1
                continue
            if cmd.i != follower or follower not in self._stamps or len(cmd.u) != self.mission.dimension:
                self.bad_payloads += 1
                continue
            stamp = self._stamps[follower].get(cmd.basis_t, float("-inf"))
            self._latest[follower] = Command(follower, np.array(cmd.u), stamp)
            self.last_arrivals[follower] = arrived

    def agents_alive(self, within: float) -> dict[int, bool]:
        """Distributed mode: which followers' agents sent a status heartbeat in the last ``within`` s (wall)."""
        now = time.time()
        for key, (data, arrived) in self._status_inbox.drain().items():
            try:
                status = StatusSample.decode(data)
                agent = self.keys.last_id(key)
            except (BusPayloadError, ValueError):
                self.bad_payloads += 1
                continue
            if status.agent == agent:
                self.status[agent] = status
                self.status_arrived[agent] = arrived
        return {i: (now - self.status_arrived.get(i, float("-inf"))) <= within for i in self.followers}

    async def wait_for_agents(self, timeout: float) -> None:
        """Distributed mode: every follower's agent must be heard before anything moves."""
        deadline = time.monotonic() + timeout
        while True:
            alive = self.agents_alive(within=4 * STATUS_PERIOD + 1.0)
            missing = [i for i, ok in alive.items() if not ok]
            if not missing:
                return
            if time.monotonic() > deadline:
                raise AgentNotReady(
                    "no controller agent on the bus for follower(s) "
                    + ", ".join(str(i) for i in missing)
                    + f" (prefix {self.keys.prefix!r}); start `gcs-bearing agent MISSION --id I` for each"
                )
            await asyncio.sleep(0.05)

    def close(self) -> None:
        if self.batch is not None:
            for pub in (*self._listeners, *self._bearing_pubs, *self._cmd_pubs):
                try:
                    pub.undeclare()
                except Exception:  # noqa: BLE001 - closing anyway
                    pass
            self._listeners, self._bearing_pubs, self._cmd_pubs = [], [], []
        for sub in self._subs:
            try:
                sub.undeclare()  # type: ignore[attr-defined]
            except Exception:  # noqa: BLE001 - closing anyway
                pass
        self._subs.clear()
        self.session.close()


# --------------------------------------------------------------------------- the agent process


async def _agent_main(mission: Mission, agent_id: int, speed: float, stop: asyncio.Event) -> int:
    controllers = {c.follower: c for c in make_controllers(mission)}
    if agent_id not in controllers:
        roles = {a.id: a.role for a in mission.agents}
        why = f"agent {agent_id} is a {roles[agent_id]}" if agent_id in roles else f"no agent {agent_id} in the mission"
        raise ValueError(f"{why}; `agent` runs a follower's controller (followers: {', '.join(map(str, controllers))})")
    keys = Keys(mission.bus.prefix)
    core = AgentCore(controllers[agent_id], 2.0 / (mission.control.rate_hz * speed))
    session = open_session(mission.bus)
    seq = 0
    last_t = 0.0
    refusals = 0
    state = "ready"

    def publish(cmd: CommandSample) -> None:
        nonlocal last_t
        last_t = cmd.t
        session.put(keys.cmd(agent_id), cmd.encode())

    sub = session.declare_subscriber(keys.bearings_of(agent_id), bearing_handler(core, publish))
    log.info("agent %d: listening on %s, commands on %s", agent_id, keys.bearings_of(agent_id), keys.cmd(agent_id))
    try:
        while not stop.is_set():
            note = ""
            if len(core.refused) != refusals:
                refusals = len(core.refused)
                note = str(core.refused[-1])
                state = "stale"
            elif core.computed:
                state = "ready"
            session.put(keys.status(agent_id),
                        StatusSample(agent_id, state, last_t, time.time(), seq, note).encode())
            seq += 1
            try:
                await asyncio.wait_for(stop.wait(), STATUS_PERIOD)
            except TimeoutError:
                pass
        session.put(keys.status(agent_id), StatusSample(agent_id, "stopping", last_t, time.time(), seq).encode())
    finally:
        sub.undeclare()
        session.close()
    log.info("agent %d: stopped after %d commands (%d refusals, %d bad samples)",
             agent_id, core.computed, len(core.refused), core.bad_samples)
    return 0


def run_agent(mission: Mission, agent_id: int, *, speed: float = 1.0) -> int:
    """Run follower ``agent_id``'s controller until SIGINT/SIGTERM; returns the exit code."""

    async def main() -> int:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        return await _agent_main(mission, agent_id, speed, stop)

    return asyncio.run(main())
