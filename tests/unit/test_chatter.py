"""A follower flying a limit cycle at full speed has its loop gain lowered, and says why."""

from __future__ import annotations

import numpy as np

from gcs_bearing.fleet.chatter import CUT, FLOOR, ChatterGuard

RATE = 50.0


def _fly(guard: ChatterGuard, commands, xi, seconds: float = 3.0) -> list[str]:
    notes: list[str] = []
    for k in range(round(seconds * RATE)):
        guard.record(np.asarray(commands(k), dtype=float), xi(k))
        if (k + 1) % round(RATE) == 0:
            notes += guard.judge()
    return notes


def _bang(k: int) -> list[list[float]]:
    # Follower 3 flips between +5 and -5 m/s every half second; follower 4 is calm.
    s = 5.0 if (k // 25) % 2 == 0 else -5.0
    return [[s, 0.0], [0.1, 0.0]]


def test_a_limit_cycle_at_full_speed_halves_that_followers_gain_and_says_why():
    guard = ChatterGuard([3, 4], 2, RATE, 5.0)
    notes = _fly(guard, _bang, lambda k: 1.7)
    assert guard.gain.tolist() == [CUT, 1.0]
    assert len(notes) == 1 and notes[0].startswith("warning: agent 3: chatter:")
    assert "100% of the last 3 s" in notes[0] and f"lowered to {CUT:g}" in notes[0]
    np.testing.assert_allclose(guard.apply(np.ones((2, 2))), [[CUT, CUT], [1.0, 1.0]])
    _fly(guard, _bang, lambda k: 1.7, seconds=60.0)
    assert guard.gain[0] == FLOOR  # never below the floor


def test_saturated_commands_while_the_formation_closes_are_not_chatter():
    guard = ChatterGuard([3, 4], 2, RATE, 5.0)
    assert _fly(guard, _bang, lambda k: 2.0 - 0.01 * k) == []  # ||xi|| falling
    guard = ChatterGuard([3, 4], 2, RATE, 5.0)
    approach = _fly(guard, lambda k: [[5.0, 0.0], [0.0, 5.0]], lambda k: 1.0)  # no reversal
    assert approach == [] and guard.gain.tolist() == [1.0, 1.0]


def test_a_hold_starts_a_new_window():
    guard = ChatterGuard([3], 1, RATE, 5.0)
    for k in range(140):
        guard.record(np.array([[5.0 if (k // 25) % 2 == 0 else -5.0]]), 1.0)
    guard.reset()
    for k in range(20):
        guard.record(np.array([[5.0 if (k // 5) % 2 == 0 else -5.0]]), 1.0)
    assert guard.judge() == []  # not a whole window since the hold
