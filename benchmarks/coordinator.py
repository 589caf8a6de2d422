"""Coordinator benchmark: `gcs-bearing run`'s daemon against a vehicle-sim child, N vehicles.

For each N (default 10, 100, 300) it writes a swarm mission (benchmarks/swarm.py: N - 2
followers on a grid, two leaders, three bearings per follower, 50 Hz, faults on) on a
free port block, starts ``vehicle-sim`` (speed 1) as a child process, runs the
coordinator daemon in this process until ``--until`` seconds of forming, and prints:

- setpoint rate achieved per vehicle while forming, Hz (the target is control.rate_hz)
- the coordinator's CPU share (process CPU time / wall time while forming, 1.0 = one core)
- telemetry age at the moment a setpoint is computed, p50/p99, ms
- tick to wire (tick start to the last sendto of that tick), p50/p99, ms
- where a tick's wall time goes: step (sensor + controllers + law), pack (codec),
  send (sendto); the rest of the CPU is the receive path (parse + link) and asyncio

    .venv/bin/python benchmarks/coordinator.py            # N = 10, 100, 300
    .venv/bin/python benchmarks/coordinator.py 10 --until 5
"""

from __future__ import annotations

import argparse
import asyncio
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))

from swarm import swarm_mission

from gcs_bearing.fleet.daemon import Daemon
from gcs_bearing.fleet.sequence import SequenceConfig
from gcs_bearing.mission import load_mission
from vehicle_sim.testing import free_port_block

BIN = Path(sys.executable).parent


def measure(n: int, until: float, rate_hz: float) -> dict[str, float]:
    data = swarm_mission(n, rate_hz=rate_hz, ports=free_port_block(range(1, n + 1)))
    data["control"]["grace"] = 30.0
    data["control"]["link_timeout"] = 2.0
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"swarm-{n}.yaml"
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        err = open(Path(tmp) / "sim.err", "w")  # noqa: SIM115
        child = subprocess.Popen(
            [str(BIN / "vehicle-sim"), str(path)],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=err,
        )
        try:
            deadline = time.monotonic() + 60
            while "ready" not in (Path(tmp) / "sim.err").read_text():
                if child.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(
                        f"vehicle-sim did not start: {(Path(tmp) / 'sim.err').read_text()}"
                    )
                time.sleep(0.1)
            mission = load_mission(path)
            # A loaded machine may refuse a few OFFBOARD requests of a large fleet: be patient.
            config = SequenceConfig(discovery_timeout=60.0, prepare_timeout=180.0, max_attempts=30)
            daemon = Daemon(mission, until=until, keep_stats=True, config=config)
            summary = asyncio.run(daemon.run())
        finally:
            child.send_signal(signal.SIGTERM)
            try:
                child.wait(timeout=10)
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait()
            err.close()
    st = daemon.stats
    if st.forming_wall is None:
        raise RuntimeError(f"N={n}: never formed: {summary.reason}")
    wall = st.ended_wall - st.forming_wall
    age = np.asarray(st.telemetry_age) * 1e3
    ttw = np.asarray(st.tick_to_wire) * 1e3
    return {
        "N": n,
        "exit": summary.exit_code,
        "rate": st.forming_setpoints / wall / n,
        "cpu": (st.ended_cpu - (st.forming_cpu or 0.0)) / wall,
        "age50": float(np.percentile(age, 50)),
        "age99": float(np.percentile(age, 99)),
        "ttw50": float(np.percentile(ttw, 50)),
        "ttw99": float(np.percentile(ttw, 99)),
        "step": st.step_s / wall,
        "pack": st.execute_s / wall,
        "send": st.flush_s / wall,
        "xi": summary.formation_error or float("nan"),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sizes", nargs="*", type=int, default=[10, 100, 300])
    ap.add_argument("--until", type=float, default=10.0, help="seconds of forming per size")
    ap.add_argument("--rate", type=float, default=50.0, help="control.rate_hz")
    args = ap.parse_args()
    print(
        f"coordinator vs vehicle-sim, control {args.rate:g} Hz, {args.until:g} s forming per size "
        f"(CPU share: 1.0 = one core; step/pack/send: share of wall time in each tick part)"
    )
    head = (
        f"{'N':>5} {'sp/s/veh':>9} {'cpu':>6} {'age p50':>8} {'age p99':>8} {'ttw p50':>8} "
        f"{'ttw p99':>8} {'step':>6} {'pack':>6} {'send':>6} {'||xi||':>7} exit"
    )
    print(head)
    for n in args.sizes:
        r = measure(n, args.until, args.rate)
        print(
            f"{r['N']:>5} {r['rate']:>9.1f} {r['cpu']:>6.2f} "
            f"{r['age50']:>6.1f}ms {r['age99']:>6.1f}ms "
            f"{r['ttw50']:>6.2f}ms {r['ttw99']:>6.2f}ms {r['step']:>6.3f} {r['pack']:>6.3f} "
            f"{r['send']:>6.3f} {r['xi']:>7.3f} {r['exit']:>4}",
            flush=True,
        )


if __name__ == "__main__":
    main()
