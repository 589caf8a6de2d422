"""A thin asyncio adapter around :class:`gcs_bearing.mavlink.link.VehicleLink` sessions.

One UDP socket (``asyncio.DatagramProtocol``) per vehicle, all on one event
loop, in the shape of aioquic's ``asyncio/protocol.py``: every received datagram
is fed to the vehicle's link with ``now`` = the fleet clock (``speed × loop.time()``,
``speed`` 1 unless the simulator runs faster), the link's events go to
``on_event(agent_id, event)``, what the link queued is sent at once, and one
timer per link is re-armed from ``next_timer()``.

Endpoints are ``(scheme, host, port[, local_port])`` as ``Mission.endpoint`` returns:

- ``("udpin", host, port)``: bind host:port and answer whoever first sent a
  datagram holding a valid message from this vehicle. Like PX4
  (``set_client_source_initialized``) the reply address is locked then and never
  re-learnt; datagrams from any other address are counted, dropped and reported once
  per address as :class:`AddressConflict`, except another vehicle's genuine traffic
  (whole frames with good CRCs, none from this vehicle's sysid), which goes to the link
  to be counted as foreign (PX4 SITL instances above 9 all send to instance 9's port
  until they are spoken to). Until the lock, what the link queues has nowhere to go and
  is dropped (``counters.unsent``). No other socket can
  bind the port, with SO_REUSEADDR or without.
- ``("udpout", host, port, local_port)``: a socket connected to host:port from
  ``local_port`` (an ephemeral one when it is None); the kernel delivers only that peer's
  datagrams. PX4 answers the first address it heard from until it reboots, so a fixed
  local port is what lets a restarted coordinator be answered again.

Sending: the socket is ours (opened here and handed to the loop with ``sock=``), and a
datagram goes straight to its ``sendto``/``send``. The transport still owns the socket's
life and its write buffer: when the kernel would block, the datagram goes to
``transport.sendto``, and so does every later one while that buffer holds anything, so
the order on the wire is kept. Any other socket error goes to ``error_received``, as the
transport's own send would report it.

Works under the default loop and uvloop alike.
"""

from __future__ import annotations

import asyncio
import math
import socket
from collections.abc import Callable, Coroutine, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal, TypeVar, cast

from gcs_bearing.mavlink.codec import from_others_only
from gcs_bearing.mavlink.events import Event, PositionReceived, SignatureRejected
from gcs_bearing.mavlink.link import VehicleLink

__all__ = [
    "AddressConflict",
    "Endpoint",
    "FleetTransport",
    "SocketError",
    "TransportCounters",
    "TransportError",
    "run_event_loop",
    "security_notice",
]

T = TypeVar("T")
#: ``(scheme, host, port)`` or ``(scheme, host, port, local_port)``; a udpout endpoint with a
#: local port sends from that port (fixed, so a vehicle that locked onto it answers again).
Endpoint = (
    tuple[Literal["udpin", "udpout"], str, int]
    | tuple[Literal["udpin", "udpout"], str, int, int | None]
)
Address = tuple[str, int]
EventCallback = Callable[[int, Event], None]
DatagramTap = Callable[[Literal["in", "out"], int, bytes, float], None]

_MAX_CONFLICTS_REPORTED = 16


@dataclass(frozen=True, slots=True)
class AddressConflict(Event):
    """A datagram for ``agent_id`` came from ``second`` while replies are locked onto ``first``."""

    agent_id: int
    first: Address
    second: Address


@dataclass(frozen=True, slots=True)
class SocketError(Event):
    """The OS reported an error on the vehicle's socket (e.g. ICMP port unreachable)."""

    message: str


def _address(a: Address) -> str:
    return f"{a[0]}:{a[1]}"


def security_notice(agent_id: int, event: Event) -> str | None:
    """The operator's log line for an intrusion-like event, or None for other events."""
    if isinstance(event, AddressConflict):
        return (
            f"agent {agent_id}: refused datagrams from {_address(event.second)}: this vehicle is "
            f"connected from {_address(event.first)} and replies stay locked there (a second "
            "source answering as this vehicle; further datagrams from it are dropped and counted)"
        )
    if isinstance(event, SignatureRejected):
        what = (
            "unsigned"
            if event.kind == "unsigned"
            else "wrongly signed (wrong key, replay or stale timestamp)"
        )
        plural = "s" if event.total > 1 else ""
        return (
            f"agent {agent_id}: dropped {event.total} {what} packet{plural}; "
            "signing is on, only packets signed with the mission's key are accepted"
        )
    if isinstance(event, SocketError):
        return f"agent {agent_id}: {event.message}"
    return None


