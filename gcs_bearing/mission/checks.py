"""The mission's safety limits checked against its own formation, when it is loaded.

The ``safety`` section sets the limits the coordinator enforces in flight: the geofence
(``floor`` and ``ceiling``, m up, and ``max_distance``, horizontal metres from the mission
origin) and the separation every pair of agents keeps (``min_separation``, m). A mission
whose own formation breaks them could never be flown, so it is refused at load:

- a ceiling that is not above the floor;
- a 2D mission whose ``altitude`` is outside [floor, ceiling];
- a target, or a follower's initial position, outside the geofence;
- two targets closer than ``min_separation`` (the formation itself would breach it).

:func:`fence_text` words the geofence for these refusals and for the coordinator's
reports of setpoints clipped at the fence, so that both say the same.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np
from scipy.spatial.distance import pdist  # type: ignore[import-untyped]

__all__ = ["FenceLimits", "SafetyLimits", "fence_text", "safety_problem"]

#: Points this close outside the fence (m) count as inside, as in flight.
_SLACK = 1e-9


class FenceLimits(Protocol):
    """The geofence: ``floor``, ``ceiling`` (m up) and ``max_distance`` (m); None: no limit."""

    @property
    def floor(self) -> float | None: ...

    @property
    def ceiling(self) -> float | None: ...

    @property
    def max_distance(self) -> float | None: ...


class SafetyLimits(FenceLimits, Protocol):
    """The geofence and ``min_separation`` (m; None: none), as the ``safety`` section has them."""

    @property
    def min_separation(self) -> float | None: ...


def fence_text(fence: FenceLimits) -> str:
    """The geofence in words, e.g. ``"floor 2 m, max_distance 10 m from the origin"``."""
    parts = []
    if fence.floor is not None:
        parts.append(f"floor {fence.floor:g} m")
    if fence.ceiling is not None:
        parts.append(f"ceiling {fence.ceiling:g} m")
    if fence.max_distance is not None:
        parts.append(f"max_distance {fence.max_distance:g} m from the origin")
    return ", ".join(parts)


def _inside(fence: FenceLimits, q: np.ndarray) -> np.ndarray:
    """``(N,)`` True where the points ``q`` ``(N, 3)`` (m, z up) are inside the fence."""
    ok: np.ndarray = np.isfinite(q).all(axis=1)
    if fence.floor is not None:
        ok &= q[:, 2] >= fence.floor - _SLACK
    if fence.ceiling is not None:
        ok &= q[:, 2] <= fence.ceiling + _SLACK
    if fence.max_distance is not None:
        ok &= np.hypot(q[:, 0], q[:, 1]) <= fence.max_distance + _SLACK
    return ok


def safety_problem(limits: SafetyLimits, *, dimension: int, altitude: float | None,
                   ids: Sequence[int], targets: np.ndarray, initials: np.ndarray,
                   initial_rows: Sequence[int]) -> tuple[str, str] | None:
    """``(field path, reason)`` if the mission cannot be flown within ``limits``, else None.

    ``limits`` is the mission's ``safety`` section. ``targets`` ``(N, d)`` and ``initials`` ``(N, d)`` (leaders at their targets) are in
    mission coordinates (m, z up; a 2D mission flies at ``altitude``); ``ids`` ``(N,)`` are
    the agent ids of their rows, ``initial_rows`` the rows that list an ``initial`` in the
    file (followers). The first problem found is reported, in the order of the module's list.
    """
    floor, ceiling, max_distance = limits.floor, limits.ceiling, limits.max_distance
    min_separation = limits.min_separation
    if floor is not None and ceiling is not None and not floor < ceiling:
        return "safety.ceiling", f"ceiling {ceiling} must be above floor {floor}"
    if dimension == 2 and altitude is not None:
        if floor is not None and altitude < floor:
            return "altitude", f"altitude {altitude} m is below safety.floor {floor} m"
        if ceiling is not None and altitude > ceiling:
            return "altitude", f"altitude {altitude} m is above safety.ceiling {ceiling} m"
    if floor is not None or ceiling is not None or max_distance is not None:
        def enu(q: np.ndarray) -> np.ndarray:
            if dimension == 3:
                return q
            return np.column_stack([q, np.full(q.shape[0], float(altitude or 0.0))])

        for what, pts, rows in (("target", targets, range(len(ids))),
                                ("initial", initials, initial_rows)):
            inside = _inside(limits, enu(np.atleast_2d(np.asarray(pts, dtype=float))))
            for k in rows:
                if not inside[k]:
                    return (f"agents.{k}.{what}",
                            f"agent {ids[k]}: {what} {np.asarray(pts[k]).tolist()} is outside "
                            f"the geofence ({fence_text(limits)})")
    if min_separation is not None and min_separation > 0 and len(ids) >= 2:
        distances = pdist(np.asarray(targets, dtype=float))  # pairs (i < j) in row order
        closest = int(np.argmin(distances))  # the first of the closest pairs
        if distances[closest] < min_separation:
            rows_i, rows_j = np.triu_indices(len(ids), k=1)
            i, j = int(rows_i[closest]), int(rows_j[closest])
            return ("safety.min_separation",
                    f"min_separation {min_separation:g} m can never hold: the target formation "
                    f"puts agents {ids[i]} and {ids[j]} {distances[closest]:.3g} m apart")
    return None
