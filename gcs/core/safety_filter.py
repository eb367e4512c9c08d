"""Runtime safety filter: a control-barrier-function QP per vehicle between u_i and the setpoint.

Protocol (6) guarantees nothing between vehicles at run time (Theorem 1 is false, gusts, latency,
vehicles that ignore their setpoints, slots that cross). This filter changes the commanded
acceleration of each filtered vehicle only as much as needed to keep every pair of vehicles (in
and between groups, followers and real leaders) at least ``r_min`` apart. Pure: numpy arrays in,
a :class:`FilterResult` out; no state between ticks, no I/O.

Model and frame
---------------
Horizontal model (21) per axis: p' = v, v' = a, with a the *commanded acceleration* (mission NED,
m/s^2), i.e. a_i = (A x_i + B u_i) on the velocity rows (for the ``uav`` preset a = beta1 p +
beta2 v + u). Positions P (K, D) in m and velocities V (K, D) in m/s, D = 2 (north, east) or 3
(north, east, down). Distances are D-dimensional: vehicles at different altitudes are farther
apart and the filter sees it. The filter changes only the components ``axes`` (default (0, 1):
north and east); the others (the altitude hold) keep their nominal values and enter the
constraints as known terms. Two vehicles stacked vertically and closing vertically therefore
cannot be separated by a horizontal filter: the tick reports slack (see below).

Barrier (the distance form, relative degree 2)
----------------------------------------------
For the ordered pair (i, j), i != j, with dp = p_i - p_j, dv = v_i - v_j, d = ||dp||, n = dp / d
(the unit vector from j to i) and the effective radius r_ij = r_min + delta_ij (margin below):

    h_ij   = d - r_ij                                                    (m)
    h_ij'  = n . dv
    h_ij'' = n . (a_i - a_j) + (||dv||^2 - (n . dv)^2) / d

The exponential (higher-order) CBF condition h'' + k1 h' + k2 h >= 0 (k1, k2 > 0 with real
negative roots of s^2 + k1 s + k2: the default is critically damped, k1 = 2 w, k2 = w^2) is
linear in the accelerations:

    n . (a_i - a_j) >= beta_ij := -(||dv||^2 - (n . dv)^2) / d - k1 n . dv - k2 h_ij   (m/s^2)   (ECBF)

beta_ij = beta_ji (n and dv both change sign). With h >= 0 and h' + w h >= 0 at the start it
keeps h >= 0; a pair that starts inside r_ij is pushed out (h -> 0+ exponentially).

Decentralised split: each vehicle enforces its own share of (ECBF) from its own state and the
measured positions and velocities of the others, with no model of their inputs:

* both filtered: n_ij . a_i >= beta_ij / 2 for i (and n_ji . a_j >= beta_ij / 2 for j);
* j not filtered (``controlled[j]`` False: a leader flying its own reference, a vehicle whose
  autopilot ignores setpoints): i takes all of it, n_ij . a_i >= beta_ij + a_unfiltered (the
  bound ``a_unfiltered_m_s2`` assumed on |a_j|, default 0: the neighbour keeps its measured
  velocity over the horizon; no model of its input);
* i not filtered: its acceleration is passed through unchanged;
* an unmeasured disturbance (a gust) of at most ``disturbance_m_s2`` = w on each filtered vehicle:
  every share of a filtered vehicle is raised by w (it cancels its own worst case along n), so the
  pair's condition holds on the accelerations actually flown, a_cmd + disturbance (default w = 0:
  a gust is then rejected only through the barrier's feedback, k2 |h| once inside r_ij).

Sampling period, latency and braking margin
-------------------------------------------
The input computed at t_k is held for ``dt_s`` and applied ``latency_s`` late, so the vehicles
fly inputs they are already committed to for T = dt_s + latency_s before this tick's output acts.
Along n the distance obeys d(t) >= n . dp(t) = d + (n . dv) t + (1/2) n . (a_i - a_j) t^2. With c =
max(0, -n . dv) the closing speed, the committed accelerations bounded by a_cap (a_max for a filtered
vehicle plus the disturbance w, a_unfiltered for the others: a_cl = a_cap,i + a_cap,j towards each
other) and the pair able to brake with a_br = a_br,i + a_br,j (a_max - w for a filtered vehicle,
-a_unfiltered for one that is not; a_br > 0 needs w + a_unfiltered < a_max),
the worst case closes c T + a_cl T^2 / 2 during the blind window, reaches closing speed c + a_cl T,
and then needs (c + a_cl T)^2 / (2 a_br) to stop:

    delta_ij = c T + (1/2) a_cl T^2 + (c + a_cl T)^2 / (2 a_br)           (m)          (margin)

So h_ij >= 0 means: whatever the committed inputs do, braking at the limit from the moment this
tick's input acts stops the pair before r_min (1-D worst case along n; tested by brute force in
tests/test_safety_filter.py), and full braking keeps h >= 0 (along n, h' = (a_cl + a_br) T > 0 while
the pair closes at relative deceleration a_br). delta is
evaluated at the current state and held constant in (ECBF) (its derivative is not differentiated);
when (ECBF) asks for more than the limits allow, the slack fallback below is exactly that braking.

Limits and feasibility (the QP)
-------------------------------
Per filtered vehicle i, on the free components a (1 or 2 of them), with a0 the nominal:

    minimise ||a - a0||^2  subject to  g_k . a >= b_k (its shares of (ECBF)),  ||a|| <= a_max

(the acceleration disc, exact; not a polygon). When the shares and the disc conflict, the CBF
constraints are relaxed by one common slack s >= 0 (m/s^2), g_k . a >= b_k - s, in the limit of
an infinite penalty on s: first the smallest s (the action that maximises the worst CBF margin
min_k g_k . a - b_k over the disc: for one neighbour, full acceleration a_max straight away from
it, i.e. maximal braking away from the nearest vehicles), then the action nearest a0 with that
slack. ``slack`` > 0 reports it. No tick raises or returns NaN: non-finite nominal components are
taken as 0, vehicles with a non-finite position or velocity take part in no pair (and are flagged).

Solver: exact, written once for this shape of problem: the projection of a0 onto halfplanes and a
disc in 2-D is one of finitely many candidates (a0 clipped; the foot on one line; a line-circle
point; a vertex of two lines), the feasible one nearest a0; constraint generation adds the most
violated share until none is violated (exact on termination: the optimum of a relaxation that is
feasible for all constraints is the optimum); the max-min point the same way (candidates: a0
clipped, a_max g_k / ||g_k||, the circle points where two margins are equal, the points where three
are). Pairs and shares that hold everywhere on the disc are dropped before, exactly
(:meth:`SafetyFilter.reach`). All vehicles of a tick are solved at once, vectorised. Measured
(benchmarks/bench_filter.py, a shared 2-core machine): the same actions as Clarabel to 3e-5 m/s^2;
0.14 ms of CPU per vehicle with shares for the whole stress tick against 1.2 ms per QP for Clarabel
called directly and 21 ms through CVXPY; at 100 vehicles in a closed loop 1.2 ms per tick (CPU p50)
against ~120 ms per tick for Clarabel. That is why a maintained solver is used only in the tests,
as the reference (tests/test_safety_filter.py::test_exact_solver_equals_clarabel).

Use from the bridge (one call per tick, pure, no state)
-------------------------------------------------------
Once per flight: ``flt = SafetyFilter(r_min, flight.max_acceleration, 1 / flight.rate, latency)``
(latency: the measured setpoint-to-vehicle delay, e.g. the one-tick delay plus the link's; 3-D
P, V: keep ``axes=(0, 1)``). Every tick, after protocol (6) and before the setpoints are made:
P, V (K, 3) the measured mission-NED positions and velocities of every vehicle that flies (followers
and real leaders; stale or lost ones as NaN rows: they take part in no pair), A_nominal (K, 3) the
acceleration each would fly (followers: (A x_i + B u_i) on the velocity rows, the model's
acceleration before drag compensation, already through the bridge's own speed and acceleration
limits, with the altitude hold in the vertical; leaders: their reference's acceleration),
controlled (K,) True for the followers whose setpoints this tick sends (False for leaders, held,
landing or unresponsive vehicles). Then ``res = flt.filter(P, V, A_nominal, controlled)`` and the
setpoint is made from ``res.A`` (an acceleration-only setpoint of res.A, not clipped again, the
filter's output is within a_max; measured-loop velocity setpoints: v + res.A / k_v); log
``res.active``, ``res.correction``, ``res.slack``. As built: gcs.bridge.ticker.SafetyStage and
gcs.bridge.formation_loop.FormationLoop.apply_filter (docs/fly.md, "The runtime safety filter").

Shapes: K vehicles, D position components; all arrays float64. Units: m, m/s, m/s^2, s.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["SafetyFilter", "FilterResult", "default_omega", "PairTerms", "pair_terms", "all_pairs", "closing_margin", "agent_constraints",
           "solve_projection", "cbf_residual"]

_TOL_FEAS = 1e-9       # relative tolerance of a candidate's feasibility
_TOL_GEN = 1e-7        # relative violation that adds a share to the working set (> _TOL_FEAS: no cycling)
_EPS_G = 1e-12         # ||g||^2 below this: the share has no free component (g = 0)


# ----------------------------------------------------------------------------- the barrier terms
def closing_margin(closing_m_s, a_close_m_s2, a_brake_m_s2, horizon_s: float):
    """(margin): delta = c T + (1/2) a_cl T^2 + (c + a_cl T)^2 / (2 a_br) (m), c = max(0, closing)
    (closing = -n . dv, m/s), the distance a pair needs when it closes with relative acceleration up
    to a_cl (m/s^2) for T = dt + latency (s) and then brakes with a_br (m/s^2). Arrays broadcast."""
    c = np.maximum(np.asarray(closing_m_s, dtype=float), 0.0)
    a_cl = np.asarray(a_close_m_s2, dtype=float)
    T = horizon_s
    return c * T + 0.5 * a_cl * T * T + (c + a_cl * T) ** 2 / (2.0 * np.asarray(a_brake_m_s2, dtype=float))


@dataclass(frozen=True)
class PairTerms:
    """(ECBF) terms of a list of unordered pairs (a_k, b_k), a_k < b_k; (E,) arrays unless said.

    n (E, D): unit vector from b to a; d: distance (m); delta: (margin) (m); h = d - r_min - delta
    (m); hdot = n . (v_a - v_b) (m/s); beta: the pair's bound n . (a_a - a_b) >= beta (m/s^2).
    """

    a: np.ndarray
    b: np.ndarray
    n: np.ndarray
    d: np.ndarray
    delta: np.ndarray
    h: np.ndarray
    hdot: np.ndarray
    beta: np.ndarray


def all_pairs(K: int) -> tuple[np.ndarray, np.ndarray]:
    """Every unordered pair (a < b) of K vehicles: two (K (K - 1) / 2,) index arrays."""
    return np.triu_indices(K, 1)


def pair_terms(P: np.ndarray, V: np.ndarray, a: np.ndarray, b: np.ndarray, r_min_m: float, k1: float, k2: float,
               horizon_s: float, a_cap_m_s2: np.ndarray, a_brake_m_s2: np.ndarray) -> PairTerms:
    """(ECBF) and (margin) of the pairs (a, b). P, V (K, D) (m, m/s, finite on the listed pairs);
    a_cap (K,) the bound on each vehicle's committed acceleration, a_brake (K,) what each adds to the
    pair's braking (a_max filtered, -a_unfiltered not) (m/s^2); horizon_s = dt + latency (s)."""
    a = np.asarray(a, dtype=int)
    b = np.asarray(b, dtype=int)
    dp = P[a] - P[b]
    dv = V[a] - V[b]
    d = np.sqrt(np.einsum("ed,ed->e", dp, dp))
    tiny = d < 1e-9
    if tiny.any():                              # coincident: a fixed direction (+e_0 from b to a)
        dp[tiny] = 0.0
        dp[tiny, 0] = 1e-9
        d = np.where(tiny, 1e-9, d)
    inv = 1.0 / d
    n = dp * inv[:, None]
    hdot = np.einsum("ed,ed->e", n, dv)
    dv2 = np.einsum("ed,ed->e", dv, dv)
    a_br = np.maximum(a_brake_m_s2[a] + a_brake_m_s2[b], 1e-9)       # > 0 on every pair with a filtered vehicle
    delta = closing_margin(-hdot, a_cap_m_s2[a] + a_cap_m_s2[b], a_br, horizon_s)
    h = d - r_min_m - delta
    beta = -np.maximum(dv2 - hdot * hdot, 0.0) * inv - k1 * hdot - k2 * h
    return PairTerms(a=a, b=b, n=n, d=d, delta=delta, h=h, hdot=hdot, beta=beta)


