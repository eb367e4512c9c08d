"""Smallest distance between sampled point trajectories: the kernel of Assumptions 1-2 and
of every predicted minimum distance.

Given positions P (T, K, d) sampled at T times (metres, any common frame), find the exact
minimum over all samples of ||P[t, i] - P[t, j]|| over a set of pairs (i, j): all pairs
inside one index set (a group, Assumption 2), or all pairs between two sets (two groups,
Assumption 1). The answer is the same as the brute force over T x pairs, but most of the
brute force is skipped with a bound that cannot miss the minimum:

* distances are first computed at every ``stride``-th sample (the coarse grid);
* between two coarse samples c0 < c1 the pair's distance can change per step by at most
  s_i + s_j, where s_i is the largest single-step displacement of point i in that window
  (triangle inequality), so every sample of the window is at least
  ``(d(c0) + d(c1) - (c1 - c0) (s_i + s_j)) / 2``;
* only (window, pair) candidates whose bound is below the best distance found so far are
  evaluated sample by sample, in increasing order of their bound.

Rigid or slowly deforming formations (the usual case) leave a handful of candidates per
window. The minimum is over the samples: what happens between samples is the caller's
business (:func:`gcs.certificate.predict` refines it with exact derivatives).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Closest", "Samples", "closest_pair", "closest_within", "closest_between_labels"]

STRIDE = 8                 # samples per coarse window
BRUTE_MAX = 200_000        # T x pairs below which the brute force is cheaper than the bound
CHUNK = 2_000_000          # elements per temporary array (memory bound)


@dataclass(frozen=True)
class Closest:
    """Smallest distance ``value`` (metres) between points ``i`` and ``j`` (indices into K)
    at sample ``q`` (index into T). ``value`` is inf (and i = j = q = -1) if there is no pair."""

    value: float
    i: int
    j: int
    q: int


NONE = Closest(np.inf, -1, -1, -1)


def _d2(P: np.ndarray, tq: np.ndarray, pi: np.ndarray, pj: np.ndarray) -> np.ndarray:
    """Squared distances ||P[tq, pi] - P[tq, pj]||^2 by differences (exact for close points);
    tq broadcasts against pi/pj."""
    out = None
    for c in range(P.shape[2]):
        Pc = P[..., c]
        dc = Pc[tq, pi] - Pc[tq, pj]
        out = dc * dc if out is None else out + dc * dc
    return out


def _block_d2(Pa: np.ndarray, Pb: np.ndarray) -> np.ndarray:
    """(S, ra, d), (S, nb, d) -> (S, ra, nb) squared distances, by differences."""
    out = None
    for c in range(Pa.shape[2]):
        dc = Pa[:, :, None, c] - Pb[:, None, :, c]
        out = dc * dc if out is None else out + dc * dc
    return out


def _blocks(na: int, nb: int, samples: int):
    """Row blocks of ia so that one (samples, rows, nb) temporary stays under CHUNK elements."""
    rows = max(1, CHUNK // max(1, samples * nb))
    for r0 in range(0, na, rows):
        yield r0, min(na, r0 + rows)


def _norm_last(X: np.ndarray) -> np.ndarray:
    """||X[..., :]|| over a short last axis (component loop: faster than linalg.norm there)."""
    out = X[..., 0] * X[..., 0]
    for c in range(1, X.shape[-1]):
        out = out + X[..., c] * X[..., c]
    return np.sqrt(out)


class Samples:
    """One sampled trajectory prepared for many searches: P (T, K, d), the coarse sample
    indices ``sel`` (every ``stride``-th and the last), P at those samples, and the largest
    one-step displacement of every point in every coarse window, ``smax`` (W, K)."""

    def __init__(self, P: np.ndarray, stride: int = STRIDE):
        self.P = np.asarray(P, dtype=float)
        T = self.P.shape[0]
        self.stride = stride
        self.sel = np.unique(np.r_[np.arange(0, T, stride), T - 1]) if T else np.zeros(0, int)
        self.Psel = self.P[self.sel]
        self.m = np.diff(self.sel)
        self.smax = (np.maximum.reduceat(_norm_last(np.diff(self.P, axis=0)), self.sel[:-1], axis=0)
                     if T > 1 else np.zeros((0, self.P.shape[1])))


def closest_pair(P, ia, ib=None, below: float = np.inf, stride: int = STRIDE) -> Closest:
    """Exact min over samples t and pairs of ||P[t, i] - P[t, j]||.

    P (T, K, d) or a prepared :class:`Samples`; ia (n_a,) point indices; ib (n_b,) or None.
    With ib None the pairs are i < j inside ia, otherwise every (i in ia, j in ib). Only
    values strictly below ``below`` are of interest: if none is, ``Closest(inf, -1, -1, -1)``
    is returned (lets a caller chain searches with the best found so far).
    """
    S = P if isinstance(P, Samples) else None
    P = S.P if S is not None else np.asarray(P, dtype=float)
    ia = np.asarray(ia, dtype=int)
    same = ib is None
    ib = ia if same else np.asarray(ib, dtype=int)
    na, nb = len(ia), len(ib)
    npairs = na * (na - 1) // 2 if same else na * nb
    T = P.shape[0]
    if S is not None:
        stride = S.stride
    if npairs == 0 or T == 0:
        return NONE
    brute = T * npairs <= BRUTE_MAX or T <= 2 * stride
    if brute:
        sel, Pa_s, Pb_s = np.arange(T), P[:, ia], P[:, ib]
    else:
        S = S if S is not None else Samples(P, stride)
        sel, m = S.sel, S.m
        Pa_s, Pb_s = S.Psel[:, ia], S.Psel[:, ib]                        # (S, na, d), (S, nb, d)
        sa, sb = S.smax[:, ia], S.smax[:, ib]                            # (W, na), (W, nb)
        inner = np.arange(1, stride)                                     # samples strictly inside a window
        batch = max(1, CHUNK // stride)
    best = NONE
    for r0, r1 in _blocks(na, nb, len(sel)):
        d = np.sqrt(_block_d2(Pa_s[:, r0:r1], Pb_s))                    # (S, rows, nb)
        if same:                                                         # pairs i < j only
            d += np.where(np.arange(r0, r1)[:, None] < np.arange(nb)[None, :], 0.0, np.inf)
        k = int(np.argmin(d))
        w, a, b = np.unravel_index(k, d.shape)
        if d[w, a, b] < min(best.value, below):
            best = Closest(float(d[w, a, b]), int(ia[r0 + a]), int(ib[b]), int(sel[w]))
        if brute:
            continue
        lb = d[:-1] + d[1:]
        lb -= m[:, None, None] * (sa[:, r0:r1, None] + sb[:, None, :])
        lb *= 0.5                                                        # window lower bounds (W, rows, nb)
        cw, ca, cb = np.nonzero(lb < min(best.value, below))
        if len(cw) == 0:
            continue
        clb = lb[cw, ca, cb]
        order = np.argsort(clb, kind="stable")
        cw, clb = cw[order], clb[order]
        ci, cj = ia[r0 + ca[order]], ib[cb[order]]
        for k0 in range(0, len(cw), batch):
            lim = min(best.value, below)
            if clb[k0] >= lim:
                break                                                    # sorted: no later candidate can win
            w, pi, pj = cw[k0:k0 + batch], ci[k0:k0 + batch], cj[k0:k0 + batch]
            tq = sel[w][:, None] + inner[None, :]                        # (b, stride-1)
            # a shorter last window: pad with its left end, whose (coarse) distance cannot win
            tq = np.where(tq < sel[w + 1][:, None], tq, sel[w][:, None])
            d2 = _d2(P, tq, pi[:, None], pj[:, None])
            k = int(np.argmin(d2))
            r, c = divmod(k, d2.shape[1])
            v = float(np.sqrt(d2[r, c]))
            if v < lim:
                best = Closest(v, int(pi[r]), int(pj[r]), int(tq[r, c]))
    return best


def closest_within(P, index_sets, stride: int = STRIDE) -> list[Closest]:
    """:func:`closest_pair` inside each index set (e.g. each group), sharing one preparation."""
    S = P if isinstance(P, Samples) else Samples(P, stride)
    return [closest_pair(S, ix) for ix in index_sets]


def closest_between_labels(P, labels, stride: int = STRIDE) -> Closest:
    """Exact min over samples of the distance between points of different labels; P (T, K, d).

    Each label's points at sample t lie in a ball (centre = mean, radius rho), so
    ||c_a - c_b|| - rho_a - rho_b bounds the label pair from below; pairs are searched in
    increasing order of that bound with the best distance so far, so well separated
    groups cost nothing.
    """
    S = P if isinstance(P, Samples) else Samples(P, stride)
    P = S.P
    labels = np.asarray(labels)
    labs, inv = np.unique(labels, return_inverse=True)
    if len(labs) < 2 or P.shape[0] == 0:
        return NONE
    idx = [np.flatnonzero(inv == q) for q in range(len(labs))]
    G = len(labs)
    onehot = np.zeros((P.shape[1], G))
    onehot[np.arange(P.shape[1]), inv] = 1.0 / np.bincount(inv)[inv]
    C = np.einsum("tkd,kg->tgd", P, onehot, optimize=True)                        # (T, G, d) centres
    r = _norm_last(P - C[:, inv])                                                  # (T, K)
    rho = np.stack([r[:, ix].max(axis=1) for ix in idx], axis=1)                   # (T, G)
    ga, gb = np.triu_indices(G, 1)
    lb = np.empty(len(ga))
    step = max(1, CHUNK // max(1, P.shape[0]))
    for p0 in range(0, len(ga), step):
        a, b = ga[p0:p0 + step], gb[p0:p0 + step]
        lb[p0:p0 + step] = (_norm_last(C[:, a] - C[:, b]) - rho[:, a] - rho[:, b]).min(axis=0)
    best = NONE
    for p in np.argsort(lb, kind="stable"):
        if lb[p] >= best.value:
            break
        r_ = closest_pair(S, idx[ga[p]], idx[gb[p]], below=best.value)
        if r_.value < best.value:
            best = r_
    return best


# ============================================================================ certified minima
#
# Between two samples anything can happen to a sampled trajectory; a *certified* minimum needs
# what the trajectory does there. A :class:`Track` gives, on windows [t_q, t_q+1] between knots,
# the exact positions at the knots, the exact velocities at both ends of each window, a sound
# bound on every point's acceleration inside the window, and a way to evaluate positions and
# velocities exactly at interior times. For a pair (i, j), with p = p_i - p_j, v = p', a = p'',
# on the half window next to each end (h = width / 2, alpha >= sup ||a_i - a_j|| there, Track.pair_acc):
#
#     ||p(t_q + s)|| >= min_{0 <= s <= h} ||p(t_q) + s v(t_q)|| - alpha h^2 / 2      (Taylor)
#
# and the same from the right end with -v(t_q+1). The minimum over s is the distance from 0 to a
# segment (exact). Branch and bound: windows whose bound is below (best attained distance - tol)
# are bisected (the acceleration bound of a window holds in its halves), every other window is
# discarded with its bound, so the result is an interval [lower, upper] with upper - lower <= tol
# (or a window narrower than MIN_WIDTH_S that still straddles, kept with its bound). No sample
# cap: the knots are the caller's, the refinement goes as deep as the bound needs.

CERT_RTOL = 1e-3          # certified minima are resolved to 0.1 % of their value ...
CERT_ATOL = 1e-6          # ... or 1e-6 (units of the distance), whichever is larger
MIN_WIDTH_S = 1e-10       # windows are not bisected below this width (s)
MAX_LEVELS = 60


@dataclass
class Track:
    """Piecewise-smooth trajectories of K points for certified minima.

    knots (W+1,) s, increasing; P (W+1, K, d) exact positions at the knots; V0, V1 (W, K, d) exact
    velocities and A0, A1 (W, K, d) exact accelerations at the left / right end of each window (one-sided
    derivatives: they differ where an input switches at a knot); jerk (W, K) a sound bound on
    sup ||d^3 p_i / dt^3|| over each window (inf allowed); evaluate(times (Q,), window (Q,)) -> (P (Q, K, d),
    V (Q, K, d)) exact at interior times of the given windows (the trajectory is smooth there); results
    are cached by (window, time), so searches of several pair sets share them.

    A pair's relative acceleration on a window is bounded by max(||a_ij(t0)||, ||a_ij(t1)||) +
    width/2 (J_i + J_j): exact at the ends plus the jerk, so for rigid motions (large but equal
    accelerations) the pair bound stays small.
    """

    knots: np.ndarray
    P: np.ndarray
    V0: np.ndarray
    V1: np.ndarray
    A0: np.ndarray
    A1: np.ndarray
    jerk: np.ndarray
    evaluate: object
    smooth: bool = True             # C^3 across knots (no input switches): blocks of windows are Taylor-bounded too

    def __post_init__(self):
        self._cache: dict = {}
        self._speed = None
        self._blocks: dict = {}

    def block_jerk(self, stride: int) -> np.ndarray:
        """(B, K): the jerk bound's maximum over each block of ``stride`` windows (computed once per stride)."""
        key = ("jerk", stride)
        if key not in self._blocks:
            W = len(self.knots) - 1
            self._blocks[key] = np.maximum.reduceat(self.jerk, np.arange(0, W, stride), axis=0)
        return self._blocks[key]

    def block_speed(self, stride: int) -> np.ndarray:
        """(B, K): the speed bound's maximum over each block of ``stride`` windows (computed once per stride)."""
        if stride not in self._blocks:
            W = len(self.knots) - 1
            self._blocks[stride] = np.maximum.reduceat(self.speed_bound(), np.arange(0, W, stride), axis=0)
        return self._blocks[stride]

    @property
    def acc(self) -> np.ndarray:
        """(W, K): sup ||p_i''|| over each window."""
        w = np.diff(self.knots)[:, None]
        return np.maximum(_norm_last(self.A0), _norm_last(self.A1)) + 0.5 * w * self.jerk

    def speed_bound(self) -> np.ndarray:
        """(W, K): sup ||p_i'|| over each window <= max(|v(start)|, |v(end)|) + width/2 * acc (computed once)."""
        if self._speed is None:
            w = np.diff(self.knots)[:, None]
            self._speed = np.maximum(_norm_last(self.V0), _norm_last(self.V1)) + 0.5 * w * self.acc
        return self._speed

    def pair_acc(self, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """sup ||p_a'' - p_b''|| over windows q, (Q,)."""
        w = self.knots[q + 1] - self.knots[q]
        end = np.maximum(_norm_last(self.A0[q, a] - self.A0[q, b]), _norm_last(self.A1[q, a] - self.A1[q, b]))
        return end + 0.5 * w * (self.jerk[q, a] + self.jerk[q, b])

    def at(self, ts: np.ndarray, win: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """evaluate() with the cache: (P (Q, K, d), V (Q, K, d))."""
        keys = list(zip(win.tolist(), ts.tolist()))
        todo = [i for i, k in enumerate(keys) if k not in self._cache]
        if todo:
            Pn, Vn = self.evaluate(ts[todo], win[todo])
            for r, i in enumerate(todo):
                self._cache[keys[i]] = (Pn[r], Vn[r])
        got = [self._cache[k] for k in keys]
        return np.stack([g[0] for g in got]), np.stack([g[1] for g in got])


@dataclass(frozen=True)
class CertifiedMin:
    """A certified minimum over time of the distances of a set of pairs: the true minimum lies in
    [lower, upper]; ``upper`` is attained by points ``i``, ``j`` at time ``t`` (s). ``bisections``
    counts the windows that were split. inf/-1 when there is no pair."""

    lower: float
    upper: float
    i: int
    j: int
    t: float
    bisections: int = 0


NO_PAIR = CertifiedMin(np.inf, np.inf, -1, -1, float("nan"), 0)


def _seg_min(p: np.ndarray, v: np.ndarray, h: np.ndarray) -> np.ndarray:
    """min over s in [0, h] of ||p + s v||; p, v (Q, d), h (Q,)."""
    vv = np.einsum("qd,qd->q", v, v)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(vv > 0, -np.einsum("qd,qd->q", p, v) / vv, 0.0)
    s = np.clip(s, 0.0, h)
    return _norm_last(p + s[:, None] * v)


def _taylor_lb(pa, va, pb, vb, alpha, width):
    """Lower bound of ||p|| over a window from both ends (see above); arrays over candidates."""
    h = 0.5 * width
    lb = np.minimum(_seg_min(pa, va, h), _seg_min(pb, -vb, h)) - 0.5 * alpha * h * h
    return np.where(np.isfinite(lb), lb, -np.inf)


def _tol(ub: float) -> float:
    return max(CERT_ATOL, CERT_RTOL * abs(ub)) if np.isfinite(ub) else np.inf


def certified_min_pairs(track: Track, pi: np.ndarray, pj: np.ndarray, stride: int = STRIDE,
                        below: float = np.inf) -> CertifiedMin:
    """Certified minimum over the track's time span of ||p_i(t) - p_j(t)|| over the pairs (pi[r], pj[r]).

    ``below``: an upper bound already known elsewhere (e.g. another group pair): windows whose bound
    is above it are not refined. Returns :class:`CertifiedMin` (lower <= true min <= upper)."""
    pi, pj = np.asarray(pi, dtype=int), np.asarray(pj, dtype=int)
    if len(pi) == 0:
        return NO_PAIR
    kn, P = track.knots, track.P
    W = len(kn) - 1
    starts = np.arange(0, W, stride) if W else np.zeros(0, int)
    ends = np.minimum(starts + stride, W)
    coarse = np.r_[starts, W] if W else np.array([0])
    Dc = _norm_last(P[coarse][:, pi] - P[coarse][:, pj])                 # distances at the block ends (B+1, Np)
    k = int(np.argmin(Dc))
    q_best, r_best = divmod(k, Dc.shape[1])
    ub, t_ub = float(Dc[q_best, r_best]), float(kn[coarse[q_best]])
    best_pair = (int(pi[r_best]), int(pj[r_best]))
    if W == 0:
        return CertifiedMin(ub, ub, *best_pair, t_ub)
    floor = np.inf
    lim = lambda: min(ub, below) - _tol(min(ub, below))                   # noqa: E731
    # coarse blocks of `stride` windows: d(t) >= (d(c0) + d(c1) - width (S_i + S_j)) / 2
    Sb = track.block_speed(stride)                                        # (B, K)
    wb = (kn[ends] - kn[starts])[:, None]
    lbc = 0.5 * (Dc[:-1] + Dc[1:] - wb * (Sb[:, pi] + Sb[:, pj]))       # (B, Np)
    lbc = np.where(np.isfinite(lbc), lbc, -np.inf)
    cb, cp = np.nonzero(lbc < lim())
    # the exact distances at the knots inside the candidate blocks can lower ub before anything is pruned
    if len(cb):
        inner = starts[cb][:, None] + np.arange(1, stride)[None, :]
        inner = np.where(inner < ends[cb][:, None], inner, starts[cb][:, None])
        Di = _norm_last(P[inner, pi[cp][:, None]] - P[inner, pj[cp][:, None]])
        kk = int(np.argmin(Di))
        if Di.flat[kk] < ub:
            rr, cc = divmod(kk, Di.shape[1])
            ub, t_ub, best_pair = float(Di.flat[kk]), float(kn[inner[rr, cc]]), (int(pi[cp[rr]]), int(pj[cp[rr]]))
    pruned = lbc >= lim()
    if pruned.any():
        floor = min(floor, float(lbc[pruned].min()))
    keep_c = ~pruned[cb, cp]
    cb, cp = cb[keep_c], cp[keep_c]
    if track.smooth and len(cb):
        # a smooth track: the Taylor bound over the whole block (from its two ends), before its windows
        c0, c1 = starts[cb], ends[cb]
        a, b = pi[cp], pj[cp]
        Jb = track.block_jerk(stride)
        width = kn[c1] - kn[c0]
        alpha = (np.maximum(_norm_last(track.A0[c0, a] - track.A0[c0, b]), _norm_last(track.A1[c1 - 1, a] - track.A1[c1 - 1, b]))
                 + 0.5 * width * (Jb[cb, a] + Jb[cb, b]))
        lb2 = _taylor_lb(P[c0, a] - P[c0, b], track.V0[c0, a] - track.V0[c0, b], P[c1, a] - P[c1, b],
                         track.V1[c1 - 1, a] - track.V1[c1 - 1, b], alpha, width)
        done = lb2 >= lim()
        if done.any():
            floor = min(floor, float(lb2[done].min()))
        cb, cp = cb[~done], cp[~done]
    # fine windows of the candidate blocks: the Taylor bound from both ends
    reps = ends[cb] - starts[cb]
    q = np.repeat(starts[cb], reps) + (np.arange(reps.sum()) - np.repeat(np.cumsum(reps) - reps, reps))
    r = np.repeat(cp, reps)
    a, b = pi[r], pj[r]
    lo_t, hi_t = kn[q], kn[q + 1]
    pa, pb = P[q, a] - P[q, b], P[q + 1, a] - P[q + 1, b]
    va, vb = track.V0[q, a] - track.V0[q, b], track.V1[q, a] - track.V1[q, b]
    alpha = track.pair_acc(q, a, b)
    bisections = 0
    for level in range(MAX_LEVELS + 1):
        if len(q) == 0:
            break
        lb = _taylor_lb(pa, va, pb, vb, alpha, hi_t - lo_t)
        keep = lb < lim()
        if not keep.all():
            floor = min(floor, float(lb[~keep].min()))
        if not keep.any():
            q = q[:0]
            break
        q, r, a, b, lo_t, hi_t, pa, pb, va, vb, alpha, lb = (x[keep] for x in (q, r, a, b, lo_t, hi_t, pa, pb, va, vb, alpha, lb))
        narrow = (hi_t - lo_t) < MIN_WIDTH_S
        if level == MAX_LEVELS or track.evaluate is None or narrow.all():
            break
        # bisect: exact positions and velocities at the midpoints
        tm = 0.5 * (lo_t + hi_t)
        key, inv = np.unique(np.stack([q, tm]), axis=1, return_inverse=True)
        Pm, Vm = track.at(key[1], key[0].astype(int))
        inv = inv.reshape(-1)
        pm, vm = Pm[inv, a] - Pm[inv, b], Vm[inv, a] - Vm[inv, b]
        dm = _norm_last(pm)
        kk = int(np.argmin(dm))
        if dm[kk] < ub:
            ub, t_ub, best_pair = float(dm[kk]), float(tm[kk]), (int(a[kk]), int(b[kk]))
        bisections += len(q)
        # children: [lo, mid] and [mid, hi]
        q, r, a, b, alpha = (np.concatenate([x, x]) for x in (q, r, a, b, alpha))
        lo_t, hi_t = np.concatenate([lo_t, tm]), np.concatenate([tm, hi_t])
        pa, pb = np.concatenate([pa, pm]), np.concatenate([pm, pb])
        va, vb = np.concatenate([va, vm]), np.concatenate([vm, vb])
    if len(q):
        floor = min(floor, float(_taylor_lb(pa, va, pb, vb, alpha, hi_t - lo_t).min()))
    return CertifiedMin(max(0.0, min(floor, ub)) if np.isfinite(min(floor, ub)) else min(floor, ub),
                        ub, *best_pair, t_ub, bisections)


def _all_pairs(ix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a, b = np.triu_indices(len(ix), 1)
    return ix[a], ix[b]


def certified_min_within(track: Track, index_sets) -> list[CertifiedMin]:
    """Certified minimum of the pair distances inside each index set (e.g. each group): one
    :class:`CertifiedMin` per set (NO_PAIR for a set of fewer than two points)."""
    out = []
    for ix in index_sets:
        ix = np.asarray(ix, dtype=int)
        out.append(certified_min_pairs(track, *_all_pairs(ix)) if len(ix) > 1 else NO_PAIR)
    return out


def certified_min_between(track: Track, labels) -> CertifiedMin:
    """Certified minimum of the distances between points of different labels (e.g. groups).

    Label pairs are pruned soundly: at each knot every label's points lie in a ball (centre = mean,
    radius rho), and inside a window a point moves at most width/2 * (speed bound) from the nearest
    knot, so ||c_a - c_b|| - rho_a - rho_b - width/2 (S_a + S_b) (S_g: the largest speed bound of the
    label's points) bounds every pair of the two labels there. Label pairs are searched in increasing
    order of that bound against the best distance found so far."""
    labels = np.asarray(labels)
    labs, inv = np.unique(labels, return_inverse=True)
    P, kn = track.P, track.knots
    if len(labs) < 2 or len(kn) < 1:
        return NO_PAIR
    G = len(labs)
    idx = [np.flatnonzero(inv == g) for g in range(G)]
    onehot = np.zeros((P.shape[1], G))
    onehot[np.arange(P.shape[1]), inv] = 1.0 / np.bincount(inv)[inv]
    C = np.einsum("tkd,kg->tgd", P, onehot, optimize=True)                # (W+1, G, d)
    rho = np.stack([_norm_last(P[:, ix] - C[:, g][:, None]).max(axis=1) for g, ix in enumerate(idx)], axis=1)
    if len(kn) > 1:
        S = track.speed_bound()
        Sg = np.stack([S[:, ix].max(axis=1) for ix in idx], axis=1)      # (W, G)
        half = 0.5 * np.diff(kn)[:, None]
    ga, gb = np.triu_indices(G, 1)
    lb = np.empty(len(ga))
    for p0 in range(0, len(ga), 256):
        a, b = ga[p0:p0 + 256], gb[p0:p0 + 256]
        at_knots = _norm_last(C[:, a] - C[:, b]) - rho[:, a] - rho[:, b]             # (W+1, g)
        if len(kn) > 1:
            win = np.minimum(at_knots[:-1], at_knots[1:]) - half * (Sg[:, a] + Sg[:, b])
            lb[p0:p0 + 256] = np.minimum(at_knots.min(axis=0), win.min(axis=0))
        else:
            lb[p0:p0 + 256] = at_knots.min(axis=0)
    lb = np.where(np.isfinite(lb), lb, -np.inf)
    best = NO_PAIR
    floor = np.inf
    bis = 0
    for p in np.argsort(lb, kind="stable"):
        if lb[p] >= best.upper - _tol(best.upper):
            floor = min(floor, float(lb[p]))
            break
        ia, ib = idx[ga[p]], idx[gb[p]]
        aa, bb = np.repeat(ia, len(ib)), np.tile(ib, len(ia))
        c = certified_min_pairs(track, aa, bb, below=best.upper)
        bis += c.bisections
        floor = min(floor, c.lower)
        if c.upper < best.upper:
            best = c
    if best is NO_PAIR:
        return CertifiedMin(float(lb.min()), np.inf, -1, -1, float("nan"), 0)
    return CertifiedMin(min(floor, best.upper), best.upper, best.i, best.j, best.t, bis)
