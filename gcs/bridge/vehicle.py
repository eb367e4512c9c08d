"""What the bridge knows about one vehicle, updated from its telemetry, and what it tells it.

Times are ``time.monotonic()`` seconds; positions and velocities as received are the vehicle's
own local NED (m, m/s), converted to the mission frame through :attr:`Vehicle.frame` once the
vehicle's origin is known (GPS_GLOBAL_ORIGIN, or estimated from GLOBAL_POSITION_INT minus
LOCAL_POSITION_NED taken together). Messages are dispatched by type (:data:`HANDLERS`); the
links decode only the types in :data:`HANDLED`.
"""
from __future__ import annotations

import enum
import math
from collections import deque

import numpy as np
import pymap3d
from pymavlink.dialects.v20 import common as mavlink

from gcs.bridge.geodesy import LocalFrame, MissionFrame
from gcs.mavlink.modes import Autopilot, autopilot_of
from gcs.mavlink.statustext import StatusTextAssembler
from gcs.mavlink.validate import problem

__all__ = ["Vehicle", "SetpointKind", "HANDLED", "result_name"]

ORIGIN_MOVE_M = 0.05        # a GPS_GLOBAL_ORIGIN this far from the learned one is a change of frame


class SetpointKind(str, enum.Enum):
    """What the bridge streams to a vehicle (None: nothing, the vehicle is not in offboard)."""

    HOLD = "hold"              # position: where it was told to hold
    FORMATION = "formation"    # a follower: protocol (6)
    LEADER = "leader"          # a real leader: position + velocity + acceleration along x_0k(t)


