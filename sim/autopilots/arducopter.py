"""The ArduCopter persona: what ArduCopter 4.5 shows over MAVLink, on the fleet's point-mass dynamics.

An emulation on the same dynamics and links as the PX4 persona (both derive from
:class:`sim.autopilots.base.Persona`), calibrated against ArduCopter 4.5.7 SITL by
tests/test_persona_calibration.py (the recording: tests/fixtures/ardupilot_sitl_probe.json); where
the two disagree, SITL is right. Units: local NED m, m/s, m/s^2 from the vehicle's home; times s of
the fleet's monotonic clock ("boot clock": s since the vehicle's boot); ArduPilot's parameters in
their own units (cm, cm/s, cm/s/s, cdeg, ms). What it follows, and where from:

* Boot (:meth:`ArduCopterPersona.timeline`, measured on SITL): HEARTBEAT from ``--boot-delay``;
  "ArduPilot Ready" at 2.28 s, where init_ardupilot's set_mode(INITIAL_MODE) reverts a mode set
  during the boot to STABILIZE; the EKF's origin at 19.87 s (GPS_GLOBAL_ORIGIN and HOME_POSITION,
  each once and unrequested, HOME_POSITION with q = NaN x 4 as 4.5.7 sends it; before it a
  REQUEST_MESSAGE for either is ACCEPTED and nothing is sent); "EKF3 IMU0 is using GPS" at 41.27 s:
  from then LOCAL_POSITION_NED (if asked for) and arming in the position modes. ``--ekf-delay S``
  (FleetOptions.ekf_delay_s) scales the three so that the EKF uses GPS at S, for tests.
* Streams (the SRn_ rates default to 0): only HEARTBEAT at 1 Hz unless SET_MESSAGE_INTERVAL asks
  (accepted before the EKF too; 0 = the default, off); unrequested besides: STATUSTEXT, TIMESYNC
  answers, and PARAM_VALUE of BARO1_GND_PRESS (AP_Baro::update_calibration notifies it at most every
  10 s while disarmed). LOCAL_POSITION_NED is timed by the persona itself (not the fleet's batch)
  because it reports the EKF's velocity: the true one plus a constant offset
  (:data:`EKF_VEL_OFFSET_NED`, measured on SITL: the reported velocity minus the position's derivative).
* HEARTBEAT: MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_ARDUPILOTMEGA, custom_mode = the ArduCopter mode
  number, base_mode and system_status as ``GCS_MAVLINK_Copter::base_mode()`` /
  ``vehicle_system_status()`` (ArduCopter/GCS_Mavlink.cpp): CRITICAL in a failsafe, STANDBY
  while landed, else ACTIVE; sent at once on a mode change (Copter::set_mode).
* Modes STABILIZE, GUIDED, LOITER, BRAKE, LAND, RTL (:mod:`gcs.mavlink.ardupilot`) by
  MAV_CMD_DO_SET_MODE (param2 = mode number) and SET_MODE, which ArduPilot acknowledges with a
  COMMAND_ACK whose ``command`` is MAVLINK_MSG_ID_SET_MODE (GCS_Common.cpp handle_set_mode);
  a refused change is MAV_RESULT_FAILED, base_mode without CUSTOM_MODE_ENABLED DENIED. Disarmed,
  every emulated mode is accepted (``ignore_checks = !motors->armed()``); armed, the position
  modes need the EKF's position. There is no RC: the throttle stick reads as minimum, so
  STABILIZE/LOITER on the ground stay there and in the air descend at the pilot's max descent rate.
* Arming (AP_Arming / AP_Arming_Copter, refusals as an arming command reports them, "Arm: ..."):
  "Arm: Mode not armable" in BRAKE/LAND/RTL, "Arm: Need Position Estimate" in a position mode
  before the EKF uses GPS, "Arm: AHRS not healthy" (the persona's wording) before ``--arm-delay``;
  disarm only when landed (or forced with 21196). Auto disarm (Copter::auto_disarm_check): landed
  for DISARM_DELAY s (armed and never taken off included); LAND and RTL disarm at touchdown (land
  detector: 1 s on the ground, LAND_DETECTOR_TRIGGER_SEC).
* MAV_CMD_NAV_TAKEOFF (``Mode::do_user_takeoff``): accepted only armed, landed, in GUIDED
  (:data:`USER_TAKEOFF`) and with param7 (m ABOVE HOME) above the current altitude, otherwise
  MAV_RESULT_FAILED. AutoTakeoff: ON_GROUND while the motors spool up and the throttle ramps
  (:data:`TAKEOFF_GROUND_S`, measured), then TAKEOFF along the vertical shaping (WPNAV_SPEED_UP,
  WPNAV_ACCEL_Z, PSC_JERK_Z) until the path is within the stopping distance of 10 % of
  WPNAV_SPEED_UP of the altitude, then IN_AIR, holding there.
* GUIDED (ModeGuided, AC_PosControl): every target drives AC_PosControl's kinematic path
  (:class:`PosControl`, ported from libraries/AP_Math/control.cpp: sqrt_controller, shape_accel,
  shape_vel_accel(_xy), shape_pos_vel_accel(_xy)) with GUIDED's limits: WPNAV_SPEED, WPNAV_ACCEL,
  PSC_JERK_XY (at most 0.5 sqrt(WPNAV_ACCEL ATC_ACCEL_R/P_MAX g)) horizontally, WPNAV_SPEED_UP/_DN,
  WPNAV_ACCEL_Z, PSC_JERK_Z vertically, advanced every :data:`PSC_DT`; the point mass (PSC_POSXY_P,
  PSC_VELXY_P/_I as its cascade's gains) is handed the path's position, velocity and acceleration
  and tracks it, as ArduCopter's position and velocity PIDs do. So a velocity target is answered
  as an S-curve (jerk and acceleration limited), an acceleration target is integrated (the
  velocity stays when the acceleration goes back to 0) and a position target is flown to with
  the speed limits along the line. Targets older than GUID_TIMEOUT s have their velocity and
  acceleration zeroed (a shaped stop; positions do not expire). "When providing Pos, Vel and/or
  Accel all 3 axis must be provided": a vector is used only if none of its three ignore bits is
  set; accepted combinations position, velocity (+acceleration), acceleration,
  position+velocity(+acceleration); any other combination, an unsupported frame or a force
  setpoint re-initialises GUIDED (ModeGuided::init: zero velocity, a shaped stop). Frames
  LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED; GLOBAL(_INT) (AMSL) and
  GLOBAL_RELATIVE_ALT(_INT) (above home). Targets are ignored outside GUIDED and do not lift a
  landed vehicle.
* Non-finite targets, as SITL (built with floating-point exceptions trapped) does: a NaN in a used
  velocity survives and holds (the vector sqrt_controller gives no correction for an error whose
  length is not positive); a non-finite used position (or GLOBAL_INT altitude) kills SITL
  ("Floating point exception"): the persona prints "ABORTED" on stderr and goes silent for good
  (:meth:`ArduCopterPersona._abort`); a non-finite acceleration (not measured) stops it with a
  STATUSTEXT.
* Non-finite command parameters (:data:`ArduCopterPersona.COMMAND_PARAMS_READ`): ArduCopter
  computes with some parameters of a command even when unused (NAV_TAKEOFF param3 goes through
  ``is_zero()``, ARM_DISARM param2 through ``is_equal()``, DO_SET_MODE params 1-2 are cast to
  integers); with NaN there, SITL dies. The persona refuses such a command with MAV_RESULT_DENIED,
  a CRITICAL STATUSTEXT and a line on stderr, so a ground station that pads commands with NaN is
  caught in our tests.
* GCS failsafe (``Copter::failsafe_gcs_check`` / ``failsafe_gcs_on_event``, events.cpp): only
  with FS_GCS_ENABLE != 0 and after a HEARTBEAT from SYSID_MYGCS has been heard once; no such
  HEARTBEAT for FS_GCS_TIMEOUT s -> disarmed: announce only; landed: disarm; else the
  FS_GCS_ENABLE action (RTL, or LAND with a 4 s pause; SmartRTL and AUTO are not emulated and
  fall back as ArduCopter does when they are unavailable); "GCS Failsafe Cleared" on recovery.
* LAND: descends at LAND_SPEED_HIGH (0 = WPNAV_SPEED_DN) above LAND_ALT_LOW, then LAND_SPEED.
  RTL: climbs to RTL_ALT (or stays higher), returns at RTL_SPEED (0 = WPNAV_SPEED), loiters
  RTL_LOIT_TIME, lands. BRAKE: stops at BRAKE_DECEL and holds. (These fly the point-mass cascade
  directly, without AC_PosControl's shaping.)
* Parameters (:mod:`sim.autopilots.arducopter_params`) over the parameter protocol, float-cast
  encoding; a non-finite PARAM_SET is dropped without an answer and integers are clamped to their
  type, as ``GCS_MAVLINK::handle_param_set`` / ``AP_Param::set_float`` do.

Not emulated: RC and its failsafe, EKF/GPS failsafes, fence, battery failsafe, FS_OPTIONS,
GUID_OPTIONS (the default: position and velocity stabilised), the attitude controller (the point
mass's acceleration lag stands in; SITL answers a velocity step ~0.05-0.2 s later than the persona),
the SITL motor model (the takeoff's ground phase is a measured time), missions and AUTO, SmartRTL,
terrain frames, SET_ATTITUDE_TARGET, DO_REPOSITION.
"""
from __future__ import annotations

