"""One simulated PX4 vehicle, without I/O: MAVLink datagrams and the time in, datagrams out.

:class:`Px4Vehicle` is fed datagrams and the time and hands back datagrams, like h11's
``Connection`` or aioquic's ``QuicConnection``: it never reads a clock and never touches a
socket. It speaks MAVLink 2 through pymavlink's generated codec (``MAVLink(None, …)``,
``parse_buffer``, ``msg.pack``), with the hand-made framing of
:mod:`gcs_bearing.mavlink.codec` for the hot messages (SET_POSITION_TARGET_LOCAL_NED in,
the position and attitude streams out), checked byte for byte against pymavlink there.
PX4's mode numbers are vehicle-sim's own, from PX4's source (:mod:`vehicle_sim.px4.custom_mode`).

This module holds the vehicle's construction and its message dispatch; the rest of its PX4
personality is layered under it, one concern a module: :mod:`~vehicle_sim.px4.state` (what
it shares with the fleet), :mod:`~vehicle_sim.px4.modes` (modes, arming, failsafes),
:mod:`~vehicle_sim.px4.streams` (telemetry), :mod:`~vehicle_sim.px4.commands` (COMMAND_LONG
and COMMAND_INT), :mod:`~vehicle_sim.px4.params` (parameters on the wire).

The vehicle does not integrate physics. The fleet hands it *live views* of its kinematic
state (:class:`Kinematics`, ENU) and reads back what its controllers demand
(:class:`Demand`: a velocity feed-forward, a position target with a per-axis mask and
speed limits). The fleet turns every vehicle's demand into a velocity at once
(:func:`vehicle_sim.dynamics.position_control`); :meth:`Px4Vehicle.velocity_demand_enu`
does the same for one vehicle.

Frames: the vehicle's state is ENU (z up); MAVLink's local frame is NED. Every conversion
goes through :mod:`gcs_bearing.mavlink.frames`.

Like PX4 (``mavlink_main.cpp`` fills a network buffer per loop), every call of
:meth:`Px4Vehicle.datagrams_to_send` packs all messages due into as few datagrams as the
MTU allows; clients parse several MAVLink frames per datagram.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import pymap3d
from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.mavlink.codec import decode_setpoint
from gcs_bearing.mavlink.signing import harden, rejection_kind
from vehicle_sim.dynamics import PositionLimits, position_control
from vehicle_sim.px4.commands import Px4Commands
from vehicle_sim.px4.custom_mode import LABELS, MODE_HOLD, MODE_OFFBOARD
from vehicle_sim.px4.params import PARAM_INT32, default_params, param_name
from vehicle_sim.px4.state import (
    GROUND_EPS,
    Demand,
    Home,
    Kinematics,
    Refusals,
    Signing,
    VehicleStats,
    local_frame,
)
from vehicle_sim.px4.streams import DEFAULT_INTERVALS, Stream

__all__ = ["MAX_DATAGRAM", "RECV_BUFFER", "Px4Vehicle"]

#: MTU-ish bound on one datagram of bundled frames (PX4 SITL fills up to its buffer).
MAX_DATAGRAM = 1400
#: PX4 SITL reads each datagram into ``uint8_t buf[1600 * 5]`` (``mavlink_receiver.cpp``):
#: ``recvfrom`` discards the rest of a longer one. So does the stub (one garbage count),
#: which also bounds the parsing a flood of huge datagrams can cost.
RECV_BUFFER = 1600 * 5

_LIMITS = PositionLimits()


class Px4Vehicle(Px4Commands):
    """One simulated PX4 autopilot: MAVLink in, MAVLink out, time as an argument.

    Parameters
    ----------
    sysid : int
        MAVLink system id (component id is 1, the autopilot).
    kinematics : Kinematics
        Live views of the vehicle's ENU state (the fleet keeps them current).
    demand : Demand
        Live views this vehicle writes its controllers' demand into.
    home : (lat, lon, alt)
        Geodetic position (deg, deg, m AMSL) of the estimator's local origin (PX4's EKF
        origin, ``EKF2.cpp``: where the vehicle first had a global position, its spawn
        point). LOCAL_POSITION_NED and setpoints are about it; GPS_GLOBAL_ORIGIN reports it.
    world_origin : (lat, lon, alt), optional
        Geodetic point of the ENU frame ``kinematics`` is in (the fleet's, the mission
        frame); default: ``home``. When they differ, local positions are the world's seen
        from ``home``'s tangent plane (exact between the two planes; PX4's own projection
        agrees to millimetres within a few hundred metres).
    warmup : float
        Seconds after ``now`` before the estimator has its origin and a global position
        (GPS_GLOBAL_ORIGIN first sent, GLOBAL_POSITION_INT and HOME_POSITION streamed,
        arming allowed). 0: at once.
    armed : bool
        Spawn armed (hovering in Hold) or disarmed.
    now : float
        Simulation time at creation, s.
    geodetic : callable, optional
        ``() -> (lat, lon, alt)`` of the current position; default: pymap3d on ``kinematics``
        (the fleet passes a vectorised cache instead).
    signing : Signing, optional
        MAVLink 2 signing of this link (see :class:`Signing`).
    stream_phase : float in [0, 1)
        Where in each period this vehicle's default streams fall after their first message,
        which goes at ``now`` (PX4 streams from boot). A fleet of real vehicles booted at
        different moments, so their 1 Hz streams are not in step; 0 keeps them on ``now``'s
        grid.
    refusals : Refusals, optional
        What this vehicle will not do (arming, OFFBOARD, some parameters); default: nothing.
    params : mapping of name to value, optional
        Parameters to boot with instead of PX4's defaults (a name it does not have raises
        ValueError).
    """

    __slots__ = ()  # every attribute is in VehicleCore's slots

    def __init__(
        self,
        sysid: int,
        kinematics: Kinematics,
        demand: Demand,
        *,
        home: tuple[float, float, float] = (47.397742, 8.545594, 488.0),
        armed: bool = False,
        now: float = 0.0,
        geodetic: Callable[[], tuple[float, float, float]] | None = None,
        signing: Signing | None = None,
        max_yaw_rate: float = 6.0,
        stream_phase: float = 0.0,
        world_origin: tuple[float, float, float] | None = None,
        warmup: float = 0.0,
        intervals: dict[int, float] | None = None,
        refusals: Refusals | None = None,
        params: Mapping[str, float] | None = None,
    ) -> None:
        if not 1 <= sysid <= 255:
            raise ValueError(f"sysid {sysid} out of range 1..255")
        if not 0.0 <= stream_phase < 1.0:
            raise ValueError(f"stream_phase must be in [0, 1), got {stream_phase}")
        if not warmup >= 0.0:
            raise ValueError(f"warmup must be >= 0, got {warmup}")
        self.sysid = sysid
        self.kin = kinematics
        self.demand = demand
        self.home = Home(*home)
        self._world_origin = Home(*(home if world_origin is None else world_origin))
        self._frame = local_frame(self.home, self._world_origin)
        self._origin_at = now + warmup
        self._origin_sent = False
        self._geodetic = geodetic or self._geodetic_from_pymap3d
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.mav.robust_parsing = True
        self.fast_setpoints = True  # decode_setpoint() first (False: pymavlink parses everything)
        self.stats = VehicleStats()
        self.signing = None
        if signing is not None:
            self.configure_signing(signing)
        self._outbox = []
        self._params = default_params(sysid)
        self._param_index = {p.name: k for k, p in enumerate(self._params)}
        for name, value in (params or {}).items():  # a `param set` in the startup script
            if name not in self._param_index:
                known = ", ".join(p.name for p in self._params)
                raise ValueError(f"vehicle-sim has no parameter {name!r} (it has {known})")
            param = self._params[self._param_index[name]]
            param.value = int(value) if param.type == PARAM_INT32 else float(value)
        self._refusals = Refusals() if refusals is None else refusals
        self._default_intervals = dict(DEFAULT_INTERVALS if intervals is None else intervals)
        self._streams = {mid: Stream(iv, now) for mid, iv in self._default_intervals.items()}
        # (due, msg id, generation): a heap, so a tick looks only at what is due.
        # The first of each at once; the next one period later, or stream_phase of one
        # (a grid point one period back, which _emit_streams sends at `now`).
        self._stream_heap = [
            (now - (1.0 - stream_phase) * s.interval if stream_phase else now, mid, 0)
            for mid, s in self._streams.items()
            if s.interval > 0
        ]
        heapq.heapify(self._stream_heap)
        self._next_stream = now
        self._next_state = now
        self.armed = armed
        self.mode = MODE_HOLD
        self._armed_at = now
        self._airborne_since_arm = not bool(self.kin.landed[0])
        self._touchdown_at = None
        self._rtl_phase = ""
        self._intention = MODE_HOLD  # PX4 boots in Hold (Commander.cpp, UserModeIntention)
        self._failsafe = False
        p = self.kin.position
        self._home_enu = np.array([p[0], p[1], 0.0 if p[2] > GROUND_EPS else p[2]])
        self._setpoint = None
        self._last_setpoint = None
        self._yaw = 0.0  # NED yaw, rad
        self._yaw_rate = 0.0
        self._yaw_time = now
        self._max_yaw_rate = max_yaw_rate
        self._after_ack = []  # message ids to send after the current ACK
        self.statustexts = []  # what we told clients (for tests/logs)
        self._handlers = {
            "HEARTBEAT": self._handle_message_heartbeat,
            "COMMAND_LONG": self._handle_message_command_long,
            "COMMAND_INT": self._handle_message_command_int,
            "SET_POSITION_TARGET_LOCAL_NED": self._handle_message_set_position_target_local_ned,
            "PARAM_REQUEST_READ": self._handle_message_param_request_read,
            "PARAM_REQUEST_LIST": self._handle_message_param_request_list,
            "PARAM_SET": self._handle_message_param_set,
            "PING": self._handle_message_ping,
            "TIMESYNC": self._handle_message_timesync,
            "MISSION_REQUEST_LIST": self._handle_message_mission_request_list,
            "SET_GPS_GLOBAL_ORIGIN": self._handle_message_set_gps_global_origin,
        }
        self._commands = self._command_handlers()
        self._enter_hold(now)

    # ------------------------------------------------------------------ public API

    def configure_signing(self, signing: Signing) -> None:
        """Sign outgoing frames and check incoming ones (pymavlink ``MAVLink.signing``)."""
        if len(signing.secret_key) != 32:
            raise ValueError("MAVLink 2 signing needs a 32-byte secret key")
        # pymavlink's signing, with a check that verifies before it trusts a timestamp.
        harden(
            self.mav,
            signing.secret_key,
            link_id=signing.link_id,
            allow_unsigned=signing.allow_unsigned,
        )
        self.mav.signing.timestamp = signing.initial_timestamp
        self.signing = signing

    def receive_datagram(self, data: bytes, now: float) -> None:
        """Feed one UDP datagram (one or more MAVLink frames). Never raises on bad input."""
        self.stats.datagrams += 1
        if len(data) > RECV_BUFFER:
            self.stats.garbage += 1  # the part beyond PX4's receive buffer is lost
            data = data[:RECV_BUFFER]
        if self.signing is None and self.fast_setpoints:
            setpoint = decode_setpoint(data)
            if setpoint is not None:  # the hot message, checked and counted as below
                self.stats.messages += 1
                if setpoint.target_system not in (
                    0,
                    self.sysid,
                ) or setpoint.target_component not in (0, 1):
                    self.stats.other_system += 1
                    return
                try:
                    self._handle_message_set_position_target_local_ned(setpoint, now)
                except Exception:
                    self.stats.garbage += 1
                return
        mav = self.mav
        # A datagram is self-contained: start each one with a fresh parser state.
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception:
            self.stats.garbage += 1
            return
        if mav.buf_len() > 0:
            self.stats.garbage += 1  # a truncated frame at the end
        for msg in msgs:
            name = msg.get_type()
            # UNKNOWN_<msgid>: outside the dialect, no CRC check possible
            if name == "BAD_DATA" or name.startswith("UNKNOWN"):
                if name == "BAD_DATA":
                    kind = (
                        rejection_kind(msg.data, msg.reason) if self.signing is not None else None
                    )
                    if kind == "unsigned":
                        self.stats.unsigned += 1
                    elif kind == "bad_signature":
                        self.stats.bad_signature += 1
                    else:
                        self.stats.garbage += 1
                else:
                    self.stats.unhandled += 1
                continue
            self.stats.messages += 1
            target = getattr(msg, "target_system", 0)
            if target not in (0, self.sysid):
                self.stats.other_system += 1
                continue
            if getattr(msg, "target_component", 0) not in (0, 1):
                self.stats.other_system += 1
                continue
            handler = self._handlers.get(name)
            if handler is None:
                self.stats.unhandled += 1
                continue
            try:
                handler(msg, now)
            except Exception:
                self.stats.garbage += 1

    def datagrams_to_send(self, now: float) -> list[bytes]:
        """Replies queued so far plus every telemetry message due by ``now``, bundled."""
        if not self._origin_sent and now >= self._origin_at:
            self._origin_sent = True  # EKF2 has its origin: GPS_GLOBAL_ORIGIN, once
            self._send_message(mavlink2.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, now)
        if now >= self._state_due():
            self._update_state(now)
        if now >= self._next_stream:
            self._emit_streams(now)
        if not self._outbox:
            return []
        out: list[bytes] = []
        chunk = b""
        for frame in self._outbox:
            if chunk and len(chunk) + len(frame) > MAX_DATAGRAM:
                out.append(chunk)
                chunk = b""
            chunk += frame
        out.append(chunk)
        self.stats.sent_messages += len(self._outbox)
        self.stats.sent_datagrams += len(out)
        self._outbox.clear()
        return out

    def next_timer(self) -> float:
        """The simulation time at which :meth:`datagrams_to_send` has something new."""
        t = min(self._next_stream, self._state_due())
        return t if self._origin_sent else min(t, self._origin_at)

    def _state_due(self) -> float:
        if self.mode == MODE_OFFBOARD and self._last_setpoint is not None:
            return min(self._next_state, self._last_setpoint + self.param("COM_OF_LOSS_T"))
        return self._next_state

    def has_output(self) -> bool:
        """Is a reply waiting for :meth:`datagrams_to_send`?"""
        return bool(self._outbox)

    def velocity_demand_enu(self) -> np.ndarray:
        """The velocity (ENU, m/s) this vehicle's controllers want now, before any fault."""
        d = self.demand
        return position_control(
            self.kin.position, d.velocity.copy(), d.target, d.mask, _LIMITS.gain, d.limits
        )

    @property
    def mode_name(self) -> str:
        """PX4's name of the current mode ("Hold", "Offboard"...), else its hex custom_mode."""
        label = LABELS.get(self.mode)
        return label if label is not None else hex(self.mode)

    def _geodetic_from_pymap3d(self) -> tuple[float, float, float]:
        e, n, u = self.kin.position
        o = self._world_origin
        lat, lon, alt = pymap3d.enu2geodetic(e, n, u, o.lat, o.lon, o.alt)
        return float(lat), float(lon), float(alt)

    # ------------------------------------------------------------------ message handlers
    # COMMAND_LONG and COMMAND_INT: commands.py; SET_POSITION_TARGET_LOCAL_NED: modes.py.

    def _handle_message_heartbeat(self, msg: Any, now: float) -> None:
        pass  # a GCS heartbeat: PX4 tracks it for GCS-loss failsafe, which we do not model

    def _param_value(self, index: int) -> mavlink2.MAVLink_message:
        p = self._params[index]
        return self.mav.param_value_encode(
            p.name.encode(), p.wire_value(), p.type, len(self._params), index
        )

    def _handle_message_param_request_read(self, msg: Any, now: float) -> None:
        index = int(msg.param_index)
        if index < 0:
            name = param_name(msg.param_id)
            if name not in self._param_index:
                return  # unknown parameters get no answer (PX4)
            index = self._param_index[name]
        if index >= len(self._params):
            return
        self._queue(self._param_value(index))

    def _handle_message_param_request_list(self, msg: Any, now: float) -> None:
        for k in range(len(self._params)):
            self._queue(self._param_value(k))

    def _handle_message_param_set(self, msg: Any, now: float) -> None:
        name = param_name(msg.param_id)
        if name not in self._param_index:
            return
        index = self._param_index[name]
        if name in self._refusals.params:  # not taken: the answer carries the value it keeps
            self._queue(self._param_value(index))
            return
        if not self._params[index].set_from_wire(int(msg.param_type), msg.param_value):
            self._statustext(mavlink2.MAV_SEVERITY_ERROR, f"param {name}: type mismatch")
        self._queue(self._param_value(index))
        if self.mode == MODE_HOLD:
            self.demand.limits[:] = self._position_limits()
        elif self.mode == MODE_OFFBOARD:  # the velocity limits are read from the parameters
            self.demand.limits[:] = self._offboard_limits()

    def _handle_message_ping(self, msg: Any, now: float) -> None:
        if msg.target_system == 0 and msg.target_component == 0:  # a request, not a reply
            self._queue(
                self.mav.ping_encode(
                    msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
                )
            )

    def _handle_message_timesync(self, msg: Any, now: float) -> None:
        # PX4 answers a request (tc1 == 0) with its own clock in tc1 and the request's ts1
        # echoed, so the asker measures the round trip. It asks too (the TIMESYNC stream,
        # tc1 = 0); an answer (tc1 > 0) is only counted here.
        if msg.tc1 == 0:
            self._queue(self.mav.timesync_encode(int(now * 1e9), msg.ts1))
        elif msg.tc1 > 0:
            self.stats.timesync_answers += 1

    def _handle_message_set_gps_global_origin(self, msg: Any, now: float) -> None:
        # EKF2.cpp: the origin moves; local positions are about the new one from now on.
        self.home = Home(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
        self._frame = local_frame(self.home, self._world_origin)
        if self._origin_sent:
            self._origin_sent = False  # a new GPS_GLOBAL_ORIGIN at the next send

    def _handle_message_mission_request_list(self, msg: Any, now: float) -> None:
        self._queue(
            self.mav.mission_count_encode(
                msg.get_srcSystem(), msg.get_srcComponent(), 0, getattr(msg, "mission_type", 0)
            )
        )
