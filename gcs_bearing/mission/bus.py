"""The mission's ``bus`` section: the zenoh bus the distributed controllers talk over."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field, field_validator

from gcs_bearing.mission.fields import STRICT

__all__ = ["Bus", "ZenohConfig"]


class ZenohConfig(BaseModel):
    """The zenoh session of the bus: peer or client, the endpoints, scouting."""

    model_config = STRICT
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

    model_config = STRICT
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