class TransportError(RuntimeError):
    """A vehicle's endpoint could not be opened (which vehicle, which address, why)."""


@dataclass(slots=True)
class TransportCounters:
    conflicts: int = 0  # datagrams dropped because they came from a second address
    unsent: int = 0  # datagrams dropped because no reply address was known yet
    socket_errors: int = 0


class _VehicleProtocol(asyncio.DatagramProtocol):
    """The socket of one vehicle; all logic is in the link."""

    __slots__ = (
        "_conflicts",
        "_held",
        "agent_id",
        "connected_socket",
        "counters",
        "endpoint",
        "fleet",
        "link",
        "remote",
        "sock",
        "timer",
        "timer_at",
        "transport",
    )

    def __init__(
        self, fleet: FleetTransport, agent_id: int, link: VehicleLink, endpoint: Endpoint
    ) -> None:
        self.fleet = fleet
        self.agent_id = agent_id
        self.link = link
        self.endpoint = endpoint
        self.counters = TransportCounters()
        self.transport: asyncio.DatagramTransport | None = None
        self.sock: socket.socket | None = None  # the transport's socket, sent on directly (flush)
        self._held: asyncio.DatagramTransport | None = None  # holds datagrams the kernel refused
        self.connected_socket = endpoint[0] == "udpout"
        self.remote: Address | None = None  # udpin: locked reply address
        self.timer: asyncio.TimerHandle | None = None
        self.timer_at = math.inf
        self._conflicts: set[Address] = set()

    # asyncio callbacks -------------------------------------------------------

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)
        if self.connected_socket:
            peer = self.transport.get_extra_info("peername")
            self.remote = (peer[0], peer[1]) if peer else None

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        fleet = self.fleet
        now = fleet.now()
        link = self.link
        if not self.connected_socket:
            remote = self.remote
            if remote is None:
                before = link.counters.received
                events = link.receive_datagram(data, now)
                if link.counters.received > before:
                    # Lock onto the first valid sender, as PX4 does.
                    self.remote = (addr[0], addr[1])
                elif (frame := link.catch_up(now)) is not None:
                    self._tell_time(frame, addr, now)
                self._deliver(data, events, now)
                return
            if addr != remote:
                if not from_others_only(data, link.sysid):
                    self._conflict((addr[0], addr[1]))
                    return
                # Another vehicle's traffic (PX4 SITL instances above 9 send to instance
                # 9's port until their own GCS is heard): the link counts it as foreign and
                # reports its heartbeat's sysid; nothing from it is taken or answered.
                self._deliver(data, link.receive_datagram(data, now), now)
                return
        events = link.receive_datagram(data, now)
        if (
            len(events) == 1
            and type(events[0]) is PositionReceived
            and not link.has_output
            and fleet.on_datagram is None
        ):
            # The common case, a position: its event is all there is. It only pushes the
            # liveness deadline later, and the armed timer firing early is harmless (arm()),
            # so there is nothing to send or move.
            fleet.on_event(self.agent_id, events[0])
            return
        if events or link.has_output or fleet.on_datagram is not None:
            self._deliver(data, events, now)

    def _deliver(self, data: bytes, events: list[Event], now: float) -> None:
        """What follows a datagram the link took: the tap, its events, what it queued, the timer."""
        fleet = self.fleet
        link = self.link
        tap = fleet.on_datagram
        if not events and not link.has_output:
            # The common case, a position: it only pushes the liveness deadline later, and the
            # armed timer firing early is harmless (arm()), so there is nothing to send or move.
            if tap is not None:
                tap("in", self.agent_id, data, now)
            return
        try:
            if tap is not None:
                tap("in", self.agent_id, data, now)
            on_event = fleet.on_event
            for event in events:
                on_event(self.agent_id, event)
        finally:  # a failing callback must not stall this vehicle's link
            self.flush(now)
            self.arm()

    def error_received(self, exc: Exception) -> None:
        self.counters.socket_errors += 1
        if self.counters.socket_errors == 1:
            self.fleet.on_event(
                self.agent_id, SocketError(f"vehicle {self.agent_id} socket {self.endpoint}: {exc}")
            )

    def connection_lost(self, exc: Exception | None) -> None:
        self.transport = None
        self.sock = None

    # ours ----------------------------------------------------------------------

    def flush(self, now: float) -> None:
        if not self.link.has_output:
            return
        datagrams = self.link.datagrams_to_send()
        transport = self.transport
        remote = self.remote
        if transport is None or remote is None:
            self.counters.unsent += len(datagrams)
            return
        tap = self.fleet.on_datagram
        agent_id = self.agent_id
        held = self._held
        if held is not None and not held.get_write_buffer_size():  # type: ignore[attr-defined]
            held = self._held = None  # drained: straight to the socket again
        sock = self.sock
        connected = self.connected_socket
        for data in datagrams:
            if held is None and sock is not None:
                try:
                    if connected:
                        sock.send(data)
                    else:
                        sock.sendto(data, remote)
                except (BlockingIOError, InterruptedError):
                    # The kernel's buffer is full: the transport keeps it and sends it when it
                    # drains, and the ones after it queue behind it there.
                    held = self._hold(data)
                except OSError as exc:  # ECONNREFUSED: an ICMP error for an earlier datagram
                    self.error_received(exc)
            else:
                if held is None:  # no socket of ours (a transport made elsewhere)
                    held = self._held = transport
                self._queue(held, data)
            if tap is not None:
                tap("out", agent_id, data, now)

    def send_one(self, data: bytes, now: float) -> None:
        """A frame packed outside the link (with a sequence number it gave): straight to the
        socket when nothing could be ahead of it, else queued on the link, behind the rest."""
        sock = self.sock
        remote = self.remote
        link = self.link
        if (
            link.has_output
            or self._held is not None
            or sock is None
            or remote is None
            or self.fleet.on_datagram is not None
        ):
            link.queue_frame(data)
            self.flush(now)
            return
        try:
            if self.connected_socket:
                sock.send(data)
            else:
                sock.sendto(data, remote)
        except (BlockingIOError, InterruptedError):
            self._hold(data)
        except OSError as exc:  # ECONNREFUSED: an ICMP error for an earlier datagram
            self.error_received(exc)

    def _tell_time(self, frame: bytes, addr: tuple[str, int], now: float) -> None:
        """Send ``frame`` to ``addr`` and lock nothing: a signer behind our clock learns it
        (:meth:`VehicleLink.catch_up`); replies still wait for a valid message."""
        sock = self.sock
        if sock is None:
            return
        try:
            sock.sendto(frame, addr)
        except (BlockingIOError, InterruptedError):
            return  # the kernel's buffer is full: the next one, a period later, may pass
        except OSError as exc:  # ECONNREFUSED: an ICMP error for an earlier datagram
            self.error_received(exc)
            return
        tap = self.fleet.on_datagram
        if tap is not None:
            tap("out", self.agent_id, frame, now)

    def _hold(self, data: bytes) -> asyncio.DatagramTransport:
        """The kernel refused ``data``: the transport keeps it, and what follows, until it
        drains."""
        held = self._held = self.transport
        assert held is not None
        self._queue(held, data)
        return held

    def _queue(self, transport: asyncio.DatagramTransport, data: bytes) -> None:
        if self.connected_socket:
            transport.sendto(data)
        else:
            transport.sendto(data, self.remote)

    def arm(self) -> None:
        """Make sure the timer fires no later than the link's next_timer().

        An early firing is harmless (poll does what is due and re-arms), so the
        timer is only moved earlier, never pushed back on every datagram.
        """
        when = self.link.next_timer()
        if when >= self.timer_at:
            return
        if self.timer is not None:
            self.timer.cancel()
        loop = self.fleet.loop
        now = self.fleet.now()
        if when <= now:
            self.timer = loop.call_soon(self._on_timer)  # type: ignore[assignment]
        else:
            # ``when`` is on the fleet clock, which runs ``speed`` times the loop's.
            self.timer = loop.call_later((when - now) / self.fleet.speed, self._on_timer)
        self.timer_at = when

    def _on_timer(self) -> None:
        self.timer = None
        self.timer_at = math.inf
        if self.transport is None:
            return
        now = self.fleet.now()
        events = self.link.poll(now)
        try:
            on_event = self.fleet.on_event
            for event in events:
                on_event(self.agent_id, event)
        finally:  # a failing callback must not stop the heartbeat or the retries
            self.flush(now)
            self.arm()

    def _conflict(self, source: Address) -> None:
        self.counters.conflicts += 1
        if source in self._conflicts or len(self._conflicts) >= _MAX_CONFLICTS_REPORTED:
            return
        self._conflicts.add(source)
        assert self.remote is not None
        self.fleet.on_event(self.agent_id, AddressConflict(self.agent_id, self.remote, source))

    def close(self) -> None:
        if self.timer is not None:
            self.timer.cancel()
            self.timer = None
        self.timer_at = math.inf
        self.sock = None  # the transport closes it
        if self.transport is not None:
            self.transport.close()


