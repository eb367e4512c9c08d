"""The parameters of the PX4 persona (:mod:`sim.autopilots.px4`).

Names, units, defaults and ranges follow PX4 (the commander, mc_pos_control, navigator parameter
definitions: ``commander_params.yaml``, ``multicopter_*_params.yaml``); a range is given only
where PX4 documents one (min/max, or the values of an enum). INT32 values travel *bytewise* in the
float ``param_value`` field, as PX4 does (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE).

What a PARAM_SET outside the range does: real PX4 stores it (``param_set_internal`` checks neither
range nor finiteness; the min/max are metadata for the ground station, which QGroundControl
enforces); this persona refuses it and answers PARAM_VALUE with the unchanged value
(:attr:`RangePolicy.REJECT`), so a client that would send such a value is caught in our tests.

:func:`limits` maps the parameters onto the point-mass model (:class:`sim.dynamics.Limits`).
"""
from __future__ import annotations

import math
from typing import Dict, Tuple

from pymavlink.dialects.v20 import common as mavlink

from sim.autopilots.params import ParamDef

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

#: (name, default, type, unit/meaning, min, max).  Order = param_index.
PARAM_DEFS: Tuple[ParamDef, ...] = (
    ParamDef("COM_OF_LOSS_T", 1.0, REAL32, "s, offboard setpoint loss timeout", 0.0, 60.0),
    ParamDef("COM_OBL_RC_ACT", OBL_POSITION, INT32,
             "offboard loss action: 0 Position, 1 Altitude, 2 Manual (no RC in sim: -> Return), 3 Return, "
             "4 Land, 5 Hold, 6 Terminate, 7 Disarm", OBL_POSITION, OBL_DISARM),
    ParamDef("COM_DISARM_LAND", 2.0, REAL32, "s, auto-disarm delay after landing (<= 0: off)"),
    ParamDef("COM_DISARM_PRFLT", 10.0, REAL32, "s, auto-disarm if armed on ground and no takeoff (<= 0: off)"),
    ParamDef("COM_RC_IN_MODE", 1, INT32, "RC input mode (no RC in the simulator)", 0, 8),
    ParamDef("NAV_DLL_ACT", 0, INT32, "GCS data link loss action (not simulated)", 0, 6),
    ParamDef("NAV_RCL_ACT", 2, INT32, "RC loss action (not simulated)", 1, 7),
    ParamDef("MPC_XY_VEL_MAX", 12.0, REAL32, "m/s, max horizontal velocity", 0.0, 20.0),
    ParamDef("MPC_XY_CRUISE", 5.0, REAL32, "m/s, horizontal cruise speed in auto modes", 3.0, 20.0),
    ParamDef("MPC_Z_VEL_MAX_UP", 3.0, REAL32, "m/s, max climb rate", 0.5, 8.0),
    ParamDef("MPC_Z_VEL_MAX_DN", 1.5, REAL32, "m/s, max descent rate", 0.5, 4.0),
    ParamDef("MPC_ACC_HOR", 3.0, REAL32, "m/s^2, horizontal acceleration in auto modes (braking point of Hold)",
             2.0, 15.0),
    ParamDef("MPC_ACC_HOR_MAX", 5.0, REAL32,
             "m/s^2, max horizontal acceleration (informational: offboard acceleration is tilt-limited)", 2.0, 15.0),
    ParamDef("MPC_ACC_UP_MAX", 4.0, REAL32, "m/s^2, max upward acceleration", 2.0, 15.0),
    ParamDef("MPC_ACC_DOWN_MAX", 3.0, REAL32, "m/s^2, max downward acceleration", 2.0, 15.0),
    ParamDef("MPC_TILTMAX_AIR", 45.0, REAL32, "deg, max tilt in air", 20.0, 89.0),
    ParamDef("MPC_TKO_SPEED", 1.5, REAL32, "m/s, takeoff climb rate", 1.0, 5.0),
    ParamDef("MPC_LAND_SPEED", 0.7, REAL32, "m/s, landing descent rate", 0.6, None),
    ParamDef("MPC_LAND_ALT1", 10.0, REAL32, "m, below this altitude RTL/land descends at MPC_LAND_SPEED", 0.0, 122.0),
    ParamDef("MPC_XY_P", 0.95, REAL32, "1/s, horizontal position gain", 0.0, 2.0),
    ParamDef("MPC_Z_P", 1.0, REAL32, "1/s, vertical position gain", 0.1, 1.5),
    ParamDef("MPC_XY_VEL_P_ACC", 1.8, REAL32, "1/s, horizontal velocity P gain (acc = gain * vel error)", 1.2, 5.0),
    ParamDef("MPC_XY_VEL_I_ACC", 0.4, REAL32, "1/s^2, horizontal velocity I gain", 0.0, 60.0),
    ParamDef("MPC_Z_VEL_P_ACC", 4.0, REAL32, "1/s, vertical velocity P gain", 2.0, 15.0),
    ParamDef("MPC_Z_VEL_I_ACC", 2.0, REAL32, "1/s^2, vertical velocity I gain", 0.2, 3.0),
    ParamDef("MPC_YAWRAUTO_MAX", 45.0, REAL32, "deg/s, max yaw rate", 5.0, 360.0),
    ParamDef("MPC_TKO_RAMP_T", 3.0, REAL32, "s, takeoff ramp: the climb-rate setpoint rises from the "
             "zero-thrust value to MPC_TKO_SPEED in this time", 0.0, 10.0),
    ParamDef("COM_SPOOLUP_TIME", 1.0, REAL32, "s, motor spool-up after arming before a takeoff can start", 0.0, 5.0),
    ParamDef("NAV_MC_ALT_RAD", 0.8, REAL32, "m, altitude acceptance radius (takeoff complete this close)", 0.05, 200.0),
    ParamDef("MC_PITCH_P", 6.5, REAL32, "1/s, attitude angle gain (its time constant lags the acceleration)",
             0.0, 12.0),
    ParamDef("SIH_MASS", 1.0, REAL32, "kg, SIH airframe mass", 0.0, None),
    ParamDef("SIH_KDV", 1.0, REAL32, "N/(m/s), SIH first-order (linear) drag coefficient", 0.0, None),
    ParamDef("SIH_T_TAU", 0.05, REAL32, "s, SIH motor (thrust) time constant", 0.0, None),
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


#: The estimator's velocity error (EKF2 on SIH's simulated sensors; PX4 has no parameter for it),
#: measured through MAVLink on PX4 SIH (tests/fixtures/px4_sitl_probe.json and the lab runs): the
#: reported horizontal velocity wanders ~0.2-0.3 m/s RMS per axis (vertical ~0.09) with a period of
#: ~10 s, and PX4's position hold sits |b| / MPC_XY_P off its target (0.32-0.57 m mean), the
#: reference loop 0.22 m. Std per axis (m/s) and correlation time (s) of the Gauss-Markov model
#: (sim.dynamics, Limits.wander_*):
EST_VEL_WANDER_XY_M_S = 0.15
EST_VEL_WANDER_Z_M_S = 0.05
EST_VEL_WANDER_TAU_S = 3.0
#: ... larger right after lift-off, settling in flight (EKF2 converging in the air): real PX4 SIH
#: held position worse early in the flight (0.32-0.57 m mean, 13-23 s after lift-off) than it
#: tracked the reference loop later (0.22 m, ~50 s after lift-off). Extra std at lift-off (m/s) and
#: its time constant (s of flight):
EST_VEL_WANDER_XY0_M_S = 0.6
EST_VEL_WANDER_SETTLE_S = 8.0
#: ... and the thrust direction's error (the attitude estimate's tilt error times g): PX4's velocity
#: integrator (MPC_XY_VEL_I_ACC) takes it out of its own position and velocity loops, but an
#: acceleration-only setpoint has no integrator behind it, so the vehicle drifts: measured on SIH as
#: the acceleration pulse's drift (-0.9 m in 5 s after a +1 m/s^2 pulse) and the measured loop's
#: 1.5-5.9 m (k2/k1 = 10 s over a 0.04 1/s^2 loop: ~25 m per m/s^2). Std per axis (m/s^2), correlation time (s):
EST_TILT_ACC_M_S2 = 0.1
EST_TILT_TAU_S = 20.0
#: Its constant part (m/s^2, a direction per vehicle). SIH's varies from boot to boot: the measured
#: loop's mean error was 5.8-6.9 m in four probe runs and 1.9 m in a fifth (2026-12-22); 0.2 gives
#: the persona 3.6 m, in the middle of that spread (0.3 gave 5.2 m).
EST_TILT_BIAS_M_S2 = 0.2
#: The acceleration's lag beyond 1 / MC_PITCH_P and SIH_T_TAU: PX4's rate loop, mixer and uORB hops
#: between an offboard acceleration and SIH's thrust (no PX4 parameter). Measured on PX4 SIH with the
#: probe's +-1 m/s^2 pulses, their own drift differenced out (tests/fixtures/px4_sitl_probe.json,
#: accel_pulse.response_m_s, 2026-12-22): the velocity answers ~0.1 s later than those two lags alone
#: predict (0.12 m/s at 0.4 s where they give 0.19; 0.48 m/s at 1 s where they give 0.55; the peak,
#: 0.56 m/s, at 1.2 s). Best fit: a 0.1 s dead time in front of the two lags (rms 0.008-0.026 m/s
#: over 0-2.2 s, drag 1.1-1.0 1/s); the point mass has lags, not dead times, so it is a third 0.1 s
#: of lag, added to SIH_T_TAU's (rms 0.027 m/s; velocity at 1 s 0.495 m/s, 2 s 0.327 m/s over 24
#: seeds, real 0.48 / 0.285). It also moves the velocity step's t10 from 0.20 to 0.26 s (real 0.32-0.34).
ACC_PIPELINE_LAG_S = 0.1


def limits(p) -> Dict[str, float]:
    """Field values for :meth:`sim.dynamics.Limits.set_values` (SI units: m/s, m/s^2, rad, 1/s, s)
    from a store of the parameters above, including PX4 SIH's airframe (drag SIH_KDV / SIH_MASS,
    the acceleration lags 1 / MC_PITCH_P and SIH_T_TAU + ACC_PIPELINE_LAG_S) and EKF2's velocity error."""
    mass = max(p["SIH_MASS"], 1e-3)
    return dict(
        drag=p["SIH_KDV"] / mass, int_sep=math.inf, acc_tau=1.0 / max(p["MC_PITCH_P"], 0.1),
        acc_tau2=p["SIH_T_TAU"] + ACC_PIPELINE_LAG_S,
        wander_xy=EST_VEL_WANDER_XY_M_S, wander_z=EST_VEL_WANDER_Z_M_S, wander_tau=EST_VEL_WANDER_TAU_S,
        wander_xy0=EST_VEL_WANDER_XY0_M_S, wander_settle=EST_VEL_WANDER_SETTLE_S,
        tilt_err=EST_TILT_ACC_M_S2, tilt_tau=EST_TILT_TAU_S, tilt_bias=EST_TILT_BIAS_M_S2,
        xy_vel_max=p["MPC_XY_VEL_MAX"], z_vel_up=p["MPC_Z_VEL_MAX_UP"], z_vel_dn=p["MPC_Z_VEL_MAX_DN"],
        acc_up=p["MPC_ACC_UP_MAX"], acc_dn=p["MPC_ACC_DOWN_MAX"], tilt_max=math.radians(p["MPC_TILTMAX_AIR"]),
        xy_p=p["MPC_XY_P"], z_p=p["MPC_Z_P"], xy_vel_p=p["MPC_XY_VEL_P_ACC"], xy_vel_i=p["MPC_XY_VEL_I_ACC"],
        z_vel_p=p["MPC_Z_VEL_P_ACC"], z_vel_i=p["MPC_Z_VEL_I_ACC"], yaw_p=p["MC_YAW_P"],
        yawrate_max=math.radians(p["MPC_YAWRAUTO_MAX"]),
    )
