"""``vehicle-sim MISSION``: the fleet behind real UDP sockets, one per vehicle, like PX4 SITL.

This is the thin I/O adapter around :class:`vehicle_sim.fleet.SimFleet` (the aioquic
``asyncio/protocol.py`` shape): datagrams in, ``datagrams_to_send(now)`` out, one timer
re-armed from ``next_timer()``. Nothing here knows MAVLink.

Per vehicle: a UDP socket bound and an initial destination as PX4 SITL numbers them
(:mod:`vehicle_sim.numbering`: instance i binds 14580+i and sends to 14540+i, or 14549 for
i > 9). The first datagram's sender becomes the reply address for good, whatever it held
(garbage, unsigned or wrongly signed frames included): PX4 locks onto its first client
(``mavlink_receiver.cpp``, ``set_client_source_initialized``), so a second sender cannot
divert replies, though its packets are still parsed.

Time: simulation seconds since start, ``speed`` times real time. Physics steps at the
mission's ``physics_hz`` on that clock.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import signal
import socket
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from gcs_bearing.mavlink.signing import ClockGroup, mission_signing, vehicle_stream
from gcs_bearing.mission import Mission, MissionError, load_mission
from vehicle_sim.fleet import SimFleet, Spawn, StreamSet
from vehicle_sim.impair import ImpairmentSettings
from vehicle_sim.numbering import px4_ports
from vehicle_sim.px4 import Refusals, Signing
from vehicle_sim.px4.params import default_params

__all__ = ["FleetServer", "ServerOptions", "main"]

#: The loop sleeps at least this long between wakes and at most this long (real s).
MIN_SLEEP = 0.0005
MAX_SLEEP = 0.05
#: The physics may fall at most this far behind the clock (simulation s). A host too busy
#: to keep real time makes the simulation run slower than real time, as a Gazebo world's
#: real-time factor drops below 1, rather than spin through a backlog of steps while every
#: vehicle falls silent. Every step the physics is behind is that much older telemetry for
#: the loop that flies it: 50 ms is two and a half periods of a 50 Hz coordinator.
MAX_BEHIND = 0.05
EXIT_OK, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 2, 130


@dataclass(frozen=True, slots=True)
class ServerOptions:
    speed: float = 1.0
    seed: int | None = None
    spawn: Spawn = "ground"
    impairments: ImpairmentSettings | None = None
    host: str = "127.0.0.1"
    verbose: bool = False
    warmup: float = 5.0
    streams: StreamSet = "px4"
    signing_timestamp_behind: float = 0.0
    report: str | None = None
    no_origin: frozenset[int] = frozenset()
    refusals: Mapping[int, Refusals] = field(default_factory=dict)
    params: Mapping[str, float] = field(default_factory=dict)  # every vehicle's, at boot
    vehicle_model: Literal["paper", "px4"] | None = None  # None: the mission's


class _VehicleSocket(asyncio.DatagramProtocol):
    """One vehicle's UDP socket: feeds the fleet, remembers the first client."""

    def __init__(
        self, server: FleetServer, agent_id: int, default_dest: tuple[str, int] | None
    ) -> None:
        self.server = server
        self.agent_id = agent_id
        self.dest = default_dest
        self.client: tuple[str, int] | None = None
        self.transport: asyncio.DatagramTransport | None = None
        self.send_errors = 0

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        if self.client is None:
            # PX4: the first datagram of any content, from anyone, sets the reply address for
            # good (signed or not: mavlink_receiver.cpp locks before it parses).
            self.client = (addr[0], addr[1])
            self.dest = self.client
        self.server.on_datagram(self.agent_id, data)

    def error_received(self, exc: Exception) -> None:
        self.send_errors += 1  # e.g. ICMP port unreachable while nobody listens yet

    def send(self, data: bytes) -> None:
        if self.dest is not None and self.transport is not None:
            self.transport.sendto(data, self.dest)


def _factory(proto: _VehicleSocket) -> Callable[[], _VehicleSocket]:
    return lambda: proto


