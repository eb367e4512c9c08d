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
and r_i come from :mod:`gcs.formation` (exact formulas) at every tick.

Speed: h_i and dh_i/dt of all followers are evaluated once for the whole time grid by the
vectorised :class:`gcs.formation.Formation`, and each AgentController is handed its slice
(its ``h`` method is served from that cache; the control law itself is untouched).

Two paths compute the same sampled-data loop: ``path="agents"`` (default, per-agent
controllers; what the CLI runs) and ``path="vectorised"`` (the whole-fleet reference
:func:`gcs.protocol.protocol_vectorised`, used by tests and benchmarks).

Distances in the summary are also taken between ticks (INTERSAMPLE = 8 points per period
of the exact ZOH solution): with the paper's gains a violating start brings two followers
together and apart within a few milliseconds, i.e. inside one 10 ms period.

CLI (``tvgf simulate``): one run (files, figures, summary), ``--compare`` (Fig. 8) or
``--runs N`` (Monte Carlo, :mod:`gcs.montecarlo`). Exit status: 0; 1 when a single run
brings two followers of one group within r_min (its success criterion); 2 for bad input.

Shapes: M followers, N leaders, n states, m inputs, T samples; x (T, M, n), u (T, M, m).
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.linalg as sla

from .apf import ApfParams, input_map, repulsion_input
from .certificate import formation_separation, leader_states, paper_bound, reference_separation, rigorous_bound
from .design import Design, design
from .formation import residual_7
from .mission import Mission, MissionError, load_mission
from .protocol import AgentController, Shared, controllers_for, protocol_vectorised

__all__ = ["SimResult", "zoh", "simulate", "summarize", "intra_pairs", "add_arguments", "run", "DEFAULT_DT"]

DEFAULT_DT = 0.01
INTERSAMPLE = 8           # distance samples per controller period in the summary (exact ZOH solution)
CONTINUOUS_CHECK_MAX = 600  # M n above which the dense expm check against the continuous loop is skipped
MAX_PAIR_COLUMNS = 300    # intra-group pair distance columns written to the time-series files
CONVERGED_TOL = 0.05       # final ||e_i|| counted as "converged" in the printed verdict (state units)


