"""MAVLink behaviour of one simulated ArduCopter: the fleet's ArduPilot persona.

An emulation of what ArduCopter 4.x shows over MAVLink, on the same point-mass dynamics and
links as the PX4 persona (:class:`sim.vehicle.Vehicle`, which this class specialises); it is not
ArduPilot SITL and has never been compared against it.  What it follows, and where from:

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
  user takeoff (GUIDED here, see ardupilot_modes.USER_TAKEOFF) and with param7 above the current
  altitude; param7 is the altitude ABOVE HOME; otherwise MAV_RESULT_FAILED.  Climbs at WPNAV_SPEED_UP, then holds there.
* GUIDED targets (``handle_message_set_position_target_local_ned`` / ``_global_int`` and
  https://ardupilot.org/dev/docs/copter-commands-in-guided-mode.html): ignored outside GUIDED;
  "When providing Pos, Vel and/or Accel all 3 axis must be provided": pos_ignore / vel_ignore /
  acc_ignore are true if ANY of the three bits is set; accepted combinations position, velocity
  (+acceleration), acceleration, position+velocity(+acceleration); any other combination, an
  unsupported frame, a non-finite velocity or a force setpoint re-initialises GUIDED: the vehicle
  stops.  Frames LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED (body frames rotate by
  the heading, BODY_* and LOCAL_OFFSET positions are offsets from the current position, as the
  current GCS_Mavlink.cpp does); GLOBAL_INT frames GLOBAL(_INT) (AMSL) and GLOBAL_RELATIVE_ALT(_INT)
  (above home).  No PX4-like "stream before the switch" rule.  On the ground (landed) targets do
  not lift the vehicle: take off first (``is_disarmed_or_landed()`` in mode_guided.cpp).
  GUID_TIMEOUT: velocity/acceleration targets older than GUID_TIMEOUT s are zeroed and the
  vehicle stops (``velaccel_control_run``; position targets do not expire).
* GCS failsafe (``Copter::failsafe_gcs_check`` / ``failsafe_gcs_on_event``, events.cpp): only
  with FS_GCS_ENABLE != 0 and after a HEARTBEAT from SYSID_MYGCS has been heard once; no such
  HEARTBEAT for FS_GCS_TIMEOUT s -> disarmed: announce only; landed: disarm; else the
  FS_GCS_ENABLE action (RTL, or LAND with a 4 s pause; SmartRTL and AUTO are not emulated and
  fall back as ArduCopter does when they are unavailable); "GCS Failsafe Cleared" on recovery.
* LAND: descends at LAND_SPEED_HIGH (0 = WPNAV_SPEED_DN) above LAND_ALT_LOW, then LAND_SPEED.
  RTL: climbs to RTL_ALT (or stays higher), returns at RTL_SPEED (0 = WPNAV_SPEED), loiters
  RTL_LOIT_TIME, lands.  BRAKE: stops at BRAKE_DECEL and holds.
* Parameters (:mod:`sim.ardupilot_params`) over the parameter protocol, float-cast encoding.

Not emulated: RC and its failsafe, EKF/GPS failsafes, fence, battery failsafe, FS_OPTIONS,
GUID_OPTIONS (acceleration targets are applied as feed-forward without ArduCopter's
"stabilise to the integrated trajectory"), the jerk-limited kinematic shaping of AC_PosControl /
AC_WPNav (the point-mass cascade of :mod:`sim.dynamics` with ArduPilot's gains and limits stands
in), missions and AUTO, SmartRTL, terrain frames, SET_ATTITUDE_TARGET, DO_REPOSITION.
"""
from __future__ import annotations

import math
from typing import Dict, Optional

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.mavlink import ardupilot as am
from sim import ardupilot_params as ap
from sim.vehicle import (ACC_BITS, FORCE_DISARM_MAGIC, NAN3, POS_BITS, RTL_ARRIVE_TOL, TAKEOFF_DONE_TOL,
                      VEL_BITS, Vehicle)

M = mavlink
TM = M
LAND_DETECT_S = 1.0       # s on the ground before "landed" (LAND_DETECTOR_TRIGGER_SEC, land_detector.cpp)
LAND_PAUSE_S = 4.0        # s a failsafe LAND holds before descending (set_mode_land_with_pause, events.cpp)
BRAKE_DECEL = 7.5         # m/s^2, BRAKE_MODE_DECEL_RATE 750 cm/s/s (mode_brake.cpp)
RTL_CLIMB_TOL = 0.5       # m, RTL climb done when this close to the return altitude

CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST |
                M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT |
                M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED |
                M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT |
                M.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET |
                M.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
# "4.5.7 official": major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE_OFFICIAL
FLIGHT_SW_VERSION = (4 << 24) | (5 << 16) | (7 << 8) | M.FIRMWARE_VERSION_TYPE_OFFICIAL

_FS_ACTION = {  # FS_GCS_ENABLE -> what this persona does (SmartRTL/AUTO unavailable: their fallbacks)
    ap.FS_GCS_ENABLED_ALWAYS_RTL: "rtl", ap.FS_GCS_ENABLED_CONTINUE_MISSION: "rtl",
    ap.FS_GCS_ENABLED_ALWAYS_SMARTRTL_OR_RTL: "rtl", ap.FS_GCS_ENABLED_ALWAYS_SMARTRTL_OR_LAND: "land",
    ap.FS_GCS_ENABLED_ALWAYS_LAND: "land", ap.FS_GCS_ENABLED_AUTO_RTL_OR_RTL: "rtl",
    ap.FS_GCS_ENABLED_BRAKE_OR_LAND: "brake",
}

# guided sub-modes (ModeGuided::SubMode, with "stop" = init(true)/timeout: hold where it stops)
G_TAKEOFF, G_POS, G_VELACCEL, G_ACCEL, G_POSVELACCEL, G_STOP = \
    "takeoff", "pos", "velaccel", "accel", "posvelaccel", "stop"
_EXPIRING = (G_VELACCEL, G_ACCEL, G_POSVELACCEL)


