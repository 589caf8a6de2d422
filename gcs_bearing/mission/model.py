"""The mission's sections as pydantic models, and the arrays a mission derives.

:class:`Mission` is a whole mission file once validated (pydantic, frozen): the formation
(``agents``, ``edges``), the law the followers fly (:class:`Protocol`), the coordinator's
sampled loop (:class:`Control`), the simulator's truth (:class:`Simulation`), where each
vehicle is reached (:class:`Vehicles`), the zenoh bus (:class:`Bus`) and the limits the
coordinator enforces (:class:`Safety`). Its validator runs the checks across sections
(:mod:`gcs_bearing.mission.checks`) and raises the first problem as a :class:`FieldError`
with the field's path; loading a file (:mod:`gcs_bearing.mission.load`) turns that into a
``MissionError`` naming the file.

Coordinates are the paper's ``x, y, z`` in metres with z up (ENU). Agent ids
are the paper's labels; leaders are listed first. Arrays derived here use the
agents' order in the file: ``(N, d)`` for positions, ``(M, 2)`` for edges as
zero-based agent indices (:class:`Geometry`, from :meth:`Mission.geometry`).

Expressions (``protocol.bound``, ``simulation.nonlinearity``/``fault``) are
:class:`~gcs_bearing.mission.expressions.Expression` objects, validated with the field.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Annotated, Any, Literal, NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from gcs_bearing.mission.checks import links_problem, safety_problem, structure_problem
from gcs_bearing.mission.expressions import AGENT_NAMES, TIME_NAMES, Expression, VectorExpression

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

    :func:`~gcs_bearing.mission.load.parse_mission` turns it into a
    :class:`~gcs_bearing.mission.load.MissionError` naming the file.
    """

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        self.reason = reason
        super().__init__(reason)


def _expression(names: tuple[str, ...]) -> Callable[[Any], Expression]:
    """A field's parser: an :class:`Expression` of ``names`` from a formula or a number."""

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
_Bound = Annotated[Expression, Field(description="R(t) for (9), Q(t) for (37)/(51)")]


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
    law: Literal[
        "fault_tolerant", "fault_tolerant_literal", "collision_free", "continuous", "baseline"
    ] = Field(
        default="continuous",
        description="fault_tolerant: (9) with our boundary layer delta; "
        "fault_tolerant_literal: (9) exactly as written (ill-posed); "
        "collision_free: (37); continuous: (51)+(52); baseline: u = k sum zeta",
    )
    gain: Positive = Field(
        default=10.0, description="k_f for (9); Gamma for (37)/(51); k for baseline"
    )
    epsilon: Positive = Field(default=1.0e-3, description="(52) boundary layer width")
    delta: Positive = Field(default=0.03, description="boundary layer of our regularised (9)")
    c: Positive | None = Field(
        default=None, description="c of Assumption 4 and (39): distance kept between agents, m"
    )
    bound: _Bound = None  # type: ignore[assignment]  # None: the default, 1 (_default_bound)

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
    max_speed: Positive = Field(
        default=5.0, description="norm limit on every velocity setpoint, m/s"
    )
    tolerance: Positive = Field(
        default=0.05, description="||xi|| below which the formation is reached, m"
    )
    settle_time: NonNegative | None = Field(
        default=None,
        description="end the run once ||xi|| < tolerance for this long, s (None: run to --until)",
    )
    link_timeout: Positive = Field(
        default=1.0, description="no message for this long: link stale, s"
    )
    grace: Positive = Field(
        default=5.0, description="a lost vehicle or agent may return within this, s"
    )
    min_link_quality: Annotated[float, Field(ge=0, le=1)] = Field(
        default=0.5,
        description="the fleet holds while less than this fraction of a vehicle's position "
        "stream arrived over the last second of its clock (docs/operations.md, Failsafes); "
        "0 disables",
    )
    lead: NonNegative = Field(
        default=0.0,
        description="coordinator: bearings are measured at positions predicted this far ahead "
        "(p + v (age + lead)), compensating the vehicle's velocity lag in the sampled loop, s",
    )
    latency: NonNegative | Literal["auto"] = Field(
        default=0.0,
        description="coordinator: one-way link latency the followers' positions are predicted "
        "across by replaying the commands sent (docs/operations.md, Link latency), s; "
        "'auto': half of each link's TIMESYNC round trip; 0: no prediction",
    )
    velocity_lag: Positive = Field(
        default=0.1,
        description="the vehicles' velocity response time constant the latency predictor "
        "assumes, s",
    )
    integral: NonNegative = Field(
        default=0.0,
        description="k_I: each follower flies its controller's command plus k_I times its running "
        "integral (held to max_speed/2; reset whenever the fleet holds); our addition, "
        "0 = the paper's law, 1/s",
    )


