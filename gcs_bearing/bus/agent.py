"""Followers' controllers on the zenoh bus: one per follower, in any process.

Two sides of one bus (keys in :mod:`gcs_bearing.bus.payloads`):

- :class:`AgentGroup` is the controllers of one or more followers, sans-IO: it is
  offered bearing payloads from ``<prefix>/bearing/i/<j>`` and gives the command
  payload for ``<prefix>/cmd/i`` once it holds a bearing of every neighbour of i
  from the same tick, none older than two control periods. A follower's controller
  knows its own id, its neighbours, their target bearings β*_ij and its law; it
  never sees a position. :class:`AgentDispatch` is what a process does with a group
  between zenoh's callbacks and the puts.
- :class:`BusControllers` is the coordinator's :class:`~gcs_bearing.fleet.sequence.ControllerBus`:
  it publishes every β_ij and reads back every follower's command. Embedded
  (the default) it also hosts one group per follower on the same zenoh session,
  each behind its own wildcard subscription — exactly the path a distributed
  ``gcs-bearing agent --id I`` takes, so every run exercises it.

:func:`run_agent` is the ``gcs-bearing agent MISSION --id IDS`` process.
"""

from __future__ import annotations

import asyncio
import itertools
import logging
import math
import signal
import threading
import time
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from gcs_bearing.bus.payloads import (
    BearingBatch,
    BearingRows,
    BearingSample,
    BusPayloadError,
    CommandBatch,
    CommandSample,
    Inbox,
    Keys,
    StatusSample,
    open_session,
)
from gcs_bearing.fleet.sequence import (
    BoundMemo,
    Command,
    FollowerBearings,
    FollowerController,
    make_controllers,
)
from gcs_bearing.mission import Mission

__all__ = ["AgentDispatch", "AgentGroup", "StaleBearing", "BatchedControllers", "BusControllers", "AgentNotReady", "run_agent",
           "STATUS_PERIOD"]

log = logging.getLogger("gcs_bearing.bus.agent")

#: Seconds (wall) between status heartbeats of an agent.
STATUS_PERIOD = 0.25
#: Seconds an agents host waits for more followers to come due before computing fewer than a chunk.
STRAGGLER_WAIT = 0.0005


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
        for array in (self.beta_star, self.owner):
            array.setflags(write=False)  # fixed for the batch's life (edge_sum keeps its plan by it)
        self.law = self.controllers[0].law if self.controllers else None
        self._bound = BoundMemo(self.law) if self.law is not None else None

    def rows(self, beta: np.ndarray, t: float) -> np.ndarray:
        """u ``(N_f, d)`` for the stacked rows ``beta`` ``(E, d)`` of :attr:`layout`, at mission time ``t``."""
        assert self.law is not None and self._bound is not None
        law = self.law.with_bound_value(self._bound(t))
        return law(beta, self.beta_star, self.owner, len(self.controllers), t)

    def commands(self, bearings: Sequence[FollowerBearings]) -> np.ndarray:
        """u ``(N_f, d)`` for ``bearings`` laid out as :attr:`layout` (one row block per follower)."""
        if [(b.follower, b.neighbours) for b in bearings] != self.layout:
            # Not the layout this batch was built for: each controller on its own (it checks its rows).
            by_id = {c.follower: c for c in self.controllers}
            return np.array([by_id[b.follower].command(b).velocity for b in bearings])
        return self.rows(np.concatenate([b.beta for b in bearings]), bearings[0].t)


