"""Is every vehicle fit to keep forming? The link, telemetry, mode and controller checks of
a forming tick (the separation, geofence and link-quality ones are
:class:`~gcs_bearing.fleet.safety.SafetyMonitor`'s)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from gcs_bearing.fleet.views import FleetViews

__all__ = ["unfit"]


def unfit(
    now: float,
    fleet: FleetViews,
    command_stamp: np.ndarray,
    *,
    timeout: float,
    followers: Sequence[int],
) -> list[tuple[int, str]]:
    """``(agent, why)`` for each vehicle not fit to fly, its first reason, in agent order.

    ``command_stamp`` ``(N_f,)``: the stamp of each follower's latest command (-inf: none;
    NaN: another coordinator's follower, watched by that coordinator); ``followers`` the
    follower agent ids in that order; ``timeout`` (s) the age beyond which telemetry or a
    command is stale."""
    out: list[tuple[int, str]] = []
    age = now - fleet.received_at  # NaN: never received
    flagged = ~fleet.connected | ~(age <= timeout) | ~fleet.offboard | fleet.disarmed
    for k in np.flatnonzero(flagged).tolist():
        agent = fleet.agents[k]
        if not fleet.connected[k]:
            out.append((agent, "link lost"))
        elif not age[k] <= timeout:
            shown = math.inf if math.isnan(age[k]) else age[k]
            out.append((agent, f"telemetry stale ({shown:.2f} s old)"))
        elif not fleet.offboard[k]:
            out.append((agent, f"left OFFBOARD (mode {fleet.mode[k]})"))
        else:  # e.g. rebooted on the ground: never re-armed mid-mission
            out.append((agent, "disarmed"))
    if not out:
        # Checked while paused too: a silent controller must keep the fleet holding (and run
        # out the grace period), not flap between pause and resume.
        for k in np.flatnonzero(now - command_stamp > timeout).tolist():
            out.append((followers[k], "controller command stale"))
    return out
