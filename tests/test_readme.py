"""The mission reference of docs/missions.md is the schema's own: every field's description,
default and unit live in the models, and the page is generated from them."""

from __future__ import annotations

from pathlib import Path

from gcs_bearing.mission.model import Mission
from gcs_bearing.mission.reference import BEGIN, END, mission_fields, mission_reference

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "docs" / "missions.md"


def test_missions_page_carries_the_generated_reference():
    text = MISSIONS.read_text(encoding="utf-8")
    assert BEGIN in text and END in text, "docs/missions.md lacks the generated mission reference"
    block = text[text.index(BEGIN): text.index(END) + len(END)]
    assert block == mission_reference(), (
        "docs/missions.md's mission reference is stale: paste the output of "
        "`.venv/bin/python -m gcs_bearing.mission.reference` between the markers")


def test_every_mission_field_is_described():
    missing = [path for path, _, text in mission_fields(Mission) if not text]
    assert missing == []
