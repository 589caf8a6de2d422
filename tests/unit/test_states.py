"""The flight phases and their transitions: one table, drawn in the docs."""

from __future__ import annotations

from pathlib import Path

import pytest

from gcs_bearing.fleet.states import (
    DIAGRAM_BEGIN,
    DIAGRAM_END,
    TRANSITIONS,
    Phase,
    TransitionError,
    Trigger,
    mermaid,
    next_phase,
)

DOCS = Path(__file__).resolve().parents[2] / "docs" / "architecture.md"


def test_the_architecture_page_draws_exactly_the_transition_table():
    text = DOCS.read_text(encoding="utf-8")
    assert DIAGRAM_BEGIN in text and DIAGRAM_END in text, (
        "docs/architecture.md lacks the state diagram"
    )
    block = text[text.index(DIAGRAM_BEGIN) : text.index(DIAGRAM_END) + len(DIAGRAM_END)]
    assert block == mermaid(), (
        "the state diagram is stale: paste the output of "
        "`python -m gcs_bearing.fleet.states` between the markers"
    )


def test_every_phase_is_reachable_from_discovery_and_only_done_is_final():
    reached, frontier = {Phase.DISCOVERY}, [Phase.DISCOVERY]
    while frontier:
        phase = frontier.pop()
        for (source, _), target in TRANSITIONS.items():
            if source is phase and target not in reached:
                reached.add(target)
                frontier.append(target)
    assert reached == set(Phase)
    assert {source for source, _ in TRANSITIONS} == set(Phase) - {Phase.DONE}


def test_an_interrupt_ends_every_live_phase_and_only_holding_finishes_an_ending():
    for phase in (Phase.DISCOVERY, Phase.PREPARE, Phase.FORMING, Phase.PAUSED):
        assert next_phase(phase, Trigger.INTERRUPTED) in (Phase.ENDING, Phase.DONE)
    assert [t for (source, t) in TRANSITIONS if source is Phase.ENDING] == [Trigger.HELD]


def test_a_transition_outside_the_table_is_refused():
    with pytest.raises(TransitionError, match="no transition from done on PROBLEM"):
        next_phase(Phase.DONE, Trigger.PROBLEM)
    with pytest.raises(TransitionError, match="from discovery on READY"):
        next_phase(Phase.DISCOVERY, Trigger.READY)
