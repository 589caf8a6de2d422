"""What one link has to send: its frames in order, each with the link's next sequence number.

A link's frames come two ways: pymavlink messages, packed (and, on a signed link, signed)
by :meth:`Outbox.send`; and frames the fast codec (:mod:`gcs_bearing.mavlink.codec`)
packs with a sequence number :meth:`Outbox.claim` hands out. Either way the sequence runs
0..255 and wraps, and every frame is counted in the link's ``counters.sent``.
"""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.mavlink.counters import LinkCounters
from gcs_bearing.mavlink.signing import SignatureClock

__all__ = ["Outbox"]


class Outbox:
    """The frames a link has queued, and the sequence number of its next one."""

    __slots__ = ("_clock", "_counters", "_frames", "_mav", "_seq")

    def __init__(
        self, mav: mavlink2.MAVLink, clock: SignatureClock | None, counters: LinkCounters
    ) -> None:
        self._mav = mav
        self._clock = clock
        self._counters = counters
        self._frames: list[bytes] = []
        self._seq = 0

    def claim(self) -> int:
        """The sequence number for a frame packed elsewhere, counted as sent."""
        seq = self._seq
        self._seq = (seq + 1) & 0xFF
        self._counters.sent += 1
        return seq

    def pack(self, msg: Any, now: float | None) -> bytes:
        """``msg`` packed with the next sequence number (signed at ``now`` on a signed link)."""
        mav = self._mav
        if self._clock is not None:
            self._clock.advance(mav, now)
        mav.seq = self.claim()
        frame: bytes = msg.pack(mav)
        return frame

    def send(self, msg: Any, now: float | None) -> None:
        """Queue ``msg``, packed by :meth:`pack`."""
        self._frames.append(self.pack(msg, now))

    def put(self, frame: bytes) -> None:
        """Queue a frame packed with a sequence number from :meth:`claim`."""
        self._frames.append(frame)

    def drain(self) -> list[bytes]:
        """The frames queued since the last call, oldest first."""
        frames = self._frames
        self._frames = []
        return frames

    def __bool__(self) -> bool:
        return bool(self._frames)
