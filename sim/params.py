"""PX4 parameters the simulated vehicle exposes over the MAVLink parameter
protocol (PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET -> PARAM_VALUE).

Names, units and defaults follow PX4 (commander, mc_pos_control, navigator
parameter definitions).  INT32 values are sent *bytewise* in the float
``param_value`` field, as PX4 does (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE):
use :func:`int_to_wire` / :func:`wire_to_int` to convert.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Dict, Iterator, List, Optional, Tuple

from pymavlink.dialects.v20 import common as mavlink

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32

# COM_OBL_RC_ACT values (PX4 commander_params.yaml: 0 Position, 1 Altitude,
# 2 Manual, 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm).
OBL_POSITION = 0
OBL_ALTITUDE = 1
OBL_MANUAL = 2
OBL_RETURN = 3
OBL_LAND = 4
OBL_HOLD = 5
OBL_TERMINATE = 6
OBL_DISARM = 7


@dataclass(frozen=True)
class ParamDef:
    name: str
    default: float
    ptype: int  # MAV_PARAM_TYPE_*
    doc: str


#: (name, default, type, unit/meaning).  Order = param_index.
PARAM_DEFS: Tuple[ParamDef, ...] = (
    ParamDef("COM_OF_LOSS_T", 1.0, REAL32, "s, offboard setpoint loss timeout"),
    ParamDef("COM_OBL_RC_ACT", OBL_POSITION, INT32,
             "offboard loss action: 0 Position,1 Altitude,2 Manual (no RC in sim: -> Return), 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm"),
    ParamDef("COM_DISARM_LAND", 2.0, REAL32, "s, auto-disarm delay after landing"),
    ParamDef("COM_DISARM_PRFLT", 10.0, REAL32, "s, auto-disarm if armed on ground and no takeoff"),
    ParamDef("COM_RC_IN_MODE", 1, INT32, "RC input mode (no RC in the simulator)"),
    ParamDef("NAV_DLL_ACT", 0, INT32, "GCS data link loss action (not simulated)"),
    ParamDef("NAV_RCL_ACT", 2, INT32, "RC loss action (not simulated)"),
    ParamDef("MPC_XY_VEL_MAX", 12.0, REAL32, "m/s, max horizontal velocity"),
    ParamDef("MPC_XY_CRUISE", 5.0, REAL32, "m/s, horizontal cruise speed in auto modes"),
    ParamDef("MPC_Z_VEL_MAX_UP", 3.0, REAL32, "m/s, max climb rate"),
    ParamDef("MPC_Z_VEL_MAX_DN", 1.5, REAL32, "m/s, max descent rate"),
    ParamDef("MPC_ACC_HOR", 3.0, REAL32, "m/s^2, horizontal acceleration in auto modes (braking point of Hold)"),
    ParamDef("MPC_ACC_HOR_MAX", 5.0, REAL32,
             "m/s^2, max horizontal acceleration (informational: offboard acceleration is tilt-limited)"),
    ParamDef("MPC_ACC_UP_MAX", 4.0, REAL32, "m/s^2, max upward acceleration"),
    ParamDef("MPC_ACC_DOWN_MAX", 3.0, REAL32, "m/s^2, max downward acceleration"),
    ParamDef("MPC_TILTMAX_AIR", 45.0, REAL32, "deg, max tilt in air"),
    ParamDef("MPC_TKO_SPEED", 1.5, REAL32, "m/s, takeoff climb rate"),
    ParamDef("MPC_LAND_SPEED", 0.7, REAL32, "m/s, landing descent rate"),
    ParamDef("MPC_LAND_ALT1", 10.0, REAL32, "m, below this altitude RTL/land descends at MPC_LAND_SPEED"),
    ParamDef("MPC_XY_P", 0.95, REAL32, "1/s, horizontal position gain"),
    ParamDef("MPC_Z_P", 1.0, REAL32, "1/s, vertical position gain"),
    ParamDef("MPC_XY_VEL_P_ACC", 1.8, REAL32, "1/s, horizontal velocity P gain (acc = gain * vel error)"),
    ParamDef("MPC_XY_VEL_I_ACC", 0.4, REAL32, "1/s^2, horizontal velocity I gain"),
    ParamDef("MPC_Z_VEL_P_ACC", 4.0, REAL32, "1/s, vertical velocity P gain"),
    ParamDef("MPC_Z_VEL_I_ACC", 2.0, REAL32, "1/s^2, vertical velocity I gain"),
    ParamDef("MPC_YAWRAUTO_MAX", 45.0, REAL32, "deg/s, max yaw rate"),
    ParamDef("MC_YAW_P", 2.8, REAL32, "1/s, yaw angle gain"),
    ParamDef("MIS_TAKEOFF_ALT", 2.5, REAL32, "m, default takeoff altitude above home"),
    ParamDef("RTL_RETURN_ALT", 60.0, REAL32, "m, RTL return altitude above home"),
    ParamDef("RTL_DESCEND_ALT", 30.0, REAL32, "m, RTL descend altitude (informational)"),
    ParamDef("BAT1_N_CELLS", 4, INT32, "battery cells"),
    ParamDef("BAT1_CAPACITY", 5000.0, REAL32, "mAh"),
    ParamDef("SYS_AUTOSTART", 4001, INT32, "airframe (4001 = generic quadcopter)"),
    ParamDef("MAV_TYPE", mavlink.MAV_TYPE_QUADROTOR, INT32, "MAV_TYPE reported in HEARTBEAT"),
    ParamDef("MAV_SYS_ID", 1, INT32, "this vehicle's MAVLink system id (set by the fleet)"),
)

_BY_NAME: Dict[str, int] = {p.name: i for i, p in enumerate(PARAM_DEFS)}
_INDEXES: Dict[int, Dict[str, int]] = {id(PARAM_DEFS): _BY_NAME}   # name -> index per definition table
_INT_TYPES = (mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_UINT8, mavlink.MAV_PARAM_TYPE_INT16,
              mavlink.MAV_PARAM_TYPE_UINT16, mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_UINT32)


def int_to_wire(value: int) -> float:
    """INT32 value -> float with the same bytes (PX4 bytewise encoding).

    Exact for every value whose bit pattern is not a float32 signalling NaN
    (e.g. all of -2**22 .. 0x7F800000); CPython quiets signalling NaNs in
    float32 -> float conversion.  No parameter here comes near those values."""
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


def wire_to_int(value: float) -> int:
    """Inverse of :func:`int_to_wire`."""
    return struct.unpack("<i", struct.pack("<f", float(value)))[0]


def _name(raw) -> str:
    if isinstance(raw, (bytes, bytearray)):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


class ParamStore:
    """Parameter values of one vehicle (floats for REAL32, ints for the integer types).

    ``defs`` is the persona's definition table (default: the PX4 one above); ``bytewise``
    selects how integer values travel in PARAM_VALUE.param_value: PX4 copies the bytes
    (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE), ArduPilot casts to float
    (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)."""

    def __init__(self, overrides: Optional[Dict[str, float]] = None,
                 defs: Tuple[ParamDef, ...] = PARAM_DEFS, bytewise: bool = True):
        self.defs = defs
        self.bytewise = bytewise
        by_name = _INDEXES.get(id(defs))
        if by_name is None:
            by_name = _INDEXES[id(defs)] = {p.name: i for i, p in enumerate(defs)}
        self._by_name = by_name
        self._values: List[float] = [p.default for p in defs]
        for name, value in (overrides or {}).items():
            self.set(name, value)

    def __len__(self) -> int:
        return len(self.defs)

    def __getitem__(self, name: str) -> float:
        return self._values[self._by_name[name]]

    def __contains__(self, name: str) -> bool:
        return _name(name) in self._by_name

    def index(self, name: str) -> Optional[int]:
        return self._by_name.get(_name(name))

    def set(self, name: str, value: float) -> bool:
        """Set by name; integer params are rounded.  False if unknown/not finite."""
        i = self._by_name.get(_name(name))
        if i is None or not math.isfinite(float(value)):
            return False
        d = self.defs[i]
        self._values[i] = int(round(value)) if d.ptype in _INT_TYPES else float(value)
        return True

    def set_from_wire(self, name: str, wire_value: float, wire_type: int) -> Optional[int]:
        """Apply a PARAM_SET.  Returns the param index, or None if unknown."""
        i = self._by_name.get(_name(name))
        if i is None:
            return None
        d = self.defs[i]
        if d.ptype in _INT_TYPES and self.bytewise:
            if wire_type in _INT_TYPES:
                value = wire_to_int(wire_value)
            else:  # a client sending an int param as a plain float
                value = wire_value
            ok = self.set(d.name, value)
        else:
            ok = self.set(d.name, wire_value)
        return i if ok else None

    def wire(self, index: int) -> Tuple[str, float, int]:
        """(param_id, param_value as sent, param_type) for PARAM_VALUE."""
        d = self.defs[index]
        v = self._values[index]
        bytewise = self.bytewise and d.ptype in _INT_TYPES
        return d.name, (int_to_wire(v) if bytewise else float(v)), d.ptype

    def items(self) -> Iterator[Tuple[str, float]]:
        for d, v in zip(self.defs, self._values):
            yield d.name, v
