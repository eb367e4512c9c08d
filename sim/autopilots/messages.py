"""The MAVLink messages a simulated vehicle sends: one builder a message, and the table of telemetry
streams (:data:`STREAMS`, message id -> builder).

A builder reads one persona (:class:`sim.autopilots.base.Persona`): its row of the fleet's
dynamics (local NED m, m/s, m/s^2; yaw rad, relative to its home on the ground), its geodetic
position (WGS-84 deg, m AMSL, from the fleet) and the few persona hooks that differ between
autopilots (``heartbeat_state``, ``landed_state``, ``battery_cells``, ``armable``).
Messages are built by field NAME (:func:`build`): a field a newer dialect adds (a MAVLink 2
extension) is sent as zero instead of breaking the constructor's arity.
"""
from __future__ import annotations

import math
import time
from typing import Callable, Dict, List, Tuple

from pymavlink.dialects.v20 import common as mavlink

__all__ = ["build", "STREAMS", "ONESHOT", "default_stream_rates", "statustext", "command_ack", "param_value",
           "timesync", "message_interval", "local_position_ned"]

MAVLINK_PROTOCOL_VERSION = 3        # HEARTBEAT.mavlink_version as every MAVLink 2 autopilot sends it
LOAD_PERMILLE = 250                 # SYS_STATUS.load, 0.1 % units: 25 %
BATTERY_MV = 16_200                 # mV, a 4S pack (SYS_STATUS.voltage_battery)
CELL_MV = 4_050                     # mV a cell (BATTERY_STATUS.voltages)
CURRENT_CA_ARMED, CURRENT_CA_IDLE = 500, 50    # cA: 5 A armed, 0.5 A disarmed
BATTERY_REMAINING_PCT = 90
BATTERY_TEMPERATURE_CDEG = 2500     # cdegC
UNKNOWN_I32 = -1                    # BATTERY_STATUS current_consumed / energy_consumed: not known
VOLTAGE_UNUSED = 2**16 - 1          # BATTERY_STATUS.voltages: cell not present (UINT16_MAX)
GPS_EPH_CM, GPS_EPV_CM, GPS_SATELLITES = 80, 120, 14
GPS_H_ACC_MM, GPS_V_ACC_MM, GPS_VEL_ACC_MM_S = 500, 800, 100
COG_UNKNOWN = 2**16 - 1             # GPS_RAW_INT.cog unknown (UINT16_MAX)
GS_FOR_COG = 0.1                    # m/s: course over ground reported above this ground speed
THROTTLE_PCT_ARMED = 50
UID_PREFIX = 0x5349_4D00_0000_0000  # AUTOPILOT_VERSION.uid = "SIM\0" + sysid

# Sensors reported present/enabled/healthy in SYS_STATUS (MAVSDK derives health from these).
SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL |
           mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE |
           mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL |
           mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION |
           mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL |
           mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS |
           mavlink.MAV_SYS_STATUS_SENSOR_BATTERY)

_IGNORE_BITS = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE, mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE,
                mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE, mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE,
                mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE, mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE,
                mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE, mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE,
                mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE)

_TEMPLATES: Dict[type, Tuple[List, Dict[str, int]]] = {}


def build(cls, **values):
    """A pymavlink message of class ``cls`` from field values by name; fields not given are zero
    (empty for strings, zeros for arrays)."""
    tpl = _TEMPLATES.get(cls)
    if tpl is None:
        defaults = []
        for name, ftype in zip(cls.fieldnames, cls.fieldtypes):
            n = cls.array_lengths[cls.ordered_fieldnames.index(name)]
            defaults.append(b"" if ftype == "char" else ([0] * n if n else 0))
        tpl = _TEMPLATES[cls] = (defaults, {name: k for k, name in enumerate(cls.fieldnames)})
    args = list(tpl[0])
    index = tpl[1]
    for name, value in values.items():
        args[index[name]] = value
    return cls(*args)


def _i16(x: float) -> int:
    return max(-2**15, min(2**15 - 1, int(round(x))))


def _e7(deg: float) -> int:
    return int(round(deg * 1e7))


def _mm(m: float) -> int:
    return int(round(m * 1000.0))


# ------------------------------------------------------------------- replies and events
def statustext(severity: int, text: str, text_id: int = 0, chunk_seq: int = 0):
    """STATUSTEXT (one chunk of at most 50 characters; MAVLink 2 ``id`` and ``chunk_seq`` for the
    chunks of a longer text, :func:`statustext_chunks`)."""
    return build(mavlink.MAVLink_statustext_message, severity=severity,
                 text=text.encode("ascii", "replace")[:STATUSTEXT_LEN], id=text_id, chunk_seq=chunk_seq)