def agent_constraints(terms: PairTerms, controlled: np.ndarray, A0: np.ndarray, axes, a_max_m_s2: float,
                      a_unfiltered_m_s2: float, disturbance_m_s2: float = 0.0):
    """Each filtered vehicle's shares of (ECBF) on its free components ``axes``, both ends of every pair.

    Returns owner (2E,), other (2E,), G (2E, F), b (2E,), use (2E,) bool: vehicle owner[k] must keep
    G[k] . a_owner,free >= b[k] where use[k]; F = len(axes). A0 (K, D) the nominal accelerations (their
    fixed components enter b). Shares that hold everywhere on the disc ||a|| <= a_max are not used (exact).
    """
    D = terms.n.shape[1]
    axes = list(axes)
    fixed = [c for c in range(D) if c not in axes]
    ctrl = np.asarray(controlled, dtype=bool)
    owner = np.concatenate([terms.a, terms.b])
    other = np.concatenate([terms.b, terms.a])
    nrm = np.concatenate([terms.n, -terms.n])                          # from the other to the owner
    beta = np.concatenate([terms.beta, terms.beta])
    c_own, c_oth = ctrl[owner], ctrl[other]
    b = np.where(c_oth, 0.5 * beta, beta + a_unfiltered_m_s2) + disturbance_m_s2   # other not filtered: all of it
    for c in fixed:
        b = b - nrm[:, c] * A0[owner, c]
    G = nrm[:, axes]
    gn = np.sqrt(np.einsum("ef,ef->e", G, G))
    use = c_own & (b > -a_max_m_s2 * gn * (1.0 - 1e-12) + 1e-12)
    return owner, other, G, b, use


