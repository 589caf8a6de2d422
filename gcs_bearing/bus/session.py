"""The zenoh side of the bus: the key layout, sessions from the mission, samples onto the loop.

Keys, under the mission's ``bus.prefix``:

- ``<prefix>/bearings/<i>``  follower i's bearings of one tick (coordinator -> its controller)
- ``<prefix>/cmd/<i>``       follower i's velocity command (its controller -> coordinator)
- ``<prefix>/status/<i>``    heartbeats of the agent hosting follower i
- ``<prefix>/vehicles/<k>``  a coordinator's vehicle states for its peers (``run --owns``)

By default a session is a peer on the mission's loopback endpoints with multicast
scouting off, so nothing leaves the machine unless the mission (or the command line)
names an endpoint elsewhere.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from gcs_bearing.mission import Bus

__all__ = ["BusError", "Inbox", "Keys", "open_session", "zenoh_config"]


class BusError(RuntimeError):
    """The zenoh session could not be opened (which endpoints, why)."""


@dataclass(frozen=True, slots=True)
class Keys:
    """The key layout of one mission (its ``bus.prefix``)."""

    prefix: str

    def bearings(self, i: int) -> str:
        return f"{self.prefix}/bearings/{i}"

    def all_bearings(self) -> str:
        return f"{self.prefix}/bearings/*"

    def cmd(self, i: int) -> str:
        return f"{self.prefix}/cmd/{i}"

    def all_cmds(self) -> str:
        return f"{self.prefix}/cmd/*"

    def status(self, i: int) -> str:
        return f"{self.prefix}/status/{i}"

    def all_status(self) -> str:
        return f"{self.prefix}/status/*"

    def vehicles(self, owner: int | str) -> str:
        """The states published by the coordinator whose smallest owned id is ``owner``."""
        return f"{self.prefix}/vehicles/{owner}"

    def last_id(self, key: str) -> int:
        """The trailing integer of a key (``…/cmd/7`` -> 7); ValueError if there is none."""
        return int(key.rsplit("/", 1)[1])


def zenoh_config(bus: Bus) -> zenoh.Config:
    """A zenoh config from the mission's ``bus`` section (multicast scouting off unless asked)."""
    z = bus.zenoh
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(z.mode))
    config.insert_json5("listen/endpoints", json.dumps(list(z.listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(z.connect)))
    config.insert_json5("scouting/multicast/enabled", json.dumps(bool(z.multicast_scouting)))
    return config


def open_session(bus: Bus) -> zenoh.Session:
    """Open a zenoh session for ``bus``; a bad endpoint raises :class:`BusError`."""
    try:
        return zenoh.open(zenoh_config(bus))
    except zenoh.ZError as exc:
        z = bus.zenoh
        raise BusError(
            f"cannot open zenoh session (mode {z.mode}, listen {z.listen}, "
            f"connect {z.connect}): {exc}"
        ) from None


class Inbox:
    """Hands zenoh samples from its threads to one asyncio loop, latest-wins per key.

    ``on_sample`` runs on zenoh's thread and only stores the bytes; ``drain()`` (on the
    loop) returns everything new since the last call. ``wakeup`` is scheduled on the loop,
    at most once per batch, when new data arrives.
    """

    def __init__(
        self,
        loop: asyncio.AbstractEventLoop | None = None,
        wakeup: Callable[[], None] | None = None,
    ) -> None:
        self._lock = threading.Lock()
        self._latest: dict[str, tuple[bytes, float]] = {}
        self._loop = loop
        self._wakeup = wakeup
        self._pending = False
        self.received = 0

    def on_sample(self, sample: Any) -> None:
        key = str(sample.key_expr)
        data = sample.payload.to_bytes()
        arrived = time.time()
        with self._lock:
            self._latest[key] = (data, arrived)
            self.received += 1
            notify = not self._pending and self._loop is not None and self._wakeup is not None
            self._pending = self._pending or notify
        if notify:
            assert self._loop is not None and self._wakeup is not None
            # The loop may have closed while zenoh was still delivering.
            with contextlib.suppress(RuntimeError):
                self._loop.call_soon_threadsafe(self._wakeup)

    def drain(self) -> dict[str, tuple[bytes, float]]:
        """Everything new since the last drain: ``{key: (payload, arrival wall time)}``."""
        with self._lock:
            latest, self._latest = self._latest, {}
            self._pending = False
        return latest
