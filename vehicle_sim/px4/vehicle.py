"""The PX4 personality of one simulated vehicle, without I/O.

:class:`Px4Vehicle` is fed datagrams and the time and hands back datagrams, like h11's
``Connection`` or aioquic's ``QuicConnection``: it never reads a clock and never touches a
socket. It speaks MAVLink 2 through pymavlink's generated codec (``MAVLink(None, …)``,
``parse_buffer``, ``msg.pack``), with struct-level fast paths for the hot messages
(:class:`FastPacker` out, :func:`decode_setpoint` in) that tests check against it. What PX4 does, and what MAVSDK 4.1, pymavlink and MAVProxy
expect of it, is in ``shared/PX4-FACTS.md``; this file follows it.

The vehicle does not integrate physics. The fleet hands it *live views* of its kinematic
state (:class:`Kinematics`, ENU) and reads back what its controllers demand
(:class:`Demand`: a velocity feed-forward, a position target with a per-axis mask and
speed limits). The fleet turns every vehicle's demand into a velocity at once
(:func:`vehicle_sim.dynamics.position_control`); :meth:`Px4Vehicle.velocity_demand_enu`
does the same for one vehicle.

Frames: the vehicle's state is ENU (z up); MAVLink's local frame is NED. Every conversion
in vehicle_sim goes through :func:`enu_to_ned` / :func:`ned_to_enu` here.

Like PX4 (``mavlink_main.cpp`` fills a network buffer per loop), every call of
:meth:`Px4Vehicle.datagrams_to_send` packs all messages due into as few datagrams as the
MTU allows; clients parse several MAVLink frames per datagram.
"""

from __future__ import annotations

import collections
import heapq
import math
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import pymap3d
from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.mavlink.signing import harden, rejection_kind
from vehicle_sim.dynamics import PositionLimits, position_control

__all__ = [
    "MODE_HOLD",
    "MODE_LAND",
    "MODE_MISSION",
    "MODE_OFFBOARD",
    "MODE_RTL",
    "MODE_TAKEOFF",
    "Demand",
    "FastPacker",
    "Kinematics",
    "Px4Vehicle",
    "SetpointFields",
    "Signing",
    "VehicleStats",
    "decode_setpoint",
    "enu_to_ned",
    "ned_to_enu",
    "px4_custom_mode",
]

# --------------------------------------------------------------------------- frames