def cbf_residual(terms: PairTerms, A: np.ndarray) -> np.ndarray:
    """n . (a_a - a_b) - beta (E,), m/s^2: >= 0 where the pair meets (ECBF) with accelerations A (K, D)."""
    return np.einsum("ed,ed->e", terms.n, A[terms.a] - A[terms.b]) - terms.beta


# ----------------------------------------------------------------------------- the exact 2-D solver
# Rows are vehicles (B of them), columns their shares (w in a working set, m in all). The 2-D vectors
# are complex numbers z = x + i y (fewer array operations): g . a = Re(conj(g) a). A share is g . a >= b.
PER_ROUND = 2          # shares added to a row's working set per round of constraint generation
FIRST_ROUND = 5        # in the first round of the projection (measured: benchmarks/bench_filter.py)


def _dot(g, a):
    return g.real * a.real + g.imag * a.imag


def _margins(g, C):
    """g_k . c for every candidate c of every row: (B, Cn, w) from g (B, w) and C (B, Cn), contiguous
    real arithmetic (the strided .real / .imag views of a complex array are slower here)."""
    gx, gy = np.ascontiguousarray(g.real), np.ascontiguousarray(g.imag)
    cx, cy = np.ascontiguousarray(C.real), np.ascontiguousarray(C.imag)
    return cx[:, :, None] * gx[:, None, :] + cy[:, :, None] * gy[:, None, :]


