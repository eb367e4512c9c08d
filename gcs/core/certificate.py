"""Collision certificates: Assumptions 1-2, Theorem 1's condition (10), and beyond it.

Three figures per group, and they mean different things:

``paper``      Theorem 1 / eq. (10) as published: ||e_k(0)|| < (gamma_k - r_min) / (k_e sqrt(g_k)),
               k_e = sqrt(lmax(S) lmax(P) / (lmin(S) lmin(P))), S = D L1 + L1^T D.
               It does NOT follow from the Lyapunov function (14): V = delta^T (D (x) P) delta
               with delta = (L1 (x) I) e is bounded by the eigenvalues of L1^T D L1, not of S,
               and group k's errors are driven by upstream groups, which (10) ignores.
``rigorous``   what (14) really gives. For group k let U be k plus its upstream groups (the
               errors of U form a closed system because L1 is block triangular). With D_U, P
               and L_U = L1[U, U], V_U(t) = e_U^T (L_U^T D_U L_U (x) P) e_U is non-increasing
               (gamma lmin(S_U) >= lmax(D_U) by interlacing), so for all t >= 0
                   ||e_U(t)|| <= E_k := sqrt(V_U(0) / (lmin(L_U^T D_U L_U) lmin(P)))
               and two followers of group k are never closer than gamma_k - sqrt(2) E_k.
               A guarantee for the nominal linear closed loop.
``predicted``  the nominal closed loop e' = (I (x) A + L1 (x) B K) e is linear and autonomous, so
               e(t) = expm(A_cl t) e(0) exactly (sparse truncated Taylor, gcs.core.propagator); positions x_i = e_i + x_0k + h_i
               on a grid over the horizon, minima refined between samples by cubic Hermite
               interpolation with the exact derivatives. A prediction, not a guarantee:
               real vehicles deviate from the model.

Distances are between position components (metres) unless ``full_state`` is set, in which case
they use the whole state vector as the paper's norm does.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sps

from gcs.core.design import DENSE_MAX, Design, sym_extreme_eigs
from gcs.core.dynamics import leader_states  # re-exported: eq. (2) lives in gcs.core.dynamics
from gcs.core.propagator import expm_grid
from gcs.core.separation import (CertifiedMin, Closest, Samples, Track, certified_min_between, certified_min_within,
                                 closest_between_labels, closest_pair, closest_within)
from gcs.core.topology import Topology

__all__ = [
    "MinDistance", "leader_states", "formation_separation", "reference_separation",
    "paper_bound", "rigorous_bound", "predict", "Prediction",
]


@dataclass(frozen=True)
class MinDistance:
    """A smallest distance (metres) between agents ``a`` and ``b`` at time ``t`` (s)."""

    value: float
    a: str
    b: str
    t: float

    def as_dict(self) -> dict:
        return {"value": self.value, "a": self.a, "b": self.b, "t": self.t}


def _min_distance(c: Closest, names, times: np.ndarray) -> MinDistance:
    if c.i < 0:
        return MinDistance(np.inf, "-", "-", float("nan"))
    return MinDistance(c.value, names[c.i], names[c.j], float(times[c.q]))


def formation_separation(Hpos: np.ndarray, top: Topology, times: np.ndarray) -> list[MinDistance]:
    """Assumption 2: gamma_k = min over t and over pairs i != j of group k of ||h_i(t) - h_j(t)||.

    Hpos (T, M, d) formation components used for distances. One MinDistance per group
    (value inf for a group with a single follower). Exact over the samples
    (:mod:`gcs.core.separation`).
    """
    found = closest_within(Hpos, [top.members(k) for k in range(top.N)])
    return [_min_distance(c, top.follower_names, times) for c in found]


def _inter_group_min(Pt, labels: np.ndarray, names: list[str], times: np.ndarray) -> MinDistance:
    """Smallest distance between points of different labels over all times; Pt (T, K, d) or a
    prepared :class:`gcs.separation.Samples` (exact over the samples)."""
    return _min_distance(closest_between_labels(Pt, labels), names, times)


def reference_separation(Rpos: np.ndarray, labels: np.ndarray, names: list[str],
                         times: np.ndarray) -> MinDistance:
    """Assumption 1: smallest distance between reference positions (x_0k + h_i) of different groups.

    Rpos (T, K, d) reference positions of the K agents considered, labels (K,) their groups.
    """
    return _inter_group_min(Rpos, labels, names, times)


@dataclass(frozen=True)
class GroupBound:
    group: str
    e0_norm: float       # ||e_k(0)|| (full state, as the paper)
    bound: float         # largest allowed ||e_k(0)|| (paper) or E_k (rigorous)
    margin: float        # paper: bound - e0_norm; rigorous: guaranteed min distance - r_min
    ok: bool
    extra: dict


def paper_bound(design: Design, top: Topology, e0: np.ndarray, gamma_k: list[float], r_min: float) -> list[GroupBound]:
    """Theorem 1, eq. (10), exactly as published. e0 (M, n)."""
    s_min, s_max = design.S_eigs if np.isfinite(design.S_eigs[0]) else sym_extreme_eigs(design.S)
    P_eig = np.linalg.eigvalsh(design.P)
    k_e = float(np.sqrt(s_max * P_eig.max() / (s_min * P_eig.min())))
    out = []
    for k in range(top.N):
        mem = top.members(k)
        g = len(mem)
        en = float(np.linalg.norm(e0[mem]))
        b = (gamma_k[k] - r_min) / (k_e * np.sqrt(g))
        out.append(GroupBound(top.group_names[k], en, float(b), float(b - en), bool(en < b),
                              {"k_e": k_e, "g_k": g}))
    return out


def rigorous_bound(design: Design, top: Topology, e0: np.ndarray, gamma_k: list[float],
                   r_min: float) -> list[GroupBound]:
    """The bound that follows from (14) for every initial state (see module docstring)."""
    lam_P = np.linalg.eigvalsh(design.P)
    out = []
    for k in range(top.N):
        groups = sorted(top.ancestors(k) | {k})
        U = np.concatenate([top.members(s) for s in groups])
        if len(U) > DENSE_MAX:
            LU = top.L1_sparse[U][:, U]
            W = LU.T @ sps.diags(design.D[U]) @ LU
        else:
            LU = top.L1[np.ix_(U, U)]
            W = LU.T @ (design.D[U][:, None] * LU)
        if len(U) > DENSE_MAX:               # lambda_min by shift-invert; lambda_max only enters k_e_rigorous:
            w_min, _ = sym_extreme_eigs(W, need_max=False)       # its cheap upper bound max(d) ||L_U||^2 there
            w_max = float(design.D[U].max()) * norm2_bound(LU) ** 2
        else:
            w_min, w_max = sym_extreme_eigs(W)   # > 0: L_U nonsingular, D_U > 0
        eU = e0[U]
        delta = LU @ eU                                # (|U|, n): rows delta_i
        V0 = float(np.einsum("i,ij,jk,ik->", design.D[U], delta, design.P, delta))
        if w_min > 0:
            E = float(np.sqrt(max(V0, 0.0) / (w_min * lam_P.min())))
            k_rig = float(np.sqrt(w_max * lam_P.max() / (w_min * lam_P.min())))
        else:                                    # L_U^T D_U L_U not numerically > 0: no bound
            E = k_rig = np.inf
        guaranteed = gamma_k[k] - np.sqrt(2.0) * E
        mem = top.members(k)
        out.append(GroupBound(top.group_names[k], float(np.linalg.norm(e0[mem])), E,
                              float(guaranteed - r_min), bool(guaranteed > r_min),
                              {"guaranteed_min_distance": float(guaranteed), "k_e_rigorous": k_rig,
                               "upstream_groups": [top.group_names[s] for s in groups if s != k],
                               "e0_norm_with_upstream": float(np.linalg.norm(eU))}))
    return out


@dataclass(frozen=True)
class Prediction:
    """Exact nominal closed loop over the horizon."""

    times: np.ndarray          # (T,)
    intra: list[MinDistance]   # per group
    inter: MinDistance         # between groups
    final_error: float         # max_i ||e_i(t_end)||


def _error_trajectory(design: Design, A: np.ndarray, B: np.ndarray, top: Topology, e0: np.ndarray,
                      times: np.ndarray) -> np.ndarray:
    """e(t) = expm(A_cl t) e(0) on a uniform grid ``times`` (s), sparse (:func:`gcs.propagator.expm_grid`);
    e0 (M, n) at t = 0, result (T, M, n)."""
    M, n = e0.shape
    BK = B @ design.K
    Acl = sps.kron(sps.identity(M), sps.csr_matrix(A)) + sps.kron(sps.csr_matrix(top.L1), sps.csr_matrix(BK))
    times = np.asarray(times, dtype=float)
    steps = len(times) - 1
    dt = float(times[1] - times[0]) if steps else 1.0
    if steps and not np.allclose(np.diff(times), dt, rtol=1e-9, atol=1e-12):
        raise ValueError("_error_trajectory needs a uniform time grid")
    t0 = float(times[0])
    e_start = e0.reshape(-1) if t0 == 0.0 else expm_grid(Acl, e0.reshape(-1), t0, 1)[1]
    return expm_grid(Acl, e_start, dt, steps).reshape(len(times), M, n)


def _forced_error_trajectory(design: Design, A: np.ndarray, B: np.ndarray, top: Topology, e0: np.ndarray,
                             times: np.ndarray, forcing) -> np.ndarray:
    """e' = A_cl e + w(t) when (7) fails (w = (I - B Bbar)(A h - dh/dt)); DOP853, rtol 1e-10."""
    from scipy.integrate import solve_ivp
    M, n = e0.shape
    BK = B @ design.K
    L1 = top.L1

    def f(t, y):
        E = y.reshape(M, n)
        return (E @ A.T + L1 @ E @ BK.T + forcing(t)).reshape(-1)

    sol = solve_ivp(f, (float(times[0]), float(times[-1])), e0.reshape(-1), method="DOP853",
                    t_eval=times, rtol=1e-10, atol=1e-10)
    return sol.y.T.reshape(len(times), M, n)


