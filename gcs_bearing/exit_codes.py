"""The exit codes of every gcs-bearing command, in one place."""

from __future__ import annotations

from typing import Final

__all__ = ["EXIT_BAD_INPUT", "EXIT_DONE", "EXIT_INTERRUPTED", "EXIT_LOST"]

#: The run (or check) finished as asked.
EXIT_DONE: Final = 0
#: Bad input: a mission, an option or a key was refused before anything moved.
EXIT_BAD_INPUT: Final = 2
#: A vehicle was lost or failed (missing, refused a command, lost beyond the grace period).
EXIT_LOST: Final = 3
#: SIGINT/SIGTERM: every vehicle was switched to Hold.
EXIT_INTERRUPTED: Final = 130
