"""The parameters of the ArduCopter persona (:mod:`sim.autopilots.arducopter`; only those it uses).

Names, units (ArduPilot's: cm, cm/s, centidegrees, ms where ArduPilot uses them) and defaults
follow ArduCopter 4.x (ArduCopter/Parameters.cpp, libraries/AC_WPNav, AC_AttitudeControl,
AC_PosControl parameter tables; https://ardupilot.org/copter/docs/parameters.html).  ArduPilot
sends every value as a float cast (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST), with the
parameter's own type in param_type; a PARAM_SET of an integer parameter is clamped to its type
(``AP_Param::set_float``), a non-finite one dropped.

:func:`limits` maps them onto the point-mass model's limits (:class:`sim.dynamics.Limits`).
"""
from __future__ import annotations

import math
from typing import Dict, Tuple

from pymavlink.dialects.v20 import common as mavlink

from sim.autopilots.params import ParamDef

INT8 = mavlink.MAV_PARAM_TYPE_INT8
INT16 = mavlink.MAV_PARAM_TYPE_INT16
INT32 = mavlink.MAV_PARAM_TYPE_INT32
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32

# FS_GCS_ENABLE values (ArduCopter/defines.h, events.cpp failsafe_gcs_on_event)
FS_GCS_DISABLED = 0
FS_GCS_ENABLED_ALWAYS_RTL = 1
FS_GCS_ENABLED_CONTINUE_MISSION = 2
FS_GCS_ENABLED_ALWAYS_SMARTRTL_OR_RTL = 3
FS_GCS_ENABLED_ALWAYS_SMARTRTL_OR_LAND = 4
FS_GCS_ENABLED_ALWAYS_LAND = 5
FS_GCS_ENABLED_AUTO_RTL_OR_RTL = 6
FS_GCS_ENABLED_BRAKE_OR_LAND = 7

#: (name, default, type, unit/meaning).  Order = param_index.
PARAM_DEFS: Tuple[ParamDef, ...] = (
    ParamDef("SYSID_THISMAV", 1, INT16, "this vehicle's MAVLink system id (set by the fleet)"),
    ParamDef("SYSID_MYGCS", 255, INT16, "system id of the GCS whose HEARTBEAT feeds the GCS failsafe"),
    ParamDef("FS_GCS_ENABLE", FS_GCS_DISABLED, INT8,
             "GCS failsafe: 0 disabled, 1 RTL, 2 RTL (continue mission: no missions here), 3 SmartRTL->RTL, "
             "4 SmartRTL->Land, 5 Land, 6 Auto DO_LAND_START->RTL, 7 Brake->Land (SmartRTL, AUTO not emulated)"),
    ParamDef("FS_GCS_TIMEOUT", 5.0, REAL32, "s without a HEARTBEAT from SYSID_MYGCS before the GCS failsafe"),
    ParamDef("GUID_TIMEOUT", 3.0, REAL32, "s, GUIDED velocity/acceleration targets expire (vehicle stops)"),
    ParamDef("DISARM_DELAY", 10, INT8, "s, auto-disarm when landed (also armed but never taken off); 0 = off"),
    ParamDef("ARMING_CHECK", 1, INT32, "pre-arm checks bitmask (1 = all, 0 = none)"),
    ParamDef("WPNAV_SPEED", 1000.0, REAL32, "cm/s, horizontal speed in auto/guided navigation"),
    ParamDef("WPNAV_SPEED_UP", 250.0, REAL32, "cm/s, climb rate in auto/guided (also takeoff)"),
    ParamDef("WPNAV_SPEED_DN", 150.0, REAL32, "cm/s, descent rate in auto/guided"),
    ParamDef("WPNAV_ACCEL", 250.0, REAL32, "cm/s/s, horizontal acceleration in auto/guided navigation"),
    ParamDef("WPNAV_ACCEL_Z", 100.0, REAL32, "cm/s/s, vertical acceleration in auto/guided navigation"),
    ParamDef("PILOT_SPEED_UP", 250, INT16, "cm/s, pilot max climb rate"),
    ParamDef("PILOT_SPEED_DN", 0, INT16, "cm/s, pilot max descent rate (0 = PILOT_SPEED_UP)"),
    ParamDef("ANGLE_MAX", 3000, INT16, "cdeg, max lean angle"),
    ParamDef("LAND_SPEED", 50, INT16, "cm/s, final landing descent rate (below LAND_ALT_LOW)"),
    ParamDef("LAND_SPEED_HIGH", 0, INT16, "cm/s, landing descent rate above LAND_ALT_LOW (0 = WPNAV_SPEED_DN)"),
    ParamDef("LAND_ALT_LOW", 1000, INT16, "cm, altitude where the final landing descent starts"),
    ParamDef("RTL_ALT", 1500, INT32, "cm, RTL return altitude (current altitude if higher)"),
    ParamDef("RTL_SPEED", 0, INT16, "cm/s, RTL horizontal speed (0 = WPNAV_SPEED)"),
    ParamDef("RTL_LOIT_TIME", 5000, INT32, "ms, RTL loiter above home before descending"),
    ParamDef("PSC_POSXY_P", 1.0, REAL32, "1/s, horizontal position gain"),
    ParamDef("PSC_VELXY_P", 2.0, REAL32, "1/s, horizontal velocity gain (acc = gain * vel error)"),
    ParamDef("PSC_VELXY_I", 1.0, REAL32, "1/s^2, horizontal velocity I gain"),
    ParamDef("PSC_POSZ_P", 1.0, REAL32, "1/s, vertical position gain"),
    ParamDef("PSC_VELZ_P", 5.0, REAL32, "1/s, vertical velocity gain"),
    ParamDef("PSC_JERK_XY", 5.0, REAL32, "m/s/s/s, jerk limit of the horizontal kinematic shaping (AC_PosControl)"),
    ParamDef("PSC_JERK_Z", 5.0, REAL32, "m/s/s/s, jerk limit of the vertical kinematic shaping (AC_PosControl)"),
    ParamDef("PILOT_ACCEL_Z", 250, INT16, "cm/s/s, pilot vertical acceleration (here: the point mass's vertical "
                                         "acceleration authority outside the shaped GUIDED modes)"),
    ParamDef("INITIAL_MODE", 0, INT8, "flight mode set at the end of the boot ('ArduPilot Ready'): 0 STABILIZE"),
    ParamDef("BARO1_GND_PRESS", 95598.3, REAL32, "Pa, barometer ground pressure (calibrated at boot, "
                                                  "re-notified every 10 s while disarmed)"),
    ParamDef("ATC_ACCEL_R_MAX", 110000.0, REAL32, "cdeg/s/s, max roll acceleration (limits PSC_JERK_XY)"),
    ParamDef("ATC_ACCEL_P_MAX", 110000.0, REAL32, "cdeg/s/s, max pitch acceleration (limits PSC_JERK_XY)"),
    ParamDef("ATC_ANG_YAW_P", 4.5, REAL32, "1/s, yaw angle gain"),
    ParamDef("ATC_SLEW_YAW", 6000.0, REAL32, "cdeg/s, max yaw slew rate"),
    ParamDef("BATT_CAPACITY", 3300, INT32, "mAh"),
)