def _window(t: float, dt: float, horizon: float, k: int) -> np.ndarray:
    """k times on [t - dt, t + dt] clipped to [0, horizon], starting on a grid point."""
    q = max(0, int(round(t / dt)) - 1)
    lo = q * dt
    return np.linspace(lo, min(horizon, lo + 2 * dt), k)


def predict(design: Design, A: np.ndarray, B: np.ndarray, top: Topology, e0: np.ndarray,
            h_fn, x0_leaders: np.ndarray, dist_index: list[int], horizon: float,
            samples: int = 601, refine: int = 41, forcing=None, hdot_fn=None,
            grid: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> Prediction:
    """Exact prediction of the nominal closed loop; see the module docstring.

    h_fn(times) -> (T, M, n) formation; x0_leaders (N, n); dist_index: state components
    used for distances. ``forcing(t) -> (M, n)``: the residual (I - B Bbar)(A h_i - dh_i/dt)
    of a formation that violates (7); then e is integrated with an error-controlled
    ODE solver instead of the matrix exponential. ``hdot_fn(t) -> (M, n)`` is dh/dt (default:
    the ``hdot`` of the Formation whose bound ``h`` was passed); minima are refined between
    grid samples by cubic Hermite interpolation with these exact derivatives (error O(dt^4)).
    ``grid`` = (times, h(times), dh/dt(times)) with times uniform from 0 to ``horizon``: the
    prediction then uses these samples instead of ``samples`` new ones (no re-evaluation).
    """
    if hdot_fn is None:
        hdot_fn = getattr(getattr(h_fn, "__self__", None), "hdot", None)
    if hdot_fn is None:
        raise TypeError("predict needs hdot_fn (dh/dt) unless h_fn is a bound Formation.h")
    if grid is not None:
        times, Hg, Hdg = grid
        if not (len(times) > 1 and times[0] == 0.0 and np.isclose(times[-1], horizon)
                and np.allclose(np.diff(times), times[1] - times[0])):
            raise ValueError("predict: grid times must be uniform from 0 to the horizon")
    else:
        times = np.linspace(0.0, horizon, samples)
        Hg = h_fn(times)
        Hdg = None
    dt = times[1] - times[0]
    if forcing is None:
        e = _error_trajectory(design, A, B, top, e0, times)
    else:
        e = _forced_error_trajectory(design, A, B, top, e0, times, forcing)
    XL = leader_states(A, x0_leaders, times)
    di = list(dist_index)
    Pt = e[..., di] + XL[:, top.group_of][..., di] + Hg[..., di]       # (T, M, d) positions
    BK = B @ design.K
    L1 = top.L1_sparse if top.M > DENSE_MAX else top.L1

    def velocity(q: int) -> np.ndarray:
        """d/dt of the distance components at grid index q, exact: e' = A_cl e, x0' = A x0."""
        E = e[q]
        de = E @ A.T + L1 @ E @ BK.T
        if forcing is not None:
            de = de + forcing(times[q])
        dxl = XL[q] @ A.T
        dh = hdot_fn(times[q]) if Hdg is None else Hdg[q]
        return (de + dxl[top.group_of] + dh)[..., dist_index]

    def positions(ts):
        """Cubic Hermite interpolation between grid samples with exact derivatives (O(dt^4))."""
        q0 = int(round(ts[0] / dt))
        out = np.empty((len(ts),) + Pt.shape[1:])
        vel = {}
        for r, t in enumerate(ts):
            q = min(int(np.floor((t - 1e-12) / dt)), len(times) - 2) if t > 0 else 0
            q = max(q, q0)
            for qq in (q, q + 1):
                if qq not in vel:
                    vel[qq] = velocity(qq)
            s_ = (t - times[q]) / dt
            h00, h10 = 2 * s_**3 - 3 * s_**2 + 1, s_**3 - 2 * s_**2 + s_
            h01, h11 = -2 * s_**3 + 3 * s_**2, s_**3 - s_**2
            out[r] = h00 * Pt[q] + h10 * dt * vel[q] + h01 * Pt[q + 1] + h11 * dt * vel[q + 1]
        return out

    names = list(top.follower_names)
    samples = Samples(Pt)                                # shared by the searches inside and between groups
    intra = []
    for k, c in enumerate(closest_within(samples, [top.members(k) for k in range(top.N)])):
        md = _min_distance(c, names, times)
        if c.i >= 0 and refine:
            fine = _window(md.t, dt, horizon, refine)
            c2 = closest_pair(positions(fine), top.members(k))
            if c2.value < md.value:
                md = _min_distance(c2, names, fine)
        intra.append(md)
    inter = _inter_group_min(samples, top.group_of, names, times)
    if np.isfinite(inter.value) and refine:
        fine = _window(inter.t, dt, horizon, refine)
        Pf = positions(fine)
        i2 = _inter_group_min(Pf, top.group_of, list(top.follower_names), fine)
        if i2.value < inter.value:
            inter = i2
    final = float(np.linalg.norm(e[-1], axis=1).max())
    return Prediction(times=times, intra=intra, inter=inter, final_error=final)


# ============================================================================ certified tracks
#
# The certified minima of gcs.core.separation need, per window between knots, a sound bound on every
# point's acceleration. For a linear autonomous quantity z(t_q + s) = expm(F s) y (y known exactly at
# the knot), sup over s in [0, sigma] of a block ||z_block|| is at most
#     sum_{k=0..K} sigma^k / k! ||(F^k y)_block||  +  (f sigma)^(K+1) / (K+1)! exp(f sigma) ||y||,
# f >= ||F||_2 (here sqrt(||F||_1 ||F||_inf)): exact sparse products for the first K terms, per block,
# and a global Taylor remainder. It is used for the tracking errors (F = A_cl, y = A_cl^2 e(t_q)),
# for the leaders (F = A, y = A^2 x_0k(t_q)) and for the sampled loop (gcs.core.sampled).

TAYLOR_TERMS = 8


def norm2_bound(F) -> float:
    """An upper bound on ||F||_2: sqrt(||F||_1 ||F||_inf) (dense or sparse F)."""
    if sps.issparse(F):
        a = abs(F)
        return float(np.sqrt(a.sum(axis=0).max() * a.sum(axis=1).max())) if F.nnz else 0.0
    a = np.abs(np.asarray(F))
    return float(np.sqrt(a.sum(axis=0).max() * a.sum(axis=1).max())) if a.size else 0.0


def taylor_terms(fs: float, rel: float = 1e-9, most: int = 40) -> int:
    """Smallest K with (fs)^(K+1) / (K+1)! exp(fs) <= rel (at most ``most``)."""
    K, term = 0, fs
    while K < most and term * math.exp(fs) > rel:
        K += 1
        term *= fs / (K + 1)
    return K


def linear_sup_bound(F, Y: np.ndarray, sigma, block_index: np.ndarray, terms: int | None = None,
                     rel: float = 1e-9) -> np.ndarray:
    """Sound sup_{0 <= s <= sigma_q} ||(expm(F s) y_q)[block]|| for every knot q and block.

    F (N, N) dense or sparse; Y (T, N) the vectors y_q; sigma (T,) or a float (s); block_index (K, b)
    the indices of each block (e.g. the position components of each agent). Returns (T, K).
    ``terms``: Taylor terms computed exactly (default: enough for a remainder factor ``rel`` of ||y||).
    The remainder is charged with the global ||y||, so a loose ``rel`` costs tightness, never soundness."""
    Y = np.asarray(Y, dtype=float)
    sigma = np.broadcast_to(np.asarray(sigma, dtype=float), (Y.shape[0],))
    f = norm2_bound(F)
    if terms is None:
        terms = taylor_terms(f * float(sigma.max()) if len(sigma) else 0.0, rel)
    FT = F.T if sps.issparse(F) else np.asarray(F).T
    Z = Y
    out = np.zeros((Y.shape[0], block_index.shape[0]))
    coef = np.ones(Y.shape[0])
    for k in range(terms + 1):
        out += coef[:, None] * _norm_last(Z[:, block_index])
        if k < terms:
            Z = np.asarray(Z @ FT)
            coef = coef * sigma / (k + 1)
    fs = f * sigma
    rem = np.exp((terms + 1) * np.log(np.maximum(fs, 1e-300)) - math.lgamma(terms + 2) + fs) * np.linalg.norm(Y, axis=1)
    return out + np.where(fs > 0, rem, 0.0)[:, None]


def _norm_last(X):
    return np.sqrt(np.einsum("...d,...d->...", X, X))


def _windows_bound(fn, knots: np.ndarray, stride: int = 8) -> np.ndarray:
    """Evaluate a window bound fn(t0 (B,), t1 (B,)) -> (B, ...) on blocks of `stride` windows and
    repeat it for each window of the block (a supremum over a block bounds each of its windows)."""
    W = len(knots) - 1
    starts = np.arange(0, W, stride)
    ends = np.minimum(starts + stride, W)
    vals = fn(knots[starts], knots[ends])
    return np.repeat(vals, ends - starts, axis=0)


def formation_track(formation, dist_index, knots: np.ndarray, H: np.ndarray | None = None,
                    Hd: np.ndarray | None = None) -> Track:
    """The formation positions h_i(t) (components dist_index) as a :class:`Track` on ``knots`` (s):
    exact h, dh/dt, d^2h/dt^2 at the knots; |d^3h/dt^3| by interval arithmetic
    (:meth:`Formation.derivative_bound`, on blocks of 8 windows)."""
    di = list(dist_index)
    H = formation.h(knots) if H is None else H
    Hd = formation.hdot(knots) if Hd is None else Hd
    Hdd = formation.hddot(knots)[..., di]
    jerk = _windows_bound(lambda a, b: _norm_last(formation.derivative_bound(a, b, 3)[..., di]), knots)

    def evaluate(ts, win):
        return formation.h(ts)[..., di], formation.hdot(ts)[..., di]
    V = Hd[..., di]
    return Track(knots, H[..., di], V[:-1], V[1:], Hdd[:-1], Hdd[1:], jerk, evaluate)


def _leader_jerk(A: np.ndarray, XL: np.ndarray, knots: np.ndarray, dist_index) -> np.ndarray:
    """(W, N): sup ||C d^3x_0k/dt^3|| over each window, d^3x_0k/dt^3 = expm(A s) A^3 x_0k(t_q)."""
    T, N, n = XL.shape
    if T < 2:
        return np.zeros((0, N))
    F = sps.kron(sps.identity(N), sps.csr_matrix(A), format="csr")
    Y = (XL[:-1] @ np.linalg.matrix_power(A, 3).T).reshape(T - 1, N * n)
    blocks = np.arange(N)[:, None] * n + np.asarray(list(dist_index))[None, :]
    return linear_sup_bound(F, Y, np.diff(knots), blocks)


def _from_knots(A: np.ndarray, X: np.ndarray, knots: np.ndarray, ts: np.ndarray, win: np.ndarray) -> np.ndarray:
    """x(t) = expm(A (t - t_w)) x(t_w) for states X (T, N, n) known at the knots, at times ts in windows win
    (one expm per distinct offset: bisection offsets repeat across windows)."""
    off = ts - knots[win]
    out = np.empty((len(ts),) + X.shape[1:])
    for s_val in np.unique(off):
        sel = np.flatnonzero(off == s_val)
        out[sel] = X[win[sel]] @ sla.expm(A * float(s_val)).T
    return out


def reference_track(A: np.ndarray, x0_leaders: np.ndarray, formation, group_of: np.ndarray, dist_index,
                    knots: np.ndarray, extra_leaders=(), H: np.ndarray | None = None,
                    Hd: np.ndarray | None = None, ft: Track | None = None) -> Track:
    """Assumption 1's reference positions x_0k(t) + h_i(t) of every follower, then the leaders listed
    in ``extra_leaders`` (real leader vehicles) themselves, as a :class:`Track` on ``knots``
    (``ft``: the :func:`formation_track` on the same knots, if already built)."""
    di = list(dist_index)
    ft = formation_track(formation, di, knots, H, Hd) if ft is None else ft
    XL = leader_states(A, x0_leaders, knots)                                   # (T, N, n), eq. (2)
    XLd, XLdd = XL @ A.T, XL @ (A @ A).T
    extra = list(extra_leaders)
    lj = _leader_jerk(A, XL, knots, di)

    def both(F, L):                                                           # followers' + leaders' rows
        return np.concatenate([F + L[:, group_of][..., di], L[:, extra][..., di]], axis=1)
    P = both(ft.P, XL)
    V = both(np.concatenate([ft.V0, ft.V1[-1:]]), XLd)
    Acc = both(np.concatenate([ft.A0, ft.A1[-1:]]), XLdd)
    jerk = np.concatenate([ft.jerk + lj[:, group_of], lj[:, extra]], axis=1)

    def evaluate(ts, win):
        Hp, Hv = ft.evaluate(ts, win)
        xl = _from_knots(A, XL, knots, ts, win)
        return both(Hp, xl), both(Hv, xl @ A.T)
    return Track(knots, P, V[:-1], V[1:], Acc[:-1], Acc[1:], jerk, evaluate)


PREDICTION_MAX_STEP_S = 0.05     # knots of the certified prediction: at most this far apart ...
PREDICTION_NORM_STEP = 3.0       # ... and at most 3 / ||A_cl|| (Taylor bounds stay tight with ~25 terms)


def prediction_knots(horizon_s: float, f: float, max_step_s: float = PREDICTION_MAX_STEP_S) -> np.ndarray:
    """Uniform knots over [0, horizon_s] for a linear loop with ||A_cl|| <= f (s)."""
    step = min(max_step_s, PREDICTION_NORM_STEP / f) if f > 0 else max_step_s
    return np.linspace(0.0, horizon_s, int(np.ceil(horizon_s / step)) + 1)


def closed_loop_sparse(A: np.ndarray, B: np.ndarray, K: np.ndarray, top: Topology):
    """A_cl = I_M (x) A + L1 (x) B K as a CSR matrix (M n, M n): the matrix of e' in (13)."""
    M = top.M
    return sps.csr_matrix(sps.kron(sps.identity(M), sps.csr_matrix(A)) + sps.kron(top.L1_sparse, sps.csr_matrix(B @ K)))


@dataclass
class PredictionTrack:
    """The nominal continuous closed loop as a :class:`Track` of the M followers' positions, with the
    tracking errors E (T, M, n) at the knots (s) it was built from."""

    track: Track
    E: np.ndarray


def prediction_track(design: Design, A: np.ndarray, B: np.ndarray, top: Topology, e0: np.ndarray, formation,
                     x0_leaders: np.ndarray, dist_index, horizon_s: float, ft: Track | None = None) -> PredictionTrack:
    """x_i(t) = e_i(t) + x_0k(t) + h_i(t) with e(t) = expm(A_cl t) e(0) (eq. (13) for e; valid when (7)
    holds), as a Track: exact positions and velocities at the knots (:func:`prediction_knots`) and at
    any interior time (expm_grid from the window's left knot), acceleration bounds from
    :func:`linear_sup_bound` for e'' = expm(A_cl s) A_cl^2 e(t_q) and x_0k'', interval arithmetic for h''.
    e0 (M, n) at t = 0; positions are the components ``dist_index``. ``ft``: a :func:`formation_track`
    on uniform knots over [0, horizon_s] to reuse when they are fine enough for A_cl."""
    di = list(dist_index)
    M, n = e0.shape
    Acl = closed_loop_sparse(A, B, design.K, top)
    f = norm2_bound(Acl)
    if ft is not None and (ft.knots[-1] != horizon_s or np.ptp(np.diff(ft.knots)) > 1e-12 * horizon_s
                           or (ft.knots[1] - ft.knots[0]) * f > PREDICTION_NORM_STEP):
        ft = None                                                             # the given knots do not fit
    knots = prediction_knots(horizon_s, f) if ft is None else ft.knots
    dt = float(knots[1] - knots[0])
    E = expm_grid(Acl, e0.reshape(-1), dt, len(knots) - 1)                   # (T, M n)
    Ed = np.asarray(E @ Acl.T)
    ft = formation_track(formation, di, knots) if ft is None else ft
    XL = leader_states(A, x0_leaders, knots)
    XLd = XL @ A.T
    go = top.group_of
    E3, Ed3 = E.reshape(-1, M, n), Ed.reshape(-1, M, n)
    P = E3[..., di] + XL[:, go][..., di] + ft.P
    Vh = np.concatenate([ft.V0, ft.V1[-1:]])
    V = Ed3[..., di] + XLd[:, go][..., di] + Vh
    blocks = np.arange(M)[:, None] * n + np.asarray(di)[None, :]
    Edd = np.asarray(Ed @ Acl.T)                                              # A_cl^2 e(t_q), exact
    Acc = Edd.reshape(-1, M, n)[..., di] + (XL @ (A @ A).T)[:, go][..., di] + np.concatenate([ft.A0, ft.A1[-1:]])
    Y3 = np.asarray(Edd[:-1] @ Acl.T)                                         # A_cl^3 e(t_q)
    jerk = linear_sup_bound(Acl, Y3, dt, blocks, rel=1e-3) + ft.jerk + _leader_jerk(A, XL, knots, di)[:, go]

    def evaluate(ts, win):
        ts, win = np.asarray(ts, dtype=float), np.asarray(win, dtype=int)
        s_off = ts - knots[win]
        Eq = np.empty((len(ts), M * n))
        for s_val in np.unique(s_off):
            sel = np.flatnonzero(s_off == s_val)
            Eq[sel] = expm_grid(Acl, E[win[sel]].T, float(s_val), 1)[1].T
        Edq = np.asarray(Eq @ Acl.T)
        xl = _from_knots(A, XL, knots, ts, win)
        hp, hv = ft.evaluate(ts, win)
        Eq3, Edq3 = Eq.reshape(-1, M, n), Edq.reshape(-1, M, n)
        return (Eq3[..., di] + xl[:, go][..., di] + hp, Edq3[..., di] + (xl @ A.T)[:, go][..., di] + hv)
    return PredictionTrack(Track(knots, P, V[:-1], V[1:], Acc[:-1], Acc[1:], jerk, evaluate), E3)


@dataclass(frozen=True)
class CertifiedPrediction:
    """Certified minima of the nominal continuous loop: per group and between groups (metres or the
    distance components' units), the knots (s) used and max_i ||e_i(t_end)||."""

    intra: list[CertifiedMin]
    inter: CertifiedMin
    knots: np.ndarray
    final_error: float


def certified_prediction(design: Design, A, B, top: Topology, e0: np.ndarray, formation, x0_leaders,
                         dist_index, horizon_s: float, ft: Track | None = None) -> CertifiedPrediction:
    """Certified lower bounds (and attained values) of the distances of the nominal closed loop over
    [0, horizon_s], inside each group and between groups (:func:`prediction_track`)."""
    pt = prediction_track(design, A, B, top, e0, formation, x0_leaders, dist_index, horizon_s, ft)
    intra = certified_min_within(pt.track, [top.members(k) for k in range(top.N)])
    inter = certified_min_between(pt.track, top.group_of) if top.N > 1 else CertifiedMin(np.inf, np.inf, -1, -1, float("nan"))
    return CertifiedPrediction(intra, inter, pt.track.knots, float(np.linalg.norm(pt.E[-1], axis=1).max()))


# ============================================================================ tight per-pair certificates
#
# For group k let U be k and its upstream groups: e_U' = A_U e_U with A_U = I (x) A + L_U (x) B K
# (L1 is block triangular), and for a pair (i, j) of group k, p_i - p_j = C_ij e_U + h_i - h_j with
# C_ij = (u_ij^T (x) C), u_ij = unit_i - unit_j, C the distance components. So for every t >= 0
#     ||p_i(t) - p_j(t)|| >= gamma_k - ||C_ij Phi_UU(t) e_U(0)||.
# Two sound ways to bound the last term:
#
# level set  V_U = e_U^T (L_U^T D_U L_U (x) P) e_U is non-increasing (gamma S >= D gives
#            gamma S_UU >= D_U, the principal submatrix), so C_ij e_U(t) stays in the projection of
#            the ellipsoid {V_U <= V_U(0)}:  ||C_ij e_U(t)|| <= sqrt(V_U(0)) rho_ij,
#            rho_ij^2 = ||D_U^-1/2 L_U^-T u_ij||^2 lambda_max(C P^-1 C^T).
# exact norm ||C_ij Phi_UU(t) e_U(0)|| <= c_ij ||e_U(0)|| with c_ij = sup_t>=0 ||C_ij Phi_UU(t)||_2, computed
#            soundly: Y(t) = C_ij Phi(t) on knots (Y^T' = A_U^T Y^T, exact), between knots
#            ||Y(t_q + s)|| <= max(||Y||, ||Y + h Y'||) + h^2/2 e^(f h) ||Y A_U^2||_F on each half window h, and beyond the last
#            knot T the level set of the state Phi(T) x: ||C_ij Phi(t) x|| <= rho_ij ||(W_U (x) P)^1/2 Phi(T)|| ||x||.
#
# The tolerable radius of a group is the largest ||e_U(0)|| for which the bound still guarantees r_min.

EXACT_NORM_MAX_WORK = 2e7          # |U| n * (g_k d) * knots above which the exact norm is skipped (level set only)
EXACT_NORM_MAX_STATE = 600         # |U| n above which the dense tail Phi(T) is not formed
EXACT_NORM_STEP = 0.5              # knots of the exact norm every 0.5 / ||A_U||: the second-order rest is ~4 %


@dataclass(frozen=True)
class PairCertificate:
    """A per-group guarantee for the nominal continuous loop: no two followers of ``group`` come closer
    than ``guaranteed_min_distance`` (m, or the distance components' units) for all t >= 0.

    method "exact_norm": c = max_ij sup_t ||C_ij Phi_UU(t)||, guaranteed = gamma_k - c ||e_U(0)||;
    method "level_set": c = sqrt(lambda_max(W_U) lambda_max(P)) max_ij rho_ij (the worst case per unit of
    ||e_U(0)||), guaranteed = gamma_k - sqrt(V_U(0)) max_ij rho_ij (the actual level).
    tolerable_radius = (gamma_k - r_min) / c: every e_U(0) in that ball is guaranteed."""

    group: str
    method: str
    c: float
    e0_norm_upstream: float
    guaranteed_min_distance: float
    tolerable_radius: float
    ok: bool

    def as_dict(self) -> dict:
        return {"method": self.method, "c": self.c, "guaranteed_min_distance": self.guaranteed_min_distance,
                "tolerable_radius": self.tolerable_radius, "ok": self.ok}


def _upstream(top: Topology, k: int) -> np.ndarray:
    return np.concatenate([top.members(s) for s in sorted(top.ancestors(k) | {k})])


def _pair_rho(top: Topology, design: Design, U: np.ndarray, mem: np.ndarray, CPC: float) -> np.ndarray:
    """rho_ij for all pairs i < j of ``mem`` (positions in U given by mem's order): (g, g) matrix."""
    LU = top.L1[np.ix_(U, U)] if len(U) <= DENSE_MAX else top.L1_sparse[U][:, U]
    pos = np.searchsorted(U, mem) if np.all(np.diff(U) > 0) else np.array([int(np.flatnonzero(U == i)[0]) for i in mem])
    rhs = np.zeros((len(U), len(mem)))
    rhs[pos, np.arange(len(mem))] = 1.0
    if sps.issparse(LU) or len(U) > 64:
        from scipy.sparse.linalg import splu
        Z = splu(sps.csc_matrix(LU.T), permc_spec="MMD_AT_PLUS_A").solve(rhs)
    else:
        Z = np.linalg.solve(LU.T, rhs)                                 # L_U^-T unit_i
    Zs = Z / np.sqrt(design.D[U])[:, None]
    G = Zs.T @ Zs
    g = np.diag(G)
    R2 = g[:, None] + g[None, :] - 2 * G
    return np.sqrt(np.maximum(R2, 0.0) * CPC)


def level_set_certificates(design: Design, top: Topology, e0: np.ndarray, gamma_k: list[float], r_min: float,
                           dist_index, groups=None) -> list[PairCertificate | None]:
    """The level-set projection certificate of every group (see above), or of the groups in ``groups``
    (indices; None for the others). e0 (M, n)."""
    P = design.P
    C = np.eye(P.shape[0])[list(dist_index)]
    CPC = float(np.linalg.eigvalsh(C @ np.linalg.solve(P, C.T)).max())
    lamP = float(np.linalg.eigvalsh(P).max())
    out = []
    wanted = None if groups is None else {int(k) for k in groups}
    for k in range(top.N):
        if wanted is not None and k not in wanted:
            out.append(None)
            continue
        mem = top.members(k)
        U = _upstream(top, k)
        eU = e0[U]
        if len(mem) < 2:
            out.append(PairCertificate(top.group_names[k], "level_set", 0.0, float(np.linalg.norm(eU)), np.inf, np.inf, True))
            continue
        rho = _pair_rho(top, design, U, mem, CPC).max()
        LU = top.L1[np.ix_(U, U)] if len(U) <= DENSE_MAX else top.L1_sparse[U][:, U]
        delta = LU @ eU
        V0 = float(np.einsum("i,ij,jk,ik->", design.D[U], delta, P, delta))
        if sps.issparse(LU) or len(U) > 64:   # lambda_max(L^T D L) <= max(d) ||L||_2^2 <= max(d) ||L||_1 ||L||_inf
            w_max = float(design.D[U].max()) * norm2_bound(LU) ** 2
        else:
            w_max = float(np.linalg.eigvalsh(LU.T @ (design.D[U][:, None] * LU))[-1])
        c = float(np.sqrt(w_max * lamP) * rho)
        guar = float(gamma_k[k] - np.sqrt(max(V0, 0.0)) * rho)
        rad = float((gamma_k[k] - r_min) / c) if c > 0 else np.inf
        out.append(PairCertificate(top.group_names[k], "level_set", c, float(np.linalg.norm(eU)), guar, rad, bool(guar > r_min)))
    return out


def exact_norm_constants(design: Design, A: np.ndarray, B: np.ndarray, top: Topology, k: int, dist_index,
                         max_work: float = EXACT_NORM_MAX_WORK) -> float | None:
    """c_k = max over pairs (i, j) of group k of sup_{t >= 0} ||C_ij Phi_UU(t)||_2, a sound upper bound
    (see above); None when the group is too large for it (|U| n g_k d knots > max_work)."""
    n = A.shape[0]
    di = list(dist_index)
    d = len(di)
    mem = top.members(k)
    g = len(mem)
    if g < 2:
        return 0.0
    U = _upstream(top, k)
    if len(U) * n > EXACT_NORM_MAX_STATE:
        return None
    LU = top.L1[np.ix_(U, U)]
    AU = sps.csr_matrix(sps.kron(sps.identity(len(U)), sps.csr_matrix(A)) + sps.kron(sps.csr_matrix(LU), sps.csr_matrix(B @ design.K)))
    N = AU.shape[0]
    f = norm2_bound(AU)
    pos = np.array([int(np.flatnonzero(U == i)[0]) for i in mem])
    Z0 = np.zeros((N, g * d))                                          # columns: unit_i (x) C^T
    for a, p_ in enumerate(pos):
        Z0[p_ * n + np.asarray(di), a * d + np.arange(d)] = 1.0
    # tail constants: rho_ij and the level-set weight (W_U (x) P)^1/2
    P = design.P
    C = np.eye(n)[di]
    CPC = float(np.linalg.eigvalsh(C @ np.linalg.solve(P, C.T)).max())
    rho = _pair_rho(top, design, U, mem, CPC).max()
    Wm = LU.T @ (design.D[U][:, None] * LU)
    if N > EXACT_NORM_MAX_STATE:
        return None
    wv, wV = np.linalg.eigh(np.kron(Wm, P))
    Wh = (wV * np.sqrt(np.maximum(wv, 0.0))) @ wV.T
    AUd = AU.toarray()
    AT, A2T = AUd.T, (AUd @ AUd).T
    step = EXACT_NORM_STEP / f if f > 0 else 1.0
    T_end = 10.0
    ia, ib = np.triu_indices(g, 1)

    def pair_norms(Zc):
        """||Y_i - Y_j||_2 for all pairs, Zc (T, N, g d) the columns (C_i Phi)^T: (T, pairs)."""
        Zr = Zc.reshape(Zc.shape[0], N, g, d)
        Dif = Zr[:, :, ia, :] - Zr[:, :, ib, :]
        Gm = np.einsum("tnpa,tnpb->tpab", Dif, Dif)
        return np.sqrt(np.maximum(np.linalg.eigvalsh(Gm)[..., -1], 0.0))

    while True:
        steps = int(np.ceil(T_end / step))
        if N * N * g * d * (steps + 1) > max_work * 20:
            return None
        dt = T_end / steps
        h = 0.5 * dt
        PhiT = sla.expm(AT * dt)                                        # dense: N <= EXACT_NORM_MAX_STATE
        Zt = np.empty((steps + 1, N, g * d))                            # (T, N, g d): (C_i Phi(t))^T per agent
        Zt[0] = Z0
        for q in range(steps):
            Zt[q + 1] = PhiT @ Zt[q]
        Zd = np.einsum("mn,tnc->tmc", AT, Zt)                           # (Y A_U)^T: the derivative
        Zdd = np.einsum("mn,tnc->tmc", A2T, Zt)                         # (Y A_U^2)^T
        # on each half window next to a knot, Y(t_q +- s) = Y + s Y' + R with ||R|| <= s^2/2 e^(f s) ||Y A^2||,
        # and s -> ||Y + s Y'|| is convex: its sup over [0, h] is at an end
        r2 = np.sqrt(np.einsum("tngd,tngd->tg", *(2 * [Zdd.reshape(steps + 1, N, g, d)])))
        rem = 0.5 * h * h * math.exp(f * h) * (r2[:, ia] + r2[:, ib])  # (T, pairs)
        at = pair_norms(Zt)
        fwd = np.maximum(at[:-1], pair_norms(Zt[:-1] + h * Zd[:-1])) + rem[:-1]
        bwd = np.maximum(at[1:], pair_norms(Zt[1:] - h * Zd[1:])) + rem[1:]
        grid_sup = float(np.maximum(fwd, bwd).max())
        tail = float(rho * np.linalg.norm(Wh @ sla.expm(AUd * T_end), 2))
        if tail <= grid_sup or T_end > 2000:
            return max(grid_sup, tail)
        T_end *= 2.0


def exact_norm_certificates(design: Design, A, B, top: Topology, e0: np.ndarray, gamma_k: list[float],
                            r_min: float, dist_index, groups=None) -> list[PairCertificate | None]:
    """The exact-norm certificate of every group, or of the groups in ``groups`` (indices); None for a
    group too large for it or not asked for."""
    out = []
    wanted = None if groups is None else {int(k) for k in groups}
    for k in range(top.N):
        if wanted is not None and k not in wanted:
            out.append(None)
            continue
        c = exact_norm_constants(design, A, B, top, k, dist_index)
        if c is None:
            out.append(None)
            continue
        eU = float(np.linalg.norm(e0[_upstream(top, k)]))
        guar = float(gamma_k[k] - c * eU)
        rad = float((gamma_k[k] - r_min) / c) if c > 0 else np.inf
        out.append(PairCertificate(top.group_names[k], "exact_norm", float(c), eU, guar, rad, bool(guar > r_min)))
    return out