def _abs2(z):
    return z.real * z.real + z.imag * z.imag


def _line_circle(g, b, R):
    """The two points of {g . a = b} on the circle |a| = R (NaN where none)."""
    gg = _abs2(g)
    ok = gg > _EPS_G
    ggs = np.where(ok, gg, 1.0)
    foot = (b / ggs) * g
    s2 = (R * R)[:, None] - _abs2(foot)
    t = np.sqrt(np.where(ok & (s2 >= 0), s2, np.nan) / ggs) * (1j * g)     # along i g / |g|, length s
    return foot + t, foot - t


def _two_lines(g1, b1, g2, b2):
    """Intersection of g1 . a = b1 and g2 . a = b2 (Cramer); NaN where (nearly) parallel."""
    det = g1.real * g2.imag - g1.imag * g2.real
    ok = np.abs(det) > 1e-12 * np.maximum(np.sqrt(_abs2(g1) * _abs2(g2)), 1e-300)
    return -1j * (b1 * g2 - b2 * g1) / np.where(ok, det, np.nan)


def _clip(a, R):
    return a * np.minimum(1.0, R / np.maximum(np.abs(a), 1e-300))


@functools.lru_cache(maxsize=None)
def _pairs(w):
    return np.triu_indices(w, 1)


@functools.lru_cache(maxsize=None)
def _triples(w):
    t = [(p, q, r) for p in range(w) for q in range(p + 1, w) for r in range(q + 1, w)]
    return tuple(np.array(x, dtype=int) for x in zip(*t))


def _inside(C, R):
    return _abs2(C) <= (R * R * (1.0 + 2e-9) + 1e-12)[:, None]


def _project_subset(g, bw, a0, R):
    """Exact projection of a0 (B,) onto {g_k . a >= b_k, k in the working set (B, w)} and |a| <= R
    (B,): the feasible candidate nearest a0 among a0 clipped, the foot on each line, each line's
    circle points, each vertex of two lines. Returns (a (B,) complex, feasible (B,) bool)."""
    B, w = bw.shape
    gg = _abs2(g)
    lam = (bw - _dot(g, a0[:, None])) / np.where(gg > _EPS_G, gg, np.nan)
    c1, c2 = _line_circle(g, bw, R)
    parts = [_clip(a0, R)[:, None], a0[:, None] + lam * g, c1, c2]
    if w >= 2:
        i, j = _pairs(w)
        parts.append(_two_lines(g[:, i], bw[:, i], g[:, j], bw[:, j]))
    C = np.concatenate(parts, axis=1)                                  # (B, Cn)
    tol = _TOL_FEAS * (1.0 + np.abs(bw) + R[:, None] * np.sqrt(gg))
    feas = _inside(C, R) & (_margins(g, C) >= (bw - tol)[:, None, :]).all(axis=2)
    dist = np.where(feas, _abs2(C - a0[:, None]), np.inf)
    dist = np.where(np.isnan(dist), np.inf, dist)
    k = np.argmin(dist, axis=1)
    r = np.arange(B)
    return C[r, k], np.isfinite(dist[r, k])


def _maxmin_subset(g, bw, a0, R):
    """max over |a| <= R of min_k (g_k . a - b_k) over a working set (B, w), w >= 1: (a, value).
    Candidates: a0 clipped, 0, R g_k / |g_k|, the circle points where two margins are equal, the
    points where three are equal (the optimum is always one of them)."""
    B, w = bw.shape
    gn = np.abs(g)
    parts = [_clip(a0, R)[:, None], np.zeros((B, 1), dtype=complex), R[:, None] * g / np.where(gn > 1e-6, gn, np.nan)]
    if w >= 2:
        i, j = _pairs(w)
        parts += list(_line_circle(g[:, i] - g[:, j], bw[:, i] - bw[:, j], R))
    if w >= 3:
        i, j, k = _triples(w)
        gi, bi = g[:, i], bw[:, i]
        parts.append(_two_lines(gi - g[:, j], bi - bw[:, j], gi - g[:, k], bi - bw[:, k]))
    C = np.concatenate(parts, axis=1)
    val = (_margins(g, C) - bw[:, None, :]).min(axis=2)
    val = np.where(_inside(C, R) & ~np.isnan(val), val, -np.inf)
    q = np.argmax(val, axis=1)
    r = np.arange(B)
    return C[r, q], val[r, q]


