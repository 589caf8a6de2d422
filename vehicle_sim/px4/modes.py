"""A simulated PX4 vehicle's flight modes and arming: what each mode demands, and when it ends.

Hold holds the point where it was entered; Takeoff climbs to its altitude at MPC_TKO_SPEED
and then holds; Land descends (MPC_Z_VEL_MAX_DN above :data:`LAND_ALT2`, MPC_LAND_SPEED
below) and disarms COM_DISARM_LAND after touchdown; Return climbs to RTL_RETURN_ALT, flies
home and lands; Offboard follows the latest SET_POSITION_TARGET_LOCAL_NED, and when none has
come for COM_OF_LOSS_T it takes the action COM_OBL_RC_ACT names. A vehicle armed on the
ground that has not taken off after COM_DISARM_PRFLT disarms. Every mode writes its
:class:`~vehicle_sim.px4.state.Demand`: a position target on the axes it holds, a velocity
feed-forward, speed limits.

The mode numbers are PX4's (:mod:`gcs_bearing.mavlink.autopilots.px4`); setpoints arrive in
NED and are converted to the vehicle's ENU through :mod:`gcs_bearing.mavlink.frames`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.mavlink.autopilots.px4 import (
    MODE_HOLD,
    MODE_LAND,
    MODE_OFFBOARD,
    MODE_RTL,
    MODE_TAKEOFF,
)
from gcs_bearing.mavlink.frames import AXIS_MAP, AXIS_SIGN
from vehicle_sim.px4.state import Setpoint, VehicleCore

__all__ = [
    "LAND_ALT2",
    "STATE_PERIOD",
    "STREAM_MAX_GAP",
    "STREAM_MIN_DURATION",
    "YAW_RATE_AUTO",
    "Px4Modes",
]

#: A setpoint stream is live when no gap exceeds this (2 Hz, PX4 docs), s.
STREAM_MAX_GAP = 0.5
#: ... and it has lasted this long ("about 1 s" of stream before the switch), s.
STREAM_MIN_DURATION = 0.9
#: How often the mode state machine is looked at (takeoff reached, touchdown, …), s.
STATE_PERIOD = 0.02
#: Land: PX4 descends faster above MPC_LAND_ALT2 (m) and at MPC_LAND_SPEED below it.
LAND_ALT2 = 5.0
#: Auto yaw rate toward a yaw setpoint, rad/s (MPC_YAWRAUTO_MAX ~ 45 deg/s).
YAW_RATE_AUTO = math.radians(45.0)


class Px4Modes(VehicleCore):
    """The mode and arming state machine of :class:`~vehicle_sim.px4.vehicle.Px4Vehicle`."""

    __slots__ = ()

    def setpoint_stream_live(self, now: float) -> bool:
        """Have setpoints streamed at > 2 Hz for about a second (PX4's offboard entry rule)?"""
        if self._last_setpoint is None or self._stream_start is None:
            return False
        return (
            now - self._last_setpoint <= STREAM_MAX_GAP
            and now - self._stream_start >= STREAM_MIN_DURATION
        )

    # ------------------------------------------------------------------ offboard setpoints

    def _handle_message_set_position_target_local_ned(self, msg: Any, now: float) -> None:
        """Keep a LOCAL_NED setpoint in ENU; in Offboard, fly it. An axis the type mask
        leaves with neither position nor velocity holds where it is."""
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
        target = np.zeros(3)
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
                target[j] = self.kin.position[j]
                pmask[j] = 1.0
        yaw = None if mask & mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE else float(msg.yaw)
        yaw_rate = (
            None
            if mask & mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
            else float(msg.yaw_rate)
        )
        self.stats.setpoints += 1
        if self._last_setpoint is None or now - self._last_setpoint > STREAM_MAX_GAP:
            self._stream_start = now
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
        if (
            self.mode == MODE_OFFBOARD
            and self._last_setpoint is not None
            and now - self._last_setpoint >= self.param("COM_OF_LOSS_T")
        ):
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
            self._set_demand(
                np.array([0.0, 0.0, target[2]]),
                (1.0, 1.0, 1.0),
                (0.0, 0.0, 0.0),
                self._position_limits(),
            )
        elif self._rtl_phase == "return" and math.hypot(p[0], p[1]) < 0.3:
            self._rtl_phase = "land"
            self._set_demand(
                np.array([0.0, 0.0, 0.0]), (1.0, 1.0, 0.0), (0.0, 0.0, 0.0), self._position_limits()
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


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi
