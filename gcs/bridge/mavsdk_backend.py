"""``tvgf fly --backend mavsdk``: the same session driven through MAVSDK-Python 4.x (native binding).

The sequence, the per-agent protocol (6), the safety monitor and the records are those of
:class:`gcs.bridge.session.Session`; only the transport differs. One ``Mavsdk`` instance holds
every connection and system; telemetry arrives through MAVSDK subscriptions (called on MAVSDK's
own threads: each callback only stores the latest value and its arrival time), actions go through
the ``*_async`` calls wrapped into asyncio futures, and setpoints through the offboard plugin.

Limits (documented in the README):
* PX4 only (MAVSDK's flight modes are PX4's); no MAVLink 2 signing (refused with a clear message);
* the offboard plugin has no mixed setpoints: ``accel`` sends NED accelerations on all three axes,
  the altitude held by a PD on the vertical axis, a_z = 1.0 (z_sp - z) - 2.0 v_z (1/s^2, 1/s);
  ``velocity`` sends NED velocities with v_z = 1.0 (z_sp - z); hold setpoints are positions with
  yaw 0 (north);
* no .tlog (MAVSDK does not expose the raw frames) and no per-message loss counts.
"""
from __future__ import annotations

import asyncio
import math
import time

import numpy as np
from pymavlink.dialects.v20 import common as M

from gcs.bridge import setpoints as spt
from gcs.bridge.link import LinkError, check_url
from gcs.mavlink.modes import Autopilot, px4
from gcs.bridge.session import Session
from gcs.errors import FlightError
from gcs.bridge.vehicle import Vehicle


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


_MODES = None


def _mode_table():
    from mavsdk.plugins.telemetry import FlightMode as F
    return {F.OFFBOARD: px4.OFFBOARD, F.HOLD: px4.HOLD, F.LAND: px4.LAND, F.RETURN_TO_LAUNCH: px4.RTL,
            F.TAKEOFF: px4.TAKEOFF, F.POSCTL: px4.POSCTL, F.MISSION: px4.MISSION}


