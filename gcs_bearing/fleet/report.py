"""What a run reports: one :class:`TickReport` per forming tick and the final :class:`Summary`.

:class:`RunStats` keeps what the summary needs (the formation error over time, the
closest pair, the largest command sent) as the ticks go.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from gcs_bearing.control import formation
from gcs_bearing.fleet.states import Phase

__all__ = ["RunStats", "Summary", "TickReport"]


@dataclass(frozen=True, slots=True)
class TickReport:
    """One sample of the run record (forming and paused ticks)."""

    now: float
    t: float
    phase: Phase
    positions: np.ndarray  # (N, d) mission coordinates, NaN where unknown
    link_age: np.ndarray  # (N,) s since each position arrived (inf if never)
    beta: np.ndarray  # (E, d) measured bearings (follower_edges order), NaN if not measured
    commands: np.ndarray  # (N_f, d) velocity sent, m/s (0 while holding)
    xi: np.ndarray  # (N_f,) ‖ξ_i‖ = ‖p_i − p*_i‖
    xi_norm: float  # ‖ξ‖ over the followers
    # (N_f,) s from the bearings a follower's command was computed from to this tick
    # (inf: no command yet; NaN: another coordinator's follower)
    command_age: np.ndarray


@dataclass(frozen=True, slots=True)
class Summary:
    """The ``--json`` summary of a run, computed from telemetry."""

    mission: str
    law: str
    t_end: float
    formation_error: float | None  # final ‖ξ‖, m
    max_follower_error: float | None  # final largest ‖ξ_i‖, m
    converged_at: float | None  # first t after which ‖ξ‖ stayed below the tolerance
    min_distance: float | None  # closest pair of agents over the run, m
    max_command: float  # largest ‖u_i‖ sent, m/s
    exit_code: int
    reason: str
    #: Each vehicle's delivered LOCAL_POSITION_NED rate at the end, Hz (over MAVLink only).
    position_rate_hz: dict[int, float | None] | None = None

    def as_dict(self) -> dict[str, object]:
        return {k: getattr(self, k) for k in self.__slots__}  # type: ignore[attr-defined]


@dataclass(slots=True)
class RunStats:
    """The run's statistics, tick by tick."""

    t: list[float] = field(default_factory=list)
    xi_norm: list[float] = field(default_factory=list)
    xi: list[np.ndarray] = field(default_factory=list)
    min_distance: float = math.inf
    max_command: float = 0.0
    _positions: np.ndarray | None = None  # the last tick's, until settle() takes its closest pair
    _sent: np.ndarray | None = None  # the last tick's commands, until settle() takes the largest

    def add(
        self, t: float, xi_norm: float, xi: np.ndarray, positions: np.ndarray, sent: np.ndarray
    ) -> None:
        """A forming or paused tick: ‖ξ‖ now; the pair distance and command norm at
        :meth:`settle`."""
        self.t.append(t)
        self.xi_norm.append(xi_norm)
        self.xi.append(xi)
        if np.isfinite(positions).all():
            self._positions = positions
        if sent.size:
            self._sent = sent

    def settle(self) -> None:
        """Take the last tick's closest pair and largest command (the daemon calls this once the
        tick's setpoints are on the wire: nothing sent depends on them)."""
        if self._positions is not None:
            self.min_distance = min(
                self.min_distance, float(formation.min_distance(self._positions))
            )
            self._positions = None
        if self._sent is not None:
            self.max_command = max(
                self.max_command, float(np.linalg.norm(self._sent, axis=1).max())
            )
            self._sent = None

    def converged_at(self, tolerance: float) -> float | None:
        """The first t after which ‖ξ‖ stayed below ``tolerance`` to the end, or None."""
        if not self.xi_norm:
            return None
        above = np.flatnonzero(~(np.asarray(self.xi_norm) < tolerance))
        if above.size == 0:
            return self.t[0]
        if above[-1] + 1 < len(self.xi_norm):
            return self.t[above[-1] + 1]
        return None

    def summary(
        self, mission: str, law: str, tolerance: float, exit_code: int, reason: str
    ) -> Summary:
        self.settle()
        final = self.xi_norm[-1] if self.xi_norm else None
        return Summary(
            mission=mission,
            law=law,
            t_end=self.t[-1] if self.t else 0.0,
            formation_error=None if final is None or not math.isfinite(final) else final,
            max_follower_error=(
                float(np.max(self.xi[-1])) if self.xi and np.isfinite(self.xi[-1]).all() else None
            ),
            converged_at=self.converged_at(tolerance),
            min_distance=None if not math.isfinite(self.min_distance) else self.min_distance,
            max_command=self.max_command,
            exit_code=exit_code,
            reason=reason,
        )
