"""One flight of a mission over MAVLink: the ground station's single asyncio event loop.

Sequence (:meth:`Session.fly`):

1. **connect**: open every link, send a GCS HEARTBEAT at 1 Hz, wait (``connect_timeout``) for each
   vehicle's HEARTBEAT, local position, local-frame origin (GPS_GLOBAL_ORIGIN, requested with
   MAV_CMD_REQUEST_MESSAGE) and GPS fix; a live table is shown; a missing vehicle is named with
   what is missing.
2. **preflight (ground)**: ``tvgf check`` on the measured ground positions mapped to the formation
   altitude (followers at rest; real leaders at their measured position with the mission's leader
   velocity). Nothing arms unless it passes (``--force`` overrides; the override is recorded).
3. **arm** every vehicle (retried while the autopilot answers TEMPORARILY_REJECTED, up to
   ``arm_timeout``), **take off** (MAV_CMD_NAV_TAKEOFF to the formation altitude) and wait.
4. **preflight (hover)**: the same check on the states measured while hovering (autopilot hold) at the
   formation altitude: these are the initial states of the formation (t = 0; x_0k(0) of real leaders
   is taken from them too). Failing (without ``--force``) lands everything. It runs before the
   offboard switch because it blocks the loop for about a second.
5. **offboard**: stream position-hold setpoints at the loop rate for ``stream_lead`` s, then request
   OFFBOARD (PX4) / GUIDED (ArduCopter); the stream then never stops while a vehicle is in it.
6. **formation loop** at ``rate`` Hz for ``duration`` s: per follower i, protocol (6) from
   :class:`gcs.protocol.AgentController` with the latest shared states of its neighbours only;
   real leaders fly x_0k(t) of (2) with position-velocity-acceleration setpoints.
7. **finish** (normal end, abort, Ctrl-C): hold, then land (or keep holding, ``on_finish``).

Frames: mission NED about ``flight.origin``; each vehicle's setpoints in its own local NED
(:mod:`.geodesy`). State x_i of the ``uav`` preset: positions of the mission's axes (``down``
measured from the formation plane at ``altitude``) and their velocities.
"""
from __future__ import annotations

import asyncio
import math
import os
import signal
import sys
import time
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.core.certificate import leader_states
from gcs.preflight.check import run_check
from gcs.core.protocol import AgentController, Shared, controllers_for
from gcs.bridge import setpoints as spt
from gcs.bridge.geodesy import MissionFrame
from gcs.bridge.link import Link, LinkError, TlogWriter
from gcs.errors import FlightError, PreflightFailed
from gcs.bridge.realtime import freeze_heap, realtime_priority, single_thread_blas
from gcs.bridge.records import RunRecorder
from gcs.bridge.safety import DistanceMonitor, outside_geofence
from gcs.bridge.vehicle import HANDLED, Vehicle, result_name

M = mavlink
AXIS = {"north": 0, "east": 1, "down": 2}
STREAM_GAP_LIMIT = 0.5    # s: longest allowed pause of the setpoint stream while in offboard


@dataclass
class FlyOptions:
    """Everything ``tvgf fly`` decides; units s, m, Hz."""

    urls: dict                      # agent name -> URL
    out_dir: str
    rate: float = 20.0
    duration: float = 60.0
    altitude: float = 10.0
    setpoint: str = "accel"
    max_velocity: float = 5.0
    max_acceleration: float = 4.0
    geofence_radius: float = 200.0
    warn_margin: float = 0.5
    stale_after: float = 1.0
    on_rmin: str = "hold"
    on_finish: str = "land"
    on_stale: str = "land"
    tolerance: float = 1.0
    force: bool = False
    key: bytes | None = None
    require_signed: bool = False
    connect_timeout: float = 20.0
    arm_timeout: float = 30.0
    takeoff_timeout: float = 60.0
    land_timeout: float = 90.0
    stream_lead: float = 1.5        # s of setpoints before the offboard request (PX4: > 1 s of > 2 Hz)
    velocity_gain: float | None = None  # 1/s, the vehicle's horizontal velocity-loop P gain; None: the
                                        # autopilot's default (PX4 MPC_XY_VEL_P_ACC 1.8, ArduCopter PSC_VELXY_P 2.0)
    source_system: int = 255
    realtime: bool = False          # ask for SCHED_RR (gcs.bridge.realtime.realtime_priority)
    quiet: bool = False
    json_out: bool = False
    extra_summary: dict = field(default_factory=dict)


class TabulatedController(AgentController):
    """AgentController whose h_i(t), dh_i/dt come from a table (same control law, faster):
    exact on the grid, cubic Hermite for h and linear for dh/dt in between (error < 1e-6 m for the
    shipped formations). Outside the table the formulas are evaluated exactly."""

    def set_table(self, t0: float, dt: float, H: np.ndarray, Hd: np.ndarray) -> None:
        """H, Hd (T, n): h_i and dh_i/dt at t0 + k dt. Stored as the Hermite coefficient rows
        C[k] = [h_k, dt hd_k, h_k+1, dt hd_k+1] (T-1, 4, n), so that h(t) is one (4,) @ (4, n) product."""
        self._t0, self._dt, self._H, self._Hd = t0, dt, H, Hd
        self._C = np.stack([H[:-1], dt * Hd[:-1], H[1:], dt * Hd[1:]], axis=1)

    def h(self, t: float):
        k = (t - self._t0) / self._dt
        j = int(math.floor(k))
        if j < 0 or j + 1 >= len(self._H):
            return super().h(t)
        s = k - j
        s2, s3 = s * s, s * s * s
        w = np.array([2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2])   # h00 h10 h01 h11
        return w @ self._C[j], self._Hd[j] + s * (self._Hd[j + 1] - self._Hd[j])


