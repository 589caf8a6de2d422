"""CPU cost of one coordinator tick, no network: where the per-vehicle microseconds go.

    .venv/bin/python benchmarks/tick.py 300          # N = 300, 500 ticks, thread CPU time
    .venv/bin/python benchmarks/tick.py 300 --gap 17 # ... with 17 ms idle before each tick, as live

Builds `gcs-bearing run`'s Daemon (embedded bus controllers on a private zenoh session) for
benchmarks/swarm.py's N-vehicle strip without opening sockets, feeds every link an OFFBOARD
HEARTBEAT and then one LOCAL_POSITION_NED frame per tick (packed by pymavlink, taken by the
link, its events written to the daemon's telemetry table as the daemon does), puts the
fleet in the forming phase and times (thread CPU, so a busy machine does not inflate it)
the receive path, views(), Coordinator.step() and _execute() (packing every setpoint) per
tick, after ``--warmup`` untimed ticks. ``--profile`` prints cProfile's top functions.

Back to back, a tick runs on warm caches; the live loop idles ~17 ms between ticks at
300 vehicles and 50 Hz, and on this VM the same work then costs 2-3x more CPU.
``--gap MS`` sleeps that long before each timed tick to measure it that way.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from pymavlink.dialects.v20 import common as mavlink2
from swarm import swarm_mission

from gcs_bearing.bus.controllers import BusControllers
from gcs_bearing.fleet.daemon import Daemon
from gcs_bearing.fleet.origins import Geodetic
from gcs_bearing.fleet.states import Phase
from gcs_bearing.mavlink.events import OriginReceived
from gcs_bearing.mavlink.frames import enu_to_ned
from gcs_bearing.mission import load_mission


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("n", type=int, nargs="?", default=300)
    ap.add_argument("--ticks", type=int, default=500)
    ap.add_argument(
        "--warmup", type=int, default=20, help="untimed first ticks (lazy imports, caches)"
    )
    ap.add_argument("--profile", action="store_true")
    ap.add_argument(
        "--gap", type=float, default=0.0, help="ms idle before each tick (the live loop's gap)"
    )
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "m.yaml"
        path.write_text(
            yaml.safe_dump(swarm_mission(args.n, prefix=f"bench/tick{time.monotonic_ns()}"))
        )
        mission = load_mission(path)
    bus = BusControllers(mission)
    daemon = Daemon(mission, bus=bus, session=bus.session)
    coord = daemon.coord
    geo = coord.geometry
    period = 1.0 / mission.control.rate_hz
    for v in coord.vehicles:
        v.ready = v.offboard_seen = True
        v.stream_since = 0.0
    coord.phase = Phase.FORMING
    coord.started_at = coord.forming_since = 0.0
    now = 1.0
    table = daemon.telemetry
    vehicles = {a: mavlink2.MAVLink(None, mission.sysid(a), 1) for a in daemon.links}
    start = {a: enu_to_ned(mission.to_enu(geo.p0[k])).tolist() for k, a in enumerate(daemon.links)}

    def receive(agent: int, frame: bytes, now: float) -> None:
        """What the transport does with a datagram: the link takes it, its events go to the
        daemon (its table, and the rest such as a vehicle's origin)."""
        for event in daemon.links[agent].receive_datagram(frame, now):
            if isinstance(event, OriginReceived):
                daemon._origin(
                    agent, Geodetic.from_mavlink(event.latitude, event.longitude, event.altitude)
                )
            else:
                table.apply(table.index[agent], event)

    offboard = 6 << 16  # PX4 main mode OFFBOARD in custom_mode
    o = mission.origin
    origin = mavlink2.MAVLink_gps_global_origin_message(
        round(o.lat * 1e7), round(o.lon * 1e7), round(o.alt * 1e3), 0
    )
    for agent, mav in vehicles.items():
        beat = mavlink2.MAVLink_heartbeat_message(2, 12, 129, offboard, 4, 3).pack(mav)
        receive(agent, beat, now)
        receive(agent, origin.pack(mav), now)  # each vehicle's EKF origin: the mission's own
        daemon.links[agent].datagrams_to_send()
    t_receive = t_views = t_step = t_exec = t_after = 0.0
    prof = None
    if args.profile:
        import cProfile

        prof = cProfile.Profile(time.thread_time)
    for tick in range(-args.warmup, args.ticks):
        if tick == 0 and prof is not None:
            prof.enable()
        now = 1.0 + (tick + args.warmup) * period
        t_ms = int(now * 1000)
        frames = {
            a: mavlink2.MAVLink_local_position_ned_message(t_ms, *start[a], 0, 0, 0).pack(mav)
            for a, mav in vehicles.items()
        }
        if args.gap > 0:
            time.sleep(args.gap / 1e3)
        r0 = time.thread_time()
        for agent, frame in frames.items():
            receive(agent, frame, now - 0.004)
        c0 = time.thread_time()
        views = daemon.views()
        c1 = time.thread_time()
        actions = coord.step(now, views)
        c2 = time.thread_time()
        daemon._execute(actions, now)
        for link in daemon.links.values():
            link.datagrams_to_send()
        c3 = time.thread_time()
        coord.settle()  # as the daemon does once the setpoints are on the wire
        c4 = time.thread_time()
        if tick >= 0:
            t_receive += c0 - r0
            t_views += c1 - c0
            t_step += c2 - c1
            t_exec += c3 - c2
            t_after += c4 - c3
    if prof is not None:
        prof.disable()
        import pstats

        pstats.Stats(prof).sort_stats(os.environ.get("TICK_SORT", "tottime")).print_stats(
            int(os.environ.get("TICK_TOP", "25"))
        )
    bus.close()
    per = 1e6 / (args.ticks * args.n)
    wire = t_views + t_step + t_exec
    gap = f" after {args.gap:g} ms idle each" if args.gap > 0 else ""
    whole = t_receive + wire + t_after
    print(
        f"N={args.n}{gap} phase={coord.phase.value}: CPU µs per vehicle·tick: "
        f"receive one position {t_receive * per:.1f}, views {t_views * per:.1f}, "
        f"step {t_step * per:.1f}, execute+pack {t_exec * per:.1f}, "
        f"tick to the wire {wire * per:.1f}; after it (statistics) {t_after * per:.1f} "
        f"-> {whole / (args.ticks * period):.2f} of a core at {mission.control.rate_hz:g} Hz"
    )


if __name__ == "__main__":
    main()