def enu_to_ned(v: np.ndarray) -> np.ndarray:
    """ENU ``(..., 3)`` -> NED ``(..., 3)``: north = y, east = x, down = -z."""
    v = np.asarray(v, dtype=float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def ned_to_enu(v: np.ndarray) -> np.ndarray:
    """NED ``(..., 3)`` -> ENU ``(..., 3)``: x = east, y = north, z = -down."""
    v = np.asarray(v, dtype=float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


#: NED axis k is ENU axis _NED_TO_ENU_AXIS[k] (the permutation is its own inverse).
_NED_TO_ENU_AXIS = (1, 0, 2)

# --------------------------------------------------------------------------- PX4 modes


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's HEARTBEAT ``custom_mode``: ``(main << 16) | (sub << 24)``."""
    return (main << 16) | (sub << 24)


MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD = 1, 2, 3, 4, 5, 6
MAIN_STABILIZED, MAIN_RATTITUDE = 7, 8
SUB_READY, SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 1, 2, 3, 4, 5, 6

MODE_HOLD = px4_custom_mode(MAIN_AUTO, SUB_LOITER)  # 50593792
MODE_TAKEOFF = px4_custom_mode(MAIN_AUTO, SUB_TAKEOFF)
MODE_LAND = px4_custom_mode(MAIN_AUTO, SUB_LAND)
MODE_RTL = px4_custom_mode(MAIN_AUTO, SUB_RTL)
MODE_MISSION = px4_custom_mode(MAIN_AUTO, SUB_MISSION)
MODE_OFFBOARD = px4_custom_mode(MAIN_OFFBOARD)  # 393216

_MODE_NAMES = {MODE_HOLD: "Hold", MODE_TAKEOFF: "Takeoff", MODE_LAND: "Land",
               MODE_RTL: "Return", MODE_MISSION: "Mission", MODE_OFFBOARD: "Offboard"}

# MAVLink constants used below, by name.
_ACCEPTED: int = mavlink2.MAV_RESULT_ACCEPTED
_TEMP_REJECTED: int = mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
_DENIED: int = mavlink2.MAV_RESULT_DENIED
_UNSUPPORTED: int = mavlink2.MAV_RESULT_UNSUPPORTED
_FAILED: int = mavlink2.MAV_RESULT_FAILED
_FORCE_DISARM = 21196
_PARAM_REAL32: int = mavlink2.MAV_PARAM_TYPE_REAL32
_PARAM_INT32: int = mavlink2.MAV_PARAM_TYPE_INT32
_LANDED_ON_GROUND: int = mavlink2.MAV_LANDED_STATE_ON_GROUND
_LANDED_IN_AIR: int = mavlink2.MAV_LANDED_STATE_IN_AIR
_LANDED_TAKEOFF: int = mavlink2.MAV_LANDED_STATE_TAKEOFF
_LANDED_LANDING: int = mavlink2.MAV_LANDED_STATE_LANDING

#: MTU-ish bound on one datagram of bundled frames (PX4 SITL fills up to its buffer).
MAX_DATAGRAM = 1400
#: PX4 SITL reads each datagram into ``uint8_t buf[1600 * 5]`` (``mavlink_receiver.cpp``):
#: ``recvfrom`` discards the rest of a longer one. So does the stub (one garbage count),
#: which also bounds the parsing a flood of huge datagrams can cost.
RECV_BUFFER = 1600 * 5
#: A setpoint stream is live when no gap exceeds this (2 Hz, PX4 docs), s.
STREAM_MAX_GAP = 0.5
#: ... and it has lasted this long ("about 1 s" of stream before the switch), s.
STREAM_MIN_DURATION = 0.9
#: How often the mode state machine is looked at (takeoff reached, touchdown, …), s.
STATE_PERIOD = 0.02
#: Below this altitude (m up), with no upward demand, a vehicle counts as on the ground.
GROUND_EPS = 0.02
#: Land: PX4 descends faster above MPC_LAND_ALT2 (m) and at MPC_LAND_SPEED below it.
LAND_ALT2 = 5.0
#: Auto yaw rate toward a yaw setpoint, rad/s (MPC_YAWRAUTO_MAX ~ 45 deg/s).
YAW_RATE_AUTO = math.radians(45.0)
GRAVITY = 9.80665


# --------------------------------------------------------------------------- shared state


@dataclass(slots=True)
class Kinematics:
    """Live views of one vehicle's physical state (ENU), written by the fleet.

    ``position`` (3,) m, ``velocity`` (3,) m/s, ``acceleration`` (3,) m/s² (of the
    velocity reference; gives the tilt), ``landed`` (1,) bool.
    """

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    landed: np.ndarray

    @classmethod
    def standalone(cls, position: Sequence[float] = (0.0, 0.0, 0.0), landed: bool | None = None) -> Kinematics:
        p = np.array(position, dtype=float)
        on_ground = bool(p[2] <= GROUND_EPS) if landed is None else landed
        return cls(p, np.zeros(3), np.zeros(3), np.array([on_ground]))


@dataclass(slots=True)
class Demand:
    """Live views of what one vehicle's controllers want, read by the fleet.

    ``velocity`` (3,) ENU feed-forward m/s; ``target`` (3,) ENU position m; ``mask`` (3,)
    1 where the axis is position-controlled; ``limits`` (3,) [horizontal, up, down] m/s;
    ``armed`` (1,) bool.
    """

    velocity: np.ndarray
    target: np.ndarray
    mask: np.ndarray
    limits: np.ndarray
    armed: np.ndarray

    @classmethod
    def standalone(cls) -> Demand:
        return cls(np.zeros(3), np.zeros(3), np.zeros(3), np.full(3, np.inf), np.zeros(1, dtype=bool))


@dataclass(slots=True)
class VehicleStats:
    """Counters of one vehicle's link (never raise: count)."""

    datagrams: int = 0
    messages: int = 0
    garbage: int = 0  # datagrams or frames that did not decode
    other_system: int = 0  # addressed to another sysid/component
    unhandled: int = 0  # valid messages we do not act on
    unsigned: int = 0  # signing on: frames without a signature, dropped
    bad_signature: int = 0  # signing on: wrong key, replayed or stale timestamp, dropped
    commands: int = 0
    setpoints: int = 0
    sent_datagrams: int = 0
    sent_messages: int = 0


@dataclass(frozen=True, slots=True)
class _Command:
    command: int
    params: tuple[float, float, float, float, float, float, float]
    source_system: int
    source_component: int


@dataclass(frozen=True, slots=True)
class Signing:
    """MAVLink 2 signing configuration (the hook a later issue fills in).

    Applied to pymavlink's ``MAVLink.signing``: ``secret_key`` (32 bytes), ``link_id``,
    ``initial_timestamp`` (10 µs units since 2015-01-01), ``allow_unsigned`` (accept
    unsigned packets too).
    """

    secret_key: bytes = field(repr=False)  # never in a repr, log or message
    link_id: int = 0
    initial_timestamp: int = 0
    allow_unsigned: bool = False


# --------------------------------------------------------------------------- fast packing


class FastPacker:
    """MAVLink 2 framing of one message type from wire-ordered field values.

    Does exactly what pymavlink's ``MAVLink_message._pack`` does (payload in wire order,
    trailing zero bytes stripped, X.25 CRC with CRC_EXTRA via pymavlink's ``x25crc``) but
    without building a message object. Unsigned frames only; a signing link uses pymavlink.
    ``tests/test_vehicle_px4.py`` checks it byte for byte against pymavlink.
    """

    __slots__ = ("_crc_extra", "_header", "_payload", "msg_id")

    def __init__(self, message_class: type[mavlink2.MAVLink_message]) -> None:
        self.msg_id = int(message_class.id)
        self._payload = struct.Struct(message_class.unpacker.format)
        self._crc_extra = bytes([message_class.crc_extra])
        self._header = struct.Struct("<BBBBBBBHB")

    @staticmethod
    def wire_order(message_class: type[mavlink2.MAVLink_message]) -> list[str]:
        """Field names in the order :meth:`pack` takes them (array fields take one value per element)."""
        return list(message_class.ordered_fieldnames)

    def pack(self, mav: mavlink2.MAVLink, *values: Any) -> bytes:
        payload = self._payload.pack(*values)
        n = len(payload)
        while n > 1 and payload[n - 1] == 0:
            n -= 1
        header = self._header.pack(253, n, 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                                   self.msg_id & 0xFFFF, self.msg_id >> 16)
        body = header + payload[:n]
        if _mcrf4xx is not None:
            crc = _mcrf4xx(body[1:] + self._crc_extra, 0xFFFF)
        else:  # pragma: no cover - pymavlink without fastcrc
            crc = mavlink2.x25crc(body[1:] + self._crc_extra).crc
        mav.seq = (mav.seq + 1) & 0xFF
        return body + struct.pack("<H", crc)


#: fastcrc's CRC-16/MCRF4XX, the function pymavlink's x25crc itself calls (None without fastcrc).
_mcrf4xx = getattr(mavlink2, "mcrf4xx", None)


_SP = mavlink2.MAVLink_set_position_target_local_ned_message
#: A decoded SET_POSITION_TARGET_LOCAL_NED: pymavlink's field names, in wire order (read from
#: its generated class, not restated).
SetpointFields = collections.namedtuple("SetpointFields", _SP.ordered_fieldnames)
_SP_PAYLOAD = struct.Struct(_SP.unpacker.format)
_SP_MSGID = bytes((_SP.id & 0xFF, (_SP.id >> 8) & 0xFF, _SP.id >> 16))
_SP_CRC_EXTRA = bytes([_SP.crc_extra])


def decode_setpoint(data: bytes) -> SetpointFields | None:
    """``data`` if it is exactly one unsigned MAVLink 2 SET_POSITION_TARGET_LOCAL_NED frame
    with a good CRC, decoded as pymavlink decodes it (a zero-trimmed payload padded back);
    else None, and the caller hands the datagram to pymavlink's parser, which sorts out and
    counts whatever else it is. An offboard client streams one of these per vehicle per
    tick, so they skip the byte-at-a-time parser; ``tests/test_vehicle_px4.py`` checks this
    against pymavlink."""
    if _mcrf4xx is None or len(data) < 13 or data[0] != 0xFD or data[2] != 0:
        return None
    n = data[1]
    if len(data) != 12 + n or n > _SP_PAYLOAD.size or data[7:10] != _SP_MSGID:
        return None
    if _mcrf4xx(data[1:10 + n] + _SP_CRC_EXTRA, 0xFFFF) != data[10 + n] | (data[11 + n] << 8):
        return None
    payload = data[10:10 + n]
    if n < _SP_PAYLOAD.size:
        payload += bytes(_SP_PAYLOAD.size - n)
    return SetpointFields._make(_SP_PAYLOAD.unpack(payload))

_LPN_PACKER = FastPacker(mavlink2.MAVLink_local_position_ned_message)
_ATT_PACKER = FastPacker(mavlink2.MAVLink_attitude_message)
_GPI_PACKER = FastPacker(mavlink2.MAVLink_global_position_int_message)
_ATQ_PACKER = FastPacker(mavlink2.MAVLink_attitude_quaternion_message)

# --------------------------------------------------------------------------- parameters


@dataclass(slots=True)
class _Param:
    name: str
    type: int
    value: float | int


def _default_params(sysid: int) -> list[_Param]:
    return [
        _Param("MAV_SYS_ID", _PARAM_INT32, sysid),
        _Param("COM_OF_LOSS_T", _PARAM_REAL32, 1.0),
        # PX4's default is 0 (Position); without RC a companion-computer setup uses 5.
        _Param("COM_OBL_RC_ACT", _PARAM_INT32, 5),
        _Param("MIS_TAKEOFF_ALT", _PARAM_REAL32, 2.5),
        _Param("MPC_TKO_SPEED", _PARAM_REAL32, 1.5),
        _Param("MPC_LAND_SPEED", _PARAM_REAL32, 0.7),
        _Param("MPC_XY_CRUISE", _PARAM_REAL32, 5.0),
        _Param("MPC_Z_VEL_MAX_UP", _PARAM_REAL32, 3.0),
        _Param("MPC_Z_VEL_MAX_DN", _PARAM_REAL32, 1.5),
        _Param("RTL_RETURN_ALT", _PARAM_REAL32, 30.0),
        _Param("COM_DISARM_LAND", _PARAM_REAL32, 2.0),
        _Param("COM_DISARM_PRFLT", _PARAM_REAL32, 10.0),
    ]


def _int_to_float_bits(value: int) -> float:
    """INT32 parameter on the wire: the int's bytes in the float field (byte-wise)."""
    return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])


