"""The link turns off the PX4 streams the coordinator never reads, one request at a time."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.mavlink.events import CommandFailed
from gcs_bearing.mavlink.link import VehicleLink
from gcs_bearing.mavlink.streams import UNREAD_STREAMS
from vehicle_sim.px4 import Demand, Kinematics, Px4Vehicle

SYSID = 7


def _fly(
    link: VehicleLink, vehicle: Px4Vehicle, until: float, dt: float = 0.005, start: float = 0.0
) -> dict[str, int]:
    """Exchange datagrams in memory until ``until``; count the vehicle's messages in
    the last second."""
    parser = mavlink2.MAVLink(None, 255, 190)
    counts: dict[str, int] = {}
    t = start
    while t < until:
        for data in vehicle.datagrams_to_send(t):
            link.receive_datagram(data, t)
            if t >= until - 1.0:
                for msg in parser.parse_buffer(data) or []:
                    counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
        link.poll(t)
        for data in link.datagrams_to_send():
            vehicle.receive_datagram(data, t)
        t += dt
    return counts


def _vehicle() -> Px4Vehicle:
    return Px4Vehicle(
        SYSID, Kinematics.standalone((0.0, 0.0, 5.0)), Demand.standalone(), armed=True
    )


def test_unread_streams_are_turned_off_and_the_position_stream_stays() -> None:
    link = VehicleLink(SYSID, SYSID, position_rate_hz=50.0, quiet_streams=UNREAD_STREAMS)
    counts = _fly(link, _vehicle(), until=3.0)
    for msgid in UNREAD_STREAMS:
        assert counts.get(mavlink2.mavlink_map[msgid].msgname, 0) == 0, counts
    assert counts["LOCAL_POSITION_NED"] >= 45, counts
    assert counts.get("HEARTBEAT", 0) >= 1


def test_without_quiet_streams_the_vehicle_keeps_streaming_them() -> None:
    link = VehicleLink(SYSID, SYSID, position_rate_hz=50.0)
    counts = _fly(link, _vehicle(), until=3.0)
    assert counts.get("ATTITUDE", 0) >= 8 and counts.get("GLOBAL_POSITION_INT", 0) >= 8, counts


def test_a_refused_stream_request_is_reported_and_the_rest_still_go_out() -> None:
    # AUTOPILOT_VERSION cannot be streamed (vehicle-sim denies it, as PX4 does): the
    # next one still goes.
    link = VehicleLink(
        SYSID,
        SYSID,
        quiet_streams=(mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION, mavlink2.MAVLINK_MSG_ID_ATTITUDE),
    )
    vehicle = _vehicle()
    failed: list[CommandFailed] = []
    t = 0.0
    while t < 2.0:
        for data in vehicle.datagrams_to_send(t):
            failed += [e for e in link.receive_datagram(data, t) if isinstance(e, CommandFailed)]
        link.poll(t)
        for data in link.datagrams_to_send():
            vehicle.receive_datagram(data, t)
        t += 0.005
    assert [f.name for f in failed] == ["MAV_CMD_SET_MESSAGE_INTERVAL"]
    assert _fly(link, vehicle, until=3.5, start=t).get("ATTITUDE", 0) == 0


def test_px4s_timesync_requests_are_slowed_to_the_rate_asked_and_still_answered() -> None:
    from gcs_bearing.mavlink.streams import SLOWED_STREAMS

    ((timesync, hz),) = SLOWED_STREAMS
    assert timesync == mavlink2.MAVLINK_MSG_ID_TIMESYNC
    link = VehicleLink(
        SYSID,
        SYSID,
        position_rate_hz=50.0,
        quiet_streams=UNREAD_STREAMS,
        stream_rates=SLOWED_STREAMS,
    )
    slowed = _fly(link, _vehicle(), until=3.0)  # the last second's messages
    assert 1 <= slowed.get("TIMESYNC", 0) <= round(hz) + 1, slowed
    assert slowed["LOCAL_POSITION_NED"] >= 45, slowed
    default = VehicleLink(SYSID, SYSID, position_rate_hz=50.0, quiet_streams=UNREAD_STREAMS)
    assert _fly(default, _vehicle(), until=3.0).get("TIMESYNC", 0) >= 8  # PX4's 10 Hz
