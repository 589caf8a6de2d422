"""What refuses a mission beyond the types of its fields: the checks across its sections.

Each check returns ``(field path, reason)`` for the first problem it finds, or None. The
:class:`~gcs_bearing.mission.model.Mission` validator runs them in this order, and the
first problem is the refusal (once loaded, a ``MissionError`` that also names the file):

- :func:`structure_problem`: the formation. A 2D mission has an altitude (a 3D one none);
  at least two agents, ids unique, leaders listed first and at least one of each role;
  coordinates and the simulator's vectors with d components; edges between listed
  agents, no self-loops or duplicates; no two targets at one point (the bearing would
  be undefined); every follower pinned by the leaders' bearings (B_ff non-singular,
  Lemma 1), so that the target formation is unique;
- :func:`links_problem`: the vehicles' links. Overrides name listed agents, once each;
  MAVLink system ids in 1..255; every coordinator endpoint and vehicle-sim port in
  range and distinct, and no port both;
- :func:`safety_problem`: the ``safety`` section's limits, which the mission's own
  formation must keep. The ceiling above the floor; a 2D mission's altitude in
  [floor, ceiling]; targets and followers' initial positions inside the geofence
  (``floor``/``ceiling``, m up; ``max_distance``, horizontal m from the origin); no two
  targets closer than ``min_separation`` (m).

:func:`fence_text` words the geofence for these refusals and for the coordinator's
reports of setpoints clipped at the fence, so that both say the same.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Final, Protocol

import numpy as np
from scipy.spatial.distance import pdist  # type: ignore[import-untyped]

from gcs_bearing.control import formation
from gcs_bearing.mission.bus import id_spec

if TYPE_CHECKING:
    from gcs_bearing.mission.model import Mission

__all__ = [
    "FenceLimits",
    "Problem",
    "SafetyLimits",
    "bus_problem",
    "fence_text",
    "links_problem",
    "safety_problem",
    "structure_problem",
]

#: A refusal: (field path, e.g. ``"agents.2.initial"``, reason).
Problem = tuple[str, str]


def structure_problem(mission: Mission) -> Problem | None:
    """The first problem with the mission's formation (agents, edges, targets), or None."""
    return (
        _dimension_problem(mission)
        or _agents_problem(mission)
        or _edges_problem(mission)
        or _targets_problem(mission)
        or _vectors_problem(mission)
        or _pinning_problem(mission)
    )


def _dimension_problem(mission: Mission) -> Problem | None:
    if mission.dimension == 2 and mission.altitude is None:
        return "altitude", "dimension 2 needs an altitude (m up)"
    if mission.dimension == 3 and mission.altitude is not None:
        return "altitude", "only dimension 2 missions take an altitude"
    return None


def _agents_problem(mission: Mission) -> Problem | None:
    d, agents = mission.dimension, mission.agents
    if len(agents) < 2:
        return "agents", "a formation needs at least two agents"
    seen: dict[int, int] = {}
    for k, a in enumerate(agents):
        if a.id in seen:
            return f"agents.{k}.id", f"duplicate agent id {a.id} (also agents.{seen[a.id]})"
        seen[a.id] = k
        if len(a.target) != d:
            return (
                f"agents.{k}.target",
                f"agent {a.id}: expected {d} coordinates, got {len(a.target)}",
            )
        if a.initial is not None and len(a.initial) != d:
            return (
                f"agents.{k}.initial",
                f"agent {a.id}: expected {d} coordinates, got {len(a.initial)}",
            )
        if a.role == "follower" and a.initial is None:
            return f"agents.{k}.initial", f"follower {a.id} needs an initial position"
    roles = [a.role for a in agents]
    if "leader" not in roles:
        return "agents", "at least one leader is needed (Lemma 1)"
    if "follower" not in roles:
        return "agents", "at least one follower is needed"
    first_follower = roles.index("follower")
    if "leader" in roles[first_follower:]:
        k = first_follower + roles[first_follower:].index("leader")
        return (
            f"agents.{k}.role",
            (
                f"leader {agents[k].id} is listed after follower {agents[first_follower].id}; "
                "list leaders first, as in the paper"
            ),
        )
    return None


