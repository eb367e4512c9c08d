"""One flight of a mission over MAVLink: the phases in order, on one asyncio event loop.

:meth:`Flight.fly` (returns the exit status: 0 formation reached, 1 not, 130 interrupted):

1. **connect** (:mod:`.connect`): every vehicle heard, with a position, an origin, a GPS fix;
2. **preflight (ground)** (:mod:`.preflight`): nothing arms unless it passes (or ``--force``);
3. **arm**, then **take off** to the formation plane (:mod:`.actions`);
4. **preflight (hover)**: the hover states are the formation's initial states (t = 0);
5. **offboard**: position holds stream for ``stream_lead_s`` (the ticker, :mod:`.ticker`), then
   OFFBOARD (PX4) / GUIDED (ArduCopter) is requested; the stream never stops while a vehicle is in it;
6. **formation**: protocol (6) per follower for ``duration_s`` (:mod:`.formation_loop`);
7. **finish** (:mod:`.finish`, on every path): hold, then land (or hold).

Sharded (``opt.shard``, issue 12, docs/sharding.md): the flight connects to and flies only its own
vehicles (its groups' followers and leader vehicles); the other shards' followers are remote
agents whose shared z_j = x_j - h_j arrive over Zenoh (:class:`gcs.bridge.share.Share`). Every
phase ends at a barrier of all shards (connected, armed, airborne, entry, formation, finish;
:meth:`Share.barrier`): a shard that does not arrive within ``barrier_timeout_s``, or that has sent
nothing for ``SHARD_SILENT_S`` (shards re-publish their phase at 1 Hz, :meth:`Share.keepalive`),
aborts this one (FlightError naming it: the finish lands our vehicles, exit 1). The formation clock is common: the
coordinator (the partition's first shard) proposes t0 = its wall clock + ``t0_lead_s`` once every
shard is at the formation barrier, carried in its phase sample; every shard starts its formation
time t = 0 at that instant, read on its own wall clock corrected by the skew measured against the
coordinator from the phase samples (:meth:`Share.clock`; summary.json ``shard.clock`` and
``t0_skew_correction_s``).

The GCS HEARTBEAT (1 Hz) and the ticker are tasks of the flight; every task it starts is awaited or
cancelled before :meth:`fly` returns. The transport is injected (:mod:`.transport`). Frames: the
mission's NED about ``flight.origin``; each vehicle's setpoints in its own local NED
(:mod:`.geodesy`). The run folder is written as the flight goes (:mod:`.records`).
"""
from __future__ import annotations

import asyncio
import dataclasses
import os
import signal
import sys
import time

import numpy as np

from gcs.bridge import actions, entry
from gcs.bridge.connect import ask, connect
from gcs.bridge.drift_monitor import DriftMonitor
from gcs.bridge.finish import finish
from gcs.bridge.formation_loop import AXIS, FormationLoop, model_states
from gcs.bridge.geodesy import MissionFrame
from gcs.bridge.link import TlogWriter
from gcs.bridge.options import Backend, FinishAction, FlyOptions, LoopKind
from gcs.bridge.preflight import PreflightWorker, measured_initial, own_states, run_preflight
from gcs.bridge.realtime import freeze_heap, realtime_priority, single_thread_blas
from gcs.bridge.records import RunRecorder, TickTable
from gcs.bridge.streams import StreamRequests
from gcs.bridge.summary import build_summary, shard_block
from gcs.bridge.supervisor import Supervisor
from gcs.bridge.ticker import Ticker
from gcs.bridge.vehicle import SetpointKind, Vehicle
from gcs.errors import FlightError, InputError, PreflightFailed

__all__ = ["Flight", "all_or_fail"]

HEARTBEAT_PERIOD_S = 1.0        # autopilots send HEARTBEAT at 1 Hz
HEARTBEATS_MISSED = 3           # heartbeat periods without one before a link counts as lost
SHARD_SILENT_S = 3.0            # sharded: a shard silent this long (3 of its 1-Hz keepalives) is gone


