"""A sans-IO MAVLink session with one vehicle.

Datagrams and the time go in, datagrams and events come out; nothing here
touches a socket or reads a monotonic clock (h11 / aioquic style). The
transport (``gcs_bearing.mavlink.transport``) feeds whole UDP datagrams to
:meth:`VehicleLink.receive_datagram`, calls :meth:`VehicleLink.poll` when
:meth:`VehicleLink.next_timer` is due, and sends what
:meth:`VehicleLink.datagrams_to_send` returns.

The codec is pymavlink's generated MAVLink 2 dialect (``common``), used only for
``parse_buffer`` on whole datagrams and ``pack``; pymavlink picks up ``fastcrc``
for the X.25 checksum by itself (see :data:`FAST_CRC`). The hot frames of an unsigned
link (setpoints out, positions in) and the CRC of frames it has no handler for are
framed by hand in ``gcs_bearing.mavlink.codec``. What the vehicle's modes and
command answers mean comes from its autopilot personality
(``gcs_bearing.mavlink.autopilots``, chosen by its HEARTBEAT; PX4 until one is heard).
The link reports :mod:`gcs_bearing.mavlink.events`.

What the session does:

- sends a GCS HEARTBEAT (type GCS, autopilot INVALID) every ``heartbeat_period``;
- on the first HEARTBEAT from ``(sysid, target_compid)`` emits :class:`Connected`
  and asks for LOCAL_POSITION_NED at ``position_rate_hz`` with
  MAV_CMD_SET_MESSAGE_INTERVAL (asked again after every :class:`LinkRestored`), then,
  one request at a time, turns off each stream in ``quiet_streams`` (interval -1:
  telemetry nobody reads costs both ends a datagram each);
- once connected, every ``timesync_period`` s asks TIMESYNC (tc1 = 0, ts1 = our clock in ns) and keeps
  the median of the last :data:`ROUND_TRIP_SAMPLES` round trips of the answers that echo
  one of its own recent requests, as :attr:`VehicleLink.round_trip` (s; the coordinator's
  latency predictor uses half of it); the vehicle's own TIMESYNC requests are answered;
- liveness comes from any valid message of that vehicle: :class:`LinkLost` after
  ``link_timeout`` s of silence, :class:`LinkRestored` when it speaks again;
- COMMAND_LONG is re-sent every ``command_timeout`` s (``confirmation``
  incremented) until its COMMAND_ACK or ``command_attempts`` sends, then
  :class:`CommandFailed` with result ``TIMEOUT``;
- messages from another sysid or component are counted in
  ``counters.foreign_packets`` and change nothing; a vehicle HEARTBEAT from
  another sysid yields :class:`WrongSysid` once per sysid;
- datagrams that do not parse are counted in ``counters.bad_packets``; nothing
  a peer sends makes this class raise;
- with a signing key (``gcs_bearing.mavlink.signing``) every frame sent is signed and
  every frame received must carry a valid signature: unsigned frames are dropped
  into ``counters.unsigned_packets``, wrongly signed ones (wrong key, replayed or
  stale timestamp) into ``counters.bad_signatures``; neither proves the vehicle
  alive. The key never appears in a repr or message.

Setpoints are NED; the mission's ENU is converted by ``gcs_bearing.mavlink.frames``
before it reaches this module.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.fleet.safety import SequenceLoss
from gcs_bearing.fleet.telemetry import TelemetryTable
from gcs_bearing.mavlink import autopilots
from gcs_bearing.mavlink import codec as fastpath
from gcs_bearing.mavlink.autopilots import AckOutcome, Autopilot
from gcs_bearing.mavlink.codec import LocalPositionFields, check_frame, crc_extra, split_frames
from gcs_bearing.mavlink.events import (
    RESULT_TIMEOUT,
    CommandAccepted,
    CommandFailed,
    Connected,
    Event,
    LinkLost,
    LinkRestored,
    LocalPosition,
    PositionReceived,
    Rebooted,
    SignatureRejected,
    StatusChanged,
    StatusText,
    VehicleStatus,
    WrongSysid,
)
from gcs_bearing.mavlink.signing import (
    SignatureClock,
    SigningError,
    SigningKey,
    harden,
    rejection_kind,
)

__all__ = [
    "FAST_CRC",
    "MAV_FRAME_LOCAL_NED",
    "TYPE_MASK_POSITION",
    "TYPE_MASK_VELOCITY",
    "UNREAD_STREAMS",
    "FleetSetpoints",
    "LinkConfigError",
    "LinkCounters",
    "NonFiniteSetpoint",
    "VehicleLink",
    "command_name",
    "result_name",
]

#: True when pymavlink found ``fastcrc`` (the one native speed-up of the codec).
FAST_CRC: Final[bool] = mavlink2.x25crc is mavlink2._x25crc_fast

MAV_FRAME_LOCAL_NED: Final = 1
MAV_TYPE_GCS: Final = 6
MAV_AUTOPILOT_INVALID: Final = 8
MAV_STATE_ACTIVE: Final = 4
MAV_MODE_FLAG_SAFETY_ARMED: Final = 128
MSG_ID_LOCAL_POSITION_NED: Final = 32

# POSITION_TARGET_TYPEMASK bits: 1 2 4 ignore x y z, 8 16 32 ignore vx vy vz,
# 64 128 256 ignore afx afy afz, 1024 ignore yaw, 2048 ignore yaw rate.
_IGNORE_POS: Final = 0x007
_IGNORE_VEL: Final = 0x038
_IGNORE_ACC: Final = 0x1C0
_IGNORE_YAW: Final = 0x400
_IGNORE_YAW_RATE: Final = 0x800
#: Velocity-only setpoint: position, acceleration, yaw and yaw rate ignored (0xDC7).
TYPE_MASK_VELOCITY: Final = _IGNORE_POS | _IGNORE_ACC | _IGNORE_YAW | _IGNORE_YAW_RATE
#: Position-only setpoint: velocity, acceleration, yaw and yaw rate ignored (0xDF8).
TYPE_MASK_POSITION: Final = _IGNORE_VEL | _IGNORE_ACC | _IGNORE_YAW | _IGNORE_YAW_RATE


def command_name(command: int) -> str:
    """``MAV_CMD_…`` name of a command id (``MAV_CMD_<n>`` when unknown)."""
    entry = mavlink2.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD_{command}"


def result_name(result: int) -> str:
    """``MAV_RESULT`` name without its prefix (``TIMEOUT`` for :data:`RESULT_TIMEOUT`)."""
    if result == RESULT_TIMEOUT:
        return "TIMEOUT"
    entry = mavlink2.enums["MAV_RESULT"].get(result)
    if entry is None:
        return f"RESULT_{result}"
    return str(entry.name).removeprefix("MAV_RESULT_")


# --------------------------------------------------------------------------- counters


@dataclass(slots=True)
class LinkCounters:
    """Traffic statistics of one link (mutable, read freely)."""

    received: int = 0  # valid messages from this vehicle (sysid, component)
    sent: int = 0  # datagrams queued for sending
    bad_packets: int = 0  # CRC failures, garbage, truncated frames
    foreign_packets: int = 0  # valid messages from another sysid or component
    unknown_packets: int = 0  # valid framing but a message id outside the dialect
    unsigned_packets: int = 0  # signing on: a frame without a signature, dropped
    bad_signatures: int = 0  # signing on: wrong key, replayed or stale timestamp, dropped
    invalid_values: int = (
        0  # genuine frames with values no vehicle means (NaN/inf position), dropped
    )
    setpoints_sent: int = 0
    commands_sent: int = 0  # COMMAND_LONG datagrams, retries included

    @property
    def refused(self) -> int:
        """Frames that changed nothing because they were not valid MAVLink from a key holder."""
        return (
            self.bad_packets
            + self.unknown_packets
            + self.unsigned_packets
            + self.bad_signatures
            + self.invalid_values
        )


class NonFiniteSetpoint(ValueError):
    """A setpoint with a NaN or infinite component; nothing was sent."""


class LinkConfigError(ValueError):
    """A VehicleLink constructed with values MAVLink cannot carry."""


# --------------------------------------------------------------------------- session


_REPORT_AT = frozenset(10**k for k in range(19))
#: TIMESYNC round trips kept for :attr:`VehicleLink.round_trip` (their median).
ROUND_TRIP_SAMPLES: Final = 5
_MSG_IDS = {cls.msgname: msgid for msgid, cls in mavlink2.mavlink_map.items()}
_LPN_ID = mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED
#: PX4 streams at 10 Hz that the coordinator never reads (its handlers: HEARTBEAT,
#: LOCAL_POSITION_NED, COMMAND_ACK, EXTENDED_SYS_STATE, STATUSTEXT); pass as ``quiet_streams``.
UNREAD_STREAMS: Final = (
    mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
)
_F32_MAX: Final = float(np.finfo(np.float32).max)


@dataclass(slots=True)
class _Pending:
    command: int
    params: tuple[float, ...]
    attempts: int  # sends so far
    deadline: float  # resend (or fail) at this time
    in_progress: bool = False


class VehicleLink:
    """The MAVLink session between this GCS and one vehicle (sans-IO)."""

    # Slots: a fleet tick reads a dozen of these per link, and 45 attributes are past what
    # CPython's shared-key instance dicts hold, so each link would carry a 1.6 kB hash table.
    __slots__ = (
        "_autopilot",
        "_connected",
        "_dispatch",
        "_epoch",
        "_events",
        "_ever_connected",
        "_fast_position",
        "_fast_setpoint",
        "_handled_ids",
        "_heartbeat",
        "_heartbeat_due",
        "_landed_state",
        "_lost",
        "_mav",
        "_now",
        "_out",
        "_pending",
        "_pos",
        "_quiet_queue",
        "_round_trip",
        "_round_trips",
        "_row",
        "_row_write",
        "_seq_at",
        "_seqs",
        "_setpoint",
        "_skim_unhandled",
        "_status",
        "_table",
        "_text_chunks",
        "_timesync_asked",
        "_timesync_due",
        "_wrong_sysids",
        "agent_id",
        "command_attempts",
        "command_timeout",
        "counters",
        "gcs_compid",
        "gcs_sysid",
        "heartbeat_period",
        "last_heard",
        "link_timeout",
        "phase",
        "position_events",
        "position_rate_hz",
        "quality",
        "quiet_streams",
        "signed",
        "signing_clock",
        "sysid",
        "target_compid",
        "timesync_period",
    )

    def __init__(
        self,
        agent_id: int,
        sysid: int,
        *,
        gcs_sysid: int = 255,
        gcs_compid: int = 190,
        target_compid: int = 1,
        link_timeout: float = 1.0,
        position_rate_hz: float = 50.0,
        heartbeat_period: float = 1.0,
        command_timeout: float = 0.5,
        command_attempts: int = 4,
        signing_key: bytes | SigningKey | None = None,
        allow_unsigned: bool = False,
        signing_clock: SignatureClock | None = None,
        signing_link_id: int = 0,
        quiet_streams: Sequence[int] = (),
        timesync_period: float = 1.0,
        position_events: bool = True,
        phase: float = 0.0,
    ) -> None:
        """``phase`` in [0, 1): where in each period this link's periodic traffic falls
        (heartbeats, timesync requests). A fleet spreads its links over the period (the
        daemon puts them in ``coordinator.PERIODIC_GROUPS`` phase groups): 300 links on one
        grid would send 600 datagrams in one burst every second, holding the event loop
        ~15-20 ms."""
        for name, value in (("sysid", sysid), ("gcs_sysid", gcs_sysid)):
            if not 1 <= value <= 255:
                raise LinkConfigError(f"vehicle {agent_id}: {name} {value} is outside 1..255")
        for name, value in (("gcs_compid", gcs_compid), ("target_compid", target_compid)):
            if not 0 <= value <= 255:
                raise LinkConfigError(f"vehicle {agent_id}: {name} {value} is outside 0..255")
        for name, fvalue in (
            ("link_timeout", link_timeout),
            ("position_rate_hz", position_rate_hz),
            ("heartbeat_period", heartbeat_period),
            ("command_timeout", command_timeout),
            ("timesync_period", timesync_period),
        ):
            if not (math.isfinite(fvalue) and fvalue > 0):
                raise LinkConfigError(
                    f"vehicle {agent_id}: {name} must be a positive number, got {fvalue}"
                )
        if command_attempts < 1:
            raise LinkConfigError(f"vehicle {agent_id}: command_attempts must be at least 1")
        if not 0.0 <= phase < 1.0:
            raise LinkConfigError(f"vehicle {agent_id}: phase must be in [0, 1), got {phase}")
        secret = signing_key.secret if isinstance(signing_key, SigningKey) else signing_key
        if secret is not None and len(secret) != 32:
            raise LinkConfigError(
                f"vehicle {agent_id}: a MAVLink 2 signing key has 32 bytes, got {len(secret)}"
            )
        if not 0 <= signing_link_id <= 255:
            raise LinkConfigError(
                f"vehicle {agent_id}: signing_link_id {signing_link_id} is outside 0..255"
            )

        self.agent_id: Final = agent_id
        self.sysid: Final = sysid
        self.gcs_sysid: Final = gcs_sysid
        self.gcs_compid: Final = gcs_compid
        self.target_compid: Final = target_compid
        self.link_timeout: Final = link_timeout
        self.position_rate_hz: Final = position_rate_hz
        self.heartbeat_period: Final = heartbeat_period
        self.command_timeout: Final = command_timeout
        self.command_attempts: Final = command_attempts
        self.timesync_period: Final = timesync_period
        self.phase: Final = float(phase)

        mav = mavlink2.MAVLink(None, srcSystem=gcs_sysid, srcComponent=gcs_compid)
        mav.robust_parsing = True  # garbage becomes BAD_DATA instead of an exception
        self._mav = mav
        # The MAVLink seq of our next frame: ``_seqs[_seq_at]``. Ours, not pymavlink's ``mav.seq``
        # (set from it before each pack), and kept in a byte array that a FleetSetpoints over
        # this link shares with its other links: a tick's batch reads and advances them all in
        # one numpy operation, and touches no link to do it.
        self._seqs = bytearray(1)
        self._seq_at = 0
        self._now: float | None = None  # the latest `now` any call passed
        self.signing_clock: SignatureClock | None = None
        self.signed: Final = secret is not None
        if secret is not None:
            try:
                harden(mav, secret, link_id=signing_link_id, allow_unsigned=allow_unsigned)
                # MAVLink 2 signing time: 10 µs units since 2015-01-01 (wall clock by definition),
                # kept monotonic (and, with a store, across restarts) by the clock.
                clock = (
                    signing_clock
                    if signing_clock is not None
                    else SignatureClock(None, wall_time=time.time())
                )
                clock.attach(mav)
            except SigningError as exc:
                raise LinkConfigError(f"vehicle {agent_id}: {exc}") from None
            self.signing_clock = clock

        self._table: TelemetryTable | None = None  # attach(): where the tick reads this link from
        self._row = 0
        self._row_write: Callable[..., None] | None = None  # the table's writer for our row
        self._pos: LocalPosition | None = None
        self._status: VehicleStatus | None = None
        self._connected = False
        self.last_heard: float | None = None
        self.counters = LinkCounters()
        # Fraction of this vehicle's frames arriving, from MAVLink seq (safety.py; README Failsafes).
        self.quality = SequenceLoss()

        self._out: list[bytes] = []
        self._events: list[Event] = []
        self._epoch: float | None = None  # first `now` seen: our time_boot_ms origin
        self._heartbeat_due: float | None = None
        self._timesync_due: float | None = None
        self._timesync_asked: dict[int, float] = {}  # ts1 (ns) -> when we asked
        self._round_trips: list[float] = []
        #: Median of the latest TIMESYNC round trips, s (None until one is answered).
        self._round_trip: float | None = None
        self._ever_connected = False
        self._lost = False
        # Until the vehicle's HEARTBEAT names its flight stack, a PX4 is assumed.
        self._autopilot: Autopilot = autopilots.DEFAULT
        self._landed_state: int | None = None
        self._pending: dict[int, _Pending] = {}
        self._wrong_sysids: set[int] = set()
        self._text_chunks: dict[int, tuple[int, list[str]]] = {}
        self._dispatch: dict[str, Callable[[Any, float], None]] = {
            "HEARTBEAT": self._handle_message_HEARTBEAT,
            "LOCAL_POSITION_NED": self._handle_message_LOCAL_POSITION_NED,
            "COMMAND_ACK": self._handle_message_COMMAND_ACK,
            "EXTENDED_SYS_STATE": self._handle_message_EXTENDED_SYS_STATE,
            "STATUSTEXT": self._handle_message_STATUSTEXT,
            "TIMESYNC": self._handle_message_TIMESYNC,
        }
        self._handled_ids = frozenset(_MSG_IDS[name] for name in self._dispatch)
        # Without signing, frames we do not handle are only CRC-checked (see receive_datagram).
        self._skim_unhandled = signing_key is None
        # Prebuilt, reused message objects for the setpoint hot path.
        self._setpoint = mavlink2.MAVLink_set_position_target_local_ned_message(
            0,
            sysid,
            target_compid,
            MAV_FRAME_LOCAL_NED,
            TYPE_MASK_VELOCITY,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        )
        # Unsigned: the two hot messages skip the generic codec (gcs_bearing.mavlink.codec, checked
        # byte for byte against pymavlink in tests/unit/test_codec.py); signed links use pymavlink.
        fast = self._skim_unhandled and not self.signed and fastpath.available()
        self._fast_setpoint = (
            fastpath.SetpointFrames(
                gcs_sysid, gcs_compid, sysid, target_compid, MAV_FRAME_LOCAL_NED
            )
            if fast
            else None
        )
        self._fast_position = fast
        self.quiet_streams: Final = tuple(int(m) for m in quiet_streams)
        # An owner that reads ``position`` each tick (the daemon) needs no event per sample.
        self.position_events = bool(position_events)
        self._quiet_queue: list[int] = []  # streams still to turn off, one request at a time
        self._heartbeat = mavlink2.MAVLink_heartbeat_message(
            MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE, 3
        )
        self._send(self._heartbeat)  # a GCS heartbeat from construction on

    # ------------------------------------------------------------------ state (and its table row)

    @property
    def position(self) -> LocalPosition | None:
        """The latest LOCAL_POSITION_NED (latest wins; None until one arrives)."""
        return self._pos

    @position.setter
    def position(self, pos: LocalPosition | None) -> None:
        self._pos = pos
        if self._table is not None:
            self._write_position()

    @property
    def status(self) -> VehicleStatus | None:
        """What the latest HEARTBEAT (and EXTENDED_SYS_STATE) said."""
        return self._status

    @status.setter
    def status(self, status: VehicleStatus | None) -> None:
        self._status = status
        if self._table is not None:
            self._write_status()

    @property
    def connected(self) -> bool:
        """Heard from since the last silence longer than ``link_timeout``."""
        return self._connected

    @connected.setter
    def connected(self, value: bool) -> None:
        self._connected = bool(value)
        if self._table is not None:
            self._table.connected[self._row] = self._connected

    @property
    def round_trip(self) -> float | None:
        """Median TIMESYNC round trip (s), None until one was measured."""
        return self._round_trip

    @round_trip.setter
    def round_trip(self, value: float | None) -> None:
        self._round_trip = value
        if self._table is not None:
            self._table.round_trip[self._row] = math.nan if value is None else value

    def attach(self, table: TelemetryTable, row: int) -> None:
        """Keep row ``row`` of ``table`` equal to this link's state from now on (telemetry.py)."""
        if not 0 <= row < len(table):
            raise IndexError(
                f"vehicle {self.agent_id}: row {row} is outside a table of {len(table)}"
            )
        self._table, self._row = table, int(row)
        self._row_write = table.row_writer(int(row))
        self._write_position()
        self._write_status()
        table.connected[row] = self._connected
        table.round_trip[row] = math.nan if self._round_trip is None else self._round_trip
        self._note_quality()

    def _write_position(self) -> None:
        table, pos = self._table, self._pos
        assert table is not None
        if pos is None:
            table.state[self._row, :7] = math.nan
        else:
            (x, y, z), (vx, vy, vz) = pos.position_ned, pos.velocity_ned
            table.state[self._row, :7] = (x, y, z, vx, vy, vz, pos.received_at)

    def _write_status(self) -> None:
        table, st, row = self._table, self._status, self._row
        assert table is not None
        table.mode[row] = None if st is None else st.mode
        table.armed[row] = None if st is None else st.armed
        table.landed[row] = None if st is None or st.landed_state is None else st.landed_state == 1
        table.offboard[row] = st is not None and st.mode == "OFFBOARD"
        table.disarmed[row] = st is not None and st.armed is False

    def _note_quality(self) -> None:
        table = self._table
        assert table is not None
        fraction = self.quality.fraction()
        table.quality[self._row] = math.nan if fraction is None else fraction

    def __repr__(self) -> str:
        return (
            f"VehicleLink(agent_id={self.agent_id}, sysid={self.sysid}, connected={self.connected}, "
            f"signed={self.signed})"
        )

    # ------------------------------------------------------------------ I/O side

    def receive_datagram(self, data: bytes, now: float) -> list[Event]:
        """Feed one whole UDP datagram received at ``now``; returns the events it caused."""
        self._now = now
        if self._epoch is None:
            self._clock(now)
        if self._fast_position:
            # The hot case, PX4's 50 Hz position stream: one unsigned LOCAL_POSITION_NED alone in
            # its datagram, decoded without the frame list. Anything else (other messages, several
            # frames, a bad CRC, a signed frame) is None here and takes the general path, which
            # counts what is wrong.
            fields = fastpath.decode_local_position(data)
            if fields is not None:
                self._accept_position(fields, now)
                return self._take_events()
        bounds = split_frames(data)
        if bounds is None:
            self._receive_irregular(data, now)
        else:
            # The common case: whole frames tile the datagram (PX4 packs several per
            # datagram). Frames we have a handler for are decoded by the codec; the rest
            # only need to be proven genuine (CRC) to count for liveness, so the codec's
            # CRC is checked on the raw bytes and no message object is built. A signed
            # link decodes everything, so signatures are always checked.
            decode = self._mav.decode
            skim = self._skim_unhandled
            handled = self._handled_ids
            for start, stop, msgid in bounds:
                if skim and msgid not in handled:
                    self._skim(data, start, stop, msgid, now)
                    continue
                if msgid == _LPN_ID and self._fast_position:
                    fields = fastpath.decode_local_position(data[start:stop])
                    if fields is not None:  # else pymavlink decodes it and counts what is wrong
                        self._accept_position(fields, now)
                        continue
                try:
                    msg = decode(bytearray(data[start:stop]))
                except mavlink2.MAVError as exc:  # CRC, signature, length: refused, counted
                    self._refuse(data[start:stop], exc.message)
                    continue
                except Exception:
                    self.counters.bad_packets += 1
                    continue
                self._accept(msg, now)
        return self._take_events()

    def _receive_irregular(self, data: bytes, now: float) -> None:
        """Garbage, truncation, odd framing: the codec's robust parser sorts it out."""
        mav = self._mav
        try:
            msgs = mav.parse_buffer(data)
        except Exception:
            msgs = None
            self.counters.bad_packets += 1
        if mav.buf_index < len(mav.buf):
            # A datagram holds whole frames: a tail is a truncated frame, not the start
            # of the next datagram. Drop it so it cannot poison what follows.
            self.counters.bad_packets += 1
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
        mav.have_prefix_error = False
        for msg in msgs or ():
            self._accept(msg, now)

    def _skim(self, data: bytes, start: int, stop: int, msgid: int, now: float) -> None:
        """Account for a frame we have no handler for, after checking its CRC."""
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
        if src != self.sysid or comp != self.target_compid:
            counters.foreign_packets += 1
            return
        counters.received += 1
        self.last_heard = now
        if self._lost:
            self._restore(now)
        self.quality.frame(seq, now)
        if self._table is not None:
            self._note_quality()

    def _accept(self, msg: Any, now: float) -> None:
        """Route one decoded message: count it, check who sent it, dispatch it."""
        counters = self.counters
        mtype = msg._type
        if mtype == "BAD_DATA":
            self._refuse(msg.data, msg.reason)
            return
        if mtype.startswith("UNKNOWN_"):
            counters.unknown_packets += 1
            return
        header = msg._header
        if header.srcSystem != self.sysid or header.srcComponent != self.target_compid:
            counters.foreign_packets += 1
            if mtype == "HEARTBEAT" and header.srcSystem != self.sysid:
                self._foreign_heartbeat(msg)
            return
        counters.received += 1
        self.last_heard = now
        if self._lost:
            self._restore(now)
        self.quality.frame(header.seq, now)
        if self._table is not None:
            self._note_quality()
        handler = self._dispatch.get(mtype)
        if handler is not None:
            handler(msg, now)

    def _accept_position(
        self, fields: tuple[int, int, int, LocalPositionFields], now: float
    ) -> None:
        """:meth:`_accept` for a LOCAL_POSITION_NED the fast path decoded."""
        sysid, compid, seq, values = fields
        if sysid != self.sysid or compid != self.target_compid:
            self.counters.foreign_packets += 1
            return
        self.counters.received += 1
        self.last_heard = now
        if self._lost:
            self._restore(now)
        self.quality.frame(seq, now)  # its fraction goes to the table with the position (_position)
        self._position(*values, now)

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
            self._events.append(SignatureRejected(kind, total))

    def poll(self, now: float) -> list[Event]:
        """Run what is due at ``now``: heartbeat, command retries and timeouts, liveness."""
        self._clock(now)
        if self._heartbeat_due is not None and now >= self._heartbeat_due:
            self._send(self._heartbeat)
            # Stay on the 1 Hz grid but never queue a burst after a long pause.
            self._heartbeat_due = max(self._heartbeat_due + self.heartbeat_period, now)
        if self._timesync_due is not None and now >= self._timesync_due:
            self._ask_timesync(now)
        if self._pending:
            for pending in list(self._pending.values()):
                if now >= pending.deadline:
                    self._retry(pending, now)
        if self.connected and self.last_heard is not None:
            silent = now - self.last_heard
            if silent >= self.link_timeout:
                self.connected = False
                self._lost = True
                self._events.append(LinkLost(silent))
        return self._take_events()

    def datagrams_to_send(self) -> list[bytes]:
        """Drain the datagrams queued since the last call (one MAVLink frame each)."""
        out = self._out
        self._out = []
        return out

    def close(self) -> None:
        """End of the session: store the exact next signature timestamp (if signing)."""
        if self.signing_clock is not None:
            self.signing_clock.close(self._mav)

    def queue_frame(self, frame: bytes) -> None:
        """Queue a frame packed elsewhere with this link's next sequence number (FleetSetpoints)."""
        self._out.append(frame)

    @property
    def has_output(self) -> bool:
        """Is anything queued for :meth:`datagrams_to_send`?"""
        return bool(self._out)

    def next_timer(self) -> float:
        """The absolute time at which :meth:`poll` next has work (``-inf``: now)."""
        if self._heartbeat_due is None:
            return -math.inf
        t = self._heartbeat_due
        if self._timesync_due is not None:
            t = min(t, self._timesync_due)
        for pending in self._pending.values():
            t = min(t, pending.deadline)
        if self.connected and self.last_heard is not None:
            t = min(t, self.last_heard + self.link_timeout)
        return t

    # ------------------------------------------------------------------ commands

    def send_command(self, command: int, params: Sequence[float], now: float) -> None:
        """Send COMMAND_LONG ``command`` with up to 7 ``params`` and retry it until acknowledged.

        A second call for a command still pending replaces it (fresh attempts).
        The outcome arrives as :class:`CommandAccepted` or :class:`CommandFailed`.
        """
        self._clock(now)
        if len(params) > 7:
            raise ValueError(
                f"vehicle {self.agent_id}: {command_name(command)} takes at most 7 params, "
                f"got {len(params)}"
            )
        values = tuple(float(p) for p in params) + (0.0,) * (7 - len(params))
        for k, p in enumerate(values):
            if math.isinf(p):  # NaN is MAVLink's "default/unchanged"; infinity means nothing
                raise NonFiniteSetpoint(
                    f"vehicle {self.agent_id}: {command_name(command)} param{k + 1} is {p}"
                )
        pending = _Pending(command, values, attempts=0, deadline=now)
        self._pending[command] = pending
        self._transmit(pending, now)

    def pending(self, command: int) -> bool:
        """Is ``command`` still waiting for its COMMAND_ACK?"""
        return command in self._pending

    def arm(self, now: float) -> None:
        self.send_command(
            mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, self._autopilot.arm_command(True), now
        )

    def disarm(self, now: float, force: bool = False) -> None:
        """Disarm; ``force`` with the autopilot's magic (PX4: 21196), which lands no one."""
        self.send_command(
            mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, self._autopilot.arm_command(False, force), now
        )

    def set_mode_offboard(self, now: float) -> None:
        """DO_SET_MODE (129, 6, 0) on PX4, as MAVSDK's offboard start."""
        self._set_mode("OFFBOARD", now)

    def set_mode_hold(self, now: float) -> None:
        """DO_SET_MODE (129, 4, 3) on PX4: AUTO.LOITER, its Hold."""
        self._set_mode("HOLD", now)

    def takeoff(self, altitude: float, now: float) -> None:
        """NAV_TAKEOFF; ``altitude`` is param 7, metres **AMSL** as MAVLink defines it.

        ``math.nan`` lets the vehicle use its default (PX4: MIS_TAKEOFF_ALT above home).
        Yaw, latitude and longitude are NaN, MAVLink's "current value": zeros would
        name a place (0°, 0°), not "here".
        """
        nan = math.nan
        self.send_command(
            mavlink2.MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, nan, nan, nan, altitude), now
        )

    def land(self, now: float) -> None:
        """NAV_LAND where the vehicle is (yaw, latitude, longitude, altitude NaN)."""
        nan = math.nan
        self.send_command(mavlink2.MAV_CMD_NAV_LAND, (0.0, 0.0, 0.0, nan, nan, nan, nan), now)

    def _set_mode(self, mode: str, now: float) -> None:
        # The armed bit is always set (129): PX4 ignores it in DO_SET_MODE, arming is
        # COMPONENT_ARM_DISARM's.
        params = self._autopilot.mode_command(mode, armed=True)
        self.send_command(mavlink2.MAV_CMD_DO_SET_MODE, params, now)

    def _transmit(self, pending: _Pending, now: float) -> None:
        p = pending.params
        msg = mavlink2.MAVLink_command_long_message(
            self.sysid,
            self.target_compid,
            pending.command,
            pending.attempts & 0xFF,
            p[0],
            p[1],
            p[2],
            p[3],
            p[4],
            p[5],
            p[6],
        )
        self._send(msg)
        self.counters.commands_sent += 1
        pending.attempts += 1
        pending.deadline = now + self.command_timeout

    def _retry(self, pending: _Pending, now: float) -> None:
        if not pending.in_progress and pending.attempts < self.command_attempts:
            self._transmit(pending, now)
            return
        del self._pending[pending.command]
        self._fail(
            pending.command, RESULT_TIMEOUT, f"no COMMAND_ACK after {pending.attempts} attempt(s)"
        )

    def _fail(self, command: int, result: int, detail: str = "") -> None:
        cname = command_name(command)
        rname = result_name(result)
        verb = "timed out" if result == RESULT_TIMEOUT else "refused"
        message = f"vehicle {self.agent_id} (sysid {self.sysid}): {cname} {verb}: {rname}"
        if detail:
            message += f" ({detail})"
        self._events.append(CommandFailed(command, cname, result, rname, message))

    # ------------------------------------------------------------------ setpoints

    def set_velocity_ned(self, v_ned: Sequence[float], now: float) -> None:
        """Queue a velocity-only SET_POSITION_TARGET_LOCAL_NED (m/s, NED).

        Raises :class:`NonFiniteSetpoint` (and queues nothing) if a component is NaN or infinite.
        """
        vx, vy, vz = self._finite3(v_ned, "velocity")
        msg = self._setpoint
        msg.time_boot_ms = self._boot_ms(now)
        msg.type_mask = TYPE_MASK_VELOCITY
        msg.x = msg.y = msg.z = 0.0
        msg.vx, msg.vy, msg.vz = vx, vy, vz
        self._send_setpoint(msg)
        self.counters.setpoints_sent += 1

    def set_position_ned(self, p_ned: Sequence[float], now: float) -> None:
        """Queue a position-only SET_POSITION_TARGET_LOCAL_NED (m, NED).

        Raises :class:`NonFiniteSetpoint` (and queues nothing) if a component is NaN or infinite.
        """
        x, y, z = self._finite3(p_ned, "position")
        msg = self._setpoint
        msg.time_boot_ms = self._boot_ms(now)
        msg.type_mask = TYPE_MASK_POSITION
        msg.x, msg.y, msg.z = x, y, z
        msg.vx = msg.vy = msg.vz = 0.0
        self._send_setpoint(msg)
        self.counters.setpoints_sent += 1

    def _finite3(self, v: Sequence[float], what: str) -> tuple[float, float, float]:
        if len(v) != 3:
            raise ValueError(
                f"vehicle {self.agent_id}: a {what} setpoint has 3 NED components, got {len(v)}"
            )
        a, b, c = float(v[0]), float(v[1]), float(v[2])
        if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(c)):
            raise NonFiniteSetpoint(
                f"vehicle {self.agent_id} (sysid {self.sysid}): refusing to send a "
                f"non-finite {what} setpoint ({a}, {b}, {c}) NED"
            )
        if (
            max(abs(a), abs(b), abs(c)) > _F32_MAX
        ):  # MAVLink carries float32: it would arrive as inf
            raise NonFiniteSetpoint(
                f"vehicle {self.agent_id} (sysid {self.sysid}): refusing to send a "
                f"{what} setpoint ({a}, {b}, {c}) NED beyond float32's range"
            )
        return a, b, c

    # ------------------------------------------------------------------ telemetry

    def telemetry_age(self, now: float) -> float:
        """Seconds since the latest LOCAL_POSITION_NED arrived (``inf`` if none yet)."""
        if self.position is None:
            return math.inf
        return now - self.position.received_at

    # ------------------------------------------------------------------ message handlers

    def _handle_message_HEARTBEAT(self, msg: Any, now: float) -> None:
        self._autopilot = autopilots.for_heartbeat(msg.autopilot, self._autopilot)
        if not self._ever_connected:
            self._ever_connected = True
            self.connected = True
            self._events.append(Connected(self.sysid, self.target_compid))
            self._request_position_stream(now)
            # Round trips from the first poll after connecting on (a phase later: see `phase`).
            self._timesync_due = now + self.timesync_period * self.phase
        self._update_status(
            msg.custom_mode,
            bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED),
            msg.system_status,
            self._landed_state,
        )

    def _handle_message_LOCAL_POSITION_NED(self, msg: Any, now: float) -> None:
        self._position(msg.time_boot_ms, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, now)

    def _position(
        self, t_ms: int, x: float, y: float, z: float, vx: float, vy: float, vz: float, now: float
    ) -> None:
        """A LOCAL_POSITION_NED from this vehicle (decoded by pymavlink or by the fast path)."""
        if not (
            math.isfinite(x)
            and math.isfinite(y)
            and math.isfinite(z)
            and math.isfinite(vx)
            and math.isfinite(vy)
            and math.isfinite(vz)
        ):
            self.counters.invalid_values += 1  # a NaN must never become where a vehicle is
            if self._table is not None:
                self._note_quality()
            return
        current = self._pos
        # Latest wins; an older sample (UDP reordering) is dropped unless the clock jumped
        # back by more than 10 s, which is a vehicle reboot.
        if current is not None and t_ms < current.time_boot_ms:
            if current.time_boot_ms - t_ms < 10_000:
                if self._table is not None:
                    self._note_quality()
                return
            self._events.append(Rebooted(current.time_boot_ms, t_ms))
            self._request_position_stream(now)  # a rebooted vehicle streams at its default rate
        pos = LocalPosition(t_ms, (x, y, z), (vx, vy, vz), now)
        self._pos = pos  # the position property's setter, inlined: this runs 50 times a second
        write = self._row_write
        if write is not None:
            fraction = self.quality.fraction()
            write(x, y, z, vx, vy, vz, now, math.nan if fraction is None else fraction)
        if self.position_events:
            self._events.append(PositionReceived(pos))

    def _handle_message_COMMAND_ACK(self, msg: Any, now: float) -> None:
        target = msg.target_system
        if target not in (0, self.gcs_sysid):
            return  # an ACK for another GCS
        pending = self._pending.get(msg.command)
        if pending is None:
            return  # duplicate ACK of a retried command, or not ours
        result = msg.result
        outcome = self._autopilot.ack_outcome(msg.command, result)
        chained = (
            msg.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
            and outcome is not AckOutcome.IN_PROGRESS
        )
        if outcome is AckOutcome.ACCEPTED:
            # PX4 acknowledges DO_SET_MODE twice (ACCEPTED, then the commander's result): the
            # second finds nothing pending. The HEARTBEAT's mode is the confirmation.
            del self._pending[msg.command]
            self._events.append(CommandAccepted(msg.command, command_name(msg.command)))
        elif outcome is AckOutcome.IN_PROGRESS:
            # Stop resending; give the vehicle the whole retry budget once more to finish.
            pending.in_progress = True
            pending.deadline = now + self.command_timeout * self.command_attempts
        else:
            del self._pending[msg.command]
            self._fail(msg.command, result)
        if chained:  # answered: the next unwanted stream, if any, is turned off
            self._next_quiet_stream(now)

    def _handle_message_EXTENDED_SYS_STATE(self, msg: Any, now: float) -> None:
        self._landed_state = msg.landed_state
        status = self.status
        if status is not None:
            self._update_status(
                status.custom_mode, status.armed, status.system_status, msg.landed_state
            )

    def _handle_message_STATUSTEXT(self, msg: Any, now: float) -> None:
        text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("utf-8", "replace")
        text = text.rstrip("\x00")
        chunk_id = getattr(msg, "id", 0)
        if chunk_id == 0:
            self._events.append(StatusText(msg.severity, text))
            return
        # Long texts come in 50-character chunks sharing an id; the last one is shorter.
        seq, parts = self._text_chunks.get(chunk_id, (-1, []))
        if msg.chunk_seq != seq + 1:
            parts = []
        parts.append(text)
        if len(text) < 50 or len(parts) >= 32:
            self._text_chunks.pop(chunk_id, None)
            self._events.append(StatusText(msg.severity, "".join(parts)))
        else:
            if len(self._text_chunks) > 8:
                self._text_chunks.clear()
            self._text_chunks[chunk_id] = (msg.chunk_seq, parts)

    # ------------------------------------------------------------------ internals

    def _handle_message_TIMESYNC(self, msg: Any, now: float) -> None:
        if msg.tc1 == 0:  # the vehicle asks (PX4 does): answer with our clock, its ts1 echoed
            self._send(mavlink2.MAVLink_timesync_message(int(now * 1e9), msg.ts1))
            return
        asked = self._timesync_asked.pop(msg.ts1, None)
        if asked is None:  # not an answer to a request of ours (or a duplicate): ignored
            return
        samples = self._round_trips
        samples.append(now - asked)
        del samples[:-ROUND_TRIP_SAMPLES]
        self.round_trip = float(statistics.median(samples))

    def _foreign_heartbeat(self, msg: Any) -> None:
        sysid = msg._header.srcSystem
        if msg.autopilot == MAV_AUTOPILOT_INVALID or msg.type == MAV_TYPE_GCS:
            return  # another GCS or a peripheral, not a vehicle answering for the wrong id
        if sysid not in self._wrong_sysids and len(self._wrong_sysids) < 256:
            self._wrong_sysids.add(sysid)
            self._events.append(WrongSysid(sysid))

    def _next_quiet_stream(self, now: float) -> None:
        """The previous SET_MESSAGE_INTERVAL was answered: turn off the next unwanted stream."""
        if self._quiet_queue:
            msgid = self._quiet_queue.pop(0)
            self.send_command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, (float(msgid), -1.0), now)

    def _request_position_stream(self, now: float) -> None:
        self._quiet_queue = list(self.quiet_streams)
        self.quality.reset()  # after a silence or a reboot the count starts again
        if self._table is not None:
            self._note_quality()
        interval_us = 1e6 / self.position_rate_hz
        self.send_command(
            mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
            (float(MSG_ID_LOCAL_POSITION_NED), interval_us),
            now,
        )

    def _restore(self, now: float) -> None:
        self._lost = False
        self.connected = True
        self._events.append(LinkRestored())
        self._request_position_stream(now)  # the vehicle may have rebooted

    def _update_status(
        self, custom_mode: int, armed: bool, system_status: int, landed_state: int | None
    ) -> None:
        old = self.status
        if (
            old is not None
            and old.custom_mode == custom_mode
            and old.armed == armed
            and old.system_status == system_status
            and old.landed_state == landed_state
        ):
            return
        mode = self._autopilot.decode_mode(custom_mode)
        new = VehicleStatus(custom_mode, mode, armed, system_status, landed_state)
        self.status = new
        self._events.append(StatusChanged(old, new))

    def _clock(self, now: float) -> None:
        self._now = now
        if self._epoch is None:
            self._epoch = now
            # The second heartbeat a phase into the period (a whole period at phase 0), then on that grid.
            self._heartbeat_due = now + self.heartbeat_period * (self.phase or 1.0)

    def _ask_timesync(self, now: float) -> None:
        ts1 = int(now * 1e9)
        asked = self._timesync_asked
        asked[ts1] = now
        if len(asked) > ROUND_TRIP_SAMPLES:  # an unanswered request is forgotten, not kept
            del asked[next(iter(asked))]
        self._send(mavlink2.MAVLink_timesync_message(0, ts1))
        assert self._timesync_due is not None
        self._timesync_due = max(self._timesync_due + self.timesync_period, now)

    def _boot_ms(self, now: float) -> int:
        self._clock(now)
        assert self._epoch is not None
        return int((now - self._epoch) * 1000.0) & 0xFFFFFFFF

    def _send(self, msg: Any) -> None:
        mav = self._mav
        clock = self.signing_clock
        if clock is not None:
            clock.advance(mav, self._now)
        seqs, at = self._seqs, self._seq_at
        mav.seq = seqs[at]
        self._out.append(msg.pack(mav))
        seqs[at] = (seqs[at] + 1) & 0xFF
        self.counters.sent += 1

    def _send_setpoint(self, msg: Any) -> None:
        fast = self._fast_setpoint
        if fast is None:
            self._send(msg)
            return
        seqs, at = self._seqs, self._seq_at
        self._out.append(
            fast.pack(
                seqs[at],
                msg.time_boot_ms,
                msg.type_mask,
                msg.x,
                msg.y,
                msg.z,
                msg.vx,
                msg.vy,
                msg.vz,
            )
        )
        seqs[at] = (seqs[at] + 1) & 0xFF
        self.counters.sent += 1

    def _take_events(self) -> list[Event]:
        if not self._events:
            return []
        events = self._events
        self._events = []
        return events


class FleetSetpoints:
    """A tick's velocity setpoints for many links, packed together.

    ``set_velocity_ned(rows, v_ned, now)`` queues on ``links[rows[k]]`` exactly the frame
    ``links[rows[k]].set_velocity_ned(v_ned[k], now)`` would (same bytes, same sequence
    numbers, same counters; tests/integration/test_fastpath.py), but packs them with one
    :class:`fastpath.SetpointBatch` instead of one struct pack per vehicle. Links that
    cannot take the fast path (signed ones) are packed one by one by their own method.

    :meth:`pack_velocity_ned` is the same without the queueing: it hands the frames back
    for the caller to put on the wire at once (``FleetTransport.wire``), in order, before
    anything else is queued on those links; the links' counters follow at :meth:`settle`,
    after the wire. The links' MAVLink sequence numbers live here from construction on (one
    byte array, see ``VehicleLink._seqs``), so a batch reads and advances them without
    touching a link.
    """

    def __init__(self, links: Sequence[VehicleLink]) -> None:
        self.links = list(links)
        fast = [link._fast_setpoint for link in self.links]
        self._fast = np.array([f is not None for f in fast], dtype=bool)
        frames = [f if f is not None else fastpath.SetpointFrames(0, 0, 0, 0, 0) for f in fast]
        self._batch = fastpath.SetpointBatch(frames) if self._fast.any() else None
        # Each link's time_boot_ms origin (its first `now`; it never moves): NaN until it is set.
        self._epochs = np.array(
            [math.nan if link._epoch is None else link._epoch for link in self.links]
        )
        seqs = bytearray(len(self.links))
        for k, link in enumerate(self.links):
            seqs[k] = link._seqs[link._seq_at]
            link._seqs, link._seq_at = seqs, k
        self._seqs = seqs
        self._seq = np.frombuffer(seqs, dtype=np.uint8)  # the same bytes, as an array
        self._counters = [link.counters for link in self.links]
        self._unsettled: list[int] = []  # rows packed whose counters are not yet counted

    def set_velocity_ned(
        self, rows: np.ndarray, v_ned: np.ndarray, now: float
    ) -> list[NonFiniteSetpoint]:
        """Queue ``v_ned[k]`` (m/s, NED, ``(n, 3)``) on ``links[rows[k]]``.

        A non-finite row queues nothing for its vehicle and comes back as a
        :class:`NonFiniteSetpoint` naming it; the other vehicles' setpoints are queued."""
        packed, frames, refused = self.pack_velocity_ned(rows, v_ned, now)
        links = self.links
        for r, frame in zip(packed.tolist(), frames, strict=True):
            links[r].queue_frame(frame)
        self.settle()
        return refused

    def pack_velocity_ned(
        self, rows: np.ndarray, v_ned: np.ndarray, now: float
    ) -> tuple[np.ndarray, list[bytes], list[NonFiniteSetpoint]]:
        """The frames of :meth:`set_velocity_ned`, not queued: ``(rows packed, frames,
        refusals)``. ``frames[k]`` is for ``links[packed[k]]``, whose sequence number it has
        already taken: send it before anything else that link queues. Signed links' frames
        are queued on them as :meth:`set_velocity_ned` does, and are not among the frames."""
        rows = np.asarray(rows, dtype=np.intp)
        v_ned = np.asarray(v_ned, dtype=float).reshape(len(rows), 3)
        links = self.links
        refused: list[NonFiniteSetpoint] = []
        self.settle()
        # float32 on the wire: what it cannot hold goes to the per-link path, which refuses it.
        finite = (np.abs(v_ned) <= _F32_MAX).all(axis=1)
        fast = self._fast[rows] & finite
        for k in np.flatnonzero(~fast).tolist():  # signed links, and the refusals they raise
            try:
                links[int(rows[k])].set_velocity_ned(v_ned[k].tolist(), now)
            except NonFiniteSetpoint as exc:
                refused.append(exc)
        if self._batch is None or not fast.any():
            return rows[:0], [], refused
        if not fast.all():
            rows, v_ned = rows[fast], v_ned[fast]
        epochs = self._epochs[rows]
        unset = np.isnan(epochs)
        if unset.any():
            for k in np.flatnonzero(unset).tolist():
                link = links[int(rows[k])]
                link._clock(now)  # what link._boot_ms does first: the first `now` is the origin
                self._epochs[rows[k]] = link._epoch
            epochs = self._epochs[rows]
        # link._boot_ms(now) for every row at once: same float ops, same truncation toward zero.
        boot = ((now - epochs) * 1000.0).astype(np.int64) & 0xFFFFFFFF
        seq = self._seq[rows]
        frames = self._batch.pack(
            rows, seq, boot.astype(np.uint32), TYPE_MASK_VELOCITY, np.zeros_like(v_ned), v_ned
        )
        self._seq[rows] = seq + 1  # uint8: wraps at 256, as each link's own does
        # A link's `_now` is left alone: only a signed link reads it, and one is never batched.
        self._unsettled = rows.tolist()
        return rows, frames, refused

    def settle(self) -> None:
        """Count the last batch on its links (``counters.sent``, ``setpoints_sent``)."""
        rows, self._unsettled = self._unsettled, []
        counters = self._counters
        for r in rows:
            c = counters[r]
            c.sent += 1
            c.setpoints_sent += 1