import enum
import math
import sys
import time
from typing import Dict, Optional, Tuple

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.mavlink import ardupilot as am
from sim.autopilots import arducopter_params as ap
from sim.autopilots import messages, targets
from sim.autopilots.base import MESSAGE_RATE_MAX_HZ, Persona, RtlPhase
from sim.autopilots.targets import NON_FINITE, Target, TargetRules
from sim.autopilots.params import RangePolicy
from sim.spec import AutopilotKind

__all__ = ["ArduCopterPersona", "Guided", "USER_TAKEOFF"]

LAND_DETECT_S = 1.0       # s on the ground before "landed" (LAND_DETECTOR_TRIGGER_SEC, land_detector.cpp)
LAND_PAUSE_S = 4.0        # s a failsafe LAND holds before descending (set_mode_land_with_pause, events.cpp)
BRAKE_DECEL_M_S2 = 7.5    # BRAKE_MODE_DECEL_RATE 750 cm/s/s (mode_brake.cpp)
CM = ap.CM                # ArduPilot parameters in cm, cm/s, cm/s/s
MS = 1000.0               # ... and ms
FW_MAJOR, FW_MINOR, FW_PATCH = 4, 5, 7
PSC_DT = 0.01             # s, the persona's step of AC_PosControl's path (ArduCopter: 400 Hz; 100 Hz is close)
# The boot timeline of ArduCopter 4.5.7 SITL, s of boot clock (tests/fixtures/ardupilot_sitl_probe.json):
READY_S = 2.28            # "ArduPilot Ready": init_ardupilot ends with set_mode(INITIAL_MODE)
ORIGIN_S = 19.87          # the EKF's origin (GPS_GLOBAL_ORIGIN, HOME_POSITION)
EKF_GPS_S = 41.27         # "EKF3 IMU0 is using GPS": a position estimate, LOCAL_POSITION_NED
BARO_NOTIFY_S = 10.0      # AP_Baro::update_calibration notifies BARO1_GND_PRESS at most this often, disarmed
#: s from NAV_TAKEOFF to land_complete cleared (AutoTakeoff::run: MOT_SPOOL_TIME spool-up, then the
#: throttle ramp of TKOFF_SLEW_TIME until TKOFF_THR_MAX or an upward acceleration of half
#: WPNAV_ACCEL_Z): measured on SITL (2.82 s), the persona has no throttle to ramp
TAKEOFF_GROUND_S = 2.82
#: m/s NED: the reported velocity (LOCAL_POSITION_NED, GLOBAL_POSITION_INT) minus the derivative of
#: the reported position, constant, measured on SITL's EKF3 (-0.018 / +0.020 and -0.016 / +0.018 in
#: two loops); the autopilot's own loops stabilise the position, so only a ground station that damps
#: with the reported velocity is pushed by it
EKF_VEL_OFFSET_NED = (-0.018, 0.020, 0.0)
HEARTBEAT_ID = mavlink.MAVLINK_MSG_ID_HEARTBEAT
LPN_ID = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
GPI_ID = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
ORIGIN_ID = mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN
HOME_ID = mavlink.MAVLINK_MSG_ID_HOME_POSITION

#: modes the persona flies (others are refused with MAV_RESULT_FAILED)
EMULATED = (am.STABILIZE, am.GUIDED, am.LOITER, am.BRAKE, am.LAND, am.RTL)
#: modes that need a position estimate to be entered (Mode::requires_GPS())
NEED_POSITION = (am.GUIDED, am.LOITER, am.BRAKE, am.RTL)
#: modes from which arming is refused ("Arm: Mode not armable"; Mode::allows_arming() false)
NOT_ARMABLE = (am.AUTO, am.RTL, am.LAND, am.BRAKE, am.NUMBER["CIRCLE"], am.NUMBER["SMART_RTL"],
               am.NUMBER["AUTO_RTL"])
#: modes whose MAV_CMD_NAV_TAKEOFF is accepted.  Real ArduCopter also takes off in pilot modes
#: (LOITER, ALT_HOLD, POSHOLD: Mode::has_user_takeoff()); without RC those would descend again
#: at once, so the persona accepts GUIDED only.
USER_TAKEOFF = (am.GUIDED,)


# ==================================================================================== AC_PosControl
# The kinematic shaping of ArduPilot's position controller (libraries/AP_Math/control.cpp and
# AC_PosControl::input_*), ported axis for axis. Units SI (m, m/s, m/s^2, m/s^3); the horizontal
# functions take (2,) vectors, the vertical ones scalars in ArduPilot's up-positive sense.
def sqrt_controller(error: float, p: float, second_ord_lim: float, dt: float) -> float:
    """control.cpp sqrt_controller: a P controller near zero that becomes sqrt(2 a e) beyond
    second_ord_lim / p^2, never overshooting the error within dt. A non-finite error gives a
    non-finite rate, which :func:`constrain` turns into the middle of its range (as AP's
    constrain_float does with NaN)."""
    if second_ord_lim <= 0.0:
        rate = error * p
    elif p == 0.0:
        rate = math.copysign(math.sqrt(2.0 * second_ord_lim * abs(error)), error) if error else 0.0
    else:
        linear = second_ord_lim / (p * p)
        if error > linear:
            rate = math.sqrt(2.0 * second_ord_lim * (error - linear / 2.0))
        elif error < -linear:
            rate = -math.sqrt(2.0 * second_ord_lim * (-error - linear / 2.0))
        else:
            rate = error * p
    if dt > 0.0:
        return constrain(rate, -abs(error) / dt, abs(error) / dt)
    return rate


def constrain(x: float, lo: float, hi: float) -> float:
    """AP's constrain_float: NaN -> (lo + hi) / 2 (itself NaN if a bound is)."""
    if x != x:
        return (lo + hi) / 2.0
    return lo if x < lo else hi if x > hi else x


def sqrt_controller_xy(error: np.ndarray, p: float, second_ord_lim: float, dt: float) -> np.ndarray:
    """The vector form: along the error, zero for an error whose length is not positive (a NaN
    component included: ``!is_positive(NaN)``)."""
    n = math.hypot(error[0], error[1])
    if not n > 0.0:
        return np.zeros(2)
    return error * (sqrt_controller(n, p, second_ord_lim, dt) / n)


