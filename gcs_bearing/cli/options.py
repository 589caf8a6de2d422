"""Parameters that several commands declare alike: the mission file and the zenoh endpoints."""

from __future__ import annotations

from typing import Any

import typer


def mission_argument(help_text: str = "mission YAML file") -> Any:
    """The required MISSION argument: the path of a mission YAML file."""
    return typer.Argument(..., metavar="MISSION", help=help_text)


def endpoints_option(flag: str, help_text: str) -> Any:
    """A zenoh endpoint option (``--bus-listen``, ``--bus-connect``), repeatable, default none."""
    return typer.Option(None, flag, metavar="ENDPOINT", help=help_text)