def _edges_problem(mission: Mission) -> Problem | None:
    ids = {a.id for a in mission.agents}
    pairs: set[frozenset[int]] = set()
    for k, (i, j) in enumerate(mission.edges):
        for end in (i, j):
            if end not in ids:
                return f"edges.{k}", f"edge [{i}, {j}] names unknown agent {end}"
        if i == j:
            return f"edges.{k}", f"edge [{i}, {j}] is a self-loop"
        key = frozenset((i, j))
        if key in pairs:
            return f"edges.{k}", f"edge [{i}, {j}] is listed twice (the graph is undirected)"
        pairs.add(key)
    if not mission.edges:
        return "edges", "the sensing graph has no edges"
    return None


def _targets_problem(mission: Mission) -> Problem | None:
    agents = mission.agents
    targets = np.array([a.target for a in agents], dtype=float)
    diff = np.linalg.norm(targets[:, None, :] - targets[None, :, :], axis=-1)
    np.fill_diagonal(diff, np.inf)
    a_idx, b_idx = np.unravel_index(np.argmin(diff), diff.shape)
    if diff[a_idx, b_idx] < 1e-9:
        return (
            f"agents.{max(a_idx, b_idx)}.target",
            (
                f"agents {agents[a_idx].id} and {agents[b_idx].id} "
                "have coincident targets (bearing undefined)"
            ),
        )
    return None


def _vectors_problem(mission: Mission) -> Problem | None:
    for name in ("nonlinearity", "fault"):
        vec = getattr(mission.simulation, name)
        if vec is not None and len(vec) != mission.dimension:
            return f"simulation.{name}", f"expected {mission.dimension} components, got {len(vec)}"
    return None


def _pinning_problem(mission: Mission) -> Problem | None:
    geo = mission.geometry()
    unpinned = formation.unpinned_followers(geo.p_star, geo.edges, geo.n_leaders)
    if unpinned:
        names = ", ".join(str(int(geo.ids[k])) for k in unpinned)
        return (
            "edges",
            (
                "target formation is not unique (B_ff singular, Lemma 1): "
                f"follower(s) {names} are not pinned by the leaders' bearings"
            ),
        )
    return None


#: The ground station's UDP port: PX4 sends its GCS link there and QGroundControl listens on it.
GCS_PORT: Final = 14550


def bus_problem(mission: Mission) -> Problem | None:
    """The first problem with who may command which follower (``bus.zenoh.security``)."""
    followers = {a.id for a in mission.agents if a.role == "follower"}
    owner: dict[int, str] = {}
    for name, spec in mission.bus.zenoh.security.agents.items():
        where = f"bus.zenoh.security.agents.{name}"
        for i in sorted(id_spec(spec)):
            if i not in followers:
                return where, f"agent {i} is not a follower of the mission"
            if i in owner:
                return where, f"follower {i} is already {owner[i]}'s"
            owner[i] = name
    return None


