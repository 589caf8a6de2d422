"""TIMESYNC with one vehicle, and the round trip it measures (sans-IO).

A request carries ``tc1 = 0`` and ``ts1`` = our clock in ns; the vehicle answers with its
own clock in ``tc1`` and our ``ts1`` echoed. Only answers that echo one of our latest
requests count (a stale or foreign answer is ignored); the estimate is the median of the
last :data:`ROUND_TRIP_SAMPLES` round trips, robust to one late datagram.

:class:`Timesync` is a link's side of it: a request every period, each request of the
vehicle's (PX4 sends them) answered with our clock and its ``ts1``, addressed to the
asker, and a :class:`~gcs_bearing.mavlink.events.RoundTripMeasured` for every answer.
"""

from __future__ import annotations

import statistics
from typing import Any, Final

from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.mavlink.codec import TimesyncFrames
from gcs_bearing.mavlink.events import RoundTripMeasured
from gcs_bearing.mavlink.outbox import Outbox

__all__ = ["ROUND_TRIP_SAMPLES", "RoundTrip", "Timesync"]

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


class Timesync:
    """One link's TIMESYNC: requests every ``period`` once started, the vehicle's answered.

    ``fast``: the fast codec's packer, which sets MAVLink 2's target fields; without it
    (a signed link) frames go through pymavlink, whose dialect has no target fields.
    ``target``: the vehicle's system and component, which our requests address.
    """

    __slots__ = ("_fast", "_outbox", "_period", "_target", "due", "round_trip")

    def __init__(
        self,
        outbox: Outbox,
        fast: TimesyncFrames | None,
        period: float,
        target: tuple[int, int],
    ) -> None:
        self._outbox = outbox
        self._fast = fast
        self._period = period
        self._target = target
        self.round_trip = RoundTrip()
        #: When the next request is due (None until :meth:`start`).
        self.due: float | None = None

    def start(self, first: float) -> None:
        """Ask first at ``first``, then every period."""
        self.due = first

    def poll(self, now: float) -> None:
        """Ask if a request is due (on the period's grid, never a burst after a pause)."""
        due = self.due
        if due is not None and now >= due:
            self._send(0, self.round_trip.ask(now), *self._target, now)
            self.due = max(due + self._period, now)

    def received(self, msg: Any, now: float) -> RoundTripMeasured | None:
        """A TIMESYNC from the vehicle: its request answered, or our answer measured."""
        if msg.tc1 == 0:  # the vehicle asks: our clock, its ts1 echoed, to the asker
            self._send(int(now * 1e9), msg.ts1, msg.get_srcSystem(), msg.get_srcComponent(), now)
            return None
        median = self.round_trip.answer(msg.ts1, now)
        return None if median is None else RoundTripMeasured(median)

    def _send(self, tc1: int, ts1: int, system: int, component: int, now: float) -> None:
        outbox, fast = self._outbox, self._fast
        if fast is None:
            outbox.send(mavlink2.MAVLink_timesync_message(tc1, ts1), now)
        else:
            outbox.put(fast.pack(outbox.claim(), tc1, ts1, system, component))
