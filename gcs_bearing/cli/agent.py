"""``gcs-bearing agent``: followers' controllers in their own process, on the zenoh bus."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from gcs_bearing.cli.console import fail, mission_or_exit
from gcs_bearing.cli.options import endpoints_option, mission_argument


def agent(
    mission_path: Path = mission_argument("mission YAML file (the coordinator's own)"),
    agent_id: str = typer.Option(
        ...,
        "--id",
        metavar="IDS",
        help="the follower(s) whose controllers this process runs: 3, or 2-151,160 "
        "(one process hosting many evaluates their laws together)",
    ),
    speed: float = typer.Option(
        1.0,
        "--speed",
        min=0.01,
        help="clock scale of a sped-up vehicle-sim run (bearing age limits shrink by it)",
    ),
    bus_listen: list[str] | None = endpoints_option(
        "--bus-listen", "zenoh endpoint(s) to listen on (default: none)"
    ),
    bus_connect: list[str] | None = endpoints_option(
        "--bus-connect",
        "zenoh endpoint(s) to connect to (default: the mission's "
        "bus.zenoh.listen and connect, where the coordinator is)",
    ),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="log every state change on stderr"),
) -> None:
    """Followers' controllers on the zenoh bus.

    Each takes <prefix>/bearings/I and publishes <prefix>/cmd/I.

    With the coordinator's own mission file the agent connects to the coordinator's endpoints
    instead of listening on them, so one file serves every process; --bus-connect points it
    at a coordinator on another machine.
    """
    import logging

    from gcs_bearing.bus.agent import run_agent
    from gcs_bearing.bus.session import BusError
    from gcs_bearing.fleet.peers import parse_owned

    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING,
        stream=sys.stderr,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    mission = mission_or_exit(mission_path)
    z = mission.bus.zenoh
    listen = list(bus_listen or [])
    connect = list(bus_connect) if bus_connect else [*z.listen, *z.connect]
    try:
        mission = mission.with_endpoints(listen, connect)
    except ValueError as exc:
        raise fail(f"--bus-listen/--bus-connect: {exc}") from None
    try:
        ids = sorted(parse_owned(agent_id, [int(a.id) for a in mission.agents], option="--id"))
    except ValueError as exc:
        raise fail(f"{mission_path}: {exc}") from None
    try:
        code = run_agent(mission, ids, speed=speed)
    except ValueError as exc:
        raise fail(f"{mission_path}: --id {agent_id}: {exc}") from None
    except BusError as exc:
        raise fail(str(exc)) from None
    raise typer.Exit(code)
