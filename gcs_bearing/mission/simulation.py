"""The mission's ``simulation`` section: the simulator's truth (faults, drift, delay, the
vehicles' response, the link impairments). The coordinator never reads it."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, Field, field_validator

from gcs_bearing.mission.expressions import AGENT_NAMES, Expression, VectorExpression
from gcs_bearing.mission.fields import STRICT, Finite, NonNegative, Positive, expression_field

__all__ = ["Impairments", "Simulation"]


class Impairments(BaseModel):
    """Per-link impairments the simulator applies (both directions)."""

    model_config = STRICT
    loss: Annotated[float, Field(ge=0, le=1)] = Field(default=0.0, description="drop probability")
    latency: NonNegative = Field(default=0.0, description="one-way delay, s")
    jitter: NonNegative = Field(default=0.0, description="uniform extra delay in [0, jitter], s")
    duplicate: Annotated[float, Field(ge=0, le=1)] = Field(
        default=0.0, description="duplication probability"
    )


class Simulation(BaseModel):
    """The simulator's truth (faults, drift, delay). The coordinator never reads it."""

    model_config = STRICT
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
    vehicle_model: Literal["paper", "px4"] = Field(
        default="paper",
        description="vehicle-sim's response to a velocity setpoint: 'paper', model (3) "
        "under a first-order lag velocity_tau; 'px4', PX4's multicopter velocity controller "
        "(PID with PX4's default MPC_*_VEL_*_ACC gains, tilt and thrust limits, attitude lag)",
    )
    vehicle_max_speed: Positive = Field(default=15.0, description="airframe speed limit, m/s")
    max_rate: Positive = Field(default=6.0, description="limit on omega_chi, omega_gamma, rad/s")
    physics_hz: Annotated[float, Field(ge=250, allow_inf_nan=False)] = Field(
        default=250.0,
        description="vehicle-sim's fixed physics step rate, Hz (250: the 4 ms step of PX4's "
        "Gazebo worlds)",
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
                out.append(expression_field(AGENT_NAMES)(item))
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
