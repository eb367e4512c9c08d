"""Live distance monitor and geofence (mission NED frame, metres).

:class:`DistanceMonitor` keeps, for a set of labelled points (one group label per vehicle),
the smallest distance inside each group and between different groups, with time and pair,
the time spent below r_min per group, and which pairs are below a threshold now.
"""
from __future__ import annotations

import numpy as np


class DistanceMonitor:
    """names (K,), labels (K,) group index per point, group_names (N,)."""

    def __init__(self, names, labels, group_names):
        self.names = list(names)
        self.labels = np.asarray(labels, dtype=int)
        self.group_names = list(group_names)
        K = len(self.names)
        iu = np.triu_indices(K, 1)
        self.ia, self.ib = iu
        same = self.labels[self.ia] == self.labels[self.ib]
        self.same = same
        self.pair_group = np.where(same, self.labels[self.ia], -1)
        N = len(self.group_names)
        self.group_pairs = [np.flatnonzero(self.pair_group == k) for k in range(N)]   # pair indices per group
        self.between = np.flatnonzero(~same)                                          # pairs of different groups
        # smallest distances, in tvgf simulate's summary format {value m, a, b names, t s}
        self.min_group = [dict(value=None, a=None, b=None, t=None) for _ in range(N)]
        self.min_between = dict(value=None, a=None, b=None, t=None)
        self.time_below = np.zeros(N)
        self.time_below_between = 0.0

    def update(self, t: float, P: np.ndarray, dt: float, r_min: float, valid=None):
        """Distances of positions P (K, 3) at time t; returns (per-group mins (N,), between min,
        pairwise distances (npairs,)). ``valid`` (K,) bool masks points without data."""
        d = np.linalg.norm(P[self.ia] - P[self.ib], axis=1)
        if valid is not None:
            ok = valid[self.ia] & valid[self.ib]
            d = np.where(ok, d, np.inf)
        N = len(self.group_names)
        gmins = np.full(N, np.inf)
        for k, sel in enumerate(self.group_pairs):
            if len(sel):
                j = int(sel[np.argmin(d[sel])])
                gmins[k] = d[j]
                if np.isfinite(d[j]) and (self.min_group[k]["value"] is None or d[j] < self.min_group[k]["value"]):
                    self.min_group[k] = dict(value=float(d[j]), a=self.names[self.ia[j]], b=self.names[self.ib[j]],
                                             t=float(t))
                if d[j] < r_min:
                    self.time_below[k] += dt
        bmin = np.inf
        if len(self.between):
            j = int(self.between[np.argmin(d[self.between])])
            bmin = d[j]
            if np.isfinite(bmin) and (self.min_between["value"] is None or bmin < self.min_between["value"]):
                self.min_between = dict(value=float(bmin), a=self.names[self.ia[j]], b=self.names[self.ib[j]],
                                        t=float(t))
            if bmin < r_min:
                self.time_below_between += dt
        return gmins, bmin, d

    def pairs_below(self, d: np.ndarray, threshold: float) -> list[tuple[int, int, float]]:
        idx = np.flatnonzero(d < threshold)
        return [(int(self.ia[j]), int(self.ib[j]), float(d[j])) for j in idx]


def outside_geofence(p_ne: np.ndarray, radius: float):
    """True when the horizontal distance from the mission origin exceeds ``radius`` m; p_ne (2+,)
    for one vehicle (bool), or (K, 2+) for K vehicles ((K,) bool array)."""
    p = np.asarray(p_ne, dtype=float)
    out = np.hypot(p[..., 0], p[..., 1]) > radius
    return bool(out) if out.ndim == 0 else out