def agreed_settings(mission, opt: FlyOptions) -> dict:
    """What every process of a sharded flight must share, carried in its phase samples and compared
    at each barrier (:class:`gcs.bridge.share.Share`, ``agree``): the mission file's digest (16 hex
    digits of SHA-256 of its bytes: the topology, formations, gains and r_min are in it; a vehicle
    URL that differs per process is given with ``--connect``), and the options the loop and its
    certificate rest on: the rate (the sampled loop's period), the loop, the formation's duration,
    altitude and tolerance, the entry, stale_after, the shared states' assumed latency and batch mode.
    Not compared: the setpoint mode and the autopilot (a process may fly other vehicles) and the
    local failsafe choices (--on-stale, --on-rmin, --on-finish)."""
    import hashlib
    try:
        with open(mission.path, "rb") as fh:
            digest = hashlib.sha256(fh.read()).hexdigest()[:16]
    except (OSError, TypeError):
        digest = "unreadable"
    so = opt.shard
    return {"mission": digest, "rate_hz": float(opt.rate_hz), "loop": opt.loop.value,
            "duration_s": float(opt.duration_s), "altitude_m": float(opt.altitude_m),
            "tolerance_m": float(opt.tolerance_m), "entry": bool(opt.entry), "stale_after_s": float(opt.stale_after_s),
            "share_latency_s": float(so.share_latency_s), "batch": bool(so.batch), "signed": so.key is not None}


