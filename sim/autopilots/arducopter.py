"""The ArduCopter persona: what ArduCopter 4.x shows over MAVLink, on the fleet's point-mass dynamics.

An emulation on the same dynamics and links as the PX4 persona (both derive from
:class:`sim.autopilots.base.Persona`); it is not ArduPilot SITL and has never been compared against
it. What it follows, and where from:

* HEARTBEAT: MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_ARDUPILOTMEGA, custom_mode = the ArduCopter mode
  number, base_mode and system_status as ``GCS_MAVLINK_Copter::base_mode()`` /
  ``vehicle_system_status()`` (ArduCopter/GCS_Mavlink.cpp): CRITICAL in a failsafe, STANDBY
  while landed, else ACTIVE.  Boots in STABILIZE (INITIAL_MODE 0).
* Modes STABILIZE, GUIDED, LOITER, BRAKE, LAND, RTL (:mod:`gcs.mavlink.ardupilot`) by
  MAV_CMD_DO_SET_MODE (param2 = mode number) and SET_MODE, which ArduPilot acknowledges with a
  COMMAND_ACK whose ``command`` is MAVLINK_MSG_ID_SET_MODE (GCS_Common.cpp handle_set_mode);
  a refused change is MAV_RESULT_FAILED, base_mode without CUSTOM_MODE_ENABLED DENIED.  There is
  no RC: the throttle stick reads as minimum, so STABILIZE/LOITER on the ground stay there and in
  the air descend at the pilot's max descent rate (LOITER holding its position).
* Arming (AP_Arming / AP_Arming_Copter): refused with MAV_RESULT_FAILED and a "PreArm: ..." or
  "Arm: Mode not armable" STATUSTEXT; allowed in STABILIZE, LOITER and GUIDED (position needed);
  disarm only when landed (or forced with 21196).  Auto disarm (Copter::auto_disarm_check):
  landed for DISARM_DELAY s (armed and never taken off included); LAND and RTL disarm at
  touchdown (land detector: 1 s on the ground, LAND_DETECTOR_TRIGGER_SEC).
* MAV_CMD_NAV_TAKEOFF (``Mode::do_user_takeoff``): accepted only armed, landed, in a mode with a
  user takeoff (GUIDED here, see :data:`USER_TAKEOFF`) and with param7 above the current
  altitude; param7 is the altitude ABOVE HOME; otherwise MAV_RESULT_FAILED.  Climbs at
  WPNAV_SPEED_UP, then holds there.
* Non-finite command parameters (:data:`ArduCopterPersona.COMMAND_PARAMS_READ`): ArduCopter
  computes with some parameters of a command even when unused (NAV_TAKEOFF param3 goes through
  ``is_zero()``, ARM_DISARM param2 through ``is_equal()``, DO_SET_MODE params 1-2 are cast to
  integers); with NaN there, SITL (built with floating-point exceptions enabled) dies. The persona
  refuses such a command with MAV_RESULT_DENIED, a CRITICAL STATUSTEXT and a line on stderr, so a
  ground station that pads commands with NaN is caught in our tests.
* GUIDED targets (``handle_message_set_position_target_local_ned`` / ``_global_int`` and
  https://ardupilot.org/dev/docs/copter-commands-in-guided-mode.html): ignored outside GUIDED;
  "When providing Pos, Vel and/or Accel all 3 axis must be provided": pos_ignore / vel_ignore /
  acc_ignore are true if ANY of the three bits is set; accepted combinations position, velocity
  (+acceleration), acceleration, position+velocity(+acceleration); any other combination, an
  unsupported frame, a non-finite value in a used field or a force setpoint re-initialises GUIDED:
  the vehicle stops.  Frames LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED (body frames
  rotate by the heading, BODY_* and LOCAL_OFFSET positions are offsets from the current position,
  as the current GCS_Mavlink.cpp does); GLOBAL_INT frames GLOBAL(_INT) (AMSL) and
  GLOBAL_RELATIVE_ALT(_INT) (above home).  No PX4-like "stream before the switch" rule.  On the
  ground (landed) targets do not lift the vehicle: take off first (``is_disarmed_or_landed()`` in
  mode_guided.cpp).  GUID_TIMEOUT: velocity/acceleration targets older than GUID_TIMEOUT s are
  zeroed and the vehicle stops (``velaccel_control_run``; position targets do not expire).
* GCS failsafe (``Copter::failsafe_gcs_check`` / ``failsafe_gcs_on_event``, events.cpp): only
  with FS_GCS_ENABLE != 0 and after a HEARTBEAT from SYSID_MYGCS has been heard once; no such
  HEARTBEAT for FS_GCS_TIMEOUT s -> disarmed: announce only; landed: disarm; else the
  FS_GCS_ENABLE action (RTL, or LAND with a 4 s pause; SmartRTL and AUTO are not emulated and
  fall back as ArduCopter does when they are unavailable); "GCS Failsafe Cleared" on recovery.
* LAND: descends at LAND_SPEED_HIGH (0 = WPNAV_SPEED_DN) above LAND_ALT_LOW, then LAND_SPEED.
  RTL: climbs to RTL_ALT (or stays higher), returns at RTL_SPEED (0 = WPNAV_SPEED), loiters
  RTL_LOIT_TIME, lands.  BRAKE: stops at BRAKE_DECEL and holds.
* Parameters (:mod:`sim.autopilots.arducopter_params`) over the parameter protocol, float-cast
  encoding; a non-finite PARAM_SET is dropped without an answer and integers are clamped to their
  type, as ``GCS_MAVLINK::handle_param_set`` / ``AP_Param::set_float`` do.

Not emulated: RC and its failsafe, EKF/GPS failsafes, fence, battery failsafe, FS_OPTIONS,
GUID_OPTIONS (acceleration targets are applied as feed-forward without ArduCopter's
"stabilise to the integrated trajectory"), the jerk-limited kinematic shaping of AC_PosControl /
AC_WPNav (the point-mass cascade of :mod:`sim.dynamics` with ArduPilot's gains and limits stands
in), missions and AUTO, SmartRTL, terrain frames, SET_ATTITUDE_TARGET, DO_REPOSITION.
"""
from __future__ import annotations

import enum
import math
from typing import Dict, Optional, Tuple

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.mavlink import ardupilot as am
from sim.autopilots import arducopter_params as ap
from sim.autopilots.base import TAKEOFF_DONE_TOL_M, Persona, RtlPhase
from sim.autopilots.targets import NAN3, NON_FINITE, Target, TargetRules
from sim.autopilots.params import RangePolicy
from sim.spec import AutopilotKind

__all__ = ["ArduCopterPersona", "Guided", "USER_TAKEOFF"]

LAND_DETECT_S = 1.0       # s on the ground before "landed" (LAND_DETECTOR_TRIGGER_SEC, land_detector.cpp)
LAND_PAUSE_S = 4.0        # s a failsafe LAND holds before descending (set_mode_land_with_pause, events.cpp)
BRAKE_DECEL_M_S2 = 7.5    # BRAKE_MODE_DECEL_RATE 750 cm/s/s (mode_brake.cpp)
CM = ap.CM                # ArduPilot parameters in cm, cm/s, cm/s/s
MS = 1000.0               # ... and ms
FW_MAJOR, FW_MINOR, FW_PATCH = 4, 5, 7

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
_ZERO3 = (0.0, 0.0, 0.0)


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
        self.guided_sp = (NAN3, NAN3, NAN3, math.nan, math.nan)   # (pos, vel, acc, yaw, yaw_rate) of the target
        self.guided_update = -math.inf
        self.gcs_seen: Optional[float] = None
        self.fs_gcs = False
        self.land_pause_until = -math.inf
        super().boot(now)

    def _limits(self) -> Dict[str, float]:
        return ap.limits(self.params)

    def battery_cells(self) -> int:
        return 4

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
        """Copter::set_mode: MAV_RESULT_ACCEPTED, or FAILED with a STATUSTEXT."""
        if number == self.mode:
            return mavlink.MAV_RESULT_ACCEPTED
        if number not in EMULATED:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Mode change to {am.name(number)} failed: not emulated")
            return mavlink.MAV_RESULT_FAILED
        if number in NEED_POSITION and not self.healthy(now):
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Mode change to {am.name(number)} failed: requires position")
            return mavlink.MAV_RESULT_FAILED
        self._set_mode(number, now)
        return mavlink.MAV_RESULT_ACCEPTED

    # ---------------------------------------------------------------- arming, takeoff
    def _arm_refusal(self, now: float) -> Optional[Tuple[int, str]]:
        failed = mavlink.MAV_RESULT_FAILED
        checks = int(self.params["ARMING_CHECK"]) != 0
        if checks and self.faults.refuse_arm:
            return failed, "PreArm: fault injected (refuse_arm)"
        if checks and not self.healthy(now):
            return failed, "PreArm: Need Position Estimate"
        if self.mode in NOT_ARMABLE or self.mode not in EMULATED:
            return failed, "Arm: Mode not armable"
        return None

    def _on_armed(self, now: float) -> None:
        self.disarm_begin = now

    def _landed(self) -> bool:
        return self.land_complete

    def _cmd_takeoff(self, p, now):
        rel = p[6]
        cur_alt = -float(self.dyn.pos[self.i, 2])
        if not (self.armed and self.land_complete and self.mode in USER_TAKEOFF and math.isfinite(rel) and
                rel > cur_alt):
            return mavlink.MAV_RESULT_FAILED, None
        pos = self.dyn.pos[self.i]
        self.takeoff_target = np.array([pos[0], pos[1], -rel])
        self.land_complete = False
        self.ground_since = None
        if self.mode == am.GUIDED:
            self.guided = Guided.TAKEOFF
        self._apply_mode_setpoint(now)
        return mavlink.MAV_RESULT_ACCEPTED, None

    # --------------------------------------------------------------- targets
    def _takes_targets(self) -> bool:
        return self.mode == am.GUIDED

    def _guided_stop(self, now: float) -> None:
        """ModeGuided::init(true): forget the target, stop where the braking ends."""
        self.guided = Guided.STOP
        self._hold_here()
        self._apply_mode_setpoint(now)

    def _refuse_target(self, problem, now: float) -> None:
        if problem == NON_FINITE:
            self._refused("setpoint", "Guided: target with NaN/inf, stopping", once=True)
        self._guided_stop(now)

    def _accept_target(self, target: Target, now: float, global_frame: bool) -> None:
        """The dispatch at the end of handle_message_set_position_target_*: which sub-mode. Global
        targets with position and velocity ignore the acceleration (set_pos_vel)."""
        pos_ig, vel_ig, acc_ig = (math.isnan(target.pos[0]), math.isnan(target.vel[0]), math.isnan(target.acc[0]))
        pos, vel, acc = target.pos, target.vel, target.acc
        if not pos_ig and not vel_ig:
            sub, sp = Guided.POSVELACCEL, (pos, vel, _ZERO3 if (global_frame or acc_ig) else acc)
        elif pos_ig and not vel_ig:
            sub, sp = Guided.VELACCEL, (NAN3, vel, _ZERO3 if acc_ig else acc)
        elif pos_ig and vel_ig and not acc_ig:
            sub, sp = Guided.ACCEL, (NAN3, NAN3, acc)
        elif not pos_ig and vel_ig and acc_ig:
            sub, sp = Guided.POS, (pos, NAN3, NAN3)
        else:
            self._guided_stop(now)
            return
        self.guided = sub
        self.guided_sp = sp + (target.yaw, target.yaw_rate)
        self.guided_update = now
        self.last_sp_time = now
        self._apply_mode_setpoint(now)

    # ================================================================ commander
    def _set_mode(self, number: int, now: float) -> None:
        self.mode = number
        self._hold_here()
        if number == am.GUIDED:
            self.guided = Guided.STOP          # ModeGuided::init: velocity control with zero targets
        elif number == am.LAND:
            self.land_pause_until = -math.inf
        elif number == am.RTL:
            self._start_rtl()
        self._apply_mode_setpoint(now)

    def _land_with_pause(self, now: float) -> None:
        self._set_mode(am.LAND, now)
        self.land_pause_until = now + LAND_PAUSE_S

    def _apply_mode_setpoint(self, now: float) -> None:
        d, i, P = self.dyn, self.i, self.params
        if not self.armed or (self.land_complete and not (self.mode == am.GUIDED and self.guided == Guided.TAKEOFF)):
            d.clear_setpoint(i)          # disarmed, or landed: ground handling (no lift-off)
            return
        mode = self.mode
        ht = self.hold_target
        if mode == am.GUIDED:
            g = self.guided
            if g == Guided.TAKEOFF:
                self._climb_to(self.takeoff_target)
            elif g == Guided.STOP:
                d.set_setpoint(i, pos=ht)
            else:
                d.set_setpoint(i, *self.guided_sp)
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

    def _commander_step(self, now: float) -> None:
        d, i, P = self.dyn, self.i, self.params
        self._land_detector(now, bool(d.on_ground[i]))
        self._gcs_failsafe_check(now)
        if not self.armed:
            return
        mode = self.mode
        if mode == am.GUIDED:
            if self.guided == Guided.TAKEOFF and abs(d.pos[i, 2] - self.takeoff_target[2]) < TAKEOFF_DONE_TOL_M:
                self.guided = Guided.POS
                self.guided_sp = (tuple(self.takeoff_target), NAN3, NAN3, math.nan, math.nan)
            elif self.guided in _EXPIRING and now - self.guided_update > P["GUID_TIMEOUT"]:
                if self.guided == Guided.POSVELACCEL:   # velocity/acceleration zeroed, position kept
                    pos, _, _, yaw, yaw_rate = self.guided_sp
                    self.guided, self.guided_sp = Guided.POS, (pos, NAN3, NAN3, yaw, yaw_rate)
                else:
                    self.guided = Guided.STOP
                    self._hold_here()
        elif mode == am.RTL:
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
