"""What one MAVLink link costs: codec micro-benchmarks and the real-UDP receive path.

    .venv/bin/python benchmarks/link.py                    # codec + N = 10, 100, 300 over UDP
    .venv/bin/python benchmarks/link.py --vehicles 300 --per-vehicle 500 --loop asyncio

Part 1 (in memory, best of 7): ``VehicleLink.receive_datagram`` on one
LOCAL_POSITION_NED per datagram and on PX4-style datagrams of four frames (three
handled, one only CRC-checked), against bare ``parse_buffer``; then
``set_velocity_ned`` (check + pack + queue) and ``poll``.

Part 2 (real UDP on 127.0.0.1): one :class:`FleetTransport` with N udpin links;
a child process blasts LOCAL_POSITION_NED from one socket per vehicle. The
figure is this process's CPU time per datagram delivered as a
``PositionReceived`` event: socket read, frame walk, decode, event, timer
re-arm. 300 vehicles at 50 Hz is 15 000 datagrams/s, so multiply by 15 000 to
get the share of one core the receive path needs at the scale goal.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import socket
import subprocess
import sys
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.mavlink import inbound
from gcs_bearing.mavlink.events import PositionReceived
from gcs_bearing.mavlink.link import FAST_CRC, VehicleLink
from gcs_bearing.mavlink.transport import FleetTransport

SENDER = r"""
import socket, sys, time
from pymavlink.dialects.v20 import common as m
ports = [int(p) for p in sys.argv[1].split(",")]; per = int(sys.argv[2])
socks = []
for port in ports:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.connect(("127.0.0.1", port))
    socks.append(s)
macs = [m.MAVLink(None, k % 250 + 1, 1) for k in range(len(ports))]  # sysids reused past 250
for s, mac in zip(socks, macs):
    s.send(m.MAVLink_heartbeat_message(2, 12, 129, 393216, 4, 3).pack(mac))
deadline = time.monotonic() + 60.0
for r in range(per):
    for s, mac in zip(socks, macs):
        s.send(m.MAVLink_local_position_ned_message(r, 1.0, 2.0, -3.0, 0, 0, 0).pack(mac))
    if r % 10 == 0:
        time.sleep(0.002)  # let the receiver keep up; its socket buffers are finite
    if time.monotonic() > deadline:
        break
"""


def best(fn: Callable[[], object], reps: int = 7) -> float:
    b = float("inf")
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        b = min(b, time.perf_counter() - t)
    return b


def codec() -> None:
    peer = mavlink2.MAVLink(None, 3, 1)
    single = [
        mavlink2.MAVLink_local_position_ned_message(k, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3).pack(peer)
        for k in range(5000)
    ]
    multi = [
        b"".join(
            mavlink2.MAVLink_local_position_ned_message(k, 1.0, 2.0, -3.0, 0, 0, 0).pack(peer)
            for _ in range(3)
        )
        + mavlink2.MAVLink_attitude_message(k, 0, 0, 0, 0, 0, 0).pack(peer)
        for k in range(2000)
    ]
    print(f"fastcrc in use: {FAST_CRC}")
    for name, dgs, frames in (("1 frame/datagram", single, 1), ("4 frames/datagram", multi, 4)):
        link = VehicleLink(3, 3)
        fast = best(lambda: [link.receive_datagram(d, 0.0) for d in dgs])  # noqa: B023
        walker = inbound.split_frames
        inbound.split_frames = lambda data: None  # force pymavlink's byte parser
        try:
            slow = best(lambda: [link.receive_datagram(d, 0.0) for d in dgs])  # noqa: B023
        finally:
            inbound.split_frames = walker
        mav = mavlink2.MAVLink(None)
        mav.robust_parsing = True
        bare = best(lambda: [mav.parse_buffer(d) for d in dgs])  # noqa: B023
        n = len(dgs) * frames
        print(
            f"receive_datagram, {name}: {n / fast:>9,.0f} frames/s "
            f"(via parse_buffer {n / slow:,.0f}; bare parse_buffer {n / bare:,.0f})"
        )
    link = VehicleLink(3, 3)
    n = 20000

    def setpoints() -> None:
        for k in range(n):
            link.set_velocity_ned((1.0, 2.0, 3.0), k * 1e-3)
            if k & 63 == 0:
                link.datagrams_to_send()

    t = best(setpoints, 3)
    print(f"set_velocity_ned (check, pack, queue): {n / t:>9,.0f} /s ({t / n * 1e6:.1f} µs)")
    t = best(lambda: [link.poll(k * 1e-3) for k in range(n)], 3)
    print(f"poll: {n / t:>9,.0f} /s ({t / n * 1e6:.2f} µs)")


async def udp(n_vehicles: int, per: int, loop_name: str) -> None:
    got = 0
    total = n_vehicles * per
    done: asyncio.Future[None] = asyncio.get_running_loop().create_future()

    def on_event(agent: int, event: object) -> None:
        nonlocal got
        if isinstance(event, PositionReceived):
            got += 1
            if got >= total and not done.done():
                done.set_result(None)

    # Beyond 250 vehicles sysids repeat; vehicles are told apart by endpoint.
    links = {a: VehicleLink(a, (a - 1) % 250 + 1) for a in range(1, n_vehicles + 1)}
    fleet = FleetTransport(links, {a: ("udpin", "127.0.0.1", 0) for a in links}, on_event)
    await fleet.start()
    for proto in fleet._protocols.values():  # room for the burst in the kernel
        sock = proto.transport.get_extra_info("socket")  # type: ignore[union-attr]
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    ports = ",".join(str(fleet.local_address(a)[1]) for a in links)
    c0, w0 = time.process_time(), time.perf_counter()
    child = subprocess.Popen([sys.executable, "-c", SENDER, ports, str(per)])
    with contextlib.suppress(TimeoutError):
        await asyncio.wait_for(done, 60.0)
    c1, w1 = time.process_time(), time.perf_counter()
    try:
        child.wait(10)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        fleet.close()
    cpu_us = (c1 - c0) / max(got, 1) * 1e6
    print(
        f"UDP receive path, {loop_name}, N={n_vehicles:>3}: {got}/{total} datagrams in "
        f"{w1 - w0:.2f} s; {cpu_us:.1f} µs CPU each -> {cpu_us * 15000 / 1e4:.0f}% of a core "
        "at 300 vehicles x 50 Hz"
    )


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--vehicles", type=int, action="append", help="N (repeatable); default 10, 100, 300"
    )
    ap.add_argument("--per-vehicle", type=int, default=200, help="datagrams each vehicle sends")
    ap.add_argument("--loop", choices=["uvloop", "asyncio"], default="uvloop")
    ap.add_argument("--no-codec", action="store_true", help="skip the in-memory part")
    args = ap.parse_args()
    if not args.no_codec:
        codec()
    for n in args.vehicles or [10, 100, 300]:
        if args.loop == "uvloop":
            import uvloop

            uvloop.run(udp(n, args.per_vehicle, "uvloop"))
        else:
            asyncio.run(udp(n, args.per_vehicle, "asyncio"))


if __name__ == "__main__":
    main()