class Flight:
    """One flight of ``mission`` with ``opt``; ``transport`` None: the one ``opt.backend`` names."""

    def __init__(self, mission, opt: FlyOptions, transport=None):
        self.ms, self.opt = mission, opt
        single_thread_blas()                 # no BLAS worker-thread stalls in the loop
        dyn = mission.dyn
        if dyn.velocity_index is None:
            raise InputError("dynamics: tvgf fly needs a model with positions and velocities (preset uav)")
        if any(a not in AXIS for a in dyn.position_axes):
            raise InputError(f"dynamics.axes: expected NED axes (north, east, down), got {dyn.position_axes}")
        self.axes = [AXIS[a] for a in dyn.position_axes]
        o = mission.flight.origin
        self.mframe = MissionFrame(o.lat, o.lon, o.alt)
        self.rec = RunRecorder(opt.out_dir)
        self.tlog = TlogWriter(self.rec.path("telemetry.tlog"))
        self.transport = transport or self._default_transport()
        self.transport.on_event = self.event
        self.vehicles: list[Vehicle] = []
        self.followers: dict[int, Vehicle] = {}
        self.leaders: dict[int, Vehicle] = {}
        self.share = None
        self.partition = None
        self.shard_record: dict = {}
        self.onboard = False                 # this process is an onboard agent (tvgf agent)
        specs = list(mission.vehicles)
        top = mission.top
        own = np.ones(top.M, dtype=bool)
        #: the groups (k) whose leader is a real vehicle, in order: a sharded flight shares their
        #: measured states on the leader keys (Share.leader_names has this order)
        self.real_leader_groups = sorted({s_.index for s_ in specs if s_.role != "follower"})
        self.remote_leaders: list[int] = []   # positions in real_leader_groups flown by other shards
        if opt.shard is not None:
            from gcs.bridge.share import Partition
            if opt.assignment == "auto":
                raise InputError("--assignment auto: not with --shard (a shard flies the vehicles of its own groups)")
            self.partition = Partition.of_mission(opt.shard.spec, mission)
            own, self.needs = self.partition.plan(opt.shard.name, top)
            self.onboard = opt.shard.name in self.partition.onboard
            # a shard flies its groups' leader vehicles (also of a group whose followers all fly onboard);
            # an onboard agent flies its one follower, and no leader
            gi = {g: k for k, g in enumerate(top.group_names)}
            groups = {gi[g] for g in self.partition.groups.get(opt.shard.name, ())}
            if self.onboard:
                # an agent pinned to a real leader vehicle follows that leader's shared measured state
                # (its shard publishes it on the leader key; the leader stale rule holds the agent's
                # group when it stops): recorded, nothing refused
                real = {s_.index: s_.agent for s_ in specs if s_.role != "follower"}
                self.shard_record["pinned_real_leaders"] = sorted(
                    {real[k] for i in np.flatnonzero(own) for k in top.pins(int(i)) if k in real})
            specs = [s_ for s_ in specs if (own[s_.index] if s_.role == "follower" else s_.index in groups)]
            # summary.json shard (the partition's canonical form and digest, who flies onboard)
            self.shard_record.update({"partition_digest": self.partition.digest,
                                      "partition_canonical": self.partition.canonical,
                                      "onboard": sorted(self.partition.onboard), "agent": self.onboard})
        self.own_followers = np.flatnonzero(own)          # follower indices this process flies
        self.remote_followers = np.flatnonzero(~own)       # flown by other shards (their z_j over Zenoh)
        for spec in specs:
            v = Vehicle(spec, None, opt.urls[spec.agent], self.mframe)
            v.gcs_sysid = opt.source_system
            v.requests = StreamRequests(min(50.0, max(30.0, opt.rate_hz)), quiet_unused=not opt.forward)
            v.on_problem = lambda v_, text: self.event("warn", text, v_)
            self.vehicles.append(v)
            (self.followers if spec.role == "follower" else self.leaders)[spec.index] = v
        missing = [mission.top.follower_names[i] for i in self.own_followers if i not in self.followers]
        if missing:
            raise InputError(f"followers without a vehicle: {', '.join(missing)} (every follower must be flown)")
        if opt.shard is not None:
            from gcs.bridge.share import Share
            so = opt.shard
            self.agreed = agreed_settings(mission, opt)
            self.shard_record["agreed"] = dict(self.agreed)
            # every remote agent, not only the in-neighbours: the distance monitor and the safety
            # filter need the other shards' vehicles too (a subscription by region would scale better)
            try:
                self.share = Share(mission.name, so.name, self.partition, top.follower_names, mission.dyn.n,
                                   listen=so.listen, connect=so.connect, needs=None, batch=so.batch,
                                   max_future_s=max(0.5, so.t0_lead_s + 0.5), agree=self.agreed,
                                   leaders=[(mission.leader_names[k], top.group_names[k])
                                            for k in self.real_leader_groups], key=so.key)
                own_l = set(self.share.own_leaders)
                self.remote_leaders = [q for q in range(len(self.real_leader_groups)) if q not in own_l]
            except (InputError, FlightError):
                raise
            except Exception as exc:        # noqa: BLE001 - Zenoh could not open (a port taken): nothing flew
                raise FlightError(f"{'--agent' if self.onboard else '--shard'} {so.name}: the Zenoh session did not open "
                                  f"(listen {', '.join(so.listen) or '-'}): {exc}") from None
        self.position_rate_hz = min(50.0, max(30.0, opt.rate_hz))
        self.x0_leaders = np.asarray(mission.x0_leaders, dtype=float)   # x_0k(0): the leaders' slots
        self.t0_mono = time.monotonic()
        self.t_form = None                   # monotonic s at formation t = 0
        self.drift = None                    # sharded: the peers' formation clocks (DriftMonitor), from t0
        self.phase = "connect"
        self.formation_loop: FormationLoop | None = None
        self.supervisor = Supervisor(self)
        self.ticker = Ticker(self)              # started by the offboard phase
        self._ticker_task = None
        self.table = None
        self.failsafes: list[dict] = []
        self.forced: list[str] = []
        self.preflight: dict = {}
        self.largest_stable_period_s = None     # from the hover preflight (gcs.bridge.period_monitor)
        self.formation_started = False
        self.formation_end_t = None
        self.formation_modes: dict = {}
        self.scheduling = "normal priority"
        self.interrupted = 0
        self.lost = None                     # why the watchdog aborted the flight
        self.preflight_worker = None
        self.stopping = False
        self.status = None
        self.barriers: dict = {}             # phase -> s waited at its barrier (sharded flights)
        self.formation_start_wall = None     # UNIX s of the first formation instant (t = 0)

    def _default_transport(self):
        opt = self.opt
        if opt.backend == Backend.MAVSDK:
            if opt.forward:
                raise InputError("--forward: not available with --backend mavsdk (it exposes no raw frames)")
            from gcs.bridge.mavsdk_transport import MavsdkTransport
            return MavsdkTransport(min(50.0, max(30.0, opt.rate_hz)), opt.key)
        from gcs.bridge.pymavlink_transport import PymavlinkTransport
        return PymavlinkTransport(opt.source_system, opt.key, opt.require_signed, self.tlog, opt.forward)

    # ================================================================ helpers
    def log(self, text: str) -> None:
        if not self.opt.quiet:
            print(text, file=sys.stderr if self.opt.json_out else sys.stdout, flush=True)

    def now(self) -> float:
        return time.monotonic()

    def t(self) -> float:
        """Formation time (s): 0 when the formation starts; NaN before."""
        return (self.now() - self.t_form) if self.t_form is not None else float("nan")

    def run_time_s(self) -> float:
        """Seconds since the flight started (connect)."""
        return self.now() - self.t0_mono

    def time_boot_ms(self) -> int:
        return int((self.now() - self.t0_mono) * 1000)

    def event(self, kind: str, text: str, v: Vehicle | None = None, **extra) -> None:
        ev = self.rec.event(kind, text, v.name if v else None, self.t() if self.t_form else None,
                            t_run=round(self.run_time_s(), 3), **extra)
        if kind == "failsafe":
            self.failsafes.append(ev)
        prefix = {"failsafe": "FAILSAFE", "warn": "warning", "override": "OVERRIDE", "error": "error"}.get(kind, "")
        self.log(f"[{'-' if self.t_form is None else f'{self.t():7.2f}'}] {prefix + ': ' if prefix else ''}"
                 f"{(v.name + ': ') if v else ''}{text}")

    def formation_states(self, P: np.ndarray, V: np.ndarray) -> np.ndarray:
        """Mission states x (K, n) from mission-frame positions and velocities (K, 3)."""
        return model_states(self.ms.dyn, self.axes, self.opt.altitude_m, P, V)

    # ================================================================ phases
    async def _heartbeat(self) -> None:
        """The GCS HEARTBEAT at 1 Hz (ArduCopter's GCS failsafe counts only these) and the stream
        requests that are due (:mod:`.streams`)."""
        while True:
            self.transport.heartbeat()
            self.transport.flush()
            if self.share is not None:
                self.share.keepalive()      # the other shards' barriers tell us alive from gone
                if self.drift is not None and self.phase == "formation":
                    for text in self.drift.update(self.t(), self.share.formation_clock()):
                        self.event("warn", text)
            now = self.now()
            for v in self.vehicles:
                if v.heartbeat_time_s is not None:
                    ask(self, v, now)
            await asyncio.sleep(1.0)

    async def _watchdog(self, main: asyncio.Task) -> None:
        """A vehicle that stops talking is noticed within ``stale_after_s`` in every phase: before the
        ticker runs the flight is aborted (the finish lands the others); from the hover on, the
        supervisor's stale-telemetry failsafe acts (its group holds)."""
        opt = self.opt
        while True:
            await asyncio.sleep(min(0.1, opt.stale_after_s / 4))
            if self.phase not in ("preflight", "arm", "takeoff"):
                continue
            now = self.now()
            for v in self.vehicles:
                # positions come at 30-50 Hz, HEARTBEATs at 1 Hz (PX4 cannot send them faster): a
                # heartbeat link counts as lost after HEARTBEATS_MISSED periods, as ground stations do
                # (one lost heartbeat on a 10 %-loss link is common, three in a row 1e-3)
                age = max(v.position_age_s(now), v.heartbeat_age_s(now) - HEARTBEATS_MISSED * HEARTBEAT_PERIOD_S)
                if age > opt.stale_after_s and v.failsafe is None:
                    v.failsafe = f"no telemetry for {age:.1f} s during the {self.phase} phase"
                    self.lost = f"vehicle {v.label()}: lost during the {self.phase} phase (no telemetry for " \
                                f"{age:.1f} s > stale_after {opt.stale_after_s:g} s)"
                    self.event("failsafe", self.lost)
                    main.cancel()
                    return

    async def _offboard(self, tasks: list) -> None:
        for v in self.vehicles:
            p, _ = v.mission_pos_vel()
            v.hold_target_m = np.array([p[0], p[1], -self.opt.altitude_m])
            v.setpoint_kind = SetpointKind.HOLD
        self.phase = "hover"
        await asyncio.sleep(0.05)                      # drain telemetry that queued while computing
        tasks.append(asyncio.get_running_loop().create_task(self.ticker.run()))
        await asyncio.sleep(self.opt.stream_lead_s)    # setpoints stream (> 2 Hz) before the switch
        results = await asyncio.gather(*(actions.set_mode(self, v, "offboard") for v in self.vehicles))
        bad = [v for v, ok in zip(self.vehicles, results) if not ok]
        if bad:
            raise FlightError("; ".join(f"vehicle {v.label()}: {v.autopilot.offboard_name} refused "
                                        f"(mode {v.mode_name}, {v.last_text()!r})" for v in bad))
        names = sorted({v.autopilot.offboard_name for v in self.vehicles})
        self.event("info", f"all {len(self.vehicles)} vehicles in {'/'.join(names)} "
                           f"({', '.join(sorted({v.autopilot.kind for v in self.vehicles}))})")

    def _setup_formation(self, rep) -> None:
        if rep.K is None:
            raise FlightError("no gain K: Algorithm 1 did not run (topology or (A, B) fails the preflight)")
        _, xL = measured_initial(self, ground=False)
        opt = self.opt
        # the largest constant period at which the certified loop is stable (gcs.bridge.period_monitor)
        self.largest_stable_period_s = (rep.json.get("sampled_loop") or {}).get("largest_stable_period_s")
        self.formation_loop = FormationLoop(
            self.ms, rep.K, xL, rate_hz=opt.rate_hz, duration_s=opt.duration_s, stale_after_s=opt.stale_after_s,
            altitude_m=opt.altitude_m, setpoint=opt.setpoint.value, max_velocity_m_s=opt.max_velocity_m_s,
            max_acceleration_m_s2=opt.max_acceleration_m_s2, loop=opt.loop.value,
            response=self.response(), adaptive_lead=opt.adaptive_lead)

    def response(self):
        """The vehicles' response to setpoints: the autopilot family's measured defaults
        (gcs.mavlink.modes.VehicleResponse), with the options' overrides. The measured loop (the
        paper's) cancels a drag only when it is given explicitly (``--vehicle-drag``)."""
        kinds = {v.autopilot.kind for v in self.vehicles if v.autopilot is not None}
        base = next(v.autopilot for v in self.vehicles if v.autopilot is not None).response if kinds else None
        if base is None:
            return None
        if len(kinds) > 1:
            self.event("warn", f"mixed autopilots {sorted(kinds)}: the first one's response model is used")
        opt = self.opt
        over = {k: getattr(opt, f) for k, f in (("drag_per_s", "vehicle_drag_per_s"), ("lead_s", "setpoint_lead_s"))
                if getattr(opt, f) is not None}
        if opt.setpoint_lead_s is not None:
            over["accel_lead_s"] = over["pva_lead_s"] = opt.setpoint_lead_s
        if opt.loop == LoopKind.MEASURED and opt.vehicle_drag_per_s is None:
            over["drag_per_s"] = 0.0
        return dataclasses.replace(base, **over)

    def status_line(self) -> str:
        """One line about the formation now: elapsed, worst tracking error, closest pairs, links."""
        tk, sup, now = self.ticker, self.supervisor, self.now()
        parts = [f"t={self.t():6.1f}/{self.opt.duration_s:g} s"]
        if tk.last_err is not None and np.isfinite(tk.last_err).any():
            i = int(np.nanargmax(tk.last_err))
            parts.append(f"worst error {self.ms.top.follower_names[i]} {tk.last_err[i]:.2f} m")
        mon = sup.monitor_followers
        mins = [(m["value"], m["a"], m["b"]) for m in mon.min_group if m["value"] is not None]
        if sup.dmin_followers is not None:
            gm, bm = sup.dmin_followers
            k = int(np.argmin(gm)) if len(gm) else None
            if k is not None and np.isfinite(gm[k]):
                parts.append(f"closest {self.ms.top.group_names[k]} {gm[k]:.2f} m")
            if np.isfinite(bm):
                parts.append(f"between groups {bm:.1f} m")
        elif mins:
            parts.append(f"closest {min(mins)[0]:.2f} m")
        live = sum(1 for v in self.vehicles if v.position_age_s(now) < self.opt.stale_after_s)
        parts.append(f"links {live}/{len(self.vehicles)}")
        held = sum(1 for v in self.vehicles if v.held is not None)
        if held:
            parts.append(f"held {held}")
        return " | ".join(parts)

    async def _status(self) -> None:
        """The live status line during the formation: every second on a terminal (overwritten in
        place), every 5 s as a line otherwise; nothing with --quiet."""
        tty = sys.stdout.isatty() and not self.opt.json_out
        out = sys.stderr if self.opt.json_out else sys.stdout
        k = 0
        while True:
            await asyncio.sleep(1.0)
            if self.opt.quiet or self.phase != "formation":
                continue
            k += 1
            if tty:
                print("\r" + self.status_line() + "\033[K", end="", file=out, flush=True)
            elif k % 5 == 0:
                print(self.status_line(), file=out, flush=True)

    def _offer_states(self, ground: bool) -> None:
        """Sharded flights: our followers' measured states, for the other processes' preflights
        (:meth:`gcs.bridge.share.Share.offer_states`; :func:`gcs.bridge.preflight.measured_initial`)."""
        if self.share is not None:
            self.share.offer_states(own_states(self, ground))

    async def _barrier(self, phase: str) -> None:
        """Sharded flights: wait until every shard has reached ``phase`` (FlightError naming the missing
        shards after ``barrier_timeout_s``: the finish then lands our vehicles, exit 1)."""
        if self.share is None:
            return
        t = self.t() if self.t_form is not None else 0.0
        waited = await self.share.barrier(phase, self.opt.shard.barrier_timeout_s, t=t, silent_s=SHARD_SILENT_S)
        self.barriers[phase] = round(waited, 3)
        self.event("info", f"{self.share.label}: every process at {phase} (waited {waited:.2f} s)")

    async def _agree_t0(self) -> float | None:
        """Sharded flights: the common formation start t0 as a monotonic instant of this process (the
        coordinator's wall-clock proposal converted with our own wall clock), after the formation
        barrier; None unsharded (t0 is now)."""
        if self.share is None:
            return None
        await self._barrier("formation")
        self.share.offer_states(None)            # the preflights are done: the phase samples shrink again
        so = self.opt.shard
        coord = self.partition.shards[0]
        # the skew checked: every peer's clock known to within the certified latency of shared
        # states, or their stamps (and so the ages the certificate assumed) cannot be trusted
        cc = self.share.clock_check(so.share_latency_s)
        self.shard_record["clock_check"] = {p: {**c, "uncertainty_s": round(c["uncertainty_s"], 6)} for p, c in cc.items()}
        bad = {p: c for p, c in cc.items() if not c["ok"]}
        if bad:
            p, c = sorted(bad.items())[0]
            raise FlightError(f"{self.share.label}: the clock of {p} is known to +-{c['uncertainty_s'] * 1e3:.1f} ms only "
                              f"({'two-way' if c['two_way'] else 'one-way'} estimate), more than the certified "
                              f"--share-latency-ms {so.share_latency_s * 1e3:g}: the shared states' ages cannot be held "
                              "to the certificate; synchronise the clocks (chrony, PTP) or certify a larger latency")
        if so.name == coord:
            t0 = time.time() + so.t0_lead_s
            self.share.propose_t0(t0)
            source = "proposed"
        else:
            t0 = await self.share.wait_t0(coord, so.barrier_timeout_s, silent_s=SHARD_SILENT_S)
            source = f"from shard {coord}"
        # t0 is on the coordinator's clock: on ours it reads t0 + skew (skew = ours - theirs, the
        # two-way estimate from the phase samples when there is one; 0 on the coordinator)
        corr = float(self.share.clock().get(coord, {}).get("skew", 0.0)) if so.name != coord else 0.0
        wall, mono = time.time(), self.now()
        ahead = t0 + corr - wall
        self.shard_record.update({"t0_wall": t0, "t0_source": source, "t0_skew_correction_s": corr,
                                  "t0_known_ahead_s": round(ahead, 4)})
        # what tvgf report needs to merge this shard if its process dies before summary.json
        self.rec.write_json("shard.json", shard_block(self))
        self.event("info", f"{self.share.label}: formation t0 {t0:.3f} (UNIX s, {source}; {ahead:+.3f} s from now"
                           f"{f', {corr * 1e3:+.3f} ms for the skew' if corr else ''})")
        return mono + ahead

    async def _formation(self, t_form: float | None = None) -> None:
        self.t_form = self.now() if t_form is None else t_form
        if self.share is not None:          # the peers' formation clocks are followed from now
            self.share.start_formation_clock(self.t_form)
            self.drift = DriftMonitor(self.opt.shard.share_latency_s, self.ms.top.follower_names,
                                      self.partition.owner, self.opt.shard.name)
        if t_form is not None:              # sharded: the ticker shares our states from now; t < 0 until t0
            await asyncio.sleep(max(0.0, t_form - self.now()))
        self.formation_start_wall = time.time()
        self.phase = "formation"
        for v in self.followers.values():
            if v.held is None:              # a vehicle held before the start (e.g. geofence) stays held
                v.setpoint_kind = SetpointKind.FORMATION
        for v in self.leaders.values():
            if v.held is None:
                v.setpoint_kind = SetpointKind.LEADER
        self.formation_started = True
        self.formation_modes = {v.name: v.mode_name for v in self.vehicles}
        opt = self.opt
        self.event("info", f"formation started: {len(self.followers)} followers, {self.ms.top.N} groups, "
                           f"{opt.rate_hz:g} Hz, {opt.duration_s:g} s, {opt.setpoint.value} setpoints")
        status = asyncio.get_running_loop().create_task(self._status())
        try:
            await asyncio.sleep(max(0.0, self.t_form + opt.duration_s - self.now()))
        finally:
            status.cancel()
            await asyncio.gather(status, return_exceptions=True)
            if sys.stdout.isatty() and not opt.quiet and not opt.json_out:
                print(file=sys.stdout)
        self.formation_end_t = self.t()
        self.phase = "finish"
        if self.share is not None:          # hold where they are while the other shards finish too
            for v in self.vehicles:
                if v.setpoint_kind is not None and v.held is None:
                    self.supervisor.hold(v, "formation done: waiting for the other shards")
            await self._barrier("finish")

    def landing_confirmed(self) -> bool:
        """Every vehicle disarmed, or (``on_finish: hold`` after a completed flight) in its
        autopilot's hold mode: the only ends that count as success."""
        hold = self.opt.on_finish == FinishAction.HOLD and self.formation_end_t is not None
        return all((not v.armed) or (hold and v.autopilot is not None and v.autopilot.is_mode(v.custom_mode, "hold"))
                   for v in self.vehicles)

    def reassign(self, order) -> None:
        """Vehicle row r now flies the agent of row order[r] (formation entry's assignment): its
        name, role and agent index change; its sysid, URL and link stay."""
        specs = [v.spec for v in self.vehicles]
        for r, v in enumerate(self.vehicles):
            s = specs[int(order[r])]
            v.spec, v.name, v.role, v.index = s, s.agent, s.role, s.index
        self.followers = {v.index: v for v in self.vehicles if v.role == "follower"}
        self.leaders = {v.index: v for v in self.vehicles if v.role != "follower"}
        self.supervisor = Supervisor(self)

    async def _sequence(self, tasks: list) -> None:
        loop = asyncio.get_running_loop()
        self.preflight_worker = PreflightWorker(self.ms.path)
        self.transport.open(self.vehicles)
        self.transport.attach(loop)
        tasks.append(loop.create_task(self._heartbeat()))
        await connect(self)
        self._offer_states(ground=True)          # the others' ground preflights see our followers as they stand
        await self._barrier("connected")
        self.phase = "preflight"
        tasks.append(loop.create_task(self._watchdog(asyncio.current_task())))
        await run_preflight(self, "ground")
        self.phase = "arm"
        self.arm_commanded = True       # the finish then waits for a HEARTBEAT that shows the outcome
        self.log("arming ...")
        await all_or_fail(actions.arm(self, v) for v in self.vehicles)
        await self._barrier("armed")
        self.log("taking off ...")
        self.phase = "takeoff"
        await all_or_fail(actions.takeoff(self, v) for v in self.vehicles)
        await self._barrier("airborne")
        plan = entry.plan(self) if self.opt.entry else None
        self.table = TickTable(self.rec, self.vehicles, self.ms.top.group_names, self.ms.dyn.position_index)
        # long-lived objects out of the collector's way: its full pass takes ~0.1 s, so it runs now,
        # while the autopilots hold by themselves, not once the setpoint stream is what keeps them
        freeze_heap()
        await self._offboard(tasks)
        if plan is not None:
            await entry.fly_entry(self, plan)
        self.phase = "hover"
        self._offer_states(ground=False)         # ... and their hover preflights as they hover
        await self._barrier("entry")
        rep = await run_preflight(self, "hover")        # in a worker thread: the stream goes on
        await asyncio.to_thread(self._setup_formation, rep)   # its tables take ~0.1 s: off the loop too
        await self._formation(await self._agree_t0())

    # ================================================================ main
    async def fly(self, early_signal=None) -> int:
        """The flight, start to finish; returns the exit status. ``early_signal``: a callable giving the
        number of a SIGINT/SIGTERM that arrived before this loop's handlers and did not reach the caller
        as KeyboardInterrupt (swallowed on the way), or None: it is handled here as if it had just
        arrived. The process's previous handlers of both signals are put back at the end."""
        loop = asyncio.get_running_loop()
        main = asyncio.current_task()
        status, code, err = "completed", 0, None

        def on_signal(sig=None):
            self.interrupted += 1
            name = signal.Signals(sig).name if sig is not None else "signal"
            self.event("info", f"{name} during the {self.phase} phase ({self.interrupted} of 3)")
            if self.interrupted == 1 and self.phase == "finish":
                # already landing (or holding): cancelling would stop the wait and leave them armed
                self.log("\nCtrl-C during the landing: still landing everything (Ctrl-C twice more to quit "
                         "without waiting)")
            elif self.interrupted == 1:
                self.log("\nCtrl-C: stopping the formation, landing everything (Ctrl-C twice more to quit "
                         "without waiting)")
                main.cancel()
            elif self.interrupted >= 3:
                try:                       # quitting without waiting: the run folder still gets its summary
                    summ = build_summary(self, "interrupted", 130)
                    summ["error"] = "quit without waiting for the landing (third Ctrl-C)"
                    summ["landing_confirmed"] = False
                    self.rec.write_json("summary.json", summ)
                finally:
                    self.rec.flush()
                    self.tlog.close()
                    os._exit(130)
            else:
                self.log("landing in progress; Ctrl-C once more exits without waiting")
        previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, on_signal, sig)
            except (NotImplementedError, RuntimeError):
                previous.pop(sig)
        sig = early_signal() if early_signal is not None else None
        if sig is not None:
            on_signal(sig)
        self.rec.write_mission(self.ms.path)
        if self.opt.realtime:
            self.scheduling = realtime_priority()
            self.event("info" if self.scheduling.startswith("SCHED_RR") else "warn", f"--realtime: {self.scheduling}")
        tasks: list[asyncio.Task] = []
        try:
            try:
                await self._sequence(tasks)
            except asyncio.CancelledError:
                if self.lost is not None and not self.interrupted:
                    status, code, err = "aborted", 1, self.lost
                else:
                    status, code = "interrupted", 130
                    self.event("info", "interrupted (SIGINT/SIGTERM)")
            except PreflightFailed as exc:
                status, code, err = "preflight_failed", 1, str(exc)
                self.event("error", str(exc))
            except FlightError as exc:
                status, code, err = "aborted", 1, str(exc)
                self.event("error", str(exc))
            except InputError:
                raise                         # bad input found on the way (a URL): nothing flew
            except Exception as exc:          # noqa: BLE001 - a bug must still land every vehicle
                status, code = "error", 1
                err = f"internal error: {type(exc).__name__}: {exc}"
                self.event("error", err)
                import traceback
                self.rec.write_text("traceback.txt", traceback.format_exc())
            try:                              # ---- finish on every path
                await finish(self, status)
            except asyncio.CancelledError:
                self.event("warn", "finish interrupted")
        finally:
            self.stopping = True
            self.ticker.stop = True
            if self.table is None:      # ended before the takeoff (an interrupt, an abort): ticks.csv has its header
                try:
                    self.table = TickTable(self.rec, self.vehicles, self.ms.top.group_names,
                                           self.ms.dyn.position_index)
                except Exception:       # noqa: BLE001 - the summary matters more than an empty table
                    pass
            pending = tasks + list(self.supervisor.failsafe_tasks)
            for t in pending:
                t.cancel()
            if pending:
                await asyncio.gather(*pending, return_exceptions=True)
            if self.interrupted and code != 130:       # a Ctrl-C during the landing is still an interrupt
                status, code = "interrupted", 130
            if self.share is not None:      # group holds across processes (Share.hold / Share.holds)
                self.shard_record.update({"groups_held_announced": sorted(self.share.held_groups),
                                          "groups_held_heard": {k: list(v) for k, v in self.share.holds().items()}})
            summ = build_summary(self, status, code)
            confirmed = self.landing_confirmed()
            summ["landing_confirmed"] = confirmed
            if code == 0 and not (summ["formation_reached"] and confirmed):
                code = summ["exit_code"] = 1
                if not confirmed:
                    err = err or ("not every vehicle is confirmed landed and disarmed (or held): "
                                  + ", ".join(v.name for v in self.vehicles if v.armed))
            if err:
                summ["error"] = err
            self.status = summ
            self.rec.write_json("summary.json", summ)
            self.rec.close()
            self.tlog.close()
            self.transport.detach(loop)
            self.transport.close()
            if self.share is not None:
                self.share.close()
            if self.preflight_worker is not None:
                self.preflight_worker.close()
            for sig, handler in previous.items():
                try:
                    loop.remove_signal_handler(sig)
                    if handler is not None:      # asyncio leaves SIG_DFL / default_int_handler
                        signal.signal(sig, handler)
                except (NotImplementedError, RuntimeError, ValueError):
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
        await asyncio.gather(*tasks, return_exceptions=True)
        raise
    for t in pending:
        t.cancel()
    if pending:
        await asyncio.gather(*pending, return_exceptions=True)
    for t in tasks:
        if t.done() and not t.cancelled() and t.exception() is not None:
            raise t.exception()
