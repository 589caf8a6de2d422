"""MAVLink 2 framing by hand for the messages a fleet sends and reads thousands of times a second.

The coordinator and vehicle-sim both run through here, with pymavlink as the reference. At
300 vehicles × 50 Hz the coordinator's links encode 15 000 SET_POSITION_TARGET_LOCAL_NED
and decode 15 000 LOCAL_POSITION_NED a second, and vehicle-sim the reverse. pymavlink's
generic path builds a header object, packs field by field and runs a CRC object per frame
(~9 µs to encode, ~7 µs to decode here); the functions below do the same work with one
precompiled :class:`struct.Struct` each and the CRC-16/MCRF4XX of ``fastcrc`` (the function
pymavlink itself calls). Every message's id, field layout and ``crc_extra`` is read from
pymavlink's generated classes and the framing constants from its dialect module, so nothing
about the dialect is restated here.

What is here:

- :class:`SetpointFrames`, :class:`SetpointBatch`: SET_POSITION_TARGET_LOCAL_NED frames, one
  at a time and a whole tick's at once (the coordinator's setpoints);
- :class:`FastPacker`: any one message class packed from its wire-ordered values
  (vehicle-sim's telemetry streams);
- :func:`decode_local_position`, :func:`decode_setpoint`: one whole LOCAL_POSITION_NED or
  SET_POSITION_TARGET_LOCAL_NED datagram decoded, or None for pymavlink to sort out;
- :func:`split_frames`, :func:`crc_extra`, :func:`check_frame`: a datagram's frames (where,
  which message) and a raw frame's CRC and sender, for frames nobody needs decoded.

Only unsigned MAVLink 2 frames are packed or decoded here; a signed link goes through
pymavlink, which signs and checks signatures. ``tests/unit/test_codec.py`` checks every
function byte for byte against pymavlink.
"""

from __future__ import annotations

import collections
import struct
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, Final

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink2

_mcrf4xx: Callable[[bytes, int], int] | None
try:
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover - fastcrc is a dependency; pymavlink's own CRC otherwise
    _mcrf4xx = None

__all__ = [
    "FastPacker",
    "LocalPositionFields",
    "SetpointBatch",
    "SetpointFields",
    "SetpointFrames",
    "TimesyncFrames",
    "available",
    "check_frame",
    "crc_extra",
    "decode_local_position",
    "decode_setpoint",
    "split_frames",
]

_SP = mavlink2.MAVLink_set_position_target_local_ned_message
_LPN = mavlink2.MAVLink_local_position_ned_message
# "<IfffffffffffHBBB": time_boot_ms, x..yaw_rate, type_mask, target sys/comp, frame
_SP_BODY: Final[struct.Struct] = _SP.unpacker
_LPN_BODY: Final[struct.Struct] = _LPN.unpacker  # "<Iffffff": time_boot_ms, x, y, z, vx, vy, vz
_V1: Final[int] = mavlink2.PROTOCOL_MARKER_V1
_V2: Final[int] = mavlink2.PROTOCOL_MARKER_V2
_SIGNED: Final[int] = mavlink2.MAVLINK_IFLAG_SIGNED
_V1_OVERHEAD: Final[int] = mavlink2.HEADER_LEN_V1 + 2  # header and CRC around the payload
_V2_OVERHEAD: Final[int] = mavlink2.HEADER_LEN_V2 + 2
_V2_SIGNED_OVERHEAD: Final[int] = _V2_OVERHEAD + mavlink2.MAVLINK_SIGNATURE_BLOCK_LEN
# MAVLink 2 header: magic, len, incompat flags, compat flags, seq, sysid, compid, msgid (24 bit).
_HEAD: Final = struct.Struct("<BBBBBBBHB")
_CRC: Final = struct.Struct("<H")
_EXTRA_BYTE: Final = [bytes((k,)) for k in range(256)]
_LPN_EXTRA: Final = _EXTRA_BYTE[_LPN.crc_extra]  # the CRC runs on over crc_extra: chained

