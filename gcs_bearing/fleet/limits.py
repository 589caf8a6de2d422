"""Each vehicle's velocity limits, as its autopilot applies them to an offboard setpoint.

PX4's position controller (``PositionControl.cpp``) clips an offboard velocity setpoint per
axis: the horizontal norm to ``MPC_XY_VEL_MAX``, the climb to ``MPC_Z_VEL_MAX_UP``, the
descent to ``MPC_Z_VEL_MAX_DN`` (``mc_pos_control_params.c``: 12, 3 and 1.5 m/s by default).
The coordinator reads the three from every vehicle and clips what it sends the same way, so
a setpoint on the wire is one the vehicle flies as it is (the run record keeps the commands
as the law and ``max_speed`` made them). Until a vehicle's values are read, PX4's defaults
stand.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gcs_bearing.mavlink.autopilots.px4 import VELOCITY_LIMIT_PARAMS, VELOCITY_LIMITS

__all__ = ["VELOCITY_LIMIT_PARAMS", "VelocityLimits"]


class VelocityLimits:
    """``(N, 3)`` limits, m/s: row k is vehicle k's horizontal, up and down limit
    (:data:`VELOCITY_LIMIT_PARAMS`' order)."""

    def __init__(self, n: int) -> None:
        self.values: NDArray[np.float64] = np.tile(np.array(VELOCITY_LIMITS), (n, 1))
        self.read = np.zeros((n, 3), dtype=bool)  # which values came from the vehicle

    def set(self, row: int, name: str, value: float) -> bool:
        """Vehicle ``row`` reports parameter ``name``; True when it is one of the limits (a
        non-positive or non-finite value is ignored: the default stands)."""
        if name not in VELOCITY_LIMIT_PARAMS:
            return False
        if np.isfinite(value) and value > 0:
            col = VELOCITY_LIMIT_PARAMS.index(name)
            self.values[row, col] = value
            self.read[row, col] = True
        return True

    def complete(self, row: int) -> bool:
        """Have all three of vehicle ``row``'s limits been read?"""
        return bool(self.read[row].all())

    def clip(self, rows: NDArray[np.intp], v_ned: NDArray[np.float64]) -> NDArray[np.float64]:
        """Velocities ``(k, 3)`` NED, m/s, for vehicles ``rows``, clipped as PX4 clips them:
        the horizontal norm (direction kept), then down (+z) and up (-z) separately."""
        lim = self.values[rows]
        out = np.array(v_ned, dtype=float, copy=True)
        h = np.hypot(out[:, 0], out[:, 1])
        over = h > lim[:, 0]
        if over.any():
            out[over, :2] *= (lim[over, 0] / h[over])[:, None]
        out[:, 2] = np.clip(out[:, 2], -lim[:, 1], lim[:, 2])
        return out
