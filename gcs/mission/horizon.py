"""The last layer of mission validation: the formulas and the leaders over the horizon.

A formula that parses can still be unusable on [0, horizon]: ``log(t)``, ``1/t`` and ``t**0.5`` (its
derivative) at t = 0, ``sqrt(t - 1)`` before t = 1, ``tan(t)`` at its poles, ``exp(exp(exp(t)))`` or
``2**t**100`` past a few seconds. The checks would meet NaN or inf deep inside a certificate (a
traceback, or a wrong "ok"). :func:`check_horizon` finds them first and names the follower's field and
the time:

* on the knots of the check grid (the same knots as :func:`gcs.preflight.check.check_times`): h_i,
  dh_i/dt and d2h_i/dt2 finite and at most MAX_TRAJECTORY, and the leaders' x_0k(t) = expm(A t) x_0k(0)
  too (an unstable A over a long horizon overflows);
* between the knots: sound interval enclosures of h_i and dh_i/dt on every window
  (:meth:`gcs.core.formation.Formation.derivative_bound`) finite, so a pole between two knots
  (``1/(t - 10)``) is found too. An enclosure is never too small, so a finite one proves the formula
  bounded there; an infinite one means singular or discontinuous (``sign(t - 5)`` in h_i).

:func:`formula_cost` sums the sizes of the exact derivatives the checks need (up to order 3 of every h_i
component), each bounded by :data:`gcs.core.expr.MAX_DERIVATIVE_NODES` before SymPy builds it.
"""
from __future__ import annotations

import numpy as np

from gcs.core.dynamics import leader_states
from gcs.core.formation import AgentFormation
from gcs.errors import MissionError
from gcs.mission.limits import MAX_HORIZON_S, MAX_TRAJECTORY

__all__ = ["check_horizon", "check_knots", "formula_cost", "CHECK_ORDER"]

#: the checks use h_i and its derivatives up to this order (dh/dt in (8), d2h/dt2 in the certified minima,
#: the jerk bound of order 3 on their windows)
CHECK_ORDER = 3
_SPLIT = 8                        # parts per level of the depth-first search for a problem (see _scan)
_WHAT = ("h", "dh/dt", "d2h/dt2")


def check_knots(horizon_s: float, max_step_s: float = 0.06, min_samples: int = 201, max_samples: int = 2001) -> np.ndarray:
    """The knots of the check grid: the same as :func:`gcs.preflight.check.check_times` (which this layer
    may not import)."""
    k = int(np.clip(np.ceil(horizon_s / max_step_s) + 1, min_samples, max_samples))
    return np.linspace(0.0, horizon_s, k)


def formula_cost(af: AgentFormation, seen: set) -> int:
    """Nodes of the exact derivatives of follower af's formulas up to CHECK_ORDER not already in ``seen``
    (templates shared between followers count once); raises FormulaError when one is too large."""
    cost = 0
    for f in af.h:
        for term in f.terms:
            for k in range(CHECK_ORDER + 1):
                key = (id(term.template), term.order + k)
                if key not in seen:
                    seen.add(key)
                    cost += term.template.derivative_size(term.order + k)
    return cost


def _field(ms, i: int) -> str:
    fields = getattr(ms, "formation_fields", ())
    return fields[i] if i < len(fields) else f"groups[{int(ms.top.group_of[i])}].followers"


def _first_bad(arr: np.ndarray, limit: float | None):
    """Index (t, i, c) of the first non-finite entry (or above ``limit``) of (T, M, n), or None."""
    bad = ~np.isfinite(arr)
    if limit is not None:
        with np.errstate(invalid="ignore"):
            bad |= np.abs(arr) > limit
    if not bad.any():
        return None
    return np.unravel_index(int(np.flatnonzero(bad.reshape(-1))[0]), arr.shape)


