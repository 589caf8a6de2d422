"""Precomputed MAVLink 2 framing for the two hot messages, with pymavlink as the reference.

At 300 vehicles × 50 Hz the link encodes 15 000 SET_POSITION_TARGET_LOCAL_NED and
decodes 15 000 LOCAL_POSITION_NED a second. pymavlink's generic path builds a
header object, packs field by field and runs a CRC object per frame (~9 µs to
encode, ~7 µs to decode here); these functions do the same work with one
precompiled :class:`struct.Struct` each, the CRC-16/MCRF4XX of ``fastcrc`` (the
one pymavlink itself uses) and the message's own ``crc_extra`` and field layout
read from pymavlink's generated classes, so nothing about the dialect is
restated here. Only unsigned MAVLink 2 frames take this path; signed links go
through pymavlink. ``tests/test_fastpath.py`` checks both directions byte for
byte against pymavlink.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2  # type: ignore[import-untyped]

_mcrf4xx: Callable[[bytes, int], int] | None
try:
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover - fastcrc is a dependency; pymavlink's own CRC otherwise
    _mcrf4xx = None

__all__ = ["SetpointBatch", "SetpointFrames", "available", "decode_local_position"]

_SP = mavlink2.MAVLink_set_position_target_local_ned_message
_LPN = mavlink2.MAVLink_local_position_ned_message
_SP_BODY = _SP.unpacker  # "<IfffffffffffHBBB": time_boot_ms, x..yaw_rate, type_mask, target sys/comp, frame
_LPN_BODY = _LPN.unpacker  # "<Iffffff": time_boot_ms, x, y, z, vx, vy, vz
_HEAD = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sysid, compid, msgid (24 bit)
_CRC = struct.Struct("<H")
_EXTRA_BYTE = [bytes((k,)) for k in range(256)]
_LPN_EXTRA = _EXTRA_BYTE[_LPN.crc_extra]  # the CRC runs on over crc_extra: chained, not concatenated


def _crc(data: bytes, extra: int) -> int:
    if _mcrf4xx is not None:
        return int(_mcrf4xx(_EXTRA_BYTE[extra], _mcrf4xx(data, 0xFFFF)))  # chained over crc_extra
    crc = mavlink2.x25crc(data)
    crc.accumulate(bytes((extra,)))
    return int(crc.crc)


def available() -> bool:
    """True when the fast CRC is there (without it the fast path is no faster; callers skip it)."""
    return _mcrf4xx is not None


class SetpointFrames:
    """SET_POSITION_TARGET_LOCAL_NED frames from one sender (``src_system``, ``src_component``)
    to one vehicle, as ``mavlink2.MAVLink(None, src_system, src_component)`` packs them.

    :meth:`pack` takes the sequence number (the caller keeps the codec's ``seq`` in step)
    and the fields; afx..yaw_rate are zero, the frame is ``coordinate_frame``.
    """

    __slots__ = ("_extra", "_msgid", "_src", "_target")

    def __init__(self, src_system: int, src_component: int, target_system: int, target_component: int,
                 coordinate_frame: int) -> None:
        self._src = (int(src_system), int(src_component))
        self._target = (int(target_system), int(target_component), int(coordinate_frame))
        self._extra = int(_SP.crc_extra)
        self._msgid = int(_SP.id)

    def pack(self, seq: int, time_boot_ms: int, type_mask: int, x: float, y: float, z: float,
             vx: float, vy: float, vz: float) -> bytes:
        ts, tc, frame = self._target
        body = _SP_BODY.pack(time_boot_ms, x, y, z, vx, vy, vz, 0.0, 0.0, 0.0, 0.0, 0.0, type_mask, ts, tc, frame)
        # MAVLink 2 drops trailing zero bytes of the payload (at least one byte stays).
        end = len(body)
        while end > 1 and body[end - 1] == 0:
            end -= 1
        body = body[:end]
        msgid = self._msgid
        head = _HEAD.pack(0xFD, end, 0, 0, seq, self._src[0], self._src[1], msgid & 0xFFFF, msgid >> 16)
        frame_bytes = head + body
        return bytes(frame_bytes + _CRC.pack(_crc(frame_bytes[1:], self._extra)))


class SetpointBatch:
    """The frames of many :class:`SetpointFrames` at once: a tick's setpoints packed by one
    numpy assignment per field instead of three struct packs per vehicle (the CRC stays one
    fastcrc call per frame: a column-wise numpy CRC measured 4x slower at 300 frames).

    Built once for a fleet (``frames[k]`` is vehicle k's sender and target);
    :meth:`pack` takes the rows to send this tick and returns their frames, equal byte for
    byte to ``frames[k].pack(...)`` (tests/test_fastpath.py).
    """

    _LAYOUT = np.dtype([("magic", "u1"), ("len", "u1"), ("incompat", "u1"), ("compat", "u1"),
                        ("seq", "u1"), ("sysid", "u1"), ("compid", "u1"), ("msgid", "u1", (3,)),
                        ("time_boot_ms", "<u4"), ("position", "<f4", (3,)), ("velocity", "<f4", (3,)),
                        ("rest", "<f4", (5,)), ("type_mask", "<u2"), ("target_system", "u1"),
                        ("target_component", "u1"), ("coordinate_frame", "u1"), ("crc", "<u2")])

    def __init__(self, frames: Sequence[SetpointFrames]) -> None:
        self.frames = list(frames)
        n = len(self.frames)
        template = np.zeros(n, dtype=self._LAYOUT)
        template["magic"] = 0xFD
        template["len"] = _SP_BODY.size
        msgid = int(_SP.id)
        template["msgid"] = (msgid & 0xFF, (msgid >> 8) & 0xFF, msgid >> 16)
        for k, f in enumerate(self.frames):
            template["sysid"][k], template["compid"][k] = f._src
            ts, tc, frame = f._target
            template["target_system"][k], template["target_component"][k] = ts, tc
            template["coordinate_frame"][k] = frame
        self._template = template
        # A payload ending in zero bytes is trimmed (MAVLink 2): only those rows go one by one.
        self._untrimmed = template["coordinate_frame"] != 0
        self._all_untrimmed = bool(self._untrimmed.all())  # the usual fleet: nothing to check per tick
        self._extra = int(_SP.crc_extra)
        assert self._LAYOUT.itemsize == _HEAD.size + _SP_BODY.size + _CRC.size

    def pack(self, rows: np.ndarray, seq: np.ndarray, time_boot_ms: np.ndarray, type_mask: int,
             position: np.ndarray, velocity: np.ndarray) -> list[bytes]:
        """Frames for vehicles ``rows`` ``(n,)``, with their ``seq`` and ``time_boot_ms`` ``(n,)`` and
        ``position``/``velocity`` ``(n, 3)`` (float32 on the wire, as pymavlink packs them)."""
        out = self._template[rows]
        out["seq"] = seq
        out["time_boot_ms"] = time_boot_ms
        out["position"] = position
        out["velocity"] = velocity
        out["type_mask"] = type_mask
        size = self._LAYOUT.itemsize
        crc = _mcrf4xx
        assert crc is not None  # callers check available()
        # The CRC runs over the frame after the magic byte, then over crc_extra: with crc_extra
        # put in the (little-endian) CRC field's first byte, that is one contiguous run.
        out["crc"] = self._extra
        data = out.tobytes()
        out["crc"] = [crc(data[i + 1:i + size - 1], 0xFFFF) for i in range(0, len(data), size)]
        data = out.tobytes()
        frames = [data[i:i + size] for i in range(0, len(data), size)]
        if self._all_untrimmed:
            return frames
        untrimmed = self._untrimmed[rows]
        if not untrimmed.all():
            for k in np.flatnonzero(~untrimmed).tolist():
                p, v = position[k].tolist(), velocity[k].tolist()
                frames[k] = self.frames[int(rows[k])].pack(int(seq[k]), int(time_boot_ms[k]), type_mask,
                                                           *p, *v)
        return frames


def decode_local_position(frame: bytes | bytearray | memoryview
                          ) -> tuple[int, int, tuple[int, float, float, float, float, float, float]] | None:
    """``(sysid, compid, (time_boot_ms, x, y, z, vx, vy, vz))`` of one unsigned MAVLink 2
    LOCAL_POSITION_NED frame, or None when it is anything else or its CRC is wrong
    (the caller then hands it to pymavlink, which counts the reason)."""
    n = len(frame)
    if n < 12 or frame[0] != 0xFD or frame[2] != 0:  # incompat flags: signed frames are not ours
        return None
    length = frame[1]
    if n != 12 + length or length > _LPN_BODY.size or (frame[7] | (frame[8] << 8) | (frame[9] << 16)) != _LPN.id:
        return None
    stop = 10 + length
    got = frame[stop] | (frame[stop + 1] << 8)
    if _mcrf4xx is None or got != _mcrf4xx(_LPN_EXTRA, _mcrf4xx(bytes(frame[1:stop]), 0xFFFF)):
        return None
    if length == _LPN_BODY.size:
        return frame[5], frame[6], _LPN_BODY.unpack_from(frame, 10)
    # MAVLink 2 trimmed trailing zeros (a zero vz, say): put them back.
    return frame[5], frame[6], _LPN_BODY.unpack(bytes(frame[10:stop]) + bytes(_LPN_BODY.size - length))