class AgentGroup:
    """Several followers' controllers in one process, evaluated together (sans-IO, thread-safe).

    ``gcs-bearing agent MISSION --id 2-151`` hosts one of these (``--id 3``, a group
    of one). Each follower computes from nothing but its own β_ij: its command is
    due once a bearing of every neighbour from one tick is here (a later tick
    replaces an unfinished one, a repeated or older tick is ignored), and refused
    when the oldest of them is older than ``stale_after``. For speed with many:
    :meth:`offer` only files a payload by its header; :meth:`compute` validates
    the β of every follower that came due since the last call in one array
    operation and evaluates the law once for all of them
    (:class:`BatchedControllers`' stacking, which the tests check row for row).
    A due follower with an invalid β (not finite, not unit) gets no command that
    tick, and the payload is counted in ``bad_samples``.
    """

    def __init__(self, controllers: Sequence[FollowerController], stale_after: float, d: int) -> None:
        if not controllers:
            raise ValueError("an agent group needs at least one follower")
        self.controllers = list(controllers)
        self.followers = [c.follower for c in self.controllers]
        self.stale_after = float(stale_after)
        self._index = {f: k for k, f in enumerate(self.followers)}
        self._degree = [len(c.neighbours) for c in self.controllers]
        self._start = [0, *itertools.accumulate(self._degree)]
        self._row = {(c.follower, j): self._start[k] + m
                     for k, c in enumerate(self.controllers) for m, j in enumerate(c.neighbours)}
        self._rows = BearingRows(d)
        self.beta_star = np.concatenate([c.beta_star for c in self.controllers])
        self._owner = np.repeat(np.arange(len(self.followers), dtype=np.intp), self._degree)
        self._rows_of = [np.arange(lo, hi) for lo, hi in itertools.pairwise(self._start)]
        self._commands = CommandBatch(np.array(self.followers), d)
        n_rows = len(self._row)
        self._raw: list[bytes] = [b""] * n_rows
        self._row_t = [-math.inf] * n_rows
        self._row_wall = [0.0] * n_rows
        self._tick = [-math.inf] * len(self.followers)  # the tick each follower is collecting
        self._have = [0] * len(self.followers)  # how many of its rows hold that tick
        self._last_t = [-math.inf] * len(self.followers)  # the last tick it came due
        self._due: list[int] = []
        self.law = self.controllers[0].law
        self._bound = BoundMemo(self.law)
        self._lock = threading.Lock()
        self.refused: dict[int, list[StaleBearing]] = {f: [] for f in self.followers}
        self.computed = dict.fromkeys(self.followers, 0)
        self.bad_samples = 0

    @property
    def pending(self) -> int:
        """Followers due and not computed yet."""
        return len(self._due)

    def offer(self, follower: int, data: bytes) -> bool:
        """One payload received on ``bearing/<follower>/*``; True when that follower just came due."""
        try:
            i, j, t, wall = self._rows.header(data)
        except BusPayloadError:
            self.bad_samples += 1
            return False
        row = self._row.get((i, j)) if i == follower else None
        if row is None:
            self.bad_samples += 1
            return False
        k = self._index[i]
        with self._lock:
            if t < self._tick[k] or t <= self._last_t[k]:
                return False  # an older tick, or one already computed (duplicate delivery)
            if t != self._tick[k]:
                self._tick[k], self._have[k] = t, 0
            if self._row_t[row] != t:
                self._row_t[row] = t
                self._have[k] += 1
            self._raw[row] = data
            self._row_wall[row] = wall
            if self._have[k] < self._degree[k]:
                return False
            self._last_t[k] = t
            self._due.append(k)
            return True

    def compute(self, now_wall: float) -> tuple[list[tuple[int, float, bytes]], list[StaleBearing]]:
        """``(follower, t, command payload)`` of every follower due since the last call, and the refusals."""
        refusals: list[StaleBearing] = []
        by_t: dict[float, list[int]] = {}
        with self._lock:
            due, self._due = self._due, []
            if not due:
                return [], refusals
            for k in due:
                lo, hi = self._start[k], self._start[k + 1]
                walls = self._row_wall[lo:hi]
                oldest = min(range(hi - lo), key=walls.__getitem__)
                age = now_wall - walls[oldest]
                if age > self.stale_after:
                    f = self.followers[k]
                    refusal = StaleBearing(f, self.controllers[k].neighbours[oldest], age, self.stale_after)
                    refusals.append(refusal)
                    self.refused[f].append(refusal)
                    del self.refused[f][:-16]
                else:
                    by_t.setdefault(self._tick[k], []).append(k)
            everyone = len(by_t) == 1 and len(due) == len(self.followers) and not refusals
            blocks = {t: (ks, list(self._raw) if everyone
                          else [p for k in ks for p in self._raw[self._start[k]:self._start[k + 1]]])
                      for t, ks in by_t.items()}
        out: list[tuple[int, float, bytes]] = []
        wall = time.time()
        for t, (ks, payloads) in blocks.items():
            beta, ok = self._rows.values(payloads)
            if everyone:
                ks, rows, owner = list(range(len(self.followers))), slice(None), self._owner
            else:
                rows = np.concatenate([self._rows_of[k] for k in ks])
                owner = np.repeat(np.arange(len(ks), dtype=np.intp), [self._degree[k] for k in ks])
            # (9)/(37)/(51)/baseline: each follower's sum over its own rows only.
            u = self.law.with_bound_value(self._bound(t))(beta, self.beta_star[rows], owner, len(ks), t)
            valid = np.ones(len(ks), dtype=bool)
            if not ok.all():
                np.logical_and.at(valid, owner, ok)
                self.bad_samples += int((~ok).sum())
            full = np.zeros((len(self.followers), beta.shape[1]))
            full[ks] = u
            encoded = self._commands.encode(full, t, t, wall)
            for k, good in zip(ks, valid.tolist(), strict=True):
                if good:
                    self.computed[self.followers[k]] += 1
                    out.append((self.followers[k], t, encoded[k]))
        return out, refusals