class FleetServer:
    """Runs a :class:`SimFleet` on an asyncio loop with one socket per vehicle."""

    def __init__(self, mission: Mission, options: ServerOptions) -> None:
        if not options.speed > 0:
            raise ValueError(f"--speed must be > 0, got {options.speed}")
        self.mission = mission
        self.options = options
        # MAVLink 2 signing when the mission names a key (gcs_bearing.mavlink.signing): every
        # vehicle signs and drops what is not signed with it; timestamps persist per vehicle.
        self.signing = mission_signing(mission)
        self.fleet = SimFleet(
            mission,
            spawn=options.spawn,
            seed=options.seed,
            impairments=options.impairments,
            signing=None if self.signing is None else Signing(self.signing.key.secret),
            warmup=options.warmup,
            streams=options.streams,
            report=options.report,
            no_origin=options.no_origin,
            refusals=options.refusals,
            params=options.params,
            exit_summary=True,
            vehicle_model=options.vehicle_model,
        )
        self.clocks: ClockGroup | None = None
        if self.signing is not None:
            self.clocks = ClockGroup(
                self.signing,
                {vehicle_stream(a, v.sysid): v.mav for a, v in self.fleet.vehicles.items()},
                # A PX4 power-cycled since its key was provisioned restarts its signing
                # clock at the stored value, behind the wall clock.
                wall_time=time.time() - options.signing_timestamp_behind,
            )
        self.sockets: dict[int, _VehicleSocket] = {}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._t0 = 0.0
        self.slipped = 0.0  # simulation s the clock gave up to a host too busy for real time
        self._timer: asyncio.TimerHandle | None = None
        self._flush_pending = False
        self._inbox: list[tuple[int, bytes]] = []  # read, not yet given to the fleet
        self._stopped: asyncio.Future[int] | None = None

    def now(self) -> float:
        """Simulation time: real time since start times ``speed``, less what was slipped."""
        assert self._loop is not None
        t = (self._loop.time() - self._t0) * self.options.speed
        behind = t - self.fleet.t
        if behind > MAX_BEHIND:
            slip = behind - MAX_BEHIND
            self._t0 += slip / self.options.speed
            self.slipped += slip
            t -= slip
        return t

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        self._loop = loop
        for agent in self.fleet.ids:
            ports = px4_ports(self.mission, agent)
            dest = ports.send_to
            sim_port = ports.bind
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                sock.bind((self.options.host, sim_port))
            except OSError as exc:
                sock.close()
                self.close()
                raise OSError(
                    f"agent {agent}: cannot bind UDP {self.options.host}:{sim_port}: {exc.strerror}"
                ) from None
            sock.setblocking(False)
            proto = _VehicleSocket(self, agent, dest)
            await loop.create_datagram_endpoint(_factory(proto), sock=sock)
            # libuv (uvloop) sets SO_REUSEADDR on a socket it adopts: then a second process
            # that sets it too (another vehicle-sim, a GCS's udpin) could bind this vehicle's
            # port and take its commands. PX4's port is its own.
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 0)
            self.sockets[agent] = proto
        self._t0 = loop.time()
        self._arm_timer(0.0)

    def on_datagram(self, agent_id: int, data: bytes) -> None:
        # Kept until the flush that follows this read of the sockets, then given to the fleet
        # at one `now`: the physics catches up once per loop pass, not once per datagram (a
        # busy host that lets the loop read a socket's backlog of setpoints in one pass would
        # otherwise step the physics for each, and telemetry would wait for the whole pass).
        # Flushed after every read, reply or not: telemetry that fell due meanwhile leaves
        # now rather than at the timer (case 3's loop has little latency margin).
        self._inbox.append((agent_id, data))
        if not self._flush_pending:
            self._flush_pending = True
            assert self._loop is not None
            self._loop.call_soon(self._tick)

    def _arm_timer(self, delay: float) -> None:
        assert self._loop is not None
        if self._timer is not None:
            self._timer.cancel()
        self._timer = self._loop.call_later(delay, self._tick)

    def _tick(self) -> None:
        self._flush_pending = False
        now = self.now()
        if self._inbox:
            inbox, self._inbox = self._inbox, []
            for agent, data in inbox:
                self.fleet.receive(agent, data, now)
        if self.clocks is not None:
            self.clocks.tick(now)
        sockets = self.sockets
        for agent, data in self.fleet.datagrams_to_send(now):
            sockets[agent].send(data)
        wait = (self.fleet.next_timer() - self.now()) / self.options.speed
        self._arm_timer(min(MAX_SLEEP, max(MIN_SLEEP, wait)))

    def close(self) -> None:
        if self.clocks is not None:
            self.clocks.close()
            self.clocks = None
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        for proto in self.sockets.values():
            if proto.transport is not None:
                proto.transport.close()

    def summary(self) -> str:
        s = [v.stats for v in self.fleet.vehicles.values()]
        signing = (
            ""
            if self.signing is None
            else (
                f", {sum(x.unsigned for x in s)} unsigned and "
                f"{sum(x.bad_signature for x in s)} wrongly signed frames dropped"
            )
        )
        return (
            f"vehicle-sim: t={self.fleet.t:.1f} s, "
            f"received {sum(x.datagrams for x in s)} datagrams "
            f"({sum(x.garbage for x in s)} garbage{signing}), "
            f"sent {sum(x.sent_datagrams for x in s)} datagrams, "
            f"{self.slipped:.2f} s behind real time"
        )


