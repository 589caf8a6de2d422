"""End to end: `gcs-bearing run` against `vehicle-sim` child processes over real UDP.

Faults (72)/(68) and drift (71)/(67) are on in every mission. Each test writes a
temporary copy of its mission on a random free port block, runs the children
sped up with ``--speed`` (the coordinator and the simulator share the scaled
clock, so every rate and timeout is in simulated seconds), bounds every wait,
and kills its children by pid.
"""

from __future__ import annotations

import contextlib
import os
import random
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[2]


CONFIGS = ROOT / "configs"


BIN = Path(sys.executable).parent


#: Clock scale of vehicle-sim and the coordinator (both: every rate and timeout in simulated s).
#: The keys every `--json` summary carries (simulate, run, demo).
SUMMARY_KEYS = {
    "mission",
    "law",
    "t_end",
    "formation_error",
    "max_follower_error",
    "converged_at",
    "min_distance",
    "max_command",
}
SPEED = float(os.environ.get("GCS_E2E_SPEED", "1.5"))


def record(logdir: Path) -> dict:
    z = np.load(logdir / "run.npz")
    return {k: z[k] for k in z.files}


def late_mean(rec: dict, seconds: float) -> float:
    t, x = rec["t"], rec["xi_norm"]
    return float(x[t > t[-1] - seconds].mean())


def late_median(rec: dict, seconds: float) -> float:
    """||xi|| over the last ``seconds``: the median, so one scheduler stall of a loaded
    2-core machine (the vehicles coast on their last setpoint) does not decide the test."""
    t, x = rec["t"], rec["xi_norm"]
    return float(np.median(x[t > t[-1] - seconds]))


def port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def port_block(ids: list[int], extra: int = 0) -> tuple[int, int, int]:
    """``(base_port, px4_base_port, local_base_port)`` with every base + instance free right
    now, for PX4 SITL's numbering (agent a is instance a - 1)."""
    rng = random.Random(os.getpid() * 1000 + time.monotonic_ns() % 1000)
    top = max(ids) + extra
    for _ in range(200):
        base = rng.randrange(20000, 60000 - 3 * top - 10, 2)
        px4, local = base + top + 1, base + 2 * top + 2
        ports = [b + i - 1 for i in ids for b in (base, px4, local)]
        if all(port_free(p) for p in ports):
            return base, px4, local
    raise RuntimeError("no free port block found")


def port_fields(ids: list[int], extra: int = 0) -> dict[str, int]:
    """The ``vehicles`` fields of a free :func:`port_block`."""
    base, px4, local = port_block(ids, extra)
    return {"base_port": base, "px4_base_port": px4, "local_base_port": local}


def mission_copy(
    tmp_path: Path,
    name: str,
    *,
    control: dict | None = None,
    protocol: dict | None = None,
    mutate=None,
    filename: str = "mission.yaml",
) -> tuple[Path, dict]:
    data = yaml.safe_load((CONFIGS / name).read_text())
    ids = [a["id"] for a in data["agents"]]
    data["vehicles"] = {**(data.get("vehicles") or {}), **port_fields(ids)}
    base = data["vehicles"]["base_port"]
    # run/demo go through the zenoh bus: a private prefix and a free TCP port per test.
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        zport = s.getsockname()[1]
    data["bus"] = {
        "prefix": f"gcs_bearing/e2e{base}",
        "zenoh": {"mode": "peer", "listen": [f"tcp/127.0.0.1:{zport}"], "connect": []},
    }
    # Sped up on a shared 2-core machine, vehicle-sim delivers fewer position samples when it
    # runs late; the link-quality failsafe (default 0.5) is for real links, not for that.
    data["control"]["min_link_quality"] = 0.2
    data["control"].update(control or {})
    data["protocol"].update(protocol or {})
    if mutate is not None:
        mutate(data)
    path = tmp_path / filename
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path, data


class Children:
    """Every child process of one test, killed by pid at the end."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []

    def start(self, *args: str, stderr_path: Path | None = None) -> subprocess.Popen:
        err = open(stderr_path, "w") if stderr_path else subprocess.DEVNULL  # noqa: SIM115
        proc = subprocess.Popen(
            [str(a) for a in args],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=err,
            text=True,
            cwd=ROOT,
        )
        self.procs.append(proc)
        return proc

    def sim(self, mission: Path, speed: float, *extra: str, log: Path) -> subprocess.Popen:
        """vehicle-sim as a child; returns once it printed its ready line."""
        proc = self.start(
            BIN / "vehicle-sim",
            mission,
            "--speed",
            str(speed),
            "--seed",
            "1",
            *extra,
            stderr_path=log,
        )
        wait_for(log, "ready", 30, proc)
        return proc

    def run(
        self, mission: Path, speed: float, *extra: str, log: Path | None = None
    ) -> subprocess.Popen:
        return self.start(
            BIN / "gcs-bearing",
            "run",
            mission,
            "--speed",
            str(speed),
            "--quiet",
            *extra,
            stderr_path=log,
        )

    def kill_all(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()
            with contextlib.suppress(subprocess.TimeoutExpired):  # pragma: no cover
                p.wait(timeout=5)


def wait_for(path: Path, text: str, timeout: float, proc: subprocess.Popen | None = None) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text():
            return
        if proc is not None and proc.poll() is not None:
            break
        time.sleep(0.05)
    tail = path.read_text()[-2000:] if path.exists() else ""
    raise AssertionError(f"{text!r} not in {path} within {timeout} s: {tail}")


def finish(proc: subprocess.Popen, timeout: float) -> tuple[int, str]:
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        raise AssertionError(f"{proc.args} did not finish within {timeout} s wall") from None
    return proc.returncode, out


def tlog_messages(path: Path) -> list:
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), dialect="common")
    out = []
    for _ in range(2_000_000):
        msg = log.recv_match()
        if msg is None:
            break
        out.append(msg)
    return out


def two_sims_missions(tmp_path: Path, lone: int) -> tuple[Path, Path, Path]:
    """The coordinator's mission, and two vehicle-sim missions: agent ``lone`` alone in the second.

    Each simulator serves the whole mission (one process, one clock) but the vehicles it must
    not serve send to a dead port, so the coordinator hears ``lone`` only from the second.
    """
    mission, data = mission_copy(tmp_path, "case3-mavlink.yaml")
    ids = [a["id"] for a in data["agents"]]
    dead_base, alt_px4, _ = port_block(ids)
    sims = []
    for k, serves in enumerate(([i for i in ids if i != lone], [lone])):
        d = yaml.safe_load(mission.read_text())
        if k == 1:  # a second set of simulated PX4s: their own ports
            d["vehicles"]["px4_base_port"] = alt_px4
        entries = []
        for i in ids:  # instance i - 1: the coordinator listens on base_port + i - 1
            port = (d["vehicles"]["base_port"] if i in serves else dead_base) + i - 1
            entries.append({"id": i, "connection": f"udpin://127.0.0.1:{port}"})
        d["vehicles"]["entries"] = entries
        path = tmp_path / f"sim{k}.yaml"
        path.write_text(yaml.safe_dump(d, sort_keys=False))
        sims.append(path)
    return mission, sims[0], sims[1]