def _generate(g, b, use, a0, R, maxmin: bool, W0=None):
    """Constraint generation for all rows at once; g (complex), b, use (B, m).

    maxmin False: the projection, returns (a, feasible, W). maxmin True: the max-min margin point,
    returns (a, value, W). W (B, w) is each row's final working set (padded with its first entry,
    -1 for an empty one); W0 (B, w0) an initial one. Each round adds to each open row's working
    set up to PER_ROUND shares: the most violated ones (projection), the smallest margins below the
    working set's value (max-min; without W0 the first round takes the largest b). A working set's
    solution is that of a relaxation, so it is the answer as soon as it satisfies every share: exact
    on termination, at most m rounds.
    """
    B, m = b.shape
    b = np.where(use, b, 0.0)                   # unused shares are masked out of every decision below
    scale = 1.0 + np.abs(b) + R[:, None] * np.abs(g)
    gx, gy = np.ascontiguousarray(g.real), np.ascontiguousarray(g.imag)
    a = _clip(a0, R)
    value = np.full(B, np.inf)
    ok = np.ones(B, dtype=bool)
    p, p1 = min(PER_ROUND, m), min(FIRST_ROUND, m)
    Wout = np.full((B, m + max(p, p1) + (0 if W0 is None else W0.shape[1])), -1, dtype=int)
    rows = np.arange(B)

    def solve(rows, W):
        sel = (rows[:, None], W)
        Wout[rows, :W.shape[1]] = W
        if maxmin:
            a[rows], value[rows] = _maxmin_subset(g[sel], b[sel], a0[rows], R[rows])
            return rows, W
        an, feas = _project_subset(g[sel], b[sel], a0[rows], R[rows])
        a[rows[feas]] = an[feas]
        ok[rows[~feas]] = False
        return rows[feas], W[feas]

    if W0 is not None and W0.shape[1] and B:
        rows, W = solve(rows, W0)
    else:
        W = np.zeros((B, 0), dtype=int)
    for rnd in range(m + 1):
        if rows.size == 0:
            break
        bo = b[rows]
        if maxmin and W.shape[1] == 0:
            excess = 1.0 + bo - bo.min(axis=1, keepdims=True)
        else:
            ar = a[rows]
            ga = gx[rows] * ar.real[:, None] + gy[rows] * ar.imag[:, None]           # g . a
            excess = value[rows, None] - (ga - bo) if maxmin else bo - ga
        excess = np.where(use[rows], excess / scale[rows], -np.inf)
        top = np.argsort(-excess, axis=1)[:, :(p if maxmin or W.shape[1] else p1)]
        ex_top = np.take_along_axis(excess, top, axis=1)
        need = ex_top[:, 0] > _TOL_GEN
        top = np.where(ex_top > _TOL_GEN, top, top[:, :1])                # pad with the worst (harmless)
        rows, W, top = rows[need], W[need], top[need]
        if rows.size == 0:
            break
        rows, W = solve(rows, np.concatenate([W, top], axis=1))
    Wout = np.where(Wout < 0, Wout[:, :1], Wout)
    if maxmin:
        return a, np.where(use, _dot(g, a[:, None]) - b, np.inf).min(axis=1), Wout
    return a, ok, Wout


def solve_projection(G: np.ndarray, b: np.ndarray, use: np.ndarray, a0: np.ndarray, a_max_m_s2: float):
    """The QP of every row: minimise ||a - a0||^2 s.t. G[r, k] . a >= b[r, k] (where use[r, k]) and
    ||a|| <= a_max, relaxed by the smallest common slack when infeasible (see the module doc).

    G (B, m, F), b (B, m), use (B, m), a0 (B, F), F in {1, 2} (F = 1: a zero second component stays
    zero). Returns (a (B, F), slack (B,) m/s^2).
    """
    B, m, F = G.shape
    if F not in (1, 2):
        raise ValueError("the filter changes 1 or 2 components (axes)")
    with np.errstate(invalid="ignore", divide="ignore"):       # NaN marks a missing candidate, on purpose
        return _solve(G, b, use, a0, a_max_m_s2)


def _trim(W):
    """Working sets (B, w) without the columns that only repeat each row's first entry."""
    if W.shape[1] == 0:
        return W
    keep = (W != W[:, :1]).any(axis=0)
    keep[0] = True
    return W[:, keep] if (W[:, :1] >= 0).all() else W[:, :0]


def _solve(G, b, use, a0, a_max_m_s2):
    B, m, F = G.shape
    g = G[..., 0] + 1j * G[..., 1] if F == 2 else G[..., 0].astype(complex)
    z0 = a0[:, 0] + 1j * a0[:, 1] if F == 2 else a0[:, 0].astype(complex)
    use = np.asarray(use, dtype=bool)
    b = np.where(use, b, 0.0)
    R = np.full(B, float(a_max_m_s2))
    gn = np.abs(g)
    scale = 1.0 + np.abs(b) + R[:, None] * gn
    # a share that the disc cannot meet alone (b > R |g|) makes the row infeasible: straight to the slack
    hopeless = (use & (b > R[:, None] * gn + _TOL_FEAS * scale)).any(axis=1)
    a = _clip(z0, R)
    ok = ~hopeless
    slack = np.zeros(B)
    Wfail = np.full((B, 0), -1, dtype=int)
    q = np.flatnonzero(~hopeless)
    if q.size:
        a[q], ok[q], Wq = _generate(g[q], b[q], use[q], z0[q], R[q], maxmin=False)
        Wfail = np.full((B, Wq.shape[1]), -1, dtype=int)
        Wfail[q] = Wq
    bad = np.flatnonzero(~ok)
    if bad.size:
        gb, bb, ub, zb, Rb = g[bad], b[bad], use[bad], z0[bad], R[bad]
        am, val, Wm = _generate(gb, bb, ub, zb, Rb, maxmin=True)
        s = np.maximum(0.0, -val)
        relax = s[:, None] * (1.0 + 1e-9) + _TOL_FEAS * scale[bad]
        ar, okr, _ = _generate(gb, bb - relax, ub, zb, Rb, maxmin=False, W0=_trim(Wm))
        a[bad] = np.where(okr, ar, am)
        slack[bad] = s
    a = _clip(a, R)
    # the honest slack: the largest share still violated at the output (0 within the tolerance)
    if m:
        v = np.where(use, b - _dot(g, a[:, None]), -np.inf)
        slack = np.maximum(slack, np.where(v > _TOL_GEN * scale, v, 0.0).max(axis=1))
    out = np.stack([a.real, a.imag], axis=1)
    return out[:, :F], slack