async def _serve(mission: Mission, options: ServerOptions) -> int:
    server = FleetServer(mission, options)
    await server.start()
    loop = asyncio.get_running_loop()
    stopped: asyncio.Future[int] = loop.create_future()

    def stop(code: int) -> None:
        if not stopped.done():
            stopped.set_result(code)

    loop.add_signal_handler(signal.SIGINT, stop, EXIT_INTERRUPTED)
    loop.add_signal_handler(signal.SIGTERM, stop, EXIT_OK)
    ports = [px4_ports(mission, a).bind for a in server.fleet.ids]
    print(
        f"vehicle-sim: {len(ports)} vehicles ready on {options.host}:{min(ports)}..{max(ports)} "
        f"(spawn {options.spawn}, speed {options.speed:g}"
        f"{'' if server.signing is None else ', signing key ' + server.signing.key.fingerprint})",
        file=sys.stderr,
        flush=True,
    )
    try:
        code = await stopped
    finally:
        server.close()
    if options.verbose:
        print(server.summary(), file=sys.stderr)
    return code


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="vehicle-sim",
        description="A PX4-like MAVLink SITL stub flying every agent of MISSION (model (3) "
        "with the mission's faults, drift and delay).",
    )
    p.add_argument("mission", metavar="MISSION", help="mission YAML file")
    p.add_argument(
        "--speed", type=float, default=1.0, help="simulation time per real second (default 1)"
    )
    p.add_argument("--seed", type=int, default=None, help="seed of the impairment RNGs")
    p.add_argument(
        "--spawn",
        choices=("air", "ground"),
        default="ground",
        help="ground (default, as PX4 boots): disarmed in Hold at the mission's spawn_layout "
        "point, each vehicle's local origin its spawn point; air: hovering armed in Hold at "
        "the start, local frame the mission frame (the fast option)",
    )
    p.add_argument(
        "--warmup",
        type=float,
        default=5.0,
        metavar="SECONDS",
        help="ground spawn: simulated seconds before each estimator has its origin and global "
        "position (no GPS_GLOBAL_ORIGIN, arming denied until then; default 5, 0 allowed)",
    )
    p.add_argument(
        "--streams",
        choices=("px4", "minimal"),
        default="px4",
        help="default telemetry: px4 (PX4's ONBOARD set, default) or minimal (fewer, slower "
        "streams: cheaper for large fleets)",
    )
    p.add_argument(
        "--signing-timestamp-behind",
        type=float,
        default=0.0,
        metavar="SECONDS",
        help="signed missions: the vehicles' first signed frames carry a timestamp this far "
        "behind the wall clock (a PX4 power-cycled since its key was provisioned)",
    )
    p.add_argument(
        "--report",
        default=None,
        metavar="PATH",
        help="at exit, write JSON: t, the world-frame formation error from true positions, "
        "every agent's world position, how often it was armed and how far it moved",
    )
    p.add_argument(
        "--no-origin",
        default=None,
        metavar="IDS",
        help="these agents' estimators never get an origin (e.g. 3 or 1,4-6): no "
        "GPS_GLOBAL_ORIGIN, no global position, arming denied",
    )
    p.add_argument(
        "--deny-arming",
        default=None,
        metavar="IDS",
        help="these agents' preflight checks never pass: every arming request DENIED",
    )
    p.add_argument(
        "--refuse-offboard",
        default=None,
        metavar="IDS",
        help="these agents never allow OFFBOARD: DO_SET_MODE's second ACK TEMPORARILY_REJECTED",
    )
    p.add_argument(
        "--refuse-param",
        action="append",
        default=[],
        metavar="IDS:NAME",
        help="these agents do not take a PARAM_SET of NAME: they answer with the value they "
        "keep, as a locked parameter (repeatable)",
    )
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="boot every vehicle with this PX4 parameter value, as a `param set` in PX4's "
        "startup, e.g. MPC_XY_VEL_MAX=3 (repeatable)",
    )
    p.add_argument(
        "--vehicle-model",
        choices=("paper", "px4"),
        default=None,
        help="the vehicles' response to a velocity setpoint (default: the mission's "
        "simulation.vehicle_model): 'paper', model (3) under a first-order lag; 'px4', PX4's "
        "multicopter velocity controller with its default gains",
    )
    p.add_argument("--loss", type=float, default=None, help="drop probability per datagram, 0..1")
    p.add_argument("--latency", type=float, default=None, help="one-way delay, s")
    p.add_argument(
        "--jitter", type=float, default=None, help="extra uniform delay in [0, jitter], s"
    )
    p.add_argument("--duplicate", type=float, default=None, help="duplication probability, 0..1")
    p.add_argument("-v", "--verbose", action="store_true", help="print link counters at exit")
    return p


