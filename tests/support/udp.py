"""FleetTransport over real UDP on 127.0.0.1 (ports picked by the OS), bounded in time."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from typing import Any

import uvloop

from gcs_bearing.mavlink.events import Event

LOOPS = ["asyncio", "uvloop"]


def run(
    coro_fn: Callable[[], Awaitable[None]], loop_kind: str = "asyncio", timeout: float = 5.0
) -> None:
    async def bounded() -> None:
        await asyncio.wait_for(coro_fn(), timeout)

    if loop_kind == "uvloop":
        uvloop.run(bounded())
    else:
        asyncio.run(bounded())


class Recorder:
    """on_event callback that lets a test await the first event of a kind."""

    def __init__(self) -> None:
        self.events: list[tuple[int, Event]] = []
        self._waiters: list[tuple[type, asyncio.Future[Event]]] = []

    def __call__(self, agent_id: int, event: Event) -> None:
        self.events.append((agent_id, event))
        for kind, fut in list(self._waiters):
            if isinstance(event, kind) and not fut.done():
                fut.set_result(event)

    async def wait_for(self, kind: type, timeout: float = 3.0) -> Any:
        for _, e in self.events:
            if isinstance(e, kind):
                return e
        fut: asyncio.Future[Event] = asyncio.get_running_loop().create_future()
        self._waiters.append((kind, fut))
        return await asyncio.wait_for(fut, timeout)

    def of(self, kind: type) -> list[Any]:
        return [e for _, e in self.events if isinstance(e, kind)]
