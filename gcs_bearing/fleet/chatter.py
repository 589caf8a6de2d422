"""A follower flying a limit cycle at full speed is noticed and its loop gain lowered.

A sampled loop whose gain is too high for the vehicle it meets does not diverge: it
settles into a limit cycle with every command at ``control.max_speed``, reversing each
half period, while ‖ξ‖ stays where it is. That is chatter, and it is what a hand-tuned
mission does on a vehicle slower than the one it was tuned on. Each forming tick the
coordinator keeps, per follower, the last ``WINDOW`` seconds of its flown commands; once a
second it looks for

- commands at the limit (``‖u_i‖ ≥ 0.95 max_speed``) in at least :data:`SATURATED` of the
  window's ticks,
- commands that cancel out: the norm of their mean at most :data:`NET` of their mean
  norm (a limit cycle flips or circles; an approach keeps its heading),
- and ‖ξ‖ not falling: its median over the window's second half at least
  :data:`NOT_FALLING` of its median over the first.

A follower that shows all three has its loop gain cut by :data:`CUT` (its controller's
command is scaled by the gain before saturation, its integral gain by the same factor),
down to :data:`FLOOR`; each cut is logged with the figures that caused it. Under
``control.tuning: auto`` a follower is judged only once a whole window has passed since its
response was identified: the tuning's choice gets its chance first. The gain is
never raised again during a run: a loop that chattered once is flown softer until the
end, and the log says so.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

__all__ = ["CUT", "FLOOR", "NET", "SATURATED", "WINDOW", "ChatterGuard"]

#: Seconds of commands each decision looks at.
WINDOW = 3.0
#: Share of the window's ticks at the limit that counts as saturated.
SATURATED = 0.25
#: ‖mean u‖ / mean ‖u‖ over the window at or below which the commands cancel out.
NET = 0.3
#: ‖ξ‖'s median over the window's second half over its first, at or above which it is not
#: falling.
NOT_FALLING = 0.8
#: What one decision multiplies a chattering follower's gain by (a limit cycle at full
#: speed is far past the stable gain: halving it took four windows on PX4's response).
CUT = 0.25
#: The smallest gain a follower's loop is lowered to.
FLOOR = 1.0 / 16.0


class ChatterGuard:
    """Per follower ``(N_f,)``: a command history and the loop gain it flies with."""

    def __init__(self, followers: Sequence[int], d: int, rate_hz: float, max_speed: float) -> None:
        self.followers = [int(a) for a in followers]
        self.max_speed = float(max_speed)
        self.size = max(4, round(WINDOW * rate_hz))
        n = len(self.followers)
        self._u = np.zeros((self.size, n, d))
        self._xi = np.full(self.size, np.nan)
        self._count = 0
        self.gain: NDArray[np.float64] = np.ones(n)

    def apply(self, sent: NDArray[np.float64]) -> NDArray[np.float64]:
        """The followers' commands ``(N_f, d)`` scaled by their loop gains."""
        if (self.gain == 1.0).all():
            return sent
        return sent * self.gain[:, None]

    def record(self, flown: NDArray[np.float64], xi_norm: float) -> None:
        """One forming tick: the commands ``(N_f, d)`` flown and the ‖ξ‖ they came from."""
        row = self._count % self.size
        self._u[row] = flown
        self._xi[row] = xi_norm
        self._count += 1

    def reset(self) -> None:
        """The fleet held: a new window starts."""
        self._count = 0

    def judge(self, eligible: NDArray[np.bool_] | None = None) -> list[str]:
        """Look at the last window; cut the gain of each follower that chatters (of those
        ``eligible`` ``(N_f,)``, default all), and say why."""
        if self._count < self.size:
            return []
        order = (np.arange(self.size) + self._count) % self.size  # oldest first
        u = self._u[order]
        xi = self._xi[order]
        half = self.size // 2
        before, after = np.median(xi[:half]), np.median(xi[half:])
        if not (np.isfinite(before) and np.isfinite(after)) or after < NOT_FALLING * before:
            return []
        speed = np.linalg.norm(u, axis=-1)  # (K, N_f)
        at_limit = (speed >= 0.95 * self.max_speed).mean(axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            net = np.linalg.norm(u.mean(axis=0), axis=-1) / speed.mean(axis=0)
        chatters = (at_limit >= SATURATED) & (net <= NET) & (self.gain > FLOOR)
        if eligible is not None:
            chatters &= eligible
        notes = []
        for k in np.flatnonzero(chatters).tolist():
            self.gain[k] = max(FLOOR, CUT * self.gain[k])
            notes.append(
                f"warning: agent {self.followers[k]}: chatter: its commands were at the "
                f"{self.max_speed:g} m/s limit {at_limit[k]:.0%} of the last {WINDOW:g} s, "
                f"going nowhere (net {net[k]:.0%} of it), while ||xi|| went from {before:.2f} to "
                f"{after:.2f} m: its loop gain is lowered to {self.gain[k]:g}"
            )
        if notes:
            self._count = 0  # judge the new gain on a window of its own
        return notes
