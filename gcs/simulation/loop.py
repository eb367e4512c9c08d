"""Offline closed loop of protocol (6) on a mission, with files and figures (``tvgf simulate``).

What is simulated
-----------------
Leaders follow (2), x_0k' = A x_0k, evaluated exactly (x_0k(t) = expm(A t) x_0k(0)).
Followers follow (1), x_i' = A x_i + B u_i, under protocol (6) with the gain of
Algorithm 1 (:func:`gcs.design.design`), run as a digital controller: every ``dt``
seconds each follower's :class:`gcs.protocol.AgentController` (the one implementation
of (6) and (8) that ``tvgf fly`` also runs) computes u_i from what its in-neighbours
would broadcast (x_j - h_j) and from its pinned leader's state x_0k, and the input is
held until the next tick (zero-order hold).

Integrator: the plant is linear, so between ticks it is integrated *exactly* by its
zero-order-hold discretisation x_{k+1} = Ad x_k + Bd u_k, with
[[Ad, Bd], [0, I]] = expm([[A, B], [0, 0]] dt) (one matrix exponential per run). There
is no truncation error: the simulation is the exact sampled-data closed loop, which is
what a ground station or autopilot running (6) at 1/dt Hz produces. It differs from the
paper's continuous-time loop by O(dt) (about 0.01 state units at dt = 0.01 s on
paper-3d-corrected; ``summary.json`` reports it as ``continuous_loop_deviation`` when (7)
holds), and it never drifts or goes unstable for lack of step-size control. h_i, dh_i/dt
and r_i come from :mod:`gcs.core.formation` (exact formulas) at every tick.

Speed: h_i and dh_i/dt of all followers are evaluated once for the whole time grid by the
vectorised :class:`gcs.core.formation.Formation` and handed to every AgentController as one
:class:`gcs.core.formation.FormationTable` (exact on the ticks; the control law is untouched).

Two paths compute the same sampled-data loop: ``path="agents"`` (default, per-agent
controllers; what the CLI runs) and ``path="vectorised"`` (the whole-fleet reference
:func:`gcs.protocol.protocol_vectorised`, used by tests and benchmarks).

Distances in the summary are also taken between ticks (INTERSAMPLE = 8 points per period
of the exact ZOH solution): with the paper's gains a violating start brings two followers
together and apart within a few milliseconds, i.e. inside one 10 ms period.

CLI (``tvgf simulate``): one run (files, figures, summary), ``--compare`` (Fig. 8) or
``--runs N`` (Monte Carlo, :mod:`gcs.simulation.montecarlo`). Exit status: 0; 1 when a single run
brings two followers of one group within r_min (its success criterion); 2 for bad input.

Safety filter (``safety``, opt-in; ``tvgf simulate --filter``): the runtime CBF filter of
:mod:`gcs.core.safety_filter` between u_i and the plant on every tick: the commanded acceleration of
model (21), a_i = (A x_i + B u_i) on the velocity rows, is filtered against every other follower and
every real leader (a leader with a ``vehicle``, flying x_0k(t), not filtered), and u_i is recomputed
from it. ``SimResult.safety`` logs every tick (:class:`SafetyLog`). Test harnesses may also pass
``plant`` (replaces the exact ZOH step: disturbances, latency, saturation, a vehicle that ignores its
input) and ``controlled`` (the followers whose autopilot flies the setpoints; the others get no
share of the filter's constraints). The paper's protocol alone is what ``simulate`` reproduces by
default, so the filter is off unless asked for.

Shapes: M followers, N leaders, n states, m inputs, T samples; x (T, M, n), u (T, M, m).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

from gcs.core.sampled import fleet_operator, zoh

from gcs.core.apf import ApfParams, input_map, repulsion_input
from gcs.core.dynamics import leader_states
from gcs.core.design import Design, design
from gcs.mission.loader import Mission
from gcs.core.choices import Controller, SimPath
from gcs.core.formation import FormationTable
from gcs.core.protocol import AgentController, Shared, controllers_for, protocol_vectorised
from gcs.core.safety_filter import SafetyFilter

__all__ = ["SimResult", "SafetyLog", "mission_filter", "simulate", "tick_times", "intra_pairs", "pair_distances", "inter_min_series", "intersample",
           "continuous_reference", "DEFAULT_DT"]

DEFAULT_DT = 0.01
INTERSAMPLE = 8           # distance samples per controller period in the summary (exact ZOH solution)
CONTINUOUS_CHECK_MAX = 600  # M n above which the dense expm check against the continuous loop is skipped
MAX_PAIR_COLUMNS = 300    # intra-group pair distance columns written to the time-series files
CONVERGED_TOL = 0.05       # final ||e_i|| counted as "converged" in the printed verdict (state units)


# ----------------------------------------------------------------------------- core (pure)
@dataclass
class SafetyLog:
    """What the safety filter did on every tick, (T, M) arrays for the followers (m/s^2, m, s).

    active: a CBF share changed a_i; clipped: the nominal exceeded a_max; change: ||a_i - a_nominal,i||;
    correction: ||a_i - clip(a_nominal,i)|| (the barrier's part of the change); slack: the CBF
    relaxation left (0 when feasible); min_h: the smallest h_ij = d - r_min - delta (inf:
    nothing in reach); U_nominal (T, M, m): protocol (6)'s u before the filter; filter_s (T,): wall
    time of the filter per tick; params: :meth:`SafetyFilter.describe`.
    """

    active: np.ndarray
    clipped: np.ndarray
    change: np.ndarray
    correction: np.ndarray
    slack: np.ndarray
    min_h: np.ndarray
    U_nominal: np.ndarray
    filter_s: np.ndarray
    params: dict


@dataclass
class SimResult:
    """A simulated run. times (T,), X (T, M, n), XL (T, N, n), H (T, M, n), U (T, M, m).

    U[k] is the input held on [t_k, t_k + dt); the last row is the controller's output at
    the final time (not applied). ``controller``: :class:`Controller`; ``path``: :class:`SimPath`.
    """

    times: np.ndarray
    X: np.ndarray
    XL: np.ndarray
    H: np.ndarray
    U: np.ndarray
    dt: float
    controller: Controller
    path: SimPath
    design: Design
    x_init: np.ndarray
    x0_leaders: np.ndarray
    apf: ApfParams | None = None
    notes: list[str] = field(default_factory=list)
    wall_time: float = 0.0
    safety: SafetyLog | None = None

    def errors(self, group_of: np.ndarray) -> np.ndarray:
        """e_i = x_i - h_i - x_0k, (T, M, n)."""
        return self.X - self.H - self.XL[:, group_of, :]


def tick_times(duration_s: float, dt_s: float) -> np.ndarray:
    """The controller's ticks t_k = k dt_s, k = 0..ceil(duration_s/dt_s) (the last is >= duration_s)."""
    steps = int(np.ceil(duration_s / dt_s - 1e-9))
    return np.arange(steps + 1) * dt_s


def intra_pairs(group_of: np.ndarray) -> np.ndarray:
    """(P, 2) follower index pairs (a < b) of the same group, group by group."""
    out = []
    for k in np.unique(group_of):
        mem = np.flatnonzero(group_of == k)
        for q, a in enumerate(mem):
            for b in mem[q + 1:]:
                out.append((a, b))
    return np.asarray(out, dtype=int).reshape(-1, 2)


def mission_filter(ms: Mission, dt: float, latency_s: float = 0.0, a_max_m_s2: float | None = None,
                   **kw) -> SafetyFilter:
    """The safety filter for a mission's vehicles: r_min = the mission's, a_max = ``flight.max_acceleration``
    unless given, acting on the north and east position axes of model (21) (``uav`` preset only; distances
    on all the model's position axes). ``kw``: k1, k2, omega, a_unfiltered_m_s2 of :class:`SafetyFilter`."""
    dyn = ms.dyn
    if dyn.preset != "uav" or dyn.velocity_index is None:
        raise ValueError(f"the safety filter needs model (21) (preset uav); {ms.name} uses {dyn.preset}")
    axes = [c for c, a in enumerate(dyn.position_axes) if a in ("north", "east")]
    if not axes:
        raise ValueError(f"the safety filter acts on north/east; {ms.name} has axes {list(dyn.position_axes)}")
    a_max = float(ms.flight.max_acceleration if a_max_m_s2 is None else a_max_m_s2)
    return SafetyFilter(ms.r_min, a_max, dt, latency_s, axes=axes, **kw)


def simulate(ms: Mission, duration: float | None = None, dt: float = DEFAULT_DT, controller: str = "tvgf",
             x_init: np.ndarray | None = None, x0_leaders: np.ndarray | None = None, des: Design | None = None,
             apf: ApfParams | None = None, path: str = "agents", progress=None, safety: SafetyFilter | None = None,
             plant=None, controlled: np.ndarray | None = None) -> SimResult:
    """Run the sampled-data closed loop (see module doc). Pure: arrays in, a SimResult out.

    x_init (M, n), x0_leaders (N, n) override the mission's. ``progress(k_done)`` is
    called every few hundred steps if given. ``path="vectorised"`` supports only tvgf.
    ``safety``: the runtime filter (:func:`mission_filter`), applied on every tick (agents path only).
    ``plant(k, t, X_k, U_k) -> X_{k+1}`` replaces the exact ZOH step; ``controlled`` (M,) bool: the
    followers that fly their setpoints (default all), the others take no share of the filter.
    """
    t_wall = time.perf_counter()
    dyn, top = ms.dyn, ms.top
    A, B = dyn.A, dyn.B
    M, n, N, m = top.M, dyn.n, top.N, dyn.m
    des = des or design(A, B, top, ms.Q, ms.R)
    K = des.K
    T_end = ms.horizon if duration is None else float(duration)
    times = tick_times(T_end, dt)
    steps = len(times) - 1
    xi = (ms.x_init if x_init is None else np.asarray(x_init, dtype=float)).copy()
    xL0 = (ms.x0_leaders if x0_leaders is None else np.asarray(x0_leaders, dtype=float)).copy()
    Ad, Bd = zoh(A, B, dt)
    H, Hd = ms.formation.h(times), ms.formation.hdot(times)          # (T, M, n) exact
    XL = leader_states(A, xL0, times)                                 # (T, N, n) exact, eq. (2)
    X = np.empty((len(times), M, n))
    U = np.empty((len(times), M, m))
    X[0] = xi
    try:
        controller, path = Controller(controller), SimPath(path)
    except ValueError as exc:
        raise ValueError(f"unknown controller or path: {exc}") from None
    if apf is None and controller == "apf":
        apf = ApfParams.default(ms.r_min, ms.dyn.preset)

    hook = None
    if path == "vectorised":
        if controller != "tvgf":
            raise ValueError("the vectorised path runs protocol (6) only")
        if safety is not None or plant is not None:
            raise ValueError("the safety filter and a plant run on the agents path only")
        G = fleet_operator(dyn, top, K)                                     # (M m, M n)
        C = protocol_vectorised(dyn, top, K, np.zeros((len(times), M, n)), H, Hd, XL)   # (T, M, m): u at x = 0
        # x_{k+1} = (I (x) Ad) x_k + (I (x) Bd) u_k with u_k = G x_k + c_k, as one recurrence
        IBd = np.kron(np.eye(M), Bd)
        Phi = np.kron(np.eye(M), Ad) + IBd @ G
        drive = C.reshape(len(times), -1) @ IBd.T                      # (T, M n)
        Xf = X.reshape(len(times), -1)
        x = xi.reshape(-1)
        Xf[0] = x
        for k in range(steps):
            x = Phi @ x + drive[k]
            Xf[k + 1] = x
        U[:] = (Xf @ G.T).reshape(len(times), M, m) + C
    else:                                                                   # SimPath.AGENTS
        ctrls = controllers_for(dyn, top, ms.formation, K, table=FormationTable(0.0, dt, H, Hd))
        nbrs = [list(c.weights) for c in ctrls]
        pins = [list(c.pins) for c in ctrls]
        if controller == "apf":
            Gin = input_map(A, B, ms.dist_index)
            di = ms.dist_index
        hook = None if safety is None else _SafetyHook(ms, safety, len(times), controlled)
        for k in range(len(times)):
            t = float(times[k])
            Xk = X[k]
            shared = [c.shared(t, Xk[i]) for i, c in enumerate(ctrls)]          # what each follower broadcasts
            lead = [Shared(XL[k, q], t) for q in range(N)]                      # what each leader broadcasts
            if controller == "apf":
                P = Xk[:, di]
            for i, c in enumerate(ctrls):
                out = c.control(t, Xk[i], {j: shared[j] for j in nbrs[i]}, {q: lead[q] for q in pins[i]})
                u = out.u
                if controller == "apf":
                    u = u + repulsion_input(Gin, P[i], np.delete(P, i, axis=0), apf)
                U[k, i] = u
            if hook is not None:
                U[k] = hook(k, Xk, U[k], XL[k])
            if k < steps:
                X[k + 1] = Xk @ Ad.T + U[k] @ Bd.T if plant is None else plant(k, t, Xk, U[k])
            if progress is not None and (k % 200 == 0 or k == steps):
                progress(k)
    return SimResult(times=times, X=X, XL=XL, H=H, U=U, dt=dt, controller=controller, path=path, design=des,
                     x_init=xi, x0_leaders=xL0, apf=apf if controller == "apf" else None,
                     wall_time=time.perf_counter() - t_wall, safety=None if hook is None else hook.log())


class _SafetyHook:
    """The safety filter on one tick of the agents path: a_i = (A x_i + B u_i)_v of model (21), filtered
    against the other followers and the real leaders (not filtered), back to u_i = Bv^-1 (a_i - (A x_i)_v)."""

    def __init__(self, ms: Mission, flt: SafetyFilter, T: int, controlled):
        dyn, top = ms.dyn, ms.top
        M, m = top.M, dyn.m
        self.flt, self.A, self.B = flt, dyn.A, dyn.B
        self.pidx, self.vidx = list(dyn.position_index), list(dyn.velocity_index)
        self.Bv = dyn.B[self.vidx, :]                                  # (d, m), the identity for model (21)
        self.real = np.array(sorted(v.index for v in ms.vehicles if v.role == "leader"), dtype=int)
        ctrl = np.ones(M, dtype=bool) if controlled is None else np.asarray(controlled, dtype=bool).reshape(M)
        self.ctrl = np.concatenate([ctrl, np.zeros(len(self.real), dtype=bool)])
        self.M = M
        self.active = np.zeros((T, M), dtype=bool)
        self.clipped = np.zeros((T, M), dtype=bool)
        self.change = np.zeros((T, M))
        self.correction = np.zeros((T, M))
        self.slack = np.zeros((T, M))
        self.min_h = np.full((T, M), np.inf)
        self.U_nominal = np.zeros((T, M, m))
        self.filter_s = np.zeros(T)

    def __call__(self, k: int, Xk: np.ndarray, Uk: np.ndarray, XLk: np.ndarray) -> np.ndarray:
        X = np.concatenate([Xk, XLk[self.real]]) if len(self.real) else Xk
        U = np.concatenate([Uk, np.zeros((len(self.real), Uk.shape[1]))]) if len(self.real) else Uk
        drift = (X @ self.A.T)[:, self.vidx]                           # (A x)_v
        a_nom = drift + U @ self.B[self.vidx].T                         # model (21): v' = beta1 p + beta2 v + u
        t0 = time.perf_counter()
        res = self.flt.filter(X[:, self.pidx], X[:, self.vidx], a_nom, self.ctrl)
        self.filter_s[k] = time.perf_counter() - t0
        M = self.M
        self.U_nominal[k] = Uk
        self.active[k], self.clipped[k] = res.active[:M], res.clipped[:M]
        self.change[k], self.correction[k] = res.change[:M], res.correction[:M]
        self.slack[k], self.min_h[k] = res.slack[:M], res.min_h[:M]
        out = Uk.copy()
        c = self.ctrl[:M]
        out[c] = np.linalg.lstsq(self.Bv, (res.A[:M] - drift[:M])[c].T, rcond=None)[0].T
        return out

    def log(self) -> SafetyLog:
        return SafetyLog(active=self.active, clipped=self.clipped, change=self.change, correction=self.correction,
                         slack=self.slack,
                         min_h=self.min_h, U_nominal=self.U_nominal, filter_s=self.filter_s,
                         params=self.flt.describe())


def pair_distances(P: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """||p_a - p_b|| for each pair, P (T, M, d) -> (T, len(pairs))."""
    if len(pairs) == 0:
        return np.zeros((P.shape[0], 0))
    return np.linalg.norm(P[:, pairs[:, 0], :] - P[:, pairs[:, 1], :], axis=2)


def inter_min_series(P: np.ndarray, group_of: np.ndarray) -> np.ndarray:
    """Smallest distance between followers of different groups at each sample, (T,)."""
    T, M, _ = P.shape
    diff = group_of[:, None] != group_of[None, :]
    if not diff.any():
        return np.full(T, np.inf)
    a, b = np.nonzero(np.triu(diff, 1))
    out = np.full(T, np.inf)
    for s in range(0, len(a), 4096):                  # chunks: memory stays O(T * 4096)
        d = np.linalg.norm(P[:, a[s:s + 4096], :] - P[:, b[s:s + 4096], :], axis=2)
        out = np.minimum(out, d.min(axis=1))
    return out


def continuous_reference(ms: Mission, des: Design, x_init: np.ndarray, x0_leaders: np.ndarray,
                         times: np.ndarray) -> np.ndarray:
    """The paper's continuous-time closed loop, exactly: x_i = e_i + x_0k + h_i with
    e(t) = expm((I (x) A + L1 (x) B K) t) e(0) (valid when (7) holds); (T, M, n)."""
    top, A, B = ms.top, ms.dyn.A, ms.dyn.B
    M, n = x_init.shape
    Acl = np.kron(np.eye(M), A) + np.kron(top.L1, B @ des.K)
    e = (x_init - x0_leaders[top.group_of] - ms.formation.h(float(times[0]))).reshape(-1)
    dts = np.diff(times)
    E = np.empty((len(times), M * n))
    E[0] = e
    if len(dts) and np.allclose(dts, dts[0], rtol=1e-9, atol=1e-12):
        Phi = sla.expm(Acl * dts[0])
        for k in range(1, len(times)):
            E[k] = Phi @ E[k - 1]
    else:
        for k, t in enumerate(times[1:], 1):
            E[k] = sla.expm(Acl * (t - times[0])) @ e
    XL = leader_states(A, x0_leaders, times)
    return E.reshape(len(times), M, n) + XL[:, top.group_of, :] + ms.formation.h(times)


def intersample(ms: Mission, res: SimResult, sub: int) -> tuple[np.ndarray, np.ndarray]:
    """The exact ZOH trajectory between ticks: x(t_k + s) = expm(A s) x_k + Bd(s) u_k at
    s = j dt / sub, j = 0..sub-1; returns (times ((T-1) sub + 1,), X (same, M, n))."""
    if sub <= 1:
        return res.times, res.X
    A, B = ms.dyn.A, ms.dyn.B
    Tm1 = len(res.times) - 1
    Xs = np.empty((Tm1, sub) + res.X.shape[1:])
    for j in range(sub):
        Ad, Bd = zoh(A, B, j * res.dt / sub)
        Xs[:, j] = res.X[:-1] @ Ad.T + res.U[:-1] @ Bd.T
    t = (res.times[:-1, None] + np.arange(sub)[None, :] * (res.dt / sub)).reshape(-1)
    return np.append(t, res.times[-1]), np.concatenate([Xs.reshape((-1,) + res.X.shape[1:]), res.X[-1:]])


# ----------------------------------------------------------------------------- files


# ----------------------------------------------------------------------------- --compare (Fig. 8)


# ----------------------------------------------------------------------------- CLI