class AgentDispatch:
    """What a process does with an :class:`AgentGroup` between zenoh and the commands it puts.

    :meth:`on_bearing` (on zenoh's receive thread) offers each payload; once ``chunk``
    followers are due (at once for a group of one) it computes them there and hands each
    command payload to ``publish(follower, t, payload)``. Fewer than a chunk are left for
    :meth:`flush_stragglers`, which a second thread calls when :attr:`straggling` is set.
    """

    def __init__(self, group: AgentGroup, publish: Callable[[int, float, bytes], None],
                 chunk: int = 64) -> None:
        self.group = group
        self.publish = publish
        self.chunk = max(1, min(int(chunk), len(group.followers)))
        self.straggling = threading.Event()

    def on_bearing(self, follower: int, data: bytes) -> None:
        if self.group.offer(follower, data):
            if self.group.pending >= self.chunk:
                self.flush()
            else:
                self.straggling.set()

    def listener(self, follower: int) -> Callable[[object], None]:
        """The zenoh callback of ``<prefix>/bearing/<follower>/*``."""
        on_bearing = self.on_bearing

        def on_sample(sample: object) -> None:
            on_bearing(follower, sample.payload.to_bytes())  # type: ignore[attr-defined]

        return on_sample

    def flush(self) -> None:
        commands, refusals = self.group.compute(time.time())
        for refusal in refusals:
            log.warning("%s", refusal)
        for follower, t, payload in commands:
            self.publish(follower, t, payload)

    def flush_stragglers(self) -> None:
        """Wait a moment for more followers to come due, then compute whatever is due."""
        time.sleep(STRAGGLER_WAIT)
        self.straggling.clear()
        self.flush()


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
        # ``batched=False`` hosts one AgentGroup per follower behind its own subscription.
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
        self._wake_at = 0  # _arrivals at which commands() wants to be woken
        self.answer_timeout = (0.5 / (mission.control.rate_hz * self.speed)
                               if answer_timeout is None else float(answer_timeout))
        self._cmd_inbox = Inbox()
        self._status_inbox = Inbox()
        self._subs = [self.session.declare_subscriber(self.keys.all_status(), self._status_inbox.on_sample)]
        if not self.batched:
            self._subs.append(self.session.declare_subscriber(self.keys.all_cmds(), self._on_command))
        self._stamps: dict[int, dict[float, float]] = {i: {} for i in self.followers}
        self._latest: dict[int, Command] = {}
        self._awaited: dict[int, float] = {}  # follower -> stamp of the bearings last published
        self.status: dict[int, StatusSample] = {}
        self.status_arrived: dict[int, float] = {}
        self.bad_payloads = 0
        self.published = 0
        #: wall time each follower's latest command arrived (for latency figures)
        self.last_arrivals: dict[int, float] = {}
        self.agents: list[AgentGroup] = []  # embedded, not batched: one group per follower
        self.batch: BatchedControllers | None = None
        self._rows: tuple[np.ndarray, np.ndarray] | None = None  # publish_rows' last (u, stamp)
        self._latest_stale = False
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
            self._row_starts = np.cumsum([0] + [len(nb) for _, nb in self.batch.layout[:-1]]).astype(np.intp)
        else:
            # Every β_ij of a tick encoded at once and put on its declared publisher:
            # at 300 followers (~1200 keys) that is ~1 µs a bearing instead of ~5.
            controllers = self._controllers()
            self._layout = [(c.follower, c.neighbours) for c in controllers]
            ij = np.array([(c.follower, j) for c in controllers for j in c.neighbours],
                          dtype=np.int64).reshape(-1, 2)
            self._bearing_batch = BearingBatch(ij, mission.dimension)
            self._bearing_pubs = [self.session.declare_publisher(self.keys.bearing(int(i), int(j)))
                                  for i, j in ij]
        if not self.batched and not distributed:
            # Exactly what a `gcs-bearing agent --id I` process does, in this process: each
            # follower's own group behind its own subscription, putting its own commands.
            stale = 2.0 / (mission.control.rate_hz * self.speed)
            session = self.session
            for controller in self._controllers():
                group = AgentGroup([controller], stale, mission.dimension)
                key = self.keys.cmd(controller.follower)
                dispatch = AgentDispatch(group, lambda _f, _t, payload, key=key: session.put(key, payload), 1)
                self.agents.append(group)
                self._subs.append(session.declare_subscriber(self.keys.bearings_of(controller.follower),
                                                             dispatch.listener(controller.follower)))

    def _controllers(self) -> list[FollowerController]:
        mine = set(self.followers)
        return [c for c in make_controllers(self.mission) if c.follower in mine]

    def _on_command(self, sample: object) -> None:
        self._cmd_inbox.on_sample(sample)
        with self._cond:
            self._arrivals += 1
            # Wake the tick loop once this tick's commands can all be here, not on each one
            # (at 300 followers, a wake-up per command was 300 GIL hand-offs a tick).
            if self._arrivals >= self._wake_at:
                self._cond.notify_all()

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
        if bearings and len(bearings) == len(self._layout) and len({b.t for b in bearings}) == 1 \
                and [(b.follower, b.neighbours) for b in bearings] == self._layout:
            beta = np.concatenate([b.beta for b in bearings])
            for pub, payload in zip(self._bearing_pubs, self._bearing_batch.encode(beta, bearings[0].t, wall),
                                    strict=True):
                pub.put(payload)
            self.published += beta.shape[0]
            return
        for b in bearings:  # a subset or another layout: sample by sample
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

    @property
    def row_layout(self) -> list[tuple[int, tuple[int, ...]]] | None:
        """Batched: the ``(follower, neighbours)`` blocks :meth:`publish_rows` takes, else None."""
        return None if self.batch is None else self.batch.layout

    def publish_rows(self, beta: np.ndarray, edge_stamp: np.ndarray, t: float, now: float
                     ) -> tuple[np.ndarray, np.ndarray]:
        """Batched, arrays in and out: the stacked β ``(E, d)`` of :attr:`row_layout` and their stamps
        ``(E,)``; returns every follower's u ``(N_f, d)`` and its stamp (its oldest bearing's) ``(N_f,)``.
        On the bus it is exactly :meth:`publish` of the same rows."""
        assert self.batch is not None
        stamp = np.minimum.reduceat(edge_stamp, self._row_starts) if beta.shape[0] else np.zeros(0)
        u = self._put_and_evaluate(beta, t, time.time(), lambda: self.batch.rows(beta, t))
        self._rows = (u, stamp)
        self._latest_stale = True
        return u, stamp

    def rehearse_rows(self, beta: np.ndarray, t: float) -> np.ndarray | None:
        """Batched: the u ``(N_f, d)`` :meth:`publish_rows` would compute, with nothing put on the
        bus and nothing kept (Coordinator.rehearse); None when not batched or not this layout."""
        if self.batch is None or beta.shape[0] != self.batch.owner.shape[0]:
            return None
        return self.batch.rows(beta, t)

    def _publish_batched(self, bearings: Sequence[FollowerBearings]) -> None:
        """Embedded, batched: every β_ij on its key, the laws in one call, every u_i on ``cmd/<i>``."""
        assert self.batch is not None
        wall = time.time()
        beta = np.concatenate([b.beta for b in bearings])
        u = self._put_and_evaluate(beta, bearings[0].t, wall, lambda: self.batch.commands(bearings),
                                   layout_ok=len(bearings) == len(self._cmd_pubs), bearings=bearings)
        self._rows = None
        latest = self._latest
        for b, row in zip(bearings, u, strict=True):
            latest[b.follower] = Command(b.follower, row, b.stamp)
        now_wall = time.time()
        for b in bearings:
            self.last_arrivals[b.follower] = now_wall

    def _put_and_evaluate(self, beta: np.ndarray, t: float, wall: float, evaluate: Callable[[], np.ndarray],
                          layout_ok: bool = True, bearings: Sequence[FollowerBearings] | None = None
                          ) -> np.ndarray:
        """Put every β_ij somebody listens to, evaluate the laws, put every u_i somebody listens to."""
        assert self.batch is not None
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
            for b in bearings or ():
                for k, j in enumerate(b.neighbours):
                    put(self.keys.bearing(b.follower, j),
                        BearingSample(b.follower, j, tuple(float(x) for x in b.beta[k]), b.t, wall).encode())
        self.published += beta.shape[0]
        u = evaluate()
        if layout_ok and observed and observed[-1] >= n_b:
            finite = np.isfinite(u).all(axis=1).tolist()
            payloads = self._cmd_batch.encode(u, t, t, wall)
            for k in observed:
                if k >= n_b and finite[k - n_b]:  # a command from an undefined bearing is never put
                    self._cmd_pubs[k - n_b].put(payloads[k - n_b])
        return u

    def commands(self, now: float) -> Mapping[int, Command]:
        """The latest command of each follower, after waiting (≤ ``answer_timeout``) for this tick's."""
        if self.batch is not None:
            if self._rows is not None and self._latest_stale:  # publish_rows left arrays: as Commands
                u, stamp = self._rows
                self._latest = {int(f): Command(int(f), row, float(st))
                                for f, row, st in zip(self.batch.followers, u, stamp, strict=True)}
                self._latest_stale = False
            return self._latest  # computed by publish in this tick
        deadline = time.monotonic() + self.answer_timeout
        while True:
            with self._cond:
                seen = self._arrivals  # what _take_commands below drains at least
            self._take_commands()
            missing = self._missing()
            if not missing:
                break
            left = deadline - time.monotonic()
            if left <= 0:
                break
            with self._cond:
                self._wake_at = seen + missing
                while self._arrivals < self._wake_at and left > 0:
                    self._cond.wait(left)
                    left = deadline - time.monotonic()
        return self._latest

    def _missing(self) -> int:
        """How many followers have not answered the bearings last published to them."""
        latest = self._latest
        return sum(1 for i, stamp in self._awaited.items() if i not in latest or latest[i].stamp != stamp)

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
        declared = (*self._bearing_pubs, *getattr(self, "_listeners", ()), *getattr(self, "_cmd_pubs", ()))
        for pub in declared:
            try:
                pub.undeclare()
            except Exception:  # noqa: BLE001 - closing anyway
                pass
        self._bearing_pubs = []
        if self.batch is not None:
            self._listeners, self._cmd_pubs = [], []
        for sub in self._subs:
            try:
                sub.undeclare()  # type: ignore[attr-defined]
            except Exception:  # noqa: BLE001 - closing anyway
                pass
        self._subs.clear()
        self.session.close()


