"""A simulated PX4 vehicle's flight modes and arming: what each mode demands, and when it ends.

Hold holds the point where it was entered; Takeoff climbs to its altitude at MPC_TKO_SPEED
and then holds; Land descends (MPC_Z_VEL_MAX_DN above :data:`LAND_ALT2`, MPC_LAND_SPEED
below) and disarms COM_DISARM_LAND after touchdown; Return climbs to RTL_RETURN_ALT above
home (or stays higher), flies home (where it armed) and lands; Offboard follows the latest
SET_POSITION_TARGET_LOCAL_NED. A vehicle armed on the ground that has not taken off after
COM_DISARM_PRFLT disarms. Every mode writes its :class:`~vehicle_sim.px4.state.Demand`: a
position target on the axes it holds, a velocity feed-forward, speed limits.

PX4's rules modelled here (main, early 2026):

- Offboard is available iff the latest offboard_control_mode is younger than COM_OF_LOSS_T
  (``HealthAndArmingChecks/checks/offboardCheck.cpp``); every SET_POSITION_TARGET_LOCAL_NED
  publishes one (``mavlink_receiver.cpp``), in any mode. No rate or duration rule.
- The user's mode intention (``UserModeIntention.cpp``) is kept apart from the mode flown: a
  failsafe overrides it, and when the failsafe's cause is gone the vehicle goes back to it.
- Offboard loss (``commander_params.c``, ``failsafe/failsafe.cpp``): COM_OBL_RC_ACT, default
  0 (Position). 0 Position, 1 Altitude and 2 Manual need RC; without RC (the simulator has
  none) they fall back to Return. 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm. When
  setpoints come again the failsafe clears and the vehicle is back in Offboard by itself.
- Offboard velocities are clipped per axis by MPC_XY_VEL_MAX (horizontal norm),
  MPC_Z_VEL_MAX_UP and MPC_Z_VEL_MAX_DN (``PositionControl.cpp``,
  ``multicopter_position_control_limits_params.c``), read when a setpoint is applied.
- Type masks (``mavlink_receiver.cpp``): each ignore bit makes that axis NaN, so per-axis
  mixes work: 0xDE3 is vx, vy and a z position (altitude held), 0xDC7 velocity only (a vz
  of 0 does not hold altitude against drift), 0xDF8 position only.

The mode numbers are PX4's (:mod:`vehicle_sim.px4.custom_mode`); setpoints arrive in
the vehicle's own local NED frame and are converted to the fleet's ENU (see
:meth:`Px4Modes._local_to_world`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.mavlink.frames import AXIS_MAP, AXIS_SIGN
from vehicle_sim.px4.custom_mode import (
    MODE_HOLD,
    MODE_LAND,
    MODE_OFFBOARD,
    MODE_RTL,
    MODE_TAKEOFF,
)
from vehicle_sim.px4.state import Setpoint, VehicleCore

__all__ = [
    "LAND_ALT2",
    "OBL_ACTIONS",
    "STATE_PERIOD",
    "YAW_RATE_AUTO",
    "Px4Modes",
]

#: How often the mode state machine is looked at (takeoff reached, touchdown, …), s.
STATE_PERIOD = 0.02
#: Land: PX4 descends faster above MPC_LAND_ALT2 (m) and at MPC_LAND_SPEED below it.
LAND_ALT2 = 5.0
#: Auto yaw rate toward a yaw setpoint, rad/s (MPC_YAWRAUTO_MAX ~ 45 deg/s).
YAW_RATE_AUTO = math.radians(45.0)
#: COM_OBL_RC_ACT's values (``commander_params.c``) -> the action flown without RC.
OBL_ACTIONS: dict[int, str] = {
    0: "return",  # Position: needs RC
    1: "return",  # Altitude: needs RC
    2: "return",  # Manual: needs RC
    3: "return",
    4: "land",
    5: "hold",
    6: "terminate",
    7: "disarm",
}


class Px4Modes(VehicleCore):
    """The mode and arming state machine of :class:`~vehicle_sim.px4.vehicle.Px4Vehicle`."""

    __slots__ = ()

    def offboard_available(self, now: float) -> bool:
        """``offboardCheck.cpp``: is the latest setpoint younger than COM_OF_LOSS_T?"""
        last = self._last_setpoint
        return last is not None and now - last < self.param("COM_OF_LOSS_T")

    # ------------------------------------------------------------------ frames

    def _local_to_world(self, p: np.ndarray) -> np.ndarray:
        """A point of the vehicle's local ENU frame (its EKF origin) in the fleet's ENU."""
        if self._frame is None:
            return p
        a, c = self._frame
        return np.asarray(a.T @ (p - c))

    def _local_vector_to_world(self, v: np.ndarray) -> np.ndarray:
        if self._frame is None:
            return v
        return np.asarray(self._frame[0].T @ v)

    def _world_to_local(self, p: np.ndarray) -> np.ndarray:
        if self._frame is None:
            return p
        a, c = self._frame
        return np.asarray(a @ p + c)

    def _world_vector_to_local(self, v: np.ndarray) -> np.ndarray:
        if self._frame is None:
            return v
        return np.asarray(self._frame[0] @ v)

    # ------------------------------------------------------------------ offboard setpoints

    def _handle_message_set_position_target_local_ned(self, msg: Any, now: float) -> None:
        """Keep a LOCAL_NED setpoint (the vehicle's own frame) in the fleet's ENU; in
        Offboard, fly it. An axis the type mask leaves with neither position nor velocity
        holds where it is. Any mode: every setpoint refreshes offboard's availability."""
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
            math.isfinite(values[3 + k]) for k in range(3) if vel_used[k]
        ):
            self.stats.garbage += 1
            return
        # Axes without a position target start at where the vehicle is (local frame), so
        # the conversion to the fleet's frame leaves them where they are.
        target = self._world_to_local(self.kin.position).copy()
        pmask = np.zeros(3)
        vel = np.zeros(3)
        for k in range(3):  # NED axis k is ENU axis AXIS_MAP[k], times AXIS_SIGN[k]
            j = AXIS_MAP[k]
            if pos_used[k]:
                target[j] = AXIS_SIGN[k] * ned_pos[k]
                pmask[j] = 1.0
            if vel_used[k]:
                vel[j] = AXIS_SIGN[k] * ned_vel[k]
        for j in range(3):  # an axis with neither holds where it is
            if not pmask[j] and vel[j] == 0.0 and not vel_used[AXIS_MAP[j]]:
                pmask[j] = 1.0
        target = self._local_to_world(target)
        vel = self._local_vector_to_world(vel)
        yaw = None if mask & mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE else float(msg.yaw)
        yaw_rate = (
            None
            if mask & mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
            else float(msg.yaw_rate)
        )
        self.stats.setpoints += 1
        self._last_setpoint = now
        self._update_yaw(now)
        self._setpoint = Setpoint(target, pmask, vel, bool(any(pos_used)), yaw, yaw_rate)
        if self.mode == MODE_OFFBOARD:
            self._apply_setpoint()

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
        if self.mode == MODE_OFFBOARD and not self.offboard_available(now):
            self._offboard_lost(now)
        elif (
            self._failsafe and self._intention == MODE_OFFBOARD and self.offboard_available(now)
        ):  # the failsafe's cause is gone: back to what the user asked for
            self._failsafe = False
            self._statustext(mavlink2.MAV_SEVERITY_INFO, "Failsafe cleared, back to Offboard")
            self._enter_offboard(now)
        if not self.armed:
            return
        z = float(self.kin.position[2])
        if self.mode == MODE_TAKEOFF:
            if abs(z - float(self.demand.target[2])) < 0.1:
                self._statustext(mavlink2.MAV_SEVERITY_INFO, "Takeoff complete, holding")
                self._enter_hold(now)
                self._intention = MODE_HOLD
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
        if (
            self.armed
            and landed
            and not self._airborne_since_arm
            and now - self._armed_at >= self.param("COM_DISARM_PRFLT")
            and self.mode != MODE_TAKEOFF
        ):
            self._statustext(mavlink2.MAV_SEVERITY_INFO, "Disarmed: no takeoff after arming")
            self._disarm(now)

    def _offboard_lost(self, now: float) -> None:
        """COM_OBL_RC_ACT's action, as a failsafe over the user's intention (Offboard)."""
        self._failsafe = True
        if not self.armed:  # no failsafe action on the ground: the mode falls back to Hold
            self._enter_hold(now)
            return
        action = OBL_ACTIONS.get(int(self.param("COM_OBL_RC_ACT")), "hold")
        self._statustext(mavlink2.MAV_SEVERITY_WARNING, "Failsafe: offboard control lost")
        if action == "return":
            self._enter_rtl(now)
        elif action == "land":
            self._enter_land(now)
        elif action in ("terminate", "disarm"):
            self._disarm(now)
            self._failsafe = False
            self._intention = MODE_HOLD
            self._enter_hold(now)
        else:
            self._enter_hold(now)

    def _set_demand(
        self,
        target: np.ndarray,
        mask: Sequence[float] | np.ndarray,
        velocity: Sequence[float] | np.ndarray,
        limits: Sequence[float],
    ) -> None:
        d = self.demand
        d.target[:] = target
        d.mask[:] = mask
        d.velocity[:] = velocity
        d.limits[:] = limits

    def _position_limits(self) -> tuple[float, float, float]:
        return (
            self.param("MPC_XY_CRUISE"),
            self.param("MPC_Z_VEL_MAX_UP"),
            self.param("MPC_Z_VEL_MAX_DN"),
        )

    def _enter_hold(self, now: float) -> None:
        """Hold (AUTO_LOITER): position hold at the current point."""
        self.mode = MODE_HOLD
        self._rtl_phase = ""
        self._set_demand(
            self.kin.position.copy(), (1.0, 1.0, 1.0), (0.0, 0.0, 0.0), self._position_limits()
        )

    def _enter_land(self, now: float) -> None:
        self.mode = MODE_LAND
        self._rtl_phase = ""
        self._touchdown_at = None
        self._set_demand(
            self.kin.position.copy(), (1.0, 1.0, 0.0), (0.0, 0.0, 0.0), self._position_limits()
        )
        self._set_land_speed(float(self.kin.position[2]))

    def _set_land_speed(self, z: float) -> None:
        speed = self.param("MPC_Z_VEL_MAX_DN") if z > LAND_ALT2 else self.param("MPC_LAND_SPEED")
        self.demand.velocity[2] = -speed
        self.demand.limits[2] = speed

    def _enter_rtl(self, now: float) -> None:
        """Return: climb to RTL_RETURN_ALT above home (stay if higher), fly home, land."""
        self.mode = MODE_RTL
        self._rtl_phase = "climb"
        self._touchdown_at = None
        p = self.kin.position.copy()
        p[2] = max(p[2], float(self._home_enu[2]) + self.param("RTL_RETURN_ALT"))
        self._set_demand(p, (1.0, 1.0, 1.0), (0.0, 0.0, 0.0), self._position_limits())

    def _rtl_progress(self, now: float) -> None:
        p = self.kin.position
        target = self.demand.target
        home = self._home_enu
        if self._rtl_phase == "climb" and abs(p[2] - target[2]) < 0.2:
            self._rtl_phase = "return"
            self._set_demand(
                np.array([home[0], home[1], target[2]]),
                (1.0, 1.0, 1.0),
                (0.0, 0.0, 0.0),
                self._position_limits(),
            )
        elif self._rtl_phase == "return" and math.hypot(p[0] - home[0], p[1] - home[1]) < 0.3:
            self._rtl_phase = "land"
            self._set_demand(
                np.array([home[0], home[1], 0.0]),
                (1.0, 1.0, 0.0),
                (0.0, 0.0, 0.0),
                self._position_limits(),
            )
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
        self._set_demand(sp.target, sp.mask, sp.velocity, self._offboard_limits())

    def _offboard_limits(self) -> tuple[float, float, float]:
        """PositionControl.cpp's limits in Offboard: MPC_XY_VEL_MAX (horizontal norm),
        MPC_Z_VEL_MAX_UP, MPC_Z_VEL_MAX_DN."""
        return (
            self.param("MPC_XY_VEL_MAX"),
            self.param("MPC_Z_VEL_MAX_UP"),
            self.param("MPC_Z_VEL_MAX_DN"),
        )

    def _arm(self, now: float) -> None:
        self.armed = True
        self.demand.armed[0] = True
        self.stats.arms += 1
        self._armed_at = now
        self._airborne_since_arm = not self.landed
        if self.landed:  # home is where it armed (Commander.cpp sets it at arming)
            self._home_enu = self.kin.position.copy()
        if self.mode == MODE_HOLD:
            self._enter_hold(now)

    def _disarm(self, now: float) -> None:
        self.armed = False
        self.demand.armed[0] = False
        self._touchdown_at = None


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi
