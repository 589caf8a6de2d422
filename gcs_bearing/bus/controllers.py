"""The coordinator's side of the bus.

A :class:`~gcs_bearing.control.controllers.ControllerBus` over zenoh: :class:`BusControllers`
publishes each tick's bearings, one :class:`~gcs_bearing.bus.payloads.Bearings` payload per
follower on ``<prefix>/bearings/<i>``, and answers :meth:`BusControllers.commands` with the
latest ``<prefix>/cmd/<i>`` of each follower, stamped with the coordinator-clock time of the
bearings it was computed from (so a command computed from old bearings looks old to the tick
loop).

- **Embedded** (``run``'s default): the followers' controllers run in this process, all
  evaluated in one vectorised call at publish; every bearings payload and every command is
  still put on the bus for whoever subscribes (zenoh tells the publisher when someone
  matches; nothing is encoded for keys nobody listens to).
- **Distributed** (``run --distributed``): the controllers are ``gcs-bearing agent``
  processes anywhere on the bus. Commands arrive on zenoh's threads; :meth:`BusControllers.wait`
  lets the event loop run until every follower answered the tick or the deadline passed.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
import time
from collections.abc import Collection
from typing import Any

import numpy as np
import zenoh

from gcs_bearing.bus.payloads import (
    BearingsEncoder,
    BusPayloadError,
    CommandEncoder,
    CommandSample,
    StatusSample,
)
from gcs_bearing.bus.security import LinkAudit, audit_links
from gcs_bearing.bus.session import Inbox, Keys, open_session
from gcs_bearing.control.follower import (
    BatchedControllers,
    BearingRows,
    CommandRows,
    FollowerLayout,
    make_controllers,
)
from gcs_bearing.mission import Mission

__all__ = ["STATUS_PERIOD", "AgentNotReady", "BusControllers"]

log = logging.getLogger("gcs_bearing.bus.controllers")

#: Seconds (wall) between status heartbeats of an agent.
STATUS_PERIOD = 0.25
#: Ticks of published bearings whose stamps are remembered (a late command maps back to its tick).
_REMEMBERED_TICKS = 8


class AgentNotReady(RuntimeError):
    """Distributed mode: a follower's agent did not announce itself on the bus."""


class _Observed:
    """Which of a list of publishers somebody subscribes to (zenoh's matching status)."""

    def __init__(self, publishers: list[object]) -> None:
        self._lock = threading.Lock()
        self._on = np.zeros(len(publishers), dtype=bool)
        self._listeners = [
            pub.declare_matching_listener(self._callback(k))  # type: ignore[attr-defined]
            for k, pub in enumerate(publishers)
        ]

    def _callback(self, k: int):
        def on_status(status: object) -> None:
            with self._lock:
                self._on[k] = bool(status.matching)  # type: ignore[attr-defined]

        return on_status

    def indices(self) -> list[int]:
        with self._lock:
            return np.flatnonzero(self._on).tolist()

    def close(self) -> None:
        for listener in self._listeners:
            with contextlib.suppress(Exception):
                listener.undeclare()
        self._listeners = []