class ArduCopterVehicle(Vehicle):
    """One ArduCopter-like vehicle (see the module docstring)."""

    autopilot_name = "ardupilot"
    boot_mode = am.STABILIZE
    sysid_param = "SYSID_THISMAV"
    capabilities = CAPABILITIES
    flight_sw_version = FLIGHT_SW_VERSION

    # ================================================================ lifecycle
    def _new_params(self):
        return ap.store(self.param_overrides)

    def _apply_limits(self) -> None:
        self.dyn.limits.set_values(self.i, **ap.limits(self.params))

    def boot(self, now: float) -> None:
        self.land_complete = True
        self.ground_since: Optional[float] = now
        self.disarm_begin = now
        self.guided = G_STOP
        self.g_sp = (NAN3, NAN3, NAN3, math.nan, math.nan)
        self.g_update = -math.inf
        self.gcs_seen: Optional[float] = None
        self.fs_gcs = False
        self.land_pause_until = -math.inf
        self.rtl_loiter_until = math.inf
        super().boot(now)

    def _battery_cells(self) -> int:
        return 4

    @property
    def failsafe_active(self) -> bool:
        return self.fs_gcs

    # ================================================================ messages
    def _on_heartbeat(self, msg, link) -> None:
        # GCS_MAVLINK::handle_heartbeat: only the SYSID_MYGCS heartbeat counts for the failsafe
        if msg.get_srcSystem() == int(self.params["SYSID_MYGCS"]):
            self.gcs_seen = self.fleet.now()

    def _on_set_mode(self, msg, link) -> None:
        if msg.target_system not in (0, self.sysid):
            return
        result = self._set_mode_common(msg.base_mode, msg.custom_mode, self.fleet.now())
        # ArduPilot acks SET_MODE with command = MAVLINK_MSG_ID_SET_MODE (GCS_Common.cpp)
        self.ack(M.MAVLINK_MSG_ID_SET_MODE, result, msg)

    def _cmd_set_mode(self, p, now):
        base = int(p[0]) if math.isfinite(p[0]) else 0
        custom = int(p[1]) if math.isfinite(p[1]) else -1
        return self._set_mode_common(base, custom, now), None

    def _set_mode_common(self, base: int, custom: int, now: float) -> int:
        if not base & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return M.MAV_RESULT_DENIED
        return self._request_mode(custom, now)

    def _request_mode(self, number: int, now: float) -> int:
        """Copter::set_mode: MAV_RESULT_ACCEPTED, or FAILED with a STATUSTEXT."""
        if number == self.mode:
            return M.MAV_RESULT_ACCEPTED
        if number not in am.EMULATED:
            self.statustext(M.MAV_SEVERITY_WARNING, f"Mode change to {am.name(number)} failed: not emulated")
            return M.MAV_RESULT_FAILED
        if number in am.NEED_POSITION and not self.healthy(now):
            self.statustext(M.MAV_SEVERITY_WARNING, f"Mode change to {am.name(number)} failed: requires position")
            return M.MAV_RESULT_FAILED
        self._set_mode(number, now)
        return M.MAV_RESULT_ACCEPTED

    # ---------------------------------------------------------------- commands
    def _cmd_arm_disarm(self, p, now):
        if p[0] == 1.0:
            return self._try_arm(now), None
        if p[0] == 0.0:
            force = int(round(p[1])) == FORCE_DISARM_MAGIC if math.isfinite(p[1]) else False
            if not self.armed:
                return M.MAV_RESULT_ACCEPTED, None
            if self.land_complete or force:
                self._disarm("commanded")
                return M.MAV_RESULT_ACCEPTED, None
            return M.MAV_RESULT_FAILED, None
        return M.MAV_RESULT_DENIED, None

    def _try_arm(self, now) -> int:
        if self.armed:
            return M.MAV_RESULT_ACCEPTED
        checks = int(self.params["ARMING_CHECK"]) != 0
        if checks and self.faults.refuse_arm:
            self.statustext(M.MAV_SEVERITY_CRITICAL, "PreArm: fault injected (refuse_arm)")
            return M.MAV_RESULT_FAILED
        if checks and not self.healthy(now):
            self.statustext(M.MAV_SEVERITY_CRITICAL, "PreArm: Need Position Estimate")
            return M.MAV_RESULT_FAILED
        if self.mode in am.NOT_ARMABLE or self.mode not in am.EMULATED:
            self.statustext(M.MAV_SEVERITY_CRITICAL, "Arm: Mode not armable")
            return M.MAV_RESULT_FAILED
        self.armed = True
        self.dyn.armed[self.i] = True
        self.arm_time = now
        self.disarm_begin = now
        self.failsafe = False
        self._apply_mode_setpoint(now)
        return M.MAV_RESULT_ACCEPTED

    def _disarm(self, why: str) -> None:
        self.armed = False
        self.dyn.armed[self.i] = False
        self.arm_time = -1.0
        self.statustext(M.MAV_SEVERITY_INFO, f"Disarmed ({why})")
        self._hold_here()
        self._apply_mode_setpoint(self.fleet.now())

    def _cmd_takeoff(self, p, now):
        rel = p[6]
        cur_alt = -float(self.dyn.pos[self.i, 2])
        if not (self.armed and self.land_complete and self.mode in am.USER_TAKEOFF and
                math.isfinite(rel) and rel > cur_alt):
            return M.MAV_RESULT_FAILED, None
        pos = self.dyn.pos[self.i]
        self.takeoff_target = np.array([pos[0], pos[1], -rel])
        self.land_complete = False
        self.ground_since = None
        if self.mode == am.GUIDED:
            self.guided = G_TAKEOFF
        self._apply_mode_setpoint(now)
        return M.MAV_RESULT_ACCEPTED, None

    def _cmd_land(self, p, now):
        return self._mode_or_failed(am.LAND, now)

    def _cmd_rtl(self, p, now):
        return self._mode_or_failed(am.RTL, now)

    def _mode_or_failed(self, number: int, now: float):
        res = self._request_mode(number, now)
        return (M.MAV_RESULT_ACCEPTED if res == M.MAV_RESULT_ACCEPTED else M.MAV_RESULT_FAILED), None

    # --------------------------------------------------------------- setpoints
    def _guided_stop(self, now: float) -> None:
        """ModeGuided::init(true): forget the target, stop where the braking ends."""
        self.guided = G_STOP
        self._hold_here()
        self._apply_mode_setpoint(now)

    def _on_set_position_target_local_ned(self, msg, link) -> None:
        ts, tc = msg.target_system, msg.target_component
        if (ts and ts != self.sysid) or (tc and tc != self.compid):
            return
        if self.mode != am.GUIDED:
            return
        now = self.fleet.now()
        frame = msg.coordinate_frame
        if frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED,
                         M.MAV_FRAME_BODY_OFFSET_NED):
            self._guided_stop(now)
            return
        mask = msg.type_mask
        pos_ig, vel_ig, acc_ig = _ignored(mask)
        if mask & TM.POSITION_TARGET_TYPEMASK_FORCE_SET and not acc_ig:
            self._guided_stop(now)
            return
        body = frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED)
        psi = float(self.dyn.yaw[self.i])
        c, s = math.cos(psi), math.sin(psi)

        def rot(v):  # body (forward, right, down) -> NED, yaw only
            return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]) if body else tuple(v)
        pos = vel = acc = NAN3
        if not pos_ig:
            pos = rot((msg.x, msg.y, msg.z))
            if frame != M.MAV_FRAME_LOCAL_NED:
                cur = self.dyn.pos[self.i]
                pos = tuple(cur[k] + pos[k] for k in range(3))
        if not vel_ig:
            vel = (msg.vx, msg.vy, msg.vz)
            if not all(math.isfinite(x) for x in vel):
                self._guided_stop(now)
                return
            vel = rot(vel)
        if not acc_ig:
            acc = rot((msg.afx, msg.afy, msg.afz))
        self._guided_target(pos, vel, acc, _yaw(msg, mask), now, pos_ig, vel_ig, acc_ig, accel_with_posvel=True)

    def _on_set_position_target_global_int(self, msg, link) -> None:
        if not self._targets_me(msg) or self.mode != am.GUIDED:
            return
        now = self.fleet.now()
        mask = msg.type_mask
        pos_ig, vel_ig, acc_ig = _ignored(mask)
        if mask & TM.POSITION_TARGET_TYPEMASK_FORCE_SET and not acc_ig:
            self._guided_stop(now)
            return
        pos = vel = acc = NAN3
        if not pos_ig:
            frame = msg.coordinate_frame
            lat, lon = msg.lat_int / 1e7, msg.lon_int / 1e7
            if frame in (M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL):
                alt = msg.alt
            elif frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT):
                alt = msg.alt + self.home[2]
            else:  # terrain frames need terrain data (none here), anything else is invalid
                self._guided_stop(now)
                return
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                self._guided_stop(now)
                return
            pos = self.fleet.ned_of(self.i, lat, lon, alt)
        if not vel_ig:
            vel = (msg.vx, msg.vy, msg.vz)
            if not all(math.isfinite(x) for x in vel):
                self._guided_stop(now)
                return
        if not acc_ig:
            acc = (msg.afx, msg.afy, msg.afz)
        # global targets: pos+vel ignores the acceleration (set_pos_vel)
        self._guided_target(pos, vel, acc, _yaw(msg, mask), now, pos_ig, vel_ig, acc_ig, accel_with_posvel=False)

    def _guided_target(self, pos, vel, acc, yaw, now, pos_ig, vel_ig, acc_ig, accel_with_posvel) -> None:
        """The dispatch at the end of handle_message_set_position_target_*: which sub-mode."""
        zero = (0.0, 0.0, 0.0)
        if not pos_ig and not vel_ig:
            sub, sp = G_POSVELACCEL, (pos, vel, acc if (accel_with_posvel and not acc_ig) else zero)
        elif pos_ig and not vel_ig:
            sub, sp = G_VELACCEL, (NAN3, vel, zero if acc_ig else acc)
        elif pos_ig and vel_ig and not acc_ig:
            sub, sp = G_ACCEL, (NAN3, NAN3, acc)
        elif not pos_ig and vel_ig and acc_ig:
            sub, sp = G_POS, (pos, NAN3, NAN3)
        else:
            self._guided_stop(now)
            return
        self.guided = sub
        self.g_sp = sp + yaw
        self.g_update = now
        self.last_sp_time = now
        self._apply_mode_setpoint(now)

    # ================================================================ commander
    def _set_mode(self, number: int, now: float) -> None:
        self.mode = number
        self._hold_here()
        if number == am.GUIDED:
            self.guided = G_STOP              # ModeGuided::init: velocity control with zero targets
        elif number == am.LAND:
            self.land_pause_until = -math.inf
        elif number == am.RTL:
            self.rtl_phase = "climb"
            self.rtl_loiter_until = math.inf
            self._rtl_ret_d = -max(self.params["RTL_ALT"] / 100.0, -float(self.dyn.pos[self.i, 2]))
        self._apply_mode_setpoint(now)

    def _land_with_pause(self, now: float) -> None:
        self._set_mode(am.LAND, now)
        self.land_pause_until = now + LAND_PAUSE_S

    def _hold_here(self) -> None:
        """Hold at the braking point: where the vehicle stops decelerating at WPNAV_ACCEL
        (BRAKE_DECEL in BRAKE) horizontally and WPNAV_ACCEL_Z vertically."""
        p = self.dyn.pos[self.i]
        v = self.dyn.vel[self.i] if self.armed else np.zeros(3)
        a_h = BRAKE_DECEL if self.mode == am.BRAKE else max(self.params["WPNAV_ACCEL"] / 100.0, 0.1)
        a_z = max(self.params["WPNAV_ACCEL_Z"] / 100.0, 0.1)
        vh = math.hypot(v[0], v[1])
        self.hold_target = np.array([p[0] + v[0] * vh / (2.0 * a_h), p[1] + v[1] * vh / (2.0 * a_h),
                                     min(p[2] + v[2] * abs(v[2]) / (2.0 * a_z), 0.0)])

    def _descent_rate(self) -> float:
        P = self.params
        alt = -float(self.dyn.pos[self.i, 2])
        return ap.land_speed_high(P) if alt > P["LAND_ALT_LOW"] / 100.0 else P["LAND_SPEED"] / 100.0

    def _apply_mode_setpoint(self, now: float) -> None:
        d, i, P = self.dyn, self.i, self.params
        if not self.armed or (self.land_complete and not (self.mode == am.GUIDED and self.guided == G_TAKEOFF)):
            d.clear_setpoint(i)          # disarmed, or landed: ground handling (no lift-off)
            return
        mode = self.mode
        ht = self.hold_target
        if mode == am.GUIDED:
            g = self.guided
            if g == G_TAKEOFF:
                tgt = self.takeoff_target
                climb = P["WPNAV_SPEED_UP"] / 100.0
                vz = max(-climb, min(climb, P["PSC_POSZ_P"] * (tgt[2] - d.pos[i, 2])))
                d.set_setpoint(i, pos=(tgt[0], tgt[1], math.nan), vel=(0.0, 0.0, vz))
            elif g == G_STOP:
                d.set_setpoint(i, pos=ht)
            else:
                pos, vel, acc, yaw, yawrate = self.g_sp
                d.set_setpoint(i, pos, vel, acc, yaw, yawrate)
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
                d.set_setpoint(i, pos=(ht[0], ht[1], math.nan), vel=(0.0, 0.0, self._descent_rate()))
        elif mode == am.RTL:
            self._rtl_setpoint_acm(now)
        else:
            d.set_setpoint(i, pos=ht)

    def _rtl_setpoint_acm(self, now: float) -> None:
        d, i, P = self.dyn, self.i, self.params
        cur = d.pos[i]
        if self.rtl_phase == "climb":
            d.set_setpoint(i, pos=(self.hold_target[0], self.hold_target[1], self._rtl_ret_d))
        elif self.rtl_phase == "return":
            dist = math.hypot(cur[0], cur[1])
            cruise = (P["RTL_SPEED"] or P["WPNAV_SPEED"]) / 100.0
            if dist > 1e-6:
                sp = min(cruise, P["PSC_POSXY_P"] * dist)
                vel = (-cur[0] / dist * sp, -cur[1] / dist * sp, math.nan)
            else:
                vel = (0.0, 0.0, math.nan)
            d.set_setpoint(i, pos=(math.nan, math.nan, self._rtl_ret_d), vel=vel)
        elif self.rtl_phase == "loiter":
            d.set_setpoint(i, pos=(0.0, 0.0, self._rtl_ret_d))
        else:  # land at home
            d.set_setpoint(i, pos=(0.0, 0.0, math.nan), vel=(0.0, 0.0, self._descent_rate()))

    def update(self, now: float) -> None:
        if not self._lifecycle(now):
            return
        d, i, P = self.dyn, self.i, self.params
        self._land_detector(now, bool(d.on_ground[i]))
        self._gcs_failsafe_check(now)
        if not self.armed:
            return
        mode = self.mode
        if mode == am.GUIDED:
            if self.guided == G_TAKEOFF and abs(d.pos[i, 2] - self.takeoff_target[2]) < TAKEOFF_DONE_TOL:
                self.guided = G_POS
                self.g_sp = (tuple(self.takeoff_target), NAN3, NAN3, math.nan, math.nan)
            elif self.guided in _EXPIRING and now - self.g_update > P["GUID_TIMEOUT"]:
                if self.guided == G_POSVELACCEL:   # velocity/acceleration zeroed, position kept
                    pos, _, _, yaw, yawrate = self.g_sp
                    self.guided, self.g_sp = G_POS, (pos, NAN3, NAN3, yaw, yawrate)
                else:
                    self.guided = G_STOP
                    self._hold_here()
        elif mode == am.RTL:
            cur = d.pos[i]
            if self.rtl_phase == "climb" and abs(cur[2] - self._rtl_ret_d) < RTL_CLIMB_TOL:
                self.rtl_phase = "return"
            elif self.rtl_phase == "return" and math.hypot(cur[0], cur[1]) < RTL_ARRIVE_TOL:
                self.rtl_phase = "loiter"
                self.rtl_loiter_until = now + P["RTL_LOIT_TIME"] / 1000.0
            elif self.rtl_phase == "loiter" and now >= self.rtl_loiter_until:
                self.rtl_phase = "land"
        self._apply_mode_setpoint(now)
        # ---- disarm: LAND/RTL at touchdown, otherwise DISARM_DELAY s after landing (or arming)
        if not self.land_complete:
            self.disarm_begin = now
        elif mode == am.LAND or (mode == am.RTL and self.rtl_phase == "land"):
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
                self.guided = G_STOP
            self._apply_mode_setpoint(now)

    def _gcs_failsafe_check(self, now: float) -> None:
        P = self.params
        enable = int(P["FS_GCS_ENABLE"])
        if enable == ap.FS_GCS_DISABLED or self.gcs_seen is None:
            return
        late = now - self.gcs_seen > P["FS_GCS_TIMEOUT"]
        if not late and self.fs_gcs:
            self.fs_gcs = False
            self.statustext(M.MAV_SEVERITY_WARNING, "GCS Failsafe Cleared")
        elif late and not self.fs_gcs:
            self.fs_gcs = True
            self._gcs_failsafe_on(now, enable)

    def _gcs_failsafe_on(self, now: float, enable: int) -> None:
        """failsafe_gcs_on_event: disarmed -> nothing; landed -> disarm; else the action."""
        if not self.armed:
            self.statustext(M.MAV_SEVERITY_WARNING, "GCS Failsafe")
            return
        # should_disarm_on_failsafe(): landed, or STABILIZE with the throttle at zero (no RC: always)
        if self.land_complete or self.mode == am.STABILIZE:
            self.statustext(M.MAV_SEVERITY_WARNING, "GCS Failsafe - Disarming")
            self._disarm("GCS failsafe")
            return
        self.statustext(M.MAV_SEVERITY_WARNING, "GCS Failsafe")
        act = _FS_ACTION.get(enable, "rtl")
        if act == "rtl":
            self._set_mode(am.RTL, now)
        elif act == "brake":
            self._set_mode(am.BRAKE, now)
        else:
            self._land_with_pause(now)

    # ================================================================ telemetry
    def heartbeat_msg(self):
        if self.fs_gcs:
            status = M.MAV_STATE_CRITICAL
        elif self.land_complete:
            status = M.MAV_STATE_STANDBY
        else:
            status = M.MAV_STATE_ACTIVE
        return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                           am.base_mode(self.mode, self.armed), self.mode, status, 3)

    def extended_sys_state_msg(self):
        """GCS_MAVLINK_Copter::landed_state()."""
        if self.land_complete:
            ls = M.MAV_LANDED_STATE_ON_GROUND
        elif self.mode == am.LAND or (self.mode == am.RTL and self.rtl_phase == "land"):
            ls = M.MAV_LANDED_STATE_LANDING
        elif self.mode == am.GUIDED and self.guided == G_TAKEOFF:
            ls = M.MAV_LANDED_STATE_TAKEOFF
        else:
            ls = M.MAV_LANDED_STATE_IN_AIR
        return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, ls)

    _emitters = dict(Vehicle._emitters)
    _emitters[M.MAVLINK_MSG_ID_HEARTBEAT] = heartbeat_msg
    _emitters[M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE] = extended_sys_state_msg

    _handlers: Dict = dict(Vehicle._handlers, HEARTBEAT=_on_heartbeat, SET_MODE=_on_set_mode,
                           SET_POSITION_TARGET_LOCAL_NED=_on_set_position_target_local_ned,
                           SET_POSITION_TARGET_GLOBAL_INT=_on_set_position_target_global_int)

    _commands = dict(Vehicle._commands)
    _commands.update({
        M.MAV_CMD_COMPONENT_ARM_DISARM: _cmd_arm_disarm,
        M.MAV_CMD_NAV_TAKEOFF: _cmd_takeoff,
        M.MAV_CMD_NAV_LAND: _cmd_land,
        M.MAV_CMD_NAV_RETURN_TO_LAUNCH: _cmd_rtl,
        M.MAV_CMD_DO_SET_MODE: _cmd_set_mode,
    })
    del _commands[M.MAV_CMD_DO_REPOSITION]


def _ignored(mask: int):
    """(pos_ignore, vel_ignore, acc_ignore): true if ANY bit of the vector is set (ArduCopter)."""
    return (any(mask & b for b in POS_BITS), any(mask & b for b in VEL_BITS), any(mask & b for b in ACC_BITS))


def _yaw(msg, mask):
    yaw = math.nan if mask & TM.POSITION_TARGET_TYPEMASK_YAW_IGNORE else msg.yaw
    rate = math.nan if mask & TM.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE else msg.yaw_rate
    return (yaw, rate)

