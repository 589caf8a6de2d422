"""Soak: a large fleet over lossy links for minutes; memory, drops, stale telemetry (not in CI).

Writes a swarm mission (benchmarks/swarm.py: N − 2 followers on a grid, two leaders, three
bearings per follower, faults on) on a free port block, starts ``vehicle-sim`` as a child
with ``--loss`` on every link (both directions), runs the coordinator daemon in this
process for ``--minutes`` of forming, and prints:

- RSS of the coordinator (this process) and of the stub (vehicle-sim) when forming begins,
  every ``--every`` seconds, and at the end, MiB;
- datagrams sent and dropped each way (coordinator → vehicles: sent by our links minus
  received by the stub; vehicles → coordinator: sent by the stub minus received by our
  transport), with the loss rate that implies;
- stale counts: vehicle-ticks whose newest position was older than ``control.link_timeout``
  (the failsafe's "telemetry stale"), ticks the fleet spent holding and hold episodes,
  link-lost events; and the telemetry quality (fraction of the requested stream arriving)
  at its worst;
- the worst telemetry age seen at a tick (and its p99), ms.

The run's grace period is raised to 60 s so that a transient hold is counted instead of
ending the soak (``--grace``).

    .venv/bin/python benchmarks/soak.py --vehicles 50 --rate 50 --minutes 10 --loss 0.05
"""

from __future__ import annotations

import argparse
import asyncio
import math
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))

from swarm import swarm_mission

from gcs_bearing.fleet.daemon import Daemon
from gcs_bearing.fleet.sequence import SequenceConfig
from gcs_bearing.fleet.states import Phase
from gcs_bearing.mission import load_mission
from vehicle_sim.testing import free_port_block

BIN = Path(sys.executable).parent


def rss_mib(pid: int | str = "self") -> float:
    with open(f"/proc/{pid}/status", encoding="ascii") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return math.nan