# ----------------------------------------------------------------------------- core (pure)
@dataclass
class SimResult:
    """A simulated run. times (T,), X (T, M, n), XL (T, N, n), H (T, M, n), U (T, M, m).

    U[k] is the input held on [t_k, t_k + dt); the last row is the controller's output at
    the final time (not applied). ``controller`` is "tvgf" or "apf"; ``path`` "agents" or
    "vectorised".
    """

    times: np.ndarray
    X: np.ndarray
    XL: np.ndarray
    H: np.ndarray
    U: np.ndarray
    dt: float
    controller: str
    path: str
    design: Design
    x_init: np.ndarray
    x0_leaders: np.ndarray
    apf: ApfParams | None = None
    notes: list[str] = field(default_factory=list)
    wall_time: float = 0.0

    def errors(self, group_of: np.ndarray) -> np.ndarray:
        """e_i = x_i - h_i - x_0k, (T, M, n)."""
        return self.X - self.H - self.XL[:, group_of, :]


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation: Ad = expm(A dt), Bd = int_0^dt expm(A s) ds B."""
    n, m = B.shape
    Mx = np.zeros((n + m, n + m))
    Mx[:n, :n], Mx[:n, n:] = A, B
    E = sla.expm(Mx * dt)
    return E[:n, :n], E[:n, n:]


def time_grid(duration: float, dt: float) -> np.ndarray:
    """t_k = k dt, k = 0..ceil(duration/dt) (the last sample is >= duration)."""
    steps = int(np.ceil(duration / dt - 1e-9))
    return np.arange(steps + 1) * dt


def leader_grid(A: np.ndarray, x0: np.ndarray, dt: float, count: int) -> np.ndarray:
    """Leaders of (2) on t_k = k dt, k < count: x_0k(t_k) = expm(A k dt) x_0k(0); (count, N, n).

    Same values as gcs.certificate.leader_states (exact matrix exponential), computed by
    doubling: rows [2^j, 2^(j+1)) are rows [0, 2^j) times expm(A 2^j dt), so 12 matrix
    products instead of 3,000 for a 30 s run at 10 ms.
    """
    out = np.empty((count,) + x0.shape)
    out[0] = x0
    PhiT = sla.expm(A * dt).T
    filled = 1
    while filled < count:
        take = min(filled, count - filled)
        out[filled:filled + take] = out[:take] @ PhiT
        filled += take
        PhiT = PhiT @ PhiT
    return out


def intra_pairs(group_of: np.ndarray) -> np.ndarray:
    """(P, 2) follower index pairs (a < b) of the same group, group by group."""
    out = []
    for k in np.unique(group_of):
        mem = np.flatnonzero(group_of == k)
        for q, a in enumerate(mem):
            for b in mem[q + 1:]:
                out.append((a, b))
    return np.asarray(out, dtype=int).reshape(-1, 2)


def fleet_operator(ms: Mission, K: np.ndarray) -> np.ndarray:
    """The linear part of protocol (6) for the fleet as one matrix G (M m, M n): u = G x + c(t).

    Obtained by applying :func:`gcs.protocol.protocol_vectorised` to the unit vectors
    (h = dh/dt = x_0 = 0), so it is (6) by construction, not a re-derivation.
    """
    M, n, N = ms.top.M, ms.dyn.n, ms.top.N
    basis = np.eye(M * n).reshape(M * n, M, n)
    Gb = protocol_vectorised(ms.dyn, ms.top, K, basis, np.zeros((M, n)), np.zeros((M, n)), np.zeros((N, n)))
    return Gb.reshape(M * n, -1).T


def sampled_closed_loop_radius(ms: Mission, K: np.ndarray, dt: float) -> float:
    """Spectral radius of the sampled-data error dynamics I (x) Ad + L1 (x) Bd K (< 1: stable).

    With the Schur form L1 = U T U^*, the matrix is similar to the block-triangular
    I (x) Ad + T (x) Bd K, so its eigenvalues are those of Ad + lambda Bd K over the
    eigenvalues lambda of L1: M small eigenproblems instead of one (M n)^2 one.
    """
    Ad, Bd = zoh(ms.dyn.A, ms.dyn.B, dt)
    BdK = Bd @ K
    lams = np.linalg.eigvals(ms.top.L1)
    return float(max(np.abs(np.linalg.eigvals(Ad + lam * BdK)).max() for lam in lams))


def _cache_formation(ctrl: AgentController, H: np.ndarray, Hd: np.ndarray, dt: float) -> None:
    """Serve ctrl.h(t) from the precomputed grid (H, Hd (T, M, n)); other times: exact formulas."""
    i = ctrl.index
    exact = ctrl.h

    def h(t: float):
        k = int(round(t / dt))
        if 0 <= k < len(H) and abs(k * dt - t) <= 1e-9 * max(1.0, abs(t)):
            return H[k, i], Hd[k, i]
        return exact(t)

    ctrl.h = h


def simulate(ms: Mission, duration: float | None = None, dt: float = DEFAULT_DT, controller: str = "tvgf",
             x_init: np.ndarray | None = None, x0_leaders: np.ndarray | None = None, des: Design | None = None,
             apf: ApfParams | None = None, path: str = "agents", progress=None) -> SimResult:
    """Run the sampled-data closed loop (see module doc). Pure: arrays in, a SimResult out.

    x_init (M, n), x0_leaders (N, n) override the mission's. ``progress(k_done)`` is
    called every few hundred steps if given. ``path="vectorised"`` supports only tvgf.
    """
    t_wall = time.perf_counter()
    dyn, top = ms.dyn, ms.top
    A, B = dyn.A, dyn.B
    M, n, N, m = top.M, dyn.n, top.N, dyn.m
    des = des or design(A, B, top, ms.Q, ms.R)
    K = des.K
    T_end = ms.horizon if duration is None else float(duration)
    times = time_grid(T_end, dt)
    steps = len(times) - 1
    xi = (ms.x_init if x_init is None else np.asarray(x_init, dtype=float)).copy()
    xL0 = (ms.x0_leaders if x0_leaders is None else np.asarray(x0_leaders, dtype=float)).copy()
    Ad, Bd = zoh(A, B, dt)
    H, Hd = ms.formation.h(times), ms.formation.hdot(times)          # (T, M, n) exact
    XL = leader_grid(A, xL0, dt, len(times))                          # (T, N, n) exact
    X = np.empty((len(times), M, n))
    U = np.empty((len(times), M, m))
    X[0] = xi
    if controller not in ("tvgf", "apf"):
        raise ValueError(f"unknown controller {controller!r}")
    if apf is None and controller == "apf":
        apf = ApfParams.default(ms.r_min, ms.dyn.preset)

    if path == "vectorised":
        if controller != "tvgf":
            raise ValueError("the vectorised path runs protocol (6) only")
        G = fleet_operator(ms, K)                                      # (M m, M n)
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
    elif path == "agents":
        ctrls = controllers_for(dyn, top, ms.formation, K)
        for c in ctrls:
            _cache_formation(c, H, Hd, dt)
        nbrs = [list(c.weights) for c in ctrls]
        pins = [list(c.pins) for c in ctrls]
        if controller == "apf":
            Gin = input_map(A, B, ms.dist_index)
            di = ms.dist_index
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
            if k < steps:
                X[k + 1] = Xk @ Ad.T + U[k] @ Bd.T
            if progress is not None and (k % 200 == 0 or k == steps):
                progress(k)
    else:
        raise ValueError(f"unknown path {path!r}")
    return SimResult(times=times, X=X, XL=XL, H=H, U=U, dt=dt, controller=controller, path=path, design=des,
                     x_init=xi, x0_leaders=xL0, apf=apf if controller == "apf" else None,
                     wall_time=time.perf_counter() - t_wall)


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


def _finite(v):
    v = float(v)
    return v if np.isfinite(v) else None


def summarize(ms: Mission, res: SimResult, continuous_check: bool = True) -> dict:
    """summary.json of a run (pure). Distances use ms.dist_index (positions; the whole state
    for paper-3d, as the paper's norm does); times in s; effort = int ||u||^2 dt."""
    top = ms.top
    di = ms.dist_index
    dt = res.dt
    E = res.errors(top.group_of)
    en = np.linalg.norm(E, axis=2)                                    # (T, M)
    # distances between ticks too (exact ZOH solution, `sub` points per step): a fast transient
    # can bring two followers together and apart again within one controller period
    T_, M_, n_ = res.X.shape
    sub = int(max(1, min(INTERSAMPLE, 4e6 // max(1, T_ * M_ * n_))))
    t, Xf = intersample(ms, res, sub)
    dtf = dt / sub
    P = Xf[..., di]
    pairs = intra_pairs(top.group_of)
    names = list(top.follower_names)
    groups = {}
    below = {}
    for k, gname in enumerate(top.group_names):
        sel = np.flatnonzero(top.group_of[pairs[:, 0]] == k) if len(pairs) else np.array([], int)
        if len(sel) == 0:
            groups[gname] = {"value": None, "a": None, "b": None, "t": None}
            below[gname] = 0.0
            continue
        Dk = pair_distances(P, pairs[sel])                         # one group at a time (memory)
        flat = int(np.argmin(Dk))
        ti, pi = divmod(flat, Dk.shape[1])
        a, b = pairs[sel[pi]]
        groups[gname] = {"value": float(Dk[ti, pi]), "a": names[a], "b": names[b], "t": float(t[ti])}
        # each sample stands for the hold interval that follows it (the last one for none)
        below[gname] = float(dtf * np.count_nonzero(Dk[:-1].min(axis=1) < ms.r_min))
    inter = reference_separation(P, top.group_of, names, t) if top.N > 1 else None
    inter_d = (None if inter is None or not np.isfinite(inter.value)
               else {"value": inter.value, "a": inter.a, "b": inter.b, "t": inter.t})
    Ueff = res.U[:-1]
    effort_i = (np.linalg.norm(Ueff, axis=2) ** 2).sum(axis=0) * dt   # (M,) exact under ZOH

    res7, tres7 = residual_7(ms.dyn, ms.formation, res.times[:: max(1, len(res.times) // 2000)])
    feasible = bool(np.all(res7 <= 1e-8))
    tg = res.times
    seps = formation_separation(res.H[..., di], top, tg)
    gamma_k = [s.value for s in seps]
    e0 = E[0]
    pb = paper_bound(res.design, top, e0, gamma_k, ms.r_min)
    rb = rigorous_bound(res.design, top, e0, gamma_k, ms.r_min)
    out = {
        "mission": ms.name,
        "file": ms.path,
        "controller": res.controller,
        "integrator": f"exact zero-order-hold discretisation, dt = {dt:g} s (sampled-data loop)",
        "dt": dt,
        "duration": float(res.times[-1] - res.times[0]),
        "steps": len(res.times) - 1,
        "distance_samples_per_step": sub,
        "r_min": ms.r_min,
        "distance_components": [ms.dyn.state_names[i] for i in di],
        "final_error_max": float(en[-1].max()),
        "final_error": {names[i]: float(en[-1, i]) for i in range(top.M)},
        "min_distance": {"groups": groups, "between_groups": inter_d},
        "time_below_rmin": below,
        "control_effort": float(effort_i.sum()),
        "control_effort_per_follower": {names[i]: float(effort_i[i]) for i in range(top.M)},
        "max_input_norm": float(np.linalg.norm(Ueff, axis=2).max()) if len(Ueff) else 0.0,
        "feasibility_7": {"holds": feasible, "max_residual": float(res7.max()),
                          "worst": names[int(np.argmax(res7))],
                          "note": None if feasible else
                          "condition (7) fails: u cannot cancel (I - B Bbar)(A h - dh/dt), the error keeps a residual"},
        "theorem1_at_t0": {b.group: {"e0_norm": b.e0_norm, "bound_paper": b.bound, "holds_paper": b.ok,
                                     "guaranteed_min_distance": rb[k].extra["guaranteed_min_distance"],
                                     "holds_rigorous": rb[k].ok}
                           for k, b in enumerate(pb)},
        "gamma_k": {top.group_names[k]: _finite(g) for k, g in enumerate(gamma_k)},
        "collision": bool(any(v > 0 for v in below.values())
                          or any(g["value"] is not None and g["value"] < ms.r_min for g in groups.values())),
        "wall_time_s": res.wall_time,
    }
    if res.apf is not None:
        out["apf"] = {"radius": res.apf.radius, "gain": res.apf.gain, "u_max": res.apf.u_max}
    if continuous_check and feasible and res.controller == "tvgf" and M_ * n_ <= CONTINUOUS_CHECK_MAX:
        Xc = continuous_reference(ms, res.design, res.x_init, res.x0_leaders, res.times)
        out["continuous_loop_deviation"] = float(np.abs(res.X - Xc).max())
    return out


# ----------------------------------------------------------------------------- files
def record(ms: Mission, res: SimResult, every: int = 1, max_pairs: int | None = None) -> dict:
    """The arrays written to timeseries.npz/.csv (see gcs.runlog), every ``every``-th sample.

    With ``max_pairs`` and more intra-group pairs than that, each group keeps only its
    max_pairs // N pairs that come closest during the run (``pairs`` says which).
    """
    top = ms.top
    sl = slice(None, None, every)
    idx = np.arange(len(res.times))[sl]
    if idx[-1] != len(res.times) - 1:
        idx = np.append(idx, len(res.times) - 1)
    P = res.X[idx][..., ms.dist_index]
    pairs = intra_pairs(top.group_of)
    if max_pairs is not None and len(pairs) > max_pairs:
        keep = []
        per = max(1, max_pairs // top.N)
        for k in range(top.N):
            sel = np.flatnonzero(top.group_of[pairs[:, 0]] == k)
            if len(sel):
                dmin = pair_distances(P, pairs[sel]).min(axis=0)
                keep.extend(sel[np.argsort(dmin)[:per]])
        pairs = pairs[np.sort(np.asarray(keep, dtype=int))]
    return {
        "t": res.times[idx], "x": res.X[idx], "h": res.H[idx], "e": res.errors(top.group_of)[idx],
        "u": res.U[idx], "x_leaders": res.XL[idx], "dist": pair_distances(P, pairs), "pairs": pairs,
        "dist_inter_min": inter_min_series(P, top.group_of),
        "follower_names": np.array(top.follower_names), "leader_names": np.array(ms.leader_names),
        "group_of": top.group_of, "state_names": np.array(ms.dyn.state_names),
    }


def clean_json(o):
    """inf/nan -> None, numpy -> python, recursively (summary.json is strict JSON)."""
    if isinstance(o, dict):
        return {str(k): clean_json(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [clean_json(v) for v in o]
    if isinstance(o, np.ndarray):
        return clean_json(o.tolist())
    if isinstance(o, (np.floating, float)):
        return float(o) if np.isfinite(o) else None
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    return o


# ----------------------------------------------------------------------------- --compare (Fig. 8)
def _compare_mission(ms: Mission) -> tuple[Mission, str | None]:
    """The mission --compare runs: the given one if (7) holds, else its ``-corrected`` sibling."""
    res7, _ = residual_7(ms.dyn, ms.formation, np.linspace(0.0, ms.horizon, 301))
    if np.all(res7 <= 1e-8):
        return ms, None
    p = Path(ms.path)
    sib = p.with_name(p.stem + "-corrected" + p.suffix)
    if not sib.is_file():
        raise MissionError(ms.path, "groups", "condition (7) fails, so (10) says nothing; --compare needs a feasible "
                           f"formation (no {sib.name} next to it to fall back on)")
    ms2 = load_mission(sib)
    note = (f"{p.name} violates condition (7) (max residual {res7.max():.3g}), so Theorem 1 cannot apply to it; "
            f"--compare uses {sib.name} instead (same A, B, topology and r_min; formation completed so that (7) "
            f"holds, leaders 60 apart)")
    return ms2, note


def compare_cases(ms: Mission, des: Design, seed: int, dt: float = DEFAULT_DT, duration: float | None = None,
                  group: int = 0, tries: int = 200):
    """Initial states for group ``group``: (a) meeting (10), (b) violating it with a predicted
    collision. Returns (x_ok, x_bad, info); other groups keep the mission's initial states.

    (a) e_k(0) = 0.5 * bound(10) * a random unit direction (seeded);
    (b) Section 4.1's draw around the leader, x_i(0) = x_0k(0) + [5w, w, 5w] (w ~ U(-0.5, 0.5)),
        redrawn (seed+1, seed+2, ...) until the followers start more than r_min apart and
        the simulated loop (same dt, distances between ticks included) has a pair of the group
        within r_min later (Fig. 8(a)); if none in ``tries`` draws, the closest one is used
        and info says so.
    """
    from .montecarlo import distribution_for
    top = ms.top
    duration = ms.horizon if duration is None else duration
    mem = top.members(group)
    H0 = ms.formation.h(0.0)
    seps = formation_separation(ms.formation.h(np.linspace(0, ms.horizon, 601))[..., ms.dist_index], top,
                                np.linspace(0, ms.horizon, 601))
    gamma_k = [s.value for s in seps]
    e_mis = ms.x_init - ms.x0_leaders[top.group_of] - H0
    bound = paper_bound(des, top, e_mis, gamma_k, ms.r_min)[group].bound
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(len(mem), ms.dyn.n))
    x_ok = ms.x_init.copy()
    x_ok[mem] = ms.x0_leaders[group] + H0[mem] + 0.5 * bound * d / np.linalg.norm(d)
    scale = distribution_for(ms, "paper", None).follower_scale if ms.dyn.preset != "paper-3d" else np.array([5.0, 1.0, 5.0])
    best = None
    for q in range(tries):
        r = np.random.default_rng(seed + 1 + q)
        x = ms.x_init.copy()
        x[mem] = ms.x0_leaders[group] + rng_w(r, len(mem), ms.dyn.n) * scale
        P0 = x[mem][:, ms.dist_index]
        d0 = np.linalg.norm(P0[:, None, :] - P0[None, :, :], axis=2)[np.triu_indices(len(mem), 1)]
        if d0.size and d0.min() <= ms.r_min:
            continue                     # already within r_min at t = 0: no controller could help
        res = simulate(ms, duration, dt, "tvgf", x_init=x, des=des, path="vectorised")
        v = _group_metrics(ms, res, group)["min_distance"]
        if best is None or v < best[0]:
            best = (v, x, seed + 1 + q)
        if v <= ms.r_min:
            break
    info = {"bound_paper": bound, "e0_norm_ok": 0.5 * bound,
            "violating_seed": best[2], "violating_predicted_min": best[0],
            "violating_collides": bool(best[0] <= ms.r_min),
            "e0_norm_violating": float(np.linalg.norm((best[1] - ms.x0_leaders[top.group_of] - H0)[mem]))}
    return x_ok, best[1], info


def rng_w(r: np.random.Generator, rows: int, n: int) -> np.ndarray:
    """w ~ U(-0.5, 0.5), (rows, n)."""
    return r.uniform(-0.5, 0.5, size=(rows, n))


def _group_metrics(ms: Mission, res: SimResult, group: int) -> dict:
    top = ms.top
    mem = top.members(group)
    pairs = intra_pairs(top.group_of)
    sel = [p for p in range(len(pairs)) if top.group_of[pairs[p, 0]] == group]
    tf, Xf = intersample(ms, res, INTERSAMPLE)
    D = pair_distances(Xf[..., ms.dist_index], pairs[sel])
    flat = int(np.argmin(D))
    ti, _ = divmod(flat, D.shape[1])
    E = res.errors(top.group_of)[:, mem]
    return {"min_distance": float(D.min()), "t_min": float(tf[ti]),
            "time_below_rmin": float(res.dt / INTERSAMPLE * np.count_nonzero(D[:-1].min(axis=1) < ms.r_min)),
            "final_error": float(np.linalg.norm(E[-1], axis=1).max()),
            "control_effort": float((np.linalg.norm(res.U[:-1, mem], axis=2) ** 2).sum() * res.dt)}


# ----------------------------------------------------------------------------- CLI
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("mission", help="mission YAML file")
    p.add_argument("--duration", type=float, default=None, help="seconds to simulate (default: the mission's horizon)")
    p.add_argument("--dt", type=float, default=DEFAULT_DT, help=f"controller period in s, input held in between (default {DEFAULT_DT})")
    p.add_argument("--out", default=None, help="output folder (default: a new runs/<mission>-<UTC time>/)")
    p.add_argument("--json", action="store_true", help="print summary.json to stdout instead of the text summary")
    p.add_argument("--controller", choices=("tvgf", "apf"), default="tvgf", help="protocol (6) alone, or (6) plus APF repulsion")
    p.add_argument("--seed", type=int, default=None, help="draw the initial states from the mission's distribution with this seed "
                   "(--runs: first seed, run r uses seed+r; --compare: seed of the draws)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--compare", action="store_true", help="Section 4.1.3 / Fig. 8: group 1 with (10) met, violated, and APF")
    p.add_argument("--runs", type=int, default=None, help="Monte Carlo over N initial conditions (exact nominal prediction)")
    p.add_argument("--mc-mode", choices=("paper", "slots"), default=None,
                   help="Monte Carlo draw: 'paper' (Section 4.1, absolute) or 'slots' (around x_0k + h_i); default: the "
                   "mission's initial.random if it has one, else slots")
    p.add_argument("--mc-scale", default=None, help="comma-separated per-component scale of w (default: the paper's)")
    p.add_argument("--apf-radius", type=float, default=None, help="APF influence radius rho_0 (default 2 r_min)")
    p.add_argument("--apf-gain", type=float, default=None, help="APF gain eta (default 1e4; uav 20)")
    p.add_argument("--apf-umax", type=float, default=None, help="APF clip of the repulsive input (default 1e4; uav 20)")


def _out_dir(args, ms: Mission, suffix: str = "") -> Path:
    if args.out:
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise _input_error(f"--out: {out} exists and is not a folder")
    else:
        stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%d-%H%M%S")
        base = Path("runs") / f"{ms.name}{suffix}-{stamp}"
        out, q = base, 2
        while out.exists():
            out, q = Path(f"{base}-{q}"), q + 1
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _input_error(f"--out: cannot create {out} ({exc.strerror})")
    return out


def _input_error(msg: str):
    from .cli import InputError
    return InputError(msg)


def _validate(args) -> None:
    if args.dt is None or not (np.isfinite(args.dt) and args.dt > 0):
        raise _input_error("--dt: expected a positive number of seconds")
    if args.duration is not None and not (np.isfinite(args.duration) and args.duration > 0):
        raise _input_error("--duration: expected a positive number of seconds")
    if args.duration is not None and args.duration / args.dt > 2e6:
        raise _input_error("--duration/--dt: more than 2,000,000 steps; use a larger --dt")
    if args.runs is not None and not (1 <= args.runs <= 1_000_000):
        raise _input_error("--runs: expected an integer between 1 and 1000000")
    if args.compare and args.runs is not None:
        raise _input_error("--compare and --runs: choose one")
    for nm in ("apf_radius", "apf_gain", "apf_umax"):
        v = getattr(args, nm)
        if v is not None and not (np.isfinite(v) and v > 0):
            raise _input_error(f"--{nm.replace('_', '-')}: expected a positive number")


def _apf_params(args, ms: Mission) -> ApfParams:
    d = ApfParams.default(ms.r_min, ms.dyn.preset)
    return ApfParams(radius=args.apf_radius or d.radius, gain=args.apf_gain or d.gain, u_max=args.apf_umax or d.u_max)


class _Progress:
    """tqdm bar on stderr for runs expected to take more than ~1.5 s (silenced by --quiet)."""

    def __init__(self, total: int, work: float, quiet: bool, desc: str):
        self.bar = None
        if not quiet and work > 1.5:
            from tqdm import tqdm
            self.bar = tqdm(total=total, desc=desc, unit="step", file=sys.stderr, leave=False)
        self.last = 0

    def __call__(self, k: int) -> None:
        if self.bar is not None:
            self.bar.update(k - self.last)
            self.last = k

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _run_one(ms: Mission, des: Design, args, controller: str, x_init=None, x0_leaders=None) -> SimResult:
    dur = ms.horizon if args.duration is None else args.duration
    steps = int(np.ceil(dur / args.dt))
    prog = _Progress(steps, steps * ms.top.M * 25e-6, args.quiet, f"simulate {controller}")
    try:
        return simulate(ms, args.duration, args.dt, controller, x_init=x_init, x0_leaders=x0_leaders, des=des,
                        apf=_apf_params(args, ms) if controller == "apf" else None, progress=prog)
    finally:
        prog.close()


def _check_dt(ms: Mission, des: Design, dt: float) -> None:
    rho = sampled_closed_loop_radius(ms, des.K, dt)
    if rho >= 1.0:
        raise _input_error(f"--dt {dt:g}: the sampled-data closed loop is unstable at this period (spectral radius "
                           f"{rho:.4g} >= 1); use a smaller --dt")


def _write_run(ms: Mission, res: SimResult, summary: dict, out: Path) -> list[Path]:
    from . import plots
    from .runlog import write_summary, write_timeseries
    every = max(1, int(np.ceil((len(res.times) - 1) / 6000)))
    rec = record(ms, res, every, max_pairs=MAX_PAIR_COLUMNS)
    files = write_timeseries(out, rec)
    files.append(write_summary(out, clean_json(summary)))
    files.append(plots.trajectories(ms, rec, out / "trajectories.png"))
    files.append(plots.snapshots(ms, rec, out / "snapshots.png"))
    files.append(plots.errors(ms, rec, out / "errors.png"))
    files.append(plots.distances(ms, rec, out / "distances.png"))
    return files


def format_summary(s: dict) -> str:
    lines = [f"{s['mission']}: {s['controller']} for {s['duration']:g} s ({s['integrator']})"]
    f7 = s["feasibility_7"]
    if not f7["holds"]:
        lines.append(f"  condition (7) FAILS (residual {f7['max_residual']:.3g}, {f7['worst']}): the tracking error cannot converge")
    lines.append(f"  final max ||e_i||: {s['final_error_max']:.4g}" + (
        "  (converged)" if s["final_error_max"] < CONVERGED_TOL else "  (NOT converged)"))
    for g, d in s["min_distance"]["groups"].items():
        if d["value"] is None:
            lines.append(f"  group {g}: single follower")
        else:
            lines.append(f"  group {g}: min distance {d['value']:.4g} ({d['a']}-{d['b']} at t={d['t']:.2f} s), "
                         f"below r_min for {s['time_below_rmin'][g]:.3g} s")
    bg = s["min_distance"]["between_groups"]
    if bg:
        lines.append(f"  between groups: min distance {bg['value']:.4g} ({bg['a']}-{bg['b']} at t={bg['t']:.2f} s)")
    lines.append(f"  control effort int ||u||^2 dt: {s['control_effort']:.4g}")
    if "continuous_loop_deviation" in s:
        lines.append(f"  deviation from the continuous-time loop (sampling at dt): {s['continuous_loop_deviation']:.3g}")
    lines.append("  COLLISION: a pair of a group came within r_min" if s["collision"] else "  no pair of a group within r_min")
    return "\n".join(lines)


def run(args) -> int:
    _validate(args)
    ms = load_mission(args.mission)
    if args.runs is not None:
        return _run_montecarlo(ms, args)
    if args.compare:
        return _run_compare(ms, args)
    des = design(ms.dyn.A, ms.dyn.B, ms.top, ms.Q, ms.R)
    _check_dt(ms, des, args.dt)
    x_init = x0L = None
    notes = []
    if args.seed is not None:
        from .montecarlo import distribution_for
        dist = distribution_for(ms)
        x_init, x0L = dist.draw(ms, args.seed)
        notes.append(f"initial states drawn with seed {args.seed}: {dist.describe()}")
    out = _out_dir(args, ms)
    res = _run_one(ms, des, args, args.controller, x_init, x0L)
    s = summarize(ms, res)
    s["notes"] = notes
    s["output"] = str(out)
    files = _write_run(ms, res, s, out)
    if args.json:
        print(json.dumps(clean_json(s), indent=2))
    else:
        print(format_summary(s))
        for n_ in notes:
            print("  note: " + n_)
        print(f"  wrote {', '.join(f.name for f in files)} to {out}/")
    return 1 if s["collision"] else 0


def _run_compare(ms0: Mission, args) -> int:
    ms, note = _compare_mission(ms0)
    des = design(ms.dyn.A, ms.dyn.B, ms.top, ms.Q, ms.R)
    _check_dt(ms, des, args.dt)
    seed = 0 if args.seed is None else args.seed
    x_ok, x_bad, info = compare_cases(ms, des, seed, args.dt, args.duration)
    out = _out_dir(args, ms, "-compare")
    cases = [("tvgf, (10) met", "tvgf", x_ok), ("tvgf, (10) violated", "tvgf", x_bad), ("apf, (10) violated", "apf", x_bad)]
    from . import plots
    rows, recs = [], []
    for title, ctrl, x in cases:
        res = _run_one(ms, des, args, ctrl, x_init=x)
        m = _group_metrics(ms, res, 0)
        rows.append({"case": title, **m})
        tf, Xf = intersample(ms, res, INTERSAMPLE)          # distances between ticks too
        pairs = intra_pairs(ms.top.group_of)
        recs.append((title, {"t": tf, "pairs": pairs, "dist": pair_distances(Xf[..., ms.dist_index], pairs)}))
    fig = plots.compare_distances(ms, recs, 0, out / "compare_distances.png")
    g = ms.top.group_names[0]
    apf = _apf_params(args, ms)
    summary = {"mission": ms.name, "file": ms.path, "given_mission": ms0.path, "note": note, "group": g,
               "r_min": ms.r_min, "dt": args.dt, "seed": seed, **info,
               "apf": {"radius": apf.radius, "gain": apf.gain, "u_max": apf.u_max}, "cases": rows}
    from .runlog import write_summary
    write_summary(out, clean_json(summary))
    hdr = f"{'case':<22} {'min dist':>9} {'at t (s)':>9} {'t<r_min (s)':>11} {'final err':>10} {'effort':>11}"
    table = [hdr] + [f"{r['case']:<22} {r['min_distance']:>9.4g} {r['t_min']:>9.3f} {r['time_below_rmin']:>11.3g} "
                     f"{r['final_error']:>10.3g} {r['control_effort']:>11.4g}" for r in rows]
    (out / "compare.txt").write_text("\n".join(([f"note: {note}"] if note else []) + table) + "\n", encoding="utf-8")
    if args.json:
        print(json.dumps(clean_json(summary), indent=2))
    else:
        if note:
            print("note: " + note)
        print(f"group {g} of {ms.name}, r_min = {ms.r_min:g}; (10) bound {info['bound_paper']:.4g}: met with "
              f"||e(0)|| = {info['e0_norm_ok']:.4g}, violated with ||e(0)|| = {info['e0_norm_violating']:.4g} "
              f"(seed {info['violating_seed']}{'' if info['violating_collides'] else ', no colliding draw found'})")
        print("\n".join(table))
        print(f"  APF: rho_0 = {apf.radius:g}, eta = {apf.gain:g}, clip {apf.u_max:g}")
        print(f"  wrote summary.json, compare.txt, {fig.name} to {out}/")
    return 0


def _run_montecarlo(ms: Mission, args) -> int:
    from .montecarlo import distribution_for, mission_random_spec, run_montecarlo
    from . import plots
    from .runlog import write_summary
    scale = None
    if args.mc_scale:
        try:
            scale = [float(v) for v in args.mc_scale.split(",")]
        except ValueError:
            raise _input_error("--mc-scale: expected comma-separated numbers") from None
        if len(scale) not in (1, ms.dyn.n) or not all(np.isfinite(v) and v >= 0 for v in scale):
            raise _input_error(f"--mc-scale: expected 1 or {ms.dyn.n} non-negative numbers")
    des = design(ms.dyn.A, ms.dyn.B, ms.top, ms.Q, ms.R)
    spec = mission_random_spec(ms)
    seed = args.seed if args.seed is not None else int(spec.get("seed", 0)) if spec else 0
    dist = distribution_for(ms, args.mc_mode, scale)
    out = _out_dir(args, ms, "-montecarlo")
    prog = _Progress(args.runs, args.runs * 2e-3, args.quiet, "monte carlo")
    try:
        mc = run_montecarlo(ms, des, args.runs, seed, dist, horizon=args.duration, progress=prog)
    finally:
        prog.close()
    s = mc.summary(ms.r_min, ms.top.group_names)
    s.update({"mission": ms.name, "file": ms.path, "r_min": ms.r_min,
              "horizon": ms.horizon if args.duration is None else args.duration})
    write_summary(out, clean_json(s))
    _, unit = plots.axis_labels(ms)
    plots.montecarlo_hist(ms.r_min, mc.min_intra.min(axis=1), mc.paper_ok.all(axis=1), unit, out / "montecarlo.png",
                          f"{ms.name}: {args.runs} runs, {dist.mode} draw")
    if args.json:
        print(json.dumps(clean_json(s), indent=2))
    else:
        R = s["runs"]
        print(f"{ms.name}: {R} runs, {s['distribution']}, seeds {seed}..{seed + R - 1}")
        if not s["theorem1_applies"]:
            print("  Theorem 1 does not apply: " + "; ".join(s["theorem1_not_applicable_because"]))
        frac = s["fraction_of_paper_failures_collision_free"]
        print(f"  (10) holds in every group:          {s['paper_condition_holds']:>7} / {R}")
        print(f"  rigorous (14) bound holds:          {s['rigorous_bound_holds']:>7} / {R}")
        print(f"  exact prediction collision-free:    {s['prediction_collision_free']:>7} / {R} (inside groups), "
              f"{s['prediction_collision_free_between_groups']} between groups")
        print(f"  (10) fails yet no collision:        {s['paper_fails_but_collision_free']:>7} / {R}"
              + (f"  ({100 * frac:.1f} % of the runs where (10) fails)" if frac is not None else ""))
        for g, d in s["per_group"].items():
            print(f"    group {g}: (10) holds {d['paper_holds']}, rigorous {d['rigorous_holds']}, collision-free "
                  f"{d['collision_free']}, smallest distance over runs {d['min_distance_over_runs']:.4g}")
        print(f"  wrote summary.json, montecarlo.png to {out}/")
    if s["contradictions_of_theorem1"]:
        print(f"!!! {len(s['contradictions_of_theorem1'])} run(s) where (10) holds but a collision happens"
              + (" -- this CONTRADICTS THEOREM 1:" if s["theorem1_applies"] else " (Theorem 1's hypotheses fail, see above):"),
              file=sys.stderr)
        for c in s["contradictions_of_theorem1"][:20]:
            print(f"!!!   run {c['run']} seed {c['seed']} group {c['group']}: ||e_k(0)|| {c['e0_norm']:.4g} < bound "
                  f"{c['bound_paper']:.4g}, min distance {c['min_distance']:.4g} <= r_min "
                  f"(replay: tvgf simulate {ms.path} --seed {c['seed']})", file=sys.stderr)
    if s["rigorous_bound_violations"]:
        print(f"!!! {len(s['rigorous_bound_violations'])} run(s) violate the rigorous bound: a bug, please report",
              file=sys.stderr)
    return 0
