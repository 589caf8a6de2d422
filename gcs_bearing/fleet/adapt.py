"""The forming loop adapting to the vehicles it meets: identification, tuning, chatter.

One object per flight sequence holds the three parts and their order:

- :class:`gcs_bearing.fleet.response.ResponseFit` identifies each follower's velocity
  response from its flown commands and its telemetry (``control.tuning: auto``);
- :class:`gcs_bearing.control.tuning.LoopTuning` turns it into each agent's lead and each
  follower's integral gain;
- :class:`gcs_bearing.fleet.chatter.ChatterGuard` notices a follower flying a limit cycle
  at full speed and lowers its loop gain; under ``tuning: auto`` only a window after that
  follower was identified, so the tuning's choice gets its chance first.

Everything is recorded on forming ticks; decisions are taken once a second of them, after
a tick's setpoints are on the wire, and each is a line for the run's log.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from gcs_bearing.control.tuning import LoopTuning
from gcs_bearing.fleet.chatter import ChatterGuard
from gcs_bearing.fleet.response import ResponseFit
from gcs_bearing.mission import Mission

__all__ = ["LoopAdaptation"]


class LoopAdaptation:
    """Identification, tuning and chatter guard of one fleet's followers ``(N_f,)``."""

    def __init__(self, mission: Mission, ids: Sequence[int], n_leaders: int, d: int) -> None:
        ctl = mission.control
        rate = float(ctl.rate_hz)
        followers = [int(a) for a in ids[n_leaders:]]
        self.tuning = LoopTuning(mission, ids, n_leaders)
        self.response = (
            ResponseFit(len(followers), d, 1.0 / rate) if self.tuning.identifies else None
        )
        self.chatter = ChatterGuard(followers, d, rate, ctl.max_speed)
        self._every = max(1, round(rate))  # ticks: decisions once a second
        self._ticks = 0
        self._decided = 0  # self._ticks at the last decision
        #: The forming tick at which each follower's response was first identified (inf: not).
        self._identified_at = np.full(len(followers), np.inf)

    @property
    def lead(self) -> NDArray[np.float64]:
        """``(N,)`` s: each agent's lead (kept current; share it, do not copy it)."""
        return self.tuning.lead

    def integral_gains(self) -> NDArray[np.float64]:
        """``(N_f,)`` 1/s: each follower's integral gain, its chatter cut applied."""
        return self.tuning.k_i * self.chatter.gain

    def scale(self, commands: NDArray[np.float64]) -> NDArray[np.float64]:
        """The controllers' commands ``(N_f, d)`` at each follower's loop gain."""
        return self.chatter.apply(commands)

    def record(
        self, flown: NDArray[np.float64], velocity: NDArray[np.float64], xi_norm: float
    ) -> None:
        """One forming tick: the commands ``(N_f, d)`` flown, the velocities ``(N_f, d)``
        measured and the ‖ξ‖ they came from."""
        self.chatter.record(flown, xi_norm)
        if self.response is not None:
            self.response.record(flown, velocity)
        self._ticks += 1

    def decide(self) -> list[str]:
        """Once a second of forming ticks (else nothing): fit, choose, judge; what was
        decided, as log lines. Cheap to call often: the shell calls it once a tick's
        setpoints are on the wire, so its cost is not in the tick."""
        if self._ticks - self._decided < self._every:
            return []
        self._decided = self._ticks
        eligible = None
        if self.response is not None:
            eligible = self._ticks - self._identified_at >= self.chatter.size
        notes = self.chatter.judge(eligible)
        if self.response is not None:
            fitted = self.response.fit()
            first = fitted[np.isinf(self._identified_at[fitted])]
            self._identified_at[first] = self._ticks
            notes += self.tuning.choose(self.response.tau, fitted)
        return notes

    def pause(self) -> None:
        """The fleet holds: the series are broken."""
        if self.response is not None:
            self.response.reset()
        self.chatter.reset()
