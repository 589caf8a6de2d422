"""What a vehicle link reports: its events and the values they carry.

:class:`gcs_bearing.mavlink.link.VehicleLink` returns a list of :class:`Event` from every
datagram it is fed and every poll; the daemon and the tools react to them (a position, a
mode change, a refused or timed-out command, a silence, a reboot, a vehicle text, frames a
signed link dropped, a vehicle answering on the wrong system id). Every event is a frozen
value: nothing here refers back to the link.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

__all__ = [
    "RESULT_TIMEOUT",
    "SIGNATURE_REJECTED_UNSIGNED",
    "CommandAccepted",
    "CommandFailed",
    "Connected",
    "Event",
    "LinkLost",
    "LinkRestored",
    "LocalPosition",
    "OriginReceived",
    "ParamConfirmed",
    "ParamRead",
    "ParamRefused",
    "PositionReceived",
    "Rebooted",
    "RoundTripMeasured",
    "SignatureRejected",
    "StatusChanged",
    "StatusText",
    "VehicleStatus",
    "WrongSysid",
]

#: ``CommandFailed.result`` when no COMMAND_ACK came after every attempt.
RESULT_TIMEOUT: Final = -1

#: ``SignatureRejected.kind`` of a frame that carried no signature on a signed link.
SIGNATURE_REJECTED_UNSIGNED: Final = "unsigned"


# --------------------------------------------------------------------------- values


@dataclass(frozen=True, slots=True)
class LocalPosition:
    """One LOCAL_POSITION_NED, stamped with the time it arrived (``now`` of the receive)."""

    time_boot_ms: int
    position_ned: tuple[float, float, float]  # m, NED
    velocity_ned: tuple[float, float, float]  # m/s, NED
    received_at: float  # s, the link's clock


@dataclass(frozen=True, slots=True)
class VehicleStatus:
    """What the latest HEARTBEAT (and EXTENDED_SYS_STATE) said."""

    custom_mode: int
    mode: str  # the autopilot's name of custom_mode (Autopilot.decode_mode): "OFFBOARD"
    armed: bool
    system_status: int  # MAV_STATE
    landed_state: int | None  # MAV_LANDED_STATE, None until EXTENDED_SYS_STATE arrives


# --------------------------------------------------------------------------- events


@dataclass(frozen=True, slots=True)
class Event:
    """Base class of everything a link reports."""


@dataclass(frozen=True, slots=True)
class Connected(Event):
    """The vehicle's first HEARTBEAT: the link asks for its position stream."""

    sysid: int
    compid: int


@dataclass(frozen=True, slots=True)
class PositionReceived(Event):
    """A LOCAL_POSITION_NED, the newest so far, and the link's quality after it."""

    position: LocalPosition
    #: The fraction of the vehicle's frames that arrived over the link's window, from their
    #: MAVLink sequence numbers (None until enough frames were seen to tell).
    link_quality: float | None = None


@dataclass(frozen=True, slots=True)
class OriginReceived(Event):
    """GPS_GLOBAL_ORIGIN: where the vehicle's local frame is (its estimator's origin)."""

    latitude: int  # deg × 1e7
    longitude: int  # deg × 1e7
    altitude: int  # mm AMSL


@dataclass(frozen=True, slots=True)
class ParamConfirmed(Event):
    """The vehicle reports the parameter at the value that was set."""

    name: str
    value: float


@dataclass(frozen=True, slots=True)
class ParamRead(Event):
    """The value of a parameter the link was asked to read (PARAM_REQUEST_READ)."""

    name: str
    value: float


@dataclass(frozen=True, slots=True)
class ParamRefused(Event):
    """The vehicle kept another value, or never answered the PARAM_SET."""

    name: str
    wanted: float
    got: float | None  # None: no PARAM_VALUE of it after every attempt
    message: str  # names the vehicle, the parameter and both values


@dataclass(frozen=True, slots=True)
class RoundTripMeasured(Event):
    """A TIMESYNC answer came back: the median of the latest round trips changed."""

    round_trip: float  # s


@dataclass(frozen=True, slots=True)
class StatusChanged(Event):
    """The vehicle's mode, arming, system status or landed state changed."""

    old: VehicleStatus | None
    new: VehicleStatus


@dataclass(frozen=True, slots=True)
class CommandAccepted(Event):
    """A COMMAND_ACK accepted a command the link sent."""

    command: int
    name: str


@dataclass(frozen=True, slots=True)
class CommandFailed(Event):
    """A command was refused, or never acknowledged (``result`` :data:`RESULT_TIMEOUT`)."""

    command: int
    name: str
    result: int  # MAV_RESULT, or RESULT_TIMEOUT
    result_name: str
    message: str  # names the vehicle, the command and the result


@dataclass(frozen=True, slots=True)
class LinkLost(Event):
    """Nothing valid came from the vehicle for the link's timeout."""

    silent_for: float  # s since the vehicle was last heard


@dataclass(frozen=True, slots=True)
class LinkRestored(Event):
    """The vehicle speaks again after a :class:`LinkLost`."""


@dataclass(frozen=True, slots=True)
class Rebooted(Event):
    """The vehicle's clock went back by more than 10 s: it restarted (its OFFBOARD state is
    gone)."""

    old_boot_ms: int
    new_boot_ms: int


@dataclass(frozen=True, slots=True)
class StatusText(Event):
    """A STATUSTEXT from the vehicle, its chunks joined."""

    severity: int  # MAV_SEVERITY
    text: str


@dataclass(frozen=True, slots=True)
class SignatureRejected(Event):
    """Signing is on and frames without a valid signature were dropped.

    Reported at the 1st, 10th, 100th, ... drop of each ``kind`` (``"unsigned"`` or
    ``"bad_signature"``); ``total`` is the count so far. Every drop is counted in the link's
    counters regardless.
    """

    kind: str
    total: int


@dataclass(frozen=True, slots=True)
class WrongSysid(Event):
    """A vehicle HEARTBEAT from another system id arrived on this vehicle's endpoint."""

    sysid: int
