"""The mission's sections as pydantic models, and the arrays a mission derives.

:class:`Mission` is a whole mission file once validated (pydantic, frozen): the formation
(``agents``, ``edges``), the law the followers fly (:class:`Protocol`), the coordinator's
sampled loop (:class:`Control`), the simulator's truth (:class:`Simulation`), where each
vehicle is reached (:class:`Vehicles`), the zenoh bus (:class:`Bus`) and the limits the
coordinator enforces (:class:`Safety`). Validators that look across fields raise
:class:`FieldError` with the field's path; loading a file (:mod:`gcs_bearing.mission.load`)
turns it into a ``MissionError`` naming the file.

Coordinates are the paper's ``x, y, z`` in metres with z up (ENU). Agent ids
are the paper's labels; leaders are listed first. Arrays derived here use the
agents' order in the file: ``(N, d)`` for positions, ``(M, 2)`` for edges as
zero-based agent indices (:class:`Geometry`, from :meth:`Mission.geometry`).

Expressions (``protocol.bound``, ``simulation.nonlinearity``/``fault``) are
:class:`~gcs_bearing.mission.expressions.Expression` objects, validated with the field.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from gcs_bearing.control import formation
from gcs_bearing.mission.expressions import AGENT_NAMES, TIME_NAMES, Expression, VectorExpression
from gcs_bearing.mission.safety import safety_problem

__all__ = [
    "Agent",
    "Bus",
    "Control",
    "FieldError",
    "Geometry",
    "Impairments",
    "Mission",
    "Protocol",
    "Safety",
    "Simulation",
    "VehicleEntry",
    "Vehicles",
    "ZenohConfig",
    "parse_connection",
]


class FieldError(ValueError):
    """A refusal raised inside the models' validators: ``field`` (a dotted path) and ``reason``.

    :func:`~gcs_bearing.mission.load.parse_mission` turns it into a :class:`MissionError`
    naming the file.
    """

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        self.reason = reason
        super().__init__(reason)


def _expression(names: tuple[str, ...]) -> Any:
    def check(value: Any) -> Expression:
        if isinstance(value, Expression):
            return value
        return Expression.parse(value, names)

    return check


# --------------------------------------------------------------------------- models

_STRICT = ConfigDict(extra="forbid", frozen=True, arbitrary_types_allowed=True)

Finite = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Port = Annotated[int, Field(ge=1, le=65535)]
SysId = Annotated[int, Field(ge=1, le=255)]


class Agent(BaseModel):
    """One agent of the formation (a vehicle)."""

    model_config = _STRICT
    id: Annotated[int, Field(ge=1, description="the paper's agent label; leaders first")]
    role: Literal["leader", "follower"]
    target: list[Finite] = Field(description="p*_i, metres, z up")
    initial: list[Finite] | None = Field(
        default=None, description="start position (followers; leaders start at target), m"
    )


class Protocol(BaseModel):
    """Which law the followers fly, and its parameters."""

    model_config = _STRICT
    law: Literal["fault_tolerant", "fault_tolerant_literal", "collision_free",
                 "continuous", "baseline"] = Field(
        default="continuous",
        description="fault_tolerant: (9) with our boundary layer delta; "
        "fault_tolerant_literal: (9) exactly as written (ill-posed); "
        "collision_free: (37); continuous: (51)+(52); baseline: u = k sum zeta",
    )
    gain: Positive = Field(default=10.0, description="k_f for (9); Gamma for (37)/(51); k for baseline")
    epsilon: Positive = Field(default=1.0e-3, description="(52) boundary layer width")
    delta: Positive = Field(default=0.03, description="boundary layer of our regularised (9)")
    c: Positive | None = Field(default=None, description="c of Assumption 4 and (39): distance kept between agents, m")
    bound: Annotated[Expression, Field(description="R(t) for (9), Q(t) for (37)/(51)")] = None  # type: ignore[assignment]

    @field_validator("bound", mode="before")
    @classmethod
    def _parse_bound(cls, v: Any) -> Expression:
        return _expression(TIME_NAMES)(1.0 if v is None else v)

    @model_validator(mode="before")
    @classmethod
    def _default_bound(cls, data: Any) -> Any:
        if isinstance(data, dict) and "bound" not in data:
            data = {**data, "bound": 1.0}
        return data


class Control(BaseModel):
    """The sampled control loop of the coordinator."""

    model_config = _STRICT
    rate_hz: Positive = Field(default=50.0, description="setpoint rate per vehicle, Hz")
    max_speed: Positive = Field(default=5.0, description="norm limit on every velocity setpoint, m/s")
    tolerance: Positive = Field(default=0.05, description="||xi|| below which the formation is reached, m")
    settle_time: NonNegative | None = Field(
        default=None, description="end the run once ||xi|| < tolerance for this long, s (None: run to --until)"
    )
    link_timeout: Positive = Field(default=1.0, description="no message for this long: link stale, s")
    grace: Positive = Field(default=5.0, description="a lost vehicle or agent may return within this, s")
    min_link_quality: Annotated[float, Field(ge=0, le=1)] = Field(
        default=0.5, description="the fleet holds while less than this fraction of a vehicle's position "
        "stream arrived over the last second of its clock (README Failsafes); 0 disables")
    lead: NonNegative = Field(
        default=0.0,
        description="coordinator: bearings are measured at positions predicted this far ahead "
        "(p + v (age + lead)), compensating the vehicle's velocity lag in the sampled loop, s",
    )
    latency: NonNegative | Literal["auto"] = Field(
        default=0.0,
        description="coordinator: one-way link latency the followers' positions are predicted across "
        "by replaying the commands sent (README Link latency), s; 'auto': half of each link's "
        "TIMESYNC round trip; 0: no prediction",
    )
    velocity_lag: Positive = Field(
        default=0.1, description="the vehicles' velocity response time constant the latency predictor assumes, s"
    )
    integral: NonNegative = Field(
        default=0.0,
        description="k_I: each follower flies its controller's command plus k_I times its running "
        "integral (held to max_speed/2; reset whenever the fleet holds); our addition, 0 = the paper's law, 1/s",
    )


class Impairments(BaseModel):
    """Per-link impairments the simulator applies (both directions)."""

    model_config = _STRICT
    loss: Annotated[float, Field(ge=0, le=1)] = Field(default=0.0, description="drop probability")
    latency: NonNegative = Field(default=0.0, description="one-way delay, s")
    jitter: NonNegative = Field(default=0.0, description="uniform extra delay in [0, jitter], s")
    duplicate: Annotated[float, Field(ge=0, le=1)] = Field(default=0.0, description="duplication probability")


class Simulation(BaseModel):
    """The simulator's truth (faults, drift, delay). The coordinator never reads it."""

    model_config = _STRICT
    nonlinearity: list[Expression] | None = Field(default=None, description="phi_i(p, t), d components")
    fault: list[Expression] | None = Field(default=None, description="f_i(t), d components")
    delay: NonNegative = Field(default=0.0, description="tau in phi_i(p_i(t - tau)), s")
    initial_box: tuple[Finite, Finite] = Field(default=(-5.0, 5.0), description="simulate --runs box, m")
    velocity_tau: Positive = Field(default=0.1, description="vehicle velocity tracking time constant, s")
    attitude_tau: Positive = Field(default=0.02, description="heading/pitch tracking time constant, s")
    vehicle_max_speed: Positive = Field(default=15.0, description="airframe speed limit, m/s")
    max_rate: Positive = Field(default=6.0, description="limit on omega_chi, omega_gamma, rad/s")
    physics_hz: Annotated[float, Field(ge=250, allow_inf_nan=False)] = Field(default=500.0, description="fixed physics step rate, Hz")
    home: tuple[Finite, Finite, Finite] = Field(
        default=(47.397742, 8.545594, 488.0), description="lat, lon (deg), alt (m AMSL) of the local origin"
    )
    impairments: Impairments = Field(default_factory=Impairments)

    @field_validator("nonlinearity", "fault", mode="before")
    @classmethod
    def _parse_vector(cls, v: Any) -> Any:
        if v is None:
            return None
        if not isinstance(v, (list, tuple)):
            raise ValueError("expected a list of expressions, one per dimension")
        out = []
        for k, item in enumerate(v):
            try:
                out.append(_expression(AGENT_NAMES)(item))
            except ValueError as exc:
                raise ValueError(f"component {k}: {exc}") from None
        return out

    @field_validator("initial_box")
    @classmethod
    def _box_order(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not v[0] < v[1]:
            raise ValueError("initial_box must be [low, high] with low < high")
        return v

    def drift(self) -> VectorExpression | None:
        return VectorExpression(tuple(self.nonlinearity)) if self.nonlinearity else None

    def actuator_fault(self) -> VectorExpression | None:
        return VectorExpression(tuple(self.fault)) if self.fault else None


class VehicleEntry(BaseModel):
    """Per-agent link overrides."""

    model_config = _STRICT
    id: Annotated[int, Field(ge=1)]
    connection: str | None = Field(
        default=None,
        description='"udpin://HOST:PORT" (coordinator listens) or "udpout://HOST:PORT" (coordinator sends first)',
    )
    sysid: SysId | None = Field(default=None, description="MAVLink system id (default: the agent id)")
    sim_port: Port | None = Field(default=None, description="UDP port vehicle-sim binds for this vehicle")

    @field_validator("connection")
    @classmethod
    def _check_connection(cls, v: str | None) -> str | None:
        if v is not None:
            parse_connection(v)
        return v


def parse_connection(text: str) -> tuple[Literal["udpin", "udpout"], str, int]:
    """``"udpin://127.0.0.1:14541"`` -> ``("udpin", "127.0.0.1", 14541)``."""
    scheme, sep, rest = text.partition("://")
    if not sep or scheme not in ("udpin", "udpout"):
        raise ValueError(f"connection {text!r}: expected udpin://HOST:PORT or udpout://HOST:PORT")
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host:
        raise ValueError(f"connection {text!r}: expected HOST:PORT after {scheme}://")
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"connection {text!r}: port {port_text!r} is not a number") from None
    if not 1 <= port <= 65535:
        raise ValueError(f"connection {text!r}: port {port} out of range 1..65535")
    return scheme, host, port  # type: ignore[return-value]


