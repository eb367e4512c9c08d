"""The fixed-rate tick of the flight: read, control, send, supervise, record, time.

From the hover before the offboard switch to the end of the flight the ticker runs at
``rate_hz``; each tick

1. **drain**: hands every telemetry message that has arrived to its vehicle (the transport's
   background readers are off while the ticker runs: one batch per tick);
2. **states**: every vehicle's latest LOCAL_POSITION_NED as mission-frame positions P (K, 3) m and
   velocities V (K, 3) m/s in one batched product p = R_i p_local + o_i, and the model states;
3. **control**: protocol (6) for the followers in formation (:class:`gcs.bridge.formation_loop.
   FormationLoop`), position-velocity-acceleration along x_0k(t) for real leaders, position holds
   for the rest; setpoints go out in each vehicle's own local NED;
4. **safety**: stale telemetry, r_min, geofence (:class:`gcs.bridge.supervisor.Supervisor`);
5. **record**: one ticks.csv row; and the loop's own timing (periods, work per part, overruns).

Between control and the setpoints, the runtime safety filter (:class:`SafetyStage`, on unless
``--no-filter``): the followers' expected accelerations are filtered against the measured positions
and velocities of ALL vehicles, and a follower the filter corrects flies the filter's acceleration
this tick (:meth:`gcs.bridge.formation_loop.FormationLoop.apply_filter`).

Sharded flights (``flight.share``, :mod:`gcs.bridge.share`): the followers of other shards have no
vehicle here. Their rows of the loop's (M, ...) arrays are NaN and they are not ``active``; each
formation tick publishes our agents' z_i first (:meth:`FormationLoop.own_shared`, also during the
lead before the common t0), drains the others' (``Share.drain``) and steps protocol (6) with them
(``remote=``; the stale rule drops a whole zero-sum set whose remote member is older than
``stale_after``, Assumption 6: each first drop is an event and in summary.json ``shard.stale_rule``).
The remote vehicles' positions and velocities (mission NED, m, m/s) go to the distance monitor and
to the safety filter as obstacles (no share of a constraint: our followers take all of it).

A tick that raises is logged and counted; the stream never stops for it.
"""
from __future__ import annotations

import asyncio
import math
import time
import warnings
from collections import deque

import numpy as np

from gcs.bridge.period_monitor import PeriodMonitor
from gcs.bridge.transport import LocalSetpoint, SetpointType
from gcs.bridge.vehicle import SetpointKind
from gcs.core.safety_filter import SafetyFilter

__all__ = ["Ticker", "SafetyStage", "filter_latency_s", "STREAM_GAP_LIMIT_S", "FINAL_WINDOW_S"]

STREAM_GAP_LIMIT_S = 0.5     # longest allowed pause of the setpoint stream while in offboard
FINAL_WINDOW_S = 10.0        # s: the final tracking error is the mean over this last part of the formation
PARTS = ("drain", "control", "safety", "record")