def check_horizon(ms, horizon_s: float, field: str = "horizon") -> None:
    """Refuse (MissionError, one line) a mission whose formulas or leaders are not finite and bounded on
    [0, horizon_s]; ``field`` names where the horizon came from (``horizon``, ``--horizon``, ``--duration``)."""
    p = ms.path
    if not (np.isfinite(horizon_s) and 0 < horizon_s <= MAX_HORIZON_S):
        raise MissionError(p, field, f"expected a horizon in (0, {MAX_HORIZON_S:g}] s (the limit), got {horizon_s:g}")
    times = check_knots(float(horizon_s))
    names = ms.dyn.state_names
    with np.errstate(all="ignore"):
        XL = leader_states(ms.dyn.A, ms.x0_leaders, times)
        bad = _first_bad(XL, MAX_TRAJECTORY)
        if bad is not None:
            q, k, c = bad
            raise MissionError(p, f"groups[{k}].leader.x0", f"the reference x_0k(t) = expm(A t) x_0k(0) of leader "
                               f"{ms.leader_names[k]} ({names[c]}) is {_describe(XL[q, k, c])} at t = {times[q]:.4g} s "
                               f"(unstable leader dynamics); it must stay at most {MAX_TRAJECTORY:g} on "
                               f"[0, {horizon_s:g}] s: shorten the horizon")
        for order in range(len(_WHAT)):
            found = _scan(ms.formation, times, order, 0, len(times) - 1)
            if found is not None:
                q, i, c, msg = found
                raise MissionError(p, _field(ms, i), f"{_WHAT[order]} of {ms.top.follower_names[i]} ({names[c]}) is "
                                   f"{msg}; the formulas must be finite and at most {MAX_TRAJECTORY:g} on "
                                   f"[0, {horizon_s:g}] s")


def _scan(form, tt: np.ndarray, order: int, a: int, z: int):
    """The first problem of the order-th derivative of h on the knots tt[a..z], as (q, i, c, message), or None.

    Depth first over the time range split in _SPLIT parts: one sound enclosure per part for all followers
    at once (:meth:`Formation.derivative_bound`); a part whose enclosure is finite and within the limit is
    proven fine; another is split again, down to single knot windows. There the values at the two knots
    say what it is (NaN, infinite, too large); a window whose values are fine but whose enclosure is not
    finite holds a pole or a jump between its knots. A smooth formation costs a handful of enclosures."""
    edges = np.unique(np.linspace(a, z, min(_SPLIT, z - a) + 1).round().astype(int))
    lo, hi = edges[:-1], edges[1:]
    bound = form.derivative_bound(tt[lo], tt[hi], order)             # (parts, M, n)
    ok = np.isfinite(bound) & (bound <= MAX_TRAJECTORY)
    for w in np.flatnonzero(~ok.all(axis=(1, 2))):
        a_w, z_w = int(lo[w]), int(hi[w])
        if z_w - a_w > 1:
            found = _scan(form, tt, order, a_w, z_w)
            if found is not None:
                return found
            continue
        fn = (form.h, form.hdot, form.hddot)[order]
        ends = fn(tt[[a_w, z_w]])                                     # (2, M, n)
        for e in (0, 1):
            bad = _first_bad(ends[e][None], MAX_TRAJECTORY)
            if bad is not None:
                _, i, c = bad
                return a_w + e, int(i), int(c), f"{_describe(ends[e][i, c])} at t = {tt[a_w + e]:.4g} s"
        bad = _first_bad(bound[w][None], None)
        if bad is not None:
            _, i, c = bad
            return a_w, int(i), int(c), (f"unbounded (singular or discontinuous) between t = {tt[a_w]:.4g} and "
                                         f"{tt[z_w]:.4g} s")
        # finite but above the limit on a window whose end values are within it: a loose enclosure
    return None


def _describe(v: float) -> str:
    if np.isnan(v):
        return "NaN (undefined)"
    if not np.isfinite(v):
        return "infinite"
    return f"{v:.3g}, above the limit"
