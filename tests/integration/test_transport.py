"""FleetTransport over real UDP on 127.0.0.1 (ports picked by the OS), bounded in time."""

from __future__ import annotations

import asyncio
import socket
import time
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2
from support.minipx4 import MiniPx4
from support.udp import LOOPS, Recorder, run

from gcs_bearing.mavlink.events import (
    CommandAccepted,
    Connected,
    Event,
    LinkLost,
    PositionReceived,
    WrongSysid,
)
from gcs_bearing.mavlink.link import VehicleLink
from gcs_bearing.mavlink.setpoints import FleetSetpoints
from gcs_bearing.mavlink.transport import (
    AddressConflict,
    FleetTransport,
    SocketError,
    TransportError,
)


class VehicleServer(asyncio.DatagramProtocol):
    """MiniPx4 behind a UDP socket: answers whoever last wrote to it, ticks at 50 Hz."""

    def __init__(self, peer: MiniPx4) -> None:
        self.peer = peer
        self.addr: tuple[str, int] | None = None
        self.transport: asyncio.DatagramTransport | None = None
        self.task: asyncio.Task[None] | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]
        self.task = asyncio.get_running_loop().create_task(self._ticker())

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        if self.addr is None:
            self.peer.next_heartbeat = 0.0  # introduce ourselves as soon as someone is there
        self.addr = addr
        self.peer.receive(data, asyncio.get_running_loop().time())

    async def _ticker(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            self.peer.tick(loop.time())
            out, self.peer.out = self.peer.out, []
            if self.addr is not None and self.transport is not None:
                for d in out:
                    self.transport.sendto(d, self.addr)
            await asyncio.sleep(0.02)

    def close(self) -> None:
        if self.task is not None:
            self.task.cancel()
        if self.transport is not None:
            self.transport.close()


class Collector(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.queue: asyncio.Queue[bytes] = asyncio.Queue()

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.queue.put_nowait(data)


def messages(data: bytes) -> list[Any]:
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    return parser.parse_buffer(data) or []


@pytest.mark.parametrize("loop_kind", LOOPS)
def test_links_on_two_transports_talk(loop_kind: str) -> None:
    async def scenario() -> None:
        gcs_events, veh_events = Recorder(), Recorder()
        taps: list[tuple[str, int]] = []
        gcs = FleetTransport(
            {3: VehicleLink(3, 3, heartbeat_period=0.2)},
            {3: ("udpin", "127.0.0.1", 0)},
            gcs_events,
            on_datagram=lambda d, a, data, now: taps.append((d, a)),
        )
        await gcs.start()
        port = gcs.local_address(3)[1]
        # The far side is another VehicleLink speaking as vehicle sysid 3, component 1.
        vehicle_side = VehicleLink(3, 255, gcs_sysid=3, gcs_compid=1, target_compid=190)
        veh = FleetTransport({3: vehicle_side}, {3: ("udpout", "127.0.0.1", port)}, veh_events)
        await veh.start()
        try:
            assert await gcs_events.wait_for(Connected) == Connected(3, 1)
            assert await veh_events.wait_for(Connected) == Connected(255, 190)
            assert gcs.remote_address(3) == veh.local_address(3)  # locked onto the vehicle
            await asyncio.sleep(0.05)
            assert ("in", 3) in taps and ("out", 3) in taps
        finally:
            gcs.close()
            veh.close()

    run(scenario, loop_kind)


@pytest.mark.parametrize("loop_kind", LOOPS)
def test_gcs_arms_a_vehicle_and_gets_telemetry_over_udp(loop_kind: str) -> None:
    async def scenario() -> None:
        loop = asyncio.get_running_loop()
        _, server = await loop.create_datagram_endpoint(
            lambda: VehicleServer(MiniPx4(sysid=3)), local_addr=("127.0.0.1", 0)
        )
        port = server.transport.get_extra_info("sockname")[1]  # type: ignore[union-attr]
        events = Recorder()
        link = VehicleLink(3, 3, position_rate_hz=50.0)
        gcs = FleetTransport({3: link}, {3: ("udpout", "127.0.0.1", port)}, events)
        await gcs.start()
        try:
            await events.wait_for(Connected)
            pos = await events.wait_for(PositionReceived)
            assert pos.position.position_ned == pytest.approx((0.0, 0.0, -10.0))
            assert link.telemetry_age(gcs.now()) < 0.5
            link.arm(gcs.now())
            gcs.flush(3)
            accepted = await events.wait_for(CommandAccepted)
            while accepted.command != 400:
                events.events = [(a, e) for a, e in events.events if e is not accepted]
                accepted = await events.wait_for(CommandAccepted)
            assert server.peer.armed
        finally:
            gcs.close()
            server.close()

    run(scenario, loop_kind)


@pytest.mark.parametrize("loop_kind", LOOPS)
def test_udpin_locks_onto_the_first_valid_sender_and_a_second_cannot_divert_replies(
    loop_kind: str,
) -> None:
    async def scenario() -> None:
        loop = asyncio.get_running_loop()
        events = Recorder()
        link = VehicleLink(3, 3)
        gcs = FleetTransport({3: link}, {3: ("udpin", "127.0.0.1", 0)}, events)
        await gcs.start()
        target = gcs.local_address(3)
        a_t, a = await loop.create_datagram_endpoint(Collector, local_addr=("127.0.0.1", 0))
        b_t, b = await loop.create_datagram_endpoint(Collector, local_addr=("127.0.0.1", 0))
        try:
            a_addr = a_t.get_extra_info("sockname")[:2]
            b_addr = b_t.get_extra_info("sockname")[:2]
            b_t.sendto(b"not mavlink at all", target)  # garbage first: no lock
            await asyncio.sleep(0.05)
            assert gcs.remote_address(3) is None
            a_t.sendto(MiniPx4(sysid=3).heartbeat(), target)
            await events.wait_for(Connected)
            assert gcs.remote_address(3) == a_addr
            impostor = MiniPx4(sysid=3)
            for _ in range(3):
                b_t.sendto(impostor.heartbeat(), target)
            conflict = await events.wait_for(AddressConflict)
            assert conflict == AddressConflict(3, a_addr, b_addr)
            await asyncio.sleep(0.05)
            assert len(events.of(AddressConflict)) == 1  # reported once
            assert gcs.counters(3).conflicts == 3
            link.arm(gcs.now())
            gcs.flush(3)
            got: list[Any] = []
            while not any(m.get_type() == "COMMAND_LONG" and m.command == 400 for m in got):
                got += messages(await asyncio.wait_for(a.queue.get(), 2.0))
            assert b.queue.empty()  # the second sender never hears a reply
        finally:
            gcs.close()
            a_t.close()
            b_t.close()

    run(scenario, loop_kind)


@pytest.mark.parametrize("loop_kind", LOOPS)
def test_another_vehicle_on_a_shared_port_is_foreign_traffic_not_an_impostor(
    loop_kind: str,
) -> None:
    # PX4 SITL instance 11 sends to instance 9's port (14549) until its own GCS is heard.
    async def scenario() -> None:
        loop = asyncio.get_running_loop()
        events = Recorder()
        link = VehicleLink(10, 10)
        gcs = FleetTransport({10: link}, {10: ("udpin", "127.0.0.1", 0)}, events)
        await gcs.start()
        target = gcs.local_address(10)
        a_t, _ = await loop.create_datagram_endpoint(Collector, local_addr=("127.0.0.1", 0))
        b_t, b = await loop.create_datagram_endpoint(Collector, local_addr=("127.0.0.1", 0))
        try:
            a_t.sendto(MiniPx4(sysid=10).heartbeat(), target)
            await events.wait_for(Connected)
            other = MiniPx4(sysid=12)
            for _ in range(3):
                b_t.sendto(other.heartbeat(), target)
            assert await events.wait_for(WrongSysid) == WrongSysid(12)
            await asyncio.sleep(0.05)
            assert gcs.counters(10).conflicts == 0 and not events.of(AddressConflict)
            assert link.counters.foreign_packets == 3
            assert gcs.remote_address(10) == a_t.get_extra_info("sockname")[:2]
            assert b.queue.empty()  # nothing is answered to the other vehicle
        finally:
            gcs.close()
            a_t.close()
            b_t.close()

    run(scenario, loop_kind)


async def link_hears(link: VehicleLink, received: int, timeout: float = 1.0) -> None:
    """Wait until ``link`` has taken exactly ``received`` valid messages (bounded)."""
    deadline = asyncio.get_running_loop().time() + timeout
    while link.counters.received < received and asyncio.get_running_loop().time() < deadline:
        await asyncio.sleep(0.01)
    assert link.counters.received == received


@pytest.mark.parametrize("loop_kind", LOOPS)
def test_udpin_answers_from_its_own_port_after_the_lock_and_no_other_socket_can_share_it(
    loop_kind: str,
) -> None:
    async def scenario() -> None:
        events = Recorder()
        link = VehicleLink(3, 3, heartbeat_period=0.05)
        gcs = FleetTransport({3: link}, {3: ("udpin", "127.0.0.1", 0)}, events)
        await gcs.start()
        port = gcs.local_address(3)
        heard_from: asyncio.Queue[tuple[bytes, Any]] = asyncio.Queue()

        class Vehicle(asyncio.DatagramProtocol):
            def datagram_received(self, data: bytes, addr: Any) -> None:
                heard_from.put_nowait((data, addr))

        vehicle, _ = await asyncio.get_running_loop().create_datagram_endpoint(
            Vehicle, local_addr=("127.0.0.1", 0)
        )
        try:

            def nobody_else_can_bind() -> None:
                for reuse in (0, 1):  # another process, with SO_REUSEADDR or without
                    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
                        other.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, reuse)
                        with pytest.raises(OSError, match="in use"):
                            other.bind(port)

            nobody_else_can_bind()
            vehicle.sendto(MiniPx4(sysid=3).heartbeat(), port)
            await events.wait_for(Connected)
            nobody_else_can_bind()
            heard = 0
            while heard < 3:  # the GCS heartbeats, from the port the vehicle wrote to
                data, source = await asyncio.wait_for(heard_from.get(), 2.0)
                assert source[:2] == port
                heard += any(m.get_type() == "HEARTBEAT" for m in messages(data))
            before = link.counters.received
            for _ in range(5):  # and what the vehicle sends after the lock still reaches the link
                vehicle.sendto(MiniPx4(sysid=3).heartbeat(), port)
            await link_hears(link, before + 5)
            assert gcs.counters(3).conflicts == 0
        finally:
            gcs.close()
            vehicle.close()

    run(scenario, loop_kind)


@pytest.mark.parametrize("loop_kind", LOOPS)
def test_a_locked_vehicle_whose_port_closes_is_heard_again_when_it_comes_back(
    loop_kind: str,
) -> None:
    async def scenario() -> None:
        events = Recorder()
        link = VehicleLink(3, 3, heartbeat_period=0.05)
        gcs = FleetTransport({3: link}, {3: ("udpin", "127.0.0.1", 0)}, events)
        await gcs.start()
        vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        vehicle.bind(("127.0.0.1", 0))
        address = vehicle.getsockname()
        try:
            vehicle.sendto(MiniPx4(sysid=3).heartbeat(), gcs.local_address(3))
            await events.wait_for(Connected)
            vehicle.close()  # the vehicle process is gone: our heartbeats go nowhere
            await asyncio.sleep(0.2)
            # It reboots on the same port (PX4 SITL does): the link hears it again.
            vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            vehicle.bind(address)
            before = link.counters.received
            for _ in range(5):
                vehicle.sendto(MiniPx4(sysid=3).heartbeat(), gcs.local_address(3))
                await asyncio.sleep(0.02)
            await link_hears(link, before + 5)
            assert gcs.counters(3).conflicts == 0
        finally:
            gcs.close()
            vehicle.close()

    run(scenario, loop_kind)


def test_nothing_is_sent_on_udpin_before_a_vehicle_spoke() -> None:
    async def scenario() -> None:
        gcs = FleetTransport({3: VehicleLink(3, 3)}, {3: ("udpin", "127.0.0.1", 0)}, Recorder())
        await gcs.start()
        try:
            assert gcs.remote_address(3) is None
            assert gcs.counters(3).unsent >= 1  # the first GCS heartbeat had nowhere to go
        finally:
            gcs.close()

    run(scenario)


def test_a_busy_port_is_a_clear_error_naming_the_vehicle() -> None:
    async def scenario() -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
            gcs = FleetTransport(
                {7: VehicleLink(7, 7)}, {7: ("udpin", "127.0.0.1", port)}, Recorder()
            )
            with pytest.raises(
                TransportError, match=f"vehicle 7: cannot open udpin://127.0.0.1:{port}"
            ):
                await gcs.start()

    run(scenario)


def test_udpout_to_nobody_reports_a_socket_error() -> None:
    async def scenario() -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]  # free once closed: nobody listens there
        events = Recorder()
        link = VehicleLink(4, 4)
        gcs = FleetTransport({4: link}, {4: ("udpout", "127.0.0.1", port)}, events)
        await gcs.start()
        try:
            link.arm(gcs.now())
            gcs.flush(4)
            err = await events.wait_for(SocketError)
            assert "vehicle 4" in err.message
        finally:
            gcs.close()

    run(scenario)


