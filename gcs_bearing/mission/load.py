"""Reading a mission file: YAML in, a validated :class:`~gcs_bearing.mission.model.Mission` out.

Validation happens once, here, at the edge; everything downstream receives the frozen
:class:`~gcs_bearing.mission.model.Mission`. Every refusal is a :class:`MissionError`
that names the file, the field path (dotted, zero-based list indices:
``agents.2.initial``) and the reason, whichever layer found it: YAML, pydantic's field
checks, or the mission's own checks of its structure, links and limits.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from gcs_bearing.mission.model import FieldError, Mission

__all__ = ["MissionError", "load_mission", "parse_mission"]


class MissionError(ValueError):
    """A mission file was refused. ``str()`` is ``"<file>: <field>: <reason>"``."""

    def __init__(self, source: str, field: str, reason: str) -> None:
        self.source = source
        self.field = field
        self.reason = reason
        where = f"{source}: {field}" if field else source
        super().__init__(f"{where}: {reason}")


def _format_loc(loc: tuple[Any, ...]) -> str:
    return ".".join(str(p) for p in loc if not (isinstance(p, str) and p.startswith("function-")))


def parse_mission(data: Any, source: str = "<mission>") -> Mission:
    """Validate an already-parsed YAML document; raises :class:`MissionError`.

    ``source`` names the document in the refusal (the file, for :func:`load_mission`).
    Of several problems the first is reported, with how many more there are.
    """
    if not isinstance(data, dict):
        raise MissionError(
            source, "", f"expected a mapping at the top level, got {type(data).__name__}"
        )
    try:
        return Mission.model_validate(data)
    except FieldError as exc:
        raise MissionError(source, exc.field, exc.reason) from None
    except ValidationError as exc:
        err = exc.errors()[0]
        field = _format_loc(tuple(err.get("loc", ())))
        ctx_error = (err.get("ctx") or {}).get("error")
        if isinstance(ctx_error, FieldError):
            raise MissionError(source, ctx_error.field, ctx_error.reason) from None
        msg = err.get("msg", "invalid")
        if err.get("type") == "extra_forbidden":
            msg = "unknown key"
        msg = msg.removeprefix("Value error, ")
        if "input" in err and err.get("type") not in ("extra_forbidden", "missing"):
            shown = repr(err["input"])
            if len(shown) < 80:
                msg = f"{msg} (got {shown})"
        more = len(exc.errors()) - 1
        if more:
            msg += f" (and {more} more problem{'s' if more > 1 else ''})"
        raise MissionError(source, field, msg) from None


def load_mission(path: str | Path) -> Mission:
    """Load and validate a mission YAML file; raises :class:`MissionError`."""
    path = Path(path)
    source = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MissionError(source, "", "file not found") from None
    except OSError as exc:
        raise MissionError(source, "", f"cannot read: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise MissionError(source, "", "not UTF-8 text") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise MissionError(source, "", f"malformed YAML: {where}{problem}") from None
    return parse_mission(data, source)