class Vehicles(BaseModel):
    """Where each vehicle is reached (PX4 multi-vehicle SITL defaults)."""

    model_config = _STRICT
    host: str = Field(default="127.0.0.1", description="address the coordinator listens on")
    base_port: Port = Field(default=14540, description="agent i is reached at base_port + i")
    sim_base_port: Port = Field(default=14580, description="vehicle-sim binds sim_base_port + i for agent i")
    entries: list[VehicleEntry] = Field(default_factory=list, description="per-agent overrides")
    signing_key_file: str | None = Field(default=None, description="file with the 32-byte MAVLink 2 signing key (hex or raw)")
    signing_key_env: str | None = Field(default=None, description="environment variable holding the signing key (hex)")
    signing_state_dir: str | None = Field(
        default=None, description="directory of the signature timestamp state files (default "
        "$XDG_STATE_HOME/gcs-bearing/signing or ~/.local/state/gcs-bearing/signing)")


class ZenohConfig(BaseModel):
    model_config = _STRICT
    mode: Literal["peer", "client"] = "peer"
    listen: list[str] = Field(default_factory=list, description="zenoh endpoints, e.g. tcp/127.0.0.1:7447")
    connect: list[str] = Field(default_factory=list)
    multicast_scouting: bool = Field(default=False, description="off: nothing leaves the machine unless listed")