class Ticker:
    def __init__(self, flight):
        self.f = flight
        self.periods_s: list[float] = []
        self.work_s: list[float] = []
        self.work_unfiltered_s: list[float] = []   # each tick's work minus its safety filter call
        self._tick_filter_s = 0.0
        self.part_s = {k: [] for k in PARTS}
        self.ticks = 0
        self.failed_ticks = 0
        self.invalid_setpoints = 0        # non-finite setpoints computed (never sent; the vehicle held)
        self.overruns = 0
        self.effort = 0.0                 # int sum ||u_i||^2 dt over the formation
        self.last_err = None              # (M,) position tracking errors of the last formation tick
        self.last_err_state = None
        # the final error is the mean over the last FINAL_WINDOW_S of the formation (the whole formation
        # if shorter), the measure of issue 13: one tick's error on a real vehicle is noise, and so is a
        # 2-s mean (PX4 SIH's own position hold wanders 0.5 m mean, 1.3 m max, over seconds: a 2-s
        # window read 1.07 m on real PX4 where the 10-s means were 0.46-0.68 m)
        n = max(1, int(round(FINAL_WINDOW_S * flight.opt.rate_hz)))
        self.err_window = deque(maxlen=n)
        self.err_state_window = deque(maxlen=n)
        self.stop = False
        self._frames = None
        self._row = {id(v): j for j, v in enumerate(flight.vehicles)}
        self.columns_set = False
        self.safety: SafetyStage | None = None     # made at the first formation tick (filter on)
        self._safety_checked = False
        self.remote = None                 # the last RemoteStates drained (sharded flights)
        self.remote_age_s: list[float] = []        # t - stamp of the needed remote agents at each formation tick
        so = getattr(flight.opt, "shard", None)
        #: s: the oldest cross-shard z_j the preflight certified the loop with: q periods, q =
        #: ceil((latency + one period) / period) (gcs.core.sampled.SampledLoop.share_ticks)
        per = flight.opt.period_s
        self.remote_age_certified_s = float("inf") if so is None else \
            per * float(np.ceil((so.share_latency_s + per) / per - 1e-9))
        self.remote_over_certified = 0             # needed remote z_j (per agent and tick) older than that
        self.stale_drops: dict[int, dict] = {}     # follower -> {groups, first_t, ticks}: the stale rule acted
        self.silent_peers: dict[str, float] = {}   # shard -> formation t when it was found silent
        self.period_monitor: PeriodMonitor | None = None   # made at the first formation tick

    # ------------------------------------------------------------------ loop
    async def run(self) -> None:
        """Until :attr:`stop`. The transport's readers are off while it runs."""
        f = self.f
        loop = asyncio.get_running_loop()
        f.transport.detach(loop)
        try:
            dt = f.opt.period_s
            nxt = time.monotonic()
            last = None
            while not self.stop:
                now = time.monotonic()
                if last is not None:
                    self.periods_s.append(now - last)
                try:
                    self.tick(now, (now - last) if last else dt)
                except Exception as exc:          # noqa: BLE001 - one bad tick never stops the stream
                    self.failed_ticks += 1
                    f.event("error", f"tick failed: {type(exc).__name__}: {exc}")
                w = time.monotonic() - now
                self.work_s.append(w)
                self.work_unfiltered_s.append(w - self._tick_filter_s)
                last = now
                nxt += dt
                delay = nxt - time.monotonic()
                if delay < -dt:
                    self.overruns += 1
                    nxt = time.monotonic()
                    delay = 0.0
                await asyncio.sleep(max(0.0, delay))
        finally:
            f.transport.attach(loop)

    # ------------------------------------------------------------------ states
    def mission_states(self):
        """(P, V, has): every vehicle's latest position (K, 3) m and velocity (K, 3) m/s in the
        mission NED frame; ``has`` (K,) False (and NaN rows) without a position or an origin."""
        vs = self.f.vehicles
        frames = [v.frame for v in vs]
        if self._frames != frames:                        # an origin arrived or changed
            self._frames = frames
            self._R = np.stack([fr.R if fr is not None else np.full((3, 3), np.nan) for fr in frames])
            self._off = np.stack([fr.offset if fr is not None else np.full(3, np.nan) for fr in frames])
        nan3 = np.full(3, np.nan)
        Pl = np.stack([v.position_local_m if v.position_time_s is not None else nan3 for v in vs])
        Vl = np.stack([v.velocity_local_m_s if v.position_time_s is not None else nan3 for v in vs])
        P = np.einsum("kij,kj->ki", self._R, Pl) + self._off
        V = np.einsum("kij,kj->ki", self._R, Vl)
        return P, V, ~np.isnan(P[:, 0])

    # ------------------------------------------------------------------ one tick
    def tick(self, now: float, dt: float) -> None:
        f = self.f
        t_in = time.monotonic()
        self._tick_filter_s = 0.0
        f.transport.poll(now)
        now = time.monotonic()
        self.part_s["drain"].append(now - t_in)
        self.ticks += 1
        t = f.t()
        form = f.phase == "formation" and f.formation_loop is not None
        f.supervisor.check_staleness(now)
        P, V, has = self.mission_states()
        X = f.formation_states(P, V)
        tb = f.time_boot_ms()
        result = None
        if form:
            result = self._formation(t, now, dt, P, V, has, X, tb)
        elif f.share is not None and f.formation_loop is not None and f.t_form is not None and f.phase == "hover":
            self._share_before_t0(t, P, V, has, X)     # the lead before the common t0: the others get ours first
        for v in f.vehicles:
            if v.setpoint_kind == SetpointKind.HOLD or (v.setpoint_kind is not None and not form):
                self._send(v, LocalSetpoint(SetpointType.POSITION, p_m=v.frame.to_local(v.hold_target_m)), now, tb)
                v.last_accel_m_s2 = np.zeros(3)
        t_c = time.monotonic()
        self.part_s["control"].append(t_c - now)
        if f.share is not None and self.remote is not None:
            Pr, _, stamp_r = self.remote_rows()
            fresh = np.isfinite(Pr).all(axis=1) & (t - stamp_r <= f.opt.stale_after_s)
            f.supervisor.check_distances(t, P, has, dt, form, remote=(Pr, fresh))
        else:
            f.supervisor.check_distances(t, P, has, dt, form)
        t_s = time.monotonic()
        self.part_s["safety"].append(t_s - t_c)
        if f.table is not None:
            f.table.row(f, t, dt, P, V, has, now, result)
        self.part_s["record"].append(time.monotonic() - t_s)

    def remote_rows(self):
        """(P (R, 3), V (R, 3), stamp (R,)): the other shards' vehicles as the last drain gave them,
        their followers (Flight.remote_followers) then their real leaders (Flight.remote_leaders),
        the rows the supervisor's monitors and the safety filter append after ours."""
        rs, f = self.remote, self.f
        R, RL = f.remote_followers, list(getattr(f, "remote_leaders", ()))
        P, V, st = rs.P[R], rs.V[R], rs.stamp[R]
        if RL and rs.leader_P is not None:
            P = np.concatenate([P, rs.leader_P[RL]])
            V = np.concatenate([V, rs.leader_V[RL]])
            st = np.concatenate([st, rs.leader_stamp[RL]])
        return P, V, st

    def _share_leaders(self, t, P, V, has, X) -> None:
        """Publish our real leader vehicles' measured states (the leader keys; sharded flights)."""
        f = self.f
        groups = f.real_leader_groups
        NL, n = len(groups), f.ms.dyn.n
        st, XL = np.full(NL, np.nan), np.full((NL, n), np.nan)
        PL, VL = np.full((NL, 3), np.nan), np.full((NL, 3), np.nan)
        for q in f.share.own_leaders:
            v = f.leaders.get(groups[q])
            j = None if v is None else self._row[id(v)]
            if j is not None and has[j]:
                st[q], XL[q], PL[q], VL[q] = v.position_time_s - f.t_form, X[j], P[j], V[j]
        f.share.publish_leaders(st, XL, PL, VL)

    def _follower_arrays(self, P, V, has, X):
        """(rows_f (M,) vehicle row per follower, -1 for another shard's; Xf (M, n), Pf, Vf (M, 3),
        stamp_f (M,) formation s): NaN for followers without a position here."""
        f = self.f
        M, n = f.ms.top.M, f.ms.dyn.n
        rows_f = np.full(M, -1)
        for i, v in f.followers.items():
            rows_f[i] = self._row[id(v)]
        mine = rows_f >= 0
        Xf, Pf, Vf = np.full((M, n), np.nan), np.full((M, 3), np.nan), np.full((M, 3), np.nan)
        Xf[mine], Pf[mine], Vf[mine] = X[rows_f[mine]], P[rows_f[mine]], V[rows_f[mine]]
        stamp_f = np.array([(f.followers[i].position_time_s - f.t_form) if mine[i] and has[rows_f[i]] else np.nan
                            for i in range(M)])
        return rows_f, Xf, Pf, Vf, stamp_f

    def _share_before_t0(self, t, P, V, has, X) -> None:
        f = self.f
        _, Xf, Pf, Vf, stamp_f = self._follower_arrays(P, V, has, X)
        f.share.publish(f.formation_loop.own_shared(t, Xf, stamp_f), Pf, Vf)
        if f.share.own_leaders:
            self._share_leaders(t, P, V, has, X)
        self.remote = f.share.drain(t)

    def _share(self, t, Xf, Pf, Vf, stamp_f):
        """Publish our agents' z_i, take the others' (sharded flights); returns ``remote`` for step."""
        f = self.f
        f.share.publish(f.formation_loop.own_shared(t, Xf, stamp_f), Pf, Vf)
        rs = self.remote = f.share.drain(t)
        for peer, quiet in f.share.silence().items():     # a shard that went silent: said once, in the run folder
            if quiet is not None and quiet > f.opt.stale_after_s and peer not in self.silent_peers:
                self.silent_peers[peer] = float(t)
                f.event("warn", f"shard {peer}: nothing received for {quiet:.1f} s (> stale_after "
                                f"{f.opt.stale_after_s:g} s); its agents go stale, the stale rule applies")
        idx = [f.ms.top.follower_names.index(a) for a in f.needs] if f.needs else []
        if idx:
            age = t - rs.stamp[idx]
            self.remote_age_s.extend(np.where(np.isfinite(age), age, np.inf).tolist())
            # measured against certified: the preflight certified the loop with cross-shard z_j up to
            # the share latency + one period old (gcs.bridge.preflight.certified_loop); older data
            # (short of stale_after, where the stale rule takes over) is outside that certificate
            # plus the clock drift since t0: a true age is at most the measured one + the peer's
            # age correction (gcs.bridge.drift_monitor; 0 until the first two-way estimate)
            bound = age if f.drift is None else age + f.drift.correction_s[idx]
            over = np.isfinite(bound) & (bound > self.remote_age_certified_s)
            if over.any():
                self.remote_over_certified += int(over.sum())
                if self.remote_over_certified == int(over.sum()):     # the first time: said once
                    k = int(np.argmax(np.where(over, bound, -np.inf)))
                    f.event("warn", f"shared data: {f.ms.top.follower_names[idx[k]]}'s z is {bound[k] * 1e3:.0f} ms old "
                                    f"at t={t:.2f} s, older than the certified {self.remote_age_certified_s * 1e3:.0f} ms "
                                    "(--share-latency-ms + one period, in ticks): the loop's certificate does not cover that "
                                    "tick; the safety filter still applies (summary: remote_age_s.over_certified)")
        return rs.shared

    def _stale_rule(self, t, loop_) -> None:
        """Record where the stale rule dropped a zero-sum set this tick (loop_.dropped: i -> groups)."""
        f = self.f
        for i, groups in (getattr(loop_, "dropped", None) or {}).items():
            d = self.stale_drops.get(i)
            if d is None:
                d = self.stale_drops[i] = {"groups": set(), "first_t": float(t), "ticks": 0}
            new = set(groups) - d["groups"]
            d["groups"] |= set(groups)
            d["ticks"] += 1
            d["last_t"] = float(t)
            if new:
                gn = f.ms.top.group_names
                f.event("info", f"stale rule: drops the whole set of group(s) {', '.join(gn[k] for k in sorted(new))} "
                                f"(an in-neighbour's shared state older than {f.opt.stale_after_s:g} s; Assumption 6)",
                        f.followers.get(int(i)))

    def _watch_period(self, t: float, dt: float) -> None:
        """The measured period against the certified one (:mod:`gcs.bridge.period_monitor`): warn once
        above it, hold every group this process flies at the largest stable period."""
        f = self.f
        pm = self.period_monitor
        if pm is None:
            pm = self.period_monitor = PeriodMonitor(f.opt.period_s, getattr(f, "largest_stable_period_s", None))
        act = pm.observe(t, dt)
        if act is None:
            return
        if pm.warned_t == t:
            f.event("warn", pm.warning())
        if act == "hold":
            ours = {int(f.ms.top.group_of[i]) for i in f.followers} | {int(k) for k in f.leaders}
            for k in sorted(ours):
                f.supervisor.hold_group(k, pm.hold_reason())

    def _formation(self, t, now, dt, P, V, has, X, tb):
        f = self.f
        ms, loop_ = f.ms, f.formation_loop
        self._watch_period(t, dt)
        M, N, n = ms.top.M, ms.top.N, ms.dyn.n
        row = self._row
        rows_f, Xf, Pf, Vf, stamp_f = self._follower_arrays(P, V, has, X)
        mine = rows_f >= 0
        real = np.array([k in f.leaders for k in range(N)])
        Xl = np.full((N, n), np.nan)
        stamp_l = np.full(N, np.nan)
        for k, v in f.leaders.items():
            j = row[id(v)]
            if has[j]:
                Xl[k], stamp_l[k] = X[j], v.position_time_s - f.t_form
        active = np.array([mine[i] and f.followers[i].setpoint_kind == SetpointKind.FORMATION for i in range(M)])
        kv = np.array([f.opt.velocity_gain_per_s or (f.followers[i].autopilot.velocity_gain if mine[i] else 1.0)
                       for i in range(M)])
        remote = self._share(t, Xf, Pf, Vf, stamp_f) if f.share is not None else None
        if f.share is not None and f.share.own_leaders:
            self._share_leaders(t, P, V, has, X)
        rs = self.remote
        if f.share is not None and rs is not None and rs.leader_X is not None:
            # a real leader flown by another process that our followers are pinned to (an onboard
            # agent's group leader): its shared measured state, with the leader stale rule
            ours = {int(ms.top.group_of[i]) for i in f.followers}
            for q in getattr(f, "remote_leaders", ()):
                k = f.real_leader_groups[q]
                if k in ours:
                    real[k] = True
                    if np.isfinite(rs.leader_stamp[q]) and np.isfinite(rs.leader_X[q]).all():
                        Xl[k], stamp_l[k] = rs.leader_X[q], rs.leader_stamp[q]
        res = loop_.step(t, Xf, stamp_f, real, Xl, stamp_l, active, Pf, Vf, kv, remote=remote)
        self._stale_rule(t, loop_)
        for k in res.leader_stale:
            f.supervisor.hold_group(k, f"pinned leader {ms.leader_names[k]} stale (no state within "
                                       f"{f.opt.stale_after_s:g} s)")
        if not self._safety_checked:
            self._safety_checked = True
            self.safety = SafetyStage.for_flight(f)
        if self.safety is not None:
            self._tick_filter_s = self.safety.tick(t, P, V, has, res, rows_f, kv)
        mode = f.opt.setpoint.value
        accel = mode == "accel"
        for i in np.flatnonzero(res.flown):
            v = f.followers[int(i)]
            if v.setpoint_kind != SetpointKind.FORMATION:        # held by the group hold just above
                continue
            R = v.frame.R
            sp = res.setpoint[i]
            if res.filtered[i]:                                  # the safety filter's acceleration
                if mode == "velocity" and loop_.loop == "measured":
                    kvi = f.opt.velocity_gain_per_s or v.autopilot.velocity_gain
                    v.last_accel_m_s2 = (sp - V[row[id(v)]]) * kvi
                    lsp = LocalSetpoint(SetpointType.VELOCITY, v_m_s=R.T @ sp)
                else:
                    v.last_accel_m_s2 = sp.copy()
                    lsp = LocalSetpoint(SetpointType.ACCEL, a_m_s2=R.T @ sp)
            elif mode == "pva":
                p, vel, acc = (x[i] for x in res.ref)
                v.last_accel_m_s2 = acc.copy()
                lsp = LocalSetpoint(SetpointType.PVA, p_m=v.frame.to_local(p), v_m_s=R.T @ sp,
                                    a_m_s2=R.T @ loop_.pva_feedforward(acc, sp))
            elif accel:
                v.last_accel_m_s2 = sp.copy()
                lsp = LocalSetpoint(SetpointType.ACCEL, a_m_s2=R.T @ sp)
            else:
                kvi = f.opt.velocity_gain_per_s or v.autopilot.velocity_gain
                v.last_accel_m_s2 = (sp - V[row[id(v)]]) * kvi
                lsp = LocalSetpoint(SetpointType.VELOCITY, v_m_s=R.T @ sp)
            v.clipped_ticks += int(res.clipped[i])
            self._send(v, lsp, now, tb)
        flown = res.flown
        if flown.any():
            Uf = res.U[flown]
            self.effort += float(np.sum(Uf * Uf)) * dt
        for k, v in f.leaders.items():
            if v.setpoint_kind == SetpointKind.LEADER:
                p, vel, acc = loop_.leader_vectors(res.XL[k])
                v.last_accel_m_s2 = acc.copy()
                fr = v.frame
                self._send(v, LocalSetpoint(SetpointType.PVA, p_m=fr.to_local(p), v_m_s=fr.vec_to_local(vel),
                                            a_m_s2=fr.vec_to_local(loop_.pva_feedforward(acc, vel))), now, tb)
        self.last_err, self.last_err_state = res.err_m, res.err_state
        self.err_window.append(res.err_m)
        self.err_state_window.append(res.err_state)
        return res

    def final_errors(self):
        """(position error (M,) m, state error (M,)) averaged over the last FINAL_WINDOW_S of the
        formation (NaN where a follower had no value), or None before the formation."""
        if not self.err_window:
            return None
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)       # a follower held all window: NaN
            return (np.nanmean(np.array(self.err_window), axis=0) if np.isfinite(self.err_window).any() else
                    np.full(len(self.err_window[0]), np.nan),
                    np.nanmean(np.array(self.err_state_window), axis=0))

    def _send(self, v, sp: LocalSetpoint, now: float, tb: int) -> None:
        if not (np.isfinite(sp.p_m).all() and np.isfinite(sp.v_m_s).all() and np.isfinite(sp.a_m_s2).all()):
            # never on the wire (ArduCopter SITL aborts on a NaN it computes with): this agent holds,
            # every other agent goes on
            self.invalid_setpoints += 1
            if v.held is None:
                self.f.event("failsafe", f"computed a non-finite {sp.type.value} setpoint; holding", v)
            self.f.supervisor.hold(v, "non-finite setpoint")
            if v.hold_target_m is None or not np.isfinite(v.hold_target_m).all() or v.frame is None:
                return
            sp = LocalSetpoint(SetpointType.POSITION, p_m=v.frame.to_local(v.hold_target_m))
        if v.last_setpoint_s is not None and v.in_offboard():
            gap = now - v.last_setpoint_s
            if gap > v.max_setpoint_gap_s:
                v.max_setpoint_gap_s = gap
            if gap > 0.1:
                v.setpoint_gaps_over_100ms += 1
        self.f.transport.send_setpoint(v, sp, tb)
        v.last_setpoint_s = now
        v.setpoints_sent += 1

    # ------------------------------------------------------------------ figures
    def figures(self) -> dict:
        per = np.array(self.periods_s)
        q = (lambda p: _f(np.percentile(per, p))) if len(per) else (lambda p: None)   # noqa: E731
        return {"ticks": self.ticks, "failed_ticks": self.failed_ticks, "invalid_setpoints": self.invalid_setpoints,
                "period_p50": q(50), "period_p99": q(99), "period_max": q(100),
                "nominal": self.f.opt.period_s, "overruns": self.overruns,
                "period_monitor": None if self.period_monitor is None else self.period_monitor.figures(),
                "tick_work_p50": _f(np.percentile(self.work_s, 50)) if self.work_s else None,
                "tick_work_p99": _f(np.percentile(self.work_s, 99)) if self.work_s else None,
                # the same ticks without their safety filter call (equal to tick_work_* with --no-filter)
                "tick_work_without_filter_p50": _f(np.percentile(self.work_unfiltered_s, 50))
                if self.work_unfiltered_s else None,
                "tick_work_without_filter_p99": _f(np.percentile(self.work_unfiltered_s, 99))
                if self.work_unfiltered_s else None,
                "tick_parts_p50": {k: _f(np.percentile(v, 50)) if v else None for k, v in self.part_s.items()},
                "tick_parts_p99": {k: _f(np.percentile(v, 99)) if v else None for k, v in self.part_s.items()}}


