"""The PX4 persona: what PX4 1.14 shows over MAVLink, on the fleet's point-mass dynamics.

* HEARTBEAT: MAV_AUTOPILOT_PX4, custom_mode = (main << 16) | (sub << 24) (:mod:`gcs.mavlink.px4`);
  boots in AUTO.LOITER (Hold); STANDBY disarmed, ACTIVE armed, CRITICAL in a failsafe.
* Modes Hold, Takeoff, Land, RTL, Position (holds, no RC), Offboard; Mission is refused (no
  mission); manual modes are refused (no RC). MAV_CMD_DO_SET_MODE and SET_MODE (acked as
  DO_SET_MODE). Measured on PX4 SITL: OFFBOARD is accepted while disarmed even without setpoints
  (arming is then refused); armed, it needs a live stream (> 2 Hz, younger than COM_OF_LOSS_T).
* Arming refused (TEMPORARILY_REJECTED, "Arming denied: ...") until healthy, with an injected
  refuse_arm, in OFFBOARD without a stream, in LAND/RTL on the ground. Disarm in the air is
  DENIED unless forced (21196). Auto disarm COM_DISARM_LAND s after landing in LAND/RTL, and
  COM_DISARM_PRFLT s after arming without a takeoff.
* MAV_CMD_NAV_TAKEOFF: param7 altitude AMSL (NaN: MIS_TAKEOFF_ALT above home), param5/6 lat/lon
  (NaN: here); climbs at MPC_TKO_SPEED, then Hold.
* SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT, per-axis ignore bits, frames LOCAL_NED,
  LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED / GLOBAL(_INT), GLOBAL_RELATIVE_ALT(_INT); flown in
  OFFBOARD while armed, stored (and counted as a stream) otherwise. Ignored with a STATUSTEXT:
  force setpoints, other frames, and a target with a NaN or infinite value in a field it uses
  (PX4 checks PX4_ISFINITE per field and keeps the previous setpoint; the persona drops the
  whole message, which does not count as a stream either).
* Offboard loss: COM_OF_LOSS_T s without a target in OFFBOARD -> "Failsafe activated" and the
  COM_OBL_RC_ACT action (no RC: Position/Altitude/Manual fall back to Return).
* RTL: climbs to RTL_RETURN_ALT (or stays higher), returns at MPC_XY_CRUISE, lands at home.
  LAND: MPC_Z_VEL_MAX_DN above MPC_LAND_ALT1, then MPC_LAND_SPEED.
* MAV_CMD_DO_REPOSITION: go to lat/lon/alt (AMSL) in Hold.
* Parameters: :mod:`sim.autopilots.px4_params` (bytewise integers, out-of-range values refused).
"""
from __future__ import annotations

import math
from typing import Dict, Optional, Tuple

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.mavlink import px4 as pm
from sim.autopilots import px4_params as pp
from sim.autopilots.base import TAKEOFF_DONE_TOL_M, Persona, RtlPhase
from sim.autopilots.targets import FORCE, FRAME, NAN3, NON_FINITE, VECTOR_BITS, Target, TargetRules
from sim.autopilots.params import RangePolicy
from sim.spec import AutopilotKind

__all__ = ["Px4Persona"]

STREAM_ACTIVE_MAX_AGE_S = 0.5     # setpoints count as "streaming" (> 2 Hz) if the last is younger
CLIMB_COMMANDED_D_M = -0.1        # an offboard position above this (NED) counts as a takeoff
FW_MAJOR, FW_MINOR, FW_PATCH = 1, 14, 0

_AUTO_SUB_MODES = {pm.SUB_AUTO_LOITER: pm.HOLD, pm.SUB_AUTO_TAKEOFF: pm.TAKEOFF, pm.SUB_AUTO_LAND: pm.LAND,
                   pm.SUB_AUTO_RTL: pm.RTL}
_NEED_RC = (pm.MAIN_MANUAL, pm.MAIN_ALTCTL, pm.MAIN_ACRO, pm.MAIN_STABILIZED, pm.MAIN_RATTITUDE)
_HOLDING = (pm.HOLD, pm.POSCTL)


