"""The closed loop at scale: vehicle-sim and the coordinator as separate processes over real UDP.

    .venv/bin/python benchmarks/loop.py --vehicles 300 --rate 50 --seconds 10 --json
    .venv/bin/python benchmarks/loop.py --vehicles 100 --seconds 10 --mavsdk --json
    .venv/bin/python benchmarks/loop.py --curve /tmp/curve --seconds 8 --mavsdk

Three processes per measurement: this one (orchestration only), ``vehicle-sim`` (the SITL
stub, one UDP socket per vehicle), and the coordinator child. The coordinator child is the
product's code path of ``gcs-bearing run``: :class:`gcs_bearing.bus.controllers.BusControllers` (the
zenoh bus, embedded controllers) behind :class:`gcs_bearing.fleet.daemon.Daemon`, on uvloop
when it is installed (as ``run`` does). The mission is ``benchmarks/swarm.py``'s strip
(2 leaders + N - 2 followers, 3 bearings each, faults on; sysids reused beyond 255).

The measured window starts ``--warmup`` seconds after the fleet starts forming and lasts
``--seconds``. Inside it the child snapshots, at both ends, its own CPU time (all threads,
zenoh's included), the stub's CPU time (/proc/<pid>/stat), every link's counters, the tick
and telemetry-age samples of :class:`~gcs_bearing.fleet.daemon.DaemonStats`, and the kernel's
per-socket receive-drop counters (/proc/net/udp: on loopback a datagram is only ever lost
in a full receive buffer, so these are the losses).

``--pin`` pins the coordinator child (and the MAVSDK child) to one CPU and the stub to
another; ``pinned`` in the JSON says whether it was (off by default).

JSON fields: ``vehicles``, ``rate_hz``, ``achieved_rate_hz`` (median over vehicles of
setpoints sent per second), ``min_rate_hz``, ``p50/p99_tick_to_wire_ms`` (tick start to the
last sendto of the tick), ``p99_telemetry_age_ms`` (age of each vehicle's position when a
tick uses it), ``setpoint_loss`` / ``telemetry_loss`` (fractions dropped by the kernel),
``coordinator_cpu`` / ``stub_cpu`` (share of one core), ``cpu_us_per_vehicle_s``
(coordinator CPU-µs per vehicle per second), ``overruns`` (ticks that ended after the
next one was due), ``p50/p99_step_ms``, ``p50/p99_pack_ms``, ``p50/p99_send_ms`` (the same
ticks split into views + step, packing, and the sends: which part makes the tail),
``runqueue_wait_ms`` / ``steal_ms`` (the main thread's wait for a CPU, the machine's steal
time: a host stall shows here), ``load_avg`` (1-min load average at the end), and with
``--mavsdk`` a ``mavsdk`` object: the same fleet, a fresh vehicle-sim, driven by MAVSDK 4.1
(``mavsdk.asyncio``, one System per vehicle, a position+velocity telemetry subscription
and one ``offboard.set_velocity_ned`` per vehicle per tick) with its own figures and
``cpu_ratio`` = MAVSDK CPU / gcs-bearing CPU per vehicle·second.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

from swarm import swarm_mission  # noqa: E402

from vehicle_sim.numbering import px4_ports  # noqa: E402
from vehicle_sim.testing import SimProcess, cpu_seconds, free_port_block  # noqa: E402

CURVE_SIZES = (10, 50, 100, 200, 300, 500)


# --------------------------------------------------------------------------- helpers


def udp_drops(ports: set[int]) -> int:
    """Sum of the kernel's receive drops of the IPv4 UDP sockets bound to ``ports``."""
    total = 0
    with open("/proc/net/udp", encoding="ascii") as fh:
        next(fh)
        for line in fh:
            f = line.split()
            port = int(f[1].rsplit(":", 1)[1], 16)
            if port in ports:
                total += int(f[-1])
    return total


def runqueue_wait() -> float:
    """Seconds this (main) thread has spent runnable but waiting for a CPU (schedstat)."""
    try:
        with open(f"/proc/self/task/{os.getpid()}/schedstat", encoding="ascii") as fh:
            return int(fh.read().split()[1]) / 1e9
    except (OSError, IndexError, ValueError):  # no schedstats in this kernel
        return math.nan


