"""How much of a vehicle's traffic arrives: the link quality, from MAVLink sequence numbers.

A link reports the fraction of its vehicle's frames that arrived
(:attr:`~gcs_bearing.mavlink.events.PositionReceived.link_quality`); the coordinator holds
the fleet below ``control.min_link_quality`` (docs/operations.md, Failsafes).
"""

from __future__ import annotations

import math

__all__ = ["SequenceLoss"]


class SequenceLoss:
    """The fraction of one sender's frames that arrive, from MAVLink sequence numbers.

    Every frame a MAVLink component sends carries ``seq``, one more than the last
    (mod 256), whatever the message; a jump of ``d`` means ``d - 1`` frames were lost on
    the way. Unlike counting a stream's samples this does not mistake a sender that
    streams slower than asked (or falls behind and skips samples, as vehicle-sim does on
    a loaded machine) for a lossy link. Fed ``frame(seq, now)`` for every genuine frame
    of the vehicle; counts are kept in ``buckets`` slices of ``window`` seconds of the
    receiver's clock. A step back of 128 or more is a late (reordered) frame: it arrived,
    its slot was already counted. Silence longer than ``window`` (link loss, a reboot)
    starts the count again, since ``seq`` may have wrapped any number of times.
    :meth:`fraction` is ``None`` until ``window`` seconds and ``min_frames`` frames have
    been seen, then ``arrived / sent`` in ``[0, 1]`` over the last ``window`` seconds.
    """

    __slots__ = (
        "_arrived",
        "_bucket",
        "_cur",
        "_exp",
        "_last",
        "_last_at",
        "_n",
        "_recv",
        "_sent",
        "_since",
        "min_frames",
        "window",
    )

    def __init__(self, window: float = 1.0, buckets: int = 10, min_frames: int = 20) -> None:
        if not (math.isfinite(window) and window > 0) or buckets < 1:
            raise ValueError(
                f"window must be a positive number of seconds and buckets >= 1, got "
                f"{window}, {buckets}"
            )
        self.window = float(window)
        self.min_frames = int(min_frames)
        self._n = int(buckets)
        self._bucket = self.window / self._n
        self._exp = [0] * self._n
        self._recv = [0] * self._n
        self._sent = self._arrived = 0  # the sums of _exp and _recv, kept as they change
        self._cur = 0
        self._last: int | None = None
        self._last_at = -math.inf
        self._since = math.inf

    def reset(self) -> None:
        self._exp = [0] * self._n
        self._recv = [0] * self._n
        self._sent = self._arrived = 0
        self._last = None
        self._last_at = -math.inf
        self._since = math.inf

    def frame(self, seq: int, now: float) -> None:
        last = self._last
        if last is None or now - self._last_at > self.window:
            if last is not None:
                self.reset()
            self._since = now
            gap = 1
            self._last = seq
        else:
            d = (seq - last) & 0xFF
            if d == 0:
                return  # a duplicate
            if d >= 128:
                gap = 0  # late: it arrived, its slot was counted as lost when the jump came
            else:
                gap = d
                self._last = seq
        self._last_at = now
        b = int(now / self._bucket)
        cur = self._cur
        if b != cur:
            if b - cur >= self._n or b < cur:
                self._exp = [0] * self._n
                self._recv = [0] * self._n
                self._sent = self._arrived = 0
            else:
                for step in range(cur + 1, b + 1):
                    k = step % self._n
                    self._sent -= self._exp[k]
                    self._arrived -= self._recv[k]
                    self._exp[k] = 0
                    self._recv[k] = 0
            self._cur = b
        k = b % self._n
        self._exp[k] += gap
        self._recv[k] += 1
        self._sent += gap
        self._arrived += 1

    def fraction(self) -> float | None:
        if self._last is None or self._last_at - self._since < self.window:
            return None
        sent = self._sent  # read once a tick per vehicle: kept, not summed
        if sent < self.min_frames:
            return None
        return min(1.0, self._arrived / sent)
