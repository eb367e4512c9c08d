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
    """Spectral radius of the sampled-data error dynamics I (x) Ad + L1 (x) Bd K (< 1: stable)."""
    Ad, Bd = zoh(ms.dyn.A, ms.dyn.B, dt)
    M = ms.top.M
    Phi = np.kron(np.eye(M), Ad) + np.kron(ms.top.L1, Bd @ K)
    return float(np.abs(np.linalg.eigvals(Phi)).max())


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
    XL = leader_states(A, xL0, times)                                 # (T, N, n) exact
    X = np.empty((len(times), M, n))
    U = np.empty((len(times), M, m))
    X[0] = xi
    if controller not in ("tvgf", "apf"):
        raise ValueError(f"unknown controller {controller!r}")
    if apf is None and controller == "apf":
        apf = ApfParams.default(ms.r_min)

    if path == "vectorised":
        if controller != "tvgf":
            raise ValueError("the vectorised path runs protocol (6) only")
        G = fleet_operator(ms, K)                                      # (M m, M n)
        C = protocol_vectorised(dyn, top, K, np.zeros((len(times), M, n)), H, Hd, XL)   # (T, M, m): u at x = 0
        x = xi.reshape(-1)
        BdT, AdT = Bd.T, Ad.T
        for k in range(len(times)):
            u = (G @ x).reshape(M, m) + C[k]
            U[k] = u
            if k < steps:
                Xk = x.reshape(M, n) @ AdT + u @ BdT
                X[k + 1] = Xk
                x = Xk.reshape(-1)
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


def _finite(v):
    v = float(v)
    return v if np.isfinite(v) else None


def summarize(ms: Mission, res: SimResult, continuous_check: bool = True) -> dict:
    """summary.json of a run (pure). Distances use ms.dist_index (positions; the whole state
    for paper-3d, as the paper's norm does); times in s; effort = int ||u||^2 dt."""
    top = ms.top
    di = ms.dist_index
    t = res.times
    dt = res.dt
    E = res.errors(top.group_of)
    en = np.linalg.norm(E, axis=2)                                    # (T, M)
    P = res.X[..., di]
    pairs = intra_pairs(top.group_of)
    D = pair_distances(P, pairs)
    names = list(top.follower_names)
    groups = {}
    below = {}
    for k, gname in enumerate(top.group_names):
        sel = np.flatnonzero(top.group_of[pairs[:, 0]] == k) if len(pairs) else np.array([], int)
        if len(sel) == 0:
            groups[gname] = {"value": None, "a": None, "b": None, "t": None}
            below[gname] = 0.0
            continue
        Dk = D[:, sel]
        flat = int(np.argmin(Dk))
        ti, pi = divmod(flat, Dk.shape[1])
        a, b = pairs[sel[pi]]
        groups[gname] = {"value": float(Dk[ti, pi]), "a": names[a], "b": names[b], "t": float(t[ti])}
        # each sample stands for the hold interval that follows it (the last one for none)
        below[gname] = float(dt * np.count_nonzero(Dk[:-1].min(axis=1) < ms.r_min))
    inter = reference_separation(P, top.group_of, names, t) if top.N > 1 else None
    inter_d = (None if inter is None or not np.isfinite(inter.value)
               else {"value": inter.value, "a": inter.a, "b": inter.b, "t": inter.t})
    Ueff = res.U[:-1]
    effort_i = (np.linalg.norm(Ueff, axis=2) ** 2).sum(axis=0) * dt   # (M,) exact under ZOH

    res7, tres7 = residual_7(ms.dyn, ms.formation, t[:: max(1, len(t) // 2000)])
    feasible = bool(np.all(res7 <= 1e-8))
    Hd = ms.formation.h(t)[..., di]
    seps = formation_separation(Hd, top, t)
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
        "duration": float(t[-1] - t[0]),
        "steps": len(t) - 1,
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
    if continuous_check and feasible and res.controller == "tvgf":
        Xc = continuous_reference(ms, res.design, res.x_init, res.x0_leaders, t)
        out["continuous_loop_deviation"] = float(np.abs(res.X - Xc).max())
    return out


# ----------------------------------------------------------------------------- files
def record(ms: Mission, res: SimResult, every: int = 1) -> dict:
    """The arrays written to timeseries.npz/.csv (see gcs.runlog), every ``every``-th sample."""
    top = ms.top
    sl = slice(None, None, every)
    idx = np.arange(len(res.times))[sl]
    if idx[-1] != len(res.times) - 1:
        idx = np.append(idx, len(res.times) - 1)
    P = res.X[idx][..., ms.dist_index]
    pairs = intra_pairs(top.group_of)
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
