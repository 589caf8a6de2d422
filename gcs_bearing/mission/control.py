"""The mission's ``protocol`` (the law the followers fly) and ``control`` (the coordinator's
sampled loop) sections."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, Field, field_validator, model_validator

from gcs_bearing.mission.expressions import TIME_NAMES, Expression
from gcs_bearing.mission.fields import STRICT, NonNegative, Positive, expression_field

__all__ = ["Control", "Protocol"]

_Bound = Annotated[Expression, Field(description="R(t) for (9), Q(t) for (37)/(51)")]


class Protocol(BaseModel):
    """Which law the followers fly, and its parameters."""

    model_config = STRICT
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
        return expression_field(TIME_NAMES)(1.0 if v is None else v)

    @model_validator(mode="before")
    @classmethod
    def _default_bound(cls, data: Any) -> Any:
        if isinstance(data, dict) and "bound" not in data:
            data = {**data, "bound": 1.0}
        return data


class Control(BaseModel):
    """The sampled control loop of the coordinator."""

    model_config = STRICT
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
    tuning: Literal["auto", "off"] = Field(
        default="auto",
        description="auto: the coordinator identifies each follower's velocity response "
        "while the formation flies and chooses lead and integral from it (docs/theory.md, "
        "How the loop tunes itself); explicit lead/integral values win; off: lead 0 and "
        "integral 0 unless set, the paper's law as printed",
    )
    lead: NonNegative | None = Field(
        default=None,
        description="coordinator: bearings are measured at positions predicted this far ahead "
        "(p + v (age + lead)), compensating the vehicle's velocity lag in the sampled loop, s; "
        "unset: half each follower's identified response time, at most 0.5 (tuning auto), or 0 "
        "(tuning off)",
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
    integral: NonNegative | None = Field(
        default=None,
        description="k_I: each follower flies its controller's command plus k_I times its running "
        "integral (held to max_speed/2; reset whenever the fleet holds); our addition, "
        "0 = the paper's law, 1/s; unset: 0.03/tau^2 of each follower's identified response, "
        "at most 3 (tuning auto), or 0 (tuning off)",
    )