def limit_length(v: np.ndarray, max_len: float) -> np.ndarray:
    n = math.hypot(v[0], v[1])
    return v * (max_len / n) if n > max_len > 0.0 else v


def limit_accel_corner_xy(vel: np.ndarray, accel: np.ndarray, accel_max: float) -> np.ndarray:
    """control.cpp limit_accel_corner_xy: limit |accel| to accel_max keeping 1/sqrt(2) of it for the
    cross-track part when the along-track part dominates."""
    n = math.hypot(vel[0], vel[1])
    if not n > 0.0:
        return limit_length(accel, accel_max)
    u = vel / n
    along = float(u @ accel)
    cross = accel - u * along
    if along * along <= float(cross @ cross):
        return limit_length(accel, accel_max)
    cross = limit_length(cross, accel_max / math.sqrt(2.0))
    a_dir = math.sqrt(max(accel_max * accel_max - float(cross @ cross), 0.0))
    return cross + u * constrain(along, -a_dir, a_dir)


def shape_accel(accel_target: float, accel: float, jerk_max: float, dt: float) -> float:
    """control.cpp shape_accel: move accel towards accel_target at most jerk_max dt."""
    return accel + constrain(accel_target - accel, -jerk_max * dt, jerk_max * dt)


def shape_accel_xy(accel_target: np.ndarray, accel: np.ndarray, jerk_max: float, dt: float) -> np.ndarray:
    return accel + limit_length(accel_target - accel, jerk_max * dt)


def shape_vel_accel(vel_in: float, accel_in: float, vel: float, accel: float, accel_min: float,
                    accel_max: float, jerk_max: float, dt: float, limit_total: bool) -> float:
    """control.cpp shape_vel_accel: the jerk-limited acceleration that takes ``vel`` to ``vel_in``
    (KPa = jerk / accel limit, the correction within [accel_min, accel_max]) plus ``accel_in``."""
    err = vel_in - vel
    kpa = jerk_max / accel_max if err > 0.0 else jerk_max / -accel_min
    a = constrain(sqrt_controller(err, kpa, jerk_max, dt), accel_min, accel_max) + accel_in
    if limit_total:
        a = constrain(a, accel_min, accel_max)
    return shape_accel(a, accel, jerk_max, dt)


def shape_vel_accel_xy(vel_in: np.ndarray, accel_in: np.ndarray, vel: np.ndarray, accel: np.ndarray,
                       accel_max: float, jerk_max: float, dt: float, limit_total: bool) -> np.ndarray:
    a = sqrt_controller_xy(vel_in - vel, jerk_max / accel_max, jerk_max, dt)
    a = limit_accel_corner_xy(vel_in, a, accel_max) + accel_in
    if limit_total:
        a = limit_length(a, accel_max)
    return shape_accel_xy(a, accel, jerk_max, dt)


def shape_pos_vel_accel(pos_in: float, vel_in: float, accel_in: float, pos: float, vel: float, accel: float,
                        vel_min: float, vel_max: float, accel_min: float, accel_max: float, jerk_max: float,
                        dt: float, limit_total: bool) -> float:
    """control.cpp shape_pos_vel_accel (ArduPilot 4.5): the velocity that closes the position error
    (sqrt controller, KPv = jerk / 2 accel, half the acceleration), shaped by :func:`shape_vel_accel`."""
    err = pos_in - pos
    if err > 0.0:
        a_tc, kpv = -0.5 * accel_min, 0.5 * jerk_max / -accel_min
    else:
        a_tc, kpv = 0.5 * accel_max, 0.5 * jerk_max / accel_max
    v = sqrt_controller(err, kpv, a_tc, dt)
    if vel_min < 0.0 or vel_max > 0.0:
        v = constrain(v, vel_min, vel_max)
    v += vel_in
    if limit_total and vel_max > vel_min:
        v = constrain(v, vel_min, vel_max)
    return shape_vel_accel(v, accel_in, vel, accel, accel_min, accel_max, jerk_max, dt, limit_total)


def shape_pos_vel_accel_xy(pos_in: np.ndarray, vel_in: np.ndarray, accel_in: np.ndarray, pos: np.ndarray,
                           vel: np.ndarray, accel: np.ndarray, vel_max: float, accel_max: float,
                           jerk_max: float, dt: float, limit_total: bool) -> np.ndarray:
    v = sqrt_controller_xy(pos_in - pos, 0.5 * jerk_max / accel_max, 0.5 * accel_max, dt)
    if vel_max > 0.0:
        v = limit_length(v, vel_max)
    v = v + vel_in
    if limit_total and vel_max > 0.0:
        v = limit_length(v, vel_max)
    return shape_vel_accel_xy(v, accel_in, vel, accel, accel_max, jerk_max, dt, limit_total)


class PosControl:
    """The kinematic target of AC_PosControl: ``pos`` (3,) m, ``vel`` (3,) m/s (_vel_desired) and
    ``acc`` (3,) m/s^2 (_accel_desired), local NED, advanced each ``dt`` and shaped towards the
    GUIDED input by the functions above with the limits of :meth:`set_limits` (GUIDED's:
    WPNAV_SPEED, WPNAV_ACCEL, PSC_JERK_XY horizontally; WPNAV_SPEED_UP/_DN, WPNAV_ACCEL_Z,
    PSC_JERK_Z vertically). The vehicle (the point-mass cascade with PSC_POSXY_P, PSC_VELXY_P/I)
    is handed this path and tracks it, as ArduCopter's position and velocity PIDs do."""

    ACCEL_Z_DOWN_MAX = 7.5     # m/s^2: input_*_z constrain the downward acceleration to 750 cm/s/s

    def __init__(self):
        self.pos = np.zeros(3)
        self.vel = np.zeros(3)
        self.acc = np.zeros(3)
        self.set_limits(10.0, 2.5, 5.0, 2.5, 1.5, 1.0, 5.0)

    def set_limits(self, vel_xy: float, accel_xy: float, jerk_xy: float, vel_up: float, vel_dn: float,
                   accel_z: float, jerk_z: float) -> None:
        self.vel_xy, self.accel_xy, self.jerk_xy = vel_xy, max(accel_xy, 0.01), max(jerk_xy, 0.01)
        self.vel_up, self.vel_dn = vel_up, vel_dn
        self.accel_z, self.jerk_z = max(accel_z, 0.01), max(jerk_z, 0.01)

    def init(self, pos, vel, acc=(0.0, 0.0, 0.0)) -> None:
        """init_xy_controller / init_z_controller: at the vehicle's position, velocity and
        acceleration (ArduPilot takes the acceleration from the lean angles into the velocity PID's
        integrator: the vehicle keeps accelerating as it did)."""
        self.pos = np.array(pos, dtype=float)
        self.vel = np.array(vel, dtype=float)
        self.acc = np.array(acc, dtype=float)

    def _advance(self, dt: float) -> None:
        """update_pos_vel_accel(_xy): the path moves on with its acceleration."""
        self.pos += self.vel * dt + 0.5 * self.acc * dt * dt
        self.vel += self.acc * dt

    def _z_limits(self):
        a = self.accel_z
        return -min(a, self.ACCEL_Z_DOWN_MAX), a

    # ---- the inputs (each advances the path by dt first, as AC_PosControl::input_*)
    def input_vel_accel(self, vel_in: np.ndarray, acc_in: np.ndarray, dt: float) -> None:
        """input_vel_accel_xy / _z: towards velocity ``vel_in`` (m/s NED) with feed-forward
        ``acc_in``; ``vel_in`` itself moves on with ``acc_in`` (it is updated in place). A NaN in
        vel_in gives no correction on its axis pair (xy) or axis (z): the path keeps its velocity."""
        self._advance(dt)
        self.acc[:2] = shape_vel_accel_xy(vel_in[:2], acc_in[:2], self.vel[:2], self.acc[:2], self.accel_xy,
                                          self.jerk_xy, dt, False)
        amin, amax = self._z_limits()
        self.acc[2] = -shape_vel_accel(-vel_in[2], -acc_in[2], -self.vel[2], -self.acc[2], amin, amax,
                                       self.jerk_z, dt, False)
        vel_in += acc_in * dt

    def input_accel(self, acc_in: np.ndarray, dt: float) -> None:
        """input_accel_xy / _z: the path's acceleration moves to ``acc_in`` at the jerk limits; the
        path integrates it (GUIDED stabilises the vehicle to that path)."""
        self._advance(dt)
        self.acc[:2] = shape_accel_xy(acc_in[:2], self.acc[:2], self.jerk_xy, dt)
        self.acc[2] = shape_accel(acc_in[2], self.acc[2], self.jerk_z, dt)

    def input_pos(self, pos_in: np.ndarray, dt: float) -> None:
        """input_pos_xyz: to a position (m NED) at the speed limits along the straight line to it
        (kinematic_limit)."""
        self._advance(dt)
        d = pos_in - self.pos
        n = float(np.linalg.norm(d))
        vxy = vz = 0.0
        if n > 0.0:
            u = d / n
            h = math.hypot(u[0], u[1])
            up = -u[2]
            vmax_z = self.vel_up if up > 0 else self.vel_dn
            if h < 1e-9:
                vm = vmax_z
            elif abs(up) < 1e-9 or abs(up) / h < vmax_z / max(self.vel_xy, 1e-9):
                vm = self.vel_xy / h
            else:
                vm = vmax_z / abs(up)
            vxy, vz = vm * h, abs(vm * up)
        zero2 = np.zeros(2)
        self.acc[:2] = shape_pos_vel_accel_xy(pos_in[:2], zero2, zero2, self.pos[:2], self.vel[:2], self.acc[:2],
                                              vxy, self.accel_xy, self.jerk_xy, dt, False)
        amin, amax = self._z_limits()
        self.acc[2] = -shape_pos_vel_accel(-pos_in[2], 0.0, 0.0, -self.pos[2], -self.vel[2], -self.acc[2],
                                           -vz, vz, amin, amax, self.jerk_z, dt, False)

    def input_pos_vel_accel(self, pos_in: np.ndarray, vel_in: np.ndarray, acc_in: np.ndarray, dt: float,
                            z_pos_only: bool = False) -> None:
        """input_pos_vel_accel_xy / _z: to a moving target; ``pos_in`` and ``vel_in`` move on with
        ``vel_in`` and ``acc_in`` (updated in place). The vertical velocity limits are WPNAV_SPEED_UP
        and _DN."""
        self._advance(dt)
        self.acc[:2] = shape_pos_vel_accel_xy(pos_in[:2], vel_in[:2], acc_in[:2], self.pos[:2], self.vel[:2],
                                              self.acc[:2], self.vel_xy, self.accel_xy, self.jerk_xy, dt, False)
        amin, amax = self._z_limits()
        self.acc[2] = -shape_pos_vel_accel(-pos_in[2], -vel_in[2], -acc_in[2], -self.pos[2], -self.vel[2],
                                           -self.acc[2], -self.vel_dn, self.vel_up, amin, amax, self.jerk_z, dt,
                                           False)
        pos_in += vel_in * dt + 0.5 * acc_in * dt * dt
        vel_in += acc_in * dt

    def ahead(self, dt: float):
        """(pos, vel, acc) of the path ``dt`` s ahead at constant acceleration."""
        return self.pos + self.vel * dt + 0.5 * self.acc * dt * dt, self.vel + self.acc * dt, self.acc.copy()


class FailsafeAction(enum.Enum):
    RTL = "rtl"
    LAND = "land"
    BRAKE = "brake"


#: FS_GCS_ENABLE -> what this persona does (SmartRTL/AUTO unavailable: their fallbacks)
FS_ACTION = {
    ap.FS_GCS_ENABLED_ALWAYS_RTL: FailsafeAction.RTL, ap.FS_GCS_ENABLED_CONTINUE_MISSION: FailsafeAction.RTL,
    ap.FS_GCS_ENABLED_ALWAYS_SMARTRTL_OR_RTL: FailsafeAction.RTL,
    ap.FS_GCS_ENABLED_ALWAYS_SMARTRTL_OR_LAND: FailsafeAction.LAND,
    ap.FS_GCS_ENABLED_ALWAYS_LAND: FailsafeAction.LAND, ap.FS_GCS_ENABLED_AUTO_RTL_OR_RTL: FailsafeAction.RTL,
    ap.FS_GCS_ENABLED_BRAKE_OR_LAND: FailsafeAction.BRAKE,
}


class Guided(enum.Enum):
    """GUIDED sub-modes (ModeGuided::SubMode; STOP = init(true) or a timeout: hold where it stops)."""

    TAKEOFF = "takeoff"
    POS = "pos"
    VELACCEL = "velaccel"
    ACCEL = "accel"
    POSVELACCEL = "posvelaccel"
    STOP = "stop"


_EXPIRING = (Guided.VELACCEL, Guided.ACCEL, Guided.POSVELACCEL)