class BusControllers:
    """The followers' controllers through zenoh, embedded or distributed (a ``ControllerBus``)."""

    def __init__(
        self,
        mission: Mission,
        *,
        distributed: bool = False,
        followers: Collection[int] | None = None,
    ) -> None:
        """``followers``: the followers this coordinator flies (``run --owns``; default all)."""
        self.mission = mission
        self.keys = Keys(mission.bus.prefix)
        self.distributed = distributed
        self._layout = FollowerLayout.of_mission(mission, followers)
        d = mission.dimension
        self.session = open_session(
            mission.bus,
            role="coordinator",
            followers=[a.id for a in mission.agents if a.role == "follower"],
        )
        self._bearings = BearingsEncoder(self._layout, d)
        self._bearing_pubs = [
            self.session.declare_publisher(self.keys.bearings(i)) for i in self._layout.followers
        ]
        self._index = {f: k for k, f in enumerate(self._layout.followers)}
        n = len(self._layout.followers)
        self._lock = threading.Lock()
        self._u = np.zeros((n, d))
        self._stamp = np.full(n, -np.inf)
        self._tick_stamps: dict[
            float, np.ndarray
        ] = {}  # mission time t -> (F,) oldest bearing stamps
        self._answered = np.zeros(n, dtype=bool)  # of the last tick published
        self._last_t = math.nan
        self._loop: asyncio.AbstractEventLoop | None = None
        self._all_in: asyncio.Event | None = None
        self._status_inbox = Inbox()
        self._subs = [
            self.session.declare_subscriber(self.keys.all_status(), self._status_inbox.on_sample)
        ]
        self.status: dict[int, StatusSample] = {}
        self.status_arrived: dict[int, float] = {}
        self.bad_payloads = 0
        self.published = 0
        self._link_identities: list[str | None] = []
        self._link_listener: Any = None
        if mission.bus.zenoh.security.mode != "none":
            self._link_listener = self.session.info.declare_link_events_listener(
                self._on_link, history=True
            )
        #: wall time each follower's latest command arrived (for latency figures)
        self.last_arrivals: dict[int, float] = {}
        self.batch: BatchedControllers | None = None
        if distributed:
            self._subs.append(
                self.session.declare_subscriber(self.keys.all_cmds(), self._on_command)
            )
            self._observed: _Observed | None = None
            self._cmd_pubs: list[Any] = []  # zenoh publishers (zenoh ships no types)
        else:
            mine = make_controllers(mission, followers=set(self._layout.followers))
            self.batch = BatchedControllers(mine) if mine else None
            self._commands = CommandEncoder(self._layout.followers, d)
            self._cmd_pubs = [
                self.session.declare_publisher(self.keys.cmd(i)) for i in self._layout.followers
            ]
            self._observed = _Observed([*self._bearing_pubs, *self._cmd_pubs])

    # ------------------------------------------------------------------ ControllerBus

    @property
    def layout(self) -> FollowerLayout:
        return self._layout

    def publish(self, rows: BearingRows) -> None:
        wall = time.time()
        oldest = self._layout.oldest(rows.stamp)
        n = len(self._layout.followers)
        if not self.distributed:  # embedded: the laws at once, and on the bus for observers
            if self.batch is None:  # no follower here (a coordinator of leaders only)
                return
            assert self._observed is not None
            observed = self._observed.indices()
            if observed and observed[0] < n:
                payloads = self._bearings.encode(rows.beta, rows.t, wall)
                for k in observed:
                    if k >= n:
                        break
                    self._bearing_pubs[k].put(payloads[k])
                    self.published += 1
            u = self.batch.rows(rows.beta, rows.t)
            self._u, self._stamp = u, oldest
            if observed and observed[-1] >= n:
                finite: list[bool] = np.all(np.isfinite(u), axis=1).tolist()
                payloads = self._commands.encode(u, rows.t, wall)
                for k in observed:  # a command from an undefined bearing is never put
                    if k >= n and finite[k - n]:
                        self._cmd_pubs[k - n].put(payloads[k - n])
            return
        with self._lock:
            self._tick_stamps[rows.t] = oldest
            for old in sorted(self._tick_stamps)[:-_REMEMBERED_TICKS]:
                del self._tick_stamps[old]
            self._last_t = rows.t
            self._answered[:] = False
            if self._all_in is not None:
                self._all_in.clear()
        for pub, payload in zip(
            self._bearing_pubs, self._bearings.encode(rows.beta, rows.t, wall), strict=True
        ):
            pub.put(payload)
        self.published += n

    def commands(self) -> CommandRows:
        with self._lock:
            return CommandRows(self._u.copy(), self._stamp.copy())

    async def wait(self, timeout: float) -> None:
        if not self.distributed:
            return
        loop = asyncio.get_running_loop()
        with self._lock:
            if self._all_in is None or self._loop is not loop:
                self._loop, self._all_in = loop, asyncio.Event()
                if self._answered.all():
                    self._all_in.set()
            event = self._all_in
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(event.wait(), timeout)

    # ------------------------------------------------------------------ commands (zenoh's thread)

    def _on_command(self, sample: object) -> None:
        arrived = time.time()
        try:
            follower = self.keys.last_id(str(sample.key_expr))  # type: ignore[attr-defined]
            cmd = CommandSample.decode(sample.payload.to_bytes())  # type: ignore[attr-defined]
        except (BusPayloadError, ValueError):
            with self._lock:
                self.bad_payloads += 1
            return
        k = self._index.get(follower)
        with self._lock:
            if k is None or cmd.i != follower or len(cmd.u) != self._u.shape[1]:
                self.bad_payloads += 1
                return
            stamps = self._tick_stamps.get(cmd.t)
            if stamps is None or stamps[k] < self._stamp[k]:
                return  # a command for a tick forgotten, or older than the one held
            self._u[k] = cmd.u
            self._stamp[k] = stamps[k]
            self.last_arrivals[follower] = arrived
            if cmd.t == self._last_t:
                self._answered[k] = True
                if self._answered.all() and self._all_in is not None and self._loop is not None:
                    # The loop may have closed while zenoh was still delivering.
                    with contextlib.suppress(RuntimeError):
                        self._loop.call_soon_threadsafe(self._all_in.set)

    # ------------------------------------------------------------------ agents (distributed)

    def agents_alive(self, within: float) -> dict[int, bool]:
        """Which followers' agents sent a status heartbeat in the last ``within`` s (wall)."""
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
        return {
            i: (now - self.status_arrived.get(i, -math.inf)) <= within
            for i in self._layout.followers
        }

    async def wait_for_agents(self, timeout: float) -> None:
        """Distributed mode: every follower's agent must be heard before anything moves."""
        deadline = time.monotonic() + timeout
        while True:
            missing = [
                i for i, ok in self.agents_alive(within=4 * STATUS_PERIOD + 1.0).items() if not ok
            ]
            if not missing:
                return
            if time.monotonic() > deadline:
                raise AgentNotReady(
                    "no controller agent on the bus for follower(s) "
                    + ", ".join(str(i) for i in missing)
                    + f" (prefix {self.keys.prefix!r}); "
                    "start `gcs-bearing agent MISSION --id I` for each"
                )
            await asyncio.sleep(0.05)

    # ------------------------------------------------------------------ who is on the bus

    def audit(self) -> LinkAudit | None:
        """Every link opened to this coordinator since it started, by the identity zenoh
        names for it (under TLS; see :class:`~gcs_bearing.bus.security.LinkAudit`); None
        when ``bus.zenoh.security`` is ``none``.

        zenoh refuses a wrong or missing credential at the handshake and drops what its
        access rules deny on arrival, and counts neither where a program can read it; this
        is what the coordinator itself can tell: an identity the mission does not list
        got in (it may read, and put nothing).
        """
        sec = self.mission.bus.zenoh.security
        if sec.mode == "none":
            return None
        with self._lock:
            identities = list(self._link_identities)
        return audit_links(sec, identities)

    def _on_link(self, event: Any) -> None:
        if event.kind == zenoh.SampleKind.PUT:  # a link added
            with self._lock:
                self._link_identities.append(event.link.auth_identifier)

    def close(self) -> None:
        audit = self.audit()
        if audit is not None and audit.unlisted:
            log.warning("bus: identities not in bus.zenoh.security connected: %s", audit)
        if self._link_listener is not None:
            with contextlib.suppress(Exception):
                self._link_listener.undeclare()
            self._link_listener = None
        if self._observed is not None:
            self._observed.close()
        for entity in (*self._bearing_pubs, *self._cmd_pubs, *self._subs):
            with contextlib.suppress(Exception):
                entity.undeclare()
        self._bearing_pubs, self._subs = [], []
        self.session.close()
