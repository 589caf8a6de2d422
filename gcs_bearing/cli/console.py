"""What every command reports through: errors with their exit code, warnings, the mission
load it starts with, and the numbers of a summary line."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from gcs_bearing.exit_codes import EXIT_BAD_INPUT
from gcs_bearing.mission import Mission, MissionError, load_mission


def fail(message: str, code: int = EXIT_BAD_INPUT) -> typer.Exit:
    """Print ``message`` on stderr and return the Exit to raise."""
    typer.echo(f"gcs-bearing: error: {message}", err=True)
    return typer.Exit(code)


def echo_warning(text: str) -> None:
    """Print ``text`` on stderr as a warning; the command goes on."""
    typer.echo(f"gcs-bearing: WARNING: {text}", err=True)


def mission_or_exit(path: Path) -> Mission:
    """Load a mission; a refusal prints the file, field and reason and exits 2."""
    try:
        return load_mission(path)
    except MissionError as exc:
        raise fail(str(exc)) from None


def fmt(value: Any, unit: str = "", digits: int = 3) -> str:
    """A summary's quantity to ``digits`` significant digits with its unit; None is "never"."""
    if value is None:
        return "never"
    return f"{value:.{digits}g}{unit}"
