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
