"""The law names ``--law`` and ``--compare`` accept, and how a report labels each law."""

from __future__ import annotations

import typing

from gcs_bearing.cli.console import fail
from gcs_bearing.mission import Protocol

#: The law names a mission may use (protocol.law), from the schema itself.
LAW_NAMES: tuple[str, ...] = typing.get_args(Protocol.model_fields["law"].annotation)

#: The paper's equation behind each law, printed after its name.
LAW_LABELS: dict[str, str] = {
    "fault_tolerant": "(9) regularised, delta",
    "fault_tolerant_literal": "(9) as written",
    "collision_free": "(37)",
    "continuous": "(51)+(52)",
    "baseline": "baseline [47]",
}


def check_law(law: str | None) -> None:
    """Exit 2 naming the known laws unless ``law`` is one of them (or not given)."""
    if law is not None and law not in LAW_NAMES:
        raise fail(f"--law: unknown law {law!r}; known: {', '.join(LAW_NAMES)}")