class Bus(BaseModel):
    model_config = _STRICT
    prefix: str = Field(default="gcs_bearing", description="key prefix of this mission's traffic")
    zenoh: ZenohConfig = Field(default_factory=ZenohConfig)

    @field_validator("prefix")
    @classmethod
    def _check_prefix(cls, v: str) -> str:
        if not v or any(c in v for c in "*$?#") or v.startswith("/") or v.endswith("/") or "//" in v:
            raise ValueError(f"prefix {v!r} must be a plain zenoh key (no wildcards, no leading/trailing '/')")
        return v


class Safety(BaseModel):
    model_config = _STRICT
    min_separation: Positive | None = Field(default=None, description="hold the fleet below this pair distance, m")
    floor: Finite | None = Field(default=None, description="lowest altitude allowed, m up")
    ceiling: Finite | None = Field(default=None, description="highest altitude allowed, m up")
    max_distance: Positive | None = Field(default=None, description="largest horizontal distance from the origin, m")
    fence_horizon: Positive = Field(
        default=1.0, description="velocity setpoints are clipped so that flying one this long stays inside "
        "the fence (floor, ceiling, max_distance), s")


@dataclass(frozen=True, slots=True)
class Geometry:
    """The mission's formation as arrays (agents in file order)."""

    ids: np.ndarray  # (N,) agent ids
    n_leaders: int
    p_star: np.ndarray  # (N, d) targets
    p0: np.ndarray  # (N, d) starts (leaders at their targets)
    edges: np.ndarray  # (M, 2) zero-based indices, oriented as listed

    @property
    def n(self) -> int:
        return int(self.ids.shape[0])

    @property
    def d(self) -> int:
        return int(self.p_star.shape[1])

    @property
    def n_followers(self) -> int:
        return self.n - self.n_leaders

    @property
    def m(self) -> int:
        return int(self.edges.shape[0])