def links_problem(mission: Mission) -> Problem | None:
    """The first problem with how the vehicles are reached (``vehicles``), or None."""
    ids = {a.id for a in mission.agents}
    seen: set[int] = set()
    for k, e in enumerate(mission.vehicles.entries):
        if e.id not in ids:
            return f"vehicles.entries.{k}.id", f"no agent with id {e.id}"
        if e.id in seen:
            return f"vehicles.entries.{k}.id", f"agent {e.id} has two vehicle entries"
        seen.add(e.id)
    instances: dict[int, int] = {}
    ours: dict[int, str] = {}  # a port the coordinator binds -> who binds it
    targets: dict[tuple[str, int], int] = {}  # a vehicle address the coordinator sends to
    v = mission.vehicles
    for a in mission.agents:
        where = f"agents.{mission.index_of(a.id)}.id"
        i = mission.instance(a.id)
        if i in instances:
            return "vehicles.entries", f"agents {instances[i]} and {a.id} are both PX4 instance {i}"
        instances[i] = a.id
        if not 1 <= mission.sysid(a.id) <= 255:
            return where, f"agent {a.id}: sysid instance + 1 = {mission.sysid(a.id)} is not 1..255"
        if not 1 <= v.px4_base_port + i <= 65535:
            return "vehicles.px4_base_port", (
                f"agent {a.id}: PX4's port px4_base_port + {i} = {v.px4_base_port + i} is "
                "out of range 1..65535"
            )
        try:
            scheme, host, port, local = mission.endpoint(a.id)
        except ValueError as exc:
            return "vehicles.entries", f"agent {a.id}: {exc}"
        explicit = any(e.id == a.id and e.connection for e in v.entries)
        fields = (
            ("vehicles.entries", "vehicles.entries")
            if explicit
            else ("vehicles.base_port", "vehicles.base_port")
            if scheme == "udpin"
            else ("vehicles.px4_base_port", "vehicles.local_base_port")
        )
        for field, what, number in zip(fields, ("port", "local port"), (port, local), strict=True):
            if number is not None and not 1 <= number <= 65535:
                return field, (
                    f"agent {a.id} (instance {i}): {what} {number} is out of range 1..65535"
                )
        mine = port if scheme == "udpin" else local
        label = f"agent {a.id}'s {scheme} {'listen' if scheme == 'udpin' else 'local'} port"
        if GCS_PORT in (mine, port):
            return "vehicles", (
                f"agent {a.id}: port {GCS_PORT} is the ground station's (PX4 sends its GCS "
                "link there, QGroundControl listens on it); move base_port or the entry's "
                "connection"
            )
        if mine is not None:
            if mine in ours:
                return "vehicles", f"{ours[mine]} and {label} share port {mine}"
            ours[mine] = label
        if scheme == "udpout":
            key = (host, port)
            if key in targets:
                return "vehicles", f"agents {targets[key]} and {a.id} both send to {host}:{port}"
            targets[key] = a.id
    for i, agent in instances.items():
        px4 = v.px4_base_port + i
        if px4 in ours:
            return "vehicles.px4_base_port", (
                f"port {px4} is PX4 instance {i}'s (agent {agent}) and {ours[px4]}: move "
                "px4_base_port clear of the coordinator's ports"
            )
    return None


# --------------------------------------------------------------------------- safety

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


def safety_problem(
    limits: SafetyLimits,
    *,
    dimension: int,
    altitude: float | None,
    ids: Sequence[int],
    targets: np.ndarray,
    initials: np.ndarray,
    initial_rows: Sequence[int],
) -> Problem | None:
    """``(field path, reason)`` if the mission cannot be flown within ``limits``, else None.

    ``limits`` is the mission's ``safety`` section (m). ``targets`` ``(N, d)`` and
    ``initials`` ``(N, d)`` (leaders at their targets) are in mission coordinates (m, z up;
    a 2D mission flies at ``altitude``, m up); ``ids`` ``(N,)`` are the agent ids of their
    rows, ``initial_rows`` the rows that list an ``initial`` in the file (followers). The
    first problem found is reported, in the order of the module's list; of several pairs of
    targets equally close, the first in row order.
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

        for what, pts, rows in (
            ("target", targets, range(len(ids))),
            ("initial", initials, initial_rows),
        ):
            inside = _inside(limits, enu(np.atleast_2d(np.asarray(pts, dtype=float))))
            for k in rows:
                if not inside[k]:
                    return (
                        f"agents.{k}.{what}",
                        (
                            f"agent {ids[k]}: {what} {np.asarray(pts[k]).tolist()} is outside "
                            f"the geofence ({fence_text(limits)})"
                        ),
                    )
    if min_separation is not None and min_separation > 0 and len(ids) >= 2:
        distances = pdist(np.asarray(targets, dtype=float))  # pairs (i < j) in row order
        closest = int(np.argmin(distances))  # the first of the closest pairs
        if distances[closest] < min_separation:
            rows_i, rows_j = np.triu_indices(len(ids), k=1)
            i, j = int(rows_i[closest]), int(rows_j[closest])
            return (
                "safety.min_separation",
                (
                    f"min_separation {min_separation:g} m can never hold: the target formation "
                    f"puts agents {ids[i]} and {ids[j]} {distances[closest]:.3g} m apart"
                ),
            )
    return None
