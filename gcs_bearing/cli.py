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


def main() -> None:
    app(prog_name="gcs-bearing")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
