"""Safety limits as pure functions: pair separation, the geofence, telemetry quality.

Everything here is sans-IO and vectorised over the fleet; the coordinator decides what
to do with the answers (docs/operations.md, "Failsafes"):

- :func:`separation_breaches` — every pair of agents closer than
  ``safety.min_separation``, from the telemetry positions ``(N, d)``;
- :class:`Fence` — ``safety.floor`` / ``ceiling`` (m up) and ``max_distance`` (horizontal,
  from the mission origin) as a convex cylinder; :meth:`Fence.clip_points` projects
  position setpoints into it and :meth:`Fence.clip_velocities` shortens velocity
  setpoints so that flying one for ``safety.fence_horizon`` seconds stays inside;
- :class:`EpisodeTracker` — report a condition once per agent per episode (when it
  starts), not every tick;
- :class:`TelemetryQuality` — the fraction of a vehicle's LOCAL_POSITION_NED stream that
  arrives, measured on the vehicle's own clock (``time_boot_ms``).

A mission's limits are checked against its own formation when it is loaded
(:mod:`gcs_bearing.mission.checks`).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from gcs_bearing.mission import fence_text

__all__ = [
    "Breach",
    "EpisodeTracker",
    "Fence",
    "SafetyMonitor",
    "TelemetryQuality",
    "separation_breaches",
]

#: Above this many agents the pairwise check uses a k-d tree instead of all N (N-1)/2 pairs.
_KDTREE_ABOVE = 128


@dataclass(frozen=True, slots=True)
class Breach:
    """Agents at rows ``i < j`` of the positions are ``distance`` m apart (below the minimum)."""

    i: int
    j: int
    distance: float


def separation_breaches(p: np.ndarray, min_separation: float) -> list[Breach]:
    """Every pair of rows of ``p`` ``(N, d)`` closer than ``min_separation`` (m), closest first.

    Rows with a non-finite coordinate (position unknown) are left out. Vectorised: all
    pairs at once with ``scipy.spatial.distance.pdist`` for small fleets, a k-d tree's
    ``query_pairs`` (O(N log N)) for large ones.
    """
    p = np.asarray(p, dtype=float)
    if p.ndim != 2:
        raise ValueError(f"positions must be (N, d), got shape {p.shape}")
    rows = np.flatnonzero(np.isfinite(p).all(axis=1))
    if rows.size < 2 or not min_separation > 0:
        return []
    q = p[rows]
    if rows.size > _KDTREE_ABOVE:
        from scipy.spatial import cKDTree  # type: ignore[import-untyped]

        pairs = cKDTree(q).query_pairs(min_separation, output_type="ndarray")
        if pairs.shape[0] == 0:
            return []
        a, b = pairs[:, 0], pairs[:, 1]
        dist = np.linalg.norm(q[a] - q[b], axis=1)
        keep = dist < min_separation
        a, b, dist = a[keep], b[keep], dist[keep]
    else:
        from scipy.spatial.distance import pdist  # type: ignore[import-untyped]

        dist_all = pdist(q)
        hit = np.flatnonzero(dist_all < min_separation)
        if hit.size == 0:
            return []
        a, b = np.triu_indices(rows.size, k=1)
        a, b, dist = a[hit], b[hit], dist_all[hit]
    order = np.argsort(dist, kind="stable")
    out = []
    for k in order:
        i, j = int(rows[a[k]]), int(rows[b[k]])
        out.append(Breach(min(i, j), max(i, j), float(dist[k])))
    return out


@dataclass(frozen=True, slots=True)
class Fence:
    """The geofence: ``floor <= z <= ceiling`` (m up, ENU) and ``hypot(x, y) <= max_distance``.

    Any limit may be None (unbounded). The set is a convex cylinder (a disc times a
    slab), so its Euclidean projection is the disc's radial projection times the
    clamp of z, and projecting is non-expansive.
    """

    floor: float | None = None
    ceiling: float | None = None
    max_distance: float | None = None
    horizon: float = 1.0  # s: a velocity setpoint flown this long must stay inside

    @property
    def active(self) -> bool:
        return self.floor is not None or self.ceiling is not None or self.max_distance is not None

    def contains(self, q: np.ndarray, slack: float = 1e-9) -> np.ndarray:
        """``(N,)`` True where the points ``q`` ``(N, 3)`` ENU are inside (within ``slack`` m)."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        ok: np.ndarray = np.isfinite(q).all(axis=1)
        if self.floor is not None:
            ok &= q[:, 2] >= self.floor - slack
        if self.ceiling is not None:
            ok &= q[:, 2] <= self.ceiling + slack
        if self.max_distance is not None:
            ok &= np.hypot(q[:, 0], q[:, 1]) <= self.max_distance + slack
        return ok

    def clip_points(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project points ``(N, 3)`` ENU into the fence: ``(clipped (N, 3), was_outside (N,))``.

        A non-finite row is returned as it is and never counts as clipped.
        """
        q = np.array(np.atleast_2d(q), dtype=float)
        out = q.copy()
        if self.floor is not None or self.ceiling is not None:
            lo = -np.inf if self.floor is None else self.floor
            hi = np.inf if self.ceiling is None else self.ceiling
            out[:, 2] = np.clip(out[:, 2], lo, hi)
        if self.max_distance is not None:
            r = np.hypot(out[:, 0], out[:, 1])
            far = r > self.max_distance
            if far.any():
                scale = self.max_distance / r[far]
                out[far, 0] *= scale
                out[far, 1] *= scale
        finite = np.isfinite(q).all(axis=1)
        out[~finite] = q[~finite]
        moved = finite & (np.abs(out - q) > 1e-9).any(axis=1)
        return out, moved

    def clip_velocities(self, p: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Velocity setpoints ``u`` ``(N, 3)`` m/s at positions ``p`` ``(N, 3)`` ENU, kept inside.

        The point ``p + u h`` (``h = horizon``) is projected into the fence and the velocity
        that reaches the projection in ``h`` is sent instead, never faster than ``u``: the
        outward speed falls to zero as a vehicle nears the boundary (distance / h), and a
        vehicle already outside is steered back in. Rows with an unknown position are left
        alone. Returns ``(clipped (N, 3), was_clipped (N,))``.
        """
        p = np.atleast_2d(np.asarray(p, dtype=float))
        u = np.array(np.atleast_2d(u), dtype=float)
        h = self.horizon
        ahead, moved = self.clip_points(p + u * h)
        known = np.isfinite(p).all(axis=1)
        moved &= known
        if not moved.any():
            return u, moved
        new = (ahead[moved] - p[moved]) / h
        speed = np.linalg.norm(u[moved], axis=1)
        new_speed = np.linalg.norm(new, axis=1)
        fast = new_speed > speed
        if fast.any():
            new[fast] *= (speed[fast] / new_speed[fast])[:, None]
        u[moved] = new
        return u, moved


class EpisodeTracker:
    """Which agents are in a condition now; reports only when an episode starts or ends."""

    __slots__ = ("active", "episodes")

    def __init__(self) -> None:
        self.active: set[int] = set()
        self.episodes = 0  # episodes started so far, all agents

    def update(self, now_active: Iterable[int]) -> tuple[list[int], list[int]]:
        """The agents in the condition this tick -> ``(started, ended)``, sorted."""
        current = set(now_active)
        started = sorted(current - self.active)
        ended = sorted(self.active - current)
        self.active = current
        self.episodes += len(started)
        return started, ended


class TelemetryQuality:
    """The fraction of a vehicle's position stream that arrives, on the vehicle's clock.

    Fed ``time_boot_ms`` of every genuine LOCAL_POSITION_NED in arrival order (reordered
    and duplicated samples included: the set of distinct stamps is what arrived).
    Expected is ``window × nominal_hz``, the rate the link asked for with
    SET_MESSAGE_INTERVAL; a vehicle that streams slower than asked counts as losing the
    difference (it is less data either way). Without ``nominal_hz`` the period is
    estimated as the 10th percentile of the spacings between consecutive distinct stamps
    (good for a stream stamped on a clean grid, biased low by a sender whose wake-ups
    jitter, as vehicle-sim's do under load). :meth:`fraction` is ``None`` until
    ``window`` seconds of the vehicle's clock have been seen, then ``arrived / expected``
    in ``[0, 1]``.
    A clock that goes back by more than 10 s is a reboot: the window starts again.
    """

    __slots__ = ("_cache", "_cache_key", "_first", "_newest", "_stamps", "period_ms", "window_ms")

    def __init__(self, window: float = 1.0, nominal_hz: float | None = None) -> None:
        if not (math.isfinite(window) and window > 0):
            raise ValueError(f"window must be a positive number of seconds, got {window}")
        if nominal_hz is not None and not (math.isfinite(nominal_hz) and nominal_hz > 0):
            raise ValueError(f"nominal_hz must be a positive rate, got {nominal_hz}")
        self.window_ms = window * 1000.0
        self.period_ms = None if nominal_hz is None else 1000.0 / nominal_hz
        self._stamps: deque[int] = deque()
        self._first: int | None = None
        self._newest = -1
        self._cache_key = -1
        self._cache: float | None = None

    def reset(self) -> None:
        """Start a new window (the stream was just asked for: it may still run at the old rate)."""
        self._stamps.clear()
        self._first = None
        self._newest = -1
        self._cache_key = -1
        self._cache = None

    def sample(self, time_boot_ms: int) -> None:
        t = int(time_boot_ms)
        if self._first is None or t < self._newest - 10_000:
            self._stamps.clear()
            self._first = t
            self._newest = t
            self._cache_key = -1
        self._newest = max(self._newest, t)
        stamps = self._stamps
        stamps.append(t)
        edge = self._newest - self.window_ms
        while stamps and stamps[0] <= edge:
            stamps.popleft()

    def fraction(self) -> float | None:
        if self._first is None or self._newest - self._first < self.window_ms:
            return None
        key = self._newest // 100  # recomputed at most every 0.1 s of the vehicle's clock
        if key == self._cache_key:
            return self._cache
        edge = self._newest - self.window_ms
        t = np.unique(np.fromiter((s for s in self._stamps if s > edge), dtype=np.int64))
        if self.period_ms is not None:
            value = min(1.0, t.size * self.period_ms / self.window_ms)
        elif t.size < 3:
            value = 0.0 if t.size < 2 else min(1.0, t.size / 3.0)
        else:
            gaps = np.diff(t)
            period = float(np.percentile(gaps, 10))
            value = min(1.0, t.size * max(period, 1.0) / self.window_ms)
        self._cache_key, self._cache = key, value
        return value


class SafetyMonitor:
    """What the coordinator's tick asks of the limits, with the per-agent state they need.

    - :meth:`problems`: separation breaches (both agents named, with the distance) and
      degraded telemetry (quality below ``min_link_quality``; once degraded an agent counts
      as recovered only at ``min_link_quality + 0.1``, so a link hovering at the threshold
      does not flap the fleet between holding and forming);
    - :meth:`fence_velocities` / :meth:`fence_points`: clip setpoints to the fence and say
      so once per agent per episode (the notes returned; an episode ends on the first
      tick that agent's setpoint needs no clipping).
    """

    HYSTERESIS = 0.1

    def __init__(
        self,
        ids: Sequence[int],
        *,
        min_separation: float | None,
        fence: Fence,
        min_link_quality: float = 0.0,
    ) -> None:
        self.ids = [int(i) for i in ids]
        self.min_separation = min_separation
        self.fence = fence
        self.min_link_quality = float(min_link_quality)
        self.degraded: set[int] = set()
        self.clipping = EpisodeTracker()  # velocity setpoints (every forming tick)
        self.point_clipping = EpisodeTracker()  # position setpoints (hold points)
        self.clipped_setpoints = 0  # setpoints changed by the fence, all agents, whole run
        self.worst_separation: Breach | None = None

    def problems(
        self, p: np.ndarray, qualities: Sequence[float | None] | np.ndarray
    ) -> list[tuple[int, str]]:
        """``[(agent, why), ...]`` for positions ``p`` ``(N, d)`` and link qualities ``(N,)``
        (None/NaN: unknown)."""
        out: list[tuple[int, str]] = []
        q_min = self.min_link_quality
        if q_min > 0:
            q = np.array(
                [np.nan if x is None else x for x in qualities]
                if not isinstance(qualities, np.ndarray)
                else qualities,
                dtype=float,
            )
            degraded = self.degraded
            limit = (
                np.where(
                    [a in degraded for a in self.ids], min(1.0, q_min + self.HYSTERESIS), q_min
                )
                if degraded
                else q_min
            )
            below = q < limit  # NaN (unknown) is never below
            for k in np.flatnonzero(below).tolist():
                agent = int(self.ids[k])
                degraded.add(agent)
                out.append(
                    (
                        agent,
                        (
                            f"telemetry degraded (link quality: {100 * q[k]:.0f} % of its MAVLink "
                            f"frames arrived over the last second; control.min_link_quality "
                            f"{q_min:g})"
                        ),
                    )
                )
            if degraded:
                degraded.difference_update(
                    int(a) for a in np.asarray(self.ids)[np.isfinite(q) & ~below]
                )
        if self.min_separation is not None:
            breaches = separation_breaches(p, self.min_separation)
            if breaches and (
                self.worst_separation is None
                or breaches[0].distance < self.worst_separation.distance
            ):
                self.worst_separation = breaches[0]
            for b in breaches[:8]:  # the closest few name the problem; the rest add nothing
                i, j = self.ids[b.i], self.ids[b.j]
                out.append(
                    (
                        i,
                        (
                            f"{b.distance:.2f} m from agent {j} (agents {i} and {j} closer than "
                            f"safety.min_separation {self.min_separation:g} m)"
                        ),
                    )
                )
        return out

    def fence_velocities(
        self, agents: Sequence[int], p: np.ndarray, u: np.ndarray
    ) -> tuple[np.ndarray, list[str]]:
        """Clip velocity setpoints ``u`` ``(k, 3)`` of ``agents`` at positions ``p`` ``(k, 3)``
        ENU."""
        if not self.fence.active:
            return u, []
        clipped, mask = self.fence.clip_velocities(p, u)
        return clipped, self._report(self.clipping, agents, mask, clipped, u, "velocity", "m/s")

    def fence_points(self, agents: Sequence[int], q: np.ndarray) -> tuple[np.ndarray, list[str]]:
        """Clip position setpoints ``q`` ``(k, 3)`` ENU of ``agents`` into the fence."""
        if not self.fence.active:
            return q, []
        clipped, mask = self.fence.clip_points(q)
        return clipped, self._report(self.point_clipping, agents, mask, clipped, q, "position", "m")

    def _report(
        self,
        tracker: EpisodeTracker,
        agents: Sequence[int],
        mask: np.ndarray,
        new: np.ndarray,
        old: np.ndarray,
        what: str,
        unit: str,
    ) -> list[str]:
        hit = [int(agents[int(k)]) for k in np.flatnonzero(mask)]
        self.clipped_setpoints += len(hit)
        started, _ = tracker.update(hit)
        notes = []
        rows = {int(a): k for k, a in enumerate(agents)}
        for a in started:
            k = rows[int(a)]
            notes.append(
                f"agent {a}: {what} setpoint clipped at the geofence ({fence_text(self.fence)}): "
                f"{np.round(old[k], 2).tolist()} -> {np.round(new[k], 2).tolist()} {unit} ENU "
                "(reported once until it is back inside)"
            )
        return notes
