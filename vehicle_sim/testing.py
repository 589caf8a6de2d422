"""Helpers for tests and benchmarks that run ``vehicle-sim`` for real.

- :func:`free_port_block` picks random ``base_port``/``px4_base_port``/``local_base_port``
  whose ports (``base + instance`` for every agent) are free for UDP on 127.0.0.1 right now;
- :func:`write_mission` writes a mission YAML with those ports;
- :class:`SimProcess` starts ``vehicle-sim`` as a child, waits for its ready line, and
  always kills it by pid.
"""

from __future__ import annotations

import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, Self

import yaml
from pymavlink.dialects.v20 import common as mavlink2

from vehicle_sim.px4 import Px4Vehicle

__all__ = [
    "Gcs",
    "SimProcess",
    "cpu_seconds",
    "free_port_block",
    "mission_dict",
    "udp_port_free",
    "wait_until",
    "write_mission",
]


def udp_port_free(port: int, host: str = "127.0.0.1") -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host, port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def free_port_block(
    ids: Iterable[int], attempts: int = 200, rng: random.Random | None = None
) -> dict[str, int]:
    """The ``vehicles`` port fields (``base_port``, ``px4_base_port``, ``local_base_port``)
    of a random block where every ``base + instance`` is free for agents ``ids`` (instance
    ``id - 1``, PX4 SITL's numbering)."""
    ids = list(ids)
    span = max(ids)
    rng = rng or random.Random()
    for _ in range(attempts):
        base = rng.randrange(20000, 60000 - 3 * span - 4)
        px4, local = base + span + 1, base + 2 * span + 2
        ports = [b + i - 1 for i in ids for b in (base, px4, local)]
        if all(udp_port_free(p) for p in ports):
            return {"base_port": base, "px4_base_port": px4, "local_base_port": local}
    raise RuntimeError(f"no free block of {3 * span} UDP ports found in {attempts} attempts")


def write_mission(path: Path, data: dict[str, Any]) -> Path:
    """Write a mission (dict as in the YAML) to ``path``, with a fresh free port block."""
    data = dict(data)
    ids = [int(a["id"]) for a in data["agents"]]
    vehicles = dict(data.get("vehicles") or {})
    vehicles.update(free_port_block(ids))
    data["vehicles"] = vehicles
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


class SimProcess:
    """``vehicle-sim`` as a child process; use as a context manager.

    The child is killed by its pid on exit (SIGINT first, then SIGKILL), never by name.
    """

    def __init__(self, mission: Path | str, *args: str, ready_timeout: float = 15.0) -> None:
        self.cmd = [sys.executable, "-m", "vehicle_sim.server", str(mission), *args]
        self.ready_timeout = ready_timeout
        self.proc: subprocess.Popen[str] | None = None
        self.stderr_lines: list[str] = []
        self._reader: threading.Thread | None = None

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> None:
        self.proc = subprocess.Popen(
            self.cmd,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        ready = threading.Event()

        def read() -> None:
            assert self.proc is not None and self.proc.stderr is not None
            for line in self.proc.stderr:
                self.stderr_lines.append(line.rstrip("\n"))
                if "ready" in line:
                    ready.set()
            ready.set()

        self._reader = threading.Thread(target=read, daemon=True)
        self._reader.start()
        if not ready.wait(self.ready_timeout) or self.proc.poll() is not None:
            err = "\n".join(self.stderr_lines)
            self.stop()
            raise RuntimeError(f"vehicle-sim did not become ready: {err}")

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def stop(self, sig: int = signal.SIGINT, timeout: float = 5.0) -> int | None:
        """Stop the child by pid; returns its exit code."""
        proc = self.proc
        if proc is None:
            return None
        if proc.poll() is None:
            try:
                os.kill(proc.pid, sig)
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.kill(proc.pid, signal.SIGKILL)
                proc.wait(timeout)
            except ProcessLookupError:
                pass
        if self._reader is not None:
            self._reader.join(1.0)
        return proc.returncode


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of process ``pid`` from /proc/<pid>/stat, s."""
    with open(f"/proc/{pid}/stat", encoding="ascii") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(fields[11]) + int(fields[12])) / ticks


def wait_until(predicate: Any, timeout: float, period: float = 0.02) -> bool:
    """Poll ``predicate()`` until true or ``timeout`` (real s) passes."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period)
    return bool(predicate())


def mission_dict(
    positions: Sequence[tuple[str, Sequence[float], Sequence[float] | None]],
    edges: Sequence[tuple[int, int]],
    **extra: Any,
) -> dict[str, Any]:
    """A small mission dict: ``positions`` are ``(role, target, initial)`` for ids 1, 2, …"""
    agents = []
    for k, (role, target, initial) in enumerate(positions, start=1):
        a: dict[str, Any] = {"id": k, "role": role, "target": list(target)}
        if initial is not None:
            a["initial"] = list(initial)
        agents.append(a)
    d = len(positions[0][1])
    data: dict[str, Any] = {
        "name": "test",
        "dimension": d,
        "agents": agents,
        "edges": [list(e) for e in edges],
    }
    if d == 2:
        data["altitude"] = 5.0
    data.update(extra)
    return data


class Gcs:
    """A sans-IO client of one :class:`Px4Vehicle`: packs requests, collects the answers."""

    def __init__(
        self, vehicle: Px4Vehicle, sysid: int = 245, compid: int = 190
    ) -> None:  # MAVSDK's ids
        self.vehicle = vehicle
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.received: list[mavlink2.MAVLink_message] = []

    def send(self, msg: mavlink2.MAVLink_message, now: float) -> None:
        data = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.vehicle.receive_datagram(data, now)

    def drain(self, now: float) -> list[mavlink2.MAVLink_message]:
        out: list[mavlink2.MAVLink_message] = []
        for data in self.vehicle.datagrams_to_send(now):
            out.extend(self.mav.parse_buffer(data) or [])
        self.received.extend(out)
        return out

    def command(
        self, command: int, *params: float, now: float, target: int | None = None
    ) -> mavlink2.MAVLink_message | None:
        p = list(params) + [0.0] * (7 - len(params))
        target = self.vehicle.sysid if target is None else target
        self.send(self.mav.command_long_encode(target, 1, command, 0, *p), now)
        acks = [m for m in self.drain(now) if m.get_type() == "COMMAND_ACK"]
        return acks[-1] if acks else None

    def setpoint_velocity(self, north: float, east: float, down: float, now: float) -> None:
        self.send(
            self.mav.set_position_target_local_ned_encode(
                int(now * 1000),
                self.vehicle.sysid,
                1,
                mavlink2.MAV_FRAME_LOCAL_NED,
                0x9C7,
                0,
                0,
                0,
                north,
                east,
                down,
                0,
                0,
                0,
                0.0,
                0.0,
            ),
            now,
        )