class Session:
    """One flight. ``await fly()`` returns the exit status (0 formation reached, 1 not, 130 Ctrl-C)."""

    backend = "pymavlink"

    def __init__(self, mission, opt: FlyOptions):
        self.ms, self.opt = mission, opt
        single_thread_blas()                # no BLAS worker-thread stalls in the loop
        dyn = mission.dyn
        if dyn.velocity_index is None:
            raise FlightError("dynamics: tvgf fly needs a model with positions and velocities (preset uav)")
        self.dyn = dyn
        self.axes = [AXIS.get(a) for a in dyn.position_axes]
        if any(a is None for a in self.axes):
            raise FlightError(f"dynamics.axes: expected NED axes (north, east, down), got {dyn.position_axes}")
        o = mission.flight.origin
        self.mframe = MissionFrame(o.lat, o.lon, o.alt)
        self.rec = RunRecorder(opt.out_dir)
        self.tlog = TlogWriter(self.rec.path("telemetry.tlog"))
        self.links: dict[str, Link] = {}
        self.vehicles: list[Vehicle] = []
        self.by_link_sysid: dict[tuple[int, int], Vehicle] = {}
        self.followers: dict[int, Vehicle] = {}
        self.leaders: dict[int, Vehicle] = {}
        self.t0_mono = time.monotonic()
        self.t_form = None              # monotonic s at formation t = 0
        self.phase = "connect"
        self.controllers: list[AgentController] = []
        self.loop_periods: list[float] = []
        self.tick_work: list[float] = []
        self.part_times = {k: [] for k in ("drain", "control", "safety", "record")}   # s per tick part
        self.failsafes: list[dict] = []
        self.forced = []
        self.preflight = {}
        self.interrupted = 0
        self.ticker = None
        self.tick_count = 0
        self.effort = 0.0
        self.effort_agent = None
        self.final_errors = None
        self.last_err = None
        self.last_errx = None
        self.overruns = 0
        self.warned_pairs: set = set()
        self.formation_started = False
        self.formation_end_t = None
        self.held_groups: dict[int, str] = {}
        self._stop_ticker = False
        self._links_closed = False
        self.status = None

    # ================================================================ helpers
    def log(self, text: str) -> None:
        if not self.opt.quiet:
            print(text, file=sys.stderr if self.opt.json_out else sys.stdout, flush=True)

    def now(self) -> float:
        return time.monotonic()

    def t(self) -> float:
        """Formation time (s); before the formation starts: negative seconds since connect - big."""
        return (self.now() - self.t_form) if self.t_form is not None else -(1e3 - (self.now() - self.t0_mono))

    def event(self, kind: str, text: str, v: Vehicle | None = None, **extra) -> None:
        ev = self.rec.event(kind, text, v.name if v else None, self.t() if self.t_form else None, **extra)
        if kind == "failsafe":
            self.failsafes.append(ev)
        prefix = {"failsafe": "FAILSAFE", "warn": "warning", "override": "OVERRIDE", "error": "error"}.get(kind, "")
        self.log(f"[{'-' if self.t_form is None else f'{self.t():7.2f}'}] {prefix + ': ' if prefix else ''}"
                 f"{(v.name + ': ') if v else ''}{text}")

    def time_boot_ms(self) -> int:
        return int((self.now() - self.t0_mono) * 1000)

    # ================================================================ links
    def open_links(self) -> None:
        ms = self.ms
        frame = self.mframe
        for spec in ms.vehicles:
            url = self.opt.urls[spec.agent]
            link = self.links.get(url)
            if link is None:
                try:
                    link = Link(url, self.opt.source_system, self.opt.key, self.opt.require_signed, self.tlog)
                except LinkError as exc:
                    raise LinkError(f"vehicle {spec.agent} (sysid {spec.sysid}): {exc}") from None
                link.decode = HANDLED
                self.links[url] = link
            v = Vehicle(spec, link, url, frame)
            key = (id(link), spec.sysid)
            if key in self.by_link_sysid:
                raise LinkError(f"vehicle {spec.agent}: sysid {spec.sysid} used twice on {url}")
            self.by_link_sysid[key] = v
            self.vehicles.append(v)
            (self.followers if spec.role == "follower" else self.leaders)[spec.index] = v
        missing = [ms.top.follower_names[i] for i in range(ms.top.M) if i not in self.followers]
        if missing:
            raise FlightError(f"followers without a vehicle: {', '.join(missing)} (every follower must be flown)")
        loop = asyncio.get_running_loop()
        for link in self.links.values():
            loop.add_reader(link.fileno(), self._on_readable, link)

    def _on_readable(self, link: Link) -> None:
        now = self.now()
        lid = id(link)
        for m in link.read():
            v = self.by_link_sysid.get((lid, m.get_srcSystem()))
            if v is not None:
                v.handle(m, now)

    def close_links(self) -> None:
        self._links_closed = True
        loop = asyncio.get_running_loop()
        for link in self.links.values():
            try:
                loop.remove_reader(link.fileno())
            except Exception:
                pass
            link.close()

    async def heartbeat_task(self) -> None:
        hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE, 3)
        while True:
            for v in self.vehicles:
                v.link.send(hb, v.sysid)
            self.tlog.maybe_flush()
            await asyncio.sleep(1.0)

    # ================================================================ commands
    async def command(self, v: Vehicle, cmd: int, params, retries: int = 4, interval: float = 0.5) -> int | None:
        """COMMAND_LONG with resends (``retries`` times, ``interval`` s apart) until a COMMAND_ACK;
        unset params are NaN. Returns MAV_RESULT or None (no ack)."""
        p = list(params) + [math.nan] * (7 - len(params))
        loop = asyncio.get_running_loop()
        for attempt in range(retries):
            fut = loop.create_future()
            v.acks.setdefault(cmd, []).append(fut)
            v.link.send(M.MAVLink_command_long_message(v.sysid, v.compid, cmd, attempt, *p), v.sysid)
            try:
                return await asyncio.wait_for(asyncio.shield(fut), interval)
            except asyncio.TimeoutError:
                continue
        return None

    async def set_mode(self, v: Vehicle, what: str, timeout: float = 5.0) -> bool:
        """Request mode ``what`` (offboard|hold|land|rtl) until the HEARTBEAT shows it."""
        end = self.now() + timeout
        params = v.autopilot.mode_params(what)
        while self.now() < end:
            if v.autopilot.is_mode(v.custom_mode, what):
                return True
            res = await self.command(v, M.MAV_CMD_DO_SET_MODE, params)
            if res == M.MAV_RESULT_ACCEPTED:
                t_ack = self.now()
                while self.now() - t_ack < 1.5:
                    if v.autopilot.is_mode(v.custom_mode, what):
                        return True
                    await asyncio.sleep(0.05)
            else:
                await asyncio.sleep(0.3)
        return v.autopilot.is_mode(v.custom_mode, what)

    # ================================================================ connect
    def table(self) -> str:
        now = self.now()
        rows = [f"{'agent':<8} {'sysid':>5} {'autopilot':<10} {'mode':<12} {'armed':<5} {'link':>5} "
                f"{'fix':>4} {'batt':>5} {'origin':<8} url"]
        for v in self.vehicles:
            ap = "-" if v.autopilot_raw is None else (v.autopilot.kind if v.autopilot else f"#{v.autopilot_raw}")
            rx, lost = v.link.received.get(v.sysid, 0), v.link.lost.get(v.sysid, 0)
            q = "-" if rx == 0 else f"{100.0 * rx / (rx + lost):.0f}%"
            if v.hb_time is None or now - v.hb_time > 3:
                q = "LOST" if v.hb_time is not None else "-"
            fix = "-" if v.gps_fix is None else str(v.gps_fix)
            bat = "-" if v.battery is None else f"{v.battery}%"
            org = "yes" if v.frame is not None else "-"
            rows.append(f"{v.name:<8} {v.sysid:>5} {ap:<10} {v.mode_name:<12} {'yes' if v.armed else 'no':<5} "
                        f"{q:>5} {fix:>4} {bat:>5} {org:<8} {v.url}")
        return "\n".join(rows)

    def _missing(self, v: Vehicle) -> str | None:
        if v.hb_time is None:
            return "no HEARTBEAT (is it running, is the URL/port right, is signing configured alike?)"
        if v.autopilot is None:
            return f"autopilot {v.autopilot_raw} is not PX4 or ArduPilot"
        if v.local_t is None:
            return "HEARTBEAT but no LOCAL_POSITION_NED (no position estimate yet?)"
        if v.frame is None:
            return "no local-frame origin (no GPS_GLOBAL_ORIGIN and no GLOBAL_POSITION_INT)"
        if v.gps_fix is not None and v.gps_fix < M.GPS_FIX_TYPE_3D_FIX:
            return f"GPS fix type {v.gps_fix} < 3D fix"
        return None

    async def connect(self) -> None:
        self.phase = "connect"
        self.log(f"connecting to {len(self.vehicles)} vehicle(s) on {len(self.links)} link(s) ...")
        end = self.now() + self.opt.connect_timeout
        requested: dict[int, float] = {}
        last_table = 0.0
        tty = sys.stdout.isatty() and not self.opt.quiet and not self.opt.json_out
        while True:
            now = self.now()
            for v in self.vehicles:
                # streams are asked for once per vehicle in any case (the rates matter: without it a
                # PX4 onboard link keeps its defaults), then every second until the origin is known
                if v.hb_time is not None and (id(v) not in requested or (
                        (v.origin_source != "GPS_GLOBAL_ORIGIN" or v.n_local < 2)
                        and now - requested[id(v)] > 1.0)):
                    requested[id(v)] = now
                    self._request_streams(v)
            missing = [(v, self._missing(v)) for v in self.vehicles]
            missing = [(v, why) for v, why in missing if why]
            if not missing:
                break
            if tty and now - last_table > 1.0:
                last_table = now
                print("\033[2J\033[H" + self.table(), flush=True)
            if now > end:
                self.log(self.table())
                lines = [f"vehicle {v.label()}: {why}" for v, why in missing]
                for ln in lines:
                    self.event("error", ln)
                raise FlightError(f"{len(missing)} of {len(self.vehicles)} vehicle(s) not ready after "
                                  f"{self.opt.connect_timeout:g} s: " + "; ".join(lines))
            await asyncio.sleep(0.1)
        # a moment more for GPS_GLOBAL_ORIGIN where the origin was only estimated
        t_wait = self.now() + 2.0
        while self.now() < t_wait and any(v.origin_source != "GPS_GLOBAL_ORIGIN" for v in self.vehicles):
            await asyncio.sleep(0.1)
        self.log(self.table())
        for v in self.vehicles:
            if v.origin_source != "GPS_GLOBAL_ORIGIN":
                self.event("warn", f"origin estimated from {v.origin_source}", v)

    # telemetry the bridge asks for on its link (Hz; the position rate is set from the loop rate)
    STREAMS = {M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 2.0, M.MAVLINK_MSG_ID_ATTITUDE: 2.0,
               M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 1.0}

    def _request_streams(self, v: Vehicle) -> None:
        """Ask for GPS_GLOBAL_ORIGIN, LOCAL_POSITION_NED at >= the loop rate, and lower rates of
        what the bridge does not use per tick (fire and forget; repeated until the origin arrives)."""
        nan = math.nan

        def cmd(c, p1, p2=nan):
            v.link.send(M.MAVLink_command_long_message(v.sysid, v.compid, c, 0, p1, p2, nan, nan, nan, nan, 0),
                        v.sysid)
        cmd(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        hz = min(50.0, max(30.0, self.opt.rate))
        cmd(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1e6 / hz)
        for msgid, rate in self.STREAMS.items():
            cmd(M.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, 1e6 / rate)

    # ================================================================ states
    def mission_states(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(P, V, has) for every vehicle, in the order of ``self.vehicles``: the latest
        LOCAL_POSITION_NED as mission-frame NED position P (K, 3) m and velocity V (K, 3) m/s,
        p = R_i p_local + o_i in one batched product; ``has`` (K,) False (and NaN rows) for a
        vehicle without a position or a known origin yet."""
        vs = self.vehicles
        frames = [v.frame for v in vs]
        if getattr(self, "_frames", None) != frames:            # an origin arrived or changed
            self._frames = frames
            self._R = np.stack([f.R if f is not None else np.full((3, 3), np.nan) for f in frames])
            self._off = np.stack([f.offset if f is not None else np.full(3, np.nan) for f in frames])
        nan3 = np.full(3, np.nan)
        Pl = np.stack([v.local_p if v.local_t is not None else nan3 for v in vs])
        Vl = np.stack([v.local_v if v.local_t is not None else nan3 for v in vs])
        P = np.einsum("kij,kj->ki", self._R, Pl) + self._off
        V = np.einsum("kij,kj->ki", self._R, Vl)
        return P, V, ~np.isnan(P[:, 0])

    def states_from(self, P: np.ndarray, V: np.ndarray) -> np.ndarray:
        """Mission states x (K, n) from mission-frame positions and velocities (K, 3): the model's
        position axes (down measured from the formation plane) and velocities."""
        X = np.zeros((len(P), self.dyn.n))
        for c, (pi, vi) in enumerate(zip(self.dyn.position_index, self.dyn.velocity_index)):
            k = self.axes[c]
            X[:, pi] = P[:, k] + (self.opt.altitude if k == 2 else 0.0)
            X[:, vi] = V[:, k]
        return X

    def state_of(self, v: Vehicle, ground: bool = False) -> np.ndarray:
        """Mission state x (n,) of a vehicle: its position axes (down from the formation plane) and
        velocities. ``ground``: position mapped to the formation altitude, at rest."""
        p, vel = v.mission_pos_vel()
        if ground:                                    # on the formation plane, at rest
            p, vel = np.array([p[0], p[1], -self.opt.altitude]), np.zeros(3)
        return self.states_from(p[None], vel[None])[0]

    def measured_initial(self, ground: bool) -> tuple[np.ndarray, np.ndarray]:
        ms = self.ms
        xi = np.array([self.state_of(self.followers[i], ground) for i in range(ms.top.M)])
        xL = ms.x0_leaders.copy()
        for k, v in self.leaders.items():
            s = self.state_of(v, True)
            for pi in self.dyn.position_index:
                xL[k, pi] = s[pi]
        return xi, xL

    def run_preflight(self, which: str) -> object:
        xi, xL = self.measured_initial(ground=(which == "ground"))
        rep = run_check(self.ms, x_init=xi, x0_leaders=xL)
        self.preflight[which] = {"ok": rep.ok, "failed": [c.id for c in rep.checks if not c.ok]}
        js = rep.to_json()
        js["measured"] = {"x_init": xi.tolist(), "x0_leaders": xL.tolist(), "which": which}
        self.rec.write_json(f"preflight-{which}.json", js)
        from gcs.preflight.text import format_report
        self.log(f"\npreflight on the measured {which} states:")
        self.log(format_report(rep))
        if not rep.ok:
            failed = ", ".join(c.id for c in rep.checks if not c.ok)
            if self.opt.force:
                self.forced.append(which)
                self.event("override", f"preflight ({which}) FAILED ({failed}); continuing because of --force")
            else:
                raise PreflightFailed(f"preflight on the measured {which} states failed ({failed}); "
                                      "nothing armed" + (" further" if which == "hover" else "")
                                      + " (use --force to override, at your own risk)")
        return rep

    # ================================================================ arm / takeoff
    async def arm(self, v: Vehicle) -> None:
        end = self.now() + self.opt.arm_timeout
        tries, last = 0, None
        if v.autopilot.offboard_before_arming and not await self.set_mode(v, "offboard"):
            raise FlightError(f"vehicle {v.label()}: {v.autopilot.offboard_name} refused before arming "
                              f"(mode {v.mode_name}, {v.last_text()!r})")
        while self.now() < end:
            if v.armed:
                return
            t_sent = self.now()
            res = await self.command(v, M.MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0])
            tries += 1
            if res == M.MAV_RESULT_ACCEPTED:
                while self.now() - t_sent < 2.0:
                    if v.armed:
                        return
                    await asyncio.sleep(0.05)
            else:
                text = v.last_text(t_sent - 0.5)
                last = f"{result_name(res)}{(': ' + repr(text)) if text else ''}"
                await asyncio.sleep(1.0)
        raise FlightError(f"vehicle {v.label()}: arming refused after {tries} attempt(s) in "
                          f"{self.opt.arm_timeout:g} s (last answer {last})")

    async def disarm(self, v: Vehicle, timeout: float = 5.0) -> None:
        """Disarm a vehicle on the ground; waits for its HEARTBEAT to confirm."""
        end = self.now() + timeout
        while v.armed and self.now() < end:
            res = await self.command(v, M.MAV_CMD_COMPONENT_ARM_DISARM, [0.0, 0.0])
            t_ack = self.now()
            while res == M.MAV_RESULT_ACCEPTED and v.armed and self.now() - t_ack < 1.5:
                await asyncio.sleep(0.05)

    async def takeoff(self, v: Vehicle) -> None:
        p, _ = v.mission_pos_vel()
        target = np.array([p[0], p[1], -self.opt.altitude])          # mission NED
        local = v.frame.to_local(target)
        if v.autopilot.takeoff_alt_is_amsl:
            alt = v.origin[2] - local[2]                               # AMSL of the local target
        else:
            alt = -local[2]                                            # above home (ArduCopter)
        if v.autopilot.kind == "ardupilot":
            await self.set_mode(v, "offboard")                         # GUIDED before takeoff
        nan = math.nan
        end = self.now() + self.opt.takeoff_timeout
        res = None
        while self.now() < end:
            res = await self.command(v, M.MAV_CMD_NAV_TAKEOFF, [nan, nan, nan, nan, nan, nan, alt])
            if res == M.MAV_RESULT_ACCEPTED:
                break
            await asyncio.sleep(0.5)
        if res != M.MAV_RESULT_ACCEPTED:
            raise FlightError(f"vehicle {v.label()}: takeoff refused ({result_name(res)} {v.last_text()!r})")
        while self.now() < end:
            if abs(v.local_p[2] - local[2]) < 0.3 and abs(v.local_v[2]) < 0.3:
                return
            if not v.armed:
                raise FlightError(f"vehicle {v.label()}: disarmed during takeoff ({v.last_text()!r})")
            await asyncio.sleep(0.05)
        raise FlightError(f"vehicle {v.label()}: did not reach {self.opt.altitude:g} m within "
                          f"{self.opt.takeoff_timeout:g} s (at {-v.local_p[2]:.1f} m local)")

    async def enter_offboard(self) -> None:
        for v in self.vehicles:
            p, _ = v.mission_pos_vel()
            v.hold_target = np.array([p[0], p[1], -self.opt.altitude])
            v.sp_kind = "hold"
        self.phase = "hover"
        await asyncio.sleep(0.05)                      # drain telemetry that queued while computing
        self.ticker = asyncio.create_task(self.tick_loop())
        await asyncio.sleep(self.opt.stream_lead)       # setpoints stream (> 2 Hz) before the switch
        results = await asyncio.gather(*(self.set_mode(v, "offboard") for v in self.vehicles))
        bad = [v for v, ok in zip(self.vehicles, results) if not ok]
        if bad:
            raise FlightError("; ".join(f"vehicle {v.label()}: {v.autopilot.offboard_name} refused "
                                        f"(mode {v.mode_name}, {v.last_text()!r})" for v in bad))
        names = sorted({v.autopilot.offboard_name for v in self.vehicles})
        self.event("info", f"all {len(self.vehicles)} vehicles in {'/'.join(names)} "
                           f"({', '.join(sorted({v.autopilot.kind for v in self.vehicles}))})")

    # ================================================================ formation
    def setup_controllers(self, rep) -> None:
        ms = self.ms
        if rep.design is None:
            raise FlightError("no gain K: Algorithm 1 did not run (topology or (A, B) fails the preflight)")
        K = rep.design.K
        base = controllers_for(ms.dyn, ms.top, ms.formation, K, self.opt.stale_after)
        dt_tab = min(0.02, 1.0 / self.opt.rate)
        times = np.arange(-1.0, self.opt.duration + 5.0, dt_tab)
        H, Hd = ms.formation.h(times), ms.formation.hdot(times)       # (T, M, n)
        self.controllers = []
        for c in base:
            tc = TabulatedController(c.index, c.name, ms.dyn, K, c.formation, c.weights, c.pins, c.names,
                                     self.opt.stale_after)
            tc.set_table(times[0], dt_tab, H[:, c.index, :].copy(), Hd[:, c.index, :].copy())
            self.controllers.append(tc)
        xi, xL = self.measured_initial(ground=False)
        self.xL0 = xL
        self.K = K
        # x_0k(t) of (2) on the same grid (exact there; cubic Hermite with x' = A x in between)
        self._lt0, self._ldt = times[0], dt_tab
        self._XL = leader_states(ms.dyn.A, xL, times)                # (T, N, n)
        self._XLd = self._XL @ ms.dyn.A.T
        freeze_heap()      # long-lived objects out of the collector's way (no full-GC stalls in flight)

    def leader_ref(self, t: float) -> np.ndarray:
        """x_0k(t) (N, n) of eq. (2) for every leader."""
        k = (t - self._lt0) / self._ldt
        j = int(math.floor(k))
        if j < 0 or j + 1 >= len(self._XL):
            return leader_states(self.dyn.A, self.xL0, np.array([t]))[0]
        s = k - j
        s2, s3 = s * s, s * s * s
        d = self._ldt
        return ((2 * s3 - 3 * s2 + 1) * self._XL[j] + (s3 - 2 * s2 + s) * d * self._XLd[j]
                + (-2 * s3 + 3 * s2) * self._XL[j + 1] + (s3 - s2) * d * self._XLd[j + 1])

    async def formation(self) -> None:
        self.t_form = self.now()
        self.phase = "formation"
        for i, v in self.followers.items():
            if v.held is None:              # a vehicle held before the start (e.g. geofence) stays held
                v.sp_kind = "formation"
        for k, v in self.leaders.items():
            if v.held is None:
                v.sp_kind = "leader"
        self.formation_started = True
        self.formation_modes = {v.name: v.mode_name for v in self.vehicles}
        self.event("info", f"formation started: {len(self.followers)} followers, {self.ms.top.N} groups, "
                           f"{self.opt.rate:g} Hz, {self.opt.duration:g} s, {self.opt.setpoint} setpoints")
        await asyncio.sleep(max(0.0, self.t_form + self.opt.duration - self.now()))
        self.formation_end_t = self.t()
        self.phase = "finish"

    # ================================================================ the tick
    async def tick_loop(self) -> None:
        """The fixed-rate loop. While it runs, telemetry is read only at the start of each tick
        (the links' readers are removed): one batch per tick instead of an event-loop wake-up per
        datagram (5 000/s at 100 vehicles and 50 Hz), so nothing competes with the tick for its
        start time. Acknowledgements awaited by other tasks then arrive within one period."""
        loop = asyncio.get_running_loop()
        for link in self.links.values():
            loop.remove_reader(link.fileno())
        try:
            await self._tick_loop()
        finally:
            if not self._links_closed:
                for link in self.links.values():
                    loop.add_reader(link.fileno(), self._on_readable, link)

    async def _tick_loop(self) -> None:
        dt = 1.0 / self.opt.rate
        nxt = self.now()
        last = None
        while not self._stop_ticker:
            now = self.now()
            if last is not None:
                self.loop_periods.append(now - last)
            try:
                self.tick(now, (now - last) if last else dt)
            except Exception as exc:          # never let one bad tick stop the stream
                self.event("error", f"tick failed: {type(exc).__name__}: {exc}")
            self.tick_work.append(self.now() - now)
            last = now
            nxt += dt
            delay = nxt - self.now()
            if delay < -dt:
                self.overruns += 1
                nxt = self.now()
                delay = 0.0
            await asyncio.sleep(max(0.0, delay))

    def tick(self, now: float, dt: float) -> None:
        t_in = self.now()
        for link in self.links.values():          # freshest telemetry first (non-blocking)
            self._on_readable(link)
        now = self.now()
        self.part_times["drain"].append(now - t_in)
        self.tick_count += 1
        ms, dyn, opt = self.ms, self.dyn, self.opt
        t = self.t()
        form = self.phase == "formation"
        # --- measured states, staleness
        for v in self.vehicles:
            if v.sp_kind is not None and v.failsafe is None and v.age(now) > opt.stale_after and v.armed is not None:
                self.stale_failsafe(v, now)
        if getattr(self, "_row", None) is None:
            self._row = {id(v): j for j, v in enumerate(self.vehicles)}   # vehicle -> row of the batch arrays
        P, V, has = self.mission_states()                             # (K, 3) each, once per tick
        Xv = self.states_from(P, V)                                     # (K, n) mission states
        self._tick_states = (P, V, has)
        row = self._row
        leaders_sh: dict[int, Shared] = {}
        XL = None
        XLm = {}
        if form:
            XL = self.leader_ref(t)                                    # (N, n) references x_0k(t)
            for k in range(ms.top.N):
                v = self.leaders.get(k)
                if v is None:
                    leaders_sh[k] = Shared(XL[k], t)                   # virtual leader: exact (2)
                elif has[row[id(v)]]:
                    XLm[k] = Xv[row[id(v)]]
                    leaders_sh[k] = Shared(XLm[k], v.local_t - self.t_form)
        fol_sh: dict[int, Shared] = {}
        X = np.zeros((ms.top.M, dyn.n))
        for i, v in self.followers.items():
            if not has[row[id(v)]]:
                continue
            X[i] = Xv[row[id(v)]]
            if form:
                # what follower i shares: x_i - h_i at the time it was measured, with that stamp
                fol_sh[i] = self.controllers[i].shared(v.local_t - self.t_form, X[i])
        # --- protocol (6) per follower and setpoints
        U = np.full((ms.top.M, dyn.m), np.nan)
        SP = np.full((ms.top.M, 2), np.nan)
        ERR = np.full(ms.top.M, np.nan)          # ||p_i - h_i,p - p_0k|| (m)
        ERRX = np.full(ms.top.M, np.nan)         # ||x_i - h_i - x_0k|| (the paper's norm, as tvgf simulate)
        CLIP = np.zeros(ms.top.M)
        tb = self.time_boot_ms()
        pidx = list(dyn.position_index)
        flying: list[int] = []                    # followers that get a formation setpoint this tick
        for i, v in self.followers.items():
            if form and v.sp_kind == "formation":
                out = self.controllers[i].control(t, X[i], fol_sh, leaders_sh)
                U[i] = out.u
                k = ms.top.group_of[i]
                xl = XLm.get(k, XL[k] if k not in self.leaders else None)
                if xl is not None:        # measured tracking error, h_i at the measurement's own time
                    e = fol_sh[i].z - xl
                    ERR[i] = float(np.linalg.norm(e[pidx]))
                    ERRX[i] = float(np.linalg.norm(e))
                if out.leader_stale:
                    self.hold_group(k, f"pinned leader {ms.leader_names[k]} stale (no state within "
                                       f"{opt.stale_after:g} s)")
                    continue
                flying.append(i)
            elif v.sp_kind is not None:
                self.send_sp(v, self.hold_setpoint(v, tb), now)
        if flying:
            fi = np.array(flying)
            # model (21): p' = v, v' = beta1 p + beta2 v + u; the setpoint is the acceleration it asks for
            acc = (X[fi] @ dyn.A.T + U[fi] @ dyn.B.T)[:, list(dyn.velocity_index)]
            vs_f = [self.followers[i] for i in flying]
            rows = np.array([row[id(v)] for v in vs_f])
            msgs, sp, clipped = self.formation_setpoints(vs_f, acc, P[rows], V[rows], tb)
            SP[fi] = sp
            CLIP[fi] = clipped
            Uf = U[fi]
            self.effort += float(np.sum(Uf * Uf)) * dt
            for v, msg, c in zip(vs_f, msgs, clipped):
                v.clipped += int(c)
                self.send_sp(v, msg, now)
        for k, v in self.leaders.items():
            if form and v.sp_kind == "leader":
                self.send_sp(v, self.leader_setpoint(v, XL[k], tb), now)
            elif v.sp_kind is not None:
                self.send_sp(v, self.hold_setpoint(v, tb), now)
        if form:
            self.last_err, self.last_errx = ERR, ERRX
        t_c = self.now()
        self.part_times["control"].append(t_c - now)
        # --- safety: distances, geofence
        self.safety(t, now, dt, form)
        t_s = self.now()
        self.part_times["safety"].append(t_s - t_c)
        # --- record
        if self.rec.columns is None:
            self._columns()
        self.record(t, now, dt, X, U, SP, ERR, CLIP, XL)
        self.part_times["record"].append(self.now() - t_s)

    def formation_setpoints(self, vs: list[Vehicle], acc: np.ndarray, P: np.ndarray, V: np.ndarray, tb: int):
        """(messages, horizontal setpoints (F, 2) in the mission frame, clipped (F,)) for followers vs.

        acc (F, m): (A x + B u)_v of model (21); P, V (F, 3) their mission-frame positions and
        velocities. accel: a clipped to max_acceleration (and no speed-up beyond max_velocity);
        velocity: v_sp = v + a / k_v (k_v = the vehicle's velocity-loop P gain), |v_sp| <= max_velocity.
        Every setpoint is a whole vector (PX4's and ArduCopter's documented inputs); when the model
        has no vertical axis the bridge holds the formation plane's altitude itself (a PD on a_z, a P
        on v_z, :mod:`gcs.bridge.setpoints`). The arithmetic is done for all followers at once; the
        messages go out one per vehicle."""
        opt = self.opt
        F = len(vs)
        rows = np.array([self._row[id(v)] for v in vs])
        R = self._R[rows]                                               # (F, 3, 3) local -> mission
        a3 = np.zeros((F, 3))
        a3[:, self.axes] = acc
        hold_alt = 2 not in self.axes
        if opt.setpoint == "accel":
            ah, clipped = spt.clip_accel(a3[:, :2], V[:, :2], opt.max_acceleration, opt.max_velocity)
            a3[:, :2] = ah
            if hold_alt:
                a3[:, 2] = spt.altitude_accel(-opt.altitude, P[:, 2], V[:, 2])
            al = np.einsum("fji,fj->fi", R, a3)                         # R^T a: each vehicle's local NED
            msgs = []
            for j, v in enumerate(vs):
                v.last_acc = a3[j]
                msgs.append(spt.message(v.sysid, v.compid, tb, spt.MASK_ACCEL, a=al[j]))
            return msgs, ah, clipped
        kv = np.array([opt.velocity_gain or v.autopilot.velocity_gain for v in vs])[:, None]
        vsp = V + a3 / kv
        vh_sp, clipped = spt.clip_velocity(vsp[:, :2], opt.max_velocity)
        vsp[:, :2] = vh_sp
        if hold_alt:
            vsp[:, 2] = spt.altitude_velocity(-opt.altitude, P[:, 2])
        last_acc = (vsp - V) * kv
        vl = np.einsum("fji,fj->fi", R, vsp)
        msgs = []
        for j, v in enumerate(vs):
            v.last_acc = last_acc[j]
            msgs.append(spt.message(v.sysid, v.compid, tb, spt.MASK_VELOCITY, v=vl[j]))
        return msgs, vh_sp, clipped

    def hold_setpoint(self, v: Vehicle, tb: int):
        v.last_acc = np.zeros(3)
        return spt.message(v.sysid, v.compid, tb, spt.MASK_POSITION, p=v.frame.to_local(v.hold_target))

    def leader_setpoint(self, v: Vehicle, xref: np.ndarray, tb: int):
        """Position-velocity-acceleration along x_0k(t); the acceleration is (A x_0k)_v."""
        dyn = self.dyn
        p = np.array([0.0, 0.0, -self.opt.altitude])
        vel, acc = np.zeros(3), np.zeros(3)
        xd = dyn.A @ xref
        for c, (pi, vi) in enumerate(zip(dyn.position_index, dyn.velocity_index)):
            k = self.axes[c]
            p[k] = xref[pi] - (self.opt.altitude if k == 2 else 0.0)
            vel[k], acc[k] = xref[vi], xd[vi]
        v.last_acc = acc.copy()
        return spt.message(v.sysid, v.compid, tb, spt.MASK_PVA, p=v.frame.to_local(p),
                           v=v.frame.vec_to_local(vel), a=v.frame.vec_to_local(acc))

    def send_sp(self, v: Vehicle, msg, now: float) -> None:
        if v.last_sp_sent is not None and v.in_offboard():
            gap = now - v.last_sp_sent
            if gap > v.max_sp_gap:
                v.max_sp_gap = gap
            if gap > 0.1:
                v.sp_gaps_over += 1
        v.link.send(msg, v.sysid)
        v.last_sp_sent = now
        v.sp_sent += 1

    # ================================================================ safety
    def hold(self, v: Vehicle, reason: str) -> None:
        """Keep v in offboard on a position setpoint where it is now (latched)."""
        if v.held is not None or v.sp_kind is None:
            return
        p, _ = v.mission_pos_vel()
        v.hold_target = p.copy() if v.frame else v.hold_target
        v.sp_kind = "hold"
        v.held = reason

    def hold_group(self, k: int, reason: str) -> None:
        if k in self.held_groups:
            return
        self.held_groups[k] = reason
        self.event("failsafe", f"group {self.ms.top.group_names[k]} holds: {reason}")
        for i in self.ms.top.members(k):
            self.hold(self.followers[int(i)], f"group hold: {reason}")
        if k in self.leaders:
            self.hold(self.leaders[k], f"group hold: {reason}")

    def group_of_vehicle(self, v: Vehicle) -> int:
        return int(self.ms.top.group_of[v.index]) if v.role == "follower" else v.index

    def stale_failsafe(self, v: Vehicle, now: float) -> None:
        reason = f"telemetry stale ({v.age(now):.2f} s > {self.opt.stale_after:g} s without a position)"
        v.failsafe = reason
        self.event("failsafe", f"{reason}; commanding {self.opt.on_stale.upper()}", v)
        self.hold(v, reason)
        asyncio.get_running_loop().create_task(self._failsafe_mode(v, self.opt.on_stale))
        self.hold_group(self.group_of_vehicle(v), f"vehicle {v.name} {reason}")

    async def _failsafe_mode(self, v: Vehicle, what: str) -> None:
        """Keep asking (every 0.5 s, for as long as the flight lasts) until the vehicle confirms."""
        cmd = M.MAV_CMD_NAV_LAND if what == "land" else None
        while not self._stop_ticker:
            if v.autopilot.is_mode(v.custom_mode, what) or not v.armed:
                if v.in_offboard() is False:
                    v.sp_kind = None
                return
            if cmd is not None:
                await self.command(v, cmd, [], retries=1, interval=0.5)
            else:
                await self.command(v, M.MAV_CMD_DO_SET_MODE, v.autopilot.mode_params(what), retries=1)
            await asyncio.sleep(0.2)

    def safety(self, t: float, now: float, dt: float, form: bool) -> None:
        opt = self.opt
        vs = self.vehicles
        P, _, has = self._tick_states                                   # this tick's batch (tick())
        P = np.where(has[:, None], P, 0.0)
        valid = has & np.array([v.sp_kind is not None and v.failsafe is None for v in vs])
        if not hasattr(self, "mon_all"):
            labels = [self.group_of_vehicle(v) for v in vs]
            self.mon_all = DistanceMonitor([v.name for v in vs], labels, self.ms.top.group_names)
            fidx = [j for j, v in enumerate(vs) if v.role == "follower"]
            self.fidx = fidx
            self.mon_f = DistanceMonitor([vs[j].name for j in fidx], [labels[j] for j in fidx],
                                         self.ms.top.group_names)
        if form:
            gm, bm, d = self.mon_all.update(t, P, dt, self.ms.r_min, valid)
            self.dmin_f = self.mon_f.update(t, P[self.fidx], dt, self.ms.r_min, valid[self.fidx])[:2]
            r = self.ms.r_min
            for a, b, dist in self.mon_all.pairs_below(d, r + opt.warn_margin):
                va, vb = vs[a], vs[b]
                key = (a, b)
                if dist < r:
                    if ("rmin",) + key not in self.warned_pairs:
                        self.warned_pairs.add(("rmin",) + key)
                        act = {"hold": "holding both", "warn": "warning only", "land": "landing both"}[opt.on_rmin]
                        kind = "warn" if opt.on_rmin == "warn" else "failsafe"
                        self.event(kind, f"{va.name}-{vb.name} {dist:.2f} m < r_min {r:g} m: {act}")
                        for vv in (va, vb):
                            if opt.on_rmin == "hold":
                                self.hold(vv, f"below r_min with {vb.name if vv is va else va.name}")
                            elif opt.on_rmin == "land":
                                vv.failsafe = f"below r_min ({dist:.2f} m)"
                                self.hold(vv, vv.failsafe)
                                asyncio.get_running_loop().create_task(self._failsafe_mode(vv, "land"))
                elif key not in self.warned_pairs:
                    self.warned_pairs.add(key)
                    self.event("warn", f"{va.name}-{vb.name} {dist:.2f} m < r_min + margin = {r + opt.warn_margin:g} m")
        out = valid & outside_geofence(P, opt.geofence_radius)
        for j in np.flatnonzero(out):
            v = vs[j]
            if v.held is None:
                self.event("failsafe", f"outside the geofence ({np.hypot(*P[j, :2]):.1f} m > "
                                       f"{opt.geofence_radius:g} m from the origin): holding", v)
                self.hold(v, "geofence")
                self.held_groups.setdefault(-1, "geofence")

    # ================================================================ records
    def _columns(self) -> None:
        cols = ["t", "wall", "phase", "loop_dt"]
        text = {"phase"}
        for v in self.vehicles:
            cols += [f"{v.name}.{c}" for c in ("n", "e", "d", "vn", "ve", "age")]
            if v.role == "follower":
                cols += [f"{v.name}.{c}" for c in ("ux", "uy", "spx", "spy", "err", "clip", "state")]
                text.add(f"{v.name}.state")
            else:
                cols += [f"{v.name}.refn", f"{v.name}.refe"]
        cols += [f"dmin.{g}" for g in self.ms.top.group_names] + ["dmin.between"]
        self.rec.set_columns(cols, text)

    def record(self, t, now, dt, X, U, SP, ERR, CLIP, XL) -> None:
        row = [t, time.time(), self.phase, dt]
        dyn = self.dyn
        P, V, has = self._tick_states
        for j, v in enumerate(self.vehicles):
            if has[j]:
                p, vel = P[j], V[j]
                row += [p[0], p[1], p[2], vel[0], vel[1], min(v.age(now), 99.0)]
            else:
                row += [math.nan] * 5 + [99.0]
            if v.role == "follower":
                i = v.index
                u = U[i] if dyn.m >= 2 else np.array([U[i, 0], math.nan])
                st = "X" if v.failsafe else ("H" if v.held else ("F" if v.sp_kind == "formation" else "-"))
                row += [u[0], u[1], SP[i, 0], SP[i, 1], ERR[i], CLIP[i], st]
            else:
                if XL is not None:
                    ref = [XL[v.index][dyn.position_index[c]] for c in range(min(2, len(dyn.position_index)))]
                    row += (ref + [math.nan, math.nan])[:2]
                else:
                    row += [math.nan, math.nan]
        dm = getattr(self, "dmin_f", None)
        if dm is not None and self.phase == "formation":
            row += [float(x) for x in dm[0]] + [float(dm[1])]
        else:
            row += [math.nan] * (self.ms.top.N + 1)
        self.rec.row(tuple(row))

    # ================================================================ finish
    async def finish(self, reason: str) -> None:
        """Hold everything that streams, then land (or switch to the autopilot's hold)."""
        self.phase = "finish"
        for v in self.vehicles:
            if v.sp_kind is not None and v.held is None:
                self.hold(v, f"finish ({reason})")
        airborne = [v for v in self.vehicles if v.armed and v.failsafe is None]
        on_ground = [v for v in airborne if v.landed_state == M.MAV_LANDED_STATE_ON_GROUND]
        flying = [v for v in airborne if v not in on_ground]
        if on_ground:
            await asyncio.gather(*(self.disarm(v) for v in on_ground))
        what = "hold" if (self.opt.on_finish == "hold" and reason == "completed") else "land"
        if flying:
            self.log(f"{'landing' if what == 'land' else 'holding'} {len(flying)} vehicle(s) ({reason})")
        await asyncio.gather(*(self._finish_one(v, what) for v in flying))
        # failsafed vehicles: make sure they land too
        fs = [v for v in self.vehicles if v.failsafe is not None and v.armed]
        if what == "land" and fs:
            await asyncio.gather(*(self._finish_one(v, "land") for v in fs))
        if what == "land":
            end = self.now() + self.opt.land_timeout
            ground_since: dict[int, float] = {}
            disarming: set[int] = set()

            def alive(v):
                return v.hb_time is not None and self.now() - v.hb_time < 3.0
            while self.now() < end and any(v.armed for v in self.vehicles if alive(v)):
                for v in self.vehicles:
                    if v.armed and v.landed_state == M.MAV_LANDED_STATE_ON_GROUND:
                        t0 = ground_since.setdefault(id(v), self.now())
                        if self.now() - t0 > 3.0 and id(v) not in disarming:   # autopilot did not auto-disarm
                            disarming.add(id(v))
                            asyncio.get_running_loop().create_task(self.disarm(v))
                await asyncio.sleep(0.2)
            left = [v.name for v in self.vehicles if v.armed]
            if left:
                self.event("warn", f"still armed (not confirmed landed) after {self.opt.land_timeout:g} s: "
                                   f"{', '.join(left)}")
            else:
                self.log("all vehicles landed and disarmed")

    async def _finish_one(self, v: Vehicle, what: str) -> None:
        end = self.now() + 10.0
        while self.now() < end:
            if what == "land":
                res = await self.command(v, M.MAV_CMD_NAV_LAND, [], retries=4)
                ok_mode = v.autopilot.is_mode(v.custom_mode, "land") or not v.armed
            else:
                res = await self.command(v, M.MAV_CMD_DO_SET_MODE, v.autopilot.mode_params("hold"), retries=4)
                ok_mode = v.autopilot.is_mode(v.custom_mode, "hold")
            t_ack = self.now()
            while res == M.MAV_RESULT_ACCEPTED and self.now() - t_ack < 1.5 and not ok_mode:
                await asyncio.sleep(0.05)
                ok_mode = v.autopilot.is_mode(v.custom_mode, what) or (what == "land" and not v.armed)
            if ok_mode:
                v.sp_kind = None                    # out of offboard: the stream may stop
                return
            await asyncio.sleep(0.2)
        self.event("warn", f"{what} not confirmed (mode {v.mode_name})", v)

    # ================================================================ summary
    def summary(self, status: str, exit_code: int) -> dict:
        ms = self.ms
        per = np.array(self.loop_periods) if self.loop_periods else np.array([np.nan])
        gnames = ms.top.group_names
        mon_f = getattr(self, "mon_f", None)
        mon_a = getattr(self, "mon_all", None)
        fe = self.last_err if self.last_err is not None else np.full(ms.top.M, np.nan)
        fx = self.last_errx if self.last_err is not None else np.full(ms.top.M, np.nan)
        fe_group = {gnames[k]: _nanmax(fe[ms.top.members(k)]) for k in range(ms.top.N)}
        lost = sum(sum(l.lost.values()) for l in self.links.values())
        rx = sum(sum(l.received.values()) for l in self.links.values())
        below = any(m["value"] is not None and m["value"] < ms.r_min for m in (mon_f.min_group if mon_f else [])) \
            or (mon_f is not None and mon_f.min_between["value"] is not None and mon_f.min_between["value"] < ms.r_min)
        fmax = _nanmax(fe)
        reached = bool(self.formation_started and self.formation_end_t is not None and fmax is not None
                       and not np.isnan(fe).any() and fmax <= self.opt.tolerance and not below)
        out = {
            "mission": ms.name,
            "backend": self.backend,
            "status": status,
            "exit_code": exit_code,
            "formation_reached": reached,
            "tolerance": self.opt.tolerance,
            "r_min": ms.r_min,
            "criterion": "formation reached: final_position_error_max <= tolerance (m) and no follower "
                         "distance below r_min",
            "final_position_error_max": fmax,
            "final_position_error": {ms.top.follower_names[i]: _f(fe[i]) for i in range(ms.top.M)},
            "final_error_group": fe_group,
            "final_error_max": _nanmax(fx),
            "final_error": {ms.top.follower_names[i]: _f(fx[i]) for i in range(ms.top.M)},
            "min_distance": {
                "groups": {gnames[k]: mon_f.min_group[k] for k in range(ms.top.N)} if mon_f else {},
                "between_groups": mon_f.min_between if mon_f else None,
            },
            "min_distance_vehicles": {
                "groups": {gnames[k]: mon_a.min_group[k] for k in range(ms.top.N)} if mon_a else {},
                "between_groups": mon_a.min_between if mon_a else None,
            },
            "time_below_rmin": {gnames[k]: float(mon_f.time_below[k]) if mon_f else 0.0 for k in range(ms.top.N)},
            "time_below_rmin_between": float(mon_f.time_below_between) if mon_f else 0.0,
            "control_effort": self.effort,
            "duration": self.formation_end_t if self.formation_end_t is not None else
            (self.t() if self.t_form is not None else 0.0),
            "rate": self.opt.rate,
            "altitude": self.opt.altitude,
            "setpoint": self.opt.setpoint,
            "clipped_ticks": {v.name: v.clipped for v in self.vehicles if v.role == "follower"},
            "clipping_note": "clipped setpoints void the Theorem 1 guarantee for the ticks concerned",
            "preflight": self.preflight,
            "forced": self.forced,
            "held_groups": {("geofence" if k < 0 else gnames[k]): r for k, r in self.held_groups.items()},
            "failsafes": [{"t": e["t"], "vehicle": e["vehicle"], "reason": e["text"]} for e in self.failsafes],
            "link": {
                "messages_received": rx,
                "messages_lost": lost,
                "loss_fraction": lost / (rx + lost) if rx + lost else 0.0,
                "unsigned_rejected": sum(l.unsigned_rejected for l in self.links.values()),
                "bad_frames": sum(l.bad for l in self.links.values()),
                "setpoints_sent": sum(v.sp_sent for v in self.vehicles),
                "setpoint_gap_max": max((v.max_sp_gap for v in self.vehicles), default=0.0),
                "setpoint_gaps_over_100ms": sum(v.sp_gaps_over for v in self.vehicles),
                "setpoint_gap_limit": STREAM_GAP_LIMIT,
                "signed": self.opt.key is not None,
                "per_vehicle": {v.name: {"sysid": v.sysid,
                                         "received": v.link.received.get(v.sysid, 0) if v.link else None,
                                         "lost": v.link.lost.get(v.sysid, 0) if v.link else None,
                                         "max_setpoint_gap": v.max_sp_gap}
                                for v in self.vehicles},
            },
            "loop": {"ticks": self.tick_count, "period_p50": _f(np.nanpercentile(per, 50)),
                     "period_p99": _f(np.nanpercentile(per, 99)), "period_max": _f(np.nanmax(per)),
                     "nominal": 1.0 / self.opt.rate, "overruns": self.overruns,
                     "scheduling": getattr(self, "scheduling", "normal priority"),
                     "tick_work_p50": _f(np.percentile(self.tick_work, 50)) if self.tick_work else None,
                     "tick_work_p99": _f(np.percentile(self.tick_work, 99)) if self.tick_work else None,
                     "tick_parts_p50": {k: _f(np.percentile(v, 50)) if v else None
                                        for k, v in self.part_times.items()},
                     "tick_parts_p99": {k: _f(np.percentile(v, 99)) if v else None
                                        for k, v in self.part_times.items()}},
            "autopilot": {v.name: (v.autopilot.kind if v.autopilot else None) for v in self.vehicles},
            "formation_mode": dict(getattr(self, "formation_modes", {})),
            "landed_at_end": {v.name: bool(v.landed()) for v in self.vehicles if v.hb_time is not None},
            "armed_at_end": [v.name for v in self.vehicles if v.armed],
            "run_folder": os.path.abspath(self.rec.folder),
        }
        out.update(self.opt.extra_summary)
        return out

    # ================================================================ main
    async def fly(self) -> int:
        loop = asyncio.get_running_loop()
        main = asyncio.current_task()
        status, code, err = "completed", 0, None

        def on_sigint():
            self.interrupted += 1
            if self.interrupted == 1:
                self.log("\nCtrl-C: stopping the formation, landing everything (Ctrl-C twice more to quit "
                         "without waiting)")
                main.cancel()
            elif self.interrupted >= 3:
                try:                       # quitting without waiting: the run folder still gets its summary
                    summ = self.summary("interrupted", 130)
                    summ["error"] = "quit without waiting for the landing (third Ctrl-C)"
                    summ["landing_confirmed"] = False
                    self.rec.write_json("summary.json", summ)
                except Exception:
                    pass
                self.rec.flush()
                self.tlog.close()
                os._exit(130)
            else:
                self.log("landing in progress; Ctrl-C once more exits without waiting")
        try:
            loop.add_signal_handler(signal.SIGINT, on_sigint)
            loop.add_signal_handler(signal.SIGTERM, on_sigint)
        except (NotImplementedError, RuntimeError):
            pass
        hb = None
        self.rec.write_mission(self.ms.path)
        self.scheduling = "normal priority"
        if self.opt.realtime:
            self.scheduling = realtime_priority()
            self.event("info" if self.scheduling.startswith("SCHED_RR") else "warn",
                       f"--realtime: {self.scheduling}")
        try:
            try:
                self.open_links()
                hb = loop.create_task(self.heartbeat_task())
                await self.connect()
                self.run_preflight("ground")
                self.phase = "arm"
                self.log("arming ...")
                await all_or_fail(self.arm(v) for v in self.vehicles)
                self.log("taking off ...")
                self.phase = "takeoff"
                await all_or_fail(self.takeoff(v) for v in self.vehicles)
                # hover preflight BEFORE the offboard switch: it blocks the loop for ~1 s, which must
                # not happen while the setpoint stream is what keeps a vehicle in offboard.
                rep = self.run_preflight("hover")
                self.setup_controllers(rep)
                await self.enter_offboard()
                await self.formation()
            except asyncio.CancelledError:
                status, code = "interrupted", 130
                self.event("info", "interrupted (SIGINT/SIGTERM)")
            except PreflightFailed as exc:
                status, code, err = "preflight_failed", 1, str(exc)
                self.event("error", str(exc))
            except FlightError as exc:
                status, code, err = "aborted", 1, str(exc)
                self.event("error", str(exc))
            # ---- finish on every path
            try:
                if self.vehicles:
                    await self.finish(status)
            except asyncio.CancelledError:
                self.event("warn", "finish interrupted")
        finally:
            self._stop_ticker = True
            if self.ticker is not None:
                self.ticker.cancel()
                try:
                    await self.ticker
                except (asyncio.CancelledError, Exception):
                    pass
            if hb is not None:
                hb.cancel()
            summ = self.summary(status, code)
            if status == "completed" and not summ["formation_reached"]:
                code = 1
                summ["exit_code"] = 1
            if err:
                summ["error"] = err
            self.status = summ
            self.rec.write_json("summary.json", summ)
            self.rec.close()
            self.tlog.close()
            self.close_links()
            try:
                loop.remove_signal_handler(signal.SIGINT)
                loop.remove_signal_handler(signal.SIGTERM)
            except Exception:
                pass
        return code


async def all_or_fail(coros) -> None:
    """Run coroutines together; on the first exception cancel the others and raise it."""
    tasks = [asyncio.ensure_future(c) for c in coros]
    try:
        done, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_EXCEPTION)
    except asyncio.CancelledError:
        for t in tasks:
            t.cancel()
        raise
    for t in pending:
        t.cancel()
    if pending:
        await asyncio.wait(pending)
    for t in tasks:
        if t.done() and not t.cancelled() and t.exception() is not None:
            raise t.exception()


def _f(x):
    try:
        x = float(x)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _nanmax(a):
    a = np.asarray(a, dtype=float)
    if a.size == 0 or np.all(np.isnan(a)):
        return None
    return float(np.nanmax(a))
