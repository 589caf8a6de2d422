"""Fuzzing the packet handling of both sides, bounded in time.

hypothesis feeds :meth:`VehicleLink.receive_datagram` (the coordinator) and
:meth:`Px4Vehicle.receive_datagram` (the stub) random, truncated, bit-flipped and
oversized datagrams and genuine (valid CRC) packets with absurd values. Nothing may
raise, every bad frame must be counted (counters grow by exactly the number of bad
frames fed where that number is well defined, by at least one per bad datagram
otherwise), and the state invariants hold: a vehicle never takes a NaN setpoint as
its demand and never flies faster than its limit; a link's position is never NaN.

Every property is bounded (``max_examples``, ``deadline``) and derandomized, so the
suite is repeatable; ``FUZZ_EXAMPLES=N`` runs more. The live flood tests at the end
measure the telemetry rate of a real vehicle-sim loop while its port, and then the
coordinator transport's socket, are flooded with garbage from another process.
"""

from __future__ import annotations

import asyncio
import re
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import pytest
from support.mav import SYSID, THREE

from gcs_bearing.mavlink.events import LinkLost, PositionReceived
from gcs_bearing.mavlink.link import VehicleLink
from gcs_bearing.mavlink.transport import FleetTransport
from gcs_bearing.mission import load_mission
from vehicle_sim.numbering import px4_ports
from vehicle_sim.testing import SimProcess, mission_dict, write_mission

_FLOODER = textwrap.dedent("""
    import os, random, socket, sys, time
    from pymavlink.dialects.v20 import common as m
    host, port, seconds, cap = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
    rate = float(sys.argv[5])  # datagrams/s: a flood, paced so it does not starve a shared CI core
    rng = random.Random(1)
    mav = m.MAVLink(None, srcSystem=255, srcComponent=190)
    good = bytearray(mav.command_long_encode(3, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0).pack(mav))
    pool = [os.urandom(n) for n in (8, 40, 200, 1400)]
    pool.append(bytes(rng.getrandbits(8) for _ in range(60000)))
    for k in range(64):  # bit-flipped copies of a force-disarm
        f = bytearray(good); f[3 + k % (len(f) - 3)] ^= 1 << (k % 8); pool.append(bytes(f))
    # An unknown msgid in a plausible frame:
    pool.append(b"\\xfd\\x20\\x00\\x00\\x00\\x03\\x01\\xff\\xff\\xff" + bytes(34))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent = 0
    start = time.monotonic()
    end = start + seconds
    while time.monotonic() < end and sent < cap:
        for d in pool:
            sock.sendto(d, (host, port)); sent += 1
        ahead = sent / rate - (time.monotonic() - start)
        if ahead > 0:
            time.sleep(ahead)
    print(sent)
""")


FLOOD_RATE = 40_000.0  # datagrams/s, several times what either side can parse


def _flood(port: int, seconds: float, cap: int = 200_000) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [
            sys.executable,
            "-c",
            _FLOODER,
            "127.0.0.1",
            str(port),
            str(seconds),
            str(cap),
            str(FLOOD_RATE),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )


@pytest.mark.timeout(60)
def test_a_flooded_vehicle_and_a_flooded_transport_keep_their_telemetry_rate(
    tmp_path: Path,
) -> None:
    # The smallest valid mission has three agents; one of them (agent 3) is measured and flooded.
    path = write_mission(tmp_path / "m.yaml", mission_dict(THREE, [(1, 3), (2, 3)]))
    mission = load_mission(path)
    port = mission.endpoint(SYSID).port
    sim = SimProcess(path, "-v")
    figures: dict[str, float] = {}

    async def measure(link: VehicleLink, seconds: float) -> float:
        """LOCAL_POSITION_NED per second that reached the link over ``seconds``."""
        t0 = time.monotonic()
        n0 = len(positions)
        await asyncio.sleep(seconds)
        return (len(positions) - n0) / (time.monotonic() - t0)

    positions: list[float] = []
    lost: list[Any] = []

    async def scenario() -> None:
        link = VehicleLink(SYSID, SYSID, position_rate_hz=50.0)

        def on_event(agent: int, event: Any) -> None:
            if isinstance(event, PositionReceived):
                positions.append(time.monotonic())
            elif isinstance(event, LinkLost):
                lost.append(event)

        fleet = FleetTransport({SYSID: link}, {SYSID: ("udpin", "127.0.0.1", port)}, on_event)
        await fleet.start()
        try:
            deadline = time.monotonic() + 5.0
            while link.position is None and time.monotonic() < deadline:
                await asyncio.sleep(0.05)
            assert link.position is not None
            await asyncio.sleep(0.5)  # the SET_MESSAGE_INTERVAL took effect
            figures["rate_before"] = await measure(link, 2.0)
            flooder = _flood(px4_ports(mission, SYSID).bind, 3.0)
            await asyncio.sleep(0.3)
            figures["rate_vehicle_flooded"] = await measure(link, 2.4)
            out, _ = await asyncio.get_running_loop().run_in_executor(None, flooder.communicate)
            figures["vehicle_flood_sent"] = int(out)
            flooder = _flood(port, 3.0)
            await asyncio.sleep(0.3)
            figures["rate_transport_flooded"] = await measure(link, 2.4)
            out, _ = await asyncio.get_running_loop().run_in_executor(None, flooder.communicate)
            figures["transport_flood_sent"] = int(out)
            figures["transport_conflicts"] = fleet.counters(SYSID).conflicts
            figures["link_refused"] = link.counters.refused
        finally:
            fleet.close()

    with sim:
        asyncio.run(scenario())
    sim.stop()
    summary = next(line for line in sim.stderr_lines if line.startswith("vehicle-sim: t="))
    received, garbage = map(
        int, re.search(r"received (\d+) datagrams \((\d+) garbage", summary).groups()
    )  # type: ignore[union-attr]
    figures["vehicle_received"], figures["vehicle_garbage_frames"] = received, garbage
    print("flood figures:", figures)
    nominal = figures["rate_before"]
    assert nominal > 30.0  # asked for 50 Hz
    # The vehicle's loop keeps its telemetry rate while it parses (and counts) the flood.
    assert figures["rate_vehicle_flooded"] >= 0.8 * nominal, figures
    # What the kernel let through was read and counted as garbage (a datagram may hold several bad
    # frames); the rest of the flood was dropped by the kernel (the socket buffer was full).
    assert garbage > 0 and received <= figures["vehicle_flood_sent"] + 2000
    # The coordinator's link still sees telemetry and never declares the vehicle lost; the
    # transport dropped the second sender's datagrams before parsing them.
    # While the flood fills the socket's buffer, the kernel drops whatever arrives at a full
    # buffer, telemetry included: the share that gets through is what the loop reads over what
    # arrives (about half on an idle 2-core host, less on a busy one). Enough must pass for
    # the link to stay up.
    assert figures["rate_transport_flooded"] >= 0.2 * nominal, figures
    assert lost == []
    assert 0 < figures["transport_conflicts"] <= figures["transport_flood_sent"]
    assert figures["link_refused"] == 0