#: A LOCAL_POSITION_NED's values in wire order: ``(time_boot_ms, x, y, z, vx, vy, vz)``.
LocalPositionFields = tuple[int, float, float, float, float, float, float]


if TYPE_CHECKING:  # its fields are the dialect's, known when pymavlink is imported
    SetpointFields = Any
else:
    #: A decoded SET_POSITION_TARGET_LOCAL_NED: a namedtuple of pymavlink's field names in its
    #: wire order, read from the generated class (not restated here).
    SetpointFields = collections.namedtuple("SetpointFields", _SP.ordered_fieldnames)
_make_setpoint = SetpointFields._make


def _crc(data: bytes, extra: int) -> int:
    """CRC-16/MCRF4XX of ``data`` chained over ``crc_extra``, as MAVLink frames carry it."""
    if _mcrf4xx is not None:
        return _mcrf4xx(_EXTRA_BYTE[extra], _mcrf4xx(data, 0xFFFF))
    crc = mavlink2.x25crc(data)  # pragma: no cover - without fastcrc
    crc.accumulate(_EXTRA_BYTE[extra])  # pragma: no cover
    return int(crc.crc)  # pragma: no cover


def available() -> bool:
    """True when the fast CRC is there (without it the fast path is no faster; callers skip it)."""
    return _mcrf4xx is not None


# --------------------------------------------------------------------------- datagrams


def split_frames(data: bytes) -> list[tuple[int, int, int]] | None:
    """``(start, stop, msgid)`` of each frame if whole MAVLink frames tile ``data`` exactly,
    else None.

    MAVLink 2: 0xFD, len, incompat (only the signed bit known) -> 12 + len (+13 signed);
    MAVLink 1: 0xFE, len -> 8 + len. Anything else (garbage, truncation) is None, for
    pymavlink's robust byte parser. The frames' CRCs are not checked here.
    """
    n = len(data)
    off = 0
    out = []
    while off < n:
        if n - off < _V1_OVERHEAD:
            return None
        magic = data[off]
        if magic == _V2:
            flags = data[off + 2]
            if flags & ~_SIGNED:
                return None
            stop = off + data[off + 1] + (_V2_SIGNED_OVERHEAD if flags else _V2_OVERHEAD)
            if stop > n:
                return None
            msgid = data[off + 7] | (data[off + 8] << 8) | (data[off + 9] << 16)
        elif magic == _V1:
            stop = off + data[off + 1] + _V1_OVERHEAD
            if stop > n:
                return None
            msgid = data[off + 5]
        else:
            return None
        out.append((off, stop, msgid))
        off = stop
    return out if out else None


_CRC_EXTRAS: Final[dict[int, int]] = {
    int(msgid): int(cls.crc_extra) for msgid, cls in mavlink2.mavlink_map.items()
}

#: ``crc_extra(msgid)``: the dialect's ``crc_extra`` of message ``msgid``, None for an id
#: outside the dialect (a dict lookup: it runs for every frame a link only CRC-checks).
crc_extra: Final[Callable[[int], int | None]] = _CRC_EXTRAS.get


def check_frame(data: bytes, start: int, stop: int, extra: int) -> tuple[int, int, int] | None:
    """``(sysid, compid, seq)`` of the frame ``data[start:stop]`` (MAVLink 1 or 2, signed or
    not, as :func:`split_frames` found it) if it carries the right CRC for a message with
    ``crc_extra`` ``extra``, else None. A signature is not checked: that needs the key, and
    pymavlink."""
    v2 = data[start] == _V2
    end = stop - 13 if v2 and data[start + 2] & _SIGNED else stop
    got = data[end - 2] | (data[end - 1] << 8)
    crc = _mcrf4xx
    if crc is not None:
        if got != crc(_EXTRA_BYTE[extra], crc(data[start + 1 : end - 2], 0xFFFF)):
            return None
    elif got != _crc(data[start + 1 : end - 2], extra):  # pragma: no cover - without fastcrc
        return None
    if v2:
        return data[start + 5], data[start + 6], data[start + 4]
    return data[start + 3], data[start + 4], data[start + 2]


