"""MAVLink behaviour of one simulated PX4 multicopter.

The vehicle owns no socket and no physics: its state lives in row ``index`` of
the fleet's :class:`sim.dynamics.FleetDynamics`, and it talks through one or
two :class:`sim.link.VehicleLink` objects.  The fleet calls

* :meth:`Vehicle.handle` for every incoming message addressed to it,
* :meth:`Vehicle.update` at the commander rate (mode logic, failsafes),
* :meth:`Vehicle.emit` when a telemetry stream is due.

Frames: local NED metres relative to the vehicle's own home (= its local
origin, on the ground); global positions are WGS-84 from pymap3d.

This class is the PX4 persona; :class:`sim.ardupilot.ArduCopterVehicle` specialises it through
the class attributes and hooks marked "persona hooks" (parameters, limits, boot mode, dispatch
tables of handlers, commands and emitters).
"""

from __future__ import annotations

import math
import time
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from sim import fastpath
from gcs.mavlink import px4 as pm
from sim.faults import FaultSpec
from sim.params import OBL_DISARM, OBL_HOLD, OBL_LAND, OBL_TERMINATE, ParamStore

M = mavlink
LPN_ID = M.MAVLINK_MSG_ID_LOCAL_POSITION_NED
NAN3 = (math.nan, math.nan, math.nan)
INT32_MAX = 2**31 - 1
FORCE_DISARM_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2 to force (MAVLink spec)
STREAM_ACTIVE_MAX_AGE = 0.5  # s: setpoints count as "streaming" (> 2 Hz) if the last is younger
TAKEOFF_DONE_TOL = 0.15  # m, takeoff complete when this close to the target altitude
RTL_ARRIVE_TOL = 1.0  # m, horizontal distance at which RTL starts descending

# Sensors reported present/enabled/healthy in SYS_STATUS (MAVSDK derives health from these).
SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL |
           M.MAV_SYS_STATUS_SENSOR_3D_MAG | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE |
           M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL |
           M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION |
           M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL |
           M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | M.MAV_SYS_STATUS_AHRS |
           M.MAV_SYS_STATUS_SENSOR_BATTERY)

CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT |
                M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE |
                M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED |
                M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)
FLIGHT_SW_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 255  # "1.14.0 release", PX4 encoding

TM = M  # POSITION_TARGET_TYPEMASK_* live in the dialect module
assert (TM.POSITION_TARGET_TYPEMASK_X_IGNORE, TM.POSITION_TARGET_TYPEMASK_Y_IGNORE,
        TM.POSITION_TARGET_TYPEMASK_Z_IGNORE, TM.POSITION_TARGET_TYPEMASK_VX_IGNORE,
        TM.POSITION_TARGET_TYPEMASK_VY_IGNORE, TM.POSITION_TARGET_TYPEMASK_VZ_IGNORE,
        TM.POSITION_TARGET_TYPEMASK_AX_IGNORE, TM.POSITION_TARGET_TYPEMASK_AY_IGNORE,
        TM.POSITION_TARGET_TYPEMASK_AZ_IGNORE) == (1, 2, 4, 8, 16, 32, 64, 128, 256), \
    "hot path below tests the POSITION_TARGET_TYPEMASK_* bits by value"
POS_BITS = (TM.POSITION_TARGET_TYPEMASK_X_IGNORE, TM.POSITION_TARGET_TYPEMASK_Y_IGNORE,
            TM.POSITION_TARGET_TYPEMASK_Z_IGNORE)
