"""A simulated PX4 vehicle's telemetry: which messages it streams, how often, and what they say.

Like PX4, the vehicle streams from boot and changes a stream's rate on SET_MESSAGE_INTERVAL
(param 2 in µs; -1 off, 0 back to the default), per link (here: per vehicle); REQUEST_MESSAGE
sends one message right after its COMMAND_ACK. The default set, :data:`DEFAULT_INTERVALS`, is
PX4's for a link in ONBOARD mode (``mavlink_main.cpp``, ``configure_streams``: what SITL's
offboard/companion port gets); :data:`MINIMAL_INTERVALS` is a cheaper set (vehicle-sim
``--streams minimal``). A stream is never faster than the data behind it: the estimator's
outputs (LOCAL_POSITION_NED, GLOBAL_POSITION_INT) at most :data:`ESTIMATOR_MAX_RATE`.
GPS_GLOBAL_ORIGIN is no stream (``streams/GPS_GLOBAL_ORIGIN.hpp``): sent once when the
estimator gets its origin, again whenever it changes, and on REQUEST_MESSAGE. Until the
estimator has a global position (the warm-up), GLOBAL_POSITION_INT and HOME_POSITION are not
sent and GPS_GLOBAL_ORIGIN is not available; LOCAL_POSITION_NED streams all along (PX4 sends
it valid or not). TIMESYNC is PX4's request (tc1 = 0) at 10 Hz.

Every stream keeps its phase: a fleet's vehicles were "booted" at different moments
(``stream_phase``), so their 1 Hz messages do not go out in one burst. The hot streams
(LOCAL_POSITION_NED, ATTITUDE, ATTITUDE_QUATERNION, GLOBAL_POSITION_INT) are framed by
:class:`gcs_bearing.mavlink.codec.FastPacker` on an unsigned link; a signed link packs
through pymavlink, which signs. Positions and velocities leave ENU for NED through
:mod:`gcs_bearing.mavlink.frames`.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import pymap3d
from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.mavlink.codec import FastPacker
from gcs_bearing.mavlink.frames import enu_to_ned_tuple
from vehicle_sim.px4.custom_mode import MODE_LAND, MODE_RTL, MODE_TAKEOFF, heartbeat_base_mode
from vehicle_sim.px4.modes import Px4Modes

if TYPE_CHECKING:
    from vehicle_sim.px4.commands import Command

__all__ = [
    "DEFAULT_INTERVALS",
    "ESTIMATOR_MAX_RATE",
    "GRAVITY",
    "MINIMAL_INTERVALS",
    "Px4Streams",
    "Stream",
]

GRAVITY = 9.80665

_ID = mavlink2
#: PX4's streams on a link in ONBOARD mode, with their default intervals (s)
#: (``mavlink_main.cpp``, ``configure_streams``). 0 interval: off.
DEFAULT_INTERVALS: dict[int, float] = {
    _ID.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    _ID.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1.0 / 30.0,
    _ID.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 1.0 / 50.0,
    _ID.MAVLINK_MSG_ID_ATTITUDE: 1.0 / 100.0,
    _ID.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 1.0 / 50.0,
    _ID.MAVLINK_MSG_ID_HIGHRES_IMU: 1.0 / 50.0,
    _ID.MAVLINK_MSG_ID_ALTITUDE: 1.0 / 10.0,
    _ID.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0 / 5.0,
    _ID.MAVLINK_MSG_ID_SYS_STATUS: 1.0 / 5.0,
    _ID.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0 / 0.5,
    _ID.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    _ID.MAVLINK_MSG_ID_TIMESYNC: 1.0 / 10.0,
    _ID.MAVLINK_MSG_ID_HOME_POSITION: 1.0 / 0.5,
}

#: The cheaper set vehicle-sim streamed before (``--streams minimal``).
MINIMAL_INTERVALS: dict[int, float] = {
    _ID.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    _ID.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1.0 / 50.0,
    _ID.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 1.0 / 10.0,
    _ID.MAVLINK_MSG_ID_ATTITUDE: 1.0 / 10.0,
    _ID.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 1.0 / 10.0,
    _ID.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    _ID.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    _ID.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    _ID.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    _ID.MAVLINK_MSG_ID_HOME_POSITION: 0.0,  # on request (SET_MESSAGE_INTERVAL may enable)
}

#: The estimator's outputs are published at about 100 Hz: no faster stream of them, Hz.
ESTIMATOR_MAX_RATE = 100.0
_ESTIMATOR_STREAMS = frozenset(
    {_ID.MAVLINK_MSG_ID_LOCAL_POSITION_NED, _ID.MAVLINK_MSG_ID_GLOBAL_POSITION_INT}
)
#: Sent only once the estimator has a global position.
_NEEDS_GLOBAL = frozenset(
    {
        _ID.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        _ID.MAVLINK_MSG_ID_HOME_POSITION,
        _ID.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
    }
)

_CAPABILITIES = (
    mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
#: PX4 v1.15.0 release: major.minor.patch.type (type 255 = official release).
_FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255

_SENSORS = (
    mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink2.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink2.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink2.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink2.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink2.MAV_SYS_STATUS_SENSOR_BATTERY
)
_ACCEPTED: int = mavlink2.MAV_RESULT_ACCEPTED
_DENIED: int = mavlink2.MAV_RESULT_DENIED
_TEMP_REJECTED: int = mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
_LANDED_ON_GROUND: int = mavlink2.MAV_LANDED_STATE_ON_GROUND
_LANDED_IN_AIR: int = mavlink2.MAV_LANDED_STATE_IN_AIR
_LANDED_TAKEOFF: int = mavlink2.MAV_LANDED_STATE_TAKEOFF
_LANDED_LANDING: int = mavlink2.MAV_LANDED_STATE_LANDING

#: Messages that are no stream (SET_MESSAGE_INTERVAL is DENIED for them).
_NOT_STREAMS = frozenset(
    {_ID.MAVLINK_MSG_ID_AUTOPILOT_VERSION, _ID.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN}
)

_LPN_PACKER = FastPacker(mavlink2.MAVLink_local_position_ned_message)
_ATT_PACKER = FastPacker(mavlink2.MAVLink_attitude_message)
_GPI_PACKER = FastPacker(mavlink2.MAVLink_global_position_int_message)
_ATQ_PACKER = FastPacker(mavlink2.MAVLink_attitude_quaternion_message)


@dataclass(slots=True)
class Stream:
    """One message's stream: its interval and the generation its heap entries belong to."""

    interval: float  # s; <= 0: off
    next_due: float
    generation: int = 0


