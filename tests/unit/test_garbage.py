"""The daemon's loop collects garbage between ticks (gcs_bearing/garbage.py)."""

from __future__ import annotations

import gc
import weakref

from gcs_bearing.fleet.garbage import TickCollector


class _Node:
    def __init__(self) -> None:
        self.other: _Node | None = None


def _cycle() -> weakref.ref[_Node]:
    a, b = _Node(), _Node()
    a.other, b.other = b, a  # only the cycle collector can free these
    return weakref.ref(a)


def test_the_automatic_collector_is_off_inside_and_restored_after_nested_loops():
    assert gc.isenabled()
    with TickCollector():
        assert not gc.isenabled()
        with TickCollector():
            assert not gc.isenabled()
        assert not gc.isenabled()  # another loop still runs
    assert gc.isenabled()
    assert gc.get_freeze_count() == 0


def test_after_tick_frees_reference_cycles_once_the_young_generation_is_due():
    with TickCollector() as garbage:
        dead = _cycle()
        garbage.after_tick()
        if gc.get_count()[0] < gc.get_threshold()[0]:
            assert dead() is not None  # not due yet, and nothing collects behind the loop's back
        for _ in range(gc.get_threshold()[0] * 2):
            _cycle()
        garbage.after_tick()
        assert dead() is None
        assert sum(garbage.collections) >= 1 and garbage.seconds > 0.0


def test_every_tenth_collection_reaches_the_middle_generation():
    with TickCollector() as garbage:
        for _ in range(20):
            for _ in range(gc.get_threshold()[0] + 10):
                _cycle()
            garbage.after_tick()
    assert garbage.collections[1] == 2 and garbage.collections[0] == 18