STATUSTEXT_LEN = 50     # characters in STATUSTEXT.text


def statustext_chunks(severity: int, text: str, text_id: int):
    """The STATUSTEXTs of one text as PX4 sends a long one (mavlink_messages STATUSTEXT stream): a
    text of at most 50 characters is one message with id 0; a longer one is split into 50-character
    chunks sharing ``text_id`` (nonzero), chunk_seq 0, 1, ... (the last chunk is shorter than 50
    characters, or empty)."""
    if len(text) < STATUSTEXT_LEN:
        return [statustext(severity, text)]
    parts = [text[k:k + STATUSTEXT_LEN] for k in range(0, len(text), STATUSTEXT_LEN)]
    if len(parts[-1]) == STATUSTEXT_LEN:
        parts.append("")
    return [statustext(severity, p, text_id, n) for n, p in enumerate(parts)]


def command_ack(command: int, result: int, target_system: int, target_component: int):
    return build(mavlink.MAVLink_command_ack_message, command=command, result=result,
                 target_system=target_system, target_component=target_component)


def param_value(name: str, value: float, ptype: int, count: int, index: int):
    return build(mavlink.MAVLink_param_value_message, param_id=name.encode("ascii"), param_value=value,
                 param_type=ptype, param_count=count, param_index=index)


def timesync(tc1_ns: int, ts1_ns: int, target_system: int, target_component: int):
    """TIMESYNC reply: tc1 = our clock (ns), ts1 = the request's ts1 echoed (and, in dialects
    that have them, the requester as target)."""
    fields = dict(tc1=tc1_ns, ts1=ts1_ns)
    if "target_system" in mavlink.MAVLink_timesync_message.fieldnames:
        fields.update(target_system=target_system, target_component=target_component)
    return build(mavlink.MAVLink_timesync_message, **fields)


def timesync_request(v):
    """TIMESYNC request (tc1 = 0, ts1 = the vehicle's clock in ns), as PX4 streams it (10 Hz)."""
    ts1 = int((v.fleet.now() - v.boot_time) * 1e9)
    return build(mavlink.MAVLink_timesync_message, tc1=0, ts1=ts1)


def message_interval(msgid: int, interval_us: int):
    return build(mavlink.MAVLink_message_interval_message, message_id=msgid, interval_us=interval_us)


def local_position_ned(t_boot_ms: int, pos, vel):
    """LOCAL_POSITION_NED: pos (3,) m and vel (3,) m/s NED."""
    return build(mavlink.MAVLink_local_position_ned_message, time_boot_ms=t_boot_ms,
                 x=pos[0], y=pos[1], z=pos[2], vx=vel[0], vy=vel[1], vz=vel[2])


# ------------------------------------------------------------------- telemetry streams
def heartbeat(v):
    base_mode, custom_mode, system_status = v.heartbeat_state()
    return build(mavlink.MAVLink_heartbeat_message, type=mavlink.MAV_TYPE_QUADROTOR, autopilot=v.MAV_AUTOPILOT,
                 base_mode=base_mode, custom_mode=custom_mode, system_status=system_status,
                 mavlink_version=MAVLINK_PROTOCOL_VERSION)


def local_position(v):
    p, vel = v.reported_local()
    return local_position_ned(v.t_boot_ms(), p, vel)


def global_position_int(v):
    lat, lon, alt = v.fleet.geodetic(v.i)
    vel = v.dyn.vel_est[v.i]
    hdg = int(round(math.degrees(float(v.dyn.yaw[v.i])) * 100.0)) % 36000
    return build(mavlink.MAVLink_global_position_int_message, time_boot_ms=v.t_boot_ms(), lat=_e7(lat),
                 lon=_e7(lon), alt=_mm(alt), relative_alt=_mm(-v.dyn.pos[v.i, 2]), vx=_i16(vel[0] * 100),
                 vy=_i16(vel[1] * 100), vz=_i16(vel[2] * 100), hdg=hdg)


def attitude(v):
    roll, pitch = v.fleet.attitude(v.i)
    return build(mavlink.MAVLink_attitude_message, time_boot_ms=v.t_boot_ms(), roll=roll, pitch=pitch,
                 yaw=float(v.dyn.yaw[v.i]), yawspeed=float(v.dyn.yawrate[v.i]))