class SoakView:
    """The daemon's live-view hook, used as a probe: per tick ages, holds, RSS samples."""

    def __init__(self, link_timeout: float, every: float, stub_pid: int) -> None:
        self.link_timeout = link_timeout
        self.every = every
        self.stub_pid = stub_pid
        self.ages = np.zeros(0)
        self._chunks: list[np.ndarray] = []
        self.worst_age = 0.0
        self.stale = 0  # vehicle-ticks with telemetry older than link_timeout
        self.ticks = 0
        self.paused_ticks = 0
        self.hold_episodes = 0
        self.link_lost = 0
        self.worst_quality = 1.0
        self._paused = False
        self.samples: list[
            tuple[float, float, float]
        ] = []  # (wall s since forming, coord MiB, stub MiB)
        self._forming_wall: float | None = None
        self._next_sample = 0.0

    def start(self) -> None: ...

    def stop(self) -> None: ...

    def event(self, text: str) -> None:
        if "link lost" in text:
            self.link_lost += 1
        if "fleet holds" in text:
            print(f"  event: {text[:160]}", flush=True)

    def update(self, coord: Any, views: dict[int, Any], now: float) -> None:
        if coord.phase not in (Phase.FORMING, Phase.PAUSED):
            return
        wall = time.perf_counter()
        if self._forming_wall is None:
            self._forming_wall = wall
        self.ticks += 1
        age = np.fromiter(
            (
                now - w.received_at if w.received_at is not None else math.inf
                for w in views.values()
            ),
            dtype=float,
            count=len(views),
        )
        self.worst_age = max(self.worst_age, float(age.max()))
        self.stale += int((age > self.link_timeout).sum())
        if self.ticks % 10 == 0:  # a sample of ages for the percentile, bounded memory
            self._chunks.append(age.astype(np.float32))
        q = [w.link_quality for w in views.values() if w.link_quality is not None]
        if q:
            self.worst_quality = min(self.worst_quality, *q)
        paused = coord.phase is Phase.PAUSED
        if paused:
            self.paused_ticks += 1
            if not self._paused:
                self.hold_episodes += 1
        self._paused = paused
        t = wall - self._forming_wall
        if t >= self._next_sample:
            self._next_sample += self.every
            self.samples.append((t, rss_mib(), rss_mib(self.stub_pid)))
            s = self.samples[-1]
            print(
                f"  t={s[0]:7.1f} s  RSS coordinator {s[1]:7.1f} MiB  stub {s[2]:7.1f} MiB  "
                f"worst age {self.worst_age * 1e3:7.1f} ms  stale {self.stale}  "
                f"holds {self.hold_episodes}",
                flush=True,
            )

    def age_p99(self) -> float:
        if not self._chunks:
            return math.nan
        return float(np.percentile(np.concatenate(self._chunks), 99))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=50)
    ap.add_argument("--rate", type=float, default=50.0, help="control.rate_hz")
    ap.add_argument("--minutes", type=float, default=10.0, help="minutes of forming")
    ap.add_argument(
        "--loss", type=float, default=0.05, help="drop probability per datagram, each way"
    )
    ap.add_argument("--grace", type=float, default=60.0, help="control.grace for the soak, s")
    ap.add_argument("--every", type=float, default=30.0, help="print a memory sample this often, s")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()

    n = args.vehicles
    data = swarm_mission(n, rate_hz=args.rate, ports=free_port_block(range(1, n + 1)))
    data["control"]["grace"] = args.grace
    until = args.minutes * 60.0
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"soak-{n}.yaml"
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        err_path = Path(tmp) / "sim.err"
        err = open(err_path, "w")  # noqa: SIM115
        child = subprocess.Popen(
            [
                str(BIN / "vehicle-sim"),
                str(path),
                "--loss",
                str(args.loss),
                "--seed",
                str(args.seed),
                "-v",
            ],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=err,
        )
        try:
            deadline = time.monotonic() + 60
            while "ready" not in err_path.read_text():
                if child.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"vehicle-sim did not start: {err_path.read_text()}")
                time.sleep(0.1)
            mission = load_mission(path)
            print(
                f"soak: {n} vehicles, {args.rate:g} Hz, {args.minutes:g} min of forming, "
                f"loss {args.loss:g} each way (vehicle-sim pid {child.pid})",
                flush=True,
            )
            start = (rss_mib(), rss_mib(child.pid))
            print(
                f"  before the run: RSS coordinator {start[0]:.1f} MiB  stub {start[1]:.1f} MiB",
                flush=True,
            )
            probe = SoakView(mission.control.link_timeout, args.every, child.pid)
            config = SequenceConfig(discovery_timeout=60.0, prepare_timeout=180.0, max_attempts=30)
            daemon = Daemon(mission, until=until, config=config, view=probe)
            counts = {"in": 0, "out": 0}

            def tap(direction: str, agent: int, payload: bytes, now: float) -> None:
                counts[direction] += 1

            daemon.transport.on_datagram = tap
            summary = asyncio.run(daemon.run())
            end = (rss_mib(), rss_mib(child.pid))
        finally:
            child.send_signal(signal.SIGTERM)
            try:
                child.wait(timeout=20)
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait()
            err.close()
        sim_text = err_path.read_text()
    stub_rx = stub_tx = None
    for line in sim_text.splitlines():
        if line.startswith("vehicle-sim: t="):
            parts = line.replace(",", "").split()
            stub_rx = int(parts[parts.index("received") + 1])
            stub_tx = int(parts[parts.index("sent") + 1])
    print(f"exit {summary.exit_code}: {summary.reason}")
    if probe.samples:
        first, last = probe.samples[0], probe.samples[-1]
        print(
            f"RSS coordinator: {first[1]:.1f} MiB when forming began -> {end[0]:.1f} MiB at the end"
        )
        print(
            f"RSS stub:        {first[2]:.1f} MiB when forming began -> {end[1]:.1f} MiB at the end"
        )
        del last
    up_sent, down_rx = counts["out"], counts["in"]
    if stub_rx is not None and stub_tx is not None:
        print(
            f"coordinator -> vehicles: {up_sent} datagrams sent, {up_sent - stub_rx} dropped "
            f"({100 * (up_sent - stub_rx) / max(1, up_sent):.2f} %)"
        )
        print(
            f"vehicles -> coordinator: {stub_tx} datagrams sent, {stub_tx - down_rx} dropped "
            f"({100 * (stub_tx - down_rx) / max(1, stub_tx):.2f} %)"
        )
    else:
        print(
            f"coordinator sent {up_sent}, received {down_rx} datagrams "
            f"(no stub counters: {sim_text[-300:]})"
        )
    print(
        f"stale: {probe.stale} vehicle-ticks with telemetry older than "
        f"{mission.control.link_timeout:g} s (of {probe.ticks * n}); "
        f"{probe.paused_ticks} ticks holding in {probe.hold_episodes} hold episode(s); "
        f"{probe.link_lost} link-lost event(s); worst telemetry quality {probe.worst_quality:.2f}"
    )
    xi = summary.formation_error if summary.formation_error is not None else float("nan")
    print(
        f"worst telemetry age at a tick: {probe.worst_age * 1e3:.1f} ms "
        f"(p99 {probe.age_p99() * 1e3:.1f} ms); "
        f"final ||xi|| {xi:.3f} m, "
        f"t_end {summary.t_end:.1f} s"
    )
    return 0 if summary.exit_code == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