# ----------------------------------------------------------------------------- the filter
@functools.lru_cache(maxsize=8)
def _upper(K: int):
    """(a, b) of the pairs a < b of K vehicles (read-only arrays)."""
    out = np.triu_indices(K, 1)
    for x in out:
        x.flags.writeable = False
    return out


OMEGA_MAX = 2.5          # rad/s: the stiffest default barrier
OMEGA_T = 0.35           # rad: default omega (dt + latency), keeps the delayed barrier loop well damped


def default_omega(horizon_s: float) -> float:
    """The default (ECBF) rate: omega = min(2.5 rad/s, 0.35 / (dt + latency)). The barrier's own loop
    s'' = -k1 s' - k2 s crosses over near 2 omega, so its phase lost to the delay, about 2 omega (dt / 2
    + latency), stays below ~40 degrees (2.5 rad/s at 20 Hz without latency; 1.4 rad/s with 200 ms)."""
    return float(min(OMEGA_MAX, OMEGA_T / max(horizon_s, 1e-9)))


@dataclass(frozen=True)
class FilterResult:
    """One tick of the filter. (K,) arrays unless said; m/s^2, m.

    A (K, D): the filtered accelerations (mission NED); active: a CBF share changed a_i (beyond
    clipping it to the disc); clipped: the nominal's free part exceeded a_max; change: ||a_i -
    a_nominal,i|| (the free components, m/s^2, nominal with non-finite parts as 0); correction: ||a_i -
    clip(a_nominal,i)||, the barrier's own part of the change (m/s^2); slack: the CBF
    relaxation left (m/s^2, 0 when the QP was feasible); min_h: the smallest h_ij = d_ij - r_min -
    delta_ij over i's neighbours (m; inf without any); min_distance: the distance to the nearest
    known vehicle (m; inf without any); nearest: its index (-1 without any); shares: the number of
    (ECBF) shares vehicle i had to consider (those not satisfied everywhere on the disc);
    unknown: P or V not finite (the vehicle took part in no pair).
    """

    A: np.ndarray
    active: np.ndarray
    clipped: np.ndarray
    change: np.ndarray
    correction: np.ndarray
    slack: np.ndarray
    min_h: np.ndarray
    min_distance: np.ndarray
    nearest: np.ndarray
    shares: np.ndarray
    unknown: np.ndarray

    @property
    def any_active(self) -> bool:
        return bool(self.active.any())