VEL_Z_I = 2.0   # 1/s^2: the point-mass model's vertical velocity integrator (no single ArduPilot parameter)
CM = 100.0      # ArduPilot's cm, cm/s, cm/s/s, cdeg -> m, m/s, m/s^2, deg
GRAVITY = 9.80665   # m/s^2 (GRAVITY_MSS)


def pilot_speed_dn(p) -> float:
    """m/s; PILOT_SPEED_DN 0 means PILOT_SPEED_UP (ArduCopter get_pilot_speed_dn())."""
    return (p["PILOT_SPEED_DN"] or p["PILOT_SPEED_UP"]) / CM


def land_speed_high(p) -> float:
    """m/s above LAND_ALT_LOW; LAND_SPEED_HIGH 0 means WPNAV_SPEED_DN."""
    return (p["LAND_SPEED_HIGH"] or p["WPNAV_SPEED_DN"]) / CM


def jerk_xy(p) -> float:
    """m/s^3: PSC_JERK_XY, at most what the attitude controller's angular acceleration allows
    (AC_PosControl::set_max_speed_accel_xy: 0.5 sqrt(WPNAV_ACCEL * snap), snap = ATC_ACCEL_*_MAX g)."""
    snap = math.radians(min(p["ATC_ACCEL_R_MAX"], p["ATC_ACCEL_P_MAX"]) / CM) * GRAVITY
    j = p["PSC_JERK_XY"]
    if snap > 0:
        j = min(j, 0.5 * math.sqrt(p["WPNAV_ACCEL"] / CM * snap))
    return max(j, 0.1)


def limits(p) -> Dict[str, float]:
    """Field values for :meth:`sim.dynamics.Limits.set_values` (SI units: m/s, m/s^2, rad, 1/s)."""
    return dict(
        xy_vel_max=p["WPNAV_SPEED"] / CM,
        z_vel_up=max(p["WPNAV_SPEED_UP"], p["PILOT_SPEED_UP"]) / CM,
        z_vel_dn=max(p["WPNAV_SPEED_DN"] / CM, pilot_speed_dn(p), land_speed_high(p)),
        # the shaping of GUIDED (AC_PosControl, in the persona) limits the vertical acceleration of the
        # path to WPNAV_ACCEL_Z; the point mass may correct faster (PILOT_ACCEL_Z, the larger)
        acc_up=max(p["WPNAV_ACCEL_Z"], p["PILOT_ACCEL_Z"]) / CM,
        acc_dn=max(p["WPNAV_ACCEL_Z"], p["PILOT_ACCEL_Z"]) / CM,
        tilt_max=math.radians(p["ANGLE_MAX"] / CM),
        xy_p=p["PSC_POSXY_P"], z_p=p["PSC_POSZ_P"],
        xy_vel_p=p["PSC_VELXY_P"], xy_vel_i=p["PSC_VELXY_I"],
        z_vel_p=p["PSC_VELZ_P"], z_vel_i=VEL_Z_I,
        yaw_p=p["ATC_ANG_YAW_P"], yawrate_max=math.radians(p["ATC_SLEW_YAW"] / CM),
    )