VEL_BITS = (TM.POSITION_TARGET_TYPEMASK_VX_IGNORE, TM.POSITION_TARGET_TYPEMASK_VY_IGNORE,
            TM.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
ACC_BITS = (TM.POSITION_TARGET_TYPEMASK_AX_IGNORE, TM.POSITION_TARGET_TYPEMASK_AY_IGNORE,
            TM.POSITION_TARGET_TYPEMASK_AZ_IGNORE)

# Streams a vehicle can send periodically or on request (MAVLink message ids).
STREAMABLE = (
    M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_SYS_STATUS,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, M.MAVLINK_MSG_ID_BATTERY_STATUS,
    M.MAVLINK_MSG_ID_GPS_RAW_INT, M.MAVLINK_MSG_ID_HOME_POSITION,
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, M.MAVLINK_MSG_ID_VFR_HUD,
)
ONESHOT_ONLY = (M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,)


def default_streams(position_rate: float, gcs: bool) -> Dict[int, float]:
    """Default stream rates in Hz (0 = off) for the API link (PX4 'onboard'
    mode) or the GCS link (PX4 'normal' mode, lower rates)."""
    pr = position_rate if not gcs else min(position_rate, 5.0)
    return {
        M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
        M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: pr,
        M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0 if gcs else 10.0,
        M.MAVLINK_MSG_ID_ATTITUDE: 5.0 if gcs else 10.0,
        M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
        M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
        M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
        M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
        M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
        M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 0.2,
        M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 0.0 if gcs else 5.0,
        M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 0.0,
        M.MAVLINK_MSG_ID_VFR_HUD: 1.0 if gcs else 0.0,
    }


def _nan_if(bits: int, mask: int, value: float) -> float:
    return math.nan if (mask & bits) else float(value)


class Vehicle:
    """One PX4-like vehicle: commander/navigator state machine + MAVLink.

    Parameters
    ----------
    fleet : the owning fleet (gives ``dyn`` dynamics, ``now()`` monotonic s,
        ``geodetic(i)`` -> (lat_deg, lon_deg, alt_m) of row i, ``ned_of(i, lat,
        lon, alt)``, ``reboot_duration``).
    index : row in fleet.dyn
    sysid : MAVLink system id (component id is always 1, MAV_COMP_ID_AUTOPILOT1)
    name : human name
    home : (lat_deg, lon_deg, alt_m AMSL) of the start point on the ground
    """

    compid = M.MAV_COMP_ID_AUTOPILOT1
    #: persona hooks (overridden by :class:`sim.ardupilot.ArduCopterVehicle`)
    autopilot_name = "px4"
    boot_mode = pm.HOLD
    sysid_param = "MAV_SYS_ID"
    capabilities = CAPABILITIES
    flight_sw_version = FLIGHT_SW_VERSION

    def __init__(self, fleet, index: int, sysid: int, name: str,
                 home: Tuple[float, float, float], faults: FaultSpec,
                 boot_delay: float, arm_delay: float, position_rate: float,
                 params: Optional[Dict[str, float]] = None):
        self.fleet = fleet
        self.dyn = fleet.dyn
        self.i = index
        self.sysid = sysid
        self.name = name
        self.home = tuple(float(x) for x in home)
        self.faults = faults
        self.boot_delay = boot_delay
        self.arm_delay = arm_delay
        self.position_rate = position_rate
        self.param_overrides = dict(params or {})
        self.links: List = []  # VehicleLink, set by the fleet
        self.stream_hz: List[Dict[int, float]] = []  # per link
        self.reboot_times = sorted(faults.reboot_at)
        self.boot(fleet.now())

    # ================================================================ lifecycle
    def boot(self, now: float) -> None:
        """(Re)start: disarmed, landed where it is, Hold mode, default params."""
        self.boot_time = now
        self.params = self._new_params()
        self.params.set(self.sysid_param, self.sysid)
        self._apply_limits()
        pos = self.dyn.pos[self.i].copy()
        pos[2] = 0.0
        self.dyn.reset_vehicle(self.i, pos, float(self.dyn.yaw[self.i]))
        self.mode = self.boot_mode
        self.armed = False
        self.arm_time = -1.0
        self.landed_since: Optional[float] = now
        self.takeoff_target: Optional[np.ndarray] = None
        self.rtl_phase = ""
        self._rtl_ret_d = 0.0
        self.failsafe = False
        self.last_sp_time = -math.inf
        self.offboard_sp = (NAN3, NAN3, NAN3, math.nan, math.nan)
        self.offboard_sp_mask = 0
        self.warned: set = set()
        self.rebooting_until = -1.0
        self.booted = False  # becomes True at the first heartbeat
        self._hold_here()

    def _new_params(self) -> ParamStore:
        """This persona's parameter store with the vehicle's overrides."""
        return ParamStore(self.param_overrides)

    def _apply_limits(self) -> None:
        """Copy the parameters that shape the dynamics into the fleet's arrays."""
        self.dyn.limits.set_from_params(self.i, self.params)

    @property
    def alive(self) -> bool:
        """False while booting (silent) or rebooting."""
        return self.booted

    def t_boot_ms(self) -> int:
        return int((self.fleet.now() - self.boot_time) * 1000.0) & 0xFFFFFFFF

    def healthy(self, now: float) -> bool:
        return now - self.boot_time >= self.arm_delay

    # ================================================================== output
    def send(self, msg) -> None:
        if not self.booted:
            return
        for link in self.links:
            link.send(msg)

    def statustext(self, severity: int, text: str) -> None:
        self.send(M.MAVLink_statustext_message(severity, text.encode("ascii", "replace")[:50], 0, 0))

    def ack(self, command: int, result: int, msg) -> None:
        self.send(M.MAVLink_command_ack_message(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    # ===================================================================== input
    def handle(self, msg, link) -> None:
        """Process one incoming message (already routed to this vehicle)."""
        if not self.booted:
            return
        t = msg.get_type()
        h = self._handlers.get(t)
        if h is not None:
            h(self, msg, link)

    def _targets_me(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.sysid) and tc in (0, self.compid)

    # ----------------------------------------------------------------- commands
    def _on_command_long(self, msg, link) -> None:
        if not self._targets_me(msg):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(msg.command, p, msg, is_int=False)

    def _on_command_int(self, msg, link) -> None:
        if not self._targets_me(msg):
            return
        # COMMAND_INT carries lat/lon as degE7 in x/y; 0 or INT32_MAX = unset (NaN)
        glob = msg.frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                             M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        unset = (0, INT32_MAX)
        if glob and msg.x in unset and msg.y in unset:
            x = y = math.nan
        elif glob:
            x, y = msg.x / 1e7, msg.y / 1e7
        else:
            x, y = float(msg.x), float(msg.y)
        z = msg.z
        if msg.frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            z = z + self.home[2]
        p = (msg.param1, msg.param2, msg.param3, msg.param4, x, y, z)
        self._command(msg.command, p, msg, is_int=True)

    def _command(self, cmd: int, p: Sequence[float], msg, is_int: bool) -> None:
        now = self.fleet.now()
        handler = self._commands.get(cmd)
        if handler is None:
            self.ack(cmd, M.MAV_RESULT_UNSUPPORTED, msg)
            return
        try:
            result, after = handler(self, p, now)
        except (ValueError, ArithmeticError, OverflowError):  # valid command, execution failed
            result, after = M.MAV_RESULT_FAILED, None
        self.ack(cmd, result, msg)
        if after is not None:
            after()

    def _cmd_arm_disarm(self, p, now):
        if p[0] == 1.0:
            return self._try_arm(now), None
        if p[0] == 0.0:
            force = int(round(p[1])) == FORCE_DISARM_MAGIC if math.isfinite(p[1]) else False
            if not self.armed:
                return M.MAV_RESULT_ACCEPTED, None
            if self.dyn.on_ground[self.i] or force:
                self._disarm("commanded")
                return M.MAV_RESULT_ACCEPTED, None
            self.statustext(M.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return M.MAV_RESULT_DENIED, None
        return M.MAV_RESULT_DENIED, None

    def _try_arm(self, now) -> int:
        if self.armed:
            return M.MAV_RESULT_ACCEPTED
        if self.faults.refuse_arm:
            self.statustext(M.MAV_SEVERITY_CRITICAL, "Arming denied: fault injected (refuse_arm)")
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        if not self.healthy(now):
            self.statustext(M.MAV_SEVERITY_CRITICAL, "Arming denied: system not ready, preflight checks pending")
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        if self.mode == pm.OFFBOARD and not self.offboard_available(now):
            self.statustext(M.MAV_SEVERITY_CRITICAL, "Arming denied: no offboard setpoints")
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        if self.mode in (pm.LAND, pm.RTL) and self.dyn.on_ground[self.i]:
            self.statustext(M.MAV_SEVERITY_CRITICAL, "Arming denied: not in a takeoff-capable mode")
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        self.armed = True
        self.dyn.armed[self.i] = True
        self.arm_time = now
        self.failsafe = False
        self.statustext(M.MAV_SEVERITY_INFO, "Armed by external command")
        self._apply_mode_setpoint(now)
        return M.MAV_RESULT_ACCEPTED

    def _disarm(self, why: str) -> None:
        self.armed = False
        self.dyn.armed[self.i] = False
        self.arm_time = -1.0
        self.statustext(M.MAV_SEVERITY_INFO, f"Disarmed ({why})")
        if self.mode in (pm.LAND, pm.RTL, pm.TAKEOFF):
            self.mode = pm.HOLD  # sim: back to Hold after an auto landing (see README)
        self._hold_here()

    def _cmd_takeoff(self, p, now):
        alt_amsl = p[6]
        rel = alt_amsl - self.home[2] if math.isfinite(alt_amsl) else self.params["MIS_TAKEOFF_ALT"]
        if rel <= 0.0:
            return M.MAV_RESULT_DENIED, None
        pos = self.dyn.pos[self.i]
        target = np.array([pos[0], pos[1], -rel])
        if math.isfinite(p[4]) and math.isfinite(p[5]):
            if not (-90.0 <= p[4] <= 90.0 and -180.0 <= p[5] <= 180.0):
                return M.MAV_RESULT_DENIED, None
            n, e, _ = self.fleet.ned_of(self.i, p[4], p[5], self.home[2])
            target[0], target[1] = n, e
        if self.mode == pm.TAKEOFF and self.takeoff_target is not None and \
                np.allclose(self.takeoff_target, target, atol=0.01):
            return M.MAV_RESULT_ACCEPTED, None  # duplicate: nothing changes
        self.takeoff_target = target
        self._set_mode(pm.TAKEOFF, now)
        return M.MAV_RESULT_ACCEPTED, None

    def _cmd_land(self, p, now):
        if self.mode != pm.LAND:
            self._set_mode(pm.LAND, now)
        return M.MAV_RESULT_ACCEPTED, None

    def _cmd_rtl(self, p, now):
        if self.mode != pm.RTL:
            self._set_mode(pm.RTL, now)
        return M.MAV_RESULT_ACCEPTED, None

    def _cmd_set_mode(self, p, now):
        base = int(p[0]) if math.isfinite(p[0]) else 0
        if not base & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return M.MAV_RESULT_DENIED, None
        main = int(p[1]) if math.isfinite(p[1]) else 0
        sub = int(p[2]) if math.isfinite(p[2]) else 0
        return self._request_mode(main, sub, now), None

    def _request_mode(self, main: int, sub: int, now: float) -> int:
        """Mode change request (DO_SET_MODE or SET_MODE); returns MAV_RESULT."""
        if main == pm.MAIN_AUTO:
            target = {pm.SUB_AUTO_LOITER: pm.HOLD, pm.SUB_AUTO_TAKEOFF: pm.TAKEOFF,
                      pm.SUB_AUTO_LAND: pm.LAND, pm.SUB_AUTO_RTL: pm.RTL}.get(sub)
            if sub == pm.SUB_AUTO_MISSION:
                self.statustext(M.MAV_SEVERITY_CRITICAL, "Mission mode not available: no mission (sim)")
                return M.MAV_RESULT_TEMPORARILY_REJECTED
            if target is None:
                return M.MAV_RESULT_DENIED
        elif main == pm.MAIN_POSCTL:
            target = pm.POSCTL
        elif main == pm.MAIN_OFFBOARD:
            target = pm.OFFBOARD
            # Measured on PX4 SITL: accepted while disarmed even without
            # setpoints (arming is then refused); armed needs a live stream.
            if self.armed and not self.offboard_available(now):
                self.statustext(M.MAV_SEVERITY_CRITICAL, "Switching to Offboard is currently not available")
                return M.MAV_RESULT_TEMPORARILY_REJECTED
        elif main in (pm.MAIN_MANUAL, pm.MAIN_ALTCTL, pm.MAIN_ACRO, pm.MAIN_STABILIZED,
                      pm.MAIN_RATTITUDE):
            self.statustext(M.MAV_SEVERITY_CRITICAL,
                            f"Switching to {pm.mode_name(main)} is currently not available: no RC")
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        else:
            return M.MAV_RESULT_DENIED
        if target == pm.TAKEOFF and (self.mode != pm.TAKEOFF or self.takeoff_target is None):
            pos = self.dyn.pos[self.i]
            self.takeoff_target = np.array([pos[0], pos[1], -self.params["MIS_TAKEOFF_ALT"]])
        if target != self.mode:
            self._set_mode(target, now)
        return M.MAV_RESULT_ACCEPTED

    def _cmd_request_message(self, p, now):
        msgid = int(p[0]) if math.isfinite(p[0]) else -1
        if msgid in STREAMABLE or msgid in ONESHOT_ONLY:
            return M.MAV_RESULT_ACCEPTED, (lambda: self.emit_to_all(msgid))
        return M.MAV_RESULT_UNSUPPORTED, None

    def _cmd_autopilot_caps(self, p, now):
        return M.MAV_RESULT_ACCEPTED, (lambda: self.emit_to_all(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))

    def _cmd_get_home(self, p, now):
        return M.MAV_RESULT_ACCEPTED, (lambda: self.emit_to_all(M.MAVLINK_MSG_ID_HOME_POSITION))

    def _cmd_set_message_interval(self, p, now):
        msgid = int(p[0]) if math.isfinite(p[0]) else -1
        if msgid not in STREAMABLE:
            return M.MAV_RESULT_UNSUPPORTED, None
        us = p[1]
        for k, link in enumerate(self.links):
            if us == 0 or not math.isfinite(us):
                hz = default_streams(self.position_rate, link.name == "gcs").get(msgid, 0.0)
            elif us < 0:
                hz = 0.0
            else:
                hz = min(1e6 / us, 200.0)
            self.stream_hz[k][msgid] = hz
            self.fleet.reschedule(self, k, msgid)
        return M.MAV_RESULT_ACCEPTED, None

    def _cmd_get_message_interval(self, p, now):
        msgid = int(p[0]) if math.isfinite(p[0]) else -1

        def reply():
            hz = self.stream_hz[0].get(msgid, 0.0) if self.stream_hz else 0.0
            self.send(M.MAVLink_message_interval_message(msgid, int(1e6 / hz) if hz > 0 else -1))
        return M.MAV_RESULT_ACCEPTED, reply

    def _cmd_reboot(self, p, now):
        if p[0] != 1.0:
            return M.MAV_RESULT_UNSUPPORTED, None
        if self.armed:
            return M.MAV_RESULT_DENIED, None
        return M.MAV_RESULT_ACCEPTED, (lambda: self.start_reboot(self.fleet.now()))

    def _cmd_reposition(self, p, now):
        """MAV_CMD_DO_REPOSITION: go to lat/lon/alt (AMSL) in Hold."""
        if not self.armed or self.dyn.on_ground[self.i]:
            return M.MAV_RESULT_TEMPORARILY_REJECTED, None
        cur = self.dyn.pos[self.i]
        lat, lon, alt = p[4], p[5], p[6]
        n, e, d = cur
        if math.isfinite(lat) and math.isfinite(lon):
            n, e, _ = self.fleet.ned_of(self.i, lat, lon, self.home[2])
        if math.isfinite(alt):
            d = -(alt - self.home[2])
        self.mode = pm.HOLD
        self.hold_target = np.array([n, e, d])
        self._apply_mode_setpoint(now)
        return M.MAV_RESULT_ACCEPTED, None

    # --------------------------------------------------------------- messages
    def _on_set_mode(self, msg, link) -> None:
        if msg.target_system not in (0, self.sysid):
            return
        mode = pm.decode_custom_mode(msg.custom_mode)
        result = M.MAV_RESULT_DENIED
        if msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = self._request_mode(mode.main, mode.sub, self.fleet.now())
        self.ack(M.MAV_CMD_DO_SET_MODE, result, msg)

    def _on_param_request_list(self, msg, link) -> None:
        if not self._targets_me(msg):
            return
        for k in range(len(self.params)):
            self._send_param(k)

    def _on_param_request_read(self, msg, link) -> None:
        if not self._targets_me(msg):
            return
        idx = msg.param_index if msg.param_index >= 0 else self.params.index(msg.param_id)
        if idx is not None and 0 <= idx < len(self.params):
            self._send_param(idx)

    def _on_param_set(self, msg, link) -> None:
        if not self._targets_me(msg):
            return
        idx = self.params.set_from_wire(msg.param_id, msg.param_value, msg.param_type)
        if idx is None:
            self.statustext(M.MAV_SEVERITY_WARNING, f"Param set rejected: {str(msg.param_id)[:16]}")
            return
        self._apply_limits()
        self._send_param(idx)

    def _send_param(self, k: int) -> None:
        name, value, ptype = self.params.wire(k)
        self.send(M.MAVLink_param_value_message(name.encode("ascii"), value, ptype, len(self.params), k))

    def _on_timesync(self, msg, link) -> None:
        if msg.tc1 == 0:
            self.send(M.MAVLink_timesync_message(time.monotonic_ns(), msg.ts1,
                                                 msg.get_srcSystem(), msg.get_srcComponent()))

    # ---------------------------------------------------------------- setpoints
    def offboard_available(self, now: float) -> bool:
        """True while setpoints stream (> 2 Hz: last one younger than 0.5 s,
        and younger than COM_OF_LOSS_T)."""
        age = now - self.last_sp_time
        return age < STREAM_ACTIVE_MAX_AGE and age <= self.params["COM_OF_LOSS_T"]

    def _on_set_position_target_local_ned(self, msg, link) -> None:
        ts, tc = msg.target_system, msg.target_component
        if (ts and ts != self.sysid) or (tc and tc != self.compid):
            return
        mask = msg.type_mask
        frame = msg.coordinate_frame
        if mask & TM.POSITION_TARGET_TYPEMASK_FORCE_SET:
            self._warn_once("force", "Offboard: force setpoints not supported, ignored")
            return
        nan = math.nan
        pos = (nan if mask & 1 else msg.x, nan if mask & 2 else msg.y, nan if mask & 4 else msg.z)
        vel = (nan if mask & 8 else msg.vx, nan if mask & 16 else msg.vy, nan if mask & 32 else msg.vz)
        acc = (nan if mask & 64 else msg.afx, nan if mask & 128 else msg.afy, nan if mask & 256 else msg.afz)
        yaw = nan if mask & TM.POSITION_TARGET_TYPEMASK_YAW_IGNORE else msg.yaw
        yawrate = nan if mask & TM.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE else msg.yaw_rate
        if frame == M.MAV_FRAME_LOCAL_NED:
            pass
        elif frame in (M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED):
            cur = self.dyn.pos[self.i]
            psi = float(self.dyn.yaw[self.i])
            c, s = math.cos(psi), math.sin(psi)

            def rot(v):  # body (forward, right, down) -> NED, yaw only
                return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])
            if frame == M.MAV_FRAME_LOCAL_OFFSET_NED:
                pos = tuple(cur[k] + pos[k] for k in range(3))
            elif frame == M.MAV_FRAME_BODY_OFFSET_NED:
                r = rot(pos)
                pos = tuple(cur[k] + r[k] for k in range(3))
            if frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED):
                vel = rot(vel)
                acc = rot(acc)
        else:
            self._warn_once(("frame", frame), f"Offboard: frame {frame} not supported, ignored")
            return
        self._accept_setpoint(pos, vel, acc, yaw, yawrate, mask, frame)

    def _on_set_position_target_global_int(self, msg, link) -> None:
        if not self._targets_me(msg):
            return
        mask = msg.type_mask
        frame = msg.coordinate_frame
        if mask & TM.POSITION_TARGET_TYPEMASK_FORCE_SET:
            self._warn_once("force", "Offboard: force setpoints not supported, ignored")
            return
        pos = NAN3
        if not all(mask & b for b in POS_BITS):
            if frame in (M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL):
                alt = msg.alt
            elif frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT):
                alt = msg.alt + self.home[2]
            else:
                self._warn_once(("frame", frame), f"Offboard: frame {frame} not supported, ignored")
                return
            n, e, d = self.fleet.ned_of(self.i, msg.lat_int / 1e7, msg.lon_int / 1e7, alt)
            pos = (_nan_if(POS_BITS[0], mask, n), _nan_if(POS_BITS[1], mask, e),
                   _nan_if(POS_BITS[2], mask, d))
        vel = tuple(_nan_if(b, mask, v) for b, v in zip(VEL_BITS, (msg.vx, msg.vy, msg.vz)))
        acc = tuple(_nan_if(b, mask, v) for b, v in zip(ACC_BITS, (msg.afx, msg.afy, msg.afz)))
        yaw = _nan_if(TM.POSITION_TARGET_TYPEMASK_YAW_IGNORE, mask, msg.yaw)
        yawrate = _nan_if(TM.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE, mask, msg.yaw_rate)
        self._accept_setpoint(pos, vel, acc, yaw, yawrate, mask, M.MAV_FRAME_LOCAL_NED)

    def _accept_setpoint(self, pos, vel, acc, yaw, yawrate, mask, frame) -> None:
        if (mask & 0x1FF) == 0x1FF:
            return  # no position/velocity/acceleration component: not a setpoint
        now = self.fleet.now()
        self.last_sp_time = now
        self.offboard_sp = (pos, vel, acc, yaw, yawrate)
        self.offboard_sp_mask = mask
        if self.mode == pm.OFFBOARD and self.armed:
            self.dyn.set_setpoint(self.i, pos, vel, acc, yaw, yawrate)

    def _warn_once(self, key, text: str) -> None:
        if key not in self.warned:
            self.warned.add(key)
            self.statustext(M.MAV_SEVERITY_WARNING, text)

    # ================================================================ commander
    def _set_mode(self, mode: pm.Px4Mode, now: float) -> None:
        self.mode = mode
        if mode == pm.RTL:
            self.rtl_phase = "climb"
            self._hold_here()
            self._set_mode_rtl_alt()
        if mode in (pm.HOLD, pm.POSCTL, pm.LAND):
            self._hold_here()
        self._apply_mode_setpoint(now)

    def _hold_here(self) -> None:
        """Hold at the braking point: where the vehicle stops from its current
        velocity v decelerating at MPC_ACC_HOR (horizontal, along v_h) and
        MPC_ACC_UP_MAX / MPC_ACC_DOWN_MAX (vertical): p + v |v| / (2 a)."""
        p = self.dyn.pos[self.i]
        v = self.dyn.vel[self.i] if self.armed else np.zeros(3)
        a_h = max(self.params["MPC_ACC_HOR"], 0.1)
        a_z = max(self.params["MPC_ACC_UP_MAX"] if v[2] > 0 else self.params["MPC_ACC_DOWN_MAX"], 0.1)
        vh = math.hypot(v[0], v[1])
        n = p[0] + v[0] * vh / (2.0 * a_h)
        e = p[1] + v[1] * vh / (2.0 * a_h)
        d = p[2] + v[2] * abs(v[2]) / (2.0 * a_z)
        self.hold_target = np.array([n, e, min(d, 0.0)])

    def _apply_mode_setpoint(self, now: float) -> None:
        """Write this mode's setpoint into the dynamics row."""
        d, i = self.dyn, self.i
        if not self.armed:
            d.clear_setpoint(i)
            return
        P = self.params
        if self.mode in (pm.HOLD, pm.POSCTL):
            d.set_setpoint(i, pos=self.hold_target)
        elif self.mode == pm.TAKEOFF:
            tgt = self.takeoff_target
            cur = d.pos[i]
            climb = P["MPC_TKO_SPEED"]
            dz = tgt[2] - cur[2]
            vz = max(-climb, min(climb, P["MPC_Z_P"] * dz))
            d.set_setpoint(i, pos=(tgt[0], tgt[1], math.nan), vel=(0.0, 0.0, vz))
        elif self.mode == pm.LAND:
            cur = d.pos[i]
            vz = P["MPC_LAND_SPEED"] if -cur[2] < P["MPC_LAND_ALT1"] else P["MPC_Z_VEL_MAX_DN"]
            d.set_setpoint(i, pos=(self.hold_target[0], self.hold_target[1], math.nan),
                           vel=(0.0, 0.0, vz))
        elif self.mode == pm.RTL:
            self._rtl_setpoint()
        elif self.mode == pm.OFFBOARD:
            pos, vel, acc, yaw, yawrate = self.offboard_sp
            d.set_setpoint(i, pos, vel, acc, yaw, yawrate)

    def _rtl_setpoint(self) -> None:
        d, i, P = self.dyn, self.i, self.params
        cur = d.pos[i]
        if self.rtl_phase == "climb":
            d.set_setpoint(i, pos=(self.hold_target[0], self.hold_target[1], self.rtl_ret_d))
        elif self.rtl_phase == "return":
            dist = math.hypot(cur[0], cur[1])
            cruise = P["MPC_XY_CRUISE"]
            if dist > 1e-6:
                sp = min(cruise, P["MPC_XY_P"] * dist)
                vel = (-cur[0] / dist * sp, -cur[1] / dist * sp, math.nan)
            else:
                vel = (0.0, 0.0, math.nan)
            d.set_setpoint(i, pos=(math.nan, math.nan, self.rtl_ret_d), vel=vel)
        else:  # descend / land at home
            vz = P["MPC_LAND_SPEED"] if -cur[2] < P["MPC_LAND_ALT1"] else P["MPC_Z_VEL_MAX_DN"]
            d.set_setpoint(i, pos=(0.0, 0.0, math.nan), vel=(0.0, 0.0, vz))

    def _lifecycle(self, now: float) -> bool:
        """Boot delay, reboot silence and injected reboots; True when the commander may run."""
        if not self.booted:
            if self.rebooting_until >= 0.0 and now < self.rebooting_until:
                return False
            if now - self.boot_time >= self.boot_delay:
                self.booted = True
                self.rebooting_until = -1.0
                self.fleet.start_streams(self, now)
            return False
        if self.reboot_times and self.fleet.elapsed() >= self.reboot_times[0]:
            self.reboot_times.pop(0)
            self.start_reboot(now)
            return False
        return True

    def update(self, now: float) -> None:
        """Commander/navigator step (called at the fleet's commander rate)."""
        if not self._lifecycle(now):
            return
        d, i, P = self.dyn, self.i, self.params
        on_ground = bool(d.on_ground[i])
        if not self.armed:
            return
        # ---- offboard loss failsafe
        if self.mode == pm.OFFBOARD and now - self.last_sp_time > P["COM_OF_LOSS_T"]:
            self._offboard_lost(now)
            return
        # ---- mode progress
        if self.mode == pm.TAKEOFF:
            if abs(d.pos[i, 2] - self.takeoff_target[2]) < TAKEOFF_DONE_TOL:
                self.hold_target = self.takeoff_target.copy()
                self.mode = pm.HOLD
                self.statustext(M.MAV_SEVERITY_INFO, "Takeoff complete, holding")
            self._apply_mode_setpoint(now)
        elif self.mode == pm.LAND:
            self._apply_mode_setpoint(now)
        elif self.mode == pm.RTL:
            self._rtl_progress(now)
        # ---- landing detection and auto disarm
        if on_ground:
            if self.landed_since is None:
                self.landed_since = now
            t_landed = now - self.landed_since
            if self.mode in (pm.LAND, pm.RTL) and t_landed >= P["COM_DISARM_LAND"] > 0:
                self.statustext(M.MAV_SEVERITY_INFO, "Landing detected")
                self._disarm("auto disarm after landing")
            elif self.mode not in (pm.TAKEOFF, pm.LAND, pm.RTL) and P["COM_DISARM_PRFLT"] > 0 and \
                    now - max(self.arm_time, self.landed_since) >= P["COM_DISARM_PRFLT"] and \
                    not (self.mode == pm.OFFBOARD and self._climb_commanded()):
                self._disarm("auto disarm: no takeoff")
        else:
            self.landed_since = None

    def _climb_commanded(self) -> bool:
        pos, vel, acc, _, _ = self.offboard_sp
        return (not math.isnan(pos[2]) and pos[2] < -0.1) or \
            (not math.isnan(vel[2]) and vel[2] < 0.0) or (not math.isnan(acc[2]) and acc[2] < 0.0)

    def _rtl_progress(self, now: float) -> None:
        d, i = self.dyn, self.i
        cur = d.pos[i]
        if self.rtl_phase == "climb":
            if abs(cur[2] - self.rtl_ret_d) < 0.5:
                self.rtl_phase = "return"
        elif self.rtl_phase == "return":
            if math.hypot(cur[0], cur[1]) < RTL_ARRIVE_TOL:
                self.rtl_phase = "land"
        self._apply_mode_setpoint(now)

    @property
    def rtl_ret_d(self) -> float:
        return self._rtl_ret_d

    def _set_mode_rtl_alt(self) -> None:
        self._rtl_ret_d = -max(self.params["RTL_RETURN_ALT"], -self.dyn.pos[self.i, 2])

    def _offboard_lost(self, now: float) -> None:
        act = int(self.params["COM_OBL_RC_ACT"])
        self.failsafe = True
        self.statustext(M.MAV_SEVERITY_CRITICAL, "Failsafe activated")
        if act == OBL_HOLD:
            self._set_mode(pm.HOLD, now)
        elif act == OBL_LAND:
            self._set_mode(pm.LAND, now)
        elif act in (OBL_TERMINATE, OBL_DISARM):
            self._disarm("failsafe")
            self.mode = pm.HOLD
        else:  # Return (3), and Position/Altitude/Manual without RC fall back to Return
            self._set_mode(pm.RTL, now)

    def start_reboot(self, now: float) -> None:
        """Go silent for fleet.reboot_duration, then boot again on the ground."""
        self.statustext(M.MAV_SEVERITY_CRITICAL, "Rebooting")
        for link in self.links:
            link.endpoint.flush()
        self.boot(now)
        self.boot_delay = 0.0
        for k, link in enumerate(self.links):  # message intervals back to defaults, as after a real reboot
            self.stream_hz[k] = default_streams(self.position_rate, link.name == "gcs")
        self.rebooting_until = now + self.fleet.reboot_duration
        self.boot_time = self.rebooting_until
        self.fleet.stop_streams(self)

    # ================================================================ telemetry
    def emit_to_all(self, msgid: int) -> None:
        for k in range(len(self.links)):
            self.emit(k, msgid)

    def emit(self, k: int, msgid: int) -> None:
        """Send stream ``msgid`` once on link ``k``."""
        if not self.booted:
            return
        link = self.links[k]
        if msgid == LPN_ID and link.fast:  # hot path: packed without a pymavlink object
            p, v = self._reported_local()
            link.send_bytes(fastpath.pack_local_position(link.mav, self.t_boot_ms(), p[0], p[1], p[2],
                                                         v[0], v[1], v[2]))
            return
        fn = self._emitters.get(msgid)
        if fn is None:
            return
        msg = fn(self)
        if msg is not None:
            link.send(msg)

    def heartbeat_msg(self):
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        main = self.mode.main
        if main == pm.MAIN_POSCTL:
            base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED | \
                M.MAV_MODE_FLAG_GUIDED_ENABLED
        else:  # AUTO.* and OFFBOARD
            base |= M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED | \
                M.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        status = M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY
        if self.failsafe and self.armed:
            status = M.MAV_STATE_CRITICAL
        return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base,
                                           self.mode.custom_mode, status, 3)

    def _reported_local(self):
        """Reported (pos, vel) NED with optional noise."""
        p = self.dyn.pos[self.i]
        v = self.dyn.vel[self.i]
        noise = self.fleet.noise_sigma
        if noise > 0.0:
            p = p + self.fleet.rng.normal(0.0, noise, 3)
        return p, v

    def local_position_msg(self):
        p, v = self._reported_local()
        return M.MAVLink_local_position_ned_message(self.t_boot_ms(), p[0], p[1], p[2], v[0], v[1], v[2])

    def global_position_msg(self):
        lat, lon, alt = self.fleet.geodetic(self.i)
        v = self.dyn.vel[self.i]
        rel = -self.dyn.pos[self.i, 2]
        hdg = int(round(math.degrees(float(self.dyn.yaw[self.i])) * 100.0)) % 36000
        return M.MAVLink_global_position_int_message(
            self.t_boot_ms(), int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000.0)),
            int(round(rel * 1000.0)), _i16(v[0] * 100), _i16(v[1] * 100), _i16(v[2] * 100), hdg)

    def attitude_msg(self):
        roll, pitch = self.fleet.attitude(self.i)
        return M.MAVLink_attitude_message(self.t_boot_ms(), roll, pitch, float(self.dyn.yaw[self.i]),
                                          0.0, 0.0, float(self.dyn.yawrate[self.i]))

    def attitude_quaternion_msg(self):
        roll, pitch = self.fleet.attitude(self.i)
        yaw = float(self.dyn.yaw[self.i])
        cr, sr = math.cos(roll / 2), math.sin(roll / 2)
        cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
        cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
        q = (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
             cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)
        return M.MAVLink_attitude_quaternion_message(self.t_boot_ms(), *q, 0.0, 0.0,
                                                     float(self.dyn.yawrate[self.i]), [0.0] * 4)

    def sys_status_msg(self):
        health = SENSORS | (M.MAV_SYS_STATUS_PREARM_CHECK if self._armable() else 0)
        present = SENSORS | M.MAV_SYS_STATUS_PREARM_CHECK
        return M.MAVLink_sys_status_message(present, present, health, 250, 16200, 500 if self.armed else 50,
                                            90, 0, 0, 0, 0, 0, 0, 0, 0, 0)

    def _armable(self) -> bool:
        return self.healthy(self.fleet.now()) and not self.faults.refuse_arm

    def extended_sys_state_msg(self):
        if self.dyn.on_ground[self.i] and not (self.armed and self.mode == pm.TAKEOFF):
            ls = M.MAV_LANDED_STATE_ON_GROUND
        elif self.mode == pm.TAKEOFF:
            ls = M.MAV_LANDED_STATE_TAKEOFF
        elif self.mode == pm.LAND or (self.mode == pm.RTL and self.rtl_phase == "land"):
            ls = M.MAV_LANDED_STATE_LANDING
        else:
            ls = M.MAV_LANDED_STATE_IN_AIR
        return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, ls)

    def battery_status_msg(self):
        cells = self._battery_cells()
        volts = [4050] * min(cells, 10) + [65535] * (10 - min(cells, 10))
        return M.MAVLink_battery_status_message(
            0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 2500, volts,
            500 if self.armed else 50, -1, -1, 90, 0, M.MAV_BATTERY_CHARGE_STATE_OK, [0] * 4, 0, 0)

    def _battery_cells(self) -> int:
        return int(self.params["BAT1_N_CELLS"])

    def gps_raw_msg(self):
        lat, lon, alt = self.fleet.geodetic(self.i)
        v = self.dyn.vel[self.i]
        gs = math.hypot(v[0], v[1])
        cog = int(round(math.degrees(math.atan2(v[1], v[0])) * 100.0)) % 36000 if gs > 0.1 else 65535
        return M.MAVLink_gps_raw_int_message(
            int(time.time() * 1e6), M.GPS_FIX_TYPE_3D_FIX, int(round(lat * 1e7)), int(round(lon * 1e7)),
            int(round(alt * 1000.0)), 80, 120, min(int(gs * 100), 65534), cog, 14,
            int(round(alt * 1000.0)), 500, 800, 100, 0, 0)

    def home_position_msg(self):
        lat, lon, alt = self.home
        return M.MAVLink_home_position_message(int(round(lat * 1e7)), int(round(lon * 1e7)),
                                               int(round(alt * 1000.0)), 0.0, 0.0, 0.0,
                                               [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(time.time() * 1e6))

    def gps_global_origin_msg(self):
        lat, lon, alt = self.home
        return M.MAVLink_gps_global_origin_message(int(round(lat * 1e7)), int(round(lon * 1e7)),
                                                   int(round(alt * 1000.0)), int(time.time() * 1e6))

    def position_target_msg(self):
        d, i = self.dyn, self.i
        vals = list(d.sp_pos[i]) + list(d.sp_vel[i]) + list(d.sp_acc[i])
        mask = 0
        for b, v in zip(POS_BITS + VEL_BITS + ACC_BITS, vals):
            if math.isnan(v):
                mask |= b
        yaw, yr = float(d.sp_yaw[i]), float(d.sp_yawrate[i])
        if math.isnan(yaw):
            mask |= TM.POSITION_TARGET_TYPEMASK_YAW_IGNORE
        if math.isnan(yr):
            mask |= TM.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
        z = [0.0 if math.isnan(v) else float(v) for v in vals]
        return M.MAVLink_position_target_local_ned_message(
            self.t_boot_ms(), M.MAV_FRAME_LOCAL_NED, mask, *z,
            0.0 if math.isnan(yaw) else yaw, 0.0 if math.isnan(yr) else yr)

    def vfr_hud_msg(self):
        v = self.dyn.vel[self.i]
        gs = math.hypot(v[0], v[1])
        hdg = int(math.degrees(float(self.dyn.yaw[self.i]))) % 360
        return M.MAVLink_vfr_hud_message(gs, gs, hdg, 50 if self.armed else 0,
                                         self.home[2] - self.dyn.pos[self.i, 2], -v[2])

    def autopilot_version_msg(self):
        uid = 0x5349_4D00_0000_0000 | self.sysid
        return M.MAVLink_autopilot_version_message(
            self.capabilities, self.flight_sw_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid, [0] * 18)

    _emitters = {
        M.MAVLINK_MSG_ID_HEARTBEAT: heartbeat_msg,
        M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position_msg,
        M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position_msg,
        M.MAVLINK_MSG_ID_ATTITUDE: attitude_msg,
        M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: attitude_quaternion_msg,
        M.MAVLINK_MSG_ID_SYS_STATUS: sys_status_msg,
        M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: extended_sys_state_msg,
        M.MAVLINK_MSG_ID_BATTERY_STATUS: battery_status_msg,
        M.MAVLINK_MSG_ID_GPS_RAW_INT: gps_raw_msg,
        M.MAVLINK_MSG_ID_HOME_POSITION: home_position_msg,
        M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: gps_global_origin_msg,
        M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: position_target_msg,
        M.MAVLINK_MSG_ID_VFR_HUD: vfr_hud_msg,
        M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: autopilot_version_msg,
    }

    _handlers: Dict[str, Callable] = {
        "COMMAND_LONG": _on_command_long,
        "COMMAND_INT": _on_command_int,
        "SET_MODE": _on_set_mode,
        "PARAM_REQUEST_LIST": _on_param_request_list,
        "PARAM_REQUEST_READ": _on_param_request_read,
        "PARAM_SET": _on_param_set,
        "SET_POSITION_TARGET_LOCAL_NED": _on_set_position_target_local_ned,
        "SET_POSITION_TARGET_GLOBAL_INT": _on_set_position_target_global_int,
        "TIMESYNC": _on_timesync,
    }

    _commands = {
        M.MAV_CMD_COMPONENT_ARM_DISARM: _cmd_arm_disarm,
        M.MAV_CMD_NAV_TAKEOFF: _cmd_takeoff,
        M.MAV_CMD_NAV_LAND: _cmd_land,
        M.MAV_CMD_NAV_RETURN_TO_LAUNCH: _cmd_rtl,
        M.MAV_CMD_DO_SET_MODE: _cmd_set_mode,
        M.MAV_CMD_REQUEST_MESSAGE: _cmd_request_message,
        M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _cmd_autopilot_caps,
        M.MAV_CMD_GET_HOME_POSITION: _cmd_get_home,
        M.MAV_CMD_SET_MESSAGE_INTERVAL: _cmd_set_message_interval,
        M.MAV_CMD_GET_MESSAGE_INTERVAL: _cmd_get_message_interval,
        M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: _cmd_reboot,
        M.MAV_CMD_DO_REPOSITION: _cmd_reposition,
    }


def _i16(x: float) -> int:
    return max(-32768, min(32767, int(round(x))))
