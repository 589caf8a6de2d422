"""Where a forming tick measures the bearings: every agent at one instant, ahead by the loop's lead.

Telemetry arrives at different moments, each sample a little old by the tick. The
coordinator advances each agent's position by its telemetry velocity over the
sample's age (at most two periods: an old sample is not extrapolated far) plus
``control.lead`` (phase lead for the sampled loop: the vehicle's velocity follows a
command after a lag). With ``control.latency`` the followers are instead predicted
across the link's latency by replaying the commands sent
(:mod:`gcs_bearing.control.predict`), then led by ``control.lead``. The controllers
still see bearings only: this decides where the bearing sensor looks.

The period that bounds the extrapolation is each vehicle's own: the control period, or
the vehicle's measured delivery period when its positions arrive less often than the loop
ticks (:meth:`MeasurePoints.plan_delivery`; a tick then reuses a sample up to one delivery
period old, and that age is compensated, not left as a delay in the loop).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gcs_bearing.control.predict import CommandHistory, horizon_steps, predict
from gcs_bearing.fleet.views import FleetViews
from gcs_bearing.mission import Mission

__all__ = ["MeasurePoints", "Positions"]


@dataclass(frozen=True, slots=True)
class Positions:
    """One tick's positions: ``p`` ``(N, d)`` as telemetry says (mission frame, NaN: unknown),
    ``age`` ``(N,)`` s since each arrived (inf: never), ``ahead`` ``(N, d)`` where the bearings
    are measured, ``stamp`` ``(N,)`` the coordinator-clock time ``ahead`` stands for minus the
    age left uncompensated (a stalled stream)."""

    p: np.ndarray
    age: np.ndarray
    ahead: np.ndarray
    stamp: np.ndarray


class MeasurePoints:
    """The positions each forming tick measures its bearings at (see the module's docstring)."""

    def __init__(self, mission: Mission, ids: Sequence[int], n_leaders: int) -> None:
        ctl = mission.control
        self.mission = mission
        self.n_leaders = n_leaders
        self.period = 1.0 / float(ctl.rate_hz)
        self._index = {int(a): k for k, a in enumerate(ids)}
        #: ``(N,)`` s: how old a sample may be and still be extrapolated to the tick, two of
        #: each vehicle's periods (control, or delivery when slower).
        self.max_age: NDArray[np.float64] = np.full(len(self._index), 2.0 * self.period)
        #: ``(N,)`` s: each agent's lead (``control.lead``, or chosen by
        #: :class:`gcs_bearing.control.tuning.LoopTuning`, which keeps this array current).
        self.lead: NDArray[np.float64] = np.full(len(self._index), float(ctl.lead or 0.0))
        n_followers = len(mission.agents) - n_leaders
        # control.latency: the commands sent, replayed by the predictor; 'auto' keeps a second
        # of them (the round trip is measured, not known in advance).
        horizon = 1.0 if ctl.latency == "auto" else 2.0 * float(ctl.latency) + 2.0 * self.period
        self.history = (
            CommandHistory(n_followers, horizon_steps(horizon, self.period))
            if ctl.latency != 0
            else None
        )

    def plan_delivery(self, hz: Mapping[int, float]) -> None:
        """Each vehicle's measured position delivery rate (Hz; NaN or 0: not known, kept as
        the control rate): a vehicle delivering slower than the loop has its samples
        extrapolated over up to two of its own delivery periods."""
        for agent, rate in hz.items():
            k = self._index.get(int(agent))
            if k is not None:
                period = 1.0 / rate if rate > 0.0 and np.isfinite(rate) else 0.0
                self.max_age[k] = 2.0 * max(self.period, period)

    def record(self, now: float, flown: np.ndarray | None) -> None:
        """The followers' velocity commands ``(N_f, 3)`` ENU sent at ``now`` (None: holding)."""
        if self.history is not None:
            self.history.record(now, flown)

    def __call__(self, fleet: FleetViews, now: float) -> Positions:
        ctl = self.mission.control
        max_age = self.max_age
        received = fleet.received_at
        known = np.isfinite(received) & np.isfinite(fleet.position).all(axis=1)
        has_v = known & np.isfinite(fleet.velocity).all(axis=1)
        enu_p = np.where(known[:, None], fleet.position, np.nan)
        enu_v = np.where(has_v[:, None], fleet.velocity, 0.0)
        received = np.where(known, received, now)
        age = np.where(known, now - received, np.inf)
        lead = self.lead
        ahead_enu = enu_p
        if (lead > 0).any():
            ahead_enu = enu_p + enu_v * (np.minimum(age, max_age) + lead)[:, None] * has_v[:, None]
        ahead = self.mission.from_enu(ahead_enu).copy()
        if self.history is not None:
            latency = self._latencies(fleet)
            f = slice(self.n_leaders, len(fleet))
            # The sample describes the vehicle one latency before it arrived; a stalled stream
            # is extrapolated over at most two periods beyond that, as above.
            t_sample = np.maximum(received[f] - latency[f], now - 2.0 * latency[f] - max_age[f])
            times, commands = self.history.ordered()
            pf, vf = predict(
                enu_p[f],
                enu_v[f],
                t_sample,
                now + latency[f],
                latency[f],
                times,
                commands,
                velocity_lag=ctl.velocity_lag,
                step=self.period,
            )
            ok: NDArray[np.bool_] = np.all(np.isfinite(pf), axis=1)
            led = pf + vf * lead[f, None]
            ahead[f] = np.where(ok[:, None], self.mission.from_enu(led), ahead[f])
        # Extrapolated to `now` over up to two of its periods of age: a bearing is stamped
        # `now` minus only the age left uncompensated.
        stamp = now - np.maximum(age - max_age, 0.0)
        return Positions(self.mission.from_enu(enu_p), age, ahead, stamp)

    def _latencies(self, fleet: FleetViews) -> np.ndarray:
        """One-way latency (s) assumed for each vehicle's link ``(N,)``: the mission's, or half
        its round trip."""
        lat = self.mission.control.latency
        if lat == "auto":
            rt = fleet.round_trip
            return np.where(np.isfinite(rt), 0.5 * rt, 0.0)
        return np.full(len(fleet), float(lat))