class FleetTransport:
    """All vehicles' sockets on one event loop.

    ``links`` and ``endpoints`` are keyed by agent id. ``on_event(agent_id, event)``
    receives every link event plus :class:`AddressConflict` and :class:`SocketError`;
    ``on_datagram(direction, agent_id, data, now)`` sees every datagram fed to or sent
    by a link (for the tlog).
    """

    def __init__(
        self,
        links: Mapping[int, VehicleLink],
        endpoints: Mapping[int, Endpoint],
        on_event: EventCallback,
        on_datagram: DatagramTap | None = None,
        *,
        speed: float = 1.0,
    ) -> None:
        if not (math.isfinite(speed) and speed > 0):
            raise TransportError(f"speed must be a positive number, got {speed}")
        self.speed = float(speed)  # fleet clock = speed × loop.time() (vehicle-sim --speed)
        missing = sorted(set(links) ^ set(endpoints))
        if missing:
            raise TransportError(f"vehicles {missing}: every link needs exactly one endpoint")
        for agent_id, endpoint in endpoints.items():
            scheme, port = endpoint[0], endpoint[2]
            if scheme not in ("udpin", "udpout"):
                raise TransportError(f"vehicle {agent_id}: unknown endpoint scheme {scheme!r}")
            if not 0 <= port <= 65535:
                raise TransportError(f"vehicle {agent_id}: port {port} is outside 0..65535")
        self.links: dict[int, VehicleLink] = dict(links)
        self.endpoints: dict[int, Endpoint] = dict(endpoints)
        self.on_event = on_event
        self.on_datagram = on_datagram
        self._protocols: dict[int, _VehicleProtocol] = {}
        self._loop: asyncio.AbstractEventLoop | None = None

    @property
    def loop(self) -> asyncio.AbstractEventLoop:
        if self._loop is None:
            raise TransportError("FleetTransport.start() has not been awaited")
        return self._loop

    def now(self) -> float:
        """The transport's clock (``speed × loop.time()``): pass it as ``now`` to the links."""
        return self._time() * self.speed

    def _time(self) -> float:
        return self.loop.time()  # raises until start(), which puts the loop's own clock here

    async def start(self) -> None:
        """Open every vehicle's socket, send the first heartbeats and arm the timers."""
        self._loop = asyncio.get_running_loop()
        self._time = self._loop.time  # type: ignore[method-assign]  # read per datagram
        try:
            await asyncio.gather(*(self._open(a) for a in self.links))
        except BaseException:
            self.close()
            raise
        now = self.now()
        for protocol in self._protocols.values():
            for event in protocol.link.poll(now):
                self.on_event(protocol.agent_id, event)
            protocol.flush(now)
            protocol.arm()

    async def _open(self, agent_id: int) -> None:
        endpoint = self.endpoints[agent_id]
        scheme, host, port = endpoint[:3]
        local = endpoint[3] if len(endpoint) > 3 else None
        loop = self.loop
        protocol = _VehicleProtocol(self, agent_id, self.links[agent_id], (scheme, host, port))
        sock: socket.socket | None = None
        try:
            infos = await loop.getaddrinfo(
                host, port, family=socket.AF_INET, type=socket.SOCK_DGRAM
            )
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.setblocking(False)
            if scheme == "udpin":
                sock.bind(infos[0][4])
            else:
                if local is not None:  # PX4 answers the address it first heard, for good
                    sock.bind(("0.0.0.0", local))
                sock.connect(infos[0][4])
            # Ours before the loop has it: a vehicle already streaming is heard (and locked
            # onto) as soon as the loop adopts it.
            protocol.sock = sock
            await loop.create_datagram_endpoint(lambda: protocol, sock=sock)
            if scheme == "udpin" or local is not None:
                # libuv (uvloop) sets SO_REUSEADDR on a socket it adopts: then another process
                # that sets it too could bind our port and take the vehicle's datagrams.
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 0)
        except OSError as exc:
            protocol.sock = None
            if sock is not None:
                sock.close()
            raise TransportError(
                f"vehicle {agent_id}: cannot open {scheme}://{host}:{port}: {exc.strerror or exc}"
            ) from exc
        self._protocols[agent_id] = protocol

    def flush(self, agent_id: int) -> None:
        """Send what the coordinator queued on ``agent_id``'s link (setpoints, commands).

        A no-op once the transport is closed (what is queued stays queued).
        """
        protocol = self._protocols.get(agent_id)
        if protocol is None:
            if agent_id not in self.links:
                raise TransportError(f"vehicle {agent_id}: not part of this fleet")
            return
        protocol.flush(self.now())
        protocol.arm()

    def flush_all(self) -> None:
        """:meth:`send_all` then :meth:`arm_all`."""
        self.send_all()
        self.arm_all()

    def send_all(self) -> None:
        """Send what every link has queued. A tick calls this, then :meth:`arm` for the links
        it gave commands, once its setpoints are on the wire."""
        now = self.now()
        for protocol in self._protocols.values():
            protocol.flush(now)

    def send_frames(self, agents: Sequence[int], frames: Sequence[bytes]) -> None:
        """Put ``frames[k]`` on vehicle ``agents[k]``'s socket now: a tick's setpoints, packed
        for many links at once and numbered by them
        (:class:`~gcs_bearing.mavlink.setpoints.FleetSetpoints`). A frame never overtakes
        what its link has queued: then it is queued behind it and flushed with it."""
        now = self.now()
        protocols = self._protocols
        for agent, data in zip(agents, frames, strict=True):
            protocol = protocols.get(agent)
            if protocol is None:
                self.links[agent].queue_frame(data)  # not open: what is queued stays queued
            else:
                protocol.send_one(data, now)

    def arm_all(self) -> None:
        """Move every link's timer to its ``next_timer()`` (commands queued since the last arm)."""
        for protocol in self._protocols.values():
            protocol.arm()

    def arm(self, agents: Iterable[int]) -> None:
        """:meth:`arm_all` for ``agents`` only: the links given commands since the last arm
        (a setpoint moves no timer, so a tick of setpoints re-arms none)."""
        protocols = self._protocols
        for agent in agents:
            protocol = protocols.get(agent)
            if protocol is not None:
                protocol.arm()

    def local_address(self, agent_id: int) -> Address:
        """The address ``agent_id``'s socket is bound to (read back after binding port 0)."""
        transport = self._protocols[agent_id].transport
        if transport is None:
            raise TransportError(f"vehicle {agent_id}: socket is closed")
        host, port = transport.get_extra_info("sockname")[:2]
        return host, port

    def remote_address(self, agent_id: int) -> Address | None:
        """Where replies to ``agent_id`` go (None until a udpin endpoint has locked on)."""
        return self._protocols[agent_id].remote

    def counters(self, agent_id: int) -> TransportCounters:
        return self._protocols[agent_id].counters

    def close(self) -> None:
        """Cancel the timers, close every socket and end the links' sessions (idempotent)."""
        for protocol in self._protocols.values():
            protocol.close()
            protocol.link.close()
        self._protocols.clear()


def run_event_loop(main: Coroutine[Any, Any, T]) -> T:
    """``asyncio.run(main)`` on uvloop when it is installed (a datagram costs ~4 µs there
    against 25–50 µs on the default loop), else on the default loop."""
    try:
        import uvloop
    except ImportError:
        return asyncio.run(main)
    return uvloop.run(main)
