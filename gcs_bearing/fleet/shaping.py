"""What each follower flies on a forming tick, from what its controller computed.

In order: a command computed from bearings more than a few periods old is not flown (it
would steer from where the fleet was; that follower gets zero velocity this tick, and
only staleness beyond ``control.link_timeout`` holds the fleet, see
:mod:`gcs_bearing.fleet.fitness`); the command is scaled by the follower's loop gain (cut
if it chattered, :mod:`gcs_bearing.fleet.adapt`); it is saturated to ``control.max_speed``;
the integral term (``control.integral`` or the automatic one) is added to the owned
followers'. The geofence clip comes after, in the flight sequence; what was flown then
goes back to :meth:`CommandShaping.record`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from gcs_bearing.control.integral import IntegralTerm
from gcs_bearing.control.laws import saturate
from gcs_bearing.fleet.adapt import LoopAdaptation
from gcs_bearing.mission import Mission

__all__ = ["CommandShaping"]


class CommandShaping:
    """The followers' ``(N_f, d)`` commands turned into what is flown; ``own`` ``(n,)``
    indexes the followers this coordinator flies."""

    def __init__(
        self,
        mission: Mission,
        ids: Sequence[int],
        n_leaders: int,
        d: int,
        own: NDArray[np.intp],
    ) -> None:
        ctl = mission.control
        self.max_speed = float(ctl.max_speed)
        self.own = own
        #: A follower's command older than this (s) is replaced by zero velocity for that tick.
        self.command_max_age = min(ctl.link_timeout, 5.0 / float(ctl.rate_hz))
        self.stale_commands = 0
        self.adapt = LoopAdaptation(mission, ids, n_leaders, d)
        self.integral = (
            IntegralTerm(
                own.size, d, self.adapt.integral_gains()[own], 1.0 / ctl.rate_hz, self.max_speed
            )
            if self.adapt.tuning.has_integral
            else None
        )

    def fly(
        self, u: NDArray[np.float64], command_stamp: NDArray[np.float64], now: float
    ) -> NDArray[np.float64]:
        """The controllers' commands ``(N_f, d)`` and when each was computed ``(N_f,)``:
        what each follower flies this tick (before the geofence)."""
        fresh = now - command_stamp <= self.command_max_age
        sent = u if fresh.all() else np.where(fresh[:, None], u, 0.0)
        self.stale_commands += int((np.isfinite(command_stamp) & ~fresh).sum())
        sent = self.adapt.scale(sent)  # a follower that chattered flies a lower gain
        sent = saturate(sent, self.max_speed)  # ‖u_i‖ ≤ max_speed; non-finite rows become 0
        if self.integral is not None:
            own = self.own
            # A stale follower flies nothing, its integral term included (which it keeps).
            sent[own] = np.where(fresh[own, None], self.integral.apply(sent[own]), 0.0)
        return sent

    def record(
        self, flown: NDArray[np.float64], velocity: NDArray[np.float64], xi_norm: float
    ) -> None:
        """What was flown ``(N_f, d)``, the velocities measured ``(N_f, d)`` and ‖ξ‖, for
        the adaptation."""
        self.adapt.record(flown, velocity, xi_norm)

    def decide(self) -> list[str]:
        """The adaptation's decisions, when due, as log lines; its gains go to the integral."""
        notes = self.adapt.decide()
        if self.integral is not None:
            self.integral.k_i[:] = self.adapt.integral_gains()[self.own]
        return notes

    def pause(self) -> None:
        """The fleet holds: nothing accumulates across a pause."""
        if self.integral is not None:
            self.integral.reset()
        self.adapt.pause()
