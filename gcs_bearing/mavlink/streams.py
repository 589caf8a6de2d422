"""Which telemetry a vehicle sends this GCS: LOCAL_POSITION_NED at the rate asked, the
streams nobody reads turned off, and some slowed.

SET_MESSAGE_INTERVAL requests, one at a time (each after the previous one's ACK), so a
vehicle's command queue never overflows; asked again after a silence or a reboot, when
the vehicle streams at its defaults again.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Final

from pymavlink.dialects.v20 import common as mavlink2

__all__ = ["SLOWED_STREAMS", "UNREAD_STREAMS", "StreamRequest", "StreamRequests"]

#: What PX4 streams on its onboard/API link that the coordinator never reads (the session
#: reads HEARTBEAT, LOCAL_POSITION_NED, COMMAND_ACK, EXTENDED_SYS_STATE, STATUSTEXT,
#: TIMESYNC, GPS_GLOBAL_ORIGIN, PARAM_VALUE), by PX4's default rate there (Hz: ATTITUDE
#: 100, HIGHRES_IMU, ATTITUDE_QUATERNION and GLOBAL_POSITION_INT 50, ODOMETRY 30, ALTITUDE
#: 10, SYS_STATUS 5); pass as ``quiet_streams``. Each costs both ends a datagram per message.
UNREAD_STREAMS: Final = (
    mavlink2.MAVLINK_MSG_ID_ATTITUDE,
    mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mavlink2.MAVLINK_MSG_ID_ODOMETRY,
    mavlink2.MAVLINK_MSG_ID_ALTITUDE,
    mavlink2.MAVLINK_MSG_ID_SYS_STATUS,
    mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT,
    mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS,
    mavlink2.MAVLINK_MSG_ID_HOME_POSITION,
)

#: Streams the coordinator reads but needs less of; pass as ``stream_rates`` (Hz). PX4's
#: TIMESYNC stream is its clock-offset request, 10 Hz by default on an onboard link: each one
#: is answered, and a fleet of 300 at 10 Hz would put 6,000 datagrams a second through the
#: coordinator for an offset nothing it sends depends on; 1 Hz keeps PX4's estimate alive.
SLOWED_STREAMS: Final = ((mavlink2.MAVLINK_MSG_ID_TIMESYNC, 1.0),)

#: A COMMAND_LONG to send: ``(command, params)``.
StreamRequest = tuple[int, tuple[float, ...]]

_INTERVAL: Final = mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
_OFF: Final = -1.0  # SET_MESSAGE_INTERVAL's interval for "stop this stream"


class StreamRequests:
    """The SET_MESSAGE_INTERVAL requests of one vehicle (sans-IO)."""

    __slots__ = ("_plan", "_queue", "position_rate_hz")

    def __init__(
        self,
        position_rate_hz: float,
        quiet_streams: Sequence[int],
        stream_rates: Sequence[tuple[int, float]] = (),
    ) -> None:
        self.position_rate_hz = position_rate_hz
        #: After the position stream, in order: ``(message id, interval µs)``, -1 for off.
        self._plan = [(msgid, _OFF) for msgid in quiet_streams] + [
            (msgid, 1e6 / hz) for msgid, hz in stream_rates
        ]
        self._queue: list[tuple[int, float]] = []  # requests still to send

    def start(self) -> StreamRequest:
        """From the beginning (connected, back, rebooted): the position stream's request; the
        others follow one per :meth:`answered`."""
        self._queue = list(self._plan)
        interval_us = 1e6 / self.position_rate_hz
        return _INTERVAL, (float(mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED), interval_us)

    def answered(self) -> StreamRequest | None:
        """The previous request was answered: the next stream to turn off or slow, if any."""
        if not self._queue:
            return None
        msgid, interval_us = self._queue.pop(0)
        return _INTERVAL, (float(msgid), interval_us)
