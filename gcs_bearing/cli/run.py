"""``gcs-bearing run``: the coordinator daemon, and the flight steps ``demo`` shares with it."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from gcs_bearing.cli.console import echo_warning, fail, fmt, mission_or_exit
from gcs_bearing.cli.options import endpoints_option, mission_argument
from gcs_bearing.exit_codes import EXIT_DONE
from gcs_bearing.mission import Mission

if TYPE_CHECKING:
    from gcs_bearing.fleet.report import Summary


def run(
    mission_path: Path = mission_argument(),
    until: float | None = typer.Option(
        None, "--until", min=0.0, help="end the run at this mission time (s since forming began)"
    ),
    log_dir: Path | None = typer.Option(
        None, "--log", help="write mavlink.tlog, run.npz and summary.json here"
    ),
    json_out: bool = typer.Option(
        False, "--json", help="print the summary as one JSON object on stdout"
    ),
    speed: float = typer.Option(
        1.0,
        "--speed",
        min=0.01,
        help="clock scale, matching `vehicle-sim --speed` (every rate and timeout scales)",
    ),
    force: bool = typer.Option(False, "--force", help="fly a start that breaks (39) anyway"),
    quiet: bool = typer.Option(
        False, "--quiet", help="log lines instead of the live table, even on a terminal"
    ),
    distributed: bool = typer.Option(
        False,
        "--distributed",
        help="run no controllers here: each follower's `gcs-bearing agent` "
        "computes its command from the bus",
    ),
    owns: str | None = typer.Option(
        None,
        "--owns",
        metavar="IDS",
        help="fly only these agents' MAVLink links, e.g. 1-150 or 1,3,4; other "
        "coordinators of the same mission own the rest (they share the bus)",
    ),
    bus_listen: list[str] | None = endpoints_option(
        "--bus-listen", "zenoh listen endpoint(s) instead of the mission's bus.zenoh.listen"
    ),
    bus_connect: list[str] | None = endpoints_option(
        "--bus-connect", "zenoh endpoint(s) to connect to instead of bus.zenoh.connect"
    ),
) -> None:
    """The coordinator daemon: fly the mission's vehicles into formation over MAVLink.

    Exit 0 done, 2 bad input, 3 a vehicle was missing, lost or failed (named on stderr),
    130 interrupted (every vehicle switched to Hold first).
    """
    mission = _bus_override(mission_or_exit(mission_path), bus_listen, bus_connect)
    refuse_unflyable(mission, mission_path, force)
    owned = None
    if owns is not None:
        from gcs_bearing.fleet.peers import parse_owned

        try:
            owned = parse_owned(owns, [int(a.id) for a in mission.agents])
        except ValueError as exc:
            raise fail(f"{mission_path}: {exc}") from None
    if until is None and mission.control.settle_time is None:
        echo_warning("neither --until nor control.settle_time is set: flying until interrupted")
    from gcs_bearing.fleet.launch import fly

    with refusals_exit():
        summary = fly(
            mission,
            until=until,
            speed=speed,
            log_dir=log_dir,
            quiet=quiet,
            distributed=distributed,
            owned=owned,
        )
    finish_run(summary, mission, json_out, log_dir)
    if summary.exit_code != EXIT_DONE:
        raise fail(summary.reason, summary.exit_code)


def _bus_override(mission: Mission, listen: list[str] | None, connect: list[str] | None) -> Mission:
    """The mission with its zenoh endpoints replaced from the command line (validated again)."""
    if not listen and not connect:
        return mission
    try:
        return mission.with_endpoints(listen or None, connect or None)
    except ValueError as exc:
        raise fail(f"--bus-listen/--bus-connect: {exc}") from None


def refuse_unflyable(mission: Mission, mission_path: Path, force: bool) -> None:
    """Exit 2 on the mission's first refusal unless ``force``; print what is only a warning."""
    from gcs_bearing.offline.checks import check_mission

    report = check_mission(mission)
    if report.refusals and not force:
        raise fail(f"{mission_path}: {report.refusals[0]}")
    for r in report.refusals:
        echo_warning(f"(--force) {r}")
    for w in report.warnings:
        echo_warning(w)


@contextmanager
def refusals_exit() -> Iterator[None]:
    """A flight the daemon refuses before anything moves exits with the refusal's code."""
    from gcs_bearing.fleet.launch import FlightRefused

    try:
        yield
    except FlightRefused as exc:
        raise fail(str(exc), exc.code) from None


def finish_run(
    summary: Summary,
    mission: Mission,
    json_out: bool,
    log_dir: Path | None,
    figures: list[Path] | None = None,
) -> None:
    """Print a flight's summary on stdout: one JSON object, or lines with the log and figures."""
    import json

    out = summary.as_dict()
    if log_dir is not None:
        out["log"] = str(log_dir)
    if figures:
        out["figures"] = [str(f) for f in figures]
    if json_out:
        typer.echo(json.dumps(out))
    else:
        for line in _summary_lines(summary, mission.control.tolerance):
            typer.echo(line)
        if log_dir is not None:
            typer.echo(f"  log: {log_dir} (mavlink.tlog, run.npz, summary.json)")
        if figures:
            typer.echo(f"  figures: {', '.join(str(f) for f in figures)}")


def _summary_lines(summary: Summary, tolerance: float) -> list[str]:
    s = summary
    return [
        f"{s.mission}: law {s.law}, flew to t = {s.t_end:.2f} s, exit {s.exit_code}: {s.reason}",
        (
            f"  formation error ||xi||: {fmt(s.formation_error, ' m')}   (largest follower "
            f"{fmt(s.max_follower_error, ' m')}, tolerance {tolerance:g} m)"
        ),
        f"  converged (stays below tolerance) at: {fmt(s.converged_at, ' s')}",
        f"  min distance between agents: {fmt(s.min_distance, ' m')}",
        f"  max command ||u_i||: {fmt(s.max_command, ' m/s')}",
    ]