class Impairments(BaseModel):
    """Per-link impairments the simulator applies (both directions)."""

    model_config = _STRICT
    loss: Annotated[float, Field(ge=0, le=1)] = Field(default=0.0, description="drop probability")
    latency: NonNegative = Field(default=0.0, description="one-way delay, s")
    jitter: NonNegative = Field(default=0.0, description="uniform extra delay in [0, jitter], s")
    duplicate: Annotated[float, Field(ge=0, le=1)] = Field(
        default=0.0, description="duplication probability"
    )


class Simulation(BaseModel):
    """The simulator's truth (faults, drift, delay). The coordinator never reads it."""

    model_config = _STRICT
    nonlinearity: list[Expression] | None = Field(
        default=None, description="phi_i(p, t), d components"
    )
    fault: list[Expression] | None = Field(default=None, description="f_i(t), d components")
    delay: NonNegative = Field(default=0.0, description="tau in phi_i(p_i(t - tau)), s")
    initial_box: tuple[Finite, Finite] = Field(
        default=(-5.0, 5.0), description="simulate --runs box, m"
    )
    velocity_tau: Positive = Field(
        default=0.1, description="vehicle velocity tracking time constant, s"
    )
    attitude_tau: Positive = Field(
        default=0.02, description="heading/pitch tracking time constant, s"
    )
    vehicle_max_speed: Positive = Field(default=15.0, description="airframe speed limit, m/s")
    max_rate: Positive = Field(default=6.0, description="limit on omega_chi, omega_gamma, rad/s")
    physics_hz: Annotated[float, Field(ge=250, allow_inf_nan=False)] = Field(
        default=500.0, description="fixed physics step rate, Hz"
    )
    spawn_layout: Literal["start", "row"] = Field(
        default="start",
        description="vehicle-sim's ground spawn points: under each agent's start point, or a "
        "row along east spawn_spacing apart (as a multi-vehicle Gazebo world); each vehicle's "
        "local origin is its spawn point",
    )
    spawn_spacing: Positive = Field(default=3.0, description="spawn_layout row: spacing, m")
    impairments: Impairments = Field(default_factory=Impairments)

    @field_validator("nonlinearity", "fault", mode="before")
    @classmethod
    def _parse_vector(cls, v: Any) -> Any:
        if v is None:
            return None
        if not isinstance(v, (list, tuple)):  # ValueError: what pydantic reports as a refusal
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
        """φ_i of ``nonlinearity``, m/s per agent (None: no drift): a :class:`VectorExpression`."""
        return VectorExpression(tuple(self.nonlinearity)) if self.nonlinearity else None

    def actuator_fault(self) -> VectorExpression | None:
        """f_i of ``fault``, m/s per agent (None: no fault); see :class:`VectorExpression`."""
        return VectorExpression(tuple(self.fault)) if self.fault else None


class VehicleEntry(BaseModel):
    """Per-agent overrides of the PX4 SITL numbering."""

    model_config = _STRICT
    id: Annotated[int, Field(ge=1)]
    instance: Annotated[int, Field(ge=0, le=254)] | None = Field(
        default=None, description="the PX4 instance flying this agent (default: id - 1)"
    )
    sysid: SysId | None = Field(
        default=None, description="MAVLink system id (default: instance + 1, as PX4 SITL)"
    )
    connection: str | None = Field(
        default=None,
        description='"udpin://HOST:PORT" (coordinator listens) or '
        '"udpout://HOST:PORT" (coordinator sends first)',
    )
    local_port: Port | None = Field(
        default=None,
        description="udpout: the local port the coordinator sends from (default: "
        "local_base_port + instance), fixed so a restarted coordinator is answered again",
    )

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
    """Where each vehicle is reached and how, numbered as PX4 multi-vehicle SITL numbers them.

    Agent a is PX4 instance a - 1 (``entries`` may say otherwise), with sysid instance + 1.
    PX4 SITL instance i binds ``px4_base_port + i`` and sends to ``base_port + i`` for
    i <= 9 (to ``base_port + 9`` for every larger i); so the coordinator listens on
    ``base_port + i`` for instances 0-9 and reaches larger ones at ``px4_base_port + i``
    (udpout) from ``local_base_port + i``.
    """

    model_config = _STRICT
    host: str = Field(default="127.0.0.1", description="address the coordinator listens on")
    base_port: Port = Field(
        default=14540, description="instance i <= 9 is heard on base_port + i (udpin)"
    )
    px4_base_port: Port = Field(default=14580, description="PX4 instance i binds px4_base_port + i")
    px4_host: str = Field(
        default="127.0.0.1", description="where instances 10 and above are reached (udpout)"
    )
    local_base_port: Port = Field(
        default=15540,
        description="instances 10 and above: the coordinator sends from local_base_port + i",
    )
    frame: Literal["own_origin", "shared"] = Field(
        default="own_origin",
        description="own_origin: each vehicle's local positions are about its own "
        "GPS_GLOBAL_ORIGIN (PX4's EKF origin, its spawn point); shared: every vehicle's local "
        "frame is the mission frame (motion capture, one simulated home)",
    )
    gcs_sysid: SysId = Field(
        default=240, description="the coordinator's MAVLink system id (QGroundControl is 255)"
    )
    gcs_compid: Annotated[int, Field(ge=0, le=255)] = Field(
        default=190, description="the coordinator's MAVLink component id"
    )
    health_timeout: Positive = Field(
        default=30.0,
        description="how long a vehicle may refuse arming while its estimator gets ready, s",
    )
    entries: list[VehicleEntry] = Field(default_factory=list, description="per-agent overrides")
    signing_key_file: str | None = Field(
        default=None, description="file with the 32-byte MAVLink 2 signing key (hex or raw)"
    )
    signing_key_env: str | None = Field(
        default=None, description="environment variable holding the signing key (hex)"
    )
    signing_state_dir: str | None = Field(
        default=None,
        description="directory of the signature timestamp state files (default "
        "$XDG_STATE_HOME/gcs-bearing/signing or ~/.local/state/gcs-bearing/signing)",
    )


