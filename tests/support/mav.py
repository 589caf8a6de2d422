"""MAVLink frames for tests: codecs standing in for a vehicle or a GCS, and a few fixtures.

One place for what several test modules need (a key, a small mission, packing with the
sequence number advanced, splitting a datagram into frames).
"""

from __future__ import annotations

import struct
import time
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.mavlink.signing import harden, signing_timestamp

KEY = bytes(range(1, 33))
WRONG = bytes(range(101, 133))
KEY_HEX = KEY.hex()
SYSID = 3
#: A three-agent mission: two leaders, one follower (kind, target, initial).
THREE = [
    ("leader", (0.0, 0.0, 3.0), None),
    ("leader", (6.0, 0.0, 3.0), None),
    ("follower", (3.0, 4.0, 3.0), (3.0, 3.0, 3.0)),
]
EDGES = [(1, 3), (2, 3)]


def unsigned_mav(sysid: int, compid: int) -> mavlink2.MAVLink:
    """pymavlink's codec as ``sysid``/``compid``, parsing robustly."""
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.robust_parsing = True
    return mav


def signed_mav(
    key: bytes, sysid: int, compid: int, *, timestamp: int | None = None, link_id: int = 0
) -> mavlink2.MAVLink:
    """:func:`unsigned_mav` signing with ``key`` (timestamp: now, unless given)."""
    mav = unsigned_mav(sysid, compid)
    harden(mav, key, link_id=link_id)
    mav.signing.timestamp = signing_timestamp(time.time()) if timestamp is None else timestamp
    return mav


def pack(mav: mavlink2.MAVLink, msg: Any) -> bytes:
    """One frame of ``msg``; the codec's sequence number moves on."""
    data = bytes(msg.pack(mav))
    mav.seq = (mav.seq + 1) & 0xFF
    return data


def frames(datagram: bytes) -> list[bytes]:
    """The MAVLink 2 frames a datagram holds, in order."""
    out, off = [], 0
    while off < len(datagram):
        n = datagram[off + 1] + 12 + (13 if datagram[off + 2] & 1 else 0)
        out.append(datagram[off : off + n])
        off += n
    return out


def frame_timestamp(frame: bytes) -> int:
    """The 48-bit signature timestamp of one signed MAVLink 2 frame."""
    assert frame[0] == 0xFD and frame[2] & 1
    low, high = struct.unpack_from("<IH", frame, len(frame) - 12)
    return int(low + (high << 32))


def vehicle_burst(mav: mavlink2.MAVLink, x: float, t_ms: int) -> bytes:
    """What a vehicle says: HEARTBEAT (armed, OFFBOARD), position, ACK of an arm and
    EXTENDED_SYS_STATE."""
    return (
        pack(mav, mavlink2.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3))
        + pack(mav, mavlink2.MAVLink_local_position_ned_message(t_ms, x, x, -x, 1.0, 1.0, 1.0))
        + pack(mav, mavlink2.MAVLink_command_ack_message(400, 0, 0, 0, 255, 190))
        + pack(mav, mavlink2.MAVLink_extended_sys_state_message(0, 2))
    )


def setpoint_frame(
    mav: mavlink2.MAVLink, target: int, frame: int, mask: int, values: tuple[float, ...]
) -> bytes:
    """A SET_POSITION_TARGET_LOCAL_NED to ``target`` (component 1): ``values`` are x..vz,
    the yaw is 0.25 rad, the rest zero."""
    return bytes(
        mavlink2.MAVLink_set_position_target_local_ned_message(
            1234, target, 1, frame, mask, *values, 0.0, 0.0, 0.0, 0.25, 0.0
        ).pack(mav)
    )