def attitude_quaternion(v):
    roll, pitch = v.fleet.attitude(v.i)
    yaw = float(v.dyn.yaw[v.i])
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return build(mavlink.MAVLink_attitude_quaternion_message, time_boot_ms=v.t_boot_ms(),
                 q1=cr * cp * cy + sr * sp * sy, q2=sr * cp * cy - cr * sp * sy,
                 q3=cr * sp * cy + sr * cp * sy, q4=cr * cp * sy - sr * sp * cy,
                 yawspeed=float(v.dyn.yawrate[v.i]), repr_offset_q=[0.0] * 4)


def sys_status(v):
    present = SENSORS | mavlink.MAV_SYS_STATUS_PREARM_CHECK
    health = SENSORS | (mavlink.MAV_SYS_STATUS_PREARM_CHECK if v.armable() else 0)
    return build(mavlink.MAVLink_sys_status_message, onboard_control_sensors_present=present,
                 onboard_control_sensors_enabled=present, onboard_control_sensors_health=health,
                 load=LOAD_PERMILLE, voltage_battery=BATTERY_MV,
                 current_battery=CURRENT_CA_ARMED if v.armed else CURRENT_CA_IDLE,
                 battery_remaining=BATTERY_REMAINING_PCT)


def extended_sys_state(v):
    return build(mavlink.MAVLink_extended_sys_state_message, vtol_state=mavlink.MAV_VTOL_STATE_UNDEFINED,
                 landed_state=v.landed_state())


def battery_status(v):
    cells = min(v.battery_cells(), 10)
    return build(mavlink.MAVLink_battery_status_message, id=0, battery_function=mavlink.MAV_BATTERY_FUNCTION_ALL,
                 type=mavlink.MAV_BATTERY_TYPE_LIPO, temperature=BATTERY_TEMPERATURE_CDEG,
                 voltages=[CELL_MV] * cells + [VOLTAGE_UNUSED] * (10 - cells),
                 current_battery=CURRENT_CA_ARMED if v.armed else CURRENT_CA_IDLE,
                 current_consumed=UNKNOWN_I32, energy_consumed=UNKNOWN_I32, battery_remaining=BATTERY_REMAINING_PCT,
                 charge_state=mavlink.MAV_BATTERY_CHARGE_STATE_OK, voltages_ext=[0] * 4)


def gps_raw_int(v):
    lat, lon, alt = v.fleet.geodetic(v.i)
    vel = v.dyn.vel_est[v.i]
    gs = math.hypot(vel[0], vel[1])
    cog = int(round(math.degrees(math.atan2(vel[1], vel[0])) * 100.0)) % 36000 if gs > GS_FOR_COG else COG_UNKNOWN
    return build(mavlink.MAVLink_gps_raw_int_message, time_usec=int(time.time() * 1e6),
                 fix_type=mavlink.GPS_FIX_TYPE_3D_FIX, lat=_e7(lat), lon=_e7(lon), alt=_mm(alt),
                 eph=GPS_EPH_CM, epv=GPS_EPV_CM, vel=min(int(gs * 100), COG_UNKNOWN - 1), cog=cog,
                 satellites_visible=GPS_SATELLITES, alt_ellipsoid=_mm(alt), h_acc=GPS_H_ACC_MM,
                 v_acc=GPS_V_ACC_MM, vel_acc=GPS_VEL_ACC_MM_S)


def home_position(v):
    lat, lon, alt = v.home
    return build(mavlink.MAVLink_home_position_message, latitude=_e7(lat), longitude=_e7(lon), altitude=_mm(alt),
                 q=[1.0, 0.0, 0.0, 0.0], time_usec=int(time.time() * 1e6))


def gps_global_origin(v):
    lat, lon, alt = v.home
    return build(mavlink.MAVLink_gps_global_origin_message, latitude=_e7(lat), longitude=_e7(lon),
                 altitude=_mm(alt), time_usec=int(time.time() * 1e6))


