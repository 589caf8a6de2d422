"""Python's garbage collection moved out of the tick and into the slack after it.

CPython collects its young generation whenever allocations outnumber frees by 700, so
at 300 vehicles a collection lands inside a tick every few ticks, and the middle
generation's (about 1 ms here) and the oldest's (about 25 ms, over everything the
daemon built at start-up) land in the tick-to-wire tail or make a tick overrun.
While a daemon loop runs, :class:`TickCollector` turns the automatic collector off,
freezes what start-up built (``gc.freeze``: never scanned again, as long-lived
servers do), and runs the same generational schedule itself, once the tick's
setpoints are on the wire: generation 0 once the count passes the threshold, every
10th of those generation 1, every 100th generation 2. Nothing is left uncollected;
only the moment changes.

Several loops in one process (tests run daemons on threads) nest: the collector is
back on when the last one ends.
"""

from __future__ import annotations

import gc
import threading
import time
from types import TracebackType

__all__ = ["TickCollector"]

_lock = threading.Lock()
_active = 0
_was_enabled = True


class TickCollector:
    """``with TickCollector() as garbage: ... garbage.after_tick()`` around a paced loop."""

    def __init__(self) -> None:
        self.collections = [0, 0, 0]  # per generation, run by after_tick
        self.seconds = 0.0  # spent in them

    def __enter__(self) -> TickCollector:
        global _active, _was_enabled
        with _lock:
            if _active == 0:
                _was_enabled = gc.isenabled()
                gc.collect()
                gc.freeze()
                gc.disable()
            _active += 1
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        global _active
        with _lock:
            _active -= 1
            if _active == 0:
                gc.unfreeze()
                if _was_enabled:
                    gc.enable()

    def after_tick(self) -> None:
        """Collect what the collector would have collected during the tick (if anything is due)."""
        threshold = gc.get_threshold()[0] or 700
        if gc.get_count()[0] < threshold:
            return
        young = self.collections[0] + self.collections[1] + self.collections[2] + 1
        generation = 2 if young % 100 == 0 else 1 if young % 10 == 0 else 0
        start = time.perf_counter()
        gc.collect(generation)
        self.seconds += time.perf_counter() - start
        self.collections[generation] += 1