class BlockingSocket:
    """The transport's socket, but the kernel "would block" for the next ``block`` sends."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.block = 0
        self.direct = 0

    def send(self, data: bytes) -> int:
        if self.block:
            self.block -= 1
            raise BlockingIOError(11, "Resource temporarily unavailable")
        self.direct += 1
        return self.sock.send(data)


class HoldingTransport:
    """The real transport, reporting ``held`` bytes in its write buffer (as after an EAGAIN)."""

    def __init__(self, transport: asyncio.DatagramTransport) -> None:
        self.transport = transport
        self.held = 0
        self.queued = 0

    def get_write_buffer_size(self) -> int:
        return self.held

    def sendto(self, data: bytes, addr: Any = None) -> None:
        self.queued += 1
        self.transport.sendto(data, addr)

    def close(self) -> None:
        self.transport.close()


@pytest.mark.parametrize("loop_kind", LOOPS)
def test_a_send_the_kernel_would_block_goes_to_the_transport_and_later_ones_queue_behind_it(
    loop_kind: str,
) -> None:
    async def scenario() -> None:
        loop = asyncio.get_running_loop()
        collector = Collector()
        far, _ = await loop.create_datagram_endpoint(lambda: collector, local_addr=("127.0.0.1", 0))
        link = VehicleLink(4, 4, heartbeat_period=60.0)
        gcs = FleetTransport(
            {4: link}, {4: ("udpout", "127.0.0.1", far.get_extra_info("sockname")[1])}, Recorder()
        )
        await gcs.start()
        try:
            await asyncio.wait_for(collector.queue.get(), 1.0)  # the first heartbeat, sent directly
            protocol = gcs._protocols[4]
            sock, transport = BlockingSocket(protocol.sock), HoldingTransport(protocol.transport)
            protocol.sock, protocol.transport = sock, transport  # type: ignore[assignment]
            now = gcs.now()
            sock.block = 1  # the first one: EAGAIN, handed to the transport
            link.set_velocity_ned((1.0, 0.0, 0.0), now)
            gcs.flush(4)
            transport.held = 53  # still in its buffer: the next ones must not overtake it
            link.set_velocity_ned((2.0, 0.0, 0.0), now)
            link.set_velocity_ned((3.0, 0.0, 0.0), now)
            gcs.flush(4)
            transport.held = 0  # drained: straight to the socket again
            link.set_velocity_ned((4.0, 0.0, 0.0), now)
            gcs.flush(4)
            assert (transport.queued, sock.direct) == (3, 1)
            got = [
                messages(await asyncio.wait_for(collector.queue.get(), 1.0))[0] for _ in range(4)
            ]
            assert [m.vx for m in got] == [1.0, 2.0, 3.0, 4.0]
            assert [m.get_seq() for m in got] == [(got[0].get_seq() + k) & 0xFF for k in range(4)]
        finally:
            gcs.close()
            far.close()

    run(scenario, loop_kind)


@pytest.mark.parametrize("loop_kind", LOOPS)
def test_vehicles_already_streaming_when_their_ports_open_are_locked_onto_at_once(
    loop_kind: str,
) -> None:
    async def scenario() -> None:
        agents = range(1, 21)
        vehicles = {a: socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for a in agents}
        beats = {a: MiniPx4(sysid=a).heartbeat() for a in agents}
        for v in vehicles.values():
            v.bind(("127.0.0.1", 0))
            v.setblocking(False)
        held = {a: socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for a in agents}
        for h in held.values():  # 20 free ports, distinct from each other and the vehicles'
            h.bind(("127.0.0.1", 0))
        ports = {a: h.getsockname()[1] for a, h in held.items()}

        async def stream() -> None:  # PX4 SITL is up before the GCS: its datagrams wait

            while True:
                for a, v in vehicles.items():
                    v.sendto(beats[a], ("127.0.0.1", ports[a]))
                await asyncio.sleep(0.001)

        for h in held.values():
            h.close()
        streaming = asyncio.get_running_loop().create_task(stream())
        await asyncio.sleep(0.02)
        gcs = FleetTransport(
            {a: VehicleLink(a, a) for a in agents},
            {a: ("udpin", "127.0.0.1", ports[a]) for a in agents},
            Recorder(),
        )
        try:
            await gcs.start()
            for _ in range(200):  # every one heard and locked onto (bounded)
                if all(gcs.remote_address(a) is not None for a in agents):
                    break
                await asyncio.sleep(0.01)
            for a in agents:
                assert gcs.remote_address(a) == vehicles[a].getsockname()
        finally:
            streaming.cancel()
            gcs.close()
            for v in vehicles.values():
                v.close()

    run(scenario, loop_kind)


def test_every_link_needs_an_endpoint() -> None:
    with pytest.raises(TransportError, match="vehicles \\[5\\]"):
        FleetTransport(
            {4: VehicleLink(4, 4), 5: VehicleLink(5, 5)}, {4: ("udpin", "127.0.0.1", 0)}, Recorder()
        )


def test_speed_scales_the_fleet_clock_and_the_timers() -> None:
    async def scenario() -> None:
        loop = asyncio.get_running_loop()
        sink_t, sink = await loop.create_datagram_endpoint(Collector, local_addr=("127.0.0.1", 0))
        port = sink_t.get_extra_info("sockname")[1]
        link = VehicleLink(8, 8, heartbeat_period=1.0)
        gcs = FleetTransport({8: link}, {8: ("udpout", "127.0.0.1", port)}, Recorder(), speed=10.0)
        await gcs.start()
        try:
            assert gcs.now() == pytest.approx(10.0 * loop.time(), abs=0.05)
            await asyncio.sleep(0.5)  # 5 s of fleet time: about 5 heartbeats, not 1
            beats = 0
            while not sink.queue.empty():
                beats += sum(m.get_type() == "HEARTBEAT" for m in messages(sink.queue.get_nowait()))
            assert 3 <= beats <= 7
        finally:
            gcs.close()
            sink_t.close()

    run(scenario)
    with pytest.raises(TransportError, match="speed"):
        FleetTransport({}, {}, Recorder(), speed=0.0)


# ------------------------------------------------------------------ against vehicle_sim over UDP


def test_a_failing_event_callback_does_not_stall_the_link() -> None:
    async def scenario() -> None:
        loop = asyncio.get_running_loop()
        errors: list[dict[str, Any]] = []
        loop.set_exception_handler(lambda _loop, ctx: errors.append(ctx))
        _, server = await loop.create_datagram_endpoint(
            lambda: VehicleServer(MiniPx4(sysid=3)), local_addr=("127.0.0.1", 0)
        )
        port = server.transport.get_extra_info("sockname")[1]  # type: ignore[union-attr]

        def broken(agent_id: int, event: Event) -> None:
            raise RuntimeError("coordinator bug")

        gcs = FleetTransport({3: VehicleLink(3, 3)}, {3: ("udpout", "127.0.0.1", port)}, broken)
        await gcs.start()
        try:
            for _ in range(200):  # bounded: 2 s
                if server.peer.interval is not None:
                    break
                await asyncio.sleep(0.01)
            assert server.peer.interval == pytest.approx(
                0.02
            )  # SET_MESSAGE_INTERVAL still went out
            assert errors and "coordinator bug" in str(errors[0].get("exception"))
        finally:
            gcs.close()
            server.close()
        gcs.flush(3)  # after close: a no-op, not a crash
        with pytest.raises(TransportError, match="vehicle 99"):
            gcs.flush(99)

    run(scenario)


@pytest.mark.parametrize("loop_kind", LOOPS)
def test_a_stalled_event_loop_does_not_fake_a_lost_link(loop_kind: str) -> None:
    """The vehicle keeps talking while the GCS loop is blocked longer than link_timeout:
    the datagrams waiting in the socket must be read before liveness is judged."""
    import threading

    async def scenario() -> None:
        events = Recorder()
        link = VehicleLink(3, 3, link_timeout=0.2)
        gcs = FleetTransport({3: link}, {3: ("udpin", "127.0.0.1", 0)}, events)
        await gcs.start()
        target = gcs.local_address(3)
        stop = threading.Event()

        def vehicle() -> None:  # a plain thread: it runs while the loop is blocked
            peer = MiniPx4(sysid=3)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                for _ in range(400):  # bounded: 4 s at 100 Hz
                    if stop.is_set():
                        break
                    s.sendto(peer.heartbeat(), target)
                    stop.wait(0.01)

        thread = threading.Thread(target=vehicle, daemon=True)
        thread.start()
        try:
            await events.wait_for(Connected)
            await asyncio.sleep(0.1)
            time.sleep(0.5)
            await asyncio.sleep(0.1)
            assert events.of(LinkLost) == [], events.events
        finally:
            stop.set()
            thread.join(2.0)
            gcs.close()

    run(scenario, loop_kind)


@pytest.mark.parametrize("loop_kind", LOOPS)
def test_a_ticks_frames_go_out_at_once_and_never_ahead_of_what_a_link_queued(
    loop_kind: str,
) -> None:
    async def scenario() -> None:
        loop = asyncio.get_running_loop()
        collectors = [Collector(), Collector()]
        fars = [
            (await loop.create_datagram_endpoint(lambda c=c: c, local_addr=("127.0.0.1", 0)))[0]
            for c in collectors
        ]
        links = {a: VehicleLink(a, a, heartbeat_period=60.0) for a in (1, 2)}
        gcs = FleetTransport(
            links,
            {
                a: ("udpout", "127.0.0.1", f.get_extra_info("sockname")[1])
                for a, f in zip(links, fars, strict=True)
            },
            Recorder(),
        )
        await gcs.start()
        try:
            for c in collectors:
                await asyncio.wait_for(c.queue.get(), 1.0)  # the first heartbeats
            batch = FleetSetpoints(list(links.values()))
            links[2].arm(gcs.now())  # queued on link 2, not yet flushed
            rows, frames, refused = batch.pack_velocity_ned(
                np.array([0, 1]), np.array([[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]), gcs.now()
            )
            assert refused == [] and rows.tolist() == [0, 1]
            gcs.send_frames([1, 2], frames)
            first = messages(await asyncio.wait_for(collectors[0].queue.get(), 1.0))
            assert first[0].get_type() == "SET_POSITION_TARGET_LOCAL_NED" and first[0].vx == 1.0
            got = [
                messages(await asyncio.wait_for(collectors[1].queue.get(), 1.0))[0]
                for _ in range(2)
            ]  # the command link 2 had queued goes first, then the tick's setpoint
            assert [m.get_type() for m in got] == ["COMMAND_LONG", "SET_POSITION_TARGET_LOCAL_NED"]
            assert got[1].get_seq() == (got[0].get_seq() + 1) & 0xFF
            assert links[1].counters.setpoints_sent == links[2].counters.setpoints_sent == 1
        finally:
            gcs.close()
            for f in fars:
                f.close()

    run(scenario, loop_kind)
