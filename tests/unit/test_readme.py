"""The documentation stays true to the repository: the mission reference is the schema's
own, the README stays short, and every relative link leads to a file that exists."""

from __future__ import annotations

import re
from pathlib import Path

from gcs_bearing.mission import Mission
from gcs_bearing.mission.reference import BEGIN, END, mission_fields, mission_reference

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
MISSIONS = ROOT / "docs" / "missions.md"
README_MAX_LINES = 300

#: ``[text](target)`` and ``![alt](target)``, with an optional "title" after the target.
_INLINE_LINK = re.compile(
    r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)"
)
#: ``[label]: target`` reference definitions.
_REFERENCE_LINK = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+.*)?$", re.MULTILINE)
_FENCE = re.compile(r"^(```|~~~).*?^\1[ \t]*$", re.MULTILINE | re.DOTALL)
_CODE_SPAN = re.compile(r"(`+)(?:(?!\1).)+?\1", re.DOTALL)


def _documents() -> list[Path]:
    return [README, *sorted((ROOT / "docs").glob("*.md"))]


def _link_targets(text: str) -> list[str]:
    """Every link target in Markdown ``text``, outside code blocks and code spans."""
    prose = _CODE_SPAN.sub("", _FENCE.sub("", text))
    return _INLINE_LINK.findall(prose) + _REFERENCE_LINK.findall(prose)


def _is_relative(target: str) -> bool:
    return not (target.startswith(("#", "//")) or re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*:", target))


def test_missions_page_carries_the_generated_reference():
    text = MISSIONS.read_text(encoding="utf-8")
    assert BEGIN in text and END in text, "docs/missions.md lacks the generated mission reference"
    block = text[text.index(BEGIN) : text.index(END) + len(END)]
    assert block == mission_reference(), (
        "docs/missions.md's mission reference is stale: paste the output of "
        "`.venv/bin/python -m gcs_bearing.mission.reference` between the markers"
    )


def test_every_mission_field_is_described():
    missing = [path for path, _, text in mission_fields(Mission) if not text]
    assert missing == []


def test_readme_is_short():
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= README_MAX_LINES, (
        f"README.md has {len(lines)} lines (at most {README_MAX_LINES}): move the detail into docs/"
    )


def test_every_relative_link_points_to_a_file_in_the_repository():
    broken = []
    for doc in _documents():
        for target in _link_targets(doc.read_text(encoding="utf-8")):
            if not _is_relative(target):
                continue
            path = target.split("#", 1)[0].split("?", 1)[0]
            resolved = (doc.parent / path).resolve()
            if not resolved.is_relative_to(ROOT) or not resolved.exists():
                broken.append(f"{doc.relative_to(ROOT)}: {target}")
    assert broken == [], "links to files that do not exist:\n" + "\n".join(broken)


def test_the_link_scanner_finds_links_and_skips_code():
    text = (
        'See [the page](docs/a.md#part), ![fig](img.png "title") and [ref].\n\n'
        "[ref]: ../b.md\n\n```yaml\nedges: [[1, 2]](not/a/link.md)\n```\n"
        "`[x](not-a-link.md)` and [web](https://example.com).\n"
    )
    assert _link_targets(text) == ["docs/a.md#part", "img.png", "https://example.com", "../b.md"]
    assert [t for t in _link_targets(text) if _is_relative(t)] == [
        "docs/a.md#part",
        "img.png",
        "../b.md",
    ]
