"""SET_POSITION_TARGET_LOCAL_NED: its type masks, and a tick's setpoints for many links.

A tick of a 300-vehicle fleet queues 300 velocity setpoints. :class:`FleetSetpoints` packs
them with one :class:`~gcs_bearing.mavlink.codec.SetpointBatch` (numpy, one pass) instead of
one struct pack per vehicle, and queues on every link exactly the frame the link's own
:meth:`~gcs_bearing.mavlink.link.VehicleLink.set_velocity_ned` would have queued: the same
bytes, sequence number and counters (tests/integration/test_fastpath.py). Each link hands
out its sequence number and boot time through
:meth:`~gcs_bearing.mavlink.link.VehicleLink.claim_setpoint`; links that cannot take the
fast path (signed ones) pack their own.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Final

import numpy as np
from numpy.typing import NDArray

from gcs_bearing.mavlink import codec
from gcs_bearing.mavlink.commands import NonFiniteSetpoint

if TYPE_CHECKING:
    from gcs_bearing.mavlink.link import VehicleLink

__all__ = [
    "F32_MAX",
    "MAV_FRAME_LOCAL_NED",
    "TYPE_MASK_POSITION",
    "TYPE_MASK_VELOCITY",
    "TYPE_MASK_VELOCITY_XY_Z",
    "FleetSetpoints",
    "finite_ned",
]

MAV_FRAME_LOCAL_NED: Final = 1

# POSITION_TARGET_TYPEMASK bits: 1 2 4 ignore x y z, 8 16 32 ignore vx vy vz,
# 64 128 256 ignore afx afy afz, 1024 ignore yaw, 2048 ignore yaw rate.
_IGNORE_POS: Final = 0x007
_IGNORE_VEL: Final = 0x038
_IGNORE_ACC: Final = 0x1C0
_IGNORE_YAW: Final = 0x400
_IGNORE_YAW_RATE: Final = 0x800
#: Velocity-only setpoint: position, acceleration, yaw and yaw rate ignored (0xDC7).
TYPE_MASK_VELOCITY: Final = _IGNORE_POS | _IGNORE_ACC | _IGNORE_YAW | _IGNORE_YAW_RATE
#: vx and vy with z as a position: x, y, vz, acceleration, yaw and yaw rate ignored (0xDE3);
#: PX4 then holds the altitude while the horizontal velocity is flown.
TYPE_MASK_VELOCITY_XY_Z: Final = 0x003 | 0x020 | _IGNORE_ACC | _IGNORE_YAW | _IGNORE_YAW_RATE
#: Position-only setpoint: velocity, acceleration, yaw and yaw rate ignored (0xDF8).
TYPE_MASK_POSITION: Final = _IGNORE_VEL | _IGNORE_ACC | _IGNORE_YAW | _IGNORE_YAW_RATE

#: MAVLink carries float32: a larger value would arrive as infinity.
F32_MAX: Final = float(np.finfo(np.float32).max)


def finite_ned(
    v: Sequence[float], what: str, agent_id: int, sysid: int
) -> tuple[float, float, float]:
    """A setpoint's three NED components as floats, or :class:`NonFiniteSetpoint` naming the
    vehicle when one is NaN, infinite or beyond float32 (it would arrive as infinity)."""
    if len(v) != 3:
        raise ValueError(
            f"vehicle {agent_id}: a {what} setpoint has 3 NED components, got {len(v)}"
        )
    a, b, c = float(v[0]), float(v[1]), float(v[2])
    if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(c)):
        raise NonFiniteSetpoint(
            f"vehicle {agent_id} (sysid {sysid}): refusing to send a "
            f"non-finite {what} setpoint ({a}, {b}, {c}) NED"
        )
    if max(abs(a), abs(b), abs(c)) > F32_MAX:
        raise NonFiniteSetpoint(
            f"vehicle {agent_id} (sysid {sysid}): refusing to send a "
            f"{what} setpoint ({a}, {b}, {c}) NED beyond float32's range"
        )
    return a, b, c


class FleetSetpoints:
    """A tick's velocity setpoints for many links (``links``' order is the row order)."""

    def __init__(self, links: Sequence[VehicleLink]) -> None:
        self.links = list(links)
        frames = [link.setpoint_frames for link in self.links]
        self._fast = np.array([f is not None for f in frames], dtype=bool)
        placeholder = codec.SetpointFrames(0, 0, 0, 0, 0)
        self._batch = (
            codec.SetpointBatch([f if f is not None else placeholder for f in frames])
            if self._fast.any()
            else None
        )

    def set_velocity_ned(
        self,
        rows: NDArray[np.intp],
        v_ned: NDArray[np.float64],
        now: float,
        *,
        hold_z: NDArray[np.float64] | None = None,
    ) -> list[NonFiniteSetpoint]:
        """Queue ``v_ned[k]`` (m/s, NED, ``(n, 3)``) on ``links[rows[k]]``; with ``hold_z``
        (``(n,)`` m, NED down) vx, vy and z as a position, as the link's own
        ``set_velocity_ned(..., hold_z=)``.

        A non-finite row queues nothing for its vehicle and comes back as a
        :class:`NonFiniteSetpoint` naming it; the other vehicles' setpoints are queued.
        """
        packed, frames, refused = self.pack_velocity_ned(rows, v_ned, now, hold_z=hold_z)
        links = self.links
        for r, frame in zip(packed.tolist(), frames, strict=True):
            links[r].queue_frame(frame)
        return refused

    def pack_velocity_ned(
        self,
        rows: NDArray[np.intp],
        v_ned: NDArray[np.float64],
        now: float,
        *,
        hold_z: NDArray[np.float64] | None = None,
    ) -> tuple[NDArray[np.intp], list[bytes], list[NonFiniteSetpoint]]:
        """:meth:`set_velocity_ned`'s frames, not queued: ``(rows packed, frames, refusals)``.
        ``frames[k]`` is for ``links[packed[k]]``, whose sequence number it already took: send
        it before anything else that link queues. Signed links queue their own."""
        rows = np.asarray(rows, dtype=np.intp)
        v_ned = np.asarray(v_ned, dtype=float).reshape(len(rows), 3)
        z = None if hold_z is None else np.asarray(hold_z, dtype=float).reshape(len(rows))
        links = self.links
        refused: list[NonFiniteSetpoint] = []
        # What float32 cannot hold goes to the per-link path, which refuses it by name.
        finite = (np.abs(v_ned) <= F32_MAX).all(axis=1)
        if z is not None:
            finite &= np.abs(z) <= F32_MAX
        fast = self._fast[rows] & finite
        for k in np.flatnonzero(~fast).tolist():
            try:
                held = None if z is None else float(z[k])
                links[int(rows[k])].set_velocity_ned(v_ned[k].tolist(), now, hold_z=held)
            except NonFiniteSetpoint as exc:
                refused.append(exc)
        if self._batch is None or not fast.any():
            return rows[:0], [], refused
        if not fast.all():
            rows, v_ned = rows[fast], v_ned[fast]
            z = None if z is None else z[fast]
        position = np.zeros_like(v_ned)
        mask = TYPE_MASK_VELOCITY
        if z is not None:
            position[:, 2] = z
            v_ned = v_ned.copy()
            v_ned[:, 2] = 0.0
            mask = TYPE_MASK_VELOCITY_XY_Z
        picked = [links[r] for r in rows.tolist()]
        claims = np.array([link.claim_setpoint(now) for link in picked], dtype=np.int64)
        frames = self._batch.pack(
            rows,
            claims[:, 0].astype(np.uint8),
            claims[:, 1].astype(np.uint32),
            mask,
            position,
            v_ned,
        )
        return rows, frames, refused
