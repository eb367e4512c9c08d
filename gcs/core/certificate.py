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

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sps

from gcs.core.design import DENSE_MAX, Design, sym_extreme_eigs
from gcs.core.dynamics import leader_states  # re-exported: eq. (2) lives in gcs.core.dynamics
from gcs.core.propagator import expm_grid
from gcs.core.separation import Closest, Samples, closest_between_labels, closest_pair, closest_within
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
        w_min, w_max = sym_extreme_eigs(W)   # > 0: L_U nonsingular, D_U > 0
        eU = e0[U]
        delta = LU @ eU                                # (|U|, n): rows delta_i
        V0 = float(np.einsum("i,ij,jk,ik->", design.D[U], delta, design.P, delta))
        E = float(np.sqrt(V0 / (w_min * lam_P.min())))
        k_rig = float(np.sqrt(w_max * lam_P.max() / (w_min * lam_P.min())))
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
