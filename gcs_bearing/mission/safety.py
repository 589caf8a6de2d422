"""The mission's ``safety`` section: the limits the coordinator enforces."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field

from gcs_bearing.mission.fields import STRICT, Finite, Positive

__all__ = ["Safety"]


class Safety(BaseModel):
    """The limits the coordinator enforces: pair separation and the geofence.

    Checked against the mission's own formation when it is loaded
    (:mod:`gcs_bearing.mission.checks`).
    """

    model_config = STRICT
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
