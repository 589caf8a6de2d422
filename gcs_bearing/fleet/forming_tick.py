"""The forming tick's second half: the followers' commands shaped, checked and flown.

:func:`forming_tick` is what :class:`~gcs_bearing.fleet.sequence.Coordinator` does each
tick while the formation flies (phases FORMING and PAUSED): it takes the followers'
commands from the controllers' bus, pauses the fleet on a problem (a stale or lost link,
a vehicle out of OFFBOARD, a pair too close, a poor link) and resumes it, shapes the
commands (:mod:`gcs_bearing.fleet.shaping`), keeps them inside the geofence, records the
tick and ends the run at ``--until`` or once the formation has settled. Each function takes
the coordinator (``c``) whose state it reads and moves on; the phases and the other ticks
stay in :mod:`gcs_bearing.fleet.sequence`.

Arrays: ``u`` and ``sent`` ``(N_f, d)`` m/s in the mission frame, stamps ``(N_f,)`` s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from gcs_bearing.control import formation
from gcs_bearing.exit_codes import EXIT_DONE, EXIT_LOST
from gcs_bearing.fleet.actions import Action, RequestOffboard, SendPosition, SendVelocities
from gcs_bearing.fleet.fitness import unfit
from gcs_bearing.fleet.forming import Positions
from gcs_bearing.fleet.report import TickReport
from gcs_bearing.fleet.states import Phase, Trigger
from gcs_bearing.fleet.views import FleetViews

if TYPE_CHECKING:
    from gcs_bearing.fleet.sequence import Coordinator

__all__ = ["Measured", "forming_tick"]


@dataclass(frozen=True, slots=True)
class Measured:
    """What :meth:`Coordinator.begin_tick` measured and published, for
    :meth:`Coordinator.end_tick`."""

    now: float
    views: FleetViews
    positions: Positions
    beta: np.ndarray  # (E, d), NaN where undefined


def _commands(c: Coordinator) -> tuple[np.ndarray, np.ndarray]:
    """Every follower's latest command ``(N_f, d)`` and its stamp ``(N_f,)`` (NaN: not ours)."""
    geo = c.geometry
    answer = c.bus.commands()
    if len(c._own_followers) == geo.n_followers:
        return answer.u, answer.stamp
    u = np.zeros((geo.n_followers, geo.d))
    stamp = np.full(geo.n_followers, np.nan)
    if len(c._own_followers):
        u[c._own_followers], stamp[c._own_followers] = answer.u, answer.stamp
    return u, stamp


def forming_tick(c: Coordinator, now: float) -> list[Action]:
    measured = c._measured
    assert measured is not None and measured.now == now, "end_tick without its begin_tick"
    c._measured = None
    ctl = c.mission.control
    geo = c.geometry
    t = c.mission_time(now)
    fleet, p = measured.views, measured.positions.p
    u, command_stamp = _commands(c)
    problems = unfit(
        now, fleet, command_stamp, timeout=ctl.link_timeout, followers=c._follower_agents
    ) + c.safety.problems(p, fleet.link_quality)
    actions: list[Action] = []
    if problems:
        c.pause_reason = "; ".join(f"agent {a}: {why}" for a, why in problems)
        if c.phase is Phase.FORMING:
            c.paused_since = now
            c.pause_culprits = tuple(a for a, _ in problems)
            c.note(f"fleet holds: {c.pause_reason}")
            c._go(Trigger.PROBLEM, now)
            for v in c.vehicles[geo.n_leaders :]:
                v.hold_point = c._last_or_start(v)
            _fence_hold_points(c)
        assert c.paused_since is not None
        if now - c.paused_since > ctl.grace:
            return c._end(
                now,
                Trigger.FAILED,
                EXIT_LOST,
                f"{c.pause_reason} (not back within the {ctl.grace:g} s grace period)",
            )
        # A vehicle back from a lost link may have failed over to Hold: re-enter OFFBOARD.
        for a, why in problems:
            if (
                why.startswith("left OFFBOARD")
                and a in c.pause_culprits
                and c._fresh(fleet[a], now)
            ):
                v = c.by_id[a]
                if (
                    v.offboard_sent_at is None
                    or now - v.offboard_sent_at >= c.config.offboard_retry
                ):
                    v.offboard_sent_at = now
                    actions.append(RequestOffboard(a))
    elif c.phase is Phase.PAUSED:
        c.note(f"resumed after {now - (c.paused_since or now):.2f} s ({c.pause_reason})")
        c._go(Trigger.CLEARED, now)
        c.paused_since, c.pause_culprits = None, ()
        for v in c.vehicles:
            v.hold_point = None
    sent = np.zeros((geo.n_followers, geo.d))
    if c.phase is Phase.FORMING:
        c._decide()  # if the shell did not, after the last tick's wire
        sent = c.shaping.fly(u, command_stamp, now)
        if c.safety.fence.active:
            sent = _fence_velocities(c, sent)
        last = c.last_report
        velocity = fleet.velocity[geo.n_leaders :, : geo.d]
        xi_norm = last.xi_norm if last is not None else math.nan
        c.shaping.record(sent, velocity, xi_norm)
    else:
        c.shaping.pause()  # holding: nothing accumulates across a pause
    # A 2-D formation flies level: vz = 0 (the position loop keeps the altitude).
    flown = np.zeros((geo.n_followers, 3))
    flown[:, : geo.d] = sent
    paused = c.phase is Phase.PAUSED
    for v in c.vehicles[: geo.n_leaders]:
        actions.append(SendPosition(v.agent, v.target))
    if paused:
        for v in c.vehicles[geo.n_leaders :]:
            actions.append(
                SendPosition(v.agent, v.hold_point if v.hold_point is not None else v.start)
            )
    elif c._own_follower_agents:
        actions.append(SendVelocities(c._own_follower_agents, flown[c._own_followers]))
    c.points.record(now, None if paused else flown)
    _record(c, now, t, measured, sent, now - command_stamp)
    return actions + _check_end(c, now, t)


