"""ENU <-> NED: the one place in gcs-bearing that changes frames.

Mission coordinates are the paper's ``x, y, z`` with z up (ENU: x east, y north,
z up). MAVLink local positions and setpoints are NED (x north, y east, z down).
Both maps are the same involution::

    x_ned = y_enu,   y_ned = x_enu,   z_ned = −z_enu

Arrays are ``(..., 3)``; a new float array is returned and the input is never
modified. For one vector in a hot path (a simulated vehicle's telemetry, thousands a
second) :func:`enu_to_ned_tuple` and :func:`ned_to_enu_tuple` return plain floats, and
:data:`AXIS_MAP` with :data:`AXIS_SIGN` map one axis at a time (a setpoint's per-axis mask).
vehicle-sim converts through here too.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "AXIS_MAP",
    "AXIS_SIGN",
    "FrameError",
    "enu_to_ned",
    "enu_to_ned_tuple",
    "ned_to_enu",
    "ned_to_enu_tuple",
]

#: Axis k of one frame is axis ``AXIS_MAP[k]`` of the other: NED x (north) is ENU y, NED y
#: (east) is ENU x, z is z. The map is its own inverse, so it reads both ways.
AXIS_MAP: Final = (1, 0, 2)
#: The factor axis k takes from one frame to the other (down is minus up).
AXIS_SIGN: Final = (1.0, 1.0, -1.0)


class FrameError(ValueError):
    """An array that is not ``(..., 3)``."""


def _swap(v: ArrayLike, name: str) -> NDArray[np.float64]:
    # One vector, the hot path of every tick (the link's tuples, a setpoint row): no temporaries.
    if isinstance(v, tuple) and len(v) == 3 and not isinstance(v[0], (tuple, list, np.ndarray)):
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


def enu_to_ned_tuple(v: NDArray[np.float64] | Sequence[float]) -> tuple[float, float, float]:
    """One ENU vector ``(3,)`` (z up) -> its MAVLink NED ``(north, east, down)`` as floats."""
    east, north, up = v.tolist() if type(v) is np.ndarray else v
    return north, east, -up


def ned_to_enu_tuple(v: NDArray[np.float64] | Sequence[float]) -> tuple[float, float, float]:
    """One MAVLink NED vector ``(3,)`` (z down) -> its ENU ``(east, north, up)`` as floats."""
    north, east, down = v.tolist() if type(v) is np.ndarray else v
    return east, north, -down
