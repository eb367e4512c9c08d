"""``tvgf fly --backend mavsdk``: the same flight through MAVSDK-Python 4.x (native binding).

One ``Mavsdk`` instance holds every connection and system; telemetry arrives through MAVSDK
subscriptions (called on MAVSDK's own threads: each callback only stores the latest value and its
arrival time), actions go through the ``*_async`` calls wrapped into asyncio futures, setpoints
through the offboard plugin (the same whole vectors as the raw-MAVLink transport). Results are
mapped onto MAV_RESULT so the flight's retry loops are the same for both transports.

Limits (README): PX4 only (MAVSDK's flight modes are PX4's); no MAVLink 2 signing (refused with a
clear message); no .tlog (MAVSDK does not expose the raw frames) and no per-message loss counts;
hold setpoints carry yaw 0 (north).
"""
from __future__ import annotations

import asyncio
import math
import time

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.bridge.link import LinkError, check_url
from gcs.bridge.transport import LocalSetpoint, SetpointType, Transport
from gcs.mavlink.modes import Autopilot, px4

__all__ = ["MavsdkTransport", "mavsdk_url"]


def mavsdk_url(url: str) -> str:
    """pymavlink form -> MAVSDK form: udpin:H:P -> udpin://H:P, udpout:H:P -> udpout://H:P,
    tcp:H:P -> tcpout://H:P, /dev/X:BAUD -> serial:///dev/X:BAUD."""
    check_url(url)
    if url.startswith(("udpin:", "udp:")):
        return "udpin://" + url.split(":", 1)[1]
    if url.startswith("udpout:"):
        return "udpout://" + url.split(":", 1)[1]
    if url.startswith("tcp:"):
        return "tcpout://" + url.split(":", 1)[1]
    if url.startswith("tcpin:"):
        return "tcpin://" + url.split(":", 1)[1]
    return "serial://" + url


def _mode_table():
    from mavsdk.plugins.telemetry import FlightMode as F
    return {F.OFFBOARD: px4.OFFBOARD, F.HOLD: px4.HOLD, F.LAND: px4.LAND, F.RETURN_TO_LAUNCH: px4.RTL,
            F.TAKEOFF: px4.TAKEOFF, F.POSCTL: px4.POSCTL, F.MISSION: px4.MISSION}


def _result(res) -> int | None:
    """MAVSDK ActionResult / OffboardResult -> MAV_RESULT (None: no answer)."""
    if res is None:
        return None
    name = getattr(res, "name", str(res))
    if name == "SUCCESS":
        return mavlink.MAV_RESULT_ACCEPTED
    if name in ("BUSY", "TEMPORARILY_REJECTED", "COMMAND_DENIED_NOT_LANDED", "COMMAND_DENIED_LANDED_STATE_UNKNOWN"):
        return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    if name in ("TIMEOUT", "CONNECTION_ERROR", "NO_SYSTEM"):
        return None
    if name == "UNSUPPORTED":
        return mavlink.MAV_RESULT_UNSUPPORTED
    return mavlink.MAV_RESULT_DENIED