class Px4Persona(Persona):
    """One PX4-like vehicle (see the module docstring)."""

    KIND = AutopilotKind.PX4
    MAV_AUTOPILOT = mavlink.MAV_AUTOPILOT_PX4
    CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT |
                    mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE |
                    mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED |
                    mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)
    # "1.14.0 release": major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE_OFFICIAL (PX4 encoding)
    FLIGHT_SW_VERSION = (FW_MAJOR << 24) | (FW_MINOR << 16) | (FW_PATCH << 8) | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
    SYSID_PARAM = "MAV_SYS_ID"
    PARAM_DEFS = pp.PARAM_DEFS
    PARAM_BYTEWISE = True
    PARAM_POLICY = RangePolicy.REJECT
    PARAM_ANSWER_NON_FINITE = True
    SET_MODE_ACK_COMMAND = mavlink.MAV_CMD_DO_SET_MODE
    DISARM_REFUSED = (mavlink.MAV_RESULT_DENIED, "Disarming denied: not landed")
    TARGET_RULES = TargetRules(
        whole_vectors=False,
        position_offset_frames=(mavlink.MAV_FRAME_LOCAL_OFFSET_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED),
        position_rotated_frames=(mavlink.MAV_FRAME_BODY_OFFSET_NED,))
    BOOT_MODE, LAND_MODE, RTL_MODE = pm.HOLD, pm.LAND, pm.RTL
    COMMAND_HANDLERS = {**Persona.COMMAND_HANDLERS, mavlink.MAV_CMD_DO_REPOSITION: "_cmd_reposition"}

    def boot(self, now: float) -> None:
        self.landed_since: Optional[float] = now
        self.offboard_sp = (NAN3, NAN3, NAN3, math.nan, math.nan)   # (pos, vel, acc, yaw, yaw_rate)
        super().boot(now)

    def _limits(self) -> Dict[str, float]:
        return pp.limits(self.params)

    # ================================================================ arming
    def _arm_refusal(self, now: float) -> Optional[Tuple[int, str]]:
        later = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        if self.faults.refuse_arm:
            return later, "Arming denied: fault injected (refuse_arm)"
        if not self.healthy(now):
            return later, "Arming denied: system not ready, preflight checks pending"
        if self.mode == pm.OFFBOARD and not self.offboard_available(now):
            return later, "Arming denied: no offboard setpoints"
        if self.mode in (pm.LAND, pm.RTL) and self.dyn.on_ground[self.i]:
            return later, "Arming denied: not in a takeoff-capable mode"
        return None

    def _on_armed(self, now: float) -> None:
        self.statustext(mavlink.MAV_SEVERITY_INFO, "Armed by external command")

    def _on_disarmed(self) -> None:
        if self.mode in (pm.LAND, pm.RTL, pm.TAKEOFF):
            self.mode = pm.HOLD  # back to Hold after an auto landing

    def _landed(self) -> bool:
        return bool(self.dyn.on_ground[self.i])

    # ================================================================ commands
    def _cmd_takeoff(self, p, now):
        alt_amsl = p[6]
        rel = alt_amsl - self.home[2] if math.isfinite(alt_amsl) else self.params["MIS_TAKEOFF_ALT"]
        if rel <= 0.0:
            return mavlink.MAV_RESULT_DENIED, None
        pos = self.dyn.pos[self.i]
        target = np.array([pos[0], pos[1], -rel])
        if math.isfinite(p[4]) and math.isfinite(p[5]):
            if not (-90.0 <= p[4] <= 90.0 and -180.0 <= p[5] <= 180.0):
                return mavlink.MAV_RESULT_DENIED, None
            n, e, _ = self.fleet.ned_of(self.i, p[4], p[5], self.home[2])
            target[0], target[1] = n, e
        if self.mode == pm.TAKEOFF and self.takeoff_target is not None and \
                np.allclose(self.takeoff_target, target, atol=0.01):
            return mavlink.MAV_RESULT_ACCEPTED, None  # duplicate: nothing changes
        self.takeoff_target = target
        self._set_mode(pm.TAKEOFF, now)
        return mavlink.MAV_RESULT_ACCEPTED, None

    def _cmd_reposition(self, p, now):
        """MAV_CMD_DO_REPOSITION: go to lat/lon (param5/6 deg) and alt (param7 m AMSL) in Hold."""
        if not self.armed or self.dyn.on_ground[self.i]:
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED, None
        n, e, d = self.dyn.pos[self.i]
        lat, lon, alt = p[4], p[5], p[6]
        if math.isfinite(lat) and math.isfinite(lon):
            n, e, _ = self.fleet.ned_of(self.i, lat, lon, self.home[2])
        if math.isfinite(alt):
            d = -(alt - self.home[2])
        self.mode = pm.HOLD
        self.hold_target = np.array([n, e, d])
        self._apply_mode_setpoint(now)
        return mavlink.MAV_RESULT_ACCEPTED, None

    def _mode_of_command(self, p) -> pm.Px4Mode:
        main = int(p[1]) if math.isfinite(p[1]) else 0
        sub = int(p[2]) if math.isfinite(p[2]) else 0
        return pm.Px4Mode(main, sub)

    def _mode_of_custom_mode(self, custom_mode: int) -> pm.Px4Mode:
        return pm.decode_custom_mode(custom_mode)

    def _request_mode(self, mode: pm.Px4Mode, now: float) -> int:
        main, sub = mode.main, mode.sub
        if main == pm.MAIN_AUTO:
            if sub == pm.SUB_AUTO_MISSION:
                self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Mission mode not available: no mission (sim)")
                return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            target = _AUTO_SUB_MODES.get(sub)
            if target is None:
                return mavlink.MAV_RESULT_DENIED
        elif main == pm.MAIN_POSCTL:
            target = pm.POSCTL
        elif main == pm.MAIN_OFFBOARD:
            target = pm.OFFBOARD
            if self.armed and not self.offboard_available(now):
                self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Switching to Offboard is currently not available")
                return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        elif main in _NEED_RC:
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL,
                            f"Switching to {pm.mode_name(main)} is currently not available: no RC")
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        else:
            return mavlink.MAV_RESULT_DENIED
        if target == pm.TAKEOFF and (self.mode != pm.TAKEOFF or self.takeoff_target is None):
            pos = self.dyn.pos[self.i]
            self.takeoff_target = np.array([pos[0], pos[1], -self.params["MIS_TAKEOFF_ALT"]])
        if target != self.mode:
            self._set_mode(target, now)
        return mavlink.MAV_RESULT_ACCEPTED

    # ================================================================ targets
    def offboard_available(self, now: float) -> bool:
        """True while setpoints stream (> 2 Hz: the last one younger than 0.5 s, and younger than
        COM_OF_LOSS_T)."""
        age = now - self.last_sp_time
        return age < STREAM_ACTIVE_MAX_AGE_S and age <= self.params["COM_OF_LOSS_T"]

    def _accept_target(self, target: Target, now: float, global_frame: bool) -> None:
        if (target.mask & VECTOR_BITS) == VECTOR_BITS:
            return  # no position, velocity or acceleration: not a setpoint
        self.last_sp_time = now
        self.offboard_sp = (target.pos, target.vel, target.acc, target.yaw, target.yaw_rate)
        if self.mode == pm.OFFBOARD and self.armed:
            self.dyn.set_setpoint(self.i, *self.offboard_sp)

    def _refuse_target(self, problem, now: float) -> None:
        if problem == FORCE:
            self._warn_once(FORCE, "Offboard: force setpoints not supported, ignored")
        elif problem == NON_FINITE:
            self._refused("setpoint", "Offboard: setpoint with NaN/inf ignored", once=True)
        elif isinstance(problem, tuple) and problem[0] == FRAME:
            self._warn_once(problem, f"Offboard: frame {problem[1]} not supported, ignored")
        else:
            self._warn_once(problem, f"Offboard: setpoint {problem}, ignored")

    # ================================================================ commander
    def _set_mode(self, mode: pm.Px4Mode, now: float) -> None:
        self.mode = mode
        if mode == pm.RTL:
            self._start_rtl()
        if mode in (pm.HOLD, pm.POSCTL, pm.LAND):
            self._hold_here()
        self._apply_mode_setpoint(now)

    def _apply_mode_setpoint(self, now: float) -> None:
        d, i = self.dyn, self.i
        if not self.armed:
            d.clear_setpoint(i)
        elif self.mode in _HOLDING:
            d.set_setpoint(i, pos=self.hold_target)
        elif self.mode == pm.TAKEOFF:
            self._climb_to(self.takeoff_target)
        elif self.mode == pm.LAND:
            d.set_setpoint(i, pos=(self.hold_target[0], self.hold_target[1], math.nan),
                           vel=(0.0, 0.0, self._descent_rate_m_s()))
        elif self.mode == pm.RTL:
            self._rtl_setpoint()
        elif self.mode == pm.OFFBOARD:
            d.set_setpoint(i, *self.offboard_sp)

    def _commander_step(self, now: float) -> None:
        d, i, P = self.dyn, self.i, self.params
        if not self.armed:
            return
        on_ground = bool(d.on_ground[i])
        # ---- offboard loss failsafe
        if self.mode == pm.OFFBOARD and now - self.last_sp_time > P["COM_OF_LOSS_T"]:
            self._offboard_lost(now)
            return
        # ---- mode progress
        if self.mode == pm.TAKEOFF:
            if abs(d.pos[i, 2] - self.takeoff_target[2]) < TAKEOFF_DONE_TOL_M:
                self.hold_target = self.takeoff_target.copy()
                self.mode = pm.HOLD
                self.statustext(mavlink.MAV_SEVERITY_INFO, "Takeoff complete, holding")
            self._apply_mode_setpoint(now)
        elif self.mode == pm.LAND:
            self._apply_mode_setpoint(now)
        elif self.mode == pm.RTL:
            self._rtl_progress(now)
            self._apply_mode_setpoint(now)
        # ---- landing detection and auto disarm
        if not on_ground:
            self.landed_since = None
            return
        if self.landed_since is None:
            self.landed_since = now
        t_landed = now - self.landed_since
        if self.mode in (pm.LAND, pm.RTL) and t_landed >= P["COM_DISARM_LAND"] > 0:
            self.statustext(mavlink.MAV_SEVERITY_INFO, "Landing detected")
            self._disarm("auto disarm after landing")
        elif self.mode not in (pm.TAKEOFF, pm.LAND, pm.RTL) and P["COM_DISARM_PRFLT"] > 0 and \
                now - max(self.arm_time, self.landed_since) >= P["COM_DISARM_PRFLT"] and \
                not (self.mode == pm.OFFBOARD and self._climb_commanded()):
            self._disarm("auto disarm: no takeoff")

    def _climb_commanded(self) -> bool:
        pos, vel, acc, _, _ = self.offboard_sp
        return (not math.isnan(pos[2]) and pos[2] < CLIMB_COMMANDED_D_M) or \
            (not math.isnan(vel[2]) and vel[2] < 0.0) or (not math.isnan(acc[2]) and acc[2] < 0.0)

    def _offboard_lost(self, now: float) -> None:
        act = int(self.params["COM_OBL_RC_ACT"])
        self.failsafe = True
        self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe activated")
        if act == pp.OBL_HOLD:
            self._set_mode(pm.HOLD, now)
        elif act == pp.OBL_LAND:
            self._set_mode(pm.LAND, now)
        elif act in (pp.OBL_TERMINATE, pp.OBL_DISARM):
            self._disarm("failsafe")
            self.mode = pm.HOLD
        else:  # Return, and Position/Altitude/Manual without RC fall back to Return
            self._set_mode(pm.RTL, now)

    # ================================================================ persona numbers
    def _braking_decelerations(self) -> Tuple[float, float, float]:
        P = self.params
        return P["MPC_ACC_HOR"], P["MPC_ACC_DOWN_MAX"], P["MPC_ACC_UP_MAX"]

    def _rtl_return_alt_m(self) -> float:
        return self.params["RTL_RETURN_ALT"]

    def _rtl_speed_m_s(self) -> float:
        return self.params["MPC_XY_CRUISE"]

    def _descent_rate_m_s(self) -> float:
        P = self.params
        alt = -float(self.dyn.pos[self.i, 2])
        return P["MPC_LAND_SPEED"] if alt < P["MPC_LAND_ALT1"] else P["MPC_Z_VEL_MAX_DN"]

    def _takeoff_speed_m_s(self) -> float:
        return self.params["MPC_TKO_SPEED"]

    def _position_gain_xy(self) -> float:
        return self.params["MPC_XY_P"]

    def _position_gain_z(self) -> float:
        return self.params["MPC_Z_P"]

    # ================================================================ telemetry hooks
    def heartbeat_state(self) -> Tuple[int, int, int]:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED | \
            mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.mode.main == pm.MAIN_POSCTL:
            base |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        else:  # AUTO.* and OFFBOARD
            base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        if self.failsafe and self.armed:
            status = mavlink.MAV_STATE_CRITICAL
        return base, self.mode.custom_mode, status

    def landed_state(self) -> int:
        if self.dyn.on_ground[self.i] and not (self.armed and self.mode == pm.TAKEOFF):
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.mode == pm.TAKEOFF:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.mode == pm.LAND or (self.mode == pm.RTL and self.rtl_phase == RtlPhase.LAND):
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def battery_cells(self) -> int:
        return int(self.params["BAT1_N_CELLS"])
