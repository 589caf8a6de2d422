"""A whole mission as one pydantic model, and the arrays a mission derives.

:class:`Mission` is a whole mission file once validated (pydantic, frozen): the formation
(``agents``, ``edges``), the law the followers fly and the coordinator's sampled loop
(:mod:`~gcs_bearing.mission.control`), the simulator's truth
(:mod:`~gcs_bearing.mission.simulation`), where each vehicle is reached
(:mod:`~gcs_bearing.mission.vehicles`), the zenoh bus (:mod:`~gcs_bearing.mission.bus`) and
the limits the coordinator enforces (:mod:`~gcs_bearing.mission.safety`). Its validator runs
the checks across sections (:mod:`gcs_bearing.mission.checks`) and raises the first problem
as a :class:`FieldError` with the field's path; loading a file
(:mod:`gcs_bearing.mission.load`) turns that into a ``MissionError`` naming the file.

Coordinates are the paper's ``x, y, z`` in metres with z up (ENU). Agent ids
are the paper's labels; leaders are listed first. Arrays derived here use the
agents' order in the file: ``(N, d)`` for positions, ``(M, 2)`` for edges as
zero-based agent indices (:class:`Geometry`, from :meth:`Mission.geometry`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, Field, model_validator

from gcs_bearing.mission.bus import Bus, ZenohConfig
from gcs_bearing.mission.checks import (
    bus_problem,
    links_problem,
    safety_problem,
    structure_problem,
)
from gcs_bearing.mission.control import Control, Protocol
from gcs_bearing.mission.fields import STRICT, Finite
from gcs_bearing.mission.safety import Safety
from gcs_bearing.mission.simulation import Simulation
from gcs_bearing.mission.vehicles import Endpoint, VehicleEntry, Vehicles, parse_connection

__all__ = ["Agent", "FieldError", "Geometry", "Mission", "Origin"]


class FieldError(ValueError):
    """A refusal raised inside the models' validators: ``field`` (a dotted path) and ``reason``.

    :func:`~gcs_bearing.mission.load.parse_mission` turns it into a
    :class:`~gcs_bearing.mission.load.MissionError` naming the file.
    """

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        self.reason = reason
        super().__init__(reason)


class Agent(BaseModel):
    """One agent of the formation (a vehicle)."""

    model_config = STRICT
    id: Annotated[int, Field(ge=1, description="the paper's agent label; leaders first")]
    role: Literal["leader", "follower"]
    target: list[Finite] = Field(description="p*_i, metres, z up")
    initial: list[Finite] | None = Field(
        default=None, description="start position (followers; leaders start at target), m"
    )


@dataclass(frozen=True, slots=True)
class Geometry:
    """The mission's formation as read-only arrays (agents in file order, leaders first).

    Positions are in mission coordinates, m (z up).
    """

    ids: np.ndarray  # (N,) agent ids
    n_leaders: int
    p_star: np.ndarray  # (N, d) targets
    p0: np.ndarray  # (N, d) starts (leaders at their targets)
    edges: np.ndarray  # (M, 2) zero-based indices, oriented as listed

    @property
    def n(self) -> int:
        """N, the number of agents."""
        return int(self.ids.shape[0])

    @property
    def d(self) -> int:
        """d, the dimension (2 or 3)."""
        return int(self.p_star.shape[1])

    @property
    def n_followers(self) -> int:
        """N_f, the number of followers."""
        return self.n - self.n_leaders

    @property
    def m(self) -> int:
        """M, the number of edges."""
        return int(self.edges.shape[0])


class Origin(BaseModel):
    """The geodetic point the mission frame (ENU, metres) is about (WGS-84)."""

    model_config = STRICT
    lat: Annotated[float, Field(ge=-90, le=90)] = Field(default=47.397742, description="deg")
    lon: Annotated[float, Field(ge=-180, le=180)] = Field(default=8.545594, description="deg")
    alt: Finite = Field(default=488.0, description="m AMSL")


class Mission(BaseModel):
    """A whole mission file, validated: the formation and every section.

    The formation is ``agents`` (leaders first) and ``edges``, the undirected sensing
    graph; the validators refuse a formation the followers cannot be pinned in (B_ff
    singular, Lemma 1), links that collide, and limits the formation itself breaks.
    """

    model_config = STRICT
    name: str
    dimension: Literal[2, 3]
    altitude: Finite | None = Field(default=None, description="dimension 2: flight altitude, m up")
    origin: Origin = Field(default_factory=Origin, description="where the mission frame is")
    agents: list[Agent]
    edges: list[tuple[int, int]] = Field(description="undirected sensing graph, pairs of agent ids")
    protocol: Protocol = Field(default_factory=Protocol)
    control: Control = Field(default_factory=Control)
    simulation: Simulation = Field(default_factory=Simulation)
    vehicles: Vehicles = Field(default_factory=Vehicles)
    bus: Bus = Field(default_factory=Bus)
    safety: Safety = Field(default_factory=Safety)

    @model_validator(mode="after")
    def _check_across_sections(self) -> Mission:
        """The checks of :mod:`gcs_bearing.mission.checks`, in order; the first problem refuses."""
        problem = structure_problem(self) or links_problem(self) or bus_problem(self)
        if problem is None:
            geo = self.geometry()
            problem = safety_problem(
                self.safety,
                dimension=self.dimension,
                altitude=self.altitude,
                ids=[int(i) for i in geo.ids],
                targets=geo.p_star,
                initials=geo.p0,
                initial_rows=[k for k, a in enumerate(self.agents) if a.initial is not None],
            )
        if problem is not None:
            raise FieldError(*problem)
        return self

    # ------------------------------------------------------------------ derived views

    def index_of(self, agent_id: int) -> int:
        """The row of agent ``agent_id`` in ``agents`` (and in every derived array)."""
        for k, a in enumerate(self.agents):
            if a.id == agent_id:
                return k
        raise KeyError(agent_id)

    def vehicle_entry(self, agent_id: int) -> VehicleEntry | None:
        """The ``vehicles.entries`` override of agent ``agent_id``, if any."""
        for e in self.vehicles.entries:
            if e.id == agent_id:
                return e
        return None

    def instance(self, agent_id: int) -> int:
        """The PX4 instance flying agent ``agent_id`` (``id - 1`` unless overridden)."""
        e = self.vehicle_entry(agent_id)
        return e.instance if e and e.instance is not None else agent_id - 1

    def sysid(self, agent_id: int) -> int:
        """The MAVLink system id of agent ``agent_id`` (instance + 1 unless overridden)."""
        e = self.vehicle_entry(agent_id)
        return e.sysid if e and e.sysid is not None else self.instance(agent_id) + 1

    def endpoint(self, agent_id: int) -> Endpoint:
        """How the coordinator reaches agent ``agent_id`` (PX4 SITL's numbering, see
        :class:`Vehicles`)."""
        e = self.vehicle_entry(agent_id)
        v = self.vehicles
        i = self.instance(agent_id)
        local = e.local_port if e and e.local_port is not None else v.local_base_port + i
        if e and e.connection:
            scheme, host, port = parse_connection(e.connection)
            return Endpoint(scheme, host, port, local if scheme == "udpout" else None)
        if i <= 9:
            return Endpoint("udpin", v.host, v.base_port + i)
        return Endpoint("udpout", v.px4_host, v.px4_base_port + i, local)

    @property
    def leaders(self) -> list[Agent]:
        """The leaders, in file order."""
        return [a for a in self.agents if a.role == "leader"]

    @property
    def followers(self) -> list[Agent]:
        """The followers, in file order."""
        return [a for a in self.agents if a.role == "follower"]

    def geometry(self) -> Geometry:
        """The formation as read-only arrays (:class:`Geometry`)."""
        index = {a.id: k for k, a in enumerate(self.agents)}
        p_star = np.array([a.target for a in self.agents], dtype=float)
        p0 = np.array(
            [
                a.initial if (a.initial is not None and a.role == "follower") else a.target
                for a in self.agents
            ],
            dtype=float,
        )
        edges = np.array([[index[i], index[j]] for i, j in self.edges], dtype=int).reshape(-1, 2)
        for arr in (p_star, p0, edges):
            arr.setflags(write=False)
        ids = np.array([a.id for a in self.agents], dtype=int)
        ids.setflags(write=False)
        return Geometry(ids=ids, n_leaders=len(self.leaders), p_star=p_star, p0=p0, edges=edges)

    def to_enu(self, p: np.ndarray) -> np.ndarray:
        """Mission coordinates ``(..., d)`` -> 3D ENU ``(..., 3)``, m.

        2D missions fly at ``altitude``.
        """
        p = np.asarray(p, dtype=float)
        if self.dimension == 3:
            return p
        z = np.full((*p.shape[:-1], 1), float(self.altitude or 0.0))
        return np.concatenate([p, z], axis=-1)

    def from_enu(self, p: np.ndarray) -> np.ndarray:
        """3D ENU ``(..., 3)`` -> mission coordinates ``(..., d)``."""
        return np.asarray(p, dtype=float)[..., : self.dimension]

    def with_endpoints(
        self, listen: Sequence[str] | None = None, connect: Sequence[str] | None = None
    ) -> Mission:
        """This mission with its zenoh listen/connect endpoints replaced (each validated as in
        a file); None keeps the mission's. ``run --bus-listen/--bus-connect`` and several
        coordinators of one file."""
        z = self.bus.zenoh.model_dump()
        if listen is not None:
            z["listen"] = list(listen)
        if connect is not None:
            z["connect"] = list(connect)
        zenoh_cfg = ZenohConfig.model_validate(z)
        return self.model_copy(update={"bus": self.bus.model_copy(update={"zenoh": zenoh_cfg})})
