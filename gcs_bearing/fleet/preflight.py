"""Before the formation flies: discovery (is every vehicle there?) and prepare (each one in
OFFBOARD, armed and at its start point).

Procedures of :class:`~gcs_bearing.fleet.sequence.Coordinator`, without I/O: they read the
vehicles' views and update their :class:`~gcs_bearing.fleet.progress.VehicleProgress`; the
coordinator owns the phase changes.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping, Sequence

import numpy as np

from gcs_bearing.fleet.actions import Action, Arm, RequestOffboard, SendPosition
from gcs_bearing.fleet.progress import SequenceConfig, VehicleProgress
from gcs_bearing.fleet.views import VehicleView
from gcs_bearing.mission import Mission

__all__ = ["answers", "discovery_failure", "discovery_limit", "prepare_vehicle", "unanswered"]


def answers(views: Mapping[int, VehicleView], agent: int) -> bool:
    """Connected and reporting its status (its position may still be unknown)."""
    w = views.get(agent)
    return w is not None and w.connected and w.mode is not None


def unanswered(
    vehicles: Sequence[VehicleProgress],
    views: Mapping[int, VehicleView],
    params_unset: Collection[int],
) -> list[int]:
    """The agents not yet heard in full: a position, a status and confirmed parameters."""
    return [
        v.agent
        for v in vehicles
        if not (
            (w := views.get(v.agent))
            and w.connected
            and w.position is not None
            and w.mode is not None
        )
        or v.agent in params_unset
    ]


def discovery_limit(
    missing: Sequence[int],
    views: Mapping[int, VehicleView],
    waiting_for: Collection[int],
    config: SequenceConfig,
    health_timeout: float,
) -> float:
    """How long discovery may wait (s). A vehicle that answers but has no origin or no
    confirmed parameter yet is still getting its estimator ready or being set up: when
    every missing one is such, the wait is ``health_timeout``, not the discovery timeout."""
    warming = [a for a in missing if a in waiting_for and answers(views, a)]
    if warming and len(warming) == len(missing):
        return max(config.discovery_timeout, health_timeout)
    return config.discovery_timeout


def discovery_failure(
    mission: Mission,
    missing: Sequence[int],
    views: Mapping[int, VehicleView],
    *,
    owned: Collection[int],
    frames_unknown: Collection[int],
    params_unset: Collection[int],
    limit: float,
) -> str:
    """Why discovery failed, naming each missing vehicle, its endpoint and what was heard."""
    parts = []
    for agent in missing:
        if agent not in owned:
            parts.append(f"agent {agent} (another coordinator's): no state from it on the bus")
            continue
        scheme, host, port, _ = mission.endpoint(agent)
        w = views.get(agent)
        if w is None or not w.connected:
            heard = "nothing"
        elif agent in params_unset and answers(views, agent):
            heard = "its offboard-loss parameter (COM_OBL_RC_ACT) not confirmed"
        elif agent in frames_unknown and answers(views, agent):
            heard = (
                "no GPS_GLOBAL_ORIGIN (its local frame is unknown: its estimator has no "
                "global position yet)"
            )
        else:
            heard = "no position/status"
        parts.append(
            f"agent {agent} (sysid {mission.sysid(agent)}) at {scheme}://{host}:{port}: {heard}"
        )
    return f"no answer within {limit:g} s from " + "; ".join(parts) + "; nothing was armed or moved"


def prepare_vehicle(
    v: VehicleProgress,
    view: VehicleView,
    now: float,
    config: SequenceConfig,
    *,
    may_arm: bool,
    may_climb: bool,
    owned: bool,
    note: Callable[[str], None],
) -> list[Action]:
    """One prepare tick of a vehicle whose telemetry is fresh: its actions, in order.

    Position setpoints every tick from the first on; OFFBOARD first (PX4 takes any mode
    while disarmed, and OFFBOARD once a setpoint is fresh), then arming: armed in OFFBOARD
    with a setpoint above it, it takes off. Nothing moves before every vehicle can: it is
    armed only once ``may_arm`` (every vehicle has been in OFFBOARD), and one on the ground
    gets its setpoint where it stands until ``may_climb`` (every vehicle is armed), then at
    its start point; so a vehicle that refuses either ends the run with the fleet still on
    the ground. ``owned``: this coordinator drives the vehicle (it says what it asks of it).
    """
    if not may_climb and v.ground_point is None and view.landed:
        v.ground_point = np.array(view.position, dtype=float)
    point = v.start if may_climb or v.ground_point is None else v.ground_point
    actions: list[Action] = [SendPosition(v.agent, point)]
    if v.stream_since is None:
        v.stream_since = now
    if view.mode == "OFFBOARD":
        if not v.offboard_seen:
            note(f"agent {v.agent}: OFFBOARD")
        v.offboard_seen = True
    else:
        if (
            now - v.stream_since >= config.stream_before_offboard - 1e-9
            and (v.offboard_sent_at is None or now - v.offboard_sent_at >= config.offboard_retry)
            and v.offboard_attempts < config.max_attempts
        ):
            v.offboard_sent_at = now
            v.offboard_attempts += 1
            if owned:
                note(
                    f"agent {v.agent}: requesting OFFBOARD after "
                    f"{now - v.stream_since:.2f} s of setpoints"
                )
            actions.append(RequestOffboard(v.agent))
        return actions
    if not view.armed:
        if not may_arm:
            return actions
        if v.arm_sent_at is None or now - v.arm_sent_at >= config.arm_retry:
            if v.arm_first_at is None:
                v.arm_first_at = now
            v.arm_sent_at = now
            v.arm_attempts += 1
            if owned:  # another coordinator arms its own (and says so)
                note(f"agent {v.agent}: arming (on the ground: {bool(view.landed)})")
            actions.append(Arm(v.agent))
        return actions
    arrived = float(np.linalg.norm(np.asarray(view.position) - v.start)) <= config.climb_tolerance
    if v.offboard_seen and view.mode == "OFFBOARD" and arrived and not v.ready:
        v.ready = True
        note(f"agent {v.agent}: at its start point")
    return actions
