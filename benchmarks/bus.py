"""Bearing -> command latency through zenoh, and what the bus costs.

    .venv/bin/python benchmarks/bus.py                     # N_f = 10, 100, 300 at 50 Hz, 10 s each
    .venv/bin/python benchmarks/bus.py --followers 300 --seconds 20 --json

The coordinator side (this process) is :class:`gcs_bearing.bus.controllers.BusControllers`
in distributed mode: every tick it publishes each follower's bearings on
``<prefix>/bearings/<i>`` and waits (on its event loop) for the commands on ``<prefix>/cmd/<i>``.
The followers' controllers run in ``--hosts`` separate ``gcs-bearing agent
MISSION --id a-b`` processes (default 1), the command users run: each process holds one
subscription for its followers and evaluates the laws of the followers that came due
together (:class:`gcs_bearing.bus.agent.AgentHost`).

Latency is one way, bearing published -> command received by the coordinator
(both ends on this machine's clock), so it includes the law and both hops.
CPU is each process's user+system time over the run, as a share of one core.

    .venv/bin/python benchmarks/bus.py --floor   # what zenoh alone costs, same keys and rate

``--floor`` measures the bus without any of our code: this process puts the same
``<prefix>/bearings/<i>`` keys with payloads of a bearings payload's size at the same
rate, and a second process holds one wildcard subscription, as an agents host does.
``python``: its callback only counts, and puts one ``ack`` when a tick's last sample is
in (latency = first put -> ack back, so both hops). ``zenoh``: a channel subscription
that is never read, so zenoh receives, routes and queues every sample but Python never
sees one (its CPU is zenoh's own receive cost). This is the floor any Python agents
host stands on.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from swarm import swarm_mission

from gcs_bearing.bus.controllers import BusControllers
from gcs_bearing.control import formation
from gcs_bearing.control.follower import BearingRows
from gcs_bearing.mission import parse_mission


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def agents_hosts(
    mission_dict: dict, port: int, hosts: int, workdir: Path
) -> list[subprocess.Popen]:
    """``hosts`` ``gcs-bearing agent MISSION --id a-b`` processes sharing the followers,
    as users run them."""
    dialled = {
        **mission_dict,
        "bus": {
            **mission_dict["bus"],
            "zenoh": {"mode": "peer", "listen": [], "connect": [f"tcp/127.0.0.1:{port}"]},
        },
    }
    path = workdir / "agents.yaml"
    path.write_text(yaml.safe_dump(dialled, sort_keys=False))
    followers = [a["id"] for a in mission_dict["agents"] if a["role"] == "follower"]
    shares = [part for part in np.array_split(np.array(followers), hosts) if part.size]
    return [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "gcs_bearing.cli",
                "agent",
                str(path),
                "--id",
                f"{part[0]}-{part[-1]}",
            ]
        )
        for part in shares
    ]


async def measure(n_followers: int, rate: float, seconds: float, hosts: int) -> dict:
    n = n_followers + 2
    port = free_port()
    prefix = f"bench/bus{os.getpid()}_{n}"
    raw = swarm_mission(n, rate_hz=rate, prefix=prefix, bus_listen=[f"tcp/127.0.0.1:{port}"])
    mission = parse_mission(raw, "bench")
    workdir = Path(tempfile.mkdtemp(prefix="gcs-bus-bench-"))
    procs = agents_hosts(raw, port, hosts, workdir)
    bus = BusControllers(mission, distributed=True)
    try:
        await bus.wait_for_agents(timeout=60)
        geo = mission.geometry()
        pairs, _ = formation.follower_edges(geo.edges, geo.n_leaders)
        rng = np.random.default_rng(0)
        period = 1.0 / rate
        latencies: list[float] = []
        answered = 0
        expected = 0
        ticks = int(seconds * rate)
        cpu0 = (cpu_seconds(os.getpid()), sum(cpu_seconds(p.pid) for p in procs))
        start = time.monotonic()
        for k in range(ticks):
            target = start + k * period
            delay = target - time.monotonic()
            if delay > 0:
                await asyncio.sleep(delay)
            p = geo.p_star + rng.normal(scale=0.3, size=geo.p_star.shape)
            rows = BearingRows(
                formation.bearings(p, pairs), np.full(len(pairs), float(k)), k * period, float(k)
            )
            sent = time.time()
            bus.publish(rows)
            await bus.wait(0.9 * period)
            expected += len(bus.layout.followers)
            answered += int((bus.commands().stamp == float(k)).sum())
            # arrival time of each command of this tick
            for _key, arrived in list(bus.last_arrivals.items()):
                if arrived >= sent:
                    latencies.append(arrived - sent)
            bus.last_arrivals.clear()
        wall = time.monotonic() - start
        cpu1 = (cpu_seconds(os.getpid()), sum(cpu_seconds(p.pid) for p in procs))
    finally:
        bus.close()
        for proc in procs:
            proc.send_signal(signal.SIGTERM)
        for proc in procs:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        shutil.rmtree(workdir, ignore_errors=True)
    lat = np.array(latencies) * 1e3
    return {
        "followers": n_followers,
        "agent_processes": len(procs),
        "rate_hz": rate,
        "bearing_samples_per_tick": len(bus.layout.followers),
        "ticks": ticks,
        "p50_ms": float(np.percentile(lat, 50)) if lat.size else None,
        "p99_ms": float(np.percentile(lat, 99)) if lat.size else None,
        "max_ms": float(lat.max()) if lat.size else None,
        "loss": 1.0 - answered / expected if expected else None,
        "coordinator_bus_cpu": (cpu1[0] - cpu0[0]) / wall,
        "agents_cpu": (cpu1[1] - cpu0[1]) / wall,
    }


FLOOR_SUBSCRIBER = r"""
import json, sys, time, zenoh
mode, endpoint, prefix, per_tick = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
config = zenoh.Config()
config.insert_json5("mode", '"peer"')
config.insert_json5("connect/endpoints", json.dumps([endpoint]))
config.insert_json5("scouting/multicast/enabled", "false")
session = zenoh.open(config)
ack = session.declare_publisher(prefix + "/ack")
seen = [0]
def on_sample(sample):
    sample.payload.to_bytes()
    str(sample.key_expr)
    seen[0] += 1
    if seen[0] == per_tick:
        seen[0] = 0
        ack.put(b"")
