"""VehicleLink as a specification: a GCS session paired in memory with a PX4-like peer.

Time is an argument everywhere; nothing sleeps. ``MiniPx4`` below is a small
pymavlink-made peer with PX4's rules that matter to the link (heartbeat,
COMMAND_ACK, SET_MESSAGE_INTERVAL, OFFBOARD refused without a setpoint stream);
the stub's full personality (vehicle_sim.px4) is exercised in its own tests.
"""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.mavlink.autopilots.px4 import custom_mode
from gcs_bearing.mavlink.setpoints import TYPE_MASK_VELOCITY

OFFBOARD = custom_mode(6)


HOLD = custom_mode(4, 3)


class MiniPx4:
    """Just enough PX4 for the link: heartbeat, ACKs, message interval, offboard rule."""

    def __init__(self, sysid: int = 3, compid: int = 1, key: bytes | None = None) -> None:
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = 1
        self.sysid = sysid
        self.custom_mode = HOLD
        self.armed = False
        self.position = np.array([0.0, 0.0, -10.0])  # NED
        self.velocity = np.zeros(3)
        self.interval: float | None = None  # LOCAL_POSITION_NED period, s
        self.next_position = 0.0
        self.next_heartbeat = 0.0
        self.setpoint_times: list[float] = []
        self.received: list[object] = []
        self.mute_acks = 0  # drop this many COMMAND_LONGs without an answer
        self.out: list[bytes] = []

    def send(self, msg: object) -> None:
        self.out.append(msg.pack(self.mav))  # type: ignore[attr-defined]
        self.mav.seq = (self.mav.seq + 1) % 256

    def heartbeat(self) -> bytes:
        base = 1 | (128 if self.armed else 0)
        msg = mavlink2.MAVLink_heartbeat_message(
            2, 12, base, self.custom_mode, 4 if self.armed else 3, 3
        )
        return msg.pack(self.mav)

    def receive(self, data: bytes, now: float) -> None:
        for msg in self.mav.parse_buffer(data) or []:
            self.received.append(msg)
            handler = getattr(self, "_on_" + msg.get_type(), None)
            if handler is not None:
                handler(msg, now)

    def tick(self, now: float) -> None:
        if now >= self.next_heartbeat:
            self.out.append(self.heartbeat())
            self.mav.seq = (self.mav.seq + 1) % 256
            self.next_heartbeat = now + 1.0
        if self.interval is not None and now >= self.next_position - 1e-9:
            x, y, z = self.position
            vx, vy, vz = self.velocity
            self.send(
                mavlink2.MAVLink_local_position_ned_message(int(now * 1000), x, y, z, vx, vy, vz)
            )
            self.next_position = now + self.interval

    def _on_SET_POSITION_TARGET_LOCAL_NED(self, msg: object, now: float) -> None:
        self.setpoint_times.append(now)
        if msg.type_mask == TYPE_MASK_VELOCITY:  # type: ignore[attr-defined]
            self.velocity = np.array([msg.vx, msg.vy, msg.vz])  # type: ignore[attr-defined]

    def _ack(self, command: int, result: int) -> None:
        self.send(mavlink2.MAVLink_command_ack_message(command, result, 0, 0, 255, 190))

    def _on_COMMAND_LONG(self, msg: object, now: float) -> None:
        if self.mute_acks > 0:
            self.mute_acks -= 1
            return
        cmd = msg.command  # type: ignore[attr-defined]
        if cmd == 511:
            self.interval = msg.param2 / 1e6  # type: ignore[attr-defined]
            self._ack(cmd, 0)
        elif cmd == 400:
            self.armed = msg.param1 == 1.0  # type: ignore[attr-defined]
            self._ack(cmd, 0)
        elif cmd == 176:
            mode = custom_mode(int(msg.param2), int(msg.param3))  # type: ignore[attr-defined]
            recent = [t for t in self.setpoint_times if now - t <= 1.0]
            if mode == OFFBOARD and len(recent) < 3:
                self.send(mavlink2.MAVLink_statustext_message(3, b"Offboard: no setpoint stream"))
                self._ack(cmd, 1)  # TEMPORARILY_REJECTED
                return
            self.custom_mode = mode
            self._ack(cmd, 0)
        else:
            self._ack(cmd, 3)

    def advance(self, dt: float) -> None:
        self.position = self.position + dt * self.velocity
