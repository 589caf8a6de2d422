"""A sans-IO MAVLink session with one vehicle.

Datagrams and the time go in, datagrams and events come out; nothing here touches a socket
or reads a clock (h11 / aioquic style). The transport (:mod:`gcs_bearing.mavlink.transport`)
feeds whole UDP datagrams to :meth:`VehicleLink.receive_datagram`, calls
:meth:`VehicleLink.poll` when :meth:`VehicleLink.next_timer` is due, and sends what
:meth:`VehicleLink.datagrams_to_send` returns. The session reports
:mod:`~gcs_bearing.mavlink.events`; every setting is a field of
:class:`~gcs_bearing.mavlink.settings.LinkSettings`.

What the session does:

- sends a GCS HEARTBEAT (type GCS, autopilot INVALID) every ``heartbeat_period``;
- on the vehicle's first HEARTBEAT emits :class:`Connected`, asks for LOCAL_POSITION_NED
  at ``position_rate_hz`` and turns off ``quiet_streams`` (:mod:`~gcs_bearing.mavlink.streams`),
  and asks for its GPS_GLOBAL_ORIGIN (:mod:`~gcs_bearing.mavlink.origin`), all again after
  every :class:`LinkRestored` and reboot;
- reads the vehicle's modes and command answers through its autopilot personality
  (:mod:`gcs_bearing.mavlink.autopilots`, chosen by its HEARTBEAT; PX4 until one is heard);
- every ``timesync_period`` asks TIMESYNC and reports the median round trip
  (:mod:`~gcs_bearing.mavlink.timesync`) as :class:`RoundTripMeasured`;
- liveness comes from any genuine frame of the vehicle (:mod:`~gcs_bearing.mavlink.inbound`
  sorts them from garbage, foreign and unsigned ones): :class:`LinkLost` after
  ``link_timeout`` s of silence, :class:`LinkRestored` when it speaks again;
- commands are re-sent until acknowledged or out of attempts
  (:mod:`~gcs_bearing.mavlink.commands`);
- with a signing key (:mod:`gcs_bearing.mavlink.signing`) every frame sent is signed and
  every frame received must carry a valid signature. The key never appears in a repr.

Nothing a peer sends makes this class raise. Setpoints are NED; the mission's ENU is
converted by :mod:`gcs_bearing.mavlink.frames` before it reaches this module.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, Final, cast

from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.mavlink import codec as fastpath
from gcs_bearing.mavlink.autopilots import AckOutcome, Autopilot
from gcs_bearing.mavlink.codec import LocalPositionFields
from gcs_bearing.mavlink.commands import CommandTracker
from gcs_bearing.mavlink.counters import LinkCounters
from gcs_bearing.mavlink.events import (
    Connected,
    Event,
    LinkLost,
    LinkRestored,
    LocalPosition,
    PositionReceived,
    Rebooted,
    StatusText,
    VehicleStatus,
    WrongSysid,
)
from gcs_bearing.mavlink.inbound import Inbound
from gcs_bearing.mavlink.origin import ORIGIN_REQUEST, OriginWatch
from gcs_bearing.mavlink.outbox import Outbox
from gcs_bearing.mavlink.params import ParamReader, ParamWriter
from gcs_bearing.mavlink.quality import SequenceLoss
from gcs_bearing.mavlink.setpoints import (
    MAV_FRAME_LOCAL_NED,
    TYPE_MASK_POSITION,
    TYPE_MASK_VELOCITY,
    TYPE_MASK_VELOCITY_XY_Z,
    finite_ned,
)
from gcs_bearing.mavlink.settings import LinkConfigError, LinkSettings
from gcs_bearing.mavlink.signing import (
    SignatureClock,
    SigningError,
    SigningKey,
    sign_session,
)
from gcs_bearing.mavlink.status import StatusTracker
from gcs_bearing.mavlink.streams import StreamRequests
from gcs_bearing.mavlink.texts import TextChunks
from gcs_bearing.mavlink.timesync import Timesync
from gcs_bearing.mavlink.vocabulary import CommandVocabulary

__all__ = [
    "FAST_CRC",
    "LinkConfigError",
    "LinkCounters",
    "VehicleLink",
]

#: True when pymavlink found ``fastcrc`` (the one native speed-up of the codec).
FAST_CRC: Final[bool] = mavlink2.x25crc is mavlink2._x25crc_fast

MAV_TYPE_GCS: Final = 6
MAV_AUTOPILOT_INVALID: Final = 8
MAV_STATE_ACTIVE: Final = 4

_MSG_IDS = {cls.msgname: msgid for msgid, cls in mavlink2.mavlink_map.items()}


class VehicleLink(CommandVocabulary):
    """The MAVLink session between this GCS and one vehicle (sans-IO)."""

    def __init__(
        self,
        agent_id: int,
        sysid: int,
        *,
        signing_key: bytes | SigningKey | None = None,
        allow_unsigned: bool = False,
        signing_clock: SignatureClock | None = None,
        signing_link_id: int = 0,
        **settings: Any,
    ) -> None:
        """``settings``: the fields of :class:`~gcs_bearing.mavlink.settings.LinkSettings`
        (``link_timeout=``, ``quiet_streams=``, ...); a bad value raises LinkConfigError."""
        try:
            self.settings: Final = LinkSettings(agent_id, sysid, **settings)
        except TypeError as exc:  # a keyword LinkSettings does not have
            raise LinkConfigError(f"vehicle {agent_id}: {exc}") from None
        cfg = self.settings
        secret = signing_key.secret if isinstance(signing_key, SigningKey) else signing_key
        self.agent_id: Final = agent_id
        self.sysid: Final = sysid

        mav = mavlink2.MAVLink(None, srcSystem=cfg.gcs_sysid, srcComponent=cfg.gcs_compid)
        mav.robust_parsing = True  # garbage becomes BAD_DATA instead of an exception
        self._mav = mav
        self._now: float | None = None  # the latest `now` any call passed
        self.signing_clock: SignatureClock | None = None
        self.signed: Final = secret is not None
        if secret is not None:
            try:
                # MAVLink 2 signing time: 10 µs units since 2015-01-01 (wall clock by definition),
                # kept monotonic (and, with a store, across restarts) by the clock.
                self.signing_clock = sign_session(
                    mav,
                    secret,
                    link_id=signing_link_id,
                    allow_unsigned=allow_unsigned,
                    clock=signing_clock,
                )
            except SigningError as exc:
                raise LinkConfigError(f"vehicle {agent_id}: {exc}") from None

        self._pos: LocalPosition | None = None
        self._connected = False
        self.last_heard: float | None = None
        self._behind_seen = 0  # authentic frames refused as behind, when last looked at
        self._catch_up_at: float | None = None  # when catch_up may send again
        self.counters = LinkCounters()
        self._outbox = Outbox(mav, self.signing_clock, self.counters)
        # The fraction of this vehicle's frames arriving, from their MAVLink sequence numbers.
        self.quality = SequenceLoss()

        self._events: list[Event] = []
        self._epoch: float | None = None  # first `now` seen: our time_boot_ms origin
        self._heartbeat_due: float | None = None
        self._origin = OriginWatch(cfg.origin_retry)
        self._reads = ParamReader(
            sysid,
            cfg.target_compid,
            cfg.read_params,
            timeout=cfg.command_timeout,
            attempts=cfg.command_attempts,
        )
        self._streams = StreamRequests(cfg.position_rate_hz, cfg.quiet_streams, cfg.stream_rates)
        self._params = ParamWriter(
            agent_id,
            sysid,
            cfg.target_compid,
            cfg.params,
            timeout=cfg.command_timeout,
            attempts=cfg.param_attempts or cfg.command_attempts,
        )
        self._ever_connected = False
        self._lost = False
        self._vehicle = StatusTracker()  # its flight stack, mode, arming, landed state
        self._commands = CommandTracker(
            agent_id, sysid, cfg.target_compid, cfg.command_timeout, cfg.command_attempts
        )
        self._wrong_sysids: set[int] = set()
        self._texts = TextChunks()
        self._dispatch: dict[str, Callable[[Any, float], None]] = {
            "HEARTBEAT": self._handle_message_HEARTBEAT,
            "LOCAL_POSITION_NED": self._handle_message_LOCAL_POSITION_NED,
            "COMMAND_ACK": self._handle_message_COMMAND_ACK,
            "EXTENDED_SYS_STATE": self._handle_message_EXTENDED_SYS_STATE,
            "STATUSTEXT": self._handle_message_STATUSTEXT,
            "TIMESYNC": self._handle_message_TIMESYNC,
            "GPS_GLOBAL_ORIGIN": self._handle_message_GPS_GLOBAL_ORIGIN,
            "PARAM_VALUE": self._handle_message_PARAM_VALUE,
        }
        self._inbound = Inbound(
            mav,
            sysid,
            cfg.target_compid,
            self.counters,
            self.quality,
            handled=[_MSG_IDS[name] for name in self._dispatch],
            signed=self.signed,
        )
        # Prebuilt, reused message objects for the setpoint hot path.
        self._setpoint = mavlink2.MAVLink_set_position_target_local_ned_message(
            0, sysid, cfg.target_compid, MAV_FRAME_LOCAL_NED, TYPE_MASK_VELOCITY, *[0.0] * 11
        )
        # Unsigned: the two hot messages skip the generic codec (gcs_bearing.mavlink.codec, checked
        # byte for byte against pymavlink in tests/unit/test_codec.py); signed links use pymavlink.
        fast = not self.signed and fastpath.available()
        self._fast_setpoint = (
            fastpath.SetpointFrames(
                cfg.gcs_sysid, cfg.gcs_compid, sysid, cfg.target_compid, MAV_FRAME_LOCAL_NED
            )
            if fast
            else None
        )
        self._timesync = Timesync(
            self._outbox,
            fastpath.TimesyncFrames(cfg.gcs_sysid, cfg.gcs_compid) if fast else None,
            cfg.timesync_period,
            (sysid, cfg.target_compid),
        )
        self._heartbeat = mavlink2.MAVLink_heartbeat_message(
            MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE, 3
        )
        self._send(self._heartbeat)  # a GCS heartbeat from construction on

    # ------------------------------------------------------------------ state

    @property
    def position(self) -> LocalPosition | None:
        """The latest LOCAL_POSITION_NED (latest wins; None until one arrives)."""
        return self._pos

    @property
    def status(self) -> VehicleStatus | None:
        """What the latest HEARTBEAT (and EXTENDED_SYS_STATE) said."""
        return self._vehicle.status

    @property
    def connected(self) -> bool:
        """Heard from since the last silence longer than ``link_timeout``."""
        return self._connected

    @property
    def round_trip(self) -> float | None:
        """Median TIMESYNC round trip (s), None until one was measured."""
        return self._timesync.round_trip.median

    def __repr__(self) -> str:
        return (
            f"VehicleLink(agent_id={self.agent_id}, sysid={self.sysid}, "
            f"connected={self.connected}, signed={self.signed})"
        )

    # ------------------------------------------------------------------ I/O side

    def receive_datagram(self, data: bytes, now: float) -> list[Event]:
        """Feed one whole UDP datagram received at ``now``; returns the events it caused."""
        self._now = now
        if self._epoch is None:
            self._clock(now)
        inbound = self._inbound
        items = inbound.feed(data, now)
        if inbound.heard:
            self.last_heard = now
            if self._lost:
                self._restore(now)
        if inbound.events:
            self._events += inbound.events
            inbound.events.clear()
        if inbound.foreign_heartbeats:
            for msg in inbound.foreign_heartbeats:
                self._foreign_heartbeat(msg)
            inbound.foreign_heartbeats.clear()
        dispatch = self._dispatch
        for item in items:
            if type(item) is tuple:  # a LOCAL_POSITION_NED the codec decoded
                self._position(*cast(LocalPositionFields, item), now)
            else:
                handler = dispatch.get(item.get_type())
                if handler is not None:  # a signed link decodes every frame
                    handler(item, now)
        return self._take_events()

    def poll(self, now: float) -> list[Event]:
        """Run what is due at ``now``: heartbeat, command retries and timeouts, liveness."""
        self._clock(now)
        if self._heartbeat_due is not None and now >= self._heartbeat_due:
            self._send(self._heartbeat)
            # Stay on the 1 Hz grid but never queue a burst after a long pause.
            self._heartbeat_due = max(self._heartbeat_due + self.settings.heartbeat_period, now)
        self._timesync.poll(now)
        commands = self._commands
        if commands.next_deadline() <= now:
            resend, failed = commands.due(now)
            for msg in resend:
                self._send_command_message(msg)
            self._events += failed
        params = self._params
        if params.next_deadline() <= now:
            resend, refused = params.due(now)
            for msg in resend:
                self._send(msg)
            self._events += refused
        if self._reads.next_deadline() <= now:
            for msg in self._reads.due(now):
                self._send(msg)
        if self._connected and self._origin.ask(now):
            self._ask_origin(now)
        if self._connected and self.last_heard is not None:
            silent = now - self.last_heard
            if silent >= self.settings.link_timeout:
                self._connected = False
                self._lost = True
                self._events.append(LinkLost(silent))
        return self._take_events()

    def datagrams_to_send(self) -> list[bytes]:
        """Drain the datagrams queued since the last call (one MAVLink frame each)."""
        return self._outbox.drain()

    def close(self) -> None:
        """End of the session: store the exact next signature timestamp (if signing)."""
        if self.signing_clock is not None:
            self.signing_clock.close(self._mav)

    def catch_up(self, now: float) -> bytes | None:
        """A signed HEARTBEAT for whoever sent the datagram just received, if it held only
        authentic frames more than a minute behind our signing clock, as a vehicle power-cycled
        since its key was provisioned sends: MAVLink 2 signing keeps the largest timestamp it
        accepted, so hearing ours moves its own up and its next frames are taken. At most one
        per heartbeat period; None otherwise (and always once the vehicle was heard)."""
        if not self.signed or self.last_heard is not None:
            return None
        behind = int(self._mav.signed_behind)
        if behind == self._behind_seen:
            return None
        self._behind_seen = behind
        due = self._catch_up_at
        if due is not None and now < due:
            return None
        self._catch_up_at = now + self.settings.heartbeat_period
        self._now = now
        return self._outbox.pack(self._heartbeat, now)

    def queue_frame(self, frame: bytes) -> None:
        """Queue a frame packed elsewhere with a sequence number :meth:`claim_setpoint` gave."""
        self._outbox.put(frame)

    @property
    def setpoint_frames(self) -> fastpath.SetpointFrames | None:
        """This link's setpoint packer when its setpoints may be packed outside it (unsigned
        links), else None (:class:`~gcs_bearing.mavlink.setpoints.FleetSetpoints`)."""
        return self._fast_setpoint

    def claim_setpoint(self, now: float) -> tuple[int, int]:
        """``(seq, time_boot_ms)`` for a setpoint packed outside this link and queued with
        :meth:`queue_frame`: the sequence number is taken and the setpoint counted, as
        :meth:`set_velocity_ned` would."""
        boot = self._boot_ms(now)
        seq = self._outbox.claim()
        self.counters.setpoints_sent += 1
        return seq, boot

    @property
    def has_output(self) -> bool:
        """Is anything queued for :meth:`datagrams_to_send`?"""
        return bool(self._outbox)

    def next_timer(self) -> float:
        """The absolute time at which :meth:`poll` next has work (``-inf``: now)."""
        if self._heartbeat_due is None:
            return -math.inf
        t = self._heartbeat_due
        if self._timesync.due is not None:
            t = min(t, self._timesync.due)
        t = min(
            t,
            self._commands.next_deadline(),
            self._params.next_deadline(),
            self._reads.next_deadline(),
        )
        if self._connected:
            t = min(t, self._origin.next_deadline())
        if self._connected and self.last_heard is not None:
            t = min(t, self.last_heard + self.settings.link_timeout)
        return t

    # ------------------------------------------------------------------ commands

    def send_command(
        self, command: int, params: Sequence[float], now: float, *, quiet: bool = False
    ) -> None:
        """Send COMMAND_LONG ``command`` with up to 7 ``params`` and retry it until acknowledged.

        A second call for a command still pending replaces it (fresh attempts).
        The outcome arrives as :class:`CommandAccepted` or :class:`CommandFailed` (for a
        ``quiet`` one, only an acceptance).
        """
        self._clock(now)
        self._send_command_message(self._commands.start(command, params, now, quiet=quiet))

    def pending(self, command: int) -> bool:
        """Is ``command`` still waiting for its COMMAND_ACK?"""
        return self._commands.pending(command)

    @property
    def autopilot(self) -> Autopilot:
        """The vehicle's autopilot personality (PX4 until its HEARTBEAT names another)."""
        return self._vehicle.autopilot

    def _send_command_message(self, msg: Any) -> None:
        self._send(msg)
        self.counters.commands_sent += 1

    # ------------------------------------------------------------------ setpoints

    def set_velocity_ned(
        self, v_ned: Sequence[float], now: float, *, hold_z: float | None = None
    ) -> None:
        """Queue a velocity SET_POSITION_TARGET_LOCAL_NED (m/s, NED): all three velocity
        axes, or with ``hold_z`` (m, NED down) vx and vy with z as a position (0xDE3), which
        PX4 holds against drift where a zero vz would not.

        Raises :class:`NonFiniteSetpoint` (and queues nothing) if a component is NaN or infinite.
        """
        vx, vy, vz = finite_ned(v_ned, "velocity", self.agent_id, self.sysid)
        mask, z = TYPE_MASK_VELOCITY, 0.0
        if hold_z is not None:
            mask = TYPE_MASK_VELOCITY_XY_Z
            z = finite_ned((0.0, 0.0, hold_z), "altitude", self.agent_id, self.sysid)[2]
            vz = 0.0
        self._queue_setpoint(now, mask, 0.0, 0.0, z, vx, vy, vz)

    def set_position_ned(self, p_ned: Sequence[float], now: float) -> None:
        """Queue a position-only SET_POSITION_TARGET_LOCAL_NED (m, NED).

        Raises :class:`NonFiniteSetpoint` (and queues nothing) if a component is NaN or infinite.
        """
        x, y, z = finite_ned(p_ned, "position", self.agent_id, self.sysid)
        self._queue_setpoint(now, TYPE_MASK_POSITION, x, y, z, 0.0, 0.0, 0.0)

    # ------------------------------------------------------------------ telemetry

    def telemetry_age(self, now: float) -> float:
        """Seconds since the latest LOCAL_POSITION_NED arrived (``inf`` if none yet)."""
        if self.position is None:
            return math.inf
        return now - self.position.received_at

    # ------------------------------------------------------------------ message handlers

    def _handle_message_HEARTBEAT(self, msg: Any, now: float) -> None:
        change = self._vehicle.heartbeat(
            msg.autopilot, msg.custom_mode, msg.base_mode, msg.system_status
        )
        if not self._ever_connected:
            self._ever_connected = True
            self._connected = True
            self._events.append(Connected(self.sysid, self.settings.target_compid))
            self._request_position_stream(now)
            # Round trips from the first poll after connecting on (a phase later: see `phase`).
            self._timesync.start(now + self.settings.timesync_period * self.settings.phase)
        if change is not None:
            self._events.append(change)

    def _handle_message_LOCAL_POSITION_NED(self, msg: Any, now: float) -> None:
        self._position(msg.time_boot_ms, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, now)

    def _position(
        self, t_ms: int, x: float, y: float, z: float, vx: float, vy: float, vz: float, now: float
    ) -> None:
        """A LOCAL_POSITION_NED from this vehicle (decoded by pymavlink or by the fast path)."""
        # One test for six: a NaN or an infinity anywhere makes the sum non-finite (float32
        # values cannot overflow a float64 sum).
        if not math.isfinite(x + y + z + vx + vy + vz):
            self.counters.invalid_values += 1  # a NaN must never become where a vehicle is
            return
        current = self._pos
        # Latest wins; an older sample (UDP reordering) is dropped unless the clock jumped
        # back by more than 10 s, which is a vehicle reboot.
        if current is not None and t_ms < current.time_boot_ms:
            if current.time_boot_ms - t_ms < 10_000:
                return
            self._events.append(Rebooted(current.time_boot_ms, t_ms))
            self._request_position_stream(now)  # a rebooted vehicle streams at its default rate
        pos = LocalPosition(t_ms, (x, y, z), (vx, vy, vz), now)
        self._pos = pos
        self.counters.positions += 1
        self._events.append(PositionReceived(pos, self.quality.fraction()))

    def _handle_message_COMMAND_ACK(self, msg: Any, now: float) -> None:
        cfg = self.settings
        # PX4 sends its ACKs on every link: only those addressed to us count (0: anyone).
        if msg.target_system not in (0, cfg.gcs_sysid):
            return
        if msg.target_component not in (0, cfg.gcs_compid):
            return
        commands = self._commands
        if not commands.expects(msg.command):
            return  # a duplicate ACK of a retried command, or not ours
        autopilot = self._vehicle.autopilot
        outcome = autopilot.ack_outcome(msg.command, msg.result)
        twice = msg.command in autopilot.acked_twice
        event = commands.acknowledge(msg.command, outcome, msg.result, now, twice=twice)
        if event is not None:
            self._events.append(event)
        if (
            msg.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
            and outcome is not AckOutcome.IN_PROGRESS
            and (request := self._streams.answered()) is not None
        ):  # answered: the next unwanted stream is turned off
            self.send_command(*request, now)

    def _handle_message_EXTENDED_SYS_STATE(self, msg: Any, now: float) -> None:
        change = self._vehicle.extended(msg.landed_state)
        if change is not None:
            self._events.append(change)

    def _handle_message_STATUSTEXT(self, msg: Any, now: float) -> None:
        text = self._texts.add(msg)
        if text is not None:
            self._events.append(StatusText(msg.severity, text))

    # ------------------------------------------------------------------ internals

    def _handle_message_PARAM_VALUE(self, msg: Any, now: float) -> None:
        for event in (self._params.value(msg), self._reads.value(msg)):
            if event is not None:
                self._events.append(event)

    def _handle_message_GPS_GLOBAL_ORIGIN(self, msg: Any, now: float) -> None:
        self._commands.cancel(mavlink2.MAV_CMD_REQUEST_MESSAGE)  # the answer came
        event = self._origin.received(msg.latitude, msg.longitude, msg.altitude)
        if event is not None:  # PX4 sends it on change and on request: changes are reported
            self._events.append(event)

    def _ask_origin(self, now: float) -> None:
        """REQUEST_MESSAGE GPS_GLOBAL_ORIGIN, unless one is on its way. Quiet: a vehicle
        whose estimator has no origin yet refuses it, and is asked again."""
        if not self._commands.pending(mavlink2.MAV_CMD_REQUEST_MESSAGE):
            self.send_command(*ORIGIN_REQUEST, now, quiet=True)

    def _handle_message_TIMESYNC(self, msg: Any, now: float) -> None:
        event = self._timesync.received(msg, now)
        if event is not None:
            self._events.append(event)

    def _foreign_heartbeat(self, msg: Any) -> None:
        sysid = msg.get_srcSystem()
        if msg.autopilot == MAV_AUTOPILOT_INVALID or msg.type == MAV_TYPE_GCS:
            return  # another GCS or a peripheral, not a vehicle answering for the wrong id
        if sysid not in self._wrong_sysids and len(self._wrong_sysids) < 256:
            self._wrong_sysids.add(sysid)
            self._events.append(WrongSysid(sysid))

    def _request_position_stream(self, now: float) -> None:
        # Connected, back, or rebooted: set and read them (again).
        for msg in self._params.start(now) + self._reads.start(now):
            self._send(msg)
        self._origin.restart(now)  # connected, back, or rebooted: where is it now?
        self.quality.reset()  # after a silence or a reboot the count starts again
        self.send_command(*self._streams.start(), now)

    def _restore(self, now: float) -> None:
        self._lost = False
        self._connected = True
        self._events.append(LinkRestored())
        self._request_position_stream(now)  # the vehicle may have rebooted

    def _clock(self, now: float) -> None:
        self._now = now
        if self._epoch is None:
            self._epoch = now
            # The second heartbeat a phase into the period (a whole period at phase 0), then on
            # that grid.
            cfg = self.settings
            self._heartbeat_due = now + cfg.heartbeat_period * (cfg.phase or 1.0)

    def _boot_ms(self, now: float) -> int:
        self._clock(now)
        assert self._epoch is not None
        return int((now - self._epoch) * 1000.0) & 0xFFFFFFFF

    def _send(self, msg: Any) -> None:
        self._outbox.send(msg, self._now)

    def _queue_setpoint(
        self, now: float, mask: int, x: float, y: float, z: float, vx: float, vy: float, vz: float
    ) -> None:
        """One SET_POSITION_TARGET_LOCAL_NED queued: packed by the fast codec, or by pymavlink
        (which signs it) on a signed link."""
        boot = self._boot_ms(now)
        fast = self._fast_setpoint
        if fast is None:
            msg = self._setpoint
            msg.time_boot_ms, msg.type_mask = boot, mask
            msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz = x, y, z, vx, vy, vz
            self._send(msg)
        else:
            self._outbox.put(fast.pack(self._outbox.claim(), boot, mask, x, y, z, vx, vy, vz))
        self.counters.setpoints_sent += 1

    def _take_events(self) -> list[Event]:
        if not self._events:
            return []
        events = self._events
        self._events = []
        return events
