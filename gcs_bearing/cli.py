"""Command line: ``gcs-bearing check|simulate|run|agent|demo|plot``.

Exit codes (DESIGN.md): 0 done, 2 bad input, 3 a vehicle was lost or failed,
130 interrupted. Results go to stdout (``--json``: one JSON object); logs and
progress go to stderr.
"""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from gcs_bearing.mission import Mission, MissionError, load_mission

EXIT_OK = 0
EXIT_BAD_INPUT = 2
EXIT_LOST = 3
EXIT_INTERRUPTED = 130

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Bearing-only formation coordination for PX4/MAVLink drone teams.",
)


@app.callback()
def _root() -> None:
    """Bearing-only formation coordination for PX4/MAVLink drone teams."""


def fail(message: str, code: int = EXIT_BAD_INPUT) -> typer.Exit:
    """Print ``message`` on stderr and return the Exit to raise."""
    typer.echo(f"gcs-bearing: error: {message}", err=True)
    return typer.Exit(code)


def mission_or_exit(path: Path) -> Mission:
    """Load a mission; a refusal prints the file, field and reason and exits 2."""
    try:
        return load_mission(path)
    except MissionError as exc:
        raise fail(str(exc)) from None


@app.command()
def agent(
    mission_path: Path = typer.Argument(..., metavar="MISSION", help="mission YAML file"),
    agent_id: int = typer.Option(..., "--id", help="the follower whose controller this process runs"),
    speed: float = typer.Option(1.0, "--speed", min=0.01,
                                help="clock scale of a sped-up vehicle-sim run (bearing age limits shrink by it)"),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="log every state change on stderr"),
) -> None:
    """One follower's controller on the zenoh bus (subscribes <prefix>/bearing/I/*, publishes <prefix>/cmd/I)."""
    import logging

    from gcs_bearing.agent import run_agent

    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    mission = mission_or_exit(mission_path)
    try:
        code = run_agent(mission, agent_id, speed=speed)
    except ValueError as exc:
        raise fail(f"{mission_path}: --id {agent_id}: {exc}") from None
    except RuntimeError as exc:
        raise fail(str(exc)) from None
    raise typer.Exit(code)


def main() -> None:
    app(prog_name="gcs-bearing")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
