"""Commands to a vehicle: PX4's two acknowledgements, and ACKs meant for someone else."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.mavlink.events import CommandAccepted, CommandFailed, OriginReceived
from gcs_bearing.mavlink.link import VehicleLink

SET_MODE = mavlink2.MAV_CMD_DO_SET_MODE
REQUEST = mavlink2.MAV_CMD_REQUEST_MESSAGE


def vehicle() -> mavlink2.MAVLink:
    return mavlink2.MAVLink(None, srcSystem=3, srcComponent=1)


def ack(mav: mavlink2.MAVLink, command: int, result: int, target=(240, 190)) -> bytes:
    msg = mavlink2.MAVLink_command_ack_message(command, result, 0, 0, *target)
    return bytes(msg.pack(mav))


def test_offboard_rejected_on_the_second_ack_is_a_failure_naming_the_vehicle():
    link, mav = VehicleLink(3, 3, gcs_sysid=240), vehicle()
    link.set_mode_offboard(1.0)
    first = link.receive_datagram(ack(mav, SET_MODE, mavlink2.MAV_RESULT_ACCEPTED), 1.01)
    assert [type(e) for e in first] == [CommandAccepted]
    second = link.receive_datagram(
        ack(mav, SET_MODE, mavlink2.MAV_RESULT_TEMPORARILY_REJECTED), 1.05
    )
    (failed,) = second
    assert isinstance(failed, CommandFailed) and failed.result_name == "TEMPORARILY_REJECTED"
    assert "vehicle 3" in failed.message and "second acknowledgement" in failed.message
    # A third ACK, or one long after, changes nothing.
    assert link.receive_datagram(ack(mav, SET_MODE, mavlink2.MAV_RESULT_DENIED), 1.06) == []


def test_a_second_accepted_ack_is_quiet_and_a_late_refusal_is_not_reported():
    link, mav = VehicleLink(3, 3, gcs_sysid=240), vehicle()
    link.set_mode_hold(1.0)
    link.receive_datagram(ack(mav, SET_MODE, mavlink2.MAV_RESULT_ACCEPTED), 1.01)
    assert link.receive_datagram(ack(mav, SET_MODE, mavlink2.MAV_RESULT_ACCEPTED), 1.02) == []
    link.set_mode_hold(2.0)
    link.receive_datagram(ack(mav, SET_MODE, mavlink2.MAV_RESULT_ACCEPTED), 2.01)
    late = 2.01 + 0.5 * 4 + 0.1  # past the command's whole retry budget
    refused = ack(mav, SET_MODE, mavlink2.MAV_RESULT_TEMPORARILY_REJECTED)
    assert link.receive_datagram(refused, late) == []


def test_an_ack_addressed_to_another_ground_station_is_ignored():
    link, mav = VehicleLink(3, 3, gcs_sysid=240, gcs_compid=190), vehicle()
    link.arm(1.0)
    for target in ((255, 190), (240, 191)):  # QGroundControl's, or another component of ours
        refusal = ack(mav, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1, target)
        assert link.receive_datagram(refusal, 1.01) == []
    assert link.pending(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM)


def _connect(link: VehicleLink, mav: mavlink2.MAVLink, now: float) -> None:
    beat = mavlink2.MAVLink_heartbeat_message(2, 12, 1, 4 << 16 | 3 << 24, 3, 3).pack(mav)
    link.receive_datagram(bytes(beat), now)


def _requests(link: VehicleLink) -> list[float]:
    parser = mavlink2.MAVLink(None, 3, 1)
    out = []
    for data in link.datagrams_to_send():
        msg = parser.decode(bytearray(data))
        if msg.get_type() == "COMMAND_LONG" and msg.command == REQUEST:
            out.append(msg.param1)
    return out


def test_the_origin_is_asked_for_until_it_arrives_and_a_refusal_is_not_an_error():
    link, mav = VehicleLink(3, 3, gcs_sysid=240, origin_retry=1.0), vehicle()
    _connect(link, mav, 1.0)
    assert link.poll(1.0) == [] and _requests(link) == [49.0]  # GPS_GLOBAL_ORIGIN's id
    # An estimator without an origin refuses: asked again a second later, nothing reported.
    assert link.receive_datagram(ack(mav, REQUEST, mavlink2.MAV_RESULT_DENIED), 1.1) == []
    _connect(link, mav, 1.5)
    link.poll(1.5)
    assert _requests(link) == []
    _connect(link, mav, 2.05)
    link.poll(2.05)
    assert _requests(link) == [49.0]
    origin = mavlink2.MAVLink_gps_global_origin_message(473977420, 85455940, 488000, 0)
    (event,) = link.receive_datagram(bytes(origin.pack(mav)), 2.2)
    assert event == OriginReceived(473977420, 85455940, 488000)
    _connect(link, mav, 4.0)
    link.poll(4.0)
    assert _requests(link) == []  # known: not asked again
    assert link.receive_datagram(bytes(origin.pack(mav)), 4.1) == []  # the same origin again


def test_without_origin_retry_the_link_never_asks_for_the_origin():
    link, mav = VehicleLink(3, 3), vehicle()
    _connect(link, mav, 1.0)
    link.poll(1.0)
    link.poll(5.0)
    assert _requests(link) == []


def test_a_quiet_command_reports_its_acceptance_but_neither_a_refusal_nor_a_timeout():
    from gcs_bearing.mavlink.autopilots import AckOutcome
    from gcs_bearing.mavlink.commands import CommandTracker

    tracker = CommandTracker(3, 3, 1, timeout=0.5, attempts=2)
    tracker.start(REQUEST, (49.0,), 0.0, quiet=True)
    assert tracker.acknowledge(REQUEST, AckOutcome.REFUSED, 4, 0.1) is None
    assert not tracker.pending(REQUEST)
    tracker.start(REQUEST, (49.0,), 1.0, quiet=True)
    resend, failed = tracker.due(1.5)
    assert len(resend) == 1 and failed == []
    resend, failed = tracker.due(2.0)
    assert resend == [] and failed == [] and not tracker.pending(REQUEST)
    tracker.start(REQUEST, (49.0,), 3.0, quiet=True)
    accepted = tracker.acknowledge(REQUEST, AckOutcome.ACCEPTED, 0, 3.1)
    assert isinstance(accepted, CommandAccepted)
    # The same command, not quiet, reports its refusal.
    tracker.start(REQUEST, (49.0,), 4.0)
    refused = tracker.acknowledge(REQUEST, AckOutcome.REFUSED, 4, 4.1)
    assert isinstance(refused, CommandFailed) and "vehicle 3" in refused.message