def from_others_only(data: bytes, sysid: int) -> bool:
    """True when ``data`` is whole MAVLink frames of known messages, each with the right CRC,
    none of them sent by ``sysid``: another system's genuine traffic. Anything else (garbage,
    a damaged frame, a frame naming ``sysid``) is False."""
    frames = split_frames(data)
    if frames is None:
        return False
    for start, stop, msgid in frames:
        extra = crc_extra(msgid)
        if extra is None:
            return False
        got = check_frame(data, start, stop, extra)
        if got is None or got[0] == sysid:
            return False
    return True


# --------------------------------------------------------------------------- packing


class FastPacker:
    """MAVLink 2 frames of one message class from its wire-ordered field values.

    Does exactly what pymavlink's ``MAVLink_message.pack`` does for an unsigned link (payload
    in wire order, trailing zero bytes dropped, CRC over crc_extra) without building a
    message object: ``pack(mav, *values)`` takes the sender and sequence number from
    pymavlink's ``MAVLink`` object ``mav`` and advances its ``seq``, as ``msg.pack(mav)``
    followed by the caller's increment would. Array fields take one value per element.
    """

    __slots__ = ("_crc_extra", "_payload", "msg_id")

    def __init__(self, message_class: type[Any]) -> None:
        self.msg_id: Final[int] = int(message_class.id)
        self._payload: Final = struct.Struct(message_class.unpacker.format)
        self._crc_extra: Final = _EXTRA_BYTE[message_class.crc_extra]

    @staticmethod
    def wire_order(message_class: type[Any]) -> list[str]:
        """Field names in the order :meth:`pack` takes them."""
        return list(message_class.ordered_fieldnames)

    def pack(self, mav: Any, *values: Any) -> bytes:
        payload = self._payload.pack(*values)
        n = len(payload)
        while n > 1 and payload[n - 1] == 0:  # MAVLink 2 drops trailing zeros (one byte stays)
            n -= 1
        msg_id = self.msg_id
        body = (
            _HEAD.pack(
                _V2,
                n,
                0,
                0,
                mav.seq,
                mav.srcSystem,
                mav.srcComponent,
                msg_id & 0xFFFF,
                msg_id >> 16,
            )
            + payload[:n]
        )
        if _mcrf4xx is not None:
            crc = _mcrf4xx(body[1:] + self._crc_extra, 0xFFFF)
        else:  # pragma: no cover - without fastcrc
            crc = _crc(body[1:], self._crc_extra[0])
        mav.seq = (mav.seq + 1) & 0xFF
        return body + _CRC.pack(crc)


class SetpointFrames:
    """SET_POSITION_TARGET_LOCAL_NED frames from one sender (``src_system``, ``src_component``)
    to one vehicle, as ``mavlink2.MAVLink(None, src_system, src_component)`` packs them.

    :meth:`pack` takes the sequence number (the caller keeps its own) and the fields;
    afx..yaw_rate are zero, the frame is ``coordinate_frame``.
    """

    __slots__ = ("_extra", "_msgid", "_src", "_target")

    def __init__(
        self,
        src_system: int,
        src_component: int,
        target_system: int,
        target_component: int,
        coordinate_frame: int,
    ) -> None:
        self._src = (int(src_system), int(src_component))
        self._target = (int(target_system), int(target_component), int(coordinate_frame))
        self._extra = int(_SP.crc_extra)
        self._msgid = int(_SP.id)

    def pack(
        self,
        seq: int,
        time_boot_ms: int,
        type_mask: int,
        x: float,
        y: float,
        z: float,
        vx: float,
        vy: float,
        vz: float,
    ) -> bytes:
        ts, tc, frame = self._target
        body = _SP_BODY.pack(
            time_boot_ms, x, y, z, vx, vy, vz, 0.0, 0.0, 0.0, 0.0, 0.0, type_mask, ts, tc, frame
        )
        # MAVLink 2 drops trailing zero bytes of the payload (at least one byte stays).
        end = len(body)
        while end > 1 and body[end - 1] == 0:
            end -= 1
        body = body[:end]
        msgid = self._msgid
        head = _HEAD.pack(
            _V2, end, 0, 0, seq, self._src[0], self._src[1], msgid & 0xFFFF, msgid >> 16
        )
        frame_bytes = head + body
        return bytes(frame_bytes + _CRC.pack(_crc(frame_bytes[1:], self._extra)))


