"""How often each vehicle's position really arrives, against what the loop needs.

A link asks its vehicle for LOCAL_POSITION_NED at a rate (``telemetry_rate``), but what is
delivered can be less: PX4 publishes its estimate at about 100 Hz and streams no faster, a
radio link drops or throttles, a busy companion computer falls behind. A tick that finds no
new position uses the last one, older by up to one delivery period; below the control rate
that age is a delay inside the loop the sampled-loop check did not plan for. The daemon
measures each vehicle's delivered rate once a second from its link's position counter,
reports it in the run summary, names a vehicle the first time it falls below the
control rate, and hands the rates to the forming tick, which extrapolates a slow vehicle's
samples over its own delivery period (`MeasurePoints.plan_delivery` in `fleet/forming.py`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

__all__ = ["DeliveredRates"]

#: A vehicle delivering less than this share of the control rate is named.
SHORTFALL = 0.8


class DeliveredRates:
    """Each vehicle's delivered position rate, Hz (NaN until measured), from counts of the
    positions its link took, sampled on the daemon's clock."""

    def __init__(self, agents: Sequence[int], control_rate_hz: float) -> None:
        self.agents = tuple(agents)
        self.control_rate_hz = control_rate_hz
        self.hz: NDArray[np.float64] = np.full(len(self.agents), np.nan)
        self._count: NDArray[np.float64] | None = None
        self._at = math.nan
        self._named: set[int] = set()

    def sample(self, counts: Sequence[int], now: float, *, judge: bool = True) -> list[str]:
        """The links' position counts at ``now`` (s): the rates since the last sample, and,
        when ``judge`` (the formation is flying), a note for each vehicle newly below
        :data:`SHORTFALL` of the control rate."""
        count = np.asarray(counts, dtype=float)
        notes: list[str] = []
        if self._count is not None and now > self._at:
            self.hz = (count - self._count) / (now - self._at)
        if judge and self._count is not None:
            floor = SHORTFALL * self.control_rate_hz
            for k in np.flatnonzero(self.hz < floor).tolist():
                agent = self.agents[k]
                if self.hz[k] > 0 and agent not in self._named:  # 0: silent, reported as lost
                    self._named.add(agent)
                    notes.append(
                        f"warning: agent {agent}: LOCAL_POSITION_NED arrives at "
                        f"{self.hz[k]:.1f} Hz, below the control rate "
                        f"({self.control_rate_hz:g} Hz): ticks reuse its position, up to "
                        f"{1e3 / self.hz[k]:.0f} ms old, advanced by its velocity over that age"
                    )
        self._count, self._at = count, now
        return notes

    def measured(self) -> dict[int, float]:
        """``{agent: Hz}`` of the vehicles measured so far."""
        return {a: float(v) for a, v in zip(self.agents, self.hz.tolist(), strict=True) if v == v}

    def as_dict(self) -> dict[int, float | None]:
        """``{agent: Hz}`` (None: not measured yet)."""
        return {
            a: (None if not math.isfinite(v) else round(float(v), 2))
            for a, v in zip(self.agents, self.hz.tolist(), strict=True)
        }