if mode == "python":
    sub = session.declare_subscriber(prefix + "/bearings/*", on_sample)
else:
    sub = session.declare_subscriber(prefix + "/bearings/*", zenoh.handlers.RingChannel(1))
ack.put(b"ready")
time.sleep(3600)
"""


def floor(n_followers: int, rate: float, seconds: float, mode: str) -> dict:
    """Bare zenoh at the benchmark's key count and rate (module docstring, ``--floor``)."""
    import threading

    import zenoh

    n = n_followers + 2
    raw = swarm_mission(n, rate_hz=rate, prefix="floor")
    geo = parse_mission(raw, "bench").geometry()
    pairs, _ = formation.follower_edges(geo.edges, geo.n_leaders)
    port = free_port()
    prefix = f"bench/floor{os.getpid()}_{n}_{mode}"
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    config.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(config)
    acks: list[float] = []
    ready = threading.Event()

    def on_ack(sample: zenoh.Sample) -> None:
        if sample.payload.to_bytes() == b"ready":
            ready.set()
        else:
            acks.append(time.time())

    ack_sub = session.declare_subscriber(f"{prefix}/ack", on_ack)
    followers = [int(i) for i in geo.ids[geo.n_leaders :]]
    pubs = [session.declare_publisher(f"{prefix}/bearings/{i}") for i in followers]
    # A bearings payload's size for the mean degree: a 32-byte header, then d floats and an id
    # per neighbour.
    degree = len(pairs) / len(followers)
    payload = bytes(32 + round(degree * (8 * geo.d + 4)))
    child = subprocess.Popen(
        [
            sys.executable,
            "-c",
            FLOOR_SUBSCRIBER,
            mode,
            f"tcp/127.0.0.1:{port}",
            prefix,
            str(len(pubs)),
        ]
    )
    try:
        if not ready.wait(30):
            raise RuntimeError("the floor subscriber did not come up within 30 s")
        time.sleep(1.0)  # the subscription's routes settle
        period = 1.0 / rate
        ticks = int(seconds * rate)
        latencies = []
        cpu0, start = cpu_seconds(child.pid), time.monotonic()
        for k in range(ticks):
            delay = start + k * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            before = len(acks)
            sent = time.time()
            for pub in pubs:
                pub.put(payload)
            if mode == "python":
                deadline = time.monotonic() + 0.9 * period
                while len(acks) == before and time.monotonic() < deadline:
                    time.sleep(0.0002)
                if len(acks) > before:
                    latencies.append(acks[before] - sent)
        wall = time.monotonic() - start
        cpu = (cpu_seconds(child.pid) - cpu0) / wall
    finally:
        child.kill()
        child.wait()
        ack_sub.undeclare()
        session.close()
    lat = np.array(latencies) * 1e3
    return {
        "followers": n_followers,
        "bearing_samples_per_tick": len(pubs),
        "mode": mode,
        "ticks": ticks,
        "p50_ms": float(np.percentile(lat, 50)) if lat.size else None,
        "p99_ms": float(np.percentile(lat, 99)) if lat.size else None,
        "ticks_answered": int(lat.size),
        "subscriber_cpu": cpu,
        "subscriber_us_per_sample": cpu / (rate * len(pubs)) * 1e6,
    }


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--followers", type=int, nargs="*", default=[10, 100, 300])
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument(
        "--hosts",
        type=int,
        default=1,
        help="agent processes sharing the followers (`gcs-bearing agent --id a-b` each)",
    )
    ap.add_argument("--json", action="store_true")
    ap.add_argument(
        "--floor", action="store_true", help="bare zenoh at the same keys and rate (docstring)"
    )
    args = ap.parse_args()
    if args.floor:
        found = [
            floor(n, args.rate, args.seconds, mode)
            for n in args.followers
            for mode in ("python", "zenoh")
        ]
        if args.json:
            print(json.dumps(found))
            return
        print(
            f"{'N_f':>5} {'samples':>7} {'subscriber':>10} {'p50 ms':>8} {'p99 ms':>8} "
            f"{'answered':>9} {'sub cpu':>8} {'µs/sample':>9}"
        )
        for r in found:
            p50 = "-" if r["p50_ms"] is None else f"{r['p50_ms']:.2f}"
            p99 = "-" if r["p99_ms"] is None else f"{r['p99_ms']:.2f}"
            answered = f"{r['ticks_answered']}/{r['ticks']}" if r["mode"] == "python" else "-"
            print(
                f"{r['followers']:>5} {r['bearing_samples_per_tick']:>6} {r['mode']:>10} "
                f"{p50:>8} {p99:>8} {answered:>9} "
                f"{r['subscriber_cpu']:>8.1%} {r['subscriber_us_per_sample']:>9.2f}"
            )
        return
    rows = [asyncio.run(measure(n, args.rate, args.seconds, args.hosts)) for n in args.followers]
    if args.json:
        print(json.dumps(rows))
        return
    print(
        f"{'N_f':>5} {'samples':>7} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} {'loss':>7} "
        f"{'coord cpu':>10} {'agents cpu':>10}"
    )
    for r in rows:
        print(
            f"{r['followers']:>5} {r['bearing_samples_per_tick']:>6} "
            f"{r['p50_ms']:>8.2f} {r['p99_ms']:>8.2f} {r['max_ms']:>8.2f} "
            f"{r['loss']:>7.2%} {r['coordinator_bus_cpu']:>10.1%} {r['agents_cpu']:>10.1%}"
        )


if __name__ == "__main__":
    main()