def _impairments(args: argparse.Namespace, mission: Mission) -> ImpairmentSettings:
    base = mission.simulation.impairments

    def pick(cli: float | None, default: float) -> float:
        return default if cli is None else cli

    return ImpairmentSettings(
        loss=pick(args.loss, base.loss),
        latency=pick(args.latency, base.latency),
        jitter=pick(args.jitter, base.jitter),
        duplicate=pick(args.duplicate, base.duplicate),
    )


def _agents(spec: str | None, mission: Mission, option: str) -> frozenset[int]:
    """An IDS option (``3``, ``1,4-6``): those agents, each in the mission (ValueError)."""
    if spec is None:
        return frozenset()
    # The coordinator's own --owns syntax; imported here, so a vehicle-sim that is not told
    # to misbehave does not load the bus.
    from gcs_bearing.fleet.peers import parse_owned

    return parse_owned(spec, [int(a.id) for a in mission.agents], option)


def _refusals(args: argparse.Namespace, mission: Mission) -> dict[int, Refusals]:
    """``--deny-arming``, ``--refuse-offboard`` and ``--refuse-param``, per agent."""
    arming = _agents(args.deny_arming, mission, "--deny-arming")
    offboard = _agents(args.refuse_offboard, mission, "--refuse-offboard")

    params: dict[int, set[str]] = {}
    for spec in args.refuse_param:
        who, sep, name = str(spec).rpartition(":")
        if not sep or not who or not name.strip():
            raise ValueError(f"--refuse-param {spec!r}: expected IDS:NAME, e.g. 3:COM_OBL_RC_ACT")
        for agent in _agents(who, mission, "--refuse-param"):
            params.setdefault(agent, set()).add(name.strip())
    return {
        a: Refusals(arming=a in arming, offboard=a in offboard, params=frozenset(params.get(a, ())))
        for a in sorted(arming | offboard | set(params))
    }


def _params(specs: Sequence[str]) -> dict[str, float]:
    """``--param NAME=VALUE`` options as a mapping; a malformed one, or a name the vehicles
    do not have, is a ValueError naming it."""
    out: dict[str, float] = {}
    for spec in specs:
        name, sep, value = str(spec).partition("=")
        try:
            number = float(value)
        except ValueError:
            number = math.nan
        if not sep or not name.strip() or not math.isfinite(number):
            raise ValueError(f"--param {spec!r}: expected NAME=VALUE, e.g. MPC_XY_VEL_MAX=3")
        known = [p.name for p in default_params(1)]
        if name.strip() not in known:
            raise ValueError(
                f"--param {spec!r}: vehicle-sim has no parameter {name.strip()!r} "
                f"(it has {', '.join(known)})"
            )
        out[name.strip()] = number
    return out


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        mission = load_mission(args.mission)
        options = ServerOptions(
            speed=args.speed,
            seed=args.seed,
            spawn=args.spawn,
            impairments=_impairments(args, mission),
            verbose=args.verbose,
            warmup=args.warmup,
            streams=args.streams,
            signing_timestamp_behind=args.signing_timestamp_behind,
            report=args.report,
            no_origin=_agents(args.no_origin, mission, "--no-origin"),
            refusals=_refusals(args, mission),
            params=_params(args.param),
            vehicle_model=args.vehicle_model,
        )
        if not options.speed > 0:
            raise ValueError(f"--speed must be > 0, got {args.speed}")
        if not options.warmup >= 0:
            raise ValueError(f"--warmup must be >= 0, got {args.warmup}")
        if not options.signing_timestamp_behind >= 0:
            raise ValueError(
                f"--signing-timestamp-behind must be >= 0, got {args.signing_timestamp_behind}"
            )
        mission_signing(mission)  # a missing or malformed signing key is bad input (exit 2)
    except (MissionError, ValueError) as exc:
        print(f"vehicle-sim: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    loop_factory: Any = None
    try:
        import uvloop

        loop_factory = uvloop.new_event_loop
    except ImportError:  # pragma: no cover - uvloop is a dependency off Windows
        pass
    try:
        with asyncio.Runner(loop_factory=loop_factory) as runner:
            return runner.run(_serve(mission, options))
    except OSError as exc:
        print(f"vehicle-sim: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