def _float_bits_to_int(value: float) -> int:
    return int(struct.unpack("<i", struct.pack("<f", value))[0])


# --------------------------------------------------------------------------- the vehicle

#: Streams PX4 sends unasked, with their default intervals (s). 0 interval: off.
_DEFAULT_INTERVALS: dict[int, float] = {
    mavlink2.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1.0 / 50.0,
    mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 1.0 / 10.0,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE: 1.0 / 10.0,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 1.0 / 10.0,
    mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mavlink2.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    mavlink2.MAVLINK_MSG_ID_HOME_POSITION: 0.0,  # on request (SET_MESSAGE_INTERVAL may enable)
}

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


@dataclass(slots=True)
class _Stream:
    interval: float  # s; <= 0: off
    next_due: float
    generation: int = 0


@dataclass(slots=True)
class _Setpoint:
    """The last SET_POSITION_TARGET_LOCAL_NED, converted to ENU."""

    target: np.ndarray
    mask: np.ndarray  # position-controlled axes (ENU)
    velocity: np.ndarray
    uses_position: bool
    yaw: float | None  # NED yaw, rad
    yaw_rate: float | None


@dataclass(slots=True)
class _Home:
    lat: float
    lon: float
    alt: float


class Px4Vehicle:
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
        Geodetic position (deg, deg, m AMSL) of the local ENU origin.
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
        different moments, so their 1 Hz streams are not in step; 0 keeps them on ``now``'s grid.
    """

    # Slots: 33 attributes are past CPython's shared-key instance dicts (30), and the
    # fleet visits every vehicle at 50 Hz.
    __slots__ = ("_after_ack", "_airborne_since_arm", "_armed_at", "_commands", "_geodetic",
                 "_handlers", "_last_setpoint", "_max_yaw_rate", "_next_state", "_next_stream",
                 "_outbox", "_param_index", "_params", "_rtl_phase", "_setpoint", "_stream_heap",
                 "_stream_start", "_streams", "_touchdown_at", "_yaw", "_yaw_rate", "_yaw_time",
                 "armed", "demand", "fast_setpoints", "home", "kin", "mav", "mode", "signing", "stats",
                 "statustexts", "sysid")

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
    ) -> None:
        if not 1 <= sysid <= 255:
            raise ValueError(f"sysid {sysid} out of range 1..255")
        if not 0.0 <= stream_phase < 1.0:
            raise ValueError(f"stream_phase must be in [0, 1), got {stream_phase}")
        self.sysid = sysid
        self.kin = kinematics
        self.demand = demand
        self.home = _Home(*home)
        self._geodetic = geodetic or self._geodetic_from_pymap3d
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.mav.robust_parsing = True
        self.fast_setpoints = True  # decode_setpoint() first (False: pymavlink parses everything)
        self.stats = VehicleStats()
        self.signing: Signing | None = None
        if signing is not None:
            self.configure_signing(signing)
        self._outbox: list[bytes] = []
        self._params = _default_params(sysid)
        self._param_index = {p.name: k for k, p in enumerate(self._params)}
        self._streams = {mid: _Stream(iv, now) for mid, iv in _DEFAULT_INTERVALS.items()}
        # (due, msg id, generation): a heap, so a tick looks only at what is due.
        # The first of each at once; the next one period later, or stream_phase of one
        # (a grid point one period back, which _emit_streams sends at `now`).
        self._stream_heap = [(now - (1.0 - stream_phase) * s.interval if stream_phase else now, mid, 0)
                             for mid, s in self._streams.items() if s.interval > 0]
        heapq.heapify(self._stream_heap)
        self._next_stream = now
        self._next_state = now
        self.armed = armed
        self.mode = MODE_HOLD
        self._armed_at = now
        self._airborne_since_arm = not bool(self.kin.landed[0])
        self._touchdown_at: float | None = None
        self._rtl_phase = ""
        self._setpoint: _Setpoint | None = None
        self._stream_start: float | None = None
        self._last_setpoint: float | None = None
        self._yaw = 0.0  # NED yaw, rad
        self._yaw_rate = 0.0
        self._yaw_time = now
        self._max_yaw_rate = max_yaw_rate
        self._after_ack: list[int] = []  # message ids to send after the current ACK
        self.statustexts: list[str] = []  # what we told clients (for tests/logs)
        self._handlers: dict[str, Callable[[Any, float], None]] = {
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
        }
        self._commands: dict[int, Callable[[_Command, float], int]] = {
            mavlink2.MAV_CMD_COMPONENT_ARM_DISARM: self._command_arm_disarm,
            mavlink2.MAV_CMD_DO_SET_MODE: self._command_do_set_mode,
            mavlink2.MAV_CMD_NAV_TAKEOFF: self._command_nav_takeoff,
            mavlink2.MAV_CMD_NAV_LAND: self._command_nav_land,
            mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._command_nav_return_to_launch,
            mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL: self._command_set_message_interval,
            mavlink2.MAV_CMD_REQUEST_MESSAGE: self._command_request_message,
            mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._command_request_autopilot_capabilities,
        }
        self._enter_hold(now)

    # ------------------------------------------------------------------ public API

    def configure_signing(self, signing: Signing) -> None:
        """Sign outgoing frames and check incoming ones (pymavlink ``MAVLink.signing``)."""
        if len(signing.secret_key) != 32:
            raise ValueError("MAVLink 2 signing needs a 32-byte secret key")
        # pymavlink's signing, with a check that verifies before it trusts a timestamp.
        harden(self.mav, signing.secret_key, link_id=signing.link_id, allow_unsigned=signing.allow_unsigned)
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
                if setpoint.target_system not in (0, self.sysid) or setpoint.target_component not in (0, 1):
                    self.stats.other_system += 1
                    return
                try:
                    self._handle_message_set_position_target_local_ned(setpoint, now)
                except Exception:  # noqa: BLE001 - a malformed field must not kill the fleet
                    self.stats.garbage += 1
                return
        mav = self.mav
        # A datagram is self-contained: start each one with a fresh parser state.
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - pymavlink raises assorted errors on garbage
            self.stats.garbage += 1
            return
        if mav.buf_len() > 0:
            self.stats.garbage += 1  # a truncated frame at the end
        for msg in msgs:
            name = msg.get_type()
            if name == "BAD_DATA" or name.startswith("UNKNOWN"):  # UNKNOWN_<msgid>: no CRC check possible
                if name == "BAD_DATA":
                    kind = rejection_kind(msg.data, msg.reason) if self.signing is not None else None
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
            except Exception:  # noqa: BLE001 - a malformed field must not kill the fleet
                self.stats.garbage += 1

    def datagrams_to_send(self, now: float) -> list[bytes]:
        """Replies queued so far plus every telemetry message due by ``now``, bundled."""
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
        return min(self._next_stream, self._state_due())

    def _state_due(self) -> float:
        if self.mode == MODE_OFFBOARD and self._last_setpoint is not None:
            return min(self._next_state, self._last_setpoint + self.param("COM_OF_LOSS_T"))
        return self._next_state

    def has_output(self) -> bool:
        return bool(self._outbox)

    def param(self, name: str) -> float:
        return float(self._params[self._param_index[name]].value)

    def velocity_demand_enu(self) -> np.ndarray:
        """The velocity (ENU, m/s) this vehicle's controllers want now, before any fault."""
        d = self.demand
        return position_control(self.kin.position, d.velocity.copy(), d.target, d.mask, _LIMITS.gain, d.limits)

    def setpoint_stream_live(self, now: float) -> bool:
        """Have setpoints streamed at > 2 Hz for about a second (PX4's offboard entry rule)?"""
        if self._last_setpoint is None or self._stream_start is None:
            return False
        return (now - self._last_setpoint <= STREAM_MAX_GAP
                and now - self._stream_start >= STREAM_MIN_DURATION)

    @property
    def mode_name(self) -> str:
        return _MODE_NAMES.get(self.mode, hex(self.mode))

    @property
    def landed(self) -> bool:
        return bool(self.kin.landed[0])

    # ------------------------------------------------------------------ output helpers

    def _queue(self, msg: mavlink2.MAVLink_message) -> None:
        frame = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        self._outbox.append(frame)

    def _statustext(self, severity: int, text: str) -> None:
        self.statustexts.append(text)
        self._queue(self.mav.statustext_encode(severity, text.encode()[:50]))

    def _time_boot_ms(self, now: float) -> int:
        return int(now * 1000.0) & 0xFFFFFFFF

    def _geodetic_from_pymap3d(self) -> tuple[float, float, float]:
        e, n, u = self.kin.position
        lat, lon, alt = pymap3d.enu2geodetic(e, n, u, self.home.lat, self.home.lon, self.home.alt)
        return float(lat), float(lon), float(alt)

    # ------------------------------------------------------------------ telemetry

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
        emit(self, now)
        return True

    def _fast(self, packer: FastPacker, *values: Any) -> None:
        if self.mav.signing.sign_outgoing:
            raise RuntimeError("unreachable: signed links use pymavlink packing")
        self._outbox.append(packer.pack(self.mav, *values))

    def _emit_heartbeat(self, now: float) -> None:
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        main = (self.mode >> 16) & 0xFF
        if main in (MAIN_AUTO, MAIN_OFFBOARD):
            base |= (mavlink2.MAV_MODE_FLAG_AUTO_ENABLED | mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
                     | mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED)
        if self.armed:
            base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        status = mavlink2.MAV_STATE_ACTIVE if self.armed else mavlink2.MAV_STATE_STANDBY
        self._queue(self.mav.heartbeat_encode(
            mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, base, self.mode, status, 3))

    def _emit_local_position_ned(self, now: float) -> None:
        p = self.kin.position
        v = self.kin.velocity
        if self.mav.signing.sign_outgoing:
            self._queue(self.mav.local_position_ned_encode(
                self._time_boot_ms(now), p[1], p[0], -p[2], v[1], v[0], -v[2]))
            return
        # NED: x north = ENU y, y east = ENU x, z down = -ENU z.
        self._outbox.append(_LPN_PACKER.pack(
            self.mav, self._time_boot_ms(now), p[1], p[0], -p[2], v[1], v[0], -v[2]))

    def _attitude(self, now: float) -> tuple[float, float, float]:
        """(roll, pitch, yaw) NED/FRD: tilt from the commanded acceleration, yaw from setpoints."""
        self._update_yaw(now)
        a = self.kin.acceleration
        cy, sy = math.cos(self._yaw), math.sin(self._yaw)
        fwd = a[1] * cy + a[0] * sy
        right = -a[1] * sy + a[0] * cy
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
        q = (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
             cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)
        if self.mav.signing.sign_outgoing:
            self._queue(self.mav.attitude_quaternion_encode(
                self._time_boot_ms(now), *q, 0.0, 0.0, self._yaw_rate, [0.0, 0.0, 0.0, 0.0]))
        else:  # repr_offset_q (float[4]) flattened, zero
            self._outbox.append(_ATQ_PACKER.pack(
                self.mav, self._time_boot_ms(now), *q, 0.0, 0.0, self._yaw_rate, 0.0, 0.0, 0.0, 0.0))

    def _emit_global_position_int(self, now: float) -> None:
        lat, lon, alt = self._geodetic()
        p = self.kin.position
        v = self.kin.velocity
        hdg = int(round(math.degrees(self._yaw) * 100.0)) % 36000
        values = (self._time_boot_ms(now), int(round(lat * 1e7)), int(round(lon * 1e7)),
                  int(round(alt * 1000.0)), int(round(p[2] * 1000.0)),
                  _i16(v[1] * 100.0), _i16(v[0] * 100.0), _i16(-v[2] * 100.0), hdg)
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
        self._queue(self.mav.sys_status_encode(
            _SENSORS, _SENSORS, _SENSORS, 200, 16200, -1, 100, 0, 0, 0, 0, 0, 0))

    def _emit_battery_status(self, now: float) -> None:
        self._queue(self.mav.battery_status_encode(
            0, mavlink2.MAV_BATTERY_FUNCTION_ALL, mavlink2.MAV_BATTERY_TYPE_LIPO, 32767,
            [4050, 4050, 4050, 4050] + [65535] * 6, -1, -1, -1, 100, 0,
            mavlink2.MAV_BATTERY_CHARGE_STATE_OK))

    def _emit_gps_raw_int(self, now: float) -> None:
        lat, lon, alt = self._geodetic()
        v = self.kin.velocity
        ground = math.hypot(v[0], v[1])
        cog = int(round(math.degrees(math.atan2(v[0], v[1])) * 100.0)) % 36000 if ground > 0.1 else 65535
        self._queue(self.mav.gps_raw_int_encode(
            int(now * 1e6), mavlink2.GPS_FIX_TYPE_3D_FIX, int(round(lat * 1e7)), int(round(lon * 1e7)),
            int(round(alt * 1000.0)), 80, 120, min(int(ground * 100.0), 65534), cog, 12,
            int(round(alt * 1000.0)), 500, 800, 200, 0, 0))

    def _emit_home_position(self, now: float) -> None:
        h = self.home
        self._queue(self.mav.home_position_encode(
            int(round(h.lat * 1e7)), int(round(h.lon * 1e7)), int(round(h.alt * 1000.0)),
            0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(now * 1e6)))

    def _emit_autopilot_version(self, now: float) -> None:
        self._queue(self.mav.autopilot_version_encode(
            _CAPABILITIES, _FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
            0, 0, 0x5158_0000 + self.sysid))

    _emitters: ClassVar[dict[int, Callable[[Px4Vehicle, float], None]]] = {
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
        mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION: _emit_autopilot_version,
    }

    # ------------------------------------------------------------------ state machine

    def _update_yaw(self, now: float) -> None:
        dt = max(0.0, now - self._yaw_time)
        self._yaw_time = now
        sp = self._setpoint if self.mode == MODE_OFFBOARD else None
        if sp is not None and sp.yaw_rate is not None:
            self._yaw_rate = max(-self._max_yaw_rate, min(self._max_yaw_rate, sp.yaw_rate))
            self._yaw = _wrap(self._yaw + self._yaw_rate * dt)
        elif sp is not None and sp.yaw is not None:
            err = _wrap(sp.yaw - self._yaw)
            step = max(-YAW_RATE_AUTO * dt, min(YAW_RATE_AUTO * dt, err))
            self._yaw = _wrap(self._yaw + step)
            self._yaw_rate = step / dt if dt > 0 else 0.0
        else:
            self._yaw_rate = 0.0

    def _update_state(self, now: float) -> None:
        """Timeouts and mode progress: offboard loss, takeoff reached, touchdown, RTL legs."""
        self._next_state = now + STATE_PERIOD
        landed = self.landed
        if self.armed and not landed:
            self._airborne_since_arm = True
        if self.mode == MODE_OFFBOARD and self._last_setpoint is not None:
            if now - self._last_setpoint >= self.param("COM_OF_LOSS_T"):
                self._offboard_lost(now)
        if not self.armed:
            return
        z = float(self.kin.position[2])
        if self.mode == MODE_TAKEOFF:
            if abs(z - float(self.demand.target[2])) < 0.1:
                self._statustext(mavlink2.MAV_SEVERITY_INFO, "Takeoff complete, holding")
                self._enter_hold(now)
        elif self.mode == MODE_LAND or (self.mode == MODE_RTL and self._rtl_phase == "land"):
            self._set_land_speed(z)
        elif self.mode == MODE_RTL:
            self._rtl_progress(now)
        if landed and self.mode in (MODE_LAND, MODE_RTL) and self._rtl_phase in ("", "land"):
            if self._touchdown_at is None:
                self._touchdown_at = now
            elif now - self._touchdown_at >= self.param("COM_DISARM_LAND"):
                self._statustext(mavlink2.MAV_SEVERITY_INFO, "Landing detected, disarming")
                self._disarm(now)
        elif not landed:
            self._touchdown_at = None
        if (self.armed and landed and not self._airborne_since_arm
                and now - self._armed_at >= self.param("COM_DISARM_PRFLT")
                and self.mode != MODE_TAKEOFF):
            self._statustext(mavlink2.MAV_SEVERITY_INFO, "Disarmed: no takeoff after arming")
            self._disarm(now)

    def _offboard_lost(self, now: float) -> None:
        action = int(self.param("COM_OBL_RC_ACT"))
        self._statustext(mavlink2.MAV_SEVERITY_WARNING, "Failsafe: offboard control lost")
        if action == 3:
            self._enter_rtl(now)
        elif action == 4:
            self._enter_land(now)
        elif action in (6, 7):
            self._disarm(now)
            self._enter_hold(now)
        else:  # 0..2 (Position/Altitude/Stabilized) fall back to Hold without RC; 5 is Hold
            self._enter_hold(now)

    def _set_demand(self, target: np.ndarray, mask: Sequence[float] | np.ndarray,
                    velocity: Sequence[float] | np.ndarray, limits: Sequence[float]) -> None:
        d = self.demand
        d.target[:] = target
        d.mask[:] = mask
        d.velocity[:] = velocity
        d.limits[:] = limits

    def _position_limits(self) -> tuple[float, float, float]:
        return (self.param("MPC_XY_CRUISE"), self.param("MPC_Z_VEL_MAX_UP"), self.param("MPC_Z_VEL_MAX_DN"))

    def _enter_hold(self, now: float) -> None:
        """Hold (AUTO_LOITER): position hold at the current point."""
        self.mode = MODE_HOLD
        self._rtl_phase = ""
        self._set_demand(self.kin.position.copy(), (1.0, 1.0, 1.0), (0.0, 0.0, 0.0), self._position_limits())

    def _enter_land(self, now: float) -> None:
        self.mode = MODE_LAND
        self._rtl_phase = ""
        self._touchdown_at = None
        self._set_demand(self.kin.position.copy(), (1.0, 1.0, 0.0), (0.0, 0.0, 0.0), self._position_limits())
        self._set_land_speed(float(self.kin.position[2]))

    def _set_land_speed(self, z: float) -> None:
        speed = self.param("MPC_Z_VEL_MAX_DN") if z > LAND_ALT2 else self.param("MPC_LAND_SPEED")
        self.demand.velocity[2] = -speed
        self.demand.limits[2] = speed

    def _enter_rtl(self, now: float) -> None:
        self.mode = MODE_RTL
        self._rtl_phase = "climb"
        self._touchdown_at = None
        p = self.kin.position.copy()
        p[2] = max(p[2], self.param("RTL_RETURN_ALT"))
        self._set_demand(p, (1.0, 1.0, 1.0), (0.0, 0.0, 0.0), self._position_limits())

    def _rtl_progress(self, now: float) -> None:
        p = self.kin.position
        target = self.demand.target
        if self._rtl_phase == "climb" and abs(p[2] - target[2]) < 0.2:
            self._rtl_phase = "return"
            self._set_demand(np.array([0.0, 0.0, target[2]]), (1.0, 1.0, 1.0), (0.0, 0.0, 0.0),
                             self._position_limits())
        elif self._rtl_phase == "return" and math.hypot(p[0], p[1]) < 0.3:
            self._rtl_phase = "land"
            self._set_demand(np.array([0.0, 0.0, 0.0]), (1.0, 1.0, 0.0), (0.0, 0.0, 0.0),
                             self._position_limits())
            self._set_land_speed(float(p[2]))

    def _enter_takeoff(self, now: float, altitude: float) -> None:
        self.mode = MODE_TAKEOFF
        self._rtl_phase = ""
        p = self.kin.position.copy()
        p[2] = altitude
        h, _up, dn = self._position_limits()
        self._set_demand(p, (1.0, 1.0, 1.0), (0.0, 0.0, 0.0), (h, self.param("MPC_TKO_SPEED"), dn))

    def _enter_offboard(self, now: float) -> None:
        self.mode = MODE_OFFBOARD
        self._rtl_phase = ""
        self._apply_setpoint()

    def _apply_setpoint(self) -> None:
        sp = self._setpoint
        if sp is None:
            return
        limits = self._position_limits() if sp.uses_position else (math.inf, math.inf, math.inf)
        self._set_demand(sp.target, sp.mask, sp.velocity, limits)

    def _arm(self, now: float) -> None:
        self.armed = True
        self.demand.armed[0] = True
        self._armed_at = now
        self._airborne_since_arm = not self.landed
        if self.mode == MODE_HOLD:
            self._enter_hold(now)

    def _disarm(self, now: float) -> None:
        self.armed = False
        self.demand.armed[0] = False
        self._touchdown_at = None

    # ------------------------------------------------------------------ message handlers

    def _handle_message_heartbeat(self, msg: Any, now: float) -> None:
        pass  # a GCS heartbeat: PX4 tracks it for GCS-loss failsafe, which we do not model

    def _handle_message_command_long(self, msg: Any, now: float) -> None:
        cmd = _Command(int(msg.command), (msg.param1, msg.param2, msg.param3, msg.param4,
                                          msg.param5, msg.param6, msg.param7),
                       msg.get_srcSystem(), msg.get_srcComponent())
        self._run_command(cmd, now)

    def _handle_message_command_int(self, msg: Any, now: float) -> None:
        cmd = _Command(int(msg.command), (msg.param1, msg.param2, msg.param3, msg.param4,
                                          float(msg.x), float(msg.y), msg.z),
                       msg.get_srcSystem(), msg.get_srcComponent())
        self._run_command(cmd, now)

    def _run_command(self, cmd: _Command, now: float) -> None:
        self.stats.commands += 1
        handler = self._commands.get(cmd.command)
        self._after_ack.clear()
        if handler is None:
            result = _UNSUPPORTED
        else:
            try:
                result = handler(cmd, now)
            except (ValueError, OverflowError):
                result = _DENIED
        self._queue(self.mav.command_ack_encode(cmd.command, result, 0, 0,
                                                cmd.source_system, cmd.source_component))
        for mid in self._after_ack:
            self._send_message(mid, now)
        self._after_ack.clear()

    def _handle_message_set_position_target_local_ned(self, msg: Any, now: float) -> None:
        if msg.coordinate_frame != mavlink2.MAV_FRAME_LOCAL_NED:
            self.stats.unhandled += 1
            return
        mask = int(msg.type_mask)
        ned_pos = (msg.x, msg.y, msg.z)
        ned_vel = (msg.vx, msg.vy, msg.vz)
        pos_used = [not (mask & (1 << k)) for k in range(3)]
        vel_used = [not (mask & (1 << (3 + k))) for k in range(3)]
        if not any(pos_used) and not any(vel_used):
            self.stats.unhandled += 1  # acceleration/force-only setpoints are not modelled
            return
        values = [*ned_pos, *ned_vel]
        if not all(math.isfinite(values[k]) for k in range(3) if pos_used[k]) or not all(
                math.isfinite(values[3 + k]) for k in range(3) if vel_used[k]):
            self.stats.garbage += 1
            return
        target = np.zeros(3)
        pmask = np.zeros(3)
        vel = np.zeros(3)
        sign = (1.0, 1.0, -1.0)  # NED axis k -> ENU axis _NED_TO_ENU_AXIS[k], down -> up
        for k in range(3):
            j = _NED_TO_ENU_AXIS[k]
            if pos_used[k]:
                target[j] = sign[k] * ned_pos[k]
                pmask[j] = 1.0
            if vel_used[k]:
                vel[j] = sign[k] * ned_vel[k]
        for j in range(3):  # an axis with neither holds where it is
            if not pmask[j] and vel[j] == 0.0 and not vel_used[_NED_TO_ENU_AXIS[j]]:
                target[j] = self.kin.position[j]
                pmask[j] = 1.0
        yaw = None if mask & mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE else float(msg.yaw)
        yaw_rate = None if mask & mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE else float(msg.yaw_rate)
        self.stats.setpoints += 1
        if self._last_setpoint is None or now - self._last_setpoint > STREAM_MAX_GAP:
            self._stream_start = now
        self._last_setpoint = now
        self._update_yaw(now)
        self._setpoint = _Setpoint(target, pmask, vel, bool(any(pos_used)), yaw, yaw_rate)
        if self.mode == MODE_OFFBOARD:
            self._apply_setpoint()

    def _param_value(self, index: int) -> mavlink2.MAVLink_message:
        p = self._params[index]
        value = _int_to_float_bits(int(p.value)) if p.type == _PARAM_INT32 else float(p.value)
        return self.mav.param_value_encode(p.name.encode(), value, p.type, len(self._params), index)

    def _handle_message_param_request_read(self, msg: Any, now: float) -> None:
        index = int(msg.param_index)
        if index < 0:
            name = _param_name(msg.param_id)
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
        name = _param_name(msg.param_id)
        if name not in self._param_index:
            return
        index = self._param_index[name]
        p = self._params[index]
        if int(msg.param_type) == p.type:
            if p.type == _PARAM_INT32:
                p.value = _float_bits_to_int(float(msg.param_value))
            elif math.isfinite(float(msg.param_value)):
                p.value = float(msg.param_value)
        else:
            self._statustext(mavlink2.MAV_SEVERITY_ERROR, f"param {name}: type mismatch")
        self._queue(self._param_value(index))
        if self.mode == MODE_HOLD:
            self.demand.limits[:] = self._position_limits()

    def _handle_message_ping(self, msg: Any, now: float) -> None:
        if msg.target_system == 0 and msg.target_component == 0:  # a request, not a reply
            self._queue(self.mav.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                             msg.get_srcComponent()))

    def _handle_message_timesync(self, msg: Any, now: float) -> None:
        # PX4 answers a request (tc1 == 0) with its own clock in tc1 and the request's ts1
        # echoed, so the asker measures the round trip; replies to our requests never come
        # (the stub does not ask), so a tc1 != 0 is ignored.
        if msg.tc1 == 0:
            self._queue(self.mav.timesync_encode(int(now * 1e9), msg.ts1))

    def _handle_message_mission_request_list(self, msg: Any, now: float) -> None:
        self._queue(self.mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                                  getattr(msg, "mission_type", 0)))

    # ------------------------------------------------------------------ command handlers
    # Each returns the MAV_RESULT; messages to send after the ACK go to self._after_ack.

    def _command_arm_disarm(self, cmd: _Command, now: float) -> int:
        arm = cmd.params[0] > 0.5
        if arm:
            if not self.armed:
                self._arm(now)
            return _ACCEPTED
        if not self.armed:
            return _ACCEPTED
        forced = int(round(cmd.params[1])) == _FORCE_DISARM
        if not self.landed and not forced:
            self._statustext(mavlink2.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return _TEMP_REJECTED
        self._disarm(now)
        return _ACCEPTED

    def _command_do_set_mode(self, cmd: _Command, now: float) -> int:
        base = int(cmd.params[0])
        if not base & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return _DENIED
        main, sub = int(cmd.params[1]), int(cmd.params[2])
        if main == MAIN_OFFBOARD:
            if not self.setpoint_stream_live(now):
                self._statustext(mavlink2.MAV_SEVERITY_CRITICAL,
                                 "Switching to Offboard is currently not available: no setpoint stream")
                return _TEMP_REJECTED
            self._enter_offboard(now)
            return _ACCEPTED
        if main == MAIN_AUTO:
            if sub == SUB_LOITER:
                self._enter_hold(now)
                return _ACCEPTED
            if sub == SUB_LAND:
                self._enter_land(now)
                return _ACCEPTED
            if sub == SUB_RTL:
                self._enter_rtl(now)
                return _ACCEPTED
            if sub == SUB_TAKEOFF:
                return self._takeoff(now, math.nan)
            if sub in (SUB_MISSION, SUB_READY):
                self._statustext(mavlink2.MAV_SEVERITY_CRITICAL, "Mission mode not available: no mission")
                return _TEMP_REJECTED
            return _DENIED
        if main in (MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_ACRO, MAIN_STABILIZED, MAIN_RATTITUDE):
            self._statustext(mavlink2.MAV_SEVERITY_CRITICAL, "Manual control lost: mode not available")
            return _TEMP_REJECTED
        return _DENIED

    def _takeoff(self, now: float, altitude_amsl: float) -> int:
        if not self.armed:
            self._statustext(mavlink2.MAV_SEVERITY_CRITICAL, "Takeoff denied: disarmed")
            return _TEMP_REJECTED
        if math.isfinite(altitude_amsl):
            altitude = altitude_amsl - self.home.alt
        else:
            altitude = self.param("MIS_TAKEOFF_ALT")  # above home (the ground, z = 0)
        altitude = max(altitude, float(self.kin.position[2]))
        self._enter_takeoff(now, altitude)
        return _ACCEPTED

    def _command_nav_takeoff(self, cmd: _Command, now: float) -> int:
        return self._takeoff(now, float(cmd.params[6]))

    def _command_nav_land(self, cmd: _Command, now: float) -> int:
        self._enter_land(now)
        return _ACCEPTED

    def _command_nav_return_to_launch(self, cmd: _Command, now: float) -> int:
        self._enter_rtl(now)
        return _ACCEPTED

    def _command_set_message_interval(self, cmd: _Command, now: float) -> int:
        mid = int(cmd.params[0])
        interval_us = float(cmd.params[1])
        if mid not in self._emitters or mid == mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return _DENIED
        stream = self._streams.setdefault(mid, _Stream(0.0, now))
        if interval_us < 0:
            stream.interval = 0.0
        elif interval_us == 0:
            stream.interval = _DEFAULT_INTERVALS.get(mid, 0.0)
        else:
            stream.interval = interval_us * 1e-6
        stream.generation += 1
        stream.next_due = now
        if stream.interval > 0.0:
            heapq.heappush(self._stream_heap, (now, mid, stream.generation))
            self._next_stream = min(self._next_stream, now)
        return _ACCEPTED

    def _command_request_message(self, cmd: _Command, now: float) -> int:
        mid = int(cmd.params[0])
        if mid not in self._emitters:
            return _DENIED
        self._deferred(mid, now)
        return _ACCEPTED

    def _command_request_autopilot_capabilities(self, cmd: _Command, now: float) -> int:
        self._deferred(mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION, now)
        return _ACCEPTED

    def _deferred(self, mid: int, now: float) -> None:
        """Send message ``mid`` right after this command's COMMAND_ACK."""
        self._after_ack.append(mid)


def _param_name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).rstrip("\x00")


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _i16(x: float) -> int:
    return max(-32768, min(32767, int(round(x))))


_LIMITS = PositionLimits()