class ZenohConfig(BaseModel):
    """The zenoh session of the bus: peer or client, the endpoints, scouting."""

    model_config = _STRICT
    mode: Literal["peer", "client"] = "peer"
    listen: list[str] = Field(
        default_factory=list, description="zenoh endpoints, e.g. tcp/127.0.0.1:7447"
    )
    connect: list[str] = Field(default_factory=list)
    multicast_scouting: bool = Field(
        default=False, description="off: nothing leaves the machine unless listed"
    )


class Bus(BaseModel):
    """The zenoh bus the distributed controllers talk over."""

    model_config = _STRICT
    prefix: str = Field(default="gcs_bearing", description="key prefix of this mission's traffic")
    zenoh: ZenohConfig = Field(default_factory=ZenohConfig)

    @field_validator("prefix")
    @classmethod
    def _check_prefix(cls, v: str) -> str:
        if (
            not v
            or any(c in v for c in "*$?#")
            or v.startswith("/")
            or v.endswith("/")
            or "//" in v
        ):
            raise ValueError(
                f"prefix {v!r} must be a plain zenoh key (no wildcards, no leading/trailing '/')"
            )
        return v


class Safety(BaseModel):
    """The limits the coordinator enforces: pair separation and the geofence.

    Checked against the mission's own formation when it is loaded
    (:mod:`gcs_bearing.mission.checks`).
    """

    model_config = _STRICT
    min_separation: Positive | None = Field(
        default=None, description="hold the fleet below this pair distance, m"
    )
    floor: Finite | None = Field(default=None, description="lowest altitude allowed, m up")
    ceiling: Finite | None = Field(default=None, description="highest altitude allowed, m up")
    max_distance: Positive | None = Field(
        default=None, description="largest horizontal distance from the origin, m"
    )
    offboard_loss_action: Literal["hold", "land"] = Field(
        default="hold",
        description="what PX4 does when the setpoint stream stops (COM_OBL_RC_ACT, set before "
        "arming): Hold or Land; never PX4's default, which without RC is Return",
    )
    fence_horizon: Positive = Field(
        default=1.0,
        description="velocity setpoints are clipped so that flying one this long stays inside "
        "the fence (floor, ceiling, max_distance), s",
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

    model_config = _STRICT
    lat: Annotated[float, Field(ge=-90, le=90)] = Field(default=47.397742, description="deg")
    lon: Annotated[float, Field(ge=-180, le=180)] = Field(default=8.545594, description="deg")
    alt: Finite = Field(default=488.0, description="m AMSL")


class Endpoint(NamedTuple):
    """How the coordinator reaches one vehicle."""

    scheme: Literal["udpin", "udpout"]
    host: str
    port: int
    local_port: int | None = None  # udpout: the port it sends from (None: any)


class Mission(BaseModel):
    """A whole mission file, validated: the formation and every section.

    The formation is ``agents`` (leaders first) and ``edges``, the undirected sensing
    graph; the validators refuse a formation the followers cannot be pinned in (B_ff
    singular, Lemma 1), links that collide, and limits the formation itself breaks.
    """

    model_config = _STRICT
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
        problem = structure_problem(self) or links_problem(self)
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
