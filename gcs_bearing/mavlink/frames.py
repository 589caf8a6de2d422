"""ENU <-> NED: the one place in gcs-bearing that changes frames.

Mission coordinates are the paper's ``x, y, z`` with z up (ENU: x east, y north,
z up). MAVLink local positions and setpoints are NED (x north, y east, z down).
Both maps are the same involution::

    x_ned = y_enu,   y_ned = x_enu,   z_ned = −z_enu

Arrays are ``(..., 3)``; a new float array is returned and the input is never
modified.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["FrameError", "enu_to_ned", "ned_to_enu"]


class FrameError(ValueError):
    """An array that is not ``(..., 3)``."""


def _swap(v: ArrayLike, name: str) -> NDArray[np.float64]:
    # One vector, the hot path of every tick (the link's tuples, a setpoint row): no temporaries.
    if type(v) is tuple and len(v) == 3:
        return np.array((float(v[1]), float(v[0]), -float(v[2])))
    if type(v) is np.ndarray and v.shape == (3,):
        x, y, z = v.tolist()
        return np.array((float(y), float(x), -float(z)))
    a = np.asarray(v, dtype=float)
    if a.ndim == 0 or a.shape[-1] != 3:
        raise FrameError(f"{name}: expected an array of shape (..., 3), got shape {a.shape}")
    out = np.empty_like(a)
    out[..., 0] = a[..., 1]
    out[..., 1] = a[..., 0]
    out[..., 2] = -a[..., 2]
    return out


def enu_to_ned(v: ArrayLike) -> NDArray[np.float64]:
    """Mission ENU ``(..., 3)`` (z up) -> MAVLink local NED ``(..., 3)`` (z down)."""
    return _swap(v, "enu_to_ned")


def ned_to_enu(v: ArrayLike) -> NDArray[np.float64]:
    """MAVLink local NED ``(..., 3)`` (z down) -> mission ENU ``(..., 3)`` (z up)."""
    return _swap(v, "ned_to_enu")
