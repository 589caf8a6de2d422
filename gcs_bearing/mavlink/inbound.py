"""A datagram from one vehicle's endpoint in, its genuine frames out (sans-IO).

:class:`Inbound` is the receiving half of a :class:`~gcs_bearing.mavlink.link.VehicleLink`.
It splits a UDP datagram into MAVLink frames and sorts each one:

- garbage, truncation, a wrong CRC: ``counters.bad_packets``;
- a valid frame of a message outside the dialect: ``counters.unknown_packets``;
- a valid frame from another system or component: ``counters.foreign_packets`` (and a
  vehicle HEARTBEAT among them is kept in :attr:`Inbound.foreign_heartbeats`);
- on a signed link, a frame without a valid signature: ``counters.unsigned_packets`` or
  ``counters.bad_signatures``, reported at the 1st, 10th, 100th, ... drop as
  :class:`~gcs_bearing.mavlink.events.SignatureRejected` in :attr:`Inbound.events`;
- a genuine frame from the vehicle: ``counters.received``, its sequence number into the
  link's :class:`~gcs_bearing.mavlink.quality.SequenceLoss`, and it counts for liveness.

Of the vehicle's genuine frames, those the link handles come back decoded. Unsigned, the
hot ones skip pymavlink: a LOCAL_POSITION_NED is decoded by the codec
(:func:`~gcs_bearing.mavlink.codec.decode_local_position`, returned as its fields tuple),
and a frame the link has no handler for is only CRC-checked on the raw bytes. A signed link
decodes everything with pymavlink, so every signature is checked.
"""

from __future__ import annotations

from collections.abc import Collection
from typing import TYPE_CHECKING, Any, Final

from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.mavlink import codec
from gcs_bearing.mavlink.codec import LocalPositionFields, check_frame, crc_extra, split_frames
from gcs_bearing.mavlink.events import Event, SignatureRejected
from gcs_bearing.mavlink.signing import rejection_kind

if TYPE_CHECKING:
    from gcs_bearing.mavlink.counters import LinkCounters
    from gcs_bearing.mavlink.quality import SequenceLoss

__all__ = ["Inbound"]

_REPORT_AT: Final = frozenset(10**k for k in range(19))
_LPN_ID: Final = mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED


class Inbound:
    """The frames of one vehicle, ``(sysid, compid)``, sorted out of its endpoint's datagrams."""

    __slots__ = (
        "_fast_position",
        "_handled",
        "_mav",
        "_skim",
        "compid",
        "counters",
        "events",
        "foreign_heartbeats",
        "heard",
        "quality",
        "signed",
        "sysid",
    )

    def __init__(
        self,
        mav: Any,
        sysid: int,
        compid: int,
        counters: LinkCounters,
        quality: SequenceLoss,
        *,
        handled: Collection[int],
        signed: bool,
    ) -> None:
        self._mav = mav  # the link's pymavlink codec (its signing state included)
        self.sysid = sysid
        self.compid = compid
        self.counters = counters
        self.quality = quality
        self.signed = signed
        self._handled = frozenset(handled)
        self._skim = not signed
        self._fast_position = not signed and codec.available()
        #: Genuine frames from the vehicle in the last datagram fed.
        self.heard = 0
        #: Vehicle HEARTBEATs from other system ids (the link reports each id once).
        self.foreign_heartbeats: list[Any] = []
        #: SignatureRejected reports, for the link to pass on.
        self.events: list[Event] = []

    def feed(self, data: bytes, now: float) -> list[Any]:
        """The vehicle's handled messages in ``data``, in order: pymavlink messages, and
        LOCAL_POSITION_NED fields tuples where the codec decoded one. :attr:`heard` counts
        every genuine frame of the vehicle in it (handled or not)."""
        self.heard = 0
        out: list[Any] = []
        if self._fast_position:
            # The hot case, PX4's position stream: one unsigned LOCAL_POSITION_NED alone in its
            # datagram. Anything else is None here and takes the general path.
            fields = codec.decode_local_position(data)
            if fields is not None:
                self._position(fields, now, out)
                return out
        bounds = split_frames(data)
        if bounds is None:
            self._irregular(data, now, out)
            return out
        # Whole frames tile the datagram (PX4 packs several in one).
        decode = self._mav.decode
        for start, stop, msgid in bounds:
            if self._skim and msgid not in self._handled:
                self._skim_frame(data, start, stop, msgid, now)
                continue
            if msgid == _LPN_ID and self._fast_position:
                fields = codec.decode_local_position(data[start:stop])
                if fields is not None:  # else pymavlink decodes it and counts what is wrong
                    self._position(fields, now, out)
                    continue
            try:
                msg = decode(bytearray(data[start:stop]))
            except mavlink2.MAVError as exc:  # CRC, signature, length: refused, counted
                self._refuse(data[start:stop], exc.message)
                continue
            except Exception:
                self.counters.bad_packets += 1
                continue
            self._message(msg, now, out)
        return out

    def _irregular(self, data: bytes, now: float, out: list[Any]) -> None:
        """Garbage, truncation, odd framing: pymavlink's robust parser sorts it out."""
        mav = self._mav
        try:
            msgs = mav.parse_buffer(data)
        except Exception:
            msgs = None
            self.counters.bad_packets += 1
        if mav.buf_index < len(mav.buf):
            # A datagram holds whole frames: a tail is a truncated frame, not the start of the
            # next datagram. Drop it so it cannot poison what follows.
            self.counters.bad_packets += 1
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
        mav.have_prefix_error = False
        for msg in msgs or ():
            self._message(msg, now, out)

    def _skim_frame(self, data: bytes, start: int, stop: int, msgid: int, now: float) -> None:
        """A frame nobody reads: checked (CRC, sender) and counted, never decoded."""
        counters = self.counters
        extra = crc_extra(msgid)
        if extra is None:
            counters.unknown_packets += 1
            return
        source = check_frame(data, start, stop, extra)
        if source is None:  # a CRC failure
            counters.bad_packets += 1
            return
        src, comp, seq = source
        if src != self.sysid or comp != self.compid:
            counters.foreign_packets += 1
            return
        self._genuine(seq, now)

    def _message(self, msg: Any, now: float, out: list[Any]) -> None:
        counters = self.counters
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self._refuse(msg.data, msg.reason)
            return
        if mtype.startswith("UNKNOWN_"):
            counters.unknown_packets += 1
            return
        src, comp, seq = msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq()
        if src != self.sysid or comp != self.compid:
            counters.foreign_packets += 1
            if mtype == "HEARTBEAT" and src != self.sysid:
                self.foreign_heartbeats.append(msg)
            return
        self._genuine(seq, now)
        out.append(msg)

    def _position(
        self, fields: tuple[int, int, int, LocalPositionFields], now: float, out: list[Any]
    ) -> None:
        sysid, compid, seq, values = fields
        if sysid != self.sysid or compid != self.compid:
            self.counters.foreign_packets += 1
            return
        self._genuine(seq, now)
        out.append(values)

    def _genuine(self, seq: int, now: float) -> None:
        self.counters.received += 1
        self.heard += 1
        self.quality.frame(seq, now)

    def _refuse(self, frame: bytes | bytearray, reason: str) -> None:
        kind = rejection_kind(frame, reason) if self.signed else None
        counters = self.counters
        if kind is None:
            counters.bad_packets += 1
            return
        if kind == "unsigned":
            counters.unsigned_packets += 1
            total = counters.unsigned_packets
        else:
            counters.bad_signatures += 1
            total = counters.bad_signatures
        if total in _REPORT_AT:
            self.events.append(SignatureRejected(kind, total))