class Mission(BaseModel):
    """A whole mission file (see DESIGN.md)."""

    model_config = _STRICT
    name: str
    dimension: Literal[2, 3]
    altitude: Finite | None = Field(default=None, description="dimension 2: flight altitude, m up")
    agents: list[Agent]
    edges: list[tuple[int, int]] = Field(description="undirected sensing graph, pairs of agent ids")
    protocol: Protocol = Field(default_factory=Protocol)
    control: Control = Field(default_factory=Control)
    simulation: Simulation = Field(default_factory=Simulation)
    vehicles: Vehicles = Field(default_factory=Vehicles)
    bus: Bus = Field(default_factory=Bus)
    safety: Safety = Field(default_factory=Safety)

    @model_validator(mode="after")
    def _check_structure(self) -> Mission:
        d = self.dimension
        if d == 2 and self.altitude is None:
            raise FieldError("altitude", "dimension 2 needs an altitude (m up)")
        if d == 3 and self.altitude is not None:
            raise FieldError("altitude", "only dimension 2 missions take an altitude")
        if len(self.agents) < 2:
            raise FieldError("agents", "a formation needs at least two agents")
        seen: dict[int, int] = {}
        for k, a in enumerate(self.agents):
            if a.id in seen:
                raise FieldError(f"agents.{k}.id", f"duplicate agent id {a.id} (also agents.{seen[a.id]})")
            seen[a.id] = k
            if len(a.target) != d:
                raise FieldError(f"agents.{k}.target", f"agent {a.id}: expected {d} coordinates, got {len(a.target)}")
            if a.initial is not None and len(a.initial) != d:
                raise FieldError(f"agents.{k}.initial", f"agent {a.id}: expected {d} coordinates, got {len(a.initial)}")
            if a.role == "follower" and a.initial is None:
                raise FieldError(f"agents.{k}.initial", f"follower {a.id} needs an initial position")
        roles = [a.role for a in self.agents]
        if "leader" not in roles:
            raise FieldError("agents", "at least one leader is needed (Lemma 1)")
        if "follower" not in roles:
            raise FieldError("agents", "at least one follower is needed")
        first_follower = roles.index("follower")
        if "leader" in roles[first_follower:]:
            k = first_follower + roles[first_follower:].index("leader")
            raise FieldError(f"agents.{k}.role",
                              f"leader {self.agents[k].id} is listed after follower "
                              f"{self.agents[first_follower].id}; list leaders first, as in the paper")
        pairs: set[frozenset[int]] = set()
        for k, (i, j) in enumerate(self.edges):
            for end in (i, j):
                if end not in seen:
                    raise FieldError(f"edges.{k}", f"edge [{i}, {j}] names unknown agent {end}")
            if i == j:
                raise FieldError(f"edges.{k}", f"edge [{i}, {j}] is a self-loop")
            key = frozenset((i, j))
            if key in pairs:
                raise FieldError(f"edges.{k}", f"edge [{i}, {j}] is listed twice (the graph is undirected)")
            pairs.add(key)
        if not self.edges:
            raise FieldError("edges", "the sensing graph has no edges")
        targets = np.array([a.target for a in self.agents], dtype=float)
        diff = np.linalg.norm(targets[:, None, :] - targets[None, :, :], axis=-1)
        np.fill_diagonal(diff, np.inf)
        a_idx, b_idx = np.unravel_index(np.argmin(diff), diff.shape)
        if diff[a_idx, b_idx] < 1e-9:
            raise FieldError(f"agents.{max(a_idx, b_idx)}.target",
                              f"agents {self.agents[a_idx].id} and {self.agents[b_idx].id} "
                              "have coincident targets (bearing undefined)")
        for name in ("nonlinearity", "fault"):
            vec = getattr(self.simulation, name)
            if vec is not None and len(vec) != d:
                raise FieldError(f"simulation.{name}", f"expected {d} components, got {len(vec)}")
        geo = self.geometry()
        unpinned = formation.unpinned_followers(geo.p_star, geo.edges, geo.n_leaders)
        if unpinned:
            names = ", ".join(str(int(geo.ids[k])) for k in unpinned)
            raise FieldError("edges", "target formation is not unique (B_ff singular, Lemma 1): "
                              f"follower(s) {names} are not pinned by the leaders' bearings")
        self._check_vehicles()
        problem = safety_problem(
            self.safety, dimension=d, altitude=self.altitude, ids=[int(i) for i in geo.ids],
            targets=geo.p_star, initials=geo.p0,
            initial_rows=[k for k, a in enumerate(self.agents) if a.initial is not None])
        if problem is not None:
            raise FieldError(*problem)
        return self

    def _check_vehicles(self) -> None:
        ids = {a.id for a in self.agents}
        seen: set[int] = set()
        for k, e in enumerate(self.vehicles.entries):
            if e.id not in ids:
                raise FieldError(f"vehicles.entries.{k}.id", f"no agent with id {e.id}")
            if e.id in seen:
                raise FieldError(f"vehicles.entries.{k}.id", f"agent {e.id} has two vehicle entries")
            seen.add(e.id)
        endpoints: dict[tuple[str, str, int], int] = {}
        sim_ports: dict[int, int] = {}
        for a in self.agents:
            entry = self.vehicle_entry(a.id)
            sysid = entry.sysid if entry and entry.sysid is not None else a.id
            if not 1 <= sysid <= 255:
                raise FieldError(f"agents.{self.index_of(a.id)}.id",
                                  f"agent {a.id}: the MAVLink sysid defaults to the agent id and must be "
                                  "1..255; set vehicles.entries[].sysid for ids above 255")
            scheme, host, port = self.endpoint(a.id)
            if not 1 <= port <= 65535:
                raise FieldError("vehicles.base_port",
                                  f"agent {a.id}: port base_port + id = {port} is out of range 1..65535")
            key = (scheme, host, port)
            if key in endpoints:
                raise FieldError("vehicles", f"agents {endpoints[key]} and {a.id} share endpoint {scheme}://{host}:{port}")
            endpoints[key] = a.id
            sp = self.sim_port(a.id)
            if not 1 <= sp <= 65535:
                raise FieldError("vehicles.sim_base_port",
                                  f"agent {a.id}: sim port sim_base_port + id = {sp} is out of range 1..65535")
            if sp in sim_ports:
                raise FieldError("vehicles", f"agents {sim_ports[sp]} and {a.id} share vehicle-sim port {sp}")
            sim_ports[sp] = a.id
        clash = {p for (_, h, p) in endpoints} & set(sim_ports)
        if clash:
            port = min(clash)
            raise FieldError("vehicles.sim_base_port",
                              f"port {port} is both a coordinator endpoint and a vehicle-sim port; "
                              "move sim_base_port clear of base_port + ids")

    # ------------------------------------------------------------------ derived views

    def index_of(self, agent_id: int) -> int:
        for k, a in enumerate(self.agents):
            if a.id == agent_id:
                return k
        raise KeyError(agent_id)

    def vehicle_entry(self, agent_id: int) -> VehicleEntry | None:
        for e in self.vehicles.entries:
            if e.id == agent_id:
                return e
        return None

    def sysid(self, agent_id: int) -> int:
        e = self.vehicle_entry(agent_id)
        return e.sysid if e and e.sysid is not None else agent_id

    def endpoint(self, agent_id: int) -> tuple[Literal["udpin", "udpout"], str, int]:
        """How the coordinator reaches agent ``agent_id``: (scheme, host, port)."""
        e = self.vehicle_entry(agent_id)
        if e and e.connection:
            return parse_connection(e.connection)
        return "udpin", self.vehicles.host, self.vehicles.base_port + agent_id

    def sim_port(self, agent_id: int) -> int:
        """The UDP port vehicle-sim binds for agent ``agent_id``."""
        e = self.vehicle_entry(agent_id)
        if e and e.sim_port is not None:
            return e.sim_port
        if e and e.connection and parse_connection(e.connection)[0] == "udpout":
            return parse_connection(e.connection)[2]
        return self.vehicles.sim_base_port + agent_id

    @property
    def leaders(self) -> list[Agent]:
        return [a for a in self.agents if a.role == "leader"]

    @property
    def followers(self) -> list[Agent]:
        return [a for a in self.agents if a.role == "follower"]

    def geometry(self) -> Geometry:
        index = {a.id: k for k, a in enumerate(self.agents)}
        p_star = np.array([a.target for a in self.agents], dtype=float)
        p0 = np.array([a.initial if (a.initial is not None and a.role == "follower") else a.target
                       for a in self.agents], dtype=float)
        edges = np.array([[index[i], index[j]] for i, j in self.edges], dtype=int).reshape(-1, 2)
        for arr in (p_star, p0, edges):
            arr.setflags(write=False)
        ids = np.array([a.id for a in self.agents], dtype=int)
        ids.setflags(write=False)
        return Geometry(ids=ids, n_leaders=len(self.leaders), p_star=p_star, p0=p0, edges=edges)

    def to_enu(self, p: np.ndarray) -> np.ndarray:
        """Mission coordinates ``(..., d)`` -> 3D ENU ``(..., 3)`` (2D missions fly at ``altitude``)."""
        p = np.asarray(p, dtype=float)
        if self.dimension == 3:
            return p
        z = np.full(p.shape[:-1] + (1,), float(self.altitude or 0.0))
        return np.concatenate([p, z], axis=-1)

    def from_enu(self, p: np.ndarray) -> np.ndarray:
        """3D ENU ``(..., 3)`` -> mission coordinates ``(..., d)``."""
        return np.asarray(p, dtype=float)[..., : self.dimension]

    def with_endpoints(self, listen: Sequence[str] | None = None, connect: Sequence[str] | None = None) -> Mission:
        """This mission with its zenoh listen/connect endpoints replaced (each validated as in a file);
        None keeps the mission's. ``run --bus-listen/--bus-connect`` and several coordinators of one file."""
        z = self.bus.zenoh.model_dump()
        if listen is not None:
            z["listen"] = list(listen)
        if connect is not None:
            z["connect"] = list(connect)
        zenoh_cfg = ZenohConfig.model_validate(z)
        return self.model_copy(update={"bus": self.bus.model_copy(update={"zenoh": zenoh_cfg})})