def position_target_local_ned(v):
    """The setpoint the vehicle flies (its dynamics row): NaN components are reported ignored."""
    d, i = v.dyn, v.i
    vals = list(d.sp_pos[i]) + list(d.sp_vel[i]) + list(d.sp_acc[i])
    mask = 0
    for bit, x in zip(_IGNORE_BITS, vals):
        if math.isnan(x):
            mask |= bit
    yaw, rate = float(d.sp_yaw[i]), float(d.sp_yawrate[i])
    if math.isnan(yaw):
        mask |= mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    if math.isnan(rate):
        mask |= mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    z = [0.0 if math.isnan(x) else float(x) for x in vals]
    return build(mavlink.MAVLink_position_target_local_ned_message, time_boot_ms=v.t_boot_ms(),
                 coordinate_frame=mavlink.MAV_FRAME_LOCAL_NED, type_mask=mask, x=z[0], y=z[1], z=z[2],
                 vx=z[3], vy=z[4], vz=z[5], afx=z[6], afy=z[7], afz=z[8],
                 yaw=0.0 if math.isnan(yaw) else yaw, yaw_rate=0.0 if math.isnan(rate) else rate)


def vfr_hud(v):
    vel = v.dyn.vel_est[v.i]
    gs = math.hypot(vel[0], vel[1])
    return build(mavlink.MAVLink_vfr_hud_message, airspeed=gs, groundspeed=gs,
                 heading=int(math.degrees(float(v.dyn.yaw[v.i]))) % 360,
                 throttle=THROTTLE_PCT_ARMED if v.armed else 0, alt=v.home[2] - v.dyn.pos[v.i, 2], climb=-vel[2])


def autopilot_version(v):
    return build(mavlink.MAVLink_autopilot_version_message, capabilities=v.CAPABILITIES,
                 flight_sw_version=v.FLIGHT_SW_VERSION, flight_custom_version=[0] * 8,
                 middleware_custom_version=[0] * 8, os_custom_version=[0] * 8, uid=UID_PREFIX | v.sysid,
                 uid2=[0] * 18)


#: telemetry a vehicle streams or sends on request: message id -> builder(persona)
STREAMS: Dict[int, Callable] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: heartbeat,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position_int,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: attitude,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: attitude_quaternion,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: sys_status,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: extended_sys_state,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: battery_status,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: gps_raw_int,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: home_position,
    mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: gps_global_origin,
    mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: position_target_local_ned,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: vfr_hud,
    mavlink.MAVLINK_MSG_ID_TIMESYNC: timesync_request,
}
#: sent on request only (MAV_CMD_REQUEST_MESSAGE), never streamed
ONESHOT: Dict[int, Callable] = {mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: autopilot_version}

GCS_POSITION_RATE_MAX_HZ = 5.0


def px4_stream_rates(position_rate_hz: float, gcs: bool) -> Dict[int, float]:
    """PX4's default stream rates in Hz (0 = off), as measured on PX4 SIH (mavlink_main.cpp's
    configure_streams): the API link is PX4's 'onboard' mode (LOCAL_POSITION_NED at the fleet's
    position rate, 30 Hz by default), the GCS link its 'normal' mode. GPS_GLOBAL_ORIGIN is not
    streamed: PX4 sends it once, when the origin is set, and on request."""
    if gcs:
        return {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: min(position_rate_hz, GCS_POSITION_RATE_MAX_HZ),
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
            mavlink.MAVLINK_MSG_ID_ATTITUDE: 15.0,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
            mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
            mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
            mavlink.MAVLINK_MSG_ID_VFR_HUD: 4.0,
            mavlink.MAVLINK_MSG_ID_TIMESYNC: 10.0,
        }
    return {
        mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: position_rate_hz,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
        mavlink.MAVLINK_MSG_ID_ATTITUDE: 100.0,
        mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
        mavlink.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
        mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
        mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 8.0,
        mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
        mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 10.0,
        mavlink.MAVLINK_MSG_ID_VFR_HUD: 10.0,
        mavlink.MAVLINK_MSG_ID_TIMESYNC: 10.0,
    }


def default_stream_rates(position_rate_hz: float, gcs: bool) -> Dict[int, float]:
    """Default stream rates in Hz (0 = off) for the API link (PX4 'onboard' mode) or the GCS link
    (PX4 'normal' mode, lower rates)."""
    pr = min(position_rate_hz, GCS_POSITION_RATE_MAX_HZ) if gcs else position_rate_hz
    return {
        mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: pr,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0 if gcs else 10.0,
        mavlink.MAVLINK_MSG_ID_ATTITUDE: 5.0 if gcs else 10.0,
        mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
        mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
        mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
        mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
        mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 0.2,
        mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 0.0 if gcs else 5.0,
        mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 0.0,
        mavlink.MAVLINK_MSG_ID_VFR_HUD: 1.0 if gcs else 0.0,
    }