def steal_seconds() -> float:
    """CPU seconds the hypervisor took from this machine's CPUs (/proc/stat, all CPUs)."""
    try:
        with open("/proc/stat", encoding="ascii") as fh:
            fields = fh.readline().split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return math.nan


def thread_cpu() -> tuple[float, float]:
    """(main thread, all other threads) CPU seconds of this process."""
    ticks = os.sysconf("SC_CLK_TCK")
    main = other = 0.0
    me = os.getpid()
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/stat", encoding="ascii") as fh:
                f = fh.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        cpu = (int(f[11]) + int(f[12])) / ticks
        if int(tid) == me:
            main += cpu
        else:
            other += cpu
    return main, other


def percentile(values: list[float], q: float) -> float:
    if not values:
        return math.nan
    s = sorted(values)
    k = min(len(s) - 1, max(0, math.ceil(q / 100.0 * len(s)) - 1))
    return s[k]


def median(values: list[float]) -> float:
    return percentile(values, 50.0) if values else math.nan


def _use_uvloop() -> str:
    try:
        import uvloop
    except ImportError:
        return "asyncio"
    asyncio.set_event_loop_policy(uvloop.EventLoopPolicy())
    return "uvloop"


# --------------------------------------------------------------------------- the coordinator child


def coordinator_child(
    mission_path: str,
    out: str,
    warmup: float,
    seconds: float,
    sim_pid: int,
    owns: str = "",
    listen: str = "",
    connect: str = "",
) -> None:
    """``owns`` (``run --owns``), ``listen``/``connect`` (``--bus-listen/--bus-connect``): one of
    several coordinators sharing the fleet (``--coordinators K``)."""
    from gcs_bearing.bus.controllers import BusControllers
    from gcs_bearing.fleet.daemon import Daemon
    from gcs_bearing.fleet.peers import parse_owned
    from gcs_bearing.fleet.progress import SequenceConfig
    from gcs_bearing.mission import load_mission

    loop_kind = _use_uvloop()
    mission = load_mission(mission_path)
    if listen or connect:
        mission = mission.with_endpoints([listen] if listen else [], [connect] if connect else [])
    owned = parse_owned(owns, [a.id for a in mission.agents]) if owns else None
    mine = [a for a in mission.agents if owned is None or a.id in owned]
    ports = {mission.endpoint(a.id)[2] for a in mine}
    sim_ports = {px4_ports(mission, a.id).bind for a in mine}
    # `run`'s default: the zenoh bus with the controllers embedded (one vectorised evaluation).
    bus = BusControllers(mission, followers=owned)
    config = SequenceConfig(discovery_timeout=60.0, prepare_timeout=180.0, max_attempts=30)
    daemon = Daemon(
        mission,
        until=warmup + seconds + 1.0,
        bus=bus,
        keep_stats=True,
        config=config,
        owned=owned,
        session=bus.session,
    )
    st = daemon.stats

    def snapshot() -> dict[str, Any]:
        return {
            "wall": time.perf_counter(),
            "cpu": time.process_time(),
            "sim_cpu": cpu_seconds(sim_pid),
            "ticks": len(st.tick_to_wire),
            "ages": len(st.telemetry_age),
            "overruns": st.overruns,
            "sent": {a: link.counters.setpoints_sent for a, link in daemon.links.items()},
            "received": {a: link.counters.received for a, link in daemon.links.items()},
            "drops_in": udp_drops(ports),
            "drops_out": udp_drops(sim_ports),
            "step": st.step_s,
            "execute": st.execute_s,
            "flush": st.flush_s,
            "threads": thread_cpu(),
            "runqueue": runqueue_wait(),
            "steal": steal_seconds(),
        }

    prof = None
    if os.environ.get("LOOP_CPROFILE"):  # deterministic profile of the measured window
        import cProfile

        prof = cProfile.Profile(time.thread_time)  # CPU time: the machine is shared

    async def main() -> tuple[Any, dict[str, Any] | None, dict[str, Any] | None]:
        task = asyncio.ensure_future(daemon.run())
        a = b = None
        while not task.done():
            await asyncio.sleep(0.02)
            if st.forming_wall is None:
                continue
            now = time.perf_counter()
            if a is None and now - st.forming_wall >= warmup:
                a = snapshot()
                if prof is not None:
                    prof.enable()
            elif a is not None and b is None and now - a["wall"] >= seconds:
                b = snapshot()
                if prof is not None:
                    prof.disable()
                    prof.dump_stats(os.environ["LOOP_CPROFILE"])
        return await task, a, b

    try:
        summary, a, b = asyncio.run(main())
    finally:
        bus.close()
    result: dict[str, Any] = {
        "loop": loop_kind,
        "exit": summary.exit_code,
        "reason": summary.reason,
        "formation_error": summary.formation_error,
    }
    if a is not None and b is not None:
        wall = b["wall"] - a["wall"]
        rates = [(b["sent"][k] - a["sent"][k]) / wall for k in a["sent"]]
        tel = [(b["received"][k] - a["received"][k]) / wall for k in a["received"]]
        ttw = [x * 1e3 for x in st.tick_to_wire[a["ticks"] : b["ticks"]]]
        parts = st.tick_parts[a["ticks"] : b["ticks"]]
        lateness = [x * 1e3 for x in st.tick_lateness[a["ticks"] : b["ticks"]]]
        age = [x * 1e3 for x in st.telemetry_age[a["ages"] : b["ages"]]]
        n = len(rates)
        sent_total = sum(rates) * wall
        tel_total = sum(tel) * wall
        cpu = (b["cpu"] - a["cpu"]) / wall
        result.update(
            {
                "window_s": wall,
                "ticks": b["ticks"] - a["ticks"],
                "overruns": b["overruns"] - a["overruns"],
                "achieved_rate_hz": median(rates),
                "min_rate_hz": min(rates),
                "telemetry_msgs_per_vehicle_s": median(tel),
                "p50_tick_to_wire_ms": percentile(ttw, 50),
                "p99_tick_to_wire_ms": percentile(ttw, 99),
                "max_tick_to_wire_ms": max(ttw) if ttw else math.nan,
                "p50_telemetry_age_ms": percentile(age, 50),
                "p99_telemetry_age_ms": percentile(age, 99),
                "setpoint_loss": (b["drops_out"] - a["drops_out"]) / max(1.0, sent_total),
                "telemetry_loss": (b["drops_in"] - a["drops_in"])
                / max(1.0, tel_total + b["drops_in"] - a["drops_in"]),
                "coordinator_cpu": cpu,
                "stub_cpu": (b["sim_cpu"] - a["sim_cpu"]) / wall,
                "cpu_us_per_vehicle_s": cpu / n * 1e6,
                "main_thread_cpu": (b["threads"][0] - a["threads"][0]) / wall,
                "other_threads_cpu": (b["threads"][1] - a["threads"][1]) / wall,
                "runqueue_wait_ms": (b["runqueue"] - a["runqueue"]) * 1e3,
                "steal_ms": (b["steal"] - a["steal"]) * 1e3,
                "step_share": (b["step"] - a["step"]) / wall,
                "pack_share": (b["execute"] - a["execute"]) / wall,
                "send_share": (b["flush"] - a["flush"]) / wall,
                # Which part of the tick makes its tail: each part's p50 and p99 (ms).
                **{
                    f"p{q}_{name}_ms": percentile([x[k] * 1e3 for x in parts], q)
                    for k, name in enumerate(("step", "pack", "send"))
                    for q in (50, 99)
                },
                "p50_tick_lateness_ms": percentile(lateness, 50),
                "p99_tick_lateness_ms": percentile(lateness, 99),
            }
        )
        if os.environ.get("LOOP_DUMP"):
            result["ttw_series_ms"] = ttw
            result["parts_series_ms"] = [[x * 1e3 for x in part] for part in parts]
            result["lateness_series_ms"] = lateness
    Path(out).write_text(json.dumps(result))


