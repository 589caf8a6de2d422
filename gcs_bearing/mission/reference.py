"""The mission file reference of ``docs/missions.md``, generated from the pydantic models.

``python -m gcs_bearing.mission.reference`` prints the Markdown table, between the
:data:`BEGIN` and :data:`END` markers; ``tests/unit/test_readme.py`` checks that
``docs/missions.md`` carries exactly this table, so the schema and its documentation
cannot drift apart: every field's description, default and unit live in the models.
"""

from __future__ import annotations

import typing
from collections.abc import Iterator

from pydantic import BaseModel
from pydantic.fields import FieldInfo

from gcs_bearing.mission.model import Mission

__all__ = ["BEGIN", "END", "mission_fields", "mission_reference"]

BEGIN = "<!-- mission-reference:begin (generated: python -m gcs_bearing.mission.reference) -->"
END = "<!-- mission-reference:end -->"


def _submodel(annotation: object) -> tuple[type[BaseModel] | None, bool]:
    """The model a field holds (directly, optionally or as a list) and whether it is a list."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation, False
    is_list = typing.get_origin(annotation) is list
    for arg in typing.get_args(annotation):
        inner, _ = _submodel(arg)
        if inner is not None:
            return inner, is_list
    return None, False


def _default(info: FieldInfo) -> str:
    if info.is_required():
        return "required"
    if info.default_factory is not None:
        value = info.default_factory()  # type: ignore[call-arg]
        if isinstance(value, BaseModel):
            return "(section)"
    else:
        value = info.default
    if value is None:
        return "none"
    if isinstance(value, tuple):
        value = list(value)
    return f"`{value!r}`" if not isinstance(value, str) else f"`{value}`"


#: Meanings of the fields whose model carries no description (the rest come from the models).
_NOTES = {
    "name": "mission name (reports, logs, figure titles)",
    "dimension": "2 (fixed altitude) or 3",
    "agents": "the agents, leaders first (Lemma 1 needs at least one leader)",
    "agents[].role": "leader or follower",
    "edges": "undirected sensing graph, pairs of agent ids; B_ff must be non-singular",
    "protocol": "the law the followers fly",
    "control": "the sampled control loop of the coordinator",
    "simulation": "the simulator's truth; the coordinator never reads it",
    "vehicles": "where each vehicle is reached",
    "vehicles.entries[].id": "the agent this entry overrides",
    "bus": "zenoh bus of the distributed controllers",
    "bus.zenoh": "zenoh session configuration",
    "bus.zenoh.mode": "peer or client",
    "bus.zenoh.connect": "zenoh endpoints to connect to",
    "safety": "limits the coordinator enforces",
    "simulation.impairments": "per-link impairments the simulator applies",
}


def mission_fields(
    model: type[BaseModel] = Mission, prefix: str = ""
) -> Iterator[tuple[str, str, str]]:
    """``(path, default, description)`` for every field, depth first, in declaration order."""
    for name, info in model.model_fields.items():
        inner, is_list = _submodel(info.annotation)
        path = prefix + name
        text = info.description or _NOTES.get(path, "")
        yield path, _default(info), text.replace("|", "\\|")
        if inner is not None:
            yield from mission_fields(inner, prefix + name + ("[]." if is_list else "."))


def mission_reference() -> str:
    """The Markdown table between :data:`BEGIN` and :data:`END`."""
    rows = ["| field | default | meaning |", "| --- | --- | --- |"]
    rows += [f"| `{path}` | {default} | {text} |" for path, default, text in mission_fields()]
    return "\n".join([BEGIN, *rows, END])


if __name__ == "__main__":  # pragma: no cover
    print(mission_reference())
