"""What the bridge knows about one vehicle, updated from its telemetry.

Times are ``time.monotonic()`` seconds; positions/velocities are the vehicle's own local NED
(m, m/s) as received, converted to the mission frame by :meth:`Vehicle.mission_state` once the
vehicle's origin is known (GPS_GLOBAL_ORIGIN, or estimated from GLOBAL_POSITION_INT minus
LOCAL_POSITION_NED taken together).
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np
import pymap3d
from pymavlink.dialects.v20 import common as mavlink

from gcs.bridge.geodesy import LocalFrame, MissionFrame
from gcs.mavlink.modes import Autopilot, autopilot_of

M = mavlink

# the telemetry Vehicle.handle reads; links decode only these (the rest is logged raw: a PX4
# onboard link streams a dozen other messages the bridge has no use for)
HANDLED = frozenset({
    M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_GPS_RAW_INT,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, M.MAVLINK_MSG_ID_STATUSTEXT, M.MAVLINK_MSG_ID_COMMAND_ACK,
})


class Vehicle:
    """One vehicle: its spec (agent name, role, sysid), link, latest telemetry and status."""

    def __init__(self, spec, link, url: str, frame: MissionFrame):
        self.spec = spec
        self.name, self.role, self.index = spec.agent, spec.role, spec.index
        self.sysid, self.compid = spec.sysid, spec.compid
        self.link, self.url, self.mframe = link, url, frame
        self.hb_time = None            # monotonic s of the last HEARTBEAT
        self.autopilot: Autopilot | None = None
        self.autopilot_raw = None
        self.base_mode = 0
        self.custom_mode = 0
        self.system_status = 0
        self.armed = False
        self.battery = None            # %
        self.voltage = None            # V
        self.prearm_present = False
        self.prearm_ok = None
        self.gps_fix = None
        self.sats = None
        self.local_t = None            # monotonic s of the last LOCAL_POSITION_NED
        self.local_p = np.zeros(3)
        self.local_v = np.zeros(3)
        self.n_local = 0
        self.global_t = None
        self.global_pos = None         # (lat, lon, alt AMSL)
        self.origin = None             # (lat, lon, alt) of the local frame
        self.origin_source = None
        self.frame: LocalFrame | None = None
        self.landed_state = M.MAV_LANDED_STATE_UNDEFINED
        self.statustexts: deque = deque(maxlen=8)
        self.acks: dict[int, list] = {}            # command -> list of asyncio futures
        # bridge-side state
        self.last_acc = np.zeros(3)    # mission-frame acceleration last commanded (m/s^2)
        self.sp_kind = None            # None | 'hold' | 'formation' | 'leader'
        self.hold_target = None        # (3,) mission NED m
        self.failsafe = None           # reason text once failsafed
        self.held = None               # reason text once held
        self.last_sp_sent = None       # monotonic s
        self.max_sp_gap = 0.0          # s, while in offboard
        self.sp_gaps_over = 0          # gaps > 0.1 s while in offboard
        self.clipped = 0
        self.sp_sent = 0

    # ------------------------------------------------------------------ input
    def handle(self, m, now: float) -> None:
        t = m.get_type()
        if t == "HEARTBEAT":
            if m.get_srcComponent() != self.compid and self.hb_time is not None:
                return
            if m.type in (M.MAV_TYPE_GCS, M.MAV_TYPE_ONBOARD_CONTROLLER):
                return
            self.hb_time = now
            self.autopilot_raw = m.autopilot
            self.autopilot = autopilot_of(m.autopilot)
            self.base_mode, self.custom_mode, self.system_status = m.base_mode, m.custom_mode, m.system_status
            self.armed = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        elif t == "LOCAL_POSITION_NED":
            self.local_t = now
            self.local_p = np.array([m.x, m.y, m.z], dtype=float)
            self.local_v = np.array([m.vx, m.vy, m.vz], dtype=float)
            self.n_local += 1
            if self.frame is None and self.global_pos is not None and now - self.global_t < 0.2:
                self._estimate_origin()
        elif t == "GLOBAL_POSITION_INT":
            self.global_t = now
            self.global_pos = (m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3)
        elif t == "GPS_GLOBAL_ORIGIN":
            self._set_origin((m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3), "GPS_GLOBAL_ORIGIN")
        elif t == "SYS_STATUS":
            self.battery = m.battery_remaining if m.battery_remaining >= 0 else None
            self.voltage = m.voltage_battery / 1000.0 if m.voltage_battery != 65535 else None
            bit = M.MAV_SYS_STATUS_PREARM_CHECK
            self.prearm_present = bool(m.onboard_control_sensors_present & bit)
            if self.prearm_present:
                self.prearm_ok = bool(m.onboard_control_sensors_health & bit)
        elif t == "GPS_RAW_INT":
            self.gps_fix, self.sats = m.fix_type, m.satellites_visible
        elif t == "EXTENDED_SYS_STATE":
            self.landed_state = m.landed_state
        elif t == "STATUSTEXT":
            self.statustexts.append((now, m.severity, _text(m.text)))
        elif t == "COMMAND_ACK":
            for fut in self.acks.pop(m.command, []):
                if not fut.done():
                    fut.set_result(m.result)

    def _set_origin(self, origin, source: str) -> None:
        if self.origin_source == "GPS_GLOBAL_ORIGIN" and source != "GPS_GLOBAL_ORIGIN":
            return
        if self.origin is not None and np.allclose(origin, self.origin, atol=1e-9) and self.origin_source == source:
            return
        self.origin, self.origin_source = origin, source
        self.frame = self.mframe.local_frame(*origin)

    def _estimate_origin(self) -> None:
        lat, lon, alt = self.global_pos
        olat, olon, oalt = pymap3d.ned2geodetic(-self.local_p[0], -self.local_p[1], -self.local_p[2], lat, lon, alt)
        self._set_origin((float(olat), float(olon), float(oalt)), "GLOBAL_POSITION_INT - LOCAL_POSITION_NED")

    # ------------------------------------------------------------------ state
    @property
    def ready(self) -> bool:
        return self.hb_time is not None and self.local_t is not None and self.frame is not None

    def mission_pos_vel(self) -> tuple[np.ndarray, np.ndarray]:
        """Latest (position (3,) m, velocity (3,) m/s) in the mission NED frame."""
        return self.frame.to_mission(self.local_p), self.frame.vec_to_mission(self.local_v)

    def age(self, now: float) -> float:
        """s since the last LOCAL_POSITION_NED (inf if none)."""
        return math.inf if self.local_t is None else now - self.local_t

    def in_offboard(self) -> bool:
        return self.autopilot is not None and self.autopilot.is_mode(self.custom_mode, "offboard")

    @property
    def mode_name(self) -> str:
        return self.autopilot.mode_name(self.custom_mode) if self.autopilot else "-"

    def last_text(self, since: float = 0.0) -> str:
        texts = [t for (ts, sev, t) in self.statustexts if ts >= since]
        return texts[-1] if texts else ""

    def label(self) -> str:
        return f"{self.name} (sysid {self.sysid}, {self.url})"

    def landed(self) -> bool:
        return (not self.armed) or self.landed_state == M.MAV_LANDED_STATE_ON_GROUND


def _text(t) -> str:
    if isinstance(t, (bytes, bytearray)):
        t = t.decode("ascii", "replace")
    return str(t).rstrip("\x00").strip()


def result_name(result: int | None) -> str:
    if result is None:
        return "no COMMAND_ACK"
    e = M.enums["MAV_RESULT"].get(result)
    return e.name.replace("MAV_RESULT_", "") if e else str(result)
