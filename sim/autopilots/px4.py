"""The PX4 persona: what PX4 1.14 shows over MAVLink, on the fleet's point-mass dynamics.

* HEARTBEAT: MAV_AUTOPILOT_PX4, custom_mode = (main << 16) | (sub << 24) (:mod:`gcs.mavlink.px4`);
  boots in AUTO.LOITER (Hold); STANDBY disarmed, ACTIVE armed, CRITICAL in a failsafe.
* Modes Hold, Takeoff, Land, RTL, Position (holds, no RC), Offboard; Mission is refused (no
  mission); manual modes are refused (no RC). MAV_CMD_DO_SET_MODE and SET_MODE (acked as
  DO_SET_MODE). Measured on PX4 SITL: OFFBOARD is accepted while disarmed even without setpoints
  (arming is then refused); armed, it needs a live stream (the last setpoint younger than
  COM_OF_LOSS_T, offboardCheck.cpp).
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

Calibrated against PX4 SIH (tests/test_persona_calibration.py, tests/fixtures/px4_sitl_probe.json):

* Boot timeline, in the vehicle's boot clock (time_boot_ms), for a first heartbeat ``boot_delay_s``
  after power-on (scaled down for a boot delay under :data:`HEARTBEAT_BOOT_S`, so a fleet started
  with ``--boot-delay 0`` is ready at once): telemetry streams from :data:`STREAMS_BOOT_S` (no
  HEARTBEAT yet, commands not read), the first HEARTBEAT at :data:`HEARTBEAT_BOOT_S` with
  GPS_GLOBAL_ORIGIN sent once, HOME_POSITION from :data:`HOME_BOOT_S`, STATUSTEXT held back
  (queued, uORB mavlink_log's queue of :data:`TEXT_QUEUE_LEN`) until :data:`TEXT_BOOT_S`,
  GLOBAL_POSITION_INT from :data:`GLOBAL_BOOT_S`; arming ("Arming denied: Resolve system health
  failures first") refused until ``arm_delay_s`` after the first heartbeat.
* Streams at PX4's 'onboard' (API link) and 'normal' (GCS link) rates
  (:func:`sim.autopilots.messages.px4_stream_rates`), TIMESYNC requests at 10 Hz; the HEARTBEAT
  rate cannot be set (MAV_RESULT_FAILED).
* STATUSTEXT: texts longer than 50 characters in MAVLink 2 chunks sharing one id; the texts of
  PX4's events interface (arming checks, flight events) end in a tab, as PX4 marks them.
* MAVLink routing: a COMMAND_ACK goes out only on the links where its addressee (sysid, compid) was
  heard; HEARTBEATs heard on one link are forwarded to the others (PX4's ``mavlink -f``);
  DO_SET_MODE is acknowledged twice (an OFFBOARD refused for want of a stream: ACCEPTED, then
  TEMPORARILY_REJECTED, as PX4 SIH answers it).
* Takeoff (navigator/FlightTaskAuto's TakeoffHandling): motors spool up for COM_SPOOLUP_TIME after
  arming, the takeoff starts :data:`TAKEOFF_READY_S` later ("Takeoff detected", landed_state
  TAKEOFF), the climb-rate setpoint ramps over MPC_TKO_RAMP_T from the zero-thrust value
  g / MPC_Z_VEL_P_ACC (down) to MPC_TKO_SPEED, upwards no faster than :data:`TAKEOFF_CLIMB_ACC_M_S2`,
  braking with :data:`TAKEOFF_BRAKE_ACC_M_S2` (both fitted) and MPC_Z_P near the altitude;
  landed_state IN_AIR within NAV_MC_ALT_RAD (as measured) and, with it, the switch to Hold
  (AUTO.LOITER), whose position setpoint is the takeoff altitude: like PX4 SIH the vehicle is
  still climbing its last 0.8 m in Hold (probe: loiter_s 8.83 s after arming, t90 9.25 s).
* Setpoints as PX4's mavlink_receiver reads them: a non-finite field is that field not set; a
  target with no finite position, velocity or acceleration is "SET_POSITION_TARGET_LOCAL_NED
  invalid" (every message) and does not count as a stream.
* Dynamics (:mod:`sim.dynamics`, :func:`sim.autopilots.px4_params.limits`): SIH's linear drag
  SIH_KDV / SIH_MASS, the acceleration lags 1 / MC_PITCH_P and SIH_T_TAU, no integral separation,
  and EKF2's wandering velocity estimate and thrust-direction error, seeded per vehicle
  (fleet seed, sysid).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Dict, Optional, Tuple

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.mavlink import px4 as pm
from sim.autopilots import messages, px4_params as pp
from sim.autopilots.base import Persona, RtlPhase
from sim.autopilots.targets import FORCE, FRAME, NAN3, NON_FINITE, VECTOR_BITS, Target, TargetRules
from sim.autopilots.params import RangePolicy
from sim.spec import AutopilotKind

__all__ = ["Px4Persona"]

# the boot timeline, s of boot clock (measured on PX4 SIH: tests/fixtures/px4_sitl_probe.json)
#: telemetry starts (before the first heartbeat): PX4 SIH's first LOCAL_POSITION_NED comes at
#: 0.14-0.35 s of boot clock (recording 0.25; 11 live runs on 2026-12-25), the persona's at this
#: + ~0.1 s (0.4 gave 0.50, at the edge of the calibration's 0.35-s check under CI load)
STREAMS_BOOT_S = 0.15
HEARTBEAT_BOOT_S = 1.2            # first HEARTBEAT (and GPS_GLOBAL_ORIGIN, once)
HOME_BOOT_S = 2.2                 # HOME_POSITION set
TEXT_BOOT_S = 2.5                 # STATUSTEXT held back until
GLOBAL_BOOT_S = 2.6               # GLOBAL_POSITION_INT from (SIH: 2.51-2.69 s)
TEXT_QUEUE_LEN = 8                # texts held back at most (uORB mavlink_log ORB_QUEUE_LENGTH)
TAKEOFF_READY_S = 0.8             # s from spool-up done to the takeoff ramp (navigator + land detector; measured)
#: m/s^2: PX4's smoothed takeoff trajectory (no single parameter), fitted to PX4 SIH: 0.5 -> 4.5 m of
#: a 5 m takeoff in 4.2 s (t10 4.7-5.0 s, t90 8.8-9.2 s after arming), climbing at most 1.27-1.32 m/s
#: although MPC_TKO_SPEED is 1.5, IN_AIR (0.8 m to go) 0.4 s before t90; the ramp alone gave t90
#: 7.6-7.9 s and 1.5 m/s. Once the ramp crosses zero the climb rate rises at most
#: TAKEOFF_CLIMB_ACC_M_S2, and it brakes towards the altitude as sqrt(2 TAKEOFF_BRAKE_ACC_M_S2 d)
#: (d m to go; MPC_Z_P d where that is less)
TAKEOFF_CLIMB_ACC_M_S2 = 0.6
TAKEOFF_BRAKE_ACC_M_S2 = 0.25
EVENT_MARK = "\t"                 # PX4 ends the texts of its events interface in a tab
GRAVITY = 9.80665
HEARTBEAT_ID = mavlink.MAVLINK_MSG_ID_HEARTBEAT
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
    BOOT_MODE, LAND_MODE, RTL_MODE = pm.HOLD, pm.LAND, pm.RTL
    #: s after the first heartbeat until the health checks pass (SIH: arming accepted 2.36-2.62 s after it)
    ARM_DELAY_S = 2.5
    COMMAND_HANDLERS = {**Persona.COMMAND_HANDLERS, mavlink.MAV_CMD_DO_REPOSITION: "_cmd_reposition"}
    FIXED_RATE_STREAMS = (HEARTBEAT_ID,)
    ACK_COPIES = {mavlink.MAV_CMD_DO_SET_MODE: 2}
    TARGET_RULES = TargetRules(
        whole_vectors=False,
        position_offset_frames=(mavlink.MAV_FRAME_LOCAL_OFFSET_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED),
        position_rotated_frames=(mavlink.MAV_FRAME_BODY_OFFSET_NED,))
    #: how the persona reads a target: as mavlink_receiver, a non-finite field is not set
    TARGET_READ_RULES = dataclasses.replace(TARGET_RULES, non_finite_unset=True)

    def boot(self, now: float) -> None:
        self.landed_since: Optional[float] = now
        self.offboard_sp = (NAN3, NAN3, NAN3, math.nan, math.nan)   # (pos, vel, acc, yaw, yaw_rate)
        self._first_ack_accepted = False   # the next DO_SET_MODE's first ACK says ACCEPTED (_ack_results)
        self.text_queue = []                     # STATUSTEXTs held back during the boot
        self.text_id = 0                         # the id of the last chunked STATUSTEXT
        self.tko_ready_at = math.inf             # s, when the takeoff ramp starts
        self.tko_ramp_start: Optional[float] = None
        self.home_sent = False
        self.tko_reached = False                 # within NAV_MC_ALT_RAD of the takeoff altitude
        super().boot(now)
        # the boot clock starts HEARTBEAT_BOOT_S (scaled) before the first heartbeat
        self.timeline_scale = min(1.0, max(self.boot_delay_s, 0.0) / HEARTBEAT_BOOT_S)
        hb = now + self.boot_delay_s
        self.boot_delay_s = HEARTBEAT_BOOT_S * self.timeline_scale
        self.boot_time = hb - self.boot_delay_s
        opt = getattr(self.fleet, "opt", None)
        self.dyn.seed_vehicle(self.i, [int(getattr(opt, "seed", 0) or 0), int(self.sysid)])

    # ================================================================ boot timeline and output
    def boot_clock(self, now: float) -> float:
        """s since the boot clock's origin (time_boot_ms / 1000)."""
        return now - self.boot_time

    def _after(self, now: float, boot_s: float) -> bool:
        return self.boot_clock(now) >= boot_s * self.timeline_scale

    def healthy(self, now: float) -> bool:
        """Preflight checks pass arm_delay_s after the first heartbeat."""
        return now - (self.boot_time + self.boot_delay_s) >= self.arm_delay_s

    def stream_rates(self, gcs: bool) -> Dict[int, float]:
        return messages.px4_stream_rates(self.position_rate_hz, gcs)

    def update(self, now: float) -> None:
        was_booted = self.booted
        if not self.booted and not self.streaming and (self.rebooting_until < 0.0 or now >= self.rebooting_until) \
                and self._after(now, STREAMS_BOOT_S):
            self.streaming = True                # telemetry before the first heartbeat
            self.fleet.start_streams(self, now)
        super().update(now)
        if self.booted and not was_booted:       # the first heartbeat: the origin comes with it, once
            self.emit_to_all(mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        if self.booted and not self.home_sent and self._after(now, HOME_BOOT_S):
            self.home_sent = True                # home is set: told at once, then streamed
            self.emit_to_all(mavlink.MAVLINK_MSG_ID_HOME_POSITION)
        if self.text_queue and self._after(now, TEXT_BOOT_S):
            queued, self.text_queue = self.text_queue, []
            for severity, text in queued:
                self._send_text(severity, text)

    def emit(self, k: int, msgid: int) -> None:
        if msgid == HEARTBEAT_ID and not self.booted:
            return
        now = self.fleet.now()
        if msgid == mavlink.MAVLINK_MSG_ID_HOME_POSITION and not self._after(now, HOME_BOOT_S):
            return
        if msgid == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT and not self._after(now, GLOBAL_BOOT_S):
            return
        super().emit(k, msgid)

    def statustext(self, severity: int, text: str) -> None:
        if not self.streaming:
            return
        if not self._after(self.fleet.now(), TEXT_BOOT_S):
            if len(self.text_queue) < TEXT_QUEUE_LEN:
                self.text_queue.append((severity, text))
            return
        self._send_text(severity, text)

    def _send_text(self, severity: int, text: str) -> None:
        if len(text) >= messages.STATUSTEXT_LEN:
            self.text_id = self.text_id % 0xFFFF + 1
        for m in messages.statustext_chunks(severity, text, self.text_id):
            self.send(m)

    def event_text(self, severity: int, text: str) -> None:
        self.statustext(severity, text + EVENT_MARK)

    def ack(self, command: int, result: int, msg) -> None:
        """COMMAND_ACK on the links where its addressee was heard (all links if on none)."""
        if not self.streaming:
            return
        m = messages.command_ack(command, result, msg.get_srcSystem(), msg.get_srcComponent())
        dest = (msg.get_srcSystem(), msg.get_srcComponent())
        links = [ln for ln in self.links if dest in ln.heard]
        if not links or len(links) == len(self.links):
            self.send(m)
        else:
            for link in links:
                link.send(m)

    def handle(self, msg, link) -> None:
        super().handle(msg, link)
        # forwarding (PX4 starts its SITL links with -f): a heartbeat heard here goes out the others
        if self.booted and len(self.links) > 1 and msg.get_msgId() == HEARTBEAT_ID and \
                msg.get_srcSystem() != self.sysid:
            buf = bytes(msg.get_msgbuf())
            for other in self.links:
                if other is not link:
                    other.send_bytes(buf)

    def _limits(self) -> Dict[str, float]:
        return pp.limits(self.params)

    # ================================================================ arming
    def _arm_refusal(self, now: float) -> Optional[Tuple[int, str]]:
        later = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        if self.faults.refuse_arm:
            return later, "Arming denied: fault injected (refuse_arm)"
        if not self.healthy(now):
            return later, "Arming denied: Resolve system health failures first"
        if self.mode == pm.OFFBOARD and not self.offboard_available(now):
            return later, "Arming denied: no offboard setpoints"
        if self.mode in (pm.LAND, pm.RTL) and self.dyn.on_ground[self.i]:
            return later, "Arming denied: not in a takeoff-capable mode"
        return None

    def _on_armed(self, now: float) -> None:
        self.event_text(mavlink.MAV_SEVERITY_INFO, "Armed by external command")
        if self.mode == pm.TAKEOFF:
            self.tko_ramp_start = None
            self._start_takeoff(now)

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
        self._start_takeoff(now)
        self._set_mode(pm.TAKEOFF, now)
        return mavlink.MAV_RESULT_ACCEPTED, None

    def _start_takeoff(self, now: float) -> None:
        """TakeoffHandling: on the ground, the ramp starts once spooled up (COM_SPOOLUP_TIME after
        arming) and TAKEOFF_READY_S later; in the air at once."""
        if self.tko_ramp_start is not None and self.mode == pm.TAKEOFF:
            return
        self.tko_ramp_start = None
        self.tko_reached = False
        if self.dyn.on_ground[self.i]:
            spooled = (self.arm_time if self.armed else now) + self.params["COM_SPOOLUP_TIME"]
            self.tko_ready_at = max(now, spooled) + TAKEOFF_READY_S
        else:
            self.tko_ready_at = now
            self.tko_ramp_start = now - self.params["MPC_TKO_RAMP_T"]

    def _takeoff_setpoint(self, now: float) -> None:
        """The takeoff's climb: xy held, the climb rate min(MPC_TKO_SPEED, MPC_Z_P * distance)
        bounded by the ramp (NED: vz >= ramp(t), from g / MPC_Z_VEL_P_ACC down to -MPC_TKO_SPEED),
        which after its zero crossing rises (upwards) at most TAKEOFF_CLIMB_ACC_M_S2 (m/s^2), and
        by sqrt(2 TAKEOFF_BRAKE_ACC_M_S2 d) with d m still to climb."""
        d, i, P, target = self.dyn, self.i, self.params, self.takeoff_target
        tko = P["MPC_TKO_SPEED"]
        v0 = GRAVITY / max(P["MPC_Z_VEL_P_ACC"], 0.01)
        if self.tko_ramp_start is None:
            ramp = v0
        else:
            T = P["MPC_TKO_RAMP_T"]
            tr = now - self.tko_ramp_start
            f = 1.0 if T <= 0.0 else min(1.0, tr / T)
            ramp = v0 + (-tko - v0) * f
            t_zero = T * v0 / (v0 + tko)            # s, the ramp's zero crossing
            ramp = max(ramp, -TAKEOFF_CLIMB_ACC_M_S2 * max(0.0, tr - t_zero))
        togo = float(target[2] - d.pos[i, 2])      # m (NED: < 0 below the target)
        vz = math.copysign(min(tko, P["MPC_Z_P"] * abs(togo), math.sqrt(2.0 * TAKEOFF_BRAKE_ACC_M_S2 * abs(togo))), togo)
        d.set_setpoint(i, pos=(target[0], target[1], math.nan), vel=(0.0, 0.0, max(vz, ramp)))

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
        self._first_ack_accepted = False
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
                self._first_ack_accepted = True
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
            self._start_takeoff(now)
        if target != self.mode:
            self._set_mode(target, now)
        return mavlink.MAV_RESULT_ACCEPTED

    # ================================================================ targets
    def _ack_results(self, cmd: int, result: int) -> list:
        """DO_SET_MODE is acked twice; refused for OFFBOARD (no live stream), PX4 SIH's first ACK
        says ACCEPTED and only the second TEMPORARILY_REJECTED, the mode unchanged (measured:
        tests/test_persona_calibration.py, offboard_after_pause). Other refusals: not measured,
        both copies carry the result."""
        results = super()._ack_results(cmd, result)
        if cmd == mavlink.MAV_CMD_DO_SET_MODE and self._first_ack_accepted:
            results[0] = mavlink.MAV_RESULT_ACCEPTED
        self._first_ack_accepted = False
        return results

    def offboard_available(self, now: float) -> bool:
        """True while setpoints stream: the last one younger than COM_OF_LOSS_T (s), as PX4's
        commander decides it (HealthAndArmingChecks/checks/offboardCheck.cpp: ``data_is_recent =
        now < offboard_control_mode.timestamp + COM_OF_LOSS_T``; the docs' "> 2 Hz" is that
        rule at the default 1 s with margin, not a second threshold)."""
        return now - self.last_sp_time < self.params["COM_OF_LOSS_T"]

    def _accept_target(self, target: Target, now: float, global_frame: bool) -> None:
        if (target.mask & VECTOR_BITS) == VECTOR_BITS:
            return  # no position, velocity or acceleration: not a setpoint
        self.last_sp_time = now
        self.offboard_sp = (target.pos, target.vel, target.acc, target.yaw, target.yaw_rate)
        if all(math.isnan(x) for x in target.pos + target.vel + target.acc):
            return  # (not reached: such a target is refused as "invalid")
        if self.mode == pm.OFFBOARD and self.armed:
            self.dyn.set_setpoint(self.i, *self.offboard_sp)

    def _refuse_target(self, problem, now: float) -> None:
        if problem == FORCE:
            self._warn_once(FORCE, "Offboard: force setpoints not supported, ignored")
        elif problem == NON_FINITE:   # mavlink_receiver: no finite position, velocity or acceleration
            self._refused("setpoint", "SET_POSITION_TARGET_LOCAL_NED invalid", mavlink.MAV_SEVERITY_CRITICAL)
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
            self._takeoff_setpoint(now)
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
            if self.tko_ramp_start is None and now >= self.tko_ready_at:
                self.tko_ramp_start = now
                if on_ground:
                    self.event_text(mavlink.MAV_SEVERITY_INFO, "Takeoff detected")
            dist = abs(d.pos[i, 2] - self.takeoff_target[2])
            if self.tko_ramp_start is not None and not self.tko_reached and dist < P["NAV_MC_ALT_RAD"]:
                self.tko_reached = True          # the takeoff item is reached: landed_state IN_AIR
            if self.tko_reached:                 # SIH: Hold with IN_AIR, still climbing to the altitude
                self.hold_target = self.takeoff_target.copy()
                self.tko_reached = False
                self.mode = pm.HOLD
                self.tko_ramp_start = None
                self.event_text(mavlink.MAV_SEVERITY_INFO, "Takeoff complete, holding")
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
        taking_off = self.armed and self.mode == pm.TAKEOFF and self.tko_ramp_start is not None
        if self.dyn.on_ground[self.i] and not taking_off:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.mode == pm.TAKEOFF and not self.tko_reached:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.mode == pm.LAND or (self.mode == pm.RTL and self.rtl_phase == RtlPhase.LAND):
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def battery_cells(self) -> int:
        return int(self.params["BAT1_N_CELLS"])
