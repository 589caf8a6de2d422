"""What the sampled loop chooses from each follower's identified velocity response.

With ``control.tuning: auto`` (the default) and ``control.lead``, ``control.integral``
unset, the coordinator chooses them per follower from the time constant τ its velocity
response was identified with (:mod:`gcs_bearing.fleet.response`):

- **lead = LEAD_SHARE τ, at most LEAD_MAX.** The bearings are measured where each follower
  will be a little ahead: a phase lead against the lag in the sampled loop. A lead of the
  whole τ over-predicts a vehicle whose velocity oscillates about its setpoint (PX4's
  velocity PID overshoots): case 3 on PX4's response saturated 45 % of its commands with a
  0.8 s lead and none with 0.4 s. Until a follower is identified its lead is
  :data:`PRIOR_LEAD`, a fast multicopter's.
- **k_I = INTEGRAL_TIMES_TAU2 / τ², at most INTEGRAL_MAX.** The integral term removes the
  steady error a wide boundary layer leaves, at a rate the vehicle can follow: on a 0.1 s
  response k_I 3 takes it out; on PX4's response (τ ≈ 0.8 s) k_I 0.375 already drove a
  fifth of the commands to the limit. Zero until identified.

An explicit ``lead`` or ``integral`` in the mission is flown as written; ``tuning: off``
with neither set flies the paper's law as printed (no lead, no integral).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from gcs_bearing.mission import Mission

__all__ = [
    "INTEGRAL_MAX",
    "INTEGRAL_TIMES_TAU2",
    "LEAD_MAX",
    "LEAD_SHARE",
    "PRIOR_LEAD",
    "LoopTuning",
]

#: Lead (s) of a follower not identified yet.
PRIOR_LEAD = 0.1
#: The automatic lead as a share of τ.
LEAD_SHARE = 0.5
#: The automatic lead's largest value, s.
LEAD_MAX = 0.5
#: k_I τ² of the automatic integral term, s.
INTEGRAL_TIMES_TAU2 = 0.03
#: The automatic integral term's largest k_I, 1/s.
INTEGRAL_MAX = 3.0
#: A new τ within this fraction of the one the choice was made from is not logged again.
_LOG_CHANGE = 0.25


class LoopTuning:
    """Each agent's lead ``(N,)`` s and each follower's k_I ``(N_f,)`` 1/s."""

    def __init__(self, mission: Mission, ids: Sequence[int], n_leaders: int) -> None:
        ctl = mission.control
        n = len(ids)
        self.ids = [int(a) for a in ids]
        self.n_leaders = n_leaders
        auto = ctl.tuning == "auto"
        self.auto_lead = auto and ctl.lead is None
        self.auto_integral = auto and ctl.integral is None
        lead = PRIOR_LEAD if self.auto_lead else float(ctl.lead or 0.0)
        self.lead: NDArray[np.float64] = np.full(n, lead)
        self.k_i: NDArray[np.float64] = np.full(
            n - n_leaders, 0.0 if self.auto_integral else float(ctl.integral or 0.0)
        )
        self._logged_tau = np.full(n - n_leaders, np.nan)

    @property
    def identifies(self) -> bool:
        """Whether anything is chosen from the identified response."""
        return self.auto_lead or self.auto_integral

    @property
    def has_integral(self) -> bool:
        """Whether any follower may fly an integral term."""
        return self.auto_integral or bool((self.k_i > 0).any())

    def choose(self, tau: NDArray[np.float64], followers: NDArray[np.intp]) -> list[str]:
        """New τ ``(N_f,)`` (s) for the follower indices ``followers``: their lead and k_I,
        and a note for each whose choice moved by more than a quarter."""
        notes = []
        for k in followers.tolist():
            t = float(tau[k])
            if not math.isfinite(t) or t <= 0:
                continue
            if self.auto_lead:
                self.lead[self.n_leaders + k] = min(LEAD_SHARE * t, LEAD_MAX)
            if self.auto_integral:
                self.k_i[k] = min(INTEGRAL_MAX, INTEGRAL_TIMES_TAU2 / t**2)
            before = self._logged_tau[k]
            if math.isfinite(before) and abs(t - before) <= _LOG_CHANGE * before:
                continue
            self._logged_tau[k] = t
            chose = []
            if self.auto_lead:
                chose.append(f"lead {self.lead[self.n_leaders + k]:.2f} s")
            if self.auto_integral:
                chose.append(f"integral {self.k_i[k]:.2f}/s")
            notes.append(
                f"agent {self.ids[self.n_leaders + k]}: velocity response identified as a "
                f"{t:.2f} s lag (its commands and telemetry over the last seconds): "
                + ", ".join(chose)
            )
        return notes