# --------------------------------------------------------------------------- the MAVSDK child


def mavsdk_child(mission_path: str, out: str, warmup: float, seconds: float, sim_pid: int) -> None:
    """The same fleet from one process with MAVSDK 4.1: what a user would write instead."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    from gcs_bearing.mission import load_mission

    mission = load_mission(mission_path)
    rate = float(mission.control.rate_hz)
    period = 1.0 / rate
    agents = [int(a.id) for a in mission.agents]
    geo = mission.geometry()
    targets = {int(i): mission.to_enu(geo.p_star[k]) for k, i in enumerate(geo.ids)}
    ports = {mission.endpoint(a)[2] for a in agents}
    sim_ports = {px4_ports(mission, a).bind for a in agents}
    latest: dict[int, Any] = {}
    updates = dict.fromkeys(agents, 0)
    setpoints = dict.fromkeys(agents, 0)
    lateness: list[float] = []

    async def main() -> dict[str, Any]:
        # MAVSDK tells systems apart by sysid: one Mavsdk instance per group of distinct sysids.
        groups: list[list[int]] = []
        for a in agents:
            for g in groups:
                if all(mission.sysid(b) != mission.sysid(a) for b in g):
                    g.append(a)
                    break
            else:
                groups.append([a])
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        instances = [Mavsdk(config) for _ in groups]
        systems: dict[int, Any] = {}
        try:
            for inst, g in zip(instances, groups, strict=True):
                for a in g:
                    # The coordinator's endpoint, as MAVSDK names it: it listens for instances
                    # 0-9 and sends first to the others (PX4 SITL's numbering).
                    scheme, host, port, _ = mission.endpoint(a)
                    await inst.add_any_connection(f"{scheme}://{host}:{port}")
            deadline = time.monotonic() + 60.0
            while len(systems) < len(agents):
                if time.monotonic() > deadline:
                    raise RuntimeError(f"MAVSDK found {len(systems)} of {len(agents)} systems")
                for inst, g in zip(instances, groups, strict=True):
                    by_sysid = {mission.sysid(a): a for a in g}
                    for s in await inst.get_systems():
                        sid = await s.get_system_id()
                        if sid in by_sysid and await s.has_autopilot():
                            systems[by_sysid[sid]] = s
                await asyncio.sleep(0.2)
            tel = {a: TelemetryAsync(s) for a, s in systems.items()}
            act = {a: ActionAsync(s) for a, s in systems.items()}
            off = {a: OffboardAsync(s) for a, s in systems.items()}

            async def follow(a: int) -> None:
                async for pv in tel[a].subscribe_position_velocity_ned():
                    latest[a] = pv
                    updates[a] += 1

            readers = [asyncio.ensure_future(follow(a)) for a in agents]
            await asyncio.gather(*(tel[a].set_rate_position_velocity_ned(rate) for a in agents))
            await asyncio.gather(*(act[a].arm() for a in agents))
            zero = VelocityNedYaw(0.0, 0.0, 0.0, 0.0)
            await asyncio.gather(*(off[a].set_velocity_ned(zero) for a in agents))
            await asyncio.sleep(1.2)
            await asyncio.gather(*(off[a].start() for a in agents))

            async def command(a: int) -> None:
                pv = latest.get(a)
                if pv is None:
                    return
                # A plain P law toward the target (NED): the least a user's loop does.
                e_enu = targets[a]
                n_err = e_enu[1] - pv.position.north_m
                e_err = e_enu[0] - pv.position.east_m
                d_err = -e_enu[2] - pv.position.down_m
                k = 1.0
                await off[a].set_velocity_ned(VelocityNedYaw(k * n_err, k * e_err, k * d_err, 0.0))
                setpoints[a] += 1

            start = time.perf_counter()
            next_tick = start
            snap: list[dict[str, Any]] = []
            while True:
                now = time.perf_counter()
                if not snap and now - start >= warmup:
                    snap.append(
                        _msnap(updates, setpoints, sim_pid, ports, sim_ports, len(lateness))
                    )
                elif snap and now - snap[0]["wall"] >= seconds:
                    snap.append(
                        _msnap(updates, setpoints, sim_pid, ports, sim_ports, len(lateness))
                    )
                    break
                lateness.append(now - next_tick)
                await asyncio.gather(*(command(a) for a in agents))
                next_tick += period
                late = time.perf_counter() - next_tick
                if late > 0:
                    next_tick += period * math.ceil(late / period)
                await asyncio.sleep(max(0.0, next_tick - time.perf_counter()))
            for r in readers:
                r.cancel()
            a0, b0 = snap
            wall = b0["wall"] - a0["wall"]
            rates = [(b0["setpoints"][k] - a0["setpoints"][k]) / wall for k in agents]
            tel_rates = [(b0["updates"][k] - a0["updates"][k]) / wall for k in agents]
            cpu = (b0["cpu"] - a0["cpu"]) / wall
            late_ms = [x * 1e3 for x in lateness[a0["late"] : b0["late"]]]
            return {
                "window_s": wall,
                "achieved_rate_hz": median(rates),
                "min_rate_hz": min(rates),
                "telemetry_rate_hz": median(tel_rates),
                "min_telemetry_rate_hz": min(tel_rates),
                "p99_tick_lateness_ms": percentile(late_ms, 99),
                "setpoint_loss": (b0["drops_out"] - a0["drops_out"]) / max(1.0, sum(rates) * wall),
                "telemetry_loss": (b0["drops_in"] - a0["drops_in"])
                / max(1.0, sum(tel_rates) * wall + b0["drops_in"] - a0["drops_in"]),
                "cpu": cpu,
                "stub_cpu": (b0["sim_cpu"] - a0["sim_cpu"]) / wall,
                "cpu_us_per_vehicle_s": cpu / len(agents) * 1e6,
                "threads": threading_count(),
            }
        finally:
            for inst in instances:
                inst.destroy()

    result = asyncio.run(main())
    Path(out).write_text(json.dumps(result))
    os._exit(0)  # MAVSDK's C++ threads may outlive the loop; the result is written


def threading_count() -> int:
    return len(os.listdir("/proc/self/task"))


def _msnap(
    updates: dict[int, int],
    setpoints: dict[int, int],
    sim_pid: int,
    ports: set[int],
    sim_ports: set[int],
    late: int,
) -> dict[str, Any]:
    return {
        "wall": time.perf_counter(),
        "cpu": time.process_time(),
        "sim_cpu": cpu_seconds(sim_pid),
        "updates": dict(updates),
        "setpoints": dict(setpoints),
        "late": late,
        "drops_in": udp_drops(ports),
        "drops_out": udp_drops(sim_ports),
    }


# --------------------------------------------------------------------------- orchestration


def _child(
    kind: str, mission: Path, tmp: Path, warmup: float, seconds: float, pin: bool, nice: int = 0
) -> dict[str, Any]:
    """One measurement; a run that never reached its window (a refused OFFBOARD on a loaded
    machine) is tried once more."""
    result: dict[str, Any] = {}
    for _attempt in range(2):
        result = _child_once(kind, mission, tmp, warmup, seconds, pin, nice)
        if "cpu_us_per_vehicle_s" in result:
            break
    return result


def _child_once(
    kind: str, mission: Path, tmp: Path, warmup: float, seconds: float, pin: bool, nice: int
) -> dict[str, Any]:
    with SimProcess(mission, ready_timeout=120.0) as sim:
        if nice:
            os.setpriority(os.PRIO_PROCESS, sim.pid, nice)
        cpus = pin_cpus() if pin else None
        if cpus is not None:
            os.sched_setaffinity(sim.pid, {cpus[1]})
        out = tmp / f"{kind}.json"
        cmd = [
            sys.executable,
            str(Path(__file__).resolve()),
            "--child",
            kind,
            str(mission),
            str(out),
            str(warmup),
            str(seconds),
            str(sim.pid),
        ]
        if os.environ.get("LOOP_PROFILE") and kind == "coordinator":  # collapsed stacks for py-spy
            cmd = [
                str(Path(sys.executable).parent / "py-spy"),
                "record",
                "--format",
                "raw",
                "--rate",
                "250",
                "--threads",
                *(["--idle"] if os.environ.get("LOOP_IDLE") else []),
                "-o",
                os.environ["LOOP_PROFILE"],
                "--",
                *cmd,
            ]
        with open(tmp / f"{kind}.err", "w") as err:  # the child holds its own copy
            proc = subprocess.Popen(
                cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err
            )
        if nice:
            os.setpriority(os.PRIO_PROCESS, proc.pid, nice)  # before its threads start
        if cpus is not None:
            os.sched_setaffinity(proc.pid, {cpus[0]})
        try:
            code = proc.wait(timeout=warmup + seconds + 240.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            code = -9
        if not out.exists():
            tail = (tmp / f"{kind}.err").read_text()[-2000:]
            raise RuntimeError(f"{kind} child exited {code} without a result:\n{tail}")
        return json.loads(out.read_text())


def _swarm_file(tmp: Path, n: int, rate: float, tag: str) -> Path:
    """benchmarks/swarm.py's N-vehicle strip on free ports, written to ``tmp``."""
    data = swarm_mission(
        n,
        rate_hz=rate,
        ports=free_port_block(range(1, n + 1)),
        prefix=f"bench/{tag}{os.getpid()}_{n}",
    )
    data["control"]["grace"] = 30.0
    data["control"]["link_timeout"] = 2.0
    path = tmp / f"swarm-{n}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def pin_cpus() -> tuple[int, int] | None:
    """(coordinator's CPU, stub's CPU): the first two this process may run on, or None."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return None
    return (cpus[0], cpus[1]) if len(cpus) >= 2 else None


def measure(
    n: int, rate: float, seconds: float, warmup: float, with_mavsdk: bool, pin: bool, nice: int = 0
) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        path = _swarm_file(tmp, n, rate, "loop")
        r = _child("coordinator", path, tmp, warmup, seconds, pin, nice)
        result: dict[str, Any] = {"vehicles": n, "rate_hz": rate, "seconds": seconds, **r}
        if with_mavsdk:
            try:
                m = _child("mavsdk", path, tmp, warmup, seconds, pin, nice)
            except (
                RuntimeError
            ) as exc:  # e.g. MAVSDK's offboard.start() timed out for this many vehicles
                m = {
                    "error": str(exc).strip().splitlines()[-1][:300],
                    "achieved_rate_hz": 0.0,
                    "min_telemetry_rate_hz": 0.0,
                    "setpoint_loss": math.nan,
                    "telemetry_loss": math.nan,
                }
            if "cpu_us_per_vehicle_s" in r and "cpu_us_per_vehicle_s" in m:
                m["cpu_ratio"] = m["cpu_us_per_vehicle_s"] / r["cpu_us_per_vehicle_s"]
            m["keeps_up"] = "error" not in m and bool(
                m["achieved_rate_hz"] >= 0.99 * rate
                and m["min_telemetry_rate_hz"] >= 0.9 * rate
                and m["setpoint_loss"] == 0
                and m["telemetry_loss"] == 0
            )
            result["mavsdk"] = m
        result["load_avg"] = os.getloadavg()[0]
        result["nice"] = nice
        result["pinned"] = pin
        return result


def free_tcp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def measure_split(n: int, k: int, rate: float, seconds: float, warmup: float) -> dict[str, Any]:
    """The fleet of ``measure`` split into ``k`` contiguous id ranges, one coordinator each."""
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        path = _swarm_file(tmp, n, rate, "split")
        ports = [free_tcp_port() for _ in range(k)]
        bounds = [round(n * c / k) for c in range(k + 1)]
        with SimProcess(path, ready_timeout=120.0) as sim:
            procs = []
            for c in range(k):
                out = tmp / f"coordinator{c}.json"
                owns = f"{bounds[c] + 1}-{bounds[c + 1]}"
                connect = f"tcp/127.0.0.1:{ports[0]}" if c else ""
                cmd = [
                    sys.executable,
                    str(Path(__file__).resolve()),
                    "--child",
                    "coordinator",
                    str(path),
                    str(out),
                    str(warmup),
                    str(seconds),
                    str(sim.pid),
                    owns,
                    f"tcp/127.0.0.1:{ports[c]}",
                    connect,
                ]
                with open(tmp / f"coordinator{c}.err", "w") as err:  # the child holds a copy
                    proc = subprocess.Popen(
                        cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err
                    )
                procs.append((out, proc))
            parts = []
            for c, (out, proc) in enumerate(procs):
                try:
                    proc.wait(timeout=warmup + seconds + 240.0)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
                if not out.exists():
                    tail = (tmp / f"coordinator{c}.err").read_text()[-2000:]
                    raise RuntimeError(
                        f"coordinator {c} exited {proc.returncode} without a result:\n{tail}"
                    )
                parts.append(json.loads(out.read_text()))
    if not all("cpu_us_per_vehicle_s" in p for p in parts):
        return {
            "vehicles": n,
            "coordinators": k,
            "error": "a coordinator never reached its window",
            "parts": parts,
        }
    cpu = sum(p["coordinator_cpu"] for p in parts)
    return {
        "vehicles": n,
        "coordinators": k,
        "rate_hz": rate,
        "seconds": seconds,
        "achieved_rate_hz": min(p["achieved_rate_hz"] for p in parts),
        "min_rate_hz": min(p["min_rate_hz"] for p in parts),
        "p50_tick_to_wire_ms": max(p["p50_tick_to_wire_ms"] for p in parts),
        "p99_tick_to_wire_ms": max(p["p99_tick_to_wire_ms"] for p in parts),
        "p99_telemetry_age_ms": max(p["p99_telemetry_age_ms"] for p in parts),
        "setpoint_loss": max(p["setpoint_loss"] for p in parts),
        "telemetry_loss": max(p["telemetry_loss"] for p in parts),
        "coordinator_cpu": cpu,
        "stub_cpu": parts[0]["stub_cpu"],
        "cpu_us_per_vehicle_s": cpu / n * 1e6,
        "cpu_us_per_vehicle_tick": cpu / n * 1e6 / rate,
        "formation_error": parts[0]["formation_error"],
        "exit": [p["exit"] for p in parts],
        "load_avg": os.getloadavg()[0],
        "parts": parts,
    }


def _fmt(x: Any, spec: str) -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def table(rows: list[dict[str, Any]]) -> str:
    head = (
        "| N | achieved Hz | p50 ttw ms | p99 ttw ms | p99 age ms | sp loss | tel loss "
        "| coord CPU | CPU-µs/veh·s | stub CPU | MAVSDK Hz | MAVSDK tel Hz | MAVSDK CPU "
        "| MAVSDK CPU-µs/veh·s | ratio | load |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        m = r.get("mavsdk", {})
        lines.append(
            f"| {r['vehicles']} | {_fmt(r.get('achieved_rate_hz'), '.2f')} | "
            f"{_fmt(r.get('p50_tick_to_wire_ms'), '.2f')} | "
            f"{_fmt(r.get('p99_tick_to_wire_ms'), '.2f')} | "
            f"{_fmt(r.get('p99_telemetry_age_ms'), '.1f')} | "
            f"{_fmt(r.get('setpoint_loss'), '.4f')} | {_fmt(r.get('telemetry_loss'), '.4f')} | "
            f"{_fmt(r.get('coordinator_cpu'), '.2f')} | "
            f"{_fmt(r.get('cpu_us_per_vehicle_s'), '.0f')} | "
            f"{_fmt(r.get('stub_cpu'), '.2f')} | {_fmt(m.get('achieved_rate_hz'), '.1f')} | "
            f"{_fmt(m.get('telemetry_rate_hz'), '.1f')} | {_fmt(m.get('cpu'), '.2f')} | "
            f"{_fmt(m.get('cpu_us_per_vehicle_s'), '.0f')} | {_fmt(m.get('cpu_ratio'), '.1f')} | "
            f"{_fmt(r.get('load_avg'), '.1f')} |"
        )
    return "\n".join(lines)


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [r["vehicles"] for r in rows]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    ax1.plot(
        n, [r.get("coordinator_cpu", math.nan) for r in rows], "o-", label="gcs-bearing coordinator"
    )
    if any("mavsdk" in r for r in rows):
        ax1.plot(
            n, [r.get("mavsdk", {}).get("cpu", math.nan) for r in rows], "s--", label="MAVSDK 4.1"
        )
    ax1.plot(n, [r.get("stub_cpu", math.nan) for r in rows], "^:", label="vehicle-sim (stub)")
    ax1.axhline(1.0, color="grey", lw=0.8)
    ax1.set_xlabel("vehicles N")
    ax1.set_ylabel("CPU, share of one core")
    ax1.set_title(f"CPU at {rows[0]['rate_hz']:g} Hz per vehicle")
    ax1.legend()
    ax2.plot(
        n, [r.get("p99_tick_to_wire_ms", math.nan) for r in rows], "o-", label="p99 tick to wire"
    )
    ax2.plot(
        n, [r.get("p99_telemetry_age_ms", math.nan) for r in rows], "s-", label="p99 telemetry age"
    )
    ax2.axhline(5.0, color="grey", lw=0.8, ls="--")
    ax2.axhline(2000.0 / rows[0]["rate_hz"], color="grey", lw=0.8, ls=":")
    ax2.set_xlabel("vehicles N")
    ax2.set_ylabel("ms")
    ax2.set_title("gcs-bearing latency (targets: 5 ms, 2 periods)")
    ax2.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        kind, mission, out, warmup, seconds, sim_pid = sys.argv[2:8]
        if kind == "coordinator":
            coordinator_child(
                mission, out, float(warmup), float(seconds), int(sim_pid), *sys.argv[8:11]
            )
        else:
            mavsdk_child(mission, out, float(warmup), float(seconds), int(sim_pid))
        return
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--vehicles", type=int, default=100)
    ap.add_argument("--rate", type=float, default=50.0, help="control.rate_hz")
    ap.add_argument("--seconds", type=float, default=10.0, help="measured window, s")
    ap.add_argument("--warmup", type=float, default=2.0, help="s of forming before the window")
    ap.add_argument(
        "--mavsdk", action="store_true", help="also drive the same fleet with MAVSDK 4.1"
    )
    ap.add_argument(
        "--pin",
        action="store_true",
        help=(
            "pin the coordinator to one CPU and the stub to another "
            "(the first two this process may use)"
        ),
    )
    ap.add_argument(
        "--nice",
        type=int,
        default=0,
        help="scheduling niceness of the stub and the measured "
        "process (negative needs root; for a machine busy with other work)",
    )
    ap.add_argument(
        "--curve",
        type=Path,
        metavar="DIR",
        help="run N = 10, 50, 100, 200, 300, 500 and write "
        "curve.md, curve.json and curve.png into DIR",
    )
    ap.add_argument("--sizes", type=int, nargs="+", default=list(CURVE_SIZES), help="N for --curve")
    ap.add_argument(
        "--mavsdk-max", type=int, default=300, help="--curve: largest N driven with MAVSDK"
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument(
        "--coordinators",
        type=int,
        default=1,
        metavar="K",
        help="split the fleet over K coordinator processes sharing the zenoh bus (run --owns); "
        "prints the combined figures and each coordinator's",
    )
    args = ap.parse_args()
    if args.pin and pin_cpus() is None:
        ap.error("--pin needs two CPUs this process may run on")
    if args.coordinators > 1:
        r = measure_split(args.vehicles, args.coordinators, args.rate, args.seconds, args.warmup)
        print(json.dumps(r) if args.json else table([r]), flush=True)
        return
    if args.curve is None:
        r = measure(
            args.vehicles, args.rate, args.seconds, args.warmup, args.mavsdk, args.pin, args.nice
        )
        print(json.dumps(r) if args.json else table([r]), flush=True)
        return
    args.curve.mkdir(parents=True, exist_ok=True)
    rows = []
    for n in args.sizes:
        r = measure(
            n,
            args.rate,
            args.seconds,
            args.warmup,
            args.mavsdk and n <= args.mavsdk_max,
            args.pin,
            args.nice,
        )
        rows.append(r)
        print(json.dumps(r), file=sys.stderr, flush=True)
        (args.curve / "curve.json").write_text(json.dumps(rows, indent=1))
    (args.curve / "curve.md").write_text(table(rows) + "\n")
    plot(rows, args.curve / "curve.png")
    print(json.dumps(rows) if args.json else table(rows))


if __name__ == "__main__":
    main()
