"""vehicle-sim's PX4: one simulated PX4 autopilot per vehicle, MAVLink in and out, no I/O.

:class:`Px4Vehicle` is the vehicle; :class:`Kinematics` and :class:`Demand` are what it
shares with the fleet that flies it; :class:`Signing` configures MAVLink 2 signing;
:class:`Refusals` is what a misbehaving vehicle will not do;
:class:`VehicleStats` counts its traffic. The ``MODE_*`` values are PX4's HEARTBEAT
``custom_mode`` of the modes the simulator flies.
"""

from vehicle_sim.px4.custom_mode import (
    MODE_HOLD,
    MODE_LAND,
    MODE_MISSION,
    MODE_OFFBOARD,
    MODE_RTL,
    MODE_TAKEOFF,
)
from vehicle_sim.px4.state import Demand, Kinematics, Refusals, Signing, VehicleStats
from vehicle_sim.px4.vehicle import MAX_DATAGRAM, RECV_BUFFER, Px4Vehicle

__all__ = [
    "MAX_DATAGRAM",
    "MODE_HOLD",
    "MODE_LAND",
    "MODE_MISSION",
    "MODE_OFFBOARD",
    "MODE_RTL",
    "MODE_TAKEOFF",
    "RECV_BUFFER",
    "Demand",
    "Kinematics",
    "Px4Vehicle",
    "Refusals",
    "Signing",
    "VehicleStats",
]
