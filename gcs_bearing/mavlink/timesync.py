"""The round trip to a vehicle, from TIMESYNC (sans-IO).

A request carries ``tc1 = 0`` and ``ts1`` = our clock in ns; the vehicle answers with its
own clock in ``tc1`` and our ``ts1`` echoed. Only answers that echo one of our latest
requests count (a stale or foreign answer is ignored); the estimate is the median of the
last :data:`ROUND_TRIP_SAMPLES` round trips, robust to one late datagram.
"""

from __future__ import annotations

import statistics
from typing import Final

__all__ = ["ROUND_TRIP_SAMPLES", "RoundTrip"]

#: TIMESYNC round trips kept for the estimate (their median).
ROUND_TRIP_SAMPLES: Final = 5


class RoundTrip:
    """The median TIMESYNC round trip to one vehicle, seconds (None until one is answered)."""

    __slots__ = ("_asked", "_samples", "median")

    def __init__(self) -> None:
        self._asked: dict[int, float] = {}  # ts1 (ns) -> when we asked
        self._samples: list[float] = []
        self.median: float | None = None

    def ask(self, now: float) -> int:
        """A new request at ``now``: the ``ts1`` to send. An unanswered old one is forgotten."""
        ts1 = int(now * 1e9)
        asked = self._asked
        asked[ts1] = now
        if len(asked) > ROUND_TRIP_SAMPLES:
            del asked[next(iter(asked))]
        return ts1

    def answer(self, ts1: int, now: float) -> float | None:
        """An answer echoing ``ts1`` arrived at ``now``: the new median, or None if ignored."""
        asked = self._asked.pop(ts1, None)
        if asked is None:  # not an answer to a request of ours (or a duplicate)
            return None
        samples = self._samples
        samples.append(now - asked)
        del samples[:-ROUND_TRIP_SAMPLES]
        self.median = float(statistics.median(samples))
        return self.median
