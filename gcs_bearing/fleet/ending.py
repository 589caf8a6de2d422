"""The end of a run: every vehicle to Hold, and Land for any that does not get there.

Setpoints keep streaming at each vehicle's hold point the whole time, so none falls into
its offboard-loss failsafe (PX4's default there ends in Return). Hold is asked again once
a second of those not in it; past ``hold_timeout`` whoever is still not in Hold is asked
to land where it is, and past ``land_timeout`` more the run ends whatever they report.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from gcs_bearing.fleet.actions import Action, RequestHold, RequestLand, SendPosition
from gcs_bearing.fleet.progress import SequenceConfig, VehicleProgress, fresh
from gcs_bearing.fleet.views import VehicleView

__all__ = ["EndingTick", "ending_tick"]

#: Hold is asked again this often (s) of a vehicle not yet reporting it.
HOLD_RETRY = 1.0


@dataclass(frozen=True, slots=True)
class EndingTick:
    """One tick of the ending: its actions, and whether the run is over."""

    actions: list[Action]
    over: bool


def ending_tick(
    vehicles: Sequence[VehicleProgress],
    views: Mapping[int, VehicleView],
    now: float,
    since: float,
    config: SequenceConfig,
    *,
    link_timeout: float,
    note: Callable[[str], None],
) -> EndingTick:
    """The ending's tick at ``now``, ``since`` being when it began (s)."""
    actions: list[Action] = []
    waiting = []
    for v in vehicles:
        w = views.get(v.agent, VehicleView())
        actions.append(SendPosition(v.agent, v.hold_point if v.hold_point is not None else v.start))
        if fresh(w, now, link_timeout) and w.mode != "HOLD":
            waiting.append(v)
    elapsed = now - since
    if waiting and elapsed <= config.hold_timeout:
        for v in waiting:
            if v.hold_sent_at is None or now - v.hold_sent_at >= HOLD_RETRY:
                v.hold_sent_at = now
                actions.append(RequestHold(v.agent))
        return EndingTick(actions, over=False)
    landing = [
        v
        for v in waiting
        if (w := views.get(v.agent, VehicleView())).mode != "LAND" and not w.landed
    ]
    if landing and elapsed <= config.hold_timeout + config.land_timeout:
        for v in landing:
            if not v.land_sent:
                v.land_sent = True
                note(
                    f"agent {v.agent}: did not report Hold within {config.hold_timeout:g} s: "
                    "landing"
                )
                actions.append(RequestLand(v.agent))
        return EndingTick(actions, over=False)
    if landing:
        note(
            f"agent(s) {', '.join(str(v.agent) for v in landing)} reported neither Hold nor "
            f"Land within {config.hold_timeout + config.land_timeout:g} s"
        )
    return EndingTick(actions, over=True)