class Vehicle:
    """One vehicle: its spec (agent name, role, sysid), link, latest telemetry and status."""

    def __init__(self, spec, link, url: str, frame: MissionFrame):
        self.spec = spec
        self.name, self.role, self.index = spec.agent, spec.role, spec.index
        self.sysid, self.compid = spec.sysid, spec.compid
        self.link, self.url, self.mframe = link, url, frame
        # ---- telemetry
        self.heartbeat_time_s = None       # monotonic s of the last HEARTBEAT
        self.autopilot: Autopilot | None = None
        self.autopilot_raw = None
        self.base_mode = 0
        self.custom_mode = 0
        self.system_status = 0
        self.armed = False
        self.battery_pct = None
        self.voltage_v = None
        self.prearm_present = False
        self.prearm_ok = None
        self.gps_fix = None
        self.satellites = None
        self.position_time_s = None        # monotonic s of the last LOCAL_POSITION_NED
        self.position_local_m = np.zeros(3)
        self.velocity_local_m_s = np.zeros(3)
        self.positions_received = 0
        self.global_time_s = None
        self.global_position = None        # (lat deg, lon deg, alt m AMSL)
        self.origin = None                 # (lat, lon, alt) of the local frame
        self.origin_source = None
        self.frame: LocalFrame | None = None
        self.landed_state = mavlink.MAV_LANDED_STATE_UNDEFINED
        self.last_seen: dict[str, float] = {}      # message type -> monotonic s it last arrived
        self.rejected: dict[str, int] = {}         # message type -> messages dropped by gcs.mavlink.validate
        self._reported: set = set()
        self.on_problem = None                     # callback(vehicle, text): the flight logs it
        self.origin_refused = 0
        self.requests = None                       # gcs.bridge.streams.StreamRequests (set by the flight)
        self.statustexts: deque = deque(maxlen=16)  # (monotonic s, severity, text), chunks joined
        self._texts = StatusTextAssembler()
        self.acks: dict[int, list] = {}             # command -> asyncio futures waiting for its COMMAND_ACK
        self.gcs_sysid = 255                        # our own MAVLink system id (ACKs addressed elsewhere are ignored)
        # ---- what the bridge tells it
        self.last_accel_m_s2 = np.zeros(3)          # mission-frame acceleration last commanded
        self.setpoint_kind: SetpointKind | None = None
        self.hold_target_m = None                   # (3,) mission NED
        self.failsafe = None                        # reason text once failsafed
        self.held = None                            # reason text once held
        self.last_setpoint_s = None                 # monotonic s
        self.max_setpoint_gap_s = 0.0               # while in offboard
        self.setpoint_gaps_over_100ms = 0
        self.clipped_ticks = 0
        self.setpoints_sent = 0

    # ------------------------------------------------------------------ input
    def handle(self, m, now: float) -> None:
        """Update from one received message (types of :data:`HANDLED`; others are ignored). Only the
        autopilot component counts: PX4 forwards between its links, so our own GCS traffic and other
        components' messages arrive too (lab: COMMAND_ACKs to another GCS come back on the API link)."""
        if m.get_srcComponent() != self.compid:
            return
        t = m.get_type()
        h = HANDLERS.get(t)
        if h is None:
            return
        why = problem(m)
        if why is not None:                            # never let a bad value reach the state
            self.rejected[t] = self.rejected.get(t, 0) + 1
            if t not in self._reported and self.on_problem is not None:
                self._reported.add(t)
                self.on_problem(self, f"{t} rejected: {why} (counted; reported once)")
            return
        self.last_seen[t] = now
        h(self, m, now)

    def _on_heartbeat(self, m, now: float) -> None:
        if m.type in (mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER):
            return
        self.heartbeat_time_s = now
        self.autopilot_raw = m.autopilot
        self.autopilot = autopilot_of(m.autopilot)
        self.base_mode, self.custom_mode, self.system_status = m.base_mode, m.custom_mode, m.system_status
        self.armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def _on_local_position(self, m, now: float) -> None:
        self.position_time_s = now
        self.position_local_m = np.array([m.x, m.y, m.z], dtype=float)
        self.velocity_local_m_s = np.array([m.vx, m.vy, m.vz], dtype=float)
        self.positions_received += 1
        if self.frame is None and self.global_position is not None and now - self.global_time_s < 0.2:
            self._estimate_origin()

    def _on_global_position(self, m, now: float) -> None:
        self.global_time_s = now
        self.global_position = (m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3)

    def _on_origin(self, m, now: float) -> None:
        self._set_origin((m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3), "GPS_GLOBAL_ORIGIN")

    def _on_sys_status(self, m, now: float) -> None:
        self.battery_pct = m.battery_remaining if m.battery_remaining >= 0 else None
        self.voltage_v = m.voltage_battery / 1000.0 if m.voltage_battery != 65535 else None
        bit = mavlink.MAV_SYS_STATUS_PREARM_CHECK
        self.prearm_present = bool(m.onboard_control_sensors_present & bit)
        if self.prearm_present:
            self.prearm_ok = bool(m.onboard_control_sensors_health & bit)

    def _on_battery(self, m, now: float) -> None:
        if m.battery_remaining >= 0:
            self.battery_pct = m.battery_remaining

    def _on_gps_raw(self, m, now: float) -> None:
        self.gps_fix, self.satellites = m.fix_type, m.satellites_visible

    def _on_extended_sys_state(self, m, now: float) -> None:
        self.landed_state = m.landed_state

    def _on_statustext(self, m, now: float) -> None:
        text = self._texts.add(m, now)
        if text is not None:
            self.statustexts.append((now, m.severity, text))

    def _on_command_ack(self, m, now: float) -> None:
        target = getattr(m, "target_system", 0)
        if target not in (0, self.gcs_sysid):          # an answer to another ground station
            return
        for fut in self.acks.pop(m.command, []):
            if not fut.done():
                fut.set_result(m.result)

    def _set_origin(self, origin, source: str) -> None:
        if self.origin_source == "GPS_GLOBAL_ORIGIN" and source != "GPS_GLOBAL_ORIGIN":
            return
        if self.origin is not None and np.allclose(origin, self.origin, rtol=0.0, atol=1e-9) and self.origin_source == source:
            return
        if self.origin_source == "GPS_GLOBAL_ORIGIN" and self.frame is not None:
            moved = float(np.linalg.norm(self.frame.offset - self.mframe.ned(*origin)))
            if moved > ORIGIN_MOVE_M:
                # learned once: a new origin in flight would re-frame every position it sends
                if self.armed:
                    self.origin_refused += 1
                    if self.on_problem is not None and self.origin_refused == 1:
                        self.on_problem(self, f"GPS_GLOBAL_ORIGIN {moved:.2f} m from the one learned, while armed: "
                                              "refused (counted)")
                    return
                if self.on_problem is not None:
                    self.on_problem(self, f"GPS_GLOBAL_ORIGIN moved {moved:.2f} m while on the ground: accepted")
        self.origin, self.origin_source = origin, source
        self.frame = self.mframe.local_frame(*origin)

    def _estimate_origin(self) -> None:
        lat, lon, alt = self.global_position
        p = self.position_local_m
        olat, olon, oalt = pymap3d.ned2geodetic(-p[0], -p[1], -p[2], lat, lon, alt)
        self._set_origin((float(olat), float(olon), float(oalt)), "GLOBAL_POSITION_INT - LOCAL_POSITION_NED")

    # ------------------------------------------------------------------ state
    @property
    def ready(self) -> bool:
        return self.heartbeat_time_s is not None and self.position_time_s is not None and self.frame is not None

    def mission_pos_vel(self) -> tuple[np.ndarray, np.ndarray]:
        """Latest (position (3,) m, velocity (3,) m/s) in the mission NED frame."""
        return self.frame.to_mission(self.position_local_m), self.frame.vec_to_mission(self.velocity_local_m_s)

    def position_age_s(self, now: float) -> float:
        """s since the last LOCAL_POSITION_NED (inf if none)."""
        return math.inf if self.position_time_s is None else now - self.position_time_s

    def heartbeat_age_s(self, now: float) -> float:
        return math.inf if self.heartbeat_time_s is None else now - self.heartbeat_time_s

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
        return (not self.armed) or self.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND


#: message type -> Vehicle handler
HANDLERS = {
    "HEARTBEAT": Vehicle._on_heartbeat,
    "LOCAL_POSITION_NED": Vehicle._on_local_position,
    "GLOBAL_POSITION_INT": Vehicle._on_global_position,
    "GPS_GLOBAL_ORIGIN": Vehicle._on_origin,
    "SYS_STATUS": Vehicle._on_sys_status,
    "BATTERY_STATUS": Vehicle._on_battery,
    "GPS_RAW_INT": Vehicle._on_gps_raw,
    "EXTENDED_SYS_STATE": Vehicle._on_extended_sys_state,
    "STATUSTEXT": Vehicle._on_statustext,
    "COMMAND_ACK": Vehicle._on_command_ack,
}

#: the message ids the links decode (the rest is logged raw: a PX4 onboard link streams a dozen
#: other messages the bridge has no use for)
HANDLED = frozenset(getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in HANDLERS)


def result_name(result: int | None) -> str:
    if result is None:
        return "no COMMAND_ACK"
    e = mavlink.enums["MAV_RESULT"].get(result)
    return e.name.replace("MAV_RESULT_", "") if e else str(result)
