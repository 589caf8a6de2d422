"""Each vehicle's local frame and the mission's: where a vehicle's own origin sits.

PX4's estimator sets its local origin where the vehicle first had a global position (its
spawn point), so every vehicle of a fleet reports LOCAL_POSITION_NED in a frame of its own.
The mission frame is ENU about the mission's ``origin``. Given a vehicle's origin (its
GPS_GLOBAL_ORIGIN), a point ``p_v`` of its local ENU frame is, in the mission frame,

    p_m = A p_v + b,   A = R_m R_vᵀ,   b = R_m (X(o_v) − X(o_m))

where X is the ECEF position of a geodetic point and R_o the rotation from ECEF to the ENU
axes at o (pymap3d computes both). The map is exact between the two tangent planes; PX4's
own local x, y come from an azimuthal equidistant projection about its origin, which agrees
with the tangent plane to well under a millimetre within a few kilometres.

Shapes: points and velocities ``(..., 3)``; for a fleet, ``A`` is ``(N, 3, 3)`` and ``b``
``(N, 3)``, row k for vehicle k.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymap3d
from numpy.typing import ArrayLike, NDArray

__all__ = ["FleetFrames", "Geodetic", "LocalFrame"]


@dataclass(frozen=True, slots=True)
class Geodetic:
    """A WGS-84 point: latitude and longitude in degrees, altitude in metres (AMSL/ellipsoid,
    as the source gives it; only differences between origins matter here)."""

    lat: float
    lon: float
    alt: float

    @classmethod
    def from_mavlink(cls, latitude: int, longitude: int, altitude: int) -> Geodetic:
        """GPS_GLOBAL_ORIGIN's fields: degrees × 1e7 and millimetres."""
        return cls(latitude * 1e-7, longitude * 1e-7, altitude * 1e-3)


def _axes(o: Geodetic) -> NDArray[np.float64]:
    """R_o: rows are the east, north and up unit vectors at ``o`` in ECEF."""
    cols = [pymap3d.enu2uvw(*unit, o.lat, o.lon) for unit in np.eye(3)]
    return np.array(cols, dtype=float)  # row k: ECEF image of ENU axis k


@dataclass(frozen=True, slots=True)
class LocalFrame:
    """One vehicle's local ENU frame in the mission frame: ``p_m = A p_v + b``."""

    A: NDArray[np.float64]  # (3, 3), a rotation
    b: NDArray[np.float64]  # (3,), m: the vehicle's origin in the mission frame

    @classmethod
    def identity(cls) -> LocalFrame:
        """The vehicle's local frame is the mission frame (the ``shared`` frame mode)."""
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def between(cls, vehicle: Geodetic, mission: Geodetic) -> LocalFrame:
        """The frame of a vehicle whose origin is ``vehicle``, in the frame about ``mission``."""
        r_v, r_m = _axes(vehicle), _axes(mission)
        a = r_m @ r_v.T
        b = np.array(
            pymap3d.geodetic2enu(
                vehicle.lat, vehicle.lon, vehicle.alt, mission.lat, mission.lon, mission.alt
            ),
            dtype=float,
        )
        return cls(a, b)

    def to_mission(self, p: ArrayLike) -> NDArray[np.float64]:
        """Local ENU points ``(..., 3)`` -> mission ENU."""
        return np.asarray(p, dtype=float) @ self.A.T + self.b

    def to_local(self, p: ArrayLike) -> NDArray[np.float64]:
        """Mission ENU points ``(..., 3)`` -> this vehicle's local ENU."""
        return (np.asarray(p, dtype=float) - self.b) @ self.A

    def velocity_to_mission(self, v: ArrayLike) -> NDArray[np.float64]:
        """Local ENU vectors ``(..., 3)`` -> mission ENU (rotated, not shifted)."""
        return np.asarray(v, dtype=float) @ self.A.T

    def velocity_to_local(self, v: ArrayLike) -> NDArray[np.float64]:
        """Mission ENU vectors ``(..., 3)`` -> this vehicle's local ENU."""
        return np.asarray(v, dtype=float) @ self.A


class FleetFrames:
    """Every vehicle's local frame in the mission frame, one row per vehicle.

    ``shared``: every local frame is the mission frame from the start. Otherwise a row is
    unknown until its vehicle's origin is :meth:`set`; an unknown row's points map to NaN, so
    nothing downstream can take that vehicle's position for a place in the mission frame.
    """

    def __init__(self, n: int, mission: Geodetic, *, shared: bool) -> None:
        self.mission = mission
        self.shared = shared
        self.A: NDArray[np.float64] = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()  # (N, 3, 3)
        self.b: NDArray[np.float64] = np.zeros((n, 3))  # (N, 3)
        self.known = np.full(n, shared, dtype=bool)  # (N,)
        self.origins: list[Geodetic | None] = [None] * n

    def set(self, row: int, origin: Geodetic) -> LocalFrame:
        """Row ``row``'s vehicle reports its origin; its frame from now on."""
        self.origins[row] = origin
        if self.shared:
            return LocalFrame.identity()
        frame = LocalFrame.between(origin, self.mission)
        self.A[row], self.b[row] = frame.A, frame.b
        self.known[row] = True
        return frame

    def to_mission(self, p: NDArray[np.float64]) -> NDArray[np.float64]:
        """Local ENU points ``(N, 3)``, row k in vehicle k's frame -> mission ENU (NaN rows
        where the frame is unknown)."""
        out = np.einsum("nij,nj->ni", self.A, p) + self.b
        out[~self.known] = np.nan
        return out

    def velocity_to_mission(self, v: NDArray[np.float64]) -> NDArray[np.float64]:
        """Local ENU vectors ``(N, 3)`` -> mission ENU (NaN rows where unknown)."""
        out = np.einsum("nij,nj->ni", self.A, v)
        out[~self.known] = np.nan
        return out

    def to_local(self, rows: NDArray[np.intp], p: NDArray[np.float64]) -> NDArray[np.float64]:
        """Mission ENU points ``(k, 3)`` for vehicles ``rows`` -> each one's local ENU."""
        return np.einsum("nji,nj->ni", self.A[rows], p - self.b[rows])

    def velocity_to_local(
        self, rows: NDArray[np.intp], v: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Mission ENU vectors ``(k, 3)`` for vehicles ``rows`` -> each one's local ENU."""
        return np.einsum("nji,nj->ni", self.A[rows], v)
