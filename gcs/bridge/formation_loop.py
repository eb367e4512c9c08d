"""The formation loop of one tick, as arrays in and arrays out (no sockets, no MAVLink).

Per follower i, protocol (6) from :class:`gcs.core.protocol.AgentController`, the same class
``tvgf simulate`` runs: agent i is given only its in-neighbours' shared z_j = x_j - h_j, stamped
with their measurement times, and its pinned leader's state. Virtual leaders follow eq. (2)
exactly (x_0k(t) on a table, cubic Hermite with x' = A x between its points); a real leader shares
its measured state and itself flies x_0k(t).

Two loops (``loop``):

* ``measured`` (the paper's loop): x_i is the vehicle's measured state; the setpoint carries what
  model (21) asks, a_i = (A x_i + B u_i) on the velocity rows (mission NED, m/s^2): ``accel`` sends
  a_i + d v_i (d the vehicle's own drag, cancelled), ``velocity`` sends v_i + a_i / k_v (k_v the
  vehicle's velocity-loop gain). It holds on a vehicle that realises (21) closely (the built-in
  fleet; ArduCopter, whose GUIDED mode integrates acceleration targets into its own position loop).
* ``reference``: protocol (6) runs on the agents' *reference states* x^_i, integrated exactly as
  the sampled loop of model (1) (ZOH at the loop rate) from the measured hover states, shared as
  z_j = x^_j - h_j; each vehicle tracks its own reference through its autopilot: ``pva`` sends
  (p^, v^, a^) ``lead_s`` ahead (the autopilot's own position loop tracks it), ``velocity`` sends
  v^ + k_p (p^ - p), ``accel`` sends a^ + k_p (p^ - p) + k_v (v^ - v) + d v. A vehicle more than
  ``anchor_m`` from its reference is re-anchored to its measurement (counted). With
  ``adaptive_lead`` (``pva`` only) each follower's lead is estimated in flight from the setpoints
  sent and the positions measured (:class:`gcs.bridge.lag.LagEstimator`), starting from
  ``lead_s``. On PX4 (SIH) the
  measured loop cannot reach its formation: with the paper's gentle consensus gains (slowest mode
  0.17 rad/s) its estimator's wandering velocity (0.25 m/s RMS) and the airframe's drag leave
  1-3 m of error; PX4's own loops reject them at about 1 rad/s (see the README's notes).

The runtime safety filter (:class:`gcs.bridge.ticker.SafetyStage`) gets each follower's expected
acceleration (:attr:`TickResult.accel`) and hands back the corrected ones
(:meth:`FormationLoop.apply_filter`: the setpoint of a corrected follower, and the re-anchoring of
its reference).

Without a vertical model axis (the 2-D ``uav`` preset) the bridge holds the formation plane itself
(a PD on a_z, a P on v_z; pva: z = the plane). Shapes: M followers, N leaders, n states, m inputs;
mission states x (M, n) with the model's position axes (``down`` measured from the formation plane)
and velocities.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gcs.bridge import setpoints as spt
from gcs.bridge.lag import LagEstimator
from gcs.core.certificate import leader_states
from gcs.core.formation import FormationTable
from gcs.core.protocol import Shared, controllers_for
from gcs.core.sampled import zoh
from gcs.mavlink.modes import VehicleResponse

__all__ = ["AXIS", "model_states", "FormationLoop", "TickResult", "MAX_ADVANCE_S"]

AXIS = {"north": 0, "east": 1, "down": 2}
#: s: the longest time one advance of the reference states integrates (a stalled loop: its vehicles
#: have failsafed or gone stale long before; the reference does not run off over the stall)
MAX_ADVANCE_S = 1.0


def model_states(dyn, axes: list[int], altitude_m: float, P: np.ndarray, V: np.ndarray) -> np.ndarray:
    """Mission states x (K, n) from mission-frame positions and velocities (K, 3): the model's
    position axes (``axes``: NED index per position component; down measured from the formation
    plane at ``altitude_m``) and their velocities."""
    X = np.zeros((len(P), dyn.n))
    for c, (pi, vi) in enumerate(zip(dyn.position_index, dyn.velocity_index)):
        k = axes[c]
        X[:, pi] = P[:, k] + (altitude_m if k == 2 else 0.0)
        X[:, vi] = V[:, k]
    return X


@dataclass
class TickResult:
    """What one tick of the formation loop computed (NaN where a follower was not flown)."""

    U: np.ndarray              # (M, m) u_i of protocol (6)
    setpoint: np.ndarray       # (M, 3) acceleration (m/s^2) or velocity (m/s), mission NED
    horizontal: np.ndarray     # (M, 2) the horizontal part of the setpoint (as recorded)
    err_m: np.ndarray          # (M,) ||p_i - h_i,p - p_0k||, h_i at the measurement's own time
    err_state: np.ndarray      # (M,) ||x_i - h_i - x_0k|| (the paper's norm, as tvgf simulate)
    clipped: np.ndarray        # (M,) bool
    flown: np.ndarray          # (M,) bool: a formation setpoint was computed
    leader_stale: dict         # group index -> True when its pinned leader was stale
    XL: np.ndarray             # (N, n) the leaders' references x_0k(t)
    ref: tuple | None = None   # reference loop: (p^, v^, a^) (M, 3) each, lead_s ahead (mission NED)
    accel: np.ndarray | None = None     # (M, 3) the acceleration each flown follower is expected to fly
                                        # this tick (mission NED, m/s^2; the safety filter's nominal)
    filtered: np.ndarray | None = None  # (M,) bool: the setpoint is the safety filter's (apply_filter)


class FormationLoop:
    """Protocol (6) for all followers of a mission with gain K, and the leaders' references.

    ``t0_s`` of the tables is -1 s (the hover before the formation) and they run to
    ``duration_s + 5`` s; outside them everything is evaluated exactly.
    """

    def __init__(self, mission, K: np.ndarray, x0_leaders: np.ndarray, *, rate_hz: float, duration_s: float,
                 stale_after_s: float, altitude_m: float, setpoint: str, max_velocity_m_s: float,
                 max_acceleration_m_s2: float, loop: str = "measured", response=None, anchor_m: float = 2.0,
                 adaptive_lead: bool = False):
        ms = mission
        self.ms, self.dyn, self.top = ms, ms.dyn, ms.top
        self.K = np.asarray(K, dtype=float)
        self.axes = [AXIS[a] for a in ms.dyn.position_axes]
        self.hold_altitude = 2 not in self.axes
        self.altitude_m, self.setpoint = altitude_m, setpoint
        self.max_velocity_m_s, self.max_acceleration_m_s2 = max_velocity_m_s, max_acceleration_m_s2
        if setpoint == "pva" and loop != "reference":
            raise ValueError("setpoint pva tracks the agents' reference states: it needs loop reference")
        self.loop = loop
        self.response = response if response is not None else VehicleResponse(drag_per_s=0.0, lead_s=0.0)
        self.drag_per_s = self.response.drag_per_s
        self.period_s = 1.0 / rate_hz
        r = self.response
        if setpoint == "accel" and r.accel_lead_s is not None:
            lead = r.accel_lead_s
        elif setpoint == "pva" and r.pva_lead_s is not None and r.drag_per_s > 0:
            lead = r.pva_lead_s                  # the drag fed forward (pva_feedforward): PX4 SIH 0 s
        else:
            lead = r.lead_s
        self.lead_s, self.anchor_m = float(lead), float(anchor_m)
        self.Xref: np.ndarray | None = None
        self.anchored = np.zeros(ms.top.M, dtype=int)
        self.filter_anchored = np.zeros(ms.top.M, dtype=int)   # re-anchors after the safety filter flew i
        self._Ad, self._Bd = zoh(ms.dyn.A, ms.dyn.B, self.period_s)
        self._step_zoh: dict[float, tuple] = {round(self.period_s, 4): (self._Ad, self._Bd)}
        #: the reference's advance still to apply: (t of the tick that computed it (s), u (M, m), flown (M,),
        #: the safety filter's (rows, P, V, A) or None); applied by :meth:`advance_to` over the time that
        #: actually elapsed (a stretched tick is integrated over its real length, not the nominal period)
        self._pending: tuple | None = None
        self.long_steps = 0             # advances longer than MAX_ADVANCE_S (integrated over MAX_ADVANCE_S only)
        self._lead_zoh: dict[float, tuple] = {}
        self._Al, self._Bl = zoh(ms.dyn.A, ms.dyn.B, self.lead_s) if self.lead_s > 0 else (np.eye(ms.dyn.n), np.zeros_like(ms.dyn.B))
        if adaptive_lead and not (loop == "reference" and setpoint == "pva"):
            raise ValueError("adaptive_lead estimates the lag of position setpoints: it needs loop reference, setpoint pva")
        self.lag = LagEstimator(ms.top.M, self.period_s, min(self.lead_s, 1.0)) if adaptive_lead else None
        self.pidx = list(ms.dyn.position_index)
        self.vidx = list(ms.dyn.velocity_index)
        # h_i(t), dh_i/dt of every follower from one table (exact on its grid, cubic Hermite between)
        dt_tab = min(0.02, 1.0 / rate_hz)
        times = np.arange(-1.0, duration_s + 5.0, dt_tab)
        self.table = FormationTable.of(ms.formation, times[0], dt_tab, len(times))
        self.controllers = controllers_for(ms.dyn, ms.top, ms.formation, self.K, stale_after_s, self.table)
        self.x0_leaders = np.asarray(x0_leaders, dtype=float)
        self._lt0, self._ldt = times[0], dt_tab
        self._XL = leader_states(ms.dyn.A, self.x0_leaders, times)      # (T, N, n)
        self._XLd = self._XL @ ms.dyn.A.T

    def _zoh_cached(self, cache: dict, dt: float, digits: int, limit: int = 512):
        """(Ad, Bd) of model (1) over dt s with u held (identity for dt <= 0), dt rounded to ``digits``
        decimals, from ``cache`` (emptied when it holds ``limit`` entries)."""
        key = round(float(dt), digits)
        got = cache.get(key)
        if got is None:
            if len(cache) >= limit:
                cache.clear()
            n = self.dyn.n
            got = cache[key] = zoh(self.dyn.A, self.dyn.B, key) if key > 0 else (np.eye(n), np.zeros_like(self.dyn.B))
        return got

    def _zoh_lead(self, lead_s: float):
        """(A_l, B_l) of x(t + lead_s) = A_l x(t) + B_l u with u held (model (1)); cached per 10 ms."""
        return self._zoh_cached(self._lead_zoh, lead_s, 2)

    # ------------------------------------------------------------------ states
    def states_from(self, P: np.ndarray, V: np.ndarray) -> np.ndarray:
        return model_states(self.dyn, self.axes, self.altitude_m, P, V)

    def leader_ref(self, t: float) -> np.ndarray:
        """x_0k(t) (N, n) of eq. (2) for every leader."""
        k = (t - self._lt0) / self._ldt
        j = int(math.floor(k))
        if j < 0 or j + 1 >= len(self._XL):
            return leader_states(self.dyn.A, self.x0_leaders, np.array([t]))[0]
        s = k - j
        s2, s3 = s * s, s * s * s
        d = self._ldt
        return ((2 * s3 - 3 * s2 + 1) * self._XL[j] + (s3 - 2 * s2 + s) * d * self._XLd[j]
                + (-2 * s3 + 3 * s2) * self._XL[j + 1] + (s3 - s2) * d * self._XLd[j + 1])

    # ------------------------------------------------------------------ one tick
    def own_shared(self, t: float, Xf: np.ndarray, stamp_f: np.ndarray) -> dict[int, Shared]:
        """What the followers with a measurement (stamp_f (M,) not NaN) share at formation time t (s),
        before :meth:`step` (a shard publishes them, :mod:`gcs.bridge.share`): follower index ->
        z_i = x_i - h_i stamped with the measurement time; the same values :meth:`step` computes
        (measured loop: x_i measured, h_i at its stamp; reference loop: the reference state x^_i,
        re-anchored as :meth:`step` does, h_i at t; the re-anchoring is idempotent within a tick)."""
        reference = self.loop == "reference"
        if reference:
            self.advance_to(t)
        Xown = self._reference(Xf, stamp_f) if reference else Xf
        out: dict[int, Shared] = {}
        for i in np.flatnonzero(~np.isnan(stamp_f)):
            i = int(i)
            tz = t if reference else float(stamp_f[i])
            out[i] = Shared(Xown[i] - self.controllers[i].h(tz)[0], float(stamp_f[i]))
        return out

    def step(self, t: float, Xf: np.ndarray, stamp_f: np.ndarray, real_leader: np.ndarray, Xl: np.ndarray,
             stamp_l: np.ndarray, active: np.ndarray, Pf: np.ndarray, Vf: np.ndarray, kv: np.ndarray,
             remote: dict | None = None) -> TickResult:
        """One tick at formation time t (s).

        ``remote``: the Shared states (follower index -> z_j = x_j - h_j, stamped) of agents this
        process does not fly (they arrive over a transport; NaN rows of Xf for them).
        Xf (M, n) follower states and stamp_f (M,) their measurement times (formation s; NaN: no
        measurement); real_leader (N,) bool; Xl (N, n), stamp_l (N,) the measured states of real
        leaders (NaN stamp: none); active (M,) bool: followers to fly; Pf, Vf (M, 3) their
        mission-frame positions and velocities; kv (M,) velocity-loop gains (1/s, velocity mode).
        """
        M, m, N = self.top.M, self.dyn.m, self.top.N
        XL = self.leader_ref(t)
        self.dropped = {}
        leaders: dict[int, Shared] = {}
        x_leader: dict[int, np.ndarray] = {}        # the leader state each group's errors are taken against
        for k in range(N):
            if not real_leader[k]:
                leaders[k] = Shared(XL[k], t)                           # virtual leader: exact (2)
                x_leader[k] = XL[k]
            elif not np.isnan(stamp_l[k]):
                leaders[k] = Shared(Xl[k], float(stamp_l[k]))
                x_leader[k] = Xl[k]
        reference = self.loop == "reference"
        if reference:
            self.advance_to(t)
        Xown = self._reference(Xf, stamp_f) if reference else Xf
        shared: dict[int, Shared] = dict(remote or {})      # agents flown elsewhere (another shard, onboard)
        for i in range(M):
            if not np.isnan(stamp_f[i]):        # what follower i shares: x_i - h_i at its measurement time
                tz = t if reference else float(stamp_f[i])
                shared[i] = Shared(Xown[i] - self.controllers[i].h(tz)[0], float(stamp_f[i]))
        self.shared = shared                    # what this tick's agents share (a shard publishes its own)
        U = np.full((M, m), np.nan)
        SP = np.full((M, 3), np.nan)
        SP2 = np.full((M, 2), np.nan)
        ERR = np.full(M, np.nan)
        ERRX = np.full(M, np.nan)
        CLIP = np.zeros(M, dtype=bool)
        flown = np.zeros(M, dtype=bool)
        stale_groups: dict[int, bool] = {}
        for i in range(M):
            if not active[i] or i not in shared:
                continue
            out = self.controllers[i].control(t, Xown[i], shared, leaders)
            U[i] = out.u
            if out.dropped_groups:
                self.dropped[i] = out.dropped_groups
            k = int(self.top.group_of[i])
            xl = x_leader.get(k)
            if xl is not None:                  # the measured tracking error, h_i at the measurement's time
                e = Xf[i] - self.controllers[i].h(float(stamp_f[i]))[0] - xl
                ERR[i] = float(np.linalg.norm(e[self.pidx]))
                ERRX[i] = float(np.linalg.norm(e))
            if out.leader_stale:
                stale_groups[k] = True
                continue
            flown[i] = True
        ref = None
        ACC = np.full((M, 3), np.nan)
        if reference:
            ref = self._advance(t, U, flown)
            if self.lag is not None:            # what is sent (flown followers) against where they are
                ok = flown & np.isfinite(Pf[:, :2]).all(axis=1)
                self.lag.observe(np.where(ok[:, None], ref[0][:, :2], np.nan),
                                 np.where(ok[:, None], Pf[:, :2], np.nan))
            if flown.any():
                fi = np.flatnonzero(flown)
                sp, sp2, clipped = self._tracking(ref, fi, Pf[fi], Vf[fi])
                SP[fi], SP2[fi], CLIP[fi] = sp, sp2, clipped
                ACC[fi] = self._expected_accel(sp, ref, fi, Pf[fi], Vf[fi], kv[fi])
        elif flown.any():
            fi = np.flatnonzero(flown)
            # model (21): p' = v, v' = beta1 p + beta2 v + u; the setpoint is the acceleration it asks for
            acc = (Xf[fi] @ self.dyn.A.T + U[fi] @ self.dyn.B.T)[:, self.vidx]
            sp, sp2, clipped = self._setpoints(acc, Pf[fi], Vf[fi], kv[fi])
            SP[fi], SP2[fi], CLIP[fi] = sp, sp2, clipped
            ACC[fi] = self._expected_accel(sp, None, fi, Pf[fi], Vf[fi], kv[fi])
        return TickResult(U, SP, SP2, ERR, ERRX, CLIP, flown, stale_groups, XL, ref, ACC, np.zeros(M, dtype=bool))

    # ------------------------------------------------------------------ the safety filter's side
    def _expected_accel(self, sp: np.ndarray, ref, fi: np.ndarray, P: np.ndarray, V: np.ndarray,
                        kv: np.ndarray) -> np.ndarray:
        """The acceleration (F, 3) (mission NED, m/s^2) followers fi are expected to fly under this
        tick's setpoints sp (F, 3): the safety filter's nominal A. ``accel``: the setpoint minus the
        drag it cancels (the vehicle realises a_sp - d v). ``velocity``: k_v (v_sp - v), what the
        autopilot's velocity loop asks. ``pva``: the bridge's own model of the autopilot's position
        loop around (p^, v^, a^), a^ + k_p (p^ - p) + k_v (v^ - v) (the accel-mode tracking gains of
        :class:`VehicleResponse`), limited as an accel setpoint, with the altitude hold vertically."""
        if self.setpoint == "accel":
            a = sp.copy()
            a[:, :2] -= self.drag_per_s * V[:, :2]
            return a
        if self.setpoint == "velocity":
            return (sp - V) * kv[:, None]
        p_r, v_r, a_r = (x[fi] for x in ref)
        r = self.response
        a = a_r + r.track_kp_per_s2 * (p_r - P) + r.track_kv_per_s * (v_r - V)
        a[:, :2], _ = spt.clip_accel(a[:, :2], V[:, :2], self.max_acceleration_m_s2, self.max_velocity_m_s)
        if self.hold_altitude:
            a[:, 2] = spt.altitude_accel(-self.altitude_m, P[:, 2], V[:, 2])
        return a

    def apply_filter(self, res: TickResult, A: np.ndarray, override: np.ndarray, Pf: np.ndarray,
                     Vf: np.ndarray, kv: np.ndarray) -> np.ndarray:
        """Make the safety filter's accelerations A (M, 3) (mission NED, m/s^2, the filter's output
        for the followers) the setpoints of the followers in ``override`` (M,) bool (flown ones only);
        Pf, Vf (M, 3) measured, kv (M,) velocity-loop gains (1/s). Returns the followers changed.

        * measured loop, ``velocity``: v + A / k_v (the velocity loop produces k_v (v_sp - v) = A);
        * every other case (measured ``accel``; reference ``accel``, ``velocity`` and ``pva``): an
          acceleration-only setpoint (MASK_ACCEL, "acceleration setpoint (only afx, afy, afz)", one
          of the input combinations PX4's offboard page lists for multicopters, and ArduCopter's
          "use acceleration") of A itself; vertically the nominal's own value (the altitude hold or
          the model's; the filter changes north and east only). Not clipped again: A is within the
          filter's acceleration disc, and a clip would undo the barrier.

        Drag: NOT compensated here (accel mode's nominal setpoints still add d v). A vehicle with
        drag d flies A - d v: relative to its neighbour the drag term is -d dv, which along a
        closing direction only adds braking to h'' (the barrier's error is on the safe side while
        the pair closes, and the latency margin covers the rest). Compensating a drag the vehicle
        does not have is positive velocity feedback, v' = A + d v: on the built-in fleet (no drag;
        PX4's response model says 1/s) the filtered followers ran away (error 71 m in 10 s) and the
        pair breached r_min; ArduCopter integrates acceleration targets into its own position loop
        (no drag either).

        Reference consistency (reference loop): a follower the filter flew this tick is re-anchored:
        its reference state x^_i becomes its measured state propagated over one period with A
        (p + v dt + A dt^2 / 2, v + A dt: where the vehicle is expected at the next tick), counted in
        ``filter_anchored``. Left alone, x^_i would go on along the nominal path the filter refused,
        and when the filter lets go the autopilot's position loop would pull the vehicle back onto
        it, through the conflict the filter avoided, and agent i would share a state its vehicle is
        not in. Filtering the reference's own input instead was rejected: the reference is up to the
        tracking error (PX4 SIH 1.5 m, the order of r_min) away from the vehicle, so a safe
        reference says nothing about the measured distances the filter must keep."""
        fi = np.flatnonzero(np.asarray(override, dtype=bool) & res.flown)
        if not fi.size:
            return fi
        if self.lag is not None:                # not the reference's position this tick: not a sample
            self.lag.forget_last(fi)
        Af, P, V = A[fi], Pf[fi], Vf[fi]
        if self.loop == "measured" and self.setpoint == "velocity":
            sp = res.setpoint[fi].copy()
            sp[:, :2] = V[:, :2] + Af[:, :2] / kv[fi, None]
        else:
            sp = Af.copy()
        res.setpoint[fi] = sp
        res.horizontal[fi] = sp[:, :2]
        res.filtered[fi] = True
        if self.loop == "reference" and self.Xref is not None and self._pending is not None:
            ok = np.isfinite(P).all(axis=1) & np.isfinite(V).all(axis=1) & np.isfinite(Af).all(axis=1)
            g = fi[ok]
            if g.size:                          # re-anchored at the next advance, over the time that elapsed
                t0, Uf, flown, _ = self._pending
                self._pending = (t0, Uf, flown, (g, P[ok].copy(), V[ok].copy(), Af[ok].copy()))
                self.filter_anchored[g] += 1
        return fi

    # ------------------------------------------------------------------ pva: reference states
    def _reference(self, Xf: np.ndarray, stamp_f: np.ndarray) -> np.ndarray:
        """The agents' reference states x^_i (M, n): started at the measured states, re-anchored to
        the measurement when the vehicle is more than ``anchor_m`` from its reference."""
        if self.Xref is None:
            self.Xref = np.where(np.isnan(Xf), 0.0, Xf).copy()
        has = ~np.isnan(stamp_f)
        dp = np.linalg.norm((Xf - self.Xref)[:, self.pidx], axis=1)
        far = has & (dp > self.anchor_m)
        if far.any():
            self.Xref[far] = Xf[far]
            self.anchored[far] += 1
        return self.Xref

    def _zoh_step(self, dt: float):
        """(Ad, Bd) of model (1) over dt s with u held, cached per 0.1 ms (at most 512 kept)."""
        return self._zoh_cached(self._step_zoh, dt, 4)

    def advance_to(self, t: float) -> None:
        """Reference loop: apply the last tick's advance, x^_i(t) = Ad(dt) x^_i + Bd(dt) u_i (exact ZOH of
        model (1) with u_i held since that tick, dt = t - its time, at most MAX_ADVANCE_S), for the
        followers flown then; a follower the safety filter flew is re-anchored to its measured state
        propagated with the filter's acceleration A over dt (p + v dt + A dt^2 / 2, v + A dt).
        Idempotent within a tick. The time is the formation clock's, the one h_i(t) and x_0k(t) are read
        on: with the nominal period instead, a loop whose ticks stretched to 1.5-3 periods integrated its
        references 1.5-3 times slower than its formation moved and lagged it by 2.1-4.0 m on demo-uav
        (perfect tracking; tests/test_bridge_formation_loop.py)."""
        if self._pending is None or self.Xref is None:
            return
        t0, Uf, flown, filt = self._pending
        dt = float(t) - t0
        if dt <= 0.0:
            return
        self._pending = None
        if dt > MAX_ADVANCE_S:
            self.long_steps += 1
            dt = MAX_ADVANCE_S
        Ad, Bd = self._zoh_step(dt)
        X = self.Xref
        self.Xref = np.where(flown[:, None], X @ Ad.T + Uf @ Bd.T, X)
        if filt is not None:
            g, P, V, A = filt
            self.Xref[g] = self.states_from(P + V * dt + 0.5 * A * dt * dt, V + A * dt)

    def _advance(self, t: float, U: np.ndarray, flown: np.ndarray):
        """The setpoint (p, v, a) in the mission frame (M, 3) each, ``lead_s`` ahead of the reference
        at t (the autopilot's own lag, measured on PX4 SIH), and the advance x^_i <- Ad x^_i + Bd u_i
        (exact ZOH, model (1)) held for :meth:`advance_to` at the next tick."""
        Uf = np.where(np.isnan(U), 0.0, U)
        X = self.Xref
        if self.lag is None:
            Xl = X @ self._Al.T + Uf @ self._Bl.T                 # x^(t + lead) with u held
        else:                                                     # each follower its own estimated lead
            Xl = np.empty_like(X)
            leads = np.round(self.lag.lead_s, 2)
            for lead in np.unique(leads):
                rows = leads == lead
                Al, Bl = self._zoh_lead(lead)
                Xl[rows] = X[rows] @ Al.T + Uf[rows] @ Bl.T
        acc = (Xl @ self.dyn.A.T + Uf @ self.dyn.B.T)[:, self.vidx]
        M = len(X)
        p3, v3, a3 = np.zeros((M, 3)), np.zeros((M, 3)), np.zeros((M, 3))
        for c, (pi, vi) in enumerate(zip(self.dyn.position_index, self.dyn.velocity_index)):
            k = self.axes[c]
            p3[:, k] = Xl[:, pi] - (self.altitude_m if k == 2 else 0.0)
            v3[:, k] = Xl[:, vi]
            a3[:, k] = acc[:, c]
        if self.hold_altitude:
            p3[:, 2] = -self.altitude_m
        self._pending = (float(t), Uf, flown.copy(), None)
        return p3, v3, a3

    def _tracking(self, ref, fi: np.ndarray, P: np.ndarray, V: np.ndarray):
        """Reference loop: (setpoints (F, 3), horizontal part (F, 2), clipped (F,)) for followers fi
        tracking their references ref = (p^, v^, a^) (M, 3) each; P, V (F, 3) measured."""
        p_r, v_r, a_r = (x[fi] for x in ref)
        r = self.response
        if self.setpoint == "pva":
            vh, clipped = spt.clip_velocity(v_r[:, :2], self.max_velocity_m_s)
            return v_r, vh, clipped
        if self.setpoint == "velocity":
            vsp = v_r + r.track_kp_per_s * (p_r - P)
            vh, clipped = spt.clip_velocity(vsp[:, :2], self.max_velocity_m_s)
            vsp[:, :2] = vh
            if self.hold_altitude:
                vsp[:, 2] = spt.altitude_velocity(-self.altitude_m, P[:, 2])
            return vsp, vh, clipped
        a = a_r + r.track_kp_per_s2 * (p_r - P) + r.track_kv_per_s * (v_r - V) + self.drag_per_s * V
        ah, clipped = spt.clip_accel(a[:, :2], V[:, :2], self.max_acceleration_m_s2, self.max_velocity_m_s)
        a[:, :2] = ah
        if self.hold_altitude:
            a[:, 2] = spt.altitude_accel(-self.altitude_m, P[:, 2], V[:, 2])
        return a, ah, clipped

    def _setpoints(self, acc: np.ndarray, P: np.ndarray, V: np.ndarray, kv: np.ndarray):
        """(setpoints (F, 3), horizontal part (F, 2), clipped (F,)) in the mission frame."""
        F = len(acc)
        a3 = np.zeros((F, 3))
        a3[:, self.axes] = acc
        if self.setpoint == "accel":
            # the vehicle realises a_sp - d v (its drag, measured on PX4 SIH: 1/s): ask for d v more
            a3[:, :2] += self.drag_per_s * V[:, :2]
            ah, clipped = spt.clip_accel(a3[:, :2], V[:, :2], self.max_acceleration_m_s2, self.max_velocity_m_s)
            a3[:, :2] = ah
            if self.hold_altitude:
                a3[:, 2] = spt.altitude_accel(-self.altitude_m, P[:, 2], V[:, 2])
            return a3, ah, clipped
        vsp = V + a3 / kv[:, None]
        vh, clipped = spt.clip_velocity(vsp[:, :2], self.max_velocity_m_s)
        vsp[:, :2] = vh
        if self.hold_altitude:
            vsp[:, 2] = spt.altitude_velocity(-self.altitude_m, P[:, 2])
        return vsp, vh, clipped

    def pva_feedforward(self, acc: np.ndarray, vel: np.ndarray) -> np.ndarray:
        """The acceleration feed-forward (3,) or (F, 3) (mission NED, m/s^2) of a pva setpoint whose
        reference has velocity ``vel`` and acceleration ``acc``: acc + d vel horizontally, d the
        vehicle's own linear drag (:attr:`VehicleResponse.drag_per_s`, PX4 SIH SIH_KDV/SIH_MASS =
        1/s; ArduCopter 0). PX4 adds the feed-forward to its velocity PID's output; without the d vel
        term that PID's integrator has to supply the drag along a moving reference, a bias that
        turns with the velocity (1.6 m/s^2 on sitl-px4's polygons) and that the integrator follows
        late: the vehicle lags its setpoint. The term uses the reference's velocity, never the
        measured one (pure feed-forward: no velocity feedback, whatever the true drag)."""
        a = np.array(acc, dtype=float, copy=True)
        if self.drag_per_s:
            a[..., :2] += self.drag_per_s * np.asarray(vel, dtype=float)[..., :2]
        return a

    def leader_vectors(self, xref: np.ndarray):
        """Mission-frame (p, v, a) (3,) each along x_0k(t) = xref (n,); a = (A x_0k)_v."""
        p = np.array([0.0, 0.0, -self.altitude_m])
        vel, acc = np.zeros(3), np.zeros(3)
        xd = self.dyn.A @ xref
        for c, (pi, vi) in enumerate(zip(self.dyn.position_index, self.dyn.velocity_index)):
            k = self.axes[c]
            p[k] = xref[pi] - (self.altitude_m if k == 2 else 0.0)
            vel[k], acc[k] = xref[vi], xd[vi]
        return p, vel, acc