class ArduCopterPersona(Persona):
    """One ArduCopter-like vehicle (see the module docstring)."""

    KIND = AutopilotKind.ARDUPILOT
    MAV_AUTOPILOT = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT |
                    mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT |
                    mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT |
                    mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED |
                    mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT |
                    mavlink.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION |
                    mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
    # "4.5.7 official": major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE_OFFICIAL
    FLIGHT_SW_VERSION = (FW_MAJOR << 24) | (FW_MINOR << 16) | (FW_PATCH << 8) | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
    SYSID_PARAM = "SYSID_THISMAV"
    PARAM_DEFS = ap.PARAM_DEFS
    PARAM_BYTEWISE = False
    PARAM_POLICY = RangePolicy.CLAMP
    PARAM_ANSWER_NON_FINITE = False
    SET_MODE_ACK_COMMAND = mavlink.MAVLINK_MSG_ID_SET_MODE
    #: what GCS_MAVLINK(_Copter)::handle_command_* computes with (1-based), read even when "unused"
    COMMAND_PARAMS_READ = {
        mavlink.MAV_CMD_NAV_TAKEOFF: (3, 7),                     # is_zero(param3), param7 * 100
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM: (1, 2),            # is_equal(param1, 1), is_equal(param2, magic)
        mavlink.MAV_CMD_DO_SET_MODE: (1, 2),                     # (uint8_t)param1, (uint32_t)param2
        mavlink.MAV_CMD_REQUEST_MESSAGE: (1,),                   # (uint32_t)param1
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: (1, 2),            # (uint32_t)param1, (int32_t)param2
        mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: (1,),
        mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: (1,),    # is_equal(param1, 1)
        mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: (1,),         # is_equal(param1, 1)
    }
    DISARM_REFUSED = (mavlink.MAV_RESULT_FAILED, None)
    TARGET_RULES = TargetRules(       # "all 3 axis must be provided"; BODY_* positions are offsets
        whole_vectors=True,
        position_offset_frames=(mavlink.MAV_FRAME_LOCAL_OFFSET_NED, mavlink.MAV_FRAME_BODY_NED,
                                mavlink.MAV_FRAME_BODY_OFFSET_NED),
        position_rotated_frames=(mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED))
    BOOT_MODE, LAND_MODE, RTL_MODE = am.STABILIZE, am.LAND, am.RTL
    MESSAGE_HANDLERS = {**Persona.MESSAGE_HANDLERS, "HEARTBEAT": "_on_heartbeat"}

    # ================================================================ lifecycle
    def boot(self, now: float) -> None:
        self.land_complete = True
        self.ground_since: Optional[float] = now
        self.disarm_begin = now
        self.guided = Guided.STOP
        self.guided_update = -math.inf
        self.g_pos = np.zeros(3)                 # GUIDED's targets (m, m/s, m/s^2 NED; NaN: not given)
        self.g_vel = np.zeros(3)
        self.g_acc = np.zeros(3)
        self.g_yaw, self.g_yaw_rate = math.nan, math.nan
        self.pc = PosControl()
        self.pc_time: Optional[float] = None
        self.tko_since = -math.inf               # s: NAV_TAKEOFF accepted (the ground phase)
        self.tko_alt = 0.0                       # m above home
        self.tko_complete = False
        self.gcs_seen: Optional[float] = None
        self.fs_gcs = False
        self.land_pause_until = -math.inf
        self.ready = False                       # "ArduPilot Ready": init_ardupilot done
        self.origin_set = False                  # the EKF has an origin (and home is set)
        self.ekf_ok = False                      # the EKF uses GPS: a position estimate
        self.baro_notified = -math.inf
        self.dead = getattr(self, "dead", False)
        self.lpn_hz: Dict[int, float] = {}       # link -> LOCAL_POSITION_NED rate asked for (Hz)
        self.lpn_gen: Dict[int, int] = getattr(self, "lpn_gen", {})
        for k in list(self.lpn_gen):
            self.lpn_gen[k] += 1                 # a reboot cancels the streams' timers
        super().boot(now)
        self._arm_pc(now)

    def _limits(self) -> Dict[str, float]:
        return ap.limits(self.params)

    def battery_cells(self) -> int:
        return 4

    def timeline(self) -> Tuple[float, float, float]:
        """s of boot clock: ("ArduPilot Ready", EKF origin, EKF using GPS). The real ones
        (:data:`READY_S`, :data:`ORIGIN_S`, :data:`EKF_GPS_S`), or with ``FleetOptions.ekf_delay_s``
        = S all three scaled so the EKF uses GPS at S (``--ekf-delay``, for tests)."""
        d = getattr(getattr(self.fleet, "opt", None), "ekf_delay_s", None)
        k = 1.0 if d is None else float(d) / EKF_GPS_S
        return READY_S * k, ORIGIN_S * k, EKF_GPS_S * k

    def position_ok(self, now: float) -> bool:
        """Copter::position_ok(): the EKF has an absolute position (it uses GPS)."""
        return self.ekf_ok or (self.booted and now - self.boot_time >= self.timeline()[2])

    def armable(self) -> bool:
        now = self.fleet.now()
        return (self.healthy(now) and not self.faults.refuse_arm and
                (self.mode not in NEED_POSITION or self.position_ok(now)))

    def update(self, now: float) -> None:
        """The fleet's commander tick; a dead vehicle (the NaN position abort) does nothing."""
        if self.dead:
            return
        if not self.booted:                      # ArduPilot's SRn_ rates: nothing but HEARTBEAT
            for k in range(len(self.stream_hz)):
                self.stream_hz[k] = {HEARTBEAT_ID: 1.0}
        super().update(now)

    def handle(self, msg, link) -> None:
        if not self.dead:
            super().handle(msg, link)

    def start_reboot(self, now: float) -> None:
        super().start_reboot(now)
        for k in range(len(self.stream_hz)):
            self.stream_hz[k] = {HEARTBEAT_ID: 1.0}

    def _boot_timeline(self, now: float) -> None:
        """"ArduPilot Ready" (init_ardupilot ends with set_mode(INITIAL_MODE): a mode set during the
        boot reverts; the barometer is calibrated), then the EKF's origin (GPS_GLOBAL_ORIGIN and
        HOME_POSITION, each once, unrequested), then its use of GPS (LOCAL_POSITION_NED, position
        modes armable)."""
        t = now - self.boot_time
        t_ready, t_origin, t_gps = self.timeline()
        if not self.ready and t >= t_ready:
            self.ready = True
            self.statustext(mavlink.MAV_SEVERITY_INFO, "ArduPilot Ready")
            initial = int(self.params["INITIAL_MODE"])
            if self.mode != initial and initial in EMULATED:
                self._set_mode(initial, now)
        if self.ready and not self.armed and now - self.baro_notified >= BARO_NOTIFY_S:
            self.baro_notified = now             # AP_Baro::update_calibration: notified every 10 s
            self._send_param(self.params.index("BARO1_GND_PRESS"))
        if not self.origin_set and t >= t_origin:
            self.origin_set = True
            self.statustext(mavlink.MAV_SEVERITY_INFO, "EKF3 IMU0 origin set")
            self.emit_to_all(ORIGIN_ID)
            self.emit_to_all(HOME_ID)
        if not self.ekf_ok and t >= t_gps:
            self.ekf_ok = True
            self.statustext(mavlink.MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS")
            for k in range(len(self.links)):
                self._lpn_restart(k)

    # ================================================================ streams
    def _lpn_restart(self, k: int) -> None:
        """LOCAL_POSITION_NED on link k at the rate asked for, from when the EKF has a position
        (GCS_MAVLINK::send_local_position: only with AP_AHRS::get_relative_position_NED_origin).
        Timed by the persona itself (not the fleet's batched stream) so that it reports
        :meth:`reported_local`."""
        gen = self.lpn_gen.get(k, 0) + 1
        self.lpn_gen[k] = gen
        hz = self.lpn_hz.get(k, 0.0)
        if hz > 0.0 and self.ekf_ok and self.booted:
            self.fleet.schedule(self.fleet.now() + 1.0 / hz, lambda: self._lpn_tick(k, gen, 1.0 / hz))

    def _lpn_tick(self, k: int, gen: int, interval: float) -> None:
        if gen != self.lpn_gen.get(k) or self.dead or not self.booted:
            return
        self.emit(k, LPN_ID)
        self.fleet.schedule(self.fleet.now() + interval, lambda: self._lpn_tick(k, gen, interval))

    def _cmd_set_message_interval(self, p, now):
        """SET_MESSAGE_INTERVAL: accepted for any streamed message, before the EKF too; 0 is
        ArduPilot's default (off: SRn_ rates 0), -1 off."""
        msgid = int(p[0]) if math.isfinite(p[0]) else -1
        if msgid not in messages.STREAMS:
            return mavlink.MAV_RESULT_UNSUPPORTED, None
        us = p[1]
        hz = 0.0 if (not math.isfinite(us) or us <= 0) else min(1e6 / us, MESSAGE_RATE_MAX_HZ)
        if msgid == HEARTBEAT_ID and hz == 0.0 and us == 0:
            hz = 1.0
        for k in range(len(self.links)):
            if msgid == LPN_ID:
                self.lpn_hz[k] = hz
                self._lpn_restart(k)
            else:
                self.stream_hz[k][msgid] = hz
                self.fleet.reschedule(self, k, msgid)
        return mavlink.MAV_RESULT_ACCEPTED, None

    def _cmd_get_message_interval(self, p, now):
        msgid = int(p[0]) if math.isfinite(p[0]) else -1

        def reply():
            hz = (self.lpn_hz.get(0, 0.0) if msgid == LPN_ID else
                  self.stream_hz[0].get(msgid, 0.0) if self.stream_hz else 0.0)
            self.send(messages.message_interval(msgid, int(1e6 / hz) if hz > 0 else -1))
        return mavlink.MAV_RESULT_ACCEPTED, reply

    def emit(self, k: int, msgid: int) -> None:
        """As the base, except: GPS_GLOBAL_ORIGIN and HOME_POSITION only once the EKF has its origin
        (before it REQUEST_MESSAGE is ACCEPTED and nothing is sent), HOME_POSITION with q = NaN (as
        ArduCopter 4.5.7 sends it), LOCAL_POSITION_NED only with a position estimate,
        GLOBAL_POSITION_INT with the reported velocity."""
        if not self.booted:
            return
        if msgid in (ORIGIN_ID, HOME_ID) and not self.origin_set:
            return
        if msgid == LPN_ID and not self.ekf_ok:
            return
        if msgid == HOME_ID:
            lat, lon, alt = self.home
            self.links[k].send(messages.build(
                mavlink.MAVLink_home_position_message, latitude=int(round(lat * 1e7)),
                longitude=int(round(lon * 1e7)), altitude=int(round(alt * 1000.0)), q=[math.nan] * 4,
                time_usec=int(time.time() * 1e6)))
            return
        if msgid == GPI_ID:
            m = messages.global_position_int(self)
            if self.ekf_ok:
                off = EKF_VEL_OFFSET_NED
                vel = self.dyn.vel[self.i]
                m.vx, m.vy = (max(-32768, min(32767, int(round((vel[j] + off[j]) * 100)))) for j in (0, 1))
            self.links[k].send(m)
            return
        super().emit(k, msgid)

    def reported_local(self):
        """(pos (3,) m, vel (3,) m/s) NED as LOCAL_POSITION_NED reports them: the velocity with the
        constant offset of :data:`EKF_VEL_OFFSET_NED` (measured on SITL: the reported velocity
        minus the derivative of the reported position)."""
        p, v = super().reported_local()
        return p, v + np.asarray(EKF_VEL_OFFSET_NED)

    # ================================================================ messages
    def _on_heartbeat(self, msg, link) -> None:
        # GCS_MAVLINK::handle_heartbeat: only the SYSID_MYGCS heartbeat counts for the failsafe
        if msg.get_srcSystem() == int(self.params["SYSID_MYGCS"]):
            self.gcs_seen = self.fleet.now()

    def _mode_of_command(self, p) -> int:
        return int(p[1]) if math.isfinite(p[1]) else -1

    def _mode_of_custom_mode(self, custom_mode: int) -> int:
        return int(custom_mode)

    def _request_mode(self, number: int, now: float) -> int:
        """Copter::set_mode: MAV_RESULT_ACCEPTED, or FAILED with a STATUSTEXT. Disarmed, any mode is
        accepted (``ignore_checks = !motors->armed()``: the arming checks guard it); armed, a mode
        that needs a position needs the EKF's."""
        if number == self.mode:
            return mavlink.MAV_RESULT_ACCEPTED
        if number not in EMULATED:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Mode change to {am.name(number)} failed: not emulated")
            return mavlink.MAV_RESULT_FAILED
        if self.armed and number in NEED_POSITION and not self.position_ok(now):
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Mode change to {am.name(number)} failed: requires position")
            return mavlink.MAV_RESULT_FAILED
        self._set_mode(number, now)
        return mavlink.MAV_RESULT_ACCEPTED

    # ---------------------------------------------------------------- arming, takeoff
    def _arm_refusal(self, now: float) -> Optional[Tuple[int, str]]:
        """AP_Arming_Copter as run by an arming command ("Arm: " prefix): the mode, the mandatory
        position check of a position mode, then the other checks (ARMING_CHECK)."""
        failed = mavlink.MAV_RESULT_FAILED
        checks = int(self.params["ARMING_CHECK"]) != 0
        if self.mode in NOT_ARMABLE or self.mode not in EMULATED:
            return failed, "Arm: Mode not armable"
        if self.mode in NEED_POSITION and not self.position_ok(now):
            return failed, "Arm: Need Position Estimate"
        if checks and self.faults.refuse_arm:
            return failed, "Arm: fault injected (refuse_arm)"
        if checks and not (self.healthy(now) and (self.ready or now - self.boot_time >= self.timeline()[0])):
            return failed, "Arm: AHRS not healthy"
        return None

    def _on_armed(self, now: float) -> None:
        self.disarm_begin = now

    def _landed(self) -> bool:
        return self.land_complete

    def _cmd_takeoff(self, p, now):
        """Mode::do_user_takeoff: armed, landed, GUIDED, param7 (m above home) above the vehicle.
        The takeoff (AutoTakeoff): the motors spool up and the throttle ramps on the ground
        (landed state ON_GROUND for :data:`TAKEOFF_GROUND_S`), then the climb follows the vertical
        shaping (WPNAV_SPEED_UP, WPNAV_ACCEL_Z, PSC_JERK_Z) to the altitude; TAKEOFF until the path
        is there (within the stopping distance of 10 % of WPNAV_SPEED_UP), then IN_AIR."""
        rel = p[6]
        cur_alt = -float(self.dyn.pos[self.i, 2])
        if not (self.armed and self.land_complete and self.mode in USER_TAKEOFF and math.isfinite(rel) and
                rel > cur_alt):
            return mavlink.MAV_RESULT_FAILED, None
        pos = self.dyn.pos[self.i]
        self.takeoff_target = np.array([pos[0], pos[1], -rel])
        self.tko_since = now
        self.tko_alt = float(rel)
        self.tko_complete = False
        self.guided = Guided.TAKEOFF
        self._arm_pc(now)
        self._apply_mode_setpoint(now)
        return mavlink.MAV_RESULT_ACCEPTED, None

    # --------------------------------------------------------------- targets
    def _takes_targets(self) -> bool:
        return self.mode == am.GUIDED

    def _arm_pc(self, now: float) -> None:
        """init_xy_controller / init_z_controller: the path starts where the vehicle is."""
        d, i = self.dyn, self.i
        flying = self.armed and not self.land_complete
        # the acceleration commanded last (ArduPilot: the attitude controller's lean target), the
        # achieved one when another mode flew
        live = flying and getattr(self, "pc_live", False)
        acc = (self.pc.acc.copy() if live else d.acc[i].copy()) if flying else np.zeros(3)
        self.pc.init(d.pos[i], d.vel[i] if flying else np.zeros(3), acc)
        if not live or self.pc_time is None:     # a live path keeps its clock (it runs at PSC_DT)
            self.pc_time = now

    def _catch_up(self, now: float) -> None:
        """Advance a live GUIDED path to ``now`` with the target it had, before a new target
        replaces it (a target takes effect when it arrives, not at the last commander tick)."""
        if self.mode == am.GUIDED and self.armed and not self.land_complete and getattr(self, "pc_live", False) \
                and self.guided != Guided.TAKEOFF:
            self._guided_step(now)

    def _guided_stop(self, now: float) -> None:
        """ModeGuided::init(true): velocity control with zero targets (a shaped stop, then hold)."""
        self._catch_up(now)
        self.guided = Guided.STOP
        self.g_pos[:] = math.nan
        self.g_vel[:] = 0.0
        self.g_acc[:] = 0.0
        self._arm_pc(now)
        self._apply_mode_setpoint(now)

    def _refuse_target(self, problem, now: float) -> None:
        if problem == NON_FINITE:
            self._refused("setpoint", "Guided: target with NaN/inf, stopping", once=True)
        self._guided_stop(now)

    def _abort(self, what: str) -> None:
        """A non-finite position in a GUIDED target: ArduCopter converts it to integers (Location,
        cm) and SITL, which traps floating-point exceptions, dies ("Floating point exception").
        The persona says so on stderr and goes silent for good."""
        print(f"sim.fleet: vehicle {self.name} (sysid {self.sysid}) ABORTED: Floating point exception "
              f"({what}; ArduCopter SITL dies on it): silent from now on", file=sys.stderr, flush=True)
        self.fleet.refused_inputs += 1
        self.fleet.stop_streams(self)
        self.dead = True
        self.booted = False
        for k in list(self.lpn_gen):
            self.lpn_gen[k] += 1

    @staticmethod
    def _used(mask: int, bits: int) -> bool:
        """ArduCopter's whole-vector rule: a vector is used only if none of its three bits is set."""
        return not mask & bits

    def _on_set_position_target_local_ned(self, msg, link) -> None:
        """handle_message_set_position_target_local_ned, in GUIDED: an unsupported frame stops the
        vehicle; a non-finite position aborts (:meth:`_abort`); a NaN velocity survives (AC_PosControl's
        vector sqrt controller gives no correction for it: the path keeps its velocity)."""
        if not self._targets_me(msg) or not self._takes_targets():
            return
        if msg.coordinate_frame in targets.LOCAL_FRAMES and not msg.type_mask & targets.FORCE_SET:
            if self._used(msg.type_mask, targets.POS_MASK) and not all(map(math.isfinite, (msg.x, msg.y, msg.z))):
                self._abort("SET_POSITION_TARGET_LOCAL_NED with a non-finite position")
                return
            self._vel_nan = None
            if self._used(msg.type_mask, targets.VEL_MASK):
                v = (msg.vx, msg.vy, msg.vz)
                if not all(map(math.isfinite, v)):
                    self._vel_nan = tuple(not math.isfinite(x) for x in v)
                    msg.vx, msg.vy, msg.vz = (x if math.isfinite(x) else 0.0 for x in v)
        super()._on_set_position_target_local_ned(msg, link)
        self._vel_nan = None

    def _on_set_position_target_global_int(self, msg, link) -> None:
        if not self._targets_me(msg) or not self._takes_targets():
            return
        if (msg.coordinate_frame in targets.AMSL_FRAMES + targets.RELATIVE_ALT_FRAMES and
                self._used(msg.type_mask, targets.POS_MASK) and not math.isfinite(msg.alt)):
            self._abort("SET_POSITION_TARGET_GLOBAL_INT with a non-finite altitude")
            return
        super()._on_set_position_target_global_int(msg, link)

    def _accept_target(self, target: Target, now: float, global_frame: bool) -> None:
        """The dispatch at the end of handle_message_set_position_target_*: which sub-mode. Global
        targets with position and velocity ignore the acceleration (set_pos_vel). A new sub-mode
        starts its controller from the current path (pos_control_start & co. keep the path; the
        path is re-initialised only by GUIDED's init)."""
        self._catch_up(now)
        pos_ig, vel_ig, acc_ig = (math.isnan(target.pos[0]), math.isnan(target.vel[0]), math.isnan(target.acc[0]))
        pos, vel, acc = np.array(target.pos, float), np.array(target.vel, float), np.array(target.acc, float)
        nan_vel = getattr(self, "_vel_nan", None)
        if nan_vel is not None:
            vel = np.where(nan_vel, math.nan, vel)
        if not pos_ig and not vel_ig:
            sub, acc = Guided.POSVELACCEL, (np.zeros(3) if (global_frame or acc_ig) else acc)
        elif pos_ig and not vel_ig:
            sub, acc = Guided.VELACCEL, (np.zeros(3) if acc_ig else acc)
        elif pos_ig and vel_ig and not acc_ig:
            sub, vel = Guided.ACCEL, np.zeros(3)
        elif not pos_ig and vel_ig and acc_ig:
            sub, vel, acc = Guided.POS, np.zeros(3), np.zeros(3)
        else:
            self._guided_stop(now)
            return
        if self.guided == Guided.TAKEOFF and not self.tko_complete and self.land_complete:
            self.guided = Guided.STOP            # a target during the ground phase ends the takeoff
        if self.guided == Guided.TAKEOFF or self.land_complete:
            self._arm_pc(now)
        self.guided = sub
        self.g_pos, self.g_vel, self.g_acc = pos, vel, acc
        self.g_yaw, self.g_yaw_rate = target.yaw, target.yaw_rate
        self.guided_update = now
        self.last_sp_time = now
        self._apply_mode_setpoint(now)

    # ================================================================ commander
    def _set_mode(self, number: int, now: float) -> None:
        """Copter::set_mode: the new mode's init, then a HEARTBEAT at once (gcs().send_message)."""
        self.mode = number
        self._hold_here()
        if number == am.GUIDED:
            self.guided = Guided.STOP            # ModeGuided::init: velocity control with zero targets
            self.g_pos[:] = math.nan
            self.g_vel[:] = 0.0
            self.g_acc[:] = 0.0
            self._arm_pc(now)
        elif number == am.LAND:
            self.land_pause_until = -math.inf
        elif number == am.RTL:
            self._start_rtl()
        self._apply_mode_setpoint(now)
        if self.booted:
            self.emit_to_all(HEARTBEAT_ID)

    def _land_with_pause(self, now: float) -> None:
        self._set_mode(am.LAND, now)
        self.land_pause_until = now + LAND_PAUSE_S

    def _guided_to_dynamics(self) -> None:
        """Hand the GUIDED path to the point mass: its state half a commander period ahead (the
        setpoint is held for one period)."""
        half = 0.5 / max(getattr(getattr(self.fleet, "opt", None), "commander_rate_hz", 20.0), 1.0)
        p, v, a = self.pc.ahead(half)
        self.pc_live = True
        self.dyn.set_setpoint(self.i, pos=p, vel=v, acc=a, yaw=self.g_yaw, yawrate=self.g_yaw_rate)

    def _apply_mode_setpoint(self, now: float) -> None:
        d, i, P = self.dyn, self.i, self.params
        self.pc_live = False
        if not self.armed or self.land_complete:
            d.clear_setpoint(i)          # disarmed, or landed (the takeoff's ground phase too)
            return
        mode = self.mode
        ht = self.hold_target
        if mode == am.GUIDED:
            self._guided_to_dynamics()
        elif mode == am.BRAKE:
            d.set_setpoint(i, pos=ht)
        elif mode == am.LOITER:   # throttle stick at minimum: descend, holding the position
            d.set_setpoint(i, pos=(ht[0], ht[1], math.nan), vel=(0.0, 0.0, ap.pilot_speed_dn(P)))
        elif mode == am.STABILIZE:  # no position hold, throttle at minimum
            d.set_setpoint(i, vel=(math.nan, math.nan, ap.pilot_speed_dn(P)), acc=(0.0, 0.0, math.nan))
        elif mode == am.LAND:
            if now < self.land_pause_until:
                d.set_setpoint(i, pos=ht)
            else:
                d.set_setpoint(i, pos=(ht[0], ht[1], math.nan), vel=(0.0, 0.0, self._descent_rate_m_s()))
        elif mode == am.RTL:
            self._rtl_setpoint()
        else:
            d.set_setpoint(i, pos=ht)

    def _pc_limits(self) -> None:
        P = self.params
        self.pc.set_limits(P["WPNAV_SPEED"] / CM, P["WPNAV_ACCEL"] / CM, ap.jerk_xy(P), P["WPNAV_SPEED_UP"] / CM,
                           P["WPNAV_SPEED_DN"] / CM, P["WPNAV_ACCEL_Z"] / CM, P["PSC_JERK_Z"])

    def _guided_step(self, now: float) -> None:
        """Advance GUIDED's path to ``now`` in steps of :data:`PSC_DT` (ModeGuided::*_control_run
        with AC_PosControl::input_*): GUID_TIMEOUT s after the last target its velocity and
        acceleration are zeroed (the path stops, shaped; a position target does not expire)."""
        t0 = self.pc_time if self.pc_time is not None else now
        span = min(max(now - t0, 0.0), 0.5)
        self.pc_time = now
        if span <= 0.0:
            return
        self._pc_limits()
        g = self.guided
        if g in _EXPIRING and now - self.guided_update > self.params["GUID_TIMEOUT"]:
            self.g_vel[:] = 0.0
            self.g_acc[:] = 0.0
            if g == Guided.ACCEL:                # accel_control_run: input_vel_accel(0, 0) on timeout
                g = self.guided = Guided.VELACCEL
        n = max(1, int(math.ceil(span / PSC_DT - 1e-9)))
        h = span / n
        pc = self.pc
        for _ in range(n):
            if g == Guided.TAKEOFF:
                # xy: input_vel_accel_xy(0, 0) (stop and hold); z: to the takeoff altitude
                az = pc.acc[2]
                pc.input_vel_accel(np.array([0.0, 0.0, math.nan]), np.zeros(3), h)
                pc.acc[2] = az
                self._takeoff_z(h)
            elif g in (Guided.VELACCEL, Guided.STOP):
                pc.input_vel_accel(self.g_vel, self.g_acc, h)
            elif g == Guided.ACCEL:
                pc.input_accel(self.g_acc, h)
            elif g == Guided.POSVELACCEL:
                pc.input_pos_vel_accel(self.g_pos, self.g_vel, self.g_acc, h)
            elif g == Guided.POS:
                pc.input_pos(self.g_pos, h)

    def _takeoff_z(self, h: float) -> None:
        """AutoTakeoff::run's vertical part: input_pos_vel_accel_z to the takeoff altitude (the
        horizontal part was advanced by input_vel_accel_xy)."""
        pc = self.pc
        amin, amax = pc._z_limits()
        z = -pc.pos[2]
        pc.acc[2] = -shape_pos_vel_accel(self.tko_alt, 0.0, 0.0, z, -pc.vel[2], -pc.acc[2], -pc.vel_dn, pc.vel_up,
                                         amin, amax, pc.jerk_z, h, False)

    def _commander_step(self, now: float) -> None:
        d, i, P = self.dyn, self.i, self.params
        self._boot_timeline(now)
        self._land_detector(now, bool(d.on_ground[i]))
        self._gcs_failsafe_check(now)
        if not self.armed:
            self.pc_time = now
            return
        mode = self.mode
        if mode == am.GUIDED:
            if self.guided == Guided.TAKEOFF and self.land_complete:
                # spool-up and throttle ramp on the ground (MOT_SPOOL_TIME, TKOFF_SLEW_TIME)
                self.disarm_begin = now
                self._arm_pc(now)
                if now - self.tko_since >= TAKEOFF_GROUND_S:
                    self.land_complete = False
                    self.ground_since = None
            elif not self.land_complete:
                self._guided_step(now)
                if self.guided == Guided.TAKEOFF and not self.tko_complete:
                    stop = 0.5 * (0.1 * self.pc.vel_up) ** 2 / self.pc.accel_z
                    if -self.pc.pos[2] >= self.tko_alt - stop and -self.pc.vel[2] < 0.1 * self.pc.vel_up:
                        self.tko_complete = True
                        self.guided = Guided.POS
                        self.g_pos = np.array([self.pc.pos[0], self.pc.pos[1], -self.tko_alt])
            else:
                self.pc_time = now
        else:
            self.pc_time = now
            if mode == am.RTL:
                self._rtl_progress(now)
        self._apply_mode_setpoint(now)
        # ---- disarm: LAND/RTL at touchdown, otherwise DISARM_DELAY s after landing (or arming)
        if not self.land_complete:
            self.disarm_begin = now
        elif mode == am.LAND or (mode == am.RTL and self.rtl_phase == RtlPhase.LAND):
            self._disarm("landed")
        elif P["DISARM_DELAY"] > 0 and now - self.disarm_begin >= P["DISARM_DELAY"]:
            self._disarm("auto disarm: DISARM_DELAY")

    def _land_detector(self, now: float, on_ground: bool) -> None:
        if self.mode == am.GUIDED and self.guided == Guided.TAKEOFF and not self.tko_complete:
            self.ground_since = None             # the takeoff clears land_complete itself
            return
        if not on_ground:
            self.ground_since = None
            self.land_complete = False
            return
        if self.ground_since is None:
            self.ground_since = now
        if not self.land_complete and now - self.ground_since >= LAND_DETECT_S:
            self.land_complete = True
            self.disarm_begin = now
            if self.mode == am.GUIDED:
                self.guided = Guided.STOP
                self.g_vel[:] = 0.0
                self.g_acc[:] = 0.0
            self._apply_mode_setpoint(now)

    def _gcs_failsafe_check(self, now: float) -> None:
        P = self.params
        enable = int(P["FS_GCS_ENABLE"])
        if enable == ap.FS_GCS_DISABLED or self.gcs_seen is None:
            return
        late = now - self.gcs_seen > P["FS_GCS_TIMEOUT"]
        if not late and self.fs_gcs:
            self.fs_gcs = False
            self.statustext(mavlink.MAV_SEVERITY_WARNING, "GCS Failsafe Cleared")
        elif late and not self.fs_gcs:
            self.fs_gcs = True
            self._gcs_failsafe_on(now, enable)

    def _gcs_failsafe_on(self, now: float, enable: int) -> None:
        """failsafe_gcs_on_event: disarmed -> nothing; landed -> disarm; else the action."""
        if not self.armed:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, "GCS Failsafe")
            return
        # should_disarm_on_failsafe(): landed, or STABILIZE with the throttle at zero (no RC: always)
        if self.land_complete or self.mode == am.STABILIZE:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, "GCS Failsafe - Disarming")
            self._disarm("GCS failsafe")
            return
        self.statustext(mavlink.MAV_SEVERITY_WARNING, "GCS Failsafe")
        act = FS_ACTION.get(enable, FailsafeAction.RTL)
        if act is FailsafeAction.RTL:
            self._set_mode(am.RTL, now)
        elif act is FailsafeAction.BRAKE:
            self._set_mode(am.BRAKE, now)
        else:
            self._land_with_pause(now)

    # ================================================================ persona numbers
    def _braking_decelerations(self) -> Tuple[float, float, float]:
        """WPNAV_ACCEL (BRAKE_DECEL in BRAKE) horizontally, WPNAV_ACCEL_Z vertically."""
        P = self.params
        a_h = BRAKE_DECEL_M_S2 if self.mode == am.BRAKE else P["WPNAV_ACCEL"] / CM
        a_z = P["WPNAV_ACCEL_Z"] / CM
        return a_h, a_z, a_z

    def _rtl_return_alt_m(self) -> float:
        return self.params["RTL_ALT"] / CM

    def _rtl_speed_m_s(self) -> float:
        return (self.params["RTL_SPEED"] or self.params["WPNAV_SPEED"]) / CM

    def _rtl_loiter_s(self) -> float:
        return self.params["RTL_LOIT_TIME"] / MS

    def _descent_rate_m_s(self) -> float:
        P = self.params
        alt = -float(self.dyn.pos[self.i, 2])
        return ap.land_speed_high(P) if alt > P["LAND_ALT_LOW"] / CM else P["LAND_SPEED"] / CM

    def _takeoff_speed_m_s(self) -> float:
        return self.params["WPNAV_SPEED_UP"] / CM

    def _position_gain_xy(self) -> float:
        return self.params["PSC_POSXY_P"]

    def _position_gain_z(self) -> float:
        return self.params["PSC_POSZ_P"]

    # ================================================================ telemetry hooks
    def heartbeat_state(self) -> Tuple[int, int, int]:
        if self.fs_gcs:
            status = mavlink.MAV_STATE_CRITICAL
        elif self.land_complete:
            status = mavlink.MAV_STATE_STANDBY
        else:
            status = mavlink.MAV_STATE_ACTIVE
        return am.base_mode(self.mode, self.armed), self.mode, status

    def landed_state(self) -> int:
        """GCS_MAVLINK_Copter::landed_state()."""
        if self.land_complete:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.mode == am.LAND or (self.mode == am.RTL and self.rtl_phase == RtlPhase.LAND):
            return mavlink.MAV_LANDED_STATE_LANDING
        if self.mode == am.GUIDED and self.guided == Guided.TAKEOFF:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        return mavlink.MAV_LANDED_STATE_IN_AIR