class MavsdkSession(Session):
    backend = "mavsdk"

    # ------------------------------------------------------------------ links
    def open_links(self) -> None:
        if self.opt.key is not None:
            raise LinkError("--backend mavsdk: MAVLink 2 signing is not supported by this backend "
                            "(use the default pymavlink backend)")
        try:
            from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk
        except ImportError as exc:
            raise LinkError(f"--backend mavsdk: MAVSDK-Python is not installed ({exc})") from None
        try:                        # MAVSDK's debug/info chatter off; warnings and errors stay
            from mavsdk import LogLevel, log_subscribe
            log_subscribe(lambda level, msg, f, line: int(level) < int(LogLevel.WARN))
        except Exception:
            pass
        self.msdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        self._modes = _mode_table()
        seen = {}
        for spec in self.ms.vehicles:
            url = self.opt.urls[spec.agent]
            if url not in seen:
                try:
                    mu = mavsdk_url(url)
                except LinkError as exc:
                    raise LinkError(f"vehicle {spec.agent} (sysid {spec.sysid}): {exc}") from None
                res = self.msdk.add_any_connection(mu)
                if res != ConnectionResult.SUCCESS:
                    raise LinkError(f"vehicle {spec.agent} (sysid {spec.sysid}): URL '{url}': MAVSDK cannot open "
                                    f"{mu} ({getattr(res, 'name', res)})")
                seen[url] = True
            v = Vehicle(spec, None, url, self.mframe)
            v.plug = None
            self.vehicles.append(v)
            (self.followers if spec.role == "follower" else self.leaders)[spec.index] = v
        missing = [self.ms.top.follower_names[i] for i in range(self.ms.top.M) if i not in self.followers]
        if missing:
            raise FlightError(f"followers without a vehicle: {', '.join(missing)}")

    def close_links(self) -> None:
        try:
            self.msdk.destroy()
        except Exception:
            pass

    async def heartbeat_task(self) -> None:
        while True:                 # MAVSDK sends the GCS heartbeat itself
            self.tlog.maybe_flush()
            await asyncio.sleep(1.0)

    def _attach(self, v: Vehicle, system) -> None:
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.offboard import Offboard
        from mavsdk.plugins.telemetry import Telemetry
        tel, act, off = Telemetry(system), Action(system), Offboard(system)
        v.plug = (system, tel, act, off)
        v.autopilot = Autopilot("px4")
        v.autopilot_raw = M.MAV_AUTOPILOT_PX4
        v.gps_fix = M.GPS_FIX_TYPE_3D_FIX
        now = time.monotonic

        def on_pv(pv, _):
            p, q = pv.position, pv.velocity
            v.local_p = np.array([p.north_m, p.east_m, p.down_m])
            v.local_v = np.array([q.north_m_s, q.east_m_s, q.down_m_s])
            v.local_t = v.hb_time = now()
            v.n_local += 1

        def on_armed(a, _):
            v.armed = bool(a)

        def on_mode(m, _):
            pm = self._modes.get(m)
            v.custom_mode = pm.custom_mode if pm is not None else 0

        def on_landed(s, _):
            v.landed_state = int(s)

        def on_text(t, _):
            v.statustexts.append((now(), 0, str(getattr(t, "text", t))))

        def on_battery(b, _):
            pct = getattr(b, "remaining_percent", None)
            v.battery = None if pct is None or not math.isfinite(pct) else int(round(pct))

        def on_home(h, _):
            if v.origin_source != "GPS_GLOBAL_ORIGIN" and math.isfinite(h.latitude_deg):
                v._set_origin((h.latitude_deg, h.longitude_deg, h.absolute_altitude_m), "HOME_POSITION")

        tel.subscribe_position_velocity_ned(on_pv)
        tel.subscribe_armed(on_armed)
        tel.subscribe_flight_mode(on_mode)
        tel.subscribe_landed_state(on_landed)
        tel.subscribe_status_text(on_text)
        tel.subscribe_battery(on_battery)
        tel.subscribe_home(on_home)
        hz = min(50.0, max(30.0, self.opt.rate))
        try:
            tel.set_rate_position_velocity_ned_async(hz, lambda *a: None)
        except Exception:
            pass

    def _request_streams(self, v: Vehicle) -> None:
        if v.plug is None:
            return
        loop = asyncio.get_running_loop()
        tel = v.plug[1]

        def on_origin(res, o, _):
            if math.isfinite(o.latitude_deg):
                loop.call_soon_threadsafe(v._set_origin, (o.latitude_deg, o.longitude_deg, o.altitude_m),
                                          "GPS_GLOBAL_ORIGIN")
        tel.get_gps_global_origin_async(on_origin)

    async def connect(self) -> None:
        end = self.now() + self.opt.connect_timeout
        want = {v.sysid: v for v in self.vehicles}
        while want and self.now() < end:
            for s in self.msdk.get_systems():
                sid = s.get_system_id()
                v = want.pop(sid, None)
                if v is not None:
                    self._attach(v, s)
                    v.hb_time = self.now()
            await asyncio.sleep(0.1)
        await super().connect()

    def table(self) -> str:
        rows = [f"{'agent':<8} {'sysid':>5} {'mode':<12} {'armed':<5} {'batt':>5} {'origin':<8} url (mavsdk)"]
        for v in self.vehicles:
            bat = "-" if v.battery is None else f"{v.battery}%"
            rows.append(f"{v.name:<8} {v.sysid:>5} {v.mode_name if v.plug else '-':<12} "
                        f"{'yes' if v.armed else 'no':<5} {bat:>5} {'yes' if v.frame else '-':<8} {v.url}")
        return "\n".join(rows)

    # --------------------------------------------------------------- actions
    async def _call(self, fn, *args, timeout: float = 3.0):
        """Await a MAVSDK ``*_async`` call; returns its result enum (None on timeout)."""
        loop = asyncio.get_running_loop()
        fut = loop.create_future()

        def cb(result, *_):
            loop.call_soon_threadsafe(lambda: fut.done() or fut.set_result(result))
        fn(*args, cb)
        try:
            return await asyncio.wait_for(fut, timeout)
        except asyncio.TimeoutError:
            return None

    async def command(self, v, cmd, params, retries=4, interval=0.5):
        raise FlightError("internal: raw MAVLink commands are not available with --backend mavsdk")

    async def arm(self, v: Vehicle) -> None:
        from mavsdk.plugins.action import ActionResult
        end = self.now() + self.opt.arm_timeout
        tries, last = 0, None
        while self.now() < end:
            if v.armed:
                return
            t0 = self.now()
            res = await self._call(v.plug[2].arm_async)
            tries += 1
            if res == ActionResult.SUCCESS:
                while self.now() - t0 < 2.0 and not v.armed:
                    await asyncio.sleep(0.05)
            else:
                text = v.last_text(t0 - 0.5)
                last = f"{getattr(res, 'name', 'no answer')}{(': ' + repr(text)) if text else ''}"
                await asyncio.sleep(1.0)
        raise FlightError(f"vehicle {v.label()}: arming refused after {tries} attempt(s) in "
                          f"{self.opt.arm_timeout:g} s (last answer {last})")

    async def disarm(self, v: Vehicle, timeout: float = 5.0) -> None:
        end = self.now() + timeout
        while v.armed and self.now() < end:
            await self._call(v.plug[2].disarm_async)
            await asyncio.sleep(0.3)

    async def takeoff(self, v: Vehicle) -> None:
        from mavsdk.plugins.action import ActionResult
        p, _ = v.mission_pos_vel()
        local = v.frame.to_local(np.array([p[0], p[1], -self.opt.altitude]))
        await self._call(v.plug[2].set_takeoff_altitude_async, float(-local[2]))
        end = self.now() + self.opt.takeoff_timeout
        res = None
        while self.now() < end:
            res = await self._call(v.plug[2].takeoff_async)
            if res == ActionResult.SUCCESS:
                break
            await asyncio.sleep(0.5)
        if res != ActionResult.SUCCESS:
            raise FlightError(f"vehicle {v.label()}: takeoff refused ({getattr(res, 'name', res)})")
        while self.now() < end:
            if abs(v.local_p[2] - local[2]) < 0.3 and abs(v.local_v[2]) < 0.3:
                return
            await asyncio.sleep(0.05)
        raise FlightError(f"vehicle {v.label()}: did not reach {self.opt.altitude:g} m")

    async def set_mode(self, v: Vehicle, what: str, timeout: float = 5.0) -> bool:
        end = self.now() + timeout
        act, off = v.plug[2], v.plug[3]
        fn = {"offboard": off.start_async, "hold": act.hold_async, "land": act.land_async,
              "rtl": act.return_to_launch_async}[what]
        while self.now() < end:
            if v.autopilot.is_mode(v.custom_mode, what):
                return True
            await self._call(fn, timeout=3.5)
            t0 = self.now()
            while self.now() - t0 < 1.0 and not v.autopilot.is_mode(v.custom_mode, what):
                await asyncio.sleep(0.05)
        return v.autopilot.is_mode(v.custom_mode, what)

    async def _failsafe_mode(self, v: Vehicle, what: str) -> None:
        while not self._stop_ticker:
            if v.autopilot.is_mode(v.custom_mode, what) or not v.armed:
                if not v.in_offboard():
                    v.sp_kind = None
                return
            await self.set_mode(v, what, timeout=1.0)
            await asyncio.sleep(0.2)

    async def _finish_one(self, v: Vehicle, what: str) -> None:
        if await self.set_mode(v, what, timeout=10.0) or (what == "land" and not v.armed):
            v.sp_kind = None
        else:
            self.event("warn", f"{what} not confirmed (mode {v.mode_name})", v)

    # ------------------------------------------------------------- setpoints
    def send_sp(self, v: Vehicle, msg, now: float) -> None:
        """Translate the session's SET_POSITION_TARGET_LOCAL_NED into an offboard-plugin call."""
        from mavsdk.plugins.offboard import AccelerationNed, PositionNedYaw, VelocityNedYaw
        if v.plug is None:
            return
        if v.last_sp_sent is not None and v.in_offboard():
            gap = now - v.last_sp_sent
            v.max_sp_gap = max(v.max_sp_gap, gap)
            v.sp_gaps_over += gap > 0.1
        off = v.plug[3]
        mask = msg.type_mask
        if mask == spt.MASK_POSITION:
            off.set_position_ned(PositionNedYaw(msg.x, msg.y, msg.z, 0.0))
        elif mask == spt.MASK_VELOCITY:
            off.set_velocity_ned(VelocityNedYaw(msg.vx, msg.vy, msg.vz, 0.0))
        elif mask == spt.MASK_PVA:
            off.set_position_velocity_acceleration_ned(PositionNedYaw(msg.x, msg.y, msg.z, 0.0),
                                                       VelocityNedYaw(msg.vx, msg.vy, msg.vz, 0.0),
                                                       AccelerationNed(msg.afx, msg.afy, msg.afz))
        else:
            off.set_acceleration_ned(AccelerationNed(msg.afx, msg.afy, msg.afz))
        v.last_sp_sent = now
        v.sp_sent += 1

    def summary(self, status: str, exit_code: int) -> dict:
        s = super().summary(status, exit_code)
        s["backend"] = "mavsdk"
        s["link"]["note"] = "MAVSDK backend: no raw frames, so no .tlog content and no sequence-gap loss counts"
        return s
