"""CPU cost of ``vehicle-sim`` flying N vehicles in real time.

    .venv/bin/python benchmarks/stub_cpu.py                 # N = 10, 100, 300; 10 s each
    .venv/bin/python benchmarks/stub_cpu.py --sizes 300 --seconds 20 --no-faults

For each N it writes a mission of N agents (2 leaders, N - 2 followers, 3D, with the paper's
case-1 drift (71) and fault (72) unless ``--no-faults``; agents above 255 reuse sysids, on
their own endpoints), starts ``vehicle-sim`` at speed 1, and runs a receiver in another
process bound on every agent's endpoint that counts LOCAL_POSITION_NED frames (by walking
MAVLink 2 headers, no full decode). After a warm-up it prints:

- the stub's CPU share of one core: (utime + stime) from /proc/<pid>/stat over wall time;
- the LOCAL_POSITION_NED rate per vehicle the receiver saw (target 50 Hz), the slowest vehicle's
  rate, the datagrams per second received, and the datagrams per second the stub says it sent
  (over its whole run, from its ``--verbose`` exit line; simulation time = wall time at speed 1).

The machine is shared: the receiver needs CPU too, and with 2 cores a busy neighbour shows up
as a lower rate. Compare ``sent/s`` with ``received/s`` to tell the two apart.

Target: 300 vehicles within one core (cpu < 100 %) at ~50 Hz each.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import selectors
import socket
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from vehicle_sim.testing import SimProcess, cpu_seconds, free_port_block  # noqa: E402

DRIFT = ["t*sin(i*px*pi/8)/(3*(t+1))", "t*cos(i*py*pi/8)/(3*(t+1))", "0"]
FAULT = ["(t+2)*cos(t+(i-1)*pi/15)/(6*(t+1))", "(t+2)*sin(t+(i-1)*pi/15)/(6*(t+1))", "0"]
LPN_ID = 32


def mission(n: int, faults: bool) -> dict[str, Any]:
    agents: list[dict[str, Any]] = [
        {"id": 1, "role": "leader", "target": [0.0, 0.0, 10.0]},
        {"id": 2, "role": "leader", "target": [50.0, 0.0, 10.0]},
    ]
    side = int(n**0.5) + 1
    for k in range(n - 2):
        x, y = 2.0 + 3.0 * (k % side), 5.0 + 3.0 * (k // side)
        agents.append(
            {"id": k + 3, "role": "follower", "target": [x, y, 10.0], "initial": [x, y - 0.5, 10.0]}
        )
    edges = [[1, a["id"]] for a in agents[2:]] + [[2, a["id"]] for a in agents[2:]]
    ports = free_port_block(range(1, n + 1))
    # Every vehicle streams to a passive receiver from boot: an explicit udpin endpoint each
    # (PX4 SITL's own instances above 9 would all send to base_port + 9).
    base = ports["base_port"]
    entries = [
        {"id": i, "connection": f"udpin://127.0.0.1:{base + i - 1}"}
        | ({"sysid": (i - 1) % 255 + 1} if i >= 256 else {})
        for i in range(1, n + 1)
    ]
    data: dict[str, Any] = {
        "name": f"bench{n}",
        "dimension": 3,
        "agents": agents,
        "edges": edges,
        "vehicles": {**ports, "entries": entries},
        "simulation": {},
    }
    if faults:
        data["simulation"].update(nonlinearity=DRIFT, fault=FAULT)
    return data


def receiver(ports: list[int], seconds: float, ready: Any, go: Any, result: Any) -> None:
    sel = selectors.DefaultSelector()
    socks = []
    for p in ports:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        s.bind(("127.0.0.1", p))
        s.setblocking(False)
        sel.register(s, selectors.EVENT_READ, len(socks))
        socks.append(s)
    ready.set()
    counts = [0] * len(ports)
    datagrams = 0
    end = time.monotonic() + 600.0
    counting = False
    while True:
        now = time.monotonic()
        if now >= end:
            break
        if not counting and go.is_set():
            counts = [0] * len(ports)
            datagrams = 0
            counting = True
            end = now + seconds
        for key, _ in sel.select(timeout=0.05):
            s = key.fileobj
            k = key.data
            for _ in range(64):
                try:
                    data = s.recv(65536)  # type: ignore[union-attr]
                except BlockingIOError:
                    break
                datagrams += 1
                i, n = 0, len(data)
                while i + 12 <= n and data[i] == 0xFD:  # MAVLink 2 frames, unsigned
                    length = data[i + 1]
                    msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
                    if msgid == LPN_ID:
                        counts[k] += 1
                    i += 12 + length + (13 if data[i + 2] & 1 else 0)
    result.put((counts, datagrams, seconds))
    for s in socks:
        s.close()


def run(n: int, seconds: float, warmup: float, faults: bool) -> dict[str, float]:
    import yaml

    with tempfile.TemporaryDirectory() as tmp:
        data = mission(n, faults)
        path = Path(tmp) / f"bench{n}.yaml"
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        base = data["vehicles"]["base_port"]
        ports = [base + i - 1 for i in range(1, n + 1)]
        ctx = mp.get_context("spawn")
        ready, go, result = ctx.Event(), ctx.Event(), ctx.Queue()
        rx = ctx.Process(target=receiver, args=(ports, seconds, ready, go, result))
        rx.start()
        try:
            ready.wait(30)
            sim = SimProcess(
                path, "--verbose", ready_timeout=120
            )  # loading 300 agents takes a while
            with sim:
                time.sleep(warmup)
                go.set()
                c0, w0 = cpu_seconds(sim.pid), time.monotonic()
                time.sleep(seconds)
                c1, w1 = cpu_seconds(sim.pid), time.monotonic()
                counts, datagrams, span = result.get(timeout=seconds + 30)
            summary = sim.stderr_lines[-1] if sim.stderr_lines else ""
        finally:
            rx.join(10)
            if rx.is_alive():
                rx.kill()
    rates = [c / span for c in counts]
    # "vehicle-sim: t=12.3 s, received 0 datagrams (0 garbage), sent 4567 datagrams"
    words = summary.replace("=", " ").split()
    try:
        sent_rate = float(words[words.index("sent") + 1]) / float(words[words.index("t") + 1])
    except (ValueError, IndexError):
        sent_rate = float("nan")
    return {
        "n": n,
        "cpu": (c1 - c0) / (w1 - w0),
        "lpn_hz": sum(rates) / len(rates),
        "lpn_hz_min": min(rates),
        "datagrams_s": datagrams / span,
        "sent_s": sent_rate,
    }


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 300])
    ap.add_argument("--seconds", type=float, default=10.0, help="measured wall time per size")
    ap.add_argument("--warmup", type=float, default=3.0)
    ap.add_argument("--no-faults", action="store_true", help="mission without drift and fault")
    args = ap.parse_args()
    print(
        f"{'N':>5} {'cpu (1 core)':>13} {'LPN Hz/vehicle':>15} {'slowest':>8} {'received/s':>11} "
        f"{'sent/s':>8}"
    )
    for n in args.sizes:
        r = run(n, args.seconds, args.warmup, not args.no_faults)
        print(
            f"{n:>5} {r['cpu'] * 100:>12.1f}% {r['lpn_hz']:>15.1f} {r['lpn_hz_min']:>8.1f} "
            f"{r['datagrams_s']:>11.0f} {r['sent_s']:>8.0f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