class TimesyncFrames:
    """TIMESYNC frames from one sender with MAVLink 2's extension fields ``target_system`` and
    ``target_component`` set (pymavlink's generated dialect predates them, so its packer
    cannot). The first 16 payload bytes are pymavlink's (``tc1``, ``ts1``); the two target
    bytes follow, and a receiver that does not know them ignores them.
    """

    __slots__ = ("_src",)

    _BODY: Final = struct.Struct("<qqBB")
    _EXTRA: Final = int(mavlink2.MAVLink_timesync_message.crc_extra)
    _ID: Final = int(mavlink2.MAVLink_timesync_message.id)

    def __init__(self, src_system: int, src_component: int) -> None:
        self._src = (int(src_system), int(src_component))

    def pack(
        self, seq: int, tc1: int, ts1: int, target_system: int, target_component: int
    ) -> bytes:
        body = self._BODY.pack(tc1, ts1, target_system, target_component)
        end = len(body)
        while end > 1 and body[end - 1] == 0:  # trailing zeros dropped, as MAVLink 2 does
            end -= 1
        msgid = self._ID
        head = _HEAD.pack(
            _V2, end, 0, 0, seq, self._src[0], self._src[1], msgid & 0xFFFF, msgid >> 16
        )
        frame = head + body[:end]
        return bytes(frame + _CRC.pack(_crc(frame[1:], self._EXTRA)))


class SetpointBatch:
    """The frames of many :class:`SetpointFrames` at once: a tick's setpoints packed by one
    numpy assignment per field instead of three struct packs per vehicle (the CRC stays one
    fastcrc call per frame: a column-wise numpy CRC measured 4x slower at 300 frames).

    Built once for a fleet (``frames[k]`` is vehicle k's sender and target);
    :meth:`pack` takes the rows to send this tick and returns their frames, equal byte for
    byte to ``frames[k].pack(...)``.
    """

    _LAYOUT = np.dtype(
        [
            ("magic", "u1"),
            ("len", "u1"),
            ("incompat", "u1"),
            ("compat", "u1"),
            ("seq", "u1"),
            ("sysid", "u1"),
            ("compid", "u1"),
            ("msgid", "u1", (3,)),
            ("time_boot_ms", "<u4"),
            ("position", "<f4", (3,)),
            ("velocity", "<f4", (3,)),
            ("rest", "<f4", (5,)),
            ("type_mask", "<u2"),
            ("target_system", "u1"),
            ("target_component", "u1"),
            ("coordinate_frame", "u1"),
            ("crc", "<u2"),
        ]
    )

    def __init__(self, frames: Sequence[SetpointFrames]) -> None:
        self.frames = list(frames)
        n = len(self.frames)
        template = np.zeros(n, dtype=self._LAYOUT)
        template["magic"] = _V2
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
        self._all_untrimmed = bool(self._untrimmed.all())  # the usual fleet: nothing to check
        self._extra = int(_SP.crc_extra)
        assert self._LAYOUT.itemsize == _HEAD.size + _SP_BODY.size + _CRC.size

    def pack(
        self,
        rows: NDArray[np.intp],
        seq: NDArray[Any],
        time_boot_ms: NDArray[Any],
        type_mask: int,
        position: NDArray[Any],
        velocity: NDArray[Any],
    ) -> list[bytes]:
        """Frames for vehicles ``rows`` ``(n,)``, with their ``seq`` and ``time_boot_ms``
        ``(n,)`` and ``position``/``velocity`` ``(n, 3)`` (float32 on the wire, as pymavlink
        packs them)."""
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
        out["crc"] = [crc(data[i + 1 : i + size - 1], 0xFFFF) for i in range(0, len(data), size)]
        data = out.tobytes()
        frames = [data[i : i + size] for i in range(0, len(data), size)]
        if self._all_untrimmed:
            return frames
        untrimmed = self._untrimmed[rows]
        if not untrimmed.all():
            for k in np.flatnonzero(~untrimmed).tolist():
                p, v = position[k].tolist(), velocity[k].tolist()
                frames[k] = self.frames[int(rows[k])].pack(
                    int(seq[k]), int(time_boot_ms[k]), type_mask, *p, *v
                )
        return frames