def _fence_velocities(c: Coordinator, sent: np.ndarray) -> np.ndarray:
    """Followers' velocities ``(N_f, d)`` clipped so that each stays inside the geofence."""
    geo = c.geometry
    followers = c.vehicles[geo.n_leaders :]
    u = np.zeros((len(followers), 3))
    u[:, : geo.d] = sent
    u, notes = c.safety.fence_velocities(
        [v.agent for v in followers], c._last_position[geo.n_leaders :].copy(), u
    )
    for text in notes:
        c.note(text)
    return u[:, : geo.d]


def _fence_hold_points(c: Coordinator) -> None:
    """Hold points (where a paused follower stops) moved inside the geofence."""
    followers = [v for v in c.vehicles[c.geometry.n_leaders :] if v.hold_point is not None]
    if not followers or not c.safety.fence.active:
        return
    q, notes = c.safety.fence_points(
        [v.agent for v in followers], np.array([v.hold_point for v in followers])
    )
    for v, row in zip(followers, q, strict=True):
        v.hold_point = row
    for text in notes:
        c.note(text)


def _record(
    c: Coordinator,
    now: float,
    t: float,
    measured: Measured,
    sent: np.ndarray,
    command_age: np.ndarray,
) -> None:
    c.stats.settle()
    geo = c.geometry
    p = measured.positions.p
    xi_norm, xi = formation.formation_error(p, geo.p_star, geo.n_leaders)
    xi_norm_f = float(xi_norm)
    c.stats.add(t, xi_norm_f, xi, p, sent)
    c.last_report = TickReport(
        now,
        t,
        c.phase,
        p,
        measured.positions.age,
        measured.beta,
        sent,
        xi,
        xi_norm_f,
        command_age,
    )
    if math.isfinite(xi_norm_f) and xi_norm_f < c.mission.control.tolerance:
        if c.below_since is None:
            c.below_since = t
    else:
        c.below_since = None


def _check_end(c: Coordinator, now: float, t: float) -> list[Action]:
    ctl = c.mission.control
    if c.until is not None and t >= c.until - 1e-9:
        return c._end(now, Trigger.COMPLETED, EXIT_DONE, f"--until {c.until:g} s reached")
    if (
        ctl.settle_time is not None
        and c.below_since is not None
        and t - c.below_since >= ctl.settle_time
    ):
        return c._end(
            now,
            Trigger.COMPLETED,
            EXIT_DONE,
            f"formation held below {ctl.tolerance:g} m for {ctl.settle_time:g} s",
        )
    return []