# --------------------------------------------------------------------------- the agent process


async def _agent_main(mission: Mission, agent_ids: Sequence[int], speed: float, stop: asyncio.Event) -> int:
    controllers = {c.follower: c for c in make_controllers(mission)}
    for agent_id in agent_ids:
        if agent_id not in controllers:
            roles = {a.id: a.role for a in mission.agents}
            why = (f"agent {agent_id} is a {roles[agent_id]}" if agent_id in roles
                   else f"no agent {agent_id} in the mission")
            raise ValueError(f"{why}; `agent` runs followers' controllers "
                             f"(followers: {', '.join(map(str, controllers))})")
    keys = Keys(mission.bus.prefix)
    group = AgentGroup([controllers[i] for i in agent_ids], 2.0 / (mission.control.rate_hz * speed),
                       mission.dimension)
    session = open_session(mission.bus)
    cmd_pubs = {i: session.declare_publisher(keys.cmd(i)) for i in agent_ids}
    last_t = dict.fromkeys(agent_ids, 0.0)

    def publish(follower: int, t: float, payload: bytes) -> None:
        cmd_pubs[follower].put(payload)
        last_t[follower] = t

    # A host of many followers evaluates them in chunks on zenoh's receive thread, as soon
    # as a chunk (or the whole group) is due; the stragglers of a tick are left to a
    # second thread, which takes what is due a moment after the first of them came due.
    dispatch = AgentDispatch(group, publish)
    done = threading.Event()

    def compute_loop() -> None:
        while not done.is_set():
            if dispatch.straggling.wait(0.1):
                dispatch.flush_stragglers()

    worker = threading.Thread(target=compute_loop, name="agent-laws", daemon=True)
    worker.start()
    if len(agent_ids) == 1:
        subs = [session.declare_subscriber(keys.bearings_of(agent_ids[0]), dispatch.listener(agent_ids[0]))]
    else:
        # zenoh-python runs each subscription's callbacks on a Python thread of its own:
        # one subscription per hosted follower would be that many threads contending for
        # the GIL. A host of several followers has one subscription for all bearings and
        # skips those of followers it does not host.
        hosted = frozenset(agent_ids)
        follower_of = keys.follower_of_bearing

        def on_any(sample: object) -> None:
            try:
                follower = follower_of(str(sample.key_expr))  # type: ignore[attr-defined]
            except ValueError:
                group.bad_samples += 1
                return
            if follower in hosted:
                dispatch.on_bearing(follower, sample.payload.to_bytes())  # type: ignore[attr-defined]

        subs = [session.declare_subscriber(keys.all_bearings(), on_any)]
    for i in agent_ids:
        log.info("agent %d: listening on %s, commands on %s", i, keys.bearings_of(i), keys.cmd(i))
    seq = 0
    refusals_seen = dict.fromkeys(agent_ids, 0)
    state = dict.fromkeys(agent_ids, "ready")
    try:
        while not stop.is_set():
            now = time.time()
            for i in agent_ids:
                note = ""
                refused = group.refused[i]
                if len(refused) != refusals_seen[i]:
                    refusals_seen[i] = len(refused)
                    note = str(refused[-1]) if refused else ""
                    state[i] = "stale"
                elif group.computed[i]:
                    state[i] = "ready"
                session.put(keys.status(i), StatusSample(i, state[i], last_t[i], now, seq, note).encode())
            seq += 1
            try:
                await asyncio.wait_for(stop.wait(), STATUS_PERIOD)
            except TimeoutError:
                pass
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
        log.info("agent %d: stopped after %d commands (%d refusals)", i, group.computed[i], len(group.refused[i]))
    if group.bad_samples:
        log.warning("agents %s: %d malformed or foreign bearing payloads dropped",
                    ",".join(map(str, agent_ids)), group.bad_samples)
    return 0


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