def filter_latency_s(f) -> float:
    """The safety filter's default latency margin (s) for flight f: what the preflight certifies for
    the flown loop (:func:`gcs.bridge.preflight.certified_loop`: measured loop, one tick plus the
    autopilot's response delay; reference loop, none), and at least the autopilot's delay for
    acceleration setpoints (``VehicleResponse.accel_lead_s``, PX4 SIH 0.2 s, ArduCopter 0.05 s),
    since a follower the filter corrects flies an acceleration setpoint."""
    from gcs.bridge.preflight import certified_loop
    cl = certified_loop(f)
    cert = float(cl.get("delay_ticks", 0.0)) / float(cl["rate_hz"]) + float(cl.get("latency_s", 0.0))
    r = f.response()
    acc = 0.0 if r is None else float(r.accel_lead_s if r.accel_lead_s is not None else r.lead_s)
    return max(cert, acc)


class SafetyStage:
    """The runtime safety filter of the bridge (:class:`gcs.core.safety_filter.SafetyFilter`, the
    same filter ``tvgf simulate --filter`` runs) on every formation tick, and its log.

    Per tick: P, V (K, 3) the measured mission-NED positions and velocities of ALL the flight's
    vehicles (followers and leaders; a vehicle without a position is a NaN row and takes part in no
    pair; a stale one stays an obstacle at its last measured state); A_nominal (K, 3) the expected
    accelerations (followers in formation: :attr:`TickResult.accel`; leaders: their reference's
    acceleration; the rest 0); controlled (K,): the followers whose formation setpoint this tick
    sends (leaders, held, landing and failsafed vehicles get no share: the followers take all of
    each constraint they are in). A follower is flown on the filter's acceleration when a barrier
    share changed it (``active``) or when the filter clipped its nominal to the acceleration disc
    with a share in reach (the nominal it would otherwise fly is not the one the filter checked);
    otherwise its normal setpoint goes out unchanged, bit for bit.

    Logged: per follower the ticks active and the largest correction ||A - clip(A_nominal)||
    (m/s^2), the slack (m/s^2: the barrier relaxed because the acceleration limit could not meet
    it), an ``info`` event at each follower's first activation and at each pair's (follower and its
    nearest vehicle) first, and the filter's own time per tick (s, CPU of the call)."""

    def __init__(self, f, flt: SafetyFilter, latency_default: bool):
        self.f, self.flt, self.latency_default = f, flt, latency_default
        vs = f.vehicles
        K, M = len(vs), f.ms.top.M
        self.rows_l = {k: j for j, v in enumerate(vs) for k, lv in f.leaders.items() if lv is v}
        self.ticks = 0
        self.ticks_active = 0
        self.ticks_with_slack = 0
        self.active_count = np.zeros(M, dtype=int)
        self.override_count = np.zeros(M, dtype=int)
        self.max_correction = np.zeros(M)
        self.max_slack = 0.0
        self.first_t = None
        self.largest = []                       # (correction, t, follower, nearest)
        self.time_s: list[float] = []
        self.first_vehicle: set[int] = set()
        self.first_pair: set[tuple] = set()
        self.last_active = np.zeros(M, dtype=bool)
        self.last_correction = np.zeros(M)
        self.K = K

    @classmethod
    def for_flight(cls, f):
        """The stage for flight f, or None with ``--no-filter`` (an ``override`` event, and "safety filter
        off" in the flight's ``forced`` list: an unsafe choice, like a forced preflight)."""
        opt = f.opt
        if not opt.safety_filter:
            f.forced.append("safety filter off")
            f.event("override", "runtime safety filter OFF (--no-filter): nothing keeps the vehicles r_min apart "
                                "before a breach (on_rmin acts only after one)")
            return None
        lat = opt.filter_latency_s if opt.filter_latency_s is not None else filter_latency_s(f)
        amax = opt.filter_amax_m_s2 if opt.filter_amax_m_s2 is not None else opt.max_acceleration_m_s2
        flt = SafetyFilter(f.ms.r_min, amax, opt.period_s, lat)
        f.event("info", f"runtime safety filter on: r_min {f.ms.r_min:g} m, a_max {amax:g} m/s^2, "
                        f"period {opt.period_s:g} s, latency {lat:g} s, omega {math.sqrt(flt.k2):.3g} rad/s")
        return cls(f, flt, opt.filter_latency_s is None)

    def tick(self, t: float, P: np.ndarray, V: np.ndarray, has: np.ndarray, res, rows_f: np.ndarray,
             kv: np.ndarray) -> None:
        """rows_f (M,): each follower's vehicle row (-1: flown by another shard, whose vehicle is an
        obstacle row after ours when its position was received: :attr:`Ticker.remote`)."""
        f, loop_ = self.f, self.f.formation_loop
        M = len(rows_f)
        rem = f.ticker.remote if getattr(f, "share", None) is not None else None
        names_extra: list[str] = []
        if rem is not None and (len(f.remote_followers) or getattr(f, "remote_leaders", None)):
            Pr, Vr, _ = f.ticker.remote_rows()
            hr = np.isfinite(Pr).all(axis=1) & np.isfinite(Vr).all(axis=1)
            P = np.concatenate([P, np.where(hr[:, None], Pr, np.nan)])
            V = np.concatenate([V, np.where(hr[:, None], Vr, 0.0)])
            has = np.concatenate([has, hr])
            names_extra = [f.ms.top.follower_names[i] for i in f.remote_followers] + \
                [f.ms.leader_names[f.real_leader_groups[q]] for q in f.remote_leaders]
        K = len(P)
        mine = rows_f >= 0
        rows_f = np.where(mine, rows_f, 0)        # gathers below are masked by ``ok`` (only our followers)
        A0 = np.zeros((K, 3))
        ctrl = np.zeros(K, dtype=bool)
        form = np.array([mine[i] and f.followers[i].setpoint_kind == SetpointKind.FORMATION for i in range(M)],
                        dtype=bool)
        ok = res.flown & form & np.isfinite(res.accel).all(axis=1)
        A0[rows_f[ok]] = res.accel[ok]
        ctrl[rows_f[ok]] = True
        for k, j in self.rows_l.items():
            v = f.leaders[k]
            if v.setpoint_kind == SetpointKind.LEADER:
                A0[j] = loop_.leader_vectors(res.XL[k])[2]
        Pk = np.where(has[:, None], P, np.nan)
        t0 = time.perf_counter()
        fr = self.flt.filter(Pk, V, A0, ctrl)
        el = time.perf_counter() - t0
        self.time_s.append(el)
        act = fr.active[rows_f] & ok
        over = (act | (fr.clipped[rows_f] & (fr.shares[rows_f] > 0))) & ok
        loop_.apply_filter(res, fr.A[rows_f], over, P[rows_f], V[rows_f], kv)
        corr = np.where(ok, fr.correction[rows_f], 0.0)
        self.last_active, self.last_correction = act, corr
        self.ticks += 1
        self.override_count += over
        if act.any():
            self.ticks_active += 1
            self.active_count += act
            if self.first_t is None:
                self.first_t = t
            self.max_correction = np.maximum(self.max_correction, corr)
            names = f.ms.top.follower_names
            vnames = [v.name for v in f.vehicles] + names_extra
            for i in np.flatnonzero(act):
                j = int(fr.nearest[rows_f[i]])
                other = vnames[j] if j >= 0 else None
                self.largest.append((float(corr[i]), t, names[i], other, float(fr.min_distance[rows_f[i]])))
                if i not in self.first_vehicle:
                    self.first_vehicle.add(int(i))
                    f.event("info", f"safety filter first active: correction {corr[i]:.3g} m/s^2, nearest {other} at "
                                    f"{fr.min_distance[rows_f[i]]:.2f} m", f.followers[int(i)])
                pair = tuple(sorted((names[i], other or "-")))
                if pair not in self.first_pair:
                    self.first_pair.add(pair)
                    f.event("info", f"safety filter first active on the pair {pair[0]}-{pair[1]} "
                                    f"({fr.min_distance[rows_f[i]]:.2f} m apart)", f.followers[int(i)])
            self.largest = sorted(self.largest, key=lambda x: -x[0])[:5]
        s = fr.slack[rows_f]
        if (s > 0).any():
            self.ticks_with_slack += 1
            self.max_slack = max(self.max_slack, float(s.max()))
        return el

    def summary(self) -> dict:
        """summary.json ``safety_filter`` (m/s^2, s; ticks are formation ticks)."""
        names = self.f.ms.top.follower_names
        ts = np.array(self.time_s)
        q = (lambda p: float(np.percentile(ts, p))) if ts.size else (lambda p: None)   # noqa: E731
        return {
            "enabled": True,
            "params": self.flt.describe(),
            "latency_source": "default: the certified loop's delay, at least the autopilot's acceleration delay"
                              if self.latency_default else "--filter-latency",
            "ticks": self.ticks,
            "ticks_active": self.ticks_active,
            "fraction_active": self.ticks_active / self.ticks if self.ticks else 0.0,
            "first_active_t": self.first_t,
            "ticks_active_per_follower": {names[i]: int(self.active_count[i]) for i in range(len(names))},
            "ticks_flown_by_filter_per_follower": {names[i]: int(self.override_count[i]) for i in range(len(names))},
            "max_correction_m_s2": float(self.max_correction.max()) if self.max_correction.size else 0.0,
            "max_correction_per_follower_m_s2": {names[i]: float(self.max_correction[i]) for i in range(len(names))},
            "ticks_with_slack": self.ticks_with_slack,
            "max_slack_m_s2": self.max_slack,
            "filter_time_s": {"p50": q(50), "p99": q(99), "max": q(100)},
            "reanchored": {names[i]: int(n) for i, n in enumerate(self.f.formation_loop.filter_anchored) if n}
            if self.f.formation_loop is not None else {},
            "largest": [{"t": t, "follower": a, "nearest": b, "distance_m": d, "correction_m_s2": c}
                        for c, t, a, b, d in self.largest],
        }


def _f(x):
    try:
        x = float(x)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None