class SafetyFilter:
    """The runtime CBF safety filter (see the module doc for the equations).

    r_min_m: the separation to keep (m); a_max_m_s2: the acceleration limit of a filtered vehicle
    on the free components (m/s^2, a disc); dt_s: the period the input is held (s); latency_s: the
    delay before it is applied (s); k1 (1/s), k2 (1/s^2): the (ECBF) gains, default critically
    damped at ``omega`` rad/s (k1 = 2 omega, k2 = omega^2; default :func:`default_omega`); a_unfiltered_m_s2: the acceleration
    bound assumed for vehicles that are not filtered (default 0); disturbance_m_s2: the unmeasured
    acceleration (gust) each filtered vehicle must reject (default 0); axes: the components the
    filter may change (1 or 2 indices; default north and east). a_unfiltered + disturbance < a_max.
    """

    def __init__(self, r_min_m: float, a_max_m_s2: float, dt_s: float, latency_s: float = 0.0,
                 k1: float | None = None, k2: float | None = None, *, omega: float | None = None,
                 a_unfiltered_m_s2: float = 0.0, disturbance_m_s2: float = 0.0, axes=(0, 1)):
        if omega is None:
            omega = default_omega(dt_s + latency_s)
        if k1 is None:
            k1 = 2.0 * omega
        if k2 is None:
            k2 = omega ** 2
        vals = {"r_min_m": r_min_m, "a_max_m_s2": a_max_m_s2, "dt_s": dt_s, "latency_s": latency_s, "k1": k1,
                "k2": k2, "a_unfiltered_m_s2": a_unfiltered_m_s2, "disturbance_m_s2": disturbance_m_s2}
        for nm, v in vals.items():
            if not (isinstance(v, (int, float, np.floating)) and math.isfinite(v)) or v < 0:
                raise ValueError(f"{nm}: expected a finite non-negative number, got {v!r}")
        for nm in ("r_min_m", "a_max_m_s2", "k1", "k2"):
            if vals[nm] <= 0:
                raise ValueError(f"{nm}: expected a positive number, got {vals[nm]!r}")
        if a_unfiltered_m_s2 + disturbance_m_s2 >= a_max_m_s2:
            raise ValueError(f"a_unfiltered_m_s2 + disturbance_m_s2 = {a_unfiltered_m_s2 + disturbance_m_s2:g} must be "
                             f"below a_max_m_s2 = {a_max_m_s2:g} (a filtered vehicle must out-brake the rest)")
        if k1 * k1 < 4.0 * k2 * (1.0 - 1e-12):
            raise ValueError(f"k1 = {k1:g}, k2 = {k2:g}: s^2 + k1 s + k2 needs real roots (k1^2 >= 4 k2)")
        self.axes = tuple(int(a) for a in axes)
        if len(self.axes) not in (1, 2) or len(set(self.axes)) != len(self.axes):
            raise ValueError(f"axes: expected 1 or 2 distinct component indices, got {axes!r}")
        self.r_min_m, self.a_max_m_s2 = float(r_min_m), float(a_max_m_s2)
        self.dt_s, self.latency_s = float(dt_s), float(latency_s)
        self.k1, self.k2 = float(k1), float(k2)
        self.a_unfiltered_m_s2 = float(a_unfiltered_m_s2)
        self.disturbance_m_s2 = float(disturbance_m_s2)

    @property
    def horizon_s(self) -> float:
        """T = dt + latency: how long the vehicles fly inputs already committed (s)."""
        return self.dt_s + self.latency_s

    def describe(self) -> dict:
        return {"r_min_m": self.r_min_m, "a_max_m_s2": self.a_max_m_s2, "dt_s": self.dt_s,
                "latency_s": self.latency_s, "k1": self.k1, "k2": self.k2,
                "a_unfiltered_m_s2": self.a_unfiltered_m_s2, "disturbance_m_s2": self.disturbance_m_s2,
                "axes": list(self.axes)}

    def terms(self, P: np.ndarray, V: np.ndarray, controlled, pairs=None) -> PairTerms:
        """(ECBF) and (margin) at this state for ``pairs`` (a, b) (default: all pairs)."""
        P = np.asarray(P, dtype=float)
        ctrl = np.asarray(controlled, dtype=bool)
        w = self.disturbance_m_s2
        a_cap = np.where(ctrl, self.a_max_m_s2 + w, self.a_unfiltered_m_s2)
        a_br = np.where(ctrl, self.a_max_m_s2 - w, -self.a_unfiltered_m_s2)
        a, b = all_pairs(len(P)) if pairs is None else pairs
        return pair_terms(P, np.asarray(V, dtype=float), a, b, self.r_min_m, self.k1, self.k2, self.horizon_s,
                          a_cap, a_br)

    def reach(self, P: np.ndarray, V: np.ndarray, known: np.ndarray, ctrl: np.ndarray, fixed_max_m_s2: float):
        """The pairs that can constrain a vehicle, (a, b) with a < b, and each vehicle's nearest known
        vehicle (index (K,), -1 for none; distance (K,), m).

        A pair is left out only when every share it gives is met everywhere on the disc (a share b
        with b <= -a_max ||g||, ||g|| <= 1) or when neither vehicle is filtered. From (ECBF) with
        -||dv_perp||^2 / d <= 0 and c <= ||dv||: beta <= k1 ||dv|| + k2 (r_min + delta_max - d), delta_max
        = (margin) at c = ||dv|| with a_cl = 2 max(a_max + w, a_unfiltered) and a_br = a_max - w -
        a_unfiltered (its smallest value); a half share beta / 2 + w + f and a whole one beta +
        a_unfiltered + w + f (f <= fixed_max, the fixed nominal part along n) are both <= -a_max once
        beta <= -e, e = 2 (a_max + w + fixed_max) + a_unfiltered, i.e. once d >= r_min + delta_max +
        (k1 ||dv|| + e) / k2.
        """
        K, D = P.shape
        if K == 0:
            return (np.zeros(0, dtype=int), np.zeros(0, dtype=int)), np.zeros(0, dtype=int), np.zeros(0)
        # nearest: the index from the Gram form of ||p_i - p_j||^2 (cheap, rounding ~1e-16 |p|^2), the
        # distance itself exactly
        sq = np.einsum("kd,kd->k", P, P)
        g2 = sq[:, None] + sq[None, :] - 2.0 * (P @ P.T)
        if not known.all():
            g2[~known, :] = np.inf
            g2[:, ~known] = np.inf
        np.fill_diagonal(g2, np.inf)
        j = np.argmin(g2, axis=1)
        dmin = np.where(np.isfinite(g2[np.arange(K), j]), np.sqrt(np.einsum("kd,kd->k", P - P[j], P - P[j])), np.inf)
        ia, ib = _upper(K)                                         # the pairs a < b
        d2u = np.zeros(len(ia))
        for c in range(D):
            x = P[:, c]
            dx = x[ia] - x[ib]
            d2u += dx * dx
        w, au, am = self.disturbance_m_s2, self.a_unfiltered_m_s2, self.a_max_m_s2
        a_cl = 2.0 * max(am + w, au)

        def lim(dvn):                                              # increasing in ||dv||
            return (self.r_min_m + closing_margin(dvn, a_cl, am - w - au, self.horizon_s)
                    + (2.0 * (am + w + fixed_max_m_s2) + au) / self.k2 + dvn * (self.k1 / self.k2))

        vk = np.sqrt(np.einsum("kd,kd->k", V, V))
        top = np.sort(vk[known])[-2:].sum() if known.sum() >= 2 else 0.0   # >= every ||v_a - v_b||
        q = np.flatnonzero(d2u < float(lim(top)) ** 2)             # a coarse cut first, then each pair
        if not known.all():
            q = q[known[ia[q]] & known[ib[q]]]
        if not ctrl.all():
            q = q[ctrl[ia[q]] | ctrl[ib[q]]]
        a, b = ia[q], ib[q]
        v2 = np.zeros(len(q))
        for c in range(D):
            y = V[:, c]
            dy = y[a] - y[b]
            v2 += dy * dy
        near = d2u[q] < lim(np.sqrt(v2)) ** 2
        a, b = a[near], b[near]
        return (a, b), np.where(np.isfinite(dmin), j, -1), dmin

    def filter(self, P: np.ndarray, V: np.ndarray, A_nominal: np.ndarray, controlled=None) -> FilterResult:
        """One tick. P, V, A_nominal (K, D) (m, m/s, m/s^2, mission NED); controlled (K,) bool (default
        all): the vehicles whose setpoints this filter may change. Row i of the result depends only
        on vehicle i's own nominal and the measured P, V of the vehicles near it (the decentralised form)."""
        P = np.asarray(P, dtype=float)
        V = np.asarray(V, dtype=float)
        A0 = np.asarray(A_nominal, dtype=float)
        if P.ndim != 2 or P.shape != V.shape or P.shape != A0.shape:
            raise ValueError(f"P, V, A_nominal: expected three (K, D) arrays, got {P.shape}, {V.shape}, {A0.shape}")
        K, D = P.shape
        if max(self.axes) >= D:
            raise ValueError(f"axes {self.axes}: only {D} components given")
        ctrl = np.ones(K, dtype=bool) if controlled is None else np.asarray(controlled, dtype=bool).reshape(K)
        A0 = np.where(np.isfinite(A0), A0, 0.0)
        known = np.isfinite(P).all(axis=1) & np.isfinite(V).all(axis=1)
        ax = list(self.axes)
        fixed = [c for c in range(D) if c not in ax]
        a0 = A0[:, ax]
        na0 = np.sqrt(np.einsum("kf,kf->k", a0, a0))
        clipped = ctrl & (na0 > self.a_max_m_s2)
        a_clip = a0 * np.minimum(1.0, self.a_max_m_s2 / np.maximum(na0, 1e-300))[:, None]
        out = np.where(ctrl[:, None], a_clip, a0)
        slack = np.zeros(K)
        shares = np.zeros(K, dtype=int)
        min_h = np.full(K, np.inf)
        Pk = np.where(known[:, None], P, 0.0)
        Vk = np.where(known[:, None], V, 0.0)
        fixed_max = float(np.sqrt((A0[:, fixed] ** 2).sum(axis=1)).max()) if fixed and K else 0.0   # >= |n_fixed . a0|
        pairs, nearest, min_d = self.reach(Pk, Vk, known, ctrl, fixed_max)
        if len(pairs[0]):
            terms = self.terms(Pk, Vk, ctrl, pairs)
            np.minimum.at(min_h, terms.a, terms.h)
            np.minimum.at(min_h, terms.b, terms.h)
            owner, _, G, b, use = agent_constraints(terms, ctrl, A0, ax, self.a_max_m_s2, self.a_unfiltered_m_s2,
                                                    self.disturbance_m_s2)
            owner, G, b = owner[use], G[use], b[use]
            if owner.size:
                order = np.argsort(owner, kind="stable")
                owner, G, b = owner[order], G[order], b[order]
                shares = np.bincount(owner, minlength=K)
                rows = np.flatnonzero(shares)
                start = np.cumsum(shares) - shares
                col = np.arange(owner.size) - start[owner]
                slot = np.searchsorted(rows, owner)
                m = int(shares.max())
                F = len(ax)
                Gp = np.zeros((rows.size, m, F))
                bp = np.zeros((rows.size, m))
                up = np.zeros((rows.size, m), dtype=bool)
                Gp[slot, col], bp[slot, col], up[slot, col] = G, b, True
                a_s, s = solve_projection(Gp, bp, up, a0[rows], self.a_max_m_s2)
                out[rows] = a_s
                slack[rows] = s
        A = A0.copy()
        A[:, ax] = out
        change = np.sqrt(np.einsum("kf,kf->k", out - a0, out - a0))
        moved = out - a_clip
        correction = np.where(ctrl, np.sqrt(np.einsum("kf,kf->k", moved, moved)), 0.0)
        active = correction > 1e-9 * (1.0 + self.a_max_m_s2)
        return FilterResult(A=A, active=active, clipped=clipped, change=change, correction=correction, slack=slack,
                            min_h=min_h,
                            min_distance=min_d, nearest=nearest, shares=shares, unknown=~known)