class Px4Streams(Px4Modes):
    """The telemetry of :class:`~vehicle_sim.px4.vehicle.Px4Vehicle`, and the commands that
    set it (SET_MESSAGE_INTERVAL, REQUEST_MESSAGE)."""

    __slots__ = ()

    def _emit_streams(self, now: float) -> None:
        heap = self._stream_heap
        streams = self._streams
        while heap and heap[0][0] <= now:  # each pass pushes a due time > now: bounded
            due, mid, gen = heapq.heappop(heap)
            s = streams[mid]
            if gen != s.generation or s.interval <= 0.0:
                continue  # superseded by SET_MESSAGE_INTERVAL
            self._send_message(mid, now)
            due += s.interval
            if due <= now:  # fell behind: skip what was missed (no burst), keep the phase grid
                due += s.interval * math.ceil((now - due) / s.interval + 1e-9)
            s.next_due = due
            heapq.heappush(heap, (due, mid, gen))
        self._next_stream = heap[0][0] if heap else math.inf

    def _send_message(self, mid: int, now: float) -> bool:
        emit = self._emitters.get(mid)
        if emit is None:
            return False
        if mid in _NEEDS_GLOBAL and now < self._origin_at:
            return False  # no global position yet
        emit(self, now)
        return True

    # ------------------------------------------------------------------ emitters

    def _emit_heartbeat(self, now: float) -> None:
        base = heartbeat_base_mode(self.mode, self.armed)
        status = mavlink2.MAV_STATE_ACTIVE if self.armed else mavlink2.MAV_STATE_STANDBY
        self._queue(
            self.mav.heartbeat_encode(
                mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, base, self.mode, status, 3
            )
        )

    def _emit_local_position_ned(self, now: float) -> None:
        if self._frame is None:
            x, y, z = enu_to_ned_tuple(self.kin.position)
            vx, vy, vz = enu_to_ned_tuple(self.kin.velocity)
        else:  # about the vehicle's own origin
            x, y, z = enu_to_ned_tuple(self._world_to_local(self.kin.position))
            vx, vy, vz = enu_to_ned_tuple(self._world_vector_to_local(self.kin.velocity))
        if self.mav.signing.sign_outgoing:
            self._queue(
                self.mav.local_position_ned_encode(self._time_boot_ms(now), x, y, z, vx, vy, vz)
            )
            return
        self._outbox.append(
            _LPN_PACKER.pack(self.mav, self._time_boot_ms(now), x, y, z, vx, vy, vz)
        )

    def _attitude(self, now: float) -> tuple[float, float, float]:
        """(roll, pitch, yaw) NED/FRD: tilt from the commanded acceleration, yaw from setpoints."""
        self._update_yaw(now)
        north, east, _down = enu_to_ned_tuple(self.kin.acceleration)
        cy, sy = math.cos(self._yaw), math.sin(self._yaw)
        fwd = north * cy + east * sy
        right = -north * sy + east * cy
        return math.atan2(right, GRAVITY), math.atan2(-fwd, GRAVITY), self._yaw

    def _emit_attitude(self, now: float) -> None:
        roll, pitch, yaw = self._attitude(now)
        values = (self._time_boot_ms(now), roll, pitch, yaw, 0.0, 0.0, self._yaw_rate)
        if self.mav.signing.sign_outgoing:
            self._queue(self.mav.attitude_encode(*values))
        else:
            self._outbox.append(_ATT_PACKER.pack(self.mav, *values))

    def _emit_attitude_quaternion(self, now: float) -> None:
        roll, pitch, yaw = self._attitude(now)
        cr, sr = math.cos(roll / 2), math.sin(roll / 2)
        cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
        cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
        q = (
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        )
        if self.mav.signing.sign_outgoing:
            self._queue(
                self.mav.attitude_quaternion_encode(
                    self._time_boot_ms(now), *q, 0.0, 0.0, self._yaw_rate, [0.0, 0.0, 0.0, 0.0]
                )
            )
        else:  # repr_offset_q (float[4]) flattened, zero
            self._outbox.append(
                _ATQ_PACKER.pack(
                    self.mav,
                    self._time_boot_ms(now),
                    *q,
                    0.0,
                    0.0,
                    self._yaw_rate,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                )
            )

    def _emit_global_position_int(self, now: float) -> None:
        lat, lon, alt = self._geodetic()
        up = float(self.kin.position[2] - self._home_enu[2])  # above home
        vx, vy, vz = enu_to_ned_tuple(self.kin.velocity)
        hdg = round(math.degrees(self._yaw) * 100.0) % 36000
        values = (
            self._time_boot_ms(now),
            round(lat * 1e7),
            round(lon * 1e7),
            round(alt * 1000.0),
            round(up * 1000.0),
            _i16(vx * 100.0),
            _i16(vy * 100.0),
            _i16(vz * 100.0),
            hdg,
        )
        if self.mav.signing.sign_outgoing:
            self._queue(self.mav.global_position_int_encode(*values))
        else:
            self._outbox.append(_GPI_PACKER.pack(self.mav, *values))

    def _emit_extended_sys_state(self, now: float) -> None:
        if self.landed:
            state = _LANDED_ON_GROUND
        elif self.mode == MODE_TAKEOFF:
            state = _LANDED_TAKEOFF
        elif self.mode == MODE_LAND or (self.mode == MODE_RTL and self._rtl_phase == "land"):
            state = _LANDED_LANDING
        else:
            state = _LANDED_IN_AIR
        self._queue(self.mav.extended_sys_state_encode(mavlink2.MAV_VTOL_STATE_UNDEFINED, state))

    def _emit_sys_status(self, now: float) -> None:
        self._queue(
            self.mav.sys_status_encode(
                _SENSORS, _SENSORS, _SENSORS, 200, 16200, -1, 100, 0, 0, 0, 0, 0, 0
            )
        )

    def _emit_battery_status(self, now: float) -> None:
        self._queue(
            self.mav.battery_status_encode(
                0,
                mavlink2.MAV_BATTERY_FUNCTION_ALL,
                mavlink2.MAV_BATTERY_TYPE_LIPO,
                32767,
                [4050, 4050, 4050, 4050] + [65535] * 6,
                -1,
                -1,
                -1,
                100,
                0,
                mavlink2.MAV_BATTERY_CHARGE_STATE_OK,
            )
        )

    def _emit_gps_raw_int(self, now: float) -> None:
        lat, lon, alt = self._geodetic()
        north, east, _down = enu_to_ned_tuple(self.kin.velocity)
        ground = math.hypot(east, north)
        cog = (
            round(math.degrees(math.atan2(east, north)) * 100.0) % 36000 if ground > 0.1 else 65535
        )  # course over ground, cdeg from north
        self._queue(
            self.mav.gps_raw_int_encode(
                int(now * 1e6),
                mavlink2.GPS_FIX_TYPE_3D_FIX,
                round(lat * 1e7),
                round(lon * 1e7),
                round(alt * 1000.0),
                80,
                120,
                min(int(ground * 100.0), 65534),
                cog,
                12,
                round(alt * 1000.0),
                500,
                800,
                200,
                0,
                0,
            )
        )

    def _emit_home_position(self, now: float) -> None:
        w = self._world_origin
        he, hn, hu = (float(v) for v in self._home_enu)
        lat, lon, alt = pymap3d.enu2geodetic(he, hn, hu, w.lat, w.lon, w.alt)
        x, y, z = enu_to_ned_tuple(self._world_to_local(self._home_enu))
        self._queue(
            self.mav.home_position_encode(
                round(float(lat) * 1e7),
                round(float(lon) * 1e7),
                round(float(alt) * 1000.0),
                x,
                y,
                z,
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                0.0,
                0.0,
                int(now * 1e6),
            )
        )

    def _emit_gps_global_origin(self, now: float) -> None:
        h = self.home
        self._queue(
            self.mav.gps_global_origin_encode(
                round(h.lat * 1e7), round(h.lon * 1e7), round(h.alt * 1000.0), int(now * 1e6)
            )
        )

    def _emit_timesync(self, now: float) -> None:
        self._queue(self.mav.timesync_encode(0, int(now * 1e9)))  # a request: tc1 = 0

    def _emit_highres_imu(self, now: float) -> None:
        roll, pitch, _yaw = self._attitude(now)
        # specific force in FRD: the thrust that tilts the vehicle and holds it up
        down = enu_to_ned_tuple(self.kin.acceleration)[2]
        alt = float(self._geodetic()[2]) if now >= self._origin_at else self.home.alt
        pressure = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588
        self._queue(
            self.mav.highres_imu_encode(
                int(now * 1e6),
                -GRAVITY * math.sin(pitch),
                GRAVITY * math.sin(roll) * math.cos(pitch),
                -GRAVITY * math.cos(roll) * math.cos(pitch) + down,
                0.0,
                0.0,
                self._yaw_rate,
                0.21,
                0.0,
                0.43,
                pressure,
                0.0,
                alt,
                25.0,
                0x1FFF,
                0,
            )
        )

    def _emit_altitude(self, now: float) -> None:
        alt_amsl = self._world_origin.alt + float(self.kin.position[2])
        local = -enu_to_ned_tuple(self._world_to_local(self.kin.position))[2]
        relative = float(self.kin.position[2] - self._home_enu[2])
        self._queue(
            self.mav.altitude_encode(
                int(now * 1e6), alt_amsl, alt_amsl, local, relative, math.nan, math.nan
            )
        )

    def _emit_autopilot_version(self, now: float) -> None:
        self._queue(
            self.mav.autopilot_version_encode(
                _CAPABILITIES,
                _FLIGHT_SW_VERSION,
                0,
                0,
                0,
                [0] * 8,
                [0] * 8,
                [0] * 8,
                0,
                0,
                0x5158_0000 + self.sysid,
            )
        )

    _emitters: ClassVar[dict[int, Callable[[Px4Streams, float], None]]] = {
        mavlink2.MAVLINK_MSG_ID_HEARTBEAT: _emit_heartbeat,
        mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _emit_local_position_ned,
        mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _emit_global_position_int,
        mavlink2.MAVLINK_MSG_ID_ATTITUDE: _emit_attitude,
        mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: _emit_attitude_quaternion,
        mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _emit_extended_sys_state,
        mavlink2.MAVLINK_MSG_ID_SYS_STATUS: _emit_sys_status,
        mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS: _emit_battery_status,
        mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT: _emit_gps_raw_int,
        mavlink2.MAVLINK_MSG_ID_HOME_POSITION: _emit_home_position,
        mavlink2.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: _emit_gps_global_origin,
        mavlink2.MAVLINK_MSG_ID_TIMESYNC: _emit_timesync,
        mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU: _emit_highres_imu,
        mavlink2.MAVLINK_MSG_ID_ALTITUDE: _emit_altitude,
        mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION: _emit_autopilot_version,
    }

    # ------------------------------------------------------------------ stream commands
    # Each returns the MAV_RESULT; messages to send after the ACK go to self._after_ack.

    def _command_set_message_interval(self, cmd: Command, now: float) -> int:
        mid = int(cmd.params[0])
        interval_us = float(cmd.params[1])
        if mid not in self._emitters or mid in _NOT_STREAMS:
            return _DENIED
        stream = self._streams.setdefault(mid, Stream(0.0, now))
        if interval_us < 0:
            stream.interval = 0.0
        elif interval_us == 0:
            stream.interval = self._default_intervals.get(mid, 0.0)
        else:
            stream.interval = interval_us * 1e-6
        if mid in _ESTIMATOR_STREAMS and stream.interval > 0.0:
            stream.interval = max(stream.interval, 1.0 / ESTIMATOR_MAX_RATE)
        stream.generation += 1
        stream.next_due = now
        if stream.interval > 0.0:
            heapq.heappush(self._stream_heap, (now, mid, stream.generation))
            self._next_stream = min(self._next_stream, now)
        return _ACCEPTED

    def _command_request_message(self, cmd: Command, now: float) -> int:
        mid = int(cmd.params[0])
        if mid not in self._emitters:
            return _DENIED
        if mid in _NEEDS_GLOBAL and now < self._origin_at:
            return _TEMP_REJECTED  # nothing to send yet (no origin, no global position)
        self._deferred(mid, now)
        return _ACCEPTED

    def _command_request_autopilot_capabilities(self, cmd: Command, now: float) -> int:
        self._deferred(mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION, now)
        return _ACCEPTED

    def _deferred(self, mid: int, now: float) -> None:
        """Send message ``mid`` right after this command's COMMAND_ACK."""
        self._after_ack.append(mid)


def _i16(x: float) -> int:
    """``x`` rounded into an int16 field."""
    return max(-32768, min(32767, round(x)))
