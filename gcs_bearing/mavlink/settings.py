"""How a vehicle link talks to its vehicle: identities, rates, timeouts, retries.

:class:`LinkSettings` is frozen and checked when it is made: every value must be one MAVLink
can carry and the link can act on, else :class:`LinkConfigError` names the vehicle, the
setting and the value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["LinkConfigError", "LinkSettings"]


class LinkConfigError(ValueError):
    """A vehicle link configured with values MAVLink cannot carry."""


@dataclass(frozen=True, slots=True)
class LinkSettings:
    """One link's settings (seconds, Hz); ``agent_id`` and ``sysid`` name the vehicle."""

    agent_id: int
    sysid: int  # the vehicle's MAVLink system id
    gcs_sysid: int = 255  # ours
    gcs_compid: int = 190  # ours (MAV_COMP_ID_MISSIONPLANNER)
    target_compid: int = 1  # the autopilot's component
    link_timeout: float = 1.0  # silence before LinkLost
    position_rate_hz: float = 50.0  # LOCAL_POSITION_NED rate asked for
    heartbeat_period: float = 1.0
    command_timeout: float = 0.5  # a COMMAND_LONG is re-sent after this
    command_attempts: int = 4  # sends before a command counts as timed out
    #: Streams turned off once connected (SET_MESSAGE_INTERVAL -1), one request at a time.
    quiet_streams: tuple[int, ...] = ()
    #: Streams set to a rate once connected, after the quiet ones: ``(message id, Hz)``.
    stream_rates: tuple[tuple[int, float], ...] = ()
    timesync_period: float = 1.0
    #: Ask the vehicle for its GPS_GLOBAL_ORIGIN (REQUEST_MESSAGE 49) every this many seconds
    #: until one arrives, and again after a silence or a reboot; 0: never ask.
    origin_retry: float = 0.0
    #: Parameters to set once connected (and again after a silence or a reboot), read back:
    #: ``(name, value, MAV_PARAM_TYPE)``.
    params: tuple[tuple[str, float, int], ...] = ()
    #: REAL32 parameters to read once connected (and again after a silence or a reboot).
    read_params: tuple[str, ...] = ()
    #: PARAM_SETs of one parameter (every ``command_timeout``) before a vehicle that never
    #: echoes it counts as refusing it; 0: ``command_attempts``.
    param_attempts: int = 0
    #: Where in each period this link's periodic traffic (heartbeats, timesync requests)
    #: falls, in [0, 1). A fleet spreads its links over the period: 300 links on one grid
    #: would send 600 datagrams in one burst every second.
    phase: float = 0.0

    def __post_init__(self) -> None:
        who = f"vehicle {self.agent_id}"
        for name in ("sysid", "gcs_sysid"):
            value = getattr(self, name)
            if not 1 <= value <= 255:
                raise LinkConfigError(f"{who}: {name} {value} is outside 1..255")
        for name in ("gcs_compid", "target_compid"):
            value = getattr(self, name)
            if not 0 <= value <= 255:
                raise LinkConfigError(f"{who}: {name} {value} is outside 0..255")
        for name in (
            "link_timeout",
            "position_rate_hz",
            "heartbeat_period",
            "command_timeout",
            "timesync_period",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise LinkConfigError(f"{who}: {name} must be a positive number, got {value}")
        if not (math.isfinite(self.origin_retry) and self.origin_retry >= 0):
            raise LinkConfigError(f"{who}: origin_retry must be 0 or more, got {self.origin_retry}")
        if self.command_attempts < 1:
            raise LinkConfigError(f"{who}: command_attempts must be at least 1")
        if self.param_attempts < 0:
            raise LinkConfigError(f"{who}: param_attempts must be 0 or more")
        if not 0.0 <= self.phase < 1.0:
            raise LinkConfigError(f"{who}: phase must be in [0, 1), got {self.phase}")
        object.__setattr__(self, "quiet_streams", tuple(int(m) for m in self.quiet_streams))
        rates = tuple((int(m), float(hz)) for m, hz in self.stream_rates)
        for msgid, hz in rates:
            if not (math.isfinite(hz) and hz > 0):
                raise LinkConfigError(f"{who}: stream {msgid}'s rate must be positive, got {hz}")
        object.__setattr__(self, "stream_rates", rates)
