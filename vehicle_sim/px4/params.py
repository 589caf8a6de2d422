"""A simulated PX4 vehicle's parameters and how they travel in PARAM_VALUE and PARAM_SET.

The parameters the simulator's modes and failsafes read, with PX4's defaults (main, early
2026: ``commander_params.c``, ``rtl_params.c``, ``multicopter_position_control_limits_params.c``,
``mc_pos_control_params.c``). An unknown name on PARAM_SET or PARAM_REQUEST_READ gets no
answer, as PX4's ``mavlink_parameters.cpp``. PX4 encodes parameters byte-wise
(MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE): an INT32 value travels as its four bytes in
the message's float field, a REAL32 as itself.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

__all__ = [
    "PARAM_INT32",
    "PARAM_REAL32",
    "Param",
    "default_params",
    "float_bits_to_int",
    "int_to_float_bits",
    "param_name",
]

PARAM_REAL32: int = mavlink2.MAV_PARAM_TYPE_REAL32
PARAM_INT32: int = mavlink2.MAV_PARAM_TYPE_INT32


@dataclass(slots=True)
class Param:
    """One parameter: its name, MAV_PARAM_TYPE and value."""

    name: str
    type: int
    value: float | int

    def wire_value(self) -> float:
        """The value as PARAM_VALUE's float field carries it (INT32 byte-wise)."""
        return int_to_float_bits(int(self.value)) if self.type == PARAM_INT32 else float(self.value)

    def set_from_wire(self, param_type: int, value: float) -> bool:
        """Take a PARAM_SET's value; False (and no change) when its type is not ours. A
        non-finite REAL32 is ignored."""
        if param_type != self.type:
            return False
        if self.type == PARAM_INT32:
            self.value = float_bits_to_int(float(value))
        elif math.isfinite(float(value)):
            self.value = float(value)
        return True


def default_params(sysid: int) -> list[Param]:
    """Every parameter of a vehicle with system id ``sysid``, in PARAM_VALUE index order."""
    return [
        Param("MAV_SYS_ID", PARAM_INT32, sysid),
        Param("COM_OF_LOSS_T", PARAM_REAL32, 1.0),
        # 0 Position (Return without RC), 1 Altitude (Return without RC), 2 Manual (Return),
        # 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm: commander_params.c, default 0.
        Param("COM_OBL_RC_ACT", PARAM_INT32, 0),
        Param("MIS_TAKEOFF_ALT", PARAM_REAL32, 2.5),
        Param("MPC_TKO_SPEED", PARAM_REAL32, 1.5),
        Param("MPC_LAND_SPEED", PARAM_REAL32, 0.7),
        Param("MPC_XY_CRUISE", PARAM_REAL32, 5.0),
        Param("MPC_XY_VEL_MAX", PARAM_REAL32, 12.0),
        Param("MPC_Z_VEL_MAX_UP", PARAM_REAL32, 3.0),
        Param("MPC_Z_VEL_MAX_DN", PARAM_REAL32, 1.5),
        Param("RTL_RETURN_ALT", PARAM_REAL32, 60.0),
        Param("COM_DISARM_LAND", PARAM_REAL32, 2.0),
        Param("COM_DISARM_PRFLT", PARAM_REAL32, 10.0),
    ]


def int_to_float_bits(value: int) -> float:
    """INT32 parameter on the wire: the int's bytes in the float field (byte-wise)."""
    return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])


def float_bits_to_int(value: float) -> int:
    """The INT32 whose bytes a PARAM_SET's float field carries."""
    return int(struct.unpack("<i", struct.pack("<f", value))[0])


def param_name(raw: Any) -> str:
    """A ``param_id`` field (bytes or str, NUL-padded) as a name."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).rstrip("\x00")
