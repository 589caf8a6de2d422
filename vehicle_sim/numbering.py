"""PX4 SITL's numbering, as vehicle-sim applies it to itself.

PX4 instance ``i`` (``px4 -i i``) has ``MAV_SYS_ID = i + 1`` (``init.d-posix/rcS``). Its
offboard/API link (``init.d-posix/px4-rc.mavlink``) binds UDP ``14580 + i`` and, from boot,
sends to ``127.0.0.1:14540 + i`` for ``i <= 9`` and to ``127.0.0.1:14549`` for every larger
``i``; after the first datagram it receives it answers that datagram's sender instead.
vehicle-sim follows the same rule with the mission's port bases (``vehicles.base_port`` in
place of 14540, ``vehicles.px4_base_port`` in place of 14580), so that a test can run on
ports of its own. Which instance flies which agent, and a changed ``MAV_SYS_ID``, are the
deployment's facts and come from the mission's ``vehicles.entries``.

A vehicle entry with an explicit ``connection`` describes wiring other than SITL's
defaults: ``udpout://HOST:PORT`` (the coordinator sends first) is a vehicle bound to
``PORT`` that sends nothing until it is spoken to, as a real vehicle on Ethernet;
``udpin://HOST:PORT`` is a SITL vehicle whose link sends to ``HOST:PORT``.
"""

from __future__ import annotations

from dataclasses import dataclass

from gcs_bearing.mission import Mission, parse_connection

__all__ = ["Px4Ports", "px4_ports", "px4_sysid"]

#: The largest instance with a remote port of its own; larger ones all send to this one's.
LAST_OWN_REMOTE = 9


@dataclass(frozen=True, slots=True)
class Px4Ports:
    """Where one simulated PX4 listens, and where it sends before anyone has spoken to it."""

    bind: int
    send_to: tuple[str, int] | None  # None: silent until a datagram arrives


def _instance(mission: Mission, agent: int) -> int:
    e = mission.vehicle_entry(agent)
    return e.instance if e is not None and e.instance is not None else agent - 1


def px4_sysid(mission: Mission, agent: int) -> int:
    """``MAV_SYS_ID`` of the vehicle flying ``agent``: instance + 1 unless set."""
    e = mission.vehicle_entry(agent)
    if e is not None and e.sysid is not None:
        return e.sysid
    return _instance(mission, agent) + 1


def px4_ports(mission: Mission, agent: int) -> Px4Ports:
    """The ports of the vehicle flying ``agent``, by px4-rc.mavlink's rule."""
    v = mission.vehicles
    i = _instance(mission, agent)
    e = mission.vehicle_entry(agent)
    if e is not None and e.connection:
        scheme, host, port = parse_connection(e.connection)
        if scheme == "udpout":
            return Px4Ports(port, None)
        return Px4Ports(v.px4_base_port + i, (host, port))
    return Px4Ports(v.px4_base_port + i, ("127.0.0.1", v.base_port + min(i, LAST_OWN_REMOTE)))
