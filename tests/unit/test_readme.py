"""The README's mission reference is the schema's own (STYLE.md: config that explains itself)."""

from __future__ import annotations

from pathlib import Path

from gcs_bearing.mission import Mission
from gcs_bearing.mission.reference import BEGIN, END, mission_fields, mission_reference

README = Path(__file__).resolve().parents[2] / "README.md"


def test_readme_mission_reference_matches_the_models():
    text = README.read_text(encoding="utf-8")
    assert BEGIN in text and END in text, "README lacks the generated mission reference"
    block = text[text.index(BEGIN): text.index(END) + len(END)]
    assert block == mission_reference(), (
        "README's mission reference is stale: paste the output of "
        "`.venv/bin/python -m gcs_bearing.mission.reference` between the markers")


def test_every_mission_field_is_described():
    missing = [path for path, _, text in mission_fields(Mission) if not text]
    assert missing == []
