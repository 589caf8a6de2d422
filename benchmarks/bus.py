"""Bearing -> command latency through zenoh, and what the bus costs.

    .venv/bin/python benchmarks/bus.py                     # N_f = 10, 100, 300 at 50 Hz, 10 s each
    .venv/bin/python benchmarks/bus.py --followers 300 --seconds 20 --json

The coordinator side (this process) is :class:`gcs_bearing.agent.BusControllers`
in distributed mode: every tick it publishes each follower's β_ij on
``<prefix>/bearing/<i>/<j>`` and waits for the commands on ``<prefix>/cmd/<i>``.
The followers' controllers run in ``--hosts`` separate ``gcs-bearing agent
MISSION --id a-b`` processes (default 1), the command users run: each follower
keeps its own wildcard subscription, and each process evaluates the laws of the
followers that came due together (:class:`gcs_bearing.agent.AgentGroup`).

Latency is one way, bearing published -> command received by the coordinator
(both ends on this machine's clock), so it includes the law and both hops.
CPU is each process's user+system time over the run, as a share of one core.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import socket
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from swarm import swarm_mission  # noqa: E402

from gcs_bearing import formation  # noqa: E402
from gcs_bearing.agent import BusControllers  # noqa: E402
from gcs_bearing.coordinator import follower_bearings  # noqa: E402
from gcs_bearing.mission import parse_mission  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def agents_hosts(mission_dict: dict, port: int, hosts: int, workdir: Path) -> list[subprocess.Popen]:
    """``hosts`` ``gcs-bearing agent MISSION --id a-b`` processes sharing the followers, as users run them."""
    dialled = {**mission_dict, "bus": {**mission_dict["bus"],
                                       "zenoh": {"mode": "peer", "listen": [], "connect": [f"tcp/127.0.0.1:{port}"]}}}
    path = workdir / "agents.yaml"
    path.write_text(yaml.safe_dump(dialled, sort_keys=False))
    followers = [a["id"] for a in mission_dict["agents"] if a["role"] == "follower"]
    shares = [part for part in np.array_split(np.array(followers), hosts) if part.size]
    return [subprocess.Popen([sys.executable, "-m", "gcs_bearing.cli", "agent", str(path),
                              "--id", f"{part[0]}-{part[-1]}"]) for part in shares]


async def measure(n_followers: int, rate: float, seconds: float, hosts: int) -> dict:
    n = n_followers + 2
    port = free_port()
    prefix = f"bench/bus{os.getpid()}_{n}"
    raw = swarm_mission(n, rate_hz=rate, prefix=prefix, bus_listen=[f"tcp/127.0.0.1:{port}"])
    mission = parse_mission(raw, "bench")
    workdir = Path(tempfile.mkdtemp(prefix="gcs-bus-bench-"))
    procs = agents_hosts(raw, port, hosts, workdir)
    bus = BusControllers(mission, distributed=True, answer_timeout=0.9 / rate)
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
            rows = follower_bearings(geo.ids, pairs, formation.bearings(p, pairs), np.full(len(pairs), float(k)),
                                     t=k * period)
            sent = time.time()
            bus.publish(rows, now=float(k))
            expected += len(rows)
            for cmd in bus.commands(float(k)).values():
                if cmd.stamp == float(k):
                    answered += 1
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
        "bearing_keys": int(len(pairs)),
        "ticks": ticks,
        "p50_ms": float(np.percentile(lat, 50)) if lat.size else None,
        "p99_ms": float(np.percentile(lat, 99)) if lat.size else None,
        "max_ms": float(lat.max()) if lat.size else None,
        "loss": 1.0 - answered / expected if expected else None,
        "coordinator_bus_cpu": (cpu1[0] - cpu0[0]) / wall,
        "agents_cpu": (cpu1[1] - cpu0[1]) / wall,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--followers", type=int, nargs="*", default=[10, 100, 300])
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--hosts", type=int, default=1,
                    help="agent processes sharing the followers (`gcs-bearing agent --id a-b` each)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rows = [asyncio.run(measure(n, args.rate, args.seconds, args.hosts)) for n in args.followers]
    if args.json:
        print(json.dumps(rows))
        return
    print(f"{'N_f':>5} {'keys':>6} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} {'loss':>7} {'coord cpu':>10} {'agents cpu':>10}")
    for r in rows:
        print(f"{r['followers']:>5} {r['bearing_keys']:>6} {r['p50_ms']:>8.2f} {r['p99_ms']:>8.2f} {r['max_ms']:>8.2f} "
              f"{r['loss']:>7.2%} {r['coordinator_bus_cpu']:>10.1%} {r['agents_cpu']:>10.1%}")


if __name__ == "__main__":
    main()
