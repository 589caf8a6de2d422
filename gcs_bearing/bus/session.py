"""The zenoh side of the bus: the key layout, sessions from the mission, samples onto the loop.

Keys, under the mission's ``bus.prefix``:

- ``<prefix>/bearings/<i>``  follower i's bearings of one tick (coordinator -> its controller)
- ``<prefix>/cmd/<i>``       follower i's velocity command (its controller -> coordinator)
- ``<prefix>/status/<i>``    heartbeats of the agent hosting follower i
- ``<prefix>/vehicles/<k>``  a coordinator's vehicle states for its peers (``run --owns``)

By default a session is a peer on the mission's loopback endpoints with multicast
scouting off, so nothing leaves the machine unless the mission (or the command line)
names an endpoint elsewhere; an endpoint elsewhere needs ``bus.zenoh.security``
(:mod:`gcs_bearing.bus.security`).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import zenoh

from gcs_bearing.bus.security import BusSecurityError, Role, SessionSecurity, security_config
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


def zenoh_config(
    bus: Bus,
    *,
    role: Role = "observer",
    followers: Sequence[int] = (),
    agent_ids: Sequence[int] | None = None,
    env: dict[str, str] | None = None,
) -> zenoh.Config:
    """A zenoh config from the mission's ``bus`` section (multicast scouting off unless asked).

    With ``bus.zenoh.security`` set, the session authenticates (and, where it listens,
    checks who connects and what they may put; see :mod:`gcs_bearing.bus.security`):
    ``role`` is what this process is, ``followers`` every follower of the mission and
    ``agent_ids`` the followers an agent process hosts. A missing or malformed credential
    raises :class:`~gcs_bearing.bus.security.BusSecurityError`.

    The config holds everything but the password, which only :func:`open_session` adds,
    right before opening: a :class:`zenoh.Config` shows all it holds in its ``repr``.
    """
    return _config(bus, _security(bus, role, followers, agent_ids, env).entries)


def _security(
    bus: Bus,
    role: Role,
    followers: Sequence[int],
    agent_ids: Sequence[int] | None,
    env: dict[str, str] | None,
) -> SessionSecurity:
    return security_config(
        bus.zenoh.security,
        prefix=bus.prefix,
        listens=bool(bus.zenoh.listen),
        followers=list(followers),
        role=role,
        agent_ids=None if agent_ids is None else list(agent_ids),
        env=env,
        client=bus.zenoh.mode == "client",
    )


def _config(bus: Bus, entries: dict[str, Any]) -> zenoh.Config:
    z = bus.zenoh
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(z.mode))
    config.insert_json5("listen/endpoints", json.dumps(list(z.listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(z.connect)))
    config.insert_json5("scouting/multicast/enabled", json.dumps(bool(z.multicast_scouting)))
    if z.connect and z.mode == "client":
        # Fail within connect_timeout (the router down, credentials refused) rather than
        # retrying forever in the background.
        config.insert_json5("connect/timeout_ms", json.dumps(round(z.connect_timeout * 1000)))
        config.insert_json5("connect/exit_on_failure", "true")
    for path, value in entries.items():
        config.insert_json5(path, json.dumps(value))
    return config


def open_session(
    bus: Bus,
    *,
    role: Role = "observer",
    followers: Sequence[int] = (),
    agent_ids: Sequence[int] | None = None,
    env: dict[str, str] | None = None,
) -> zenoh.Session:
    """Open a zenoh session for ``bus`` as ``role`` (see :func:`zenoh_config`); a bad
    endpoint, a credential missing or refused, or endpoints unreachable within
    ``bus.zenoh.connect_timeout`` raise :class:`BusError` (which never holds a secret)."""
    z = bus.zenoh
    try:
        security = _security(bus, role, followers, agent_ids, env)
    except BusSecurityError as exc:
        raise BusError(str(exc)) from None
    config = _config(bus, security.entries)
    for path, value in security.secrets.items():
        config.insert_json5(path, json.dumps(value))
    started = time.monotonic()
    where = f"mode {z.mode}, listen {z.listen}, connect {z.connect}"

    def unreachable() -> BusError:
        who = "zenoh router" if z.mode == "client" else "zenoh peer"
        why = "nobody listens there"
        if z.security.mode == "usrpwd":
            why += ", or it refused this process's user/password"
        elif z.security.mode == "tls":
            why += ", or the TLS handshake failed (certificates, CA, host name)"
        return BusError(
            f"cannot reach a {who} at {', '.join(z.connect)} within "
            f"{time.monotonic() - started:.1f} s ({why}; {where})"
        )

    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:
        if z.connect and "Unable to connect" in str(exc):
            raise unreachable() from None
        raise BusError(f"cannot open zenoh session ({where}): {exc}") from None
    if z.connect and z.mode == "peer" and z.security.mode != "none":
        # A peer keeps trying its endpoints in the background; secured, a refusal would
        # look like silence, so it must reach one of them within connect_timeout.
        deadline = started + z.connect_timeout
        while not session.info.peers_zid():
            if time.monotonic() > deadline:
                session.close()
                raise unreachable()
            time.sleep(0.02)
    return session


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