class MavsdkTransport(Transport):
    name = "mavsdk"

    def __init__(self, position_rate_hz: float, key: bytes | None = None):
        if key is not None:
            raise LinkError("--backend mavsdk: MAVLink 2 signing is not supported by this backend "
                            "(use the default pymavlink backend)")
        self.position_rate_hz = position_rate_hz
        self.msdk = None
        self._vehicles = []
        self._loop = None

    def open(self, vehicles) -> None:
        try:
            from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk
        except ImportError as exc:
            raise LinkError(f"--backend mavsdk: MAVSDK-Python is not installed ({exc})") from None
        try:                        # MAVSDK's debug/info chatter off; warnings and errors stay
            from mavsdk import LogLevel, log_subscribe
            log_subscribe(lambda level, msg, f, line: int(level) < int(LogLevel.WARN))
        except (ImportError, AttributeError):
            pass
        self.msdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        self._modes = _mode_table()
        seen = set()
        for v in vehicles:
            if v.url not in seen:
                try:
                    mu = mavsdk_url(v.url)
                except LinkError as exc:
                    raise LinkError(f"vehicle {v.name} (sysid {v.sysid}): {exc}") from None
                res = self.msdk.add_any_connection(mu)
                if res != ConnectionResult.SUCCESS:
                    raise LinkError(f"vehicle {v.name} (sysid {v.sysid}): URL '{v.url}': MAVSDK cannot open "
                                    f"{mu} ({getattr(res, 'name', res)})")
                seen.add(v.url)
            v.plug = None
            self._vehicles.append(v)

    def close(self) -> None:
        if self.msdk is not None:
            try:
                self.msdk.destroy()
            except RuntimeError:
                pass
            self.msdk = None

    def poll(self, now: float) -> None:
        """Attach newly discovered systems (telemetry itself arrives through subscriptions)."""
        if self.msdk is None:
            return
        want = {v.sysid: v for v in self._vehicles if v.plug is None}
        if not want:
            return
        for s in self.msdk.get_systems():
            v = want.pop(s.get_system_id(), None)
            if v is not None:
                self._attach(v, s)

    def _attach(self, v, system) -> None:
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.offboard import Offboard
        from mavsdk.plugins.telemetry import Telemetry
        tel, act, off = Telemetry(system), Action(system), Offboard(system)
        v.plug = (system, tel, act, off)
        v.autopilot = Autopilot("px4")
        v.autopilot_raw = mavlink.MAV_AUTOPILOT_PX4
        v.heartbeat_time_s = time.monotonic()
        now = time.monotonic

        def on_pv(pv, _):
            p, q = pv.position, pv.velocity
            v.position_local_m = np.array([p.north_m, p.east_m, p.down_m])
            v.velocity_local_m_s = np.array([q.north_m_s, q.east_m_s, q.down_m_s])
            v.position_time_s = v.heartbeat_time_s = now()
            v.positions_received += 1

        def on_armed(a, _):
            v.armed = bool(a)

        def on_mode(m, _):
            pm = self._modes.get(m)
            v.custom_mode = pm.custom_mode if pm is not None else 0

        def on_landed(s, _):
            v.landed_state = int(s)
            v.last_seen["EXTENDED_SYS_STATE"] = now()

        def on_gps(g, _):
            v.gps_fix = int(g.fix_type)
            v.satellites = int(g.num_satellites)

        def on_text(t, _):
            v.statustexts.append((now(), 0, str(getattr(t, "text", t))))

        def on_battery(b, _):
            pct = getattr(b, "remaining_percent", None)
            v.battery_pct = None if pct is None or not math.isfinite(pct) else int(round(pct))

        def on_home(h, _):
            if v.origin_source != "GPS_GLOBAL_ORIGIN" and math.isfinite(h.latitude_deg):
                v._set_origin((h.latitude_deg, h.longitude_deg, h.absolute_altitude_m), "HOME_POSITION")

        tel.subscribe_position_velocity_ned(on_pv)
        tel.subscribe_armed(on_armed)
        tel.subscribe_flight_mode(on_mode)
        tel.subscribe_landed_state(on_landed)
        tel.subscribe_gps_info(on_gps)
        tel.subscribe_status_text(on_text)
        tel.subscribe_battery(on_battery)
        tel.subscribe_home(on_home)
        try:
            tel.set_rate_position_velocity_ned_async(self.position_rate_hz, lambda *a: None)
        except (AttributeError, RuntimeError):
            pass

    def request_origin(self, v) -> None:
        if v.plug is None:
            return
        loop = asyncio.get_running_loop()

        def on_origin(res, o, _):
            if math.isfinite(o.latitude_deg):
                loop.call_soon_threadsafe(v._set_origin, (o.latitude_deg, o.longitude_deg, o.altitude_m),
                                          "GPS_GLOBAL_ORIGIN")
        v.plug[1].get_gps_global_origin_async(on_origin)

    # ------------------------------------------------------------------ setpoints
    def send_setpoint(self, v, sp: LocalSetpoint, time_boot_ms: int) -> None:
        from mavsdk.plugins.offboard import AccelerationNed, PositionNedYaw, VelocityNedYaw
        if v.plug is None:
            return
        off = v.plug[3]
        p, vel, a = (np.asarray(x, dtype=float) for x in (sp.p_m, sp.v_m_s, sp.a_m_s2))
        if sp.type == SetpointType.POSITION:
            off.set_position_ned(PositionNedYaw(*p, 0.0))
        elif sp.type == SetpointType.VELOCITY:
            off.set_velocity_ned(VelocityNedYaw(*vel, 0.0))
        elif sp.type == SetpointType.PVA:
            off.set_position_velocity_acceleration_ned(PositionNedYaw(*p, 0.0), VelocityNedYaw(*vel, 0.0),
                                                       AccelerationNed(*a))
        else:
            off.set_acceleration_ned(AccelerationNed(*a))

    # ------------------------------------------------------------------ actions
    async def _call(self, fn, *args, timeout_s: float = 3.0):
        """Await a MAVSDK ``*_async`` call; returns its result enum (None on timeout)."""
        loop = asyncio.get_running_loop()
        fut = loop.create_future()

        def cb(result, *_):
            loop.call_soon_threadsafe(lambda: fut.done() or fut.set_result(result))
        fn(*args, cb)
        try:
            return await asyncio.wait_for(fut, timeout_s)
        except asyncio.TimeoutError:
            return None

    async def request_mode(self, v, what: str) -> int | None:
        act, off = v.plug[2], v.plug[3]
        fn = {"offboard": off.start_async, "hold": act.hold_async, "land": act.land_async,
              "rtl": act.return_to_launch_async}[what]
        return _result(await self._call(fn, timeout_s=3.5))

    async def arm(self, v) -> int | None:
        return _result(await self._call(v.plug[2].arm_async))

    async def disarm(self, v) -> int | None:
        return _result(await self._call(v.plug[2].disarm_async))

    async def takeoff(self, v, altitude_m: float) -> int | None:
        # MAVSDK takes the altitude above home (relative); the flight passes what the autopilot's
        # NAV_TAKEOFF param 7 means (PX4: AMSL), so convert back with the vehicle's origin
        rel = altitude_m - v.origin[2] if v.origin is not None else altitude_m
        await self._call(v.plug[2].set_takeoff_altitude_async, float(rel))
        return _result(await self._call(v.plug[2].takeoff_async))

    async def land(self, v) -> int | None:
        return _result(await self._call(v.plug[2].land_async))

    def stats(self, vehicles) -> dict:
        return {"note": "MAVSDK backend: no raw frames, so no .tlog content and no sequence-gap loss counts",
                "messages_received": sum(v.positions_received for v in vehicles), "messages_lost": 0,
                "loss_fraction": 0.0, "unsigned_rejected": 0, "bad_frames": 0,
                "per_vehicle": {v.name: {"sysid": v.sysid, "received": v.positions_received, "lost": None,
                                         "max_setpoint_gap": v.max_setpoint_gap_s} for v in vehicles}}