# --------------------------------------------------------------------------- decoding


def decode_local_position(
    frame: bytes | bytearray | memoryview,
) -> tuple[int, int, int, LocalPositionFields] | None:
    """``(sysid, compid, seq, (time_boot_ms, x, y, z, vx, vy, vz))`` of one unsigned MAVLink 2
    LOCAL_POSITION_NED frame, or None when it is anything else or its CRC is wrong
    (the caller then hands it to pymavlink, which counts the reason)."""
    n = len(frame)
    if n < 12 or frame[0] != _V2 or frame[2] != 0:  # incompat flags: signed frames are not ours
        return None
    length = frame[1]
    if (
        n != 12 + length
        or length > _LPN_BODY.size
        or (frame[7] | (frame[8] << 8) | (frame[9] << 16)) != _LPN.id
    ):
        return None
    stop = 10 + length
    got = frame[stop] | (frame[stop + 1] << 8)
    if _mcrf4xx is None or got != _mcrf4xx(_LPN_EXTRA, _mcrf4xx(bytes(frame[1:stop]), 0xFFFF)):
        return None
    if length == _LPN_BODY.size:
        return frame[5], frame[6], frame[4], _LPN_BODY.unpack_from(frame, 10)
    # MAVLink 2 trimmed trailing zeros (a zero vz, say): put them back.
    values = _LPN_BODY.unpack(bytes(frame[10:stop]) + bytes(_LPN_BODY.size - length))
    return frame[5], frame[6], frame[4], values


_SP_MSGID: Final = bytes((_SP.id & 0xFF, (_SP.id >> 8) & 0xFF, _SP.id >> 16))
_SP_CRC_EXTRA: Final = _EXTRA_BYTE[_SP.crc_extra]


def decode_setpoint(data: bytes) -> SetpointFields | None:
    """``data`` if it is exactly one unsigned MAVLink 2 SET_POSITION_TARGET_LOCAL_NED frame
    with a good CRC, decoded as pymavlink decodes it (a zero-trimmed payload padded back);
    else None, and the caller hands the datagram to pymavlink's parser, which sorts out and
    counts whatever else it is. An offboard client streams one of these per vehicle per
    tick, so they skip the byte-at-a-time parser."""
    if _mcrf4xx is None or len(data) < 13 or data[0] != _V2 or data[2] != 0:
        return None
    n = data[1]
    if len(data) != 12 + n or n > _SP_BODY.size or data[7:10] != _SP_MSGID:
        return None
    if _mcrf4xx(data[1 : 10 + n] + _SP_CRC_EXTRA, 0xFFFF) != data[10 + n] | (data[11 + n] << 8):
        return None
    payload = data[10 : 10 + n]
    if n < _SP_BODY.size:
        payload += bytes(_SP_BODY.size - n)
    return _make_setpoint(_SP_BODY.unpack(payload))
