"""The human-readable ``tvgf check`` report of a :class:`gcs.preflight.check.Report`, verdict first.

Order: the verdict line (PREFLIGHT PASSED, or FAILED with the failing gating checks and, for each, the
first part of why), the mission line, the table of checks, the per-group table, the notes. With
``verbose`` also the design block (P, K, gamma, D of Algorithm 1) and the legend of the group table's
columns. ``--json`` (:meth:`Report.to_json`) carries everything, unchanged.
"""
from __future__ import annotations

import numpy as np

__all__ = ["format_report", "verdict_line"]

_WHY_CHARS = 150          # the verdict's per-check reason, cut to one terminal line


def _fmt_matrix(a: np.ndarray) -> str:
    a = np.atleast_2d(a)
    return "\n".join("    [" + "  ".join(f"{v:9.4f}" for v in row) + "]" for row in a)


def _failed(rep) -> list:
    return [c for c in rep.checks if not c.ok and getattr(c, "gating", True)]


def verdict_line(rep) -> str:
    """``PREFLIGHT PASSED (n gating checks)`` or ``PREFLIGHT FAILED: A1, feasibility_7 (2 of n gating checks)``."""
    gating = [c for c in rep.checks if getattr(c, "gating", True)]
    bad = _failed(rep)
    if not bad:
        return f"PREFLIGHT PASSED ({len(gating)} gating checks ok)"
    return f"PREFLIGHT FAILED: {', '.join(c.id for c in bad)} ({len(bad)} of {len(gating)} gating checks)"


def _short(text: str, n: int = _WHY_CHARS) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= n else text[: n - 3].rstrip() + "..."


def format_report(rep, verbose: bool = False) -> str:
    """The `tvgf check` report: the verdict first, then the details (``verbose``: the design and the legend)."""
    ms = rep.mission
    lines = [verdict_line(rep)]
    lines += [f"  {c.id}: {_short(c.detail)}" for c in _failed(rep)]
    lines += ["", f"mission {ms.name} ({ms.path}): {ms.top.M} followers in {ms.top.N} groups, "
                  f"n={ms.dyn.n}, m={ms.dyn.m}, preset {ms.dyn.preset}, r_min={ms.r_min:g} m, "
                  f"horizon {(ms.horizon if getattr(rep, 'horizon', None) is None else rep.horizon):g} s",
              "", f"{'check':<20} {'result':<6} detail", f"{'-' * 20} {'-' * 6} {'-' * 50}"]
    for c in rep.checks:
        res = ("ok" if c.ok else "FAIL") if getattr(c, "gating", True) else ("(ok)" if c.ok else "(fail)")
        lines.append(f"{c.id:<20} {res:<6} {c.detail}")
    d = rep.design
    if verbose and d is not None:
        lines += ["", "design (Algorithm 1):", "  P (Riccati (9)) =", _fmt_matrix(d.P),
                  "  K = -gamma B^T P =", _fmt_matrix(d.K),
                  f"  gamma = {d.gamma:.6g} (lambda_max(D, S), D by {d.D_method}; printed Algorithm 1 would give {d.gamma_printed:.4g})",
                  f"  D = diag({', '.join(f'{v:.4g}' for v in d.D[:12])}{', ...' if len(d.D) > 12 else ''})"]
    lines += ["", f"{'group':<10} {'gamma_k':>9} {'||e_k(0)||':>11} {'bound(10)':>10} {'margin':>9} "
              f"{'radius':>8} {'guar.min':>9} {'pred.min':>9} {'samp.min':>9}"]
    width = max([10] + [len(g["name"]) for g in rep.groups])
    lines[-1] = f"{'group':<{width}}" + lines[-1][10:]
    for g in rep.groups:
        def f(v):
            return "-" if v is None else ("inf" if not np.isfinite(v) else f"{v:.4g}")
        lines.append(f"{g['name']:<{width}} {f(g['gamma_k']):>9} {f(g['e0_norm']):>11} {f(g.get('bound_paper')):>10} "
                     f"{f(g.get('margin_paper')):>9} {f(g.get('tolerable_radius')):>8} {f(g.get('guaranteed_min_distance')):>9} "
                     f"{f(g.get('min_distance_predicted')):>9} {f(g.get('min_distance_sampled')):>9}")
    sl = getattr(rep, "sampled", None)
    if verbose:
        lines += ["", "  gamma_k: certified lower bound of the formation's own separation (A2);",
                  "  bound(10), margin: the paper's Theorem 1 (a published claim, false in general; reported, not gating);",
                  "  radius: largest ||e_U(0)|| (the group's and its upstream groups' initial errors) still guaranteed;",
                  "  guar.min: distance guaranteed for all t >= 0 (exact-norm or level-set certificate, nominal loop);",
                  f"  pred.min: certified minimum of the exact nominal trajectories (must exceed r_min + {getattr(rep, 'margin_m', 0.0):.3g});",
                  "  samp.min: the same for the sampled loop at the flight rate with the measurement delay"
                  + ("" if not sl else f" ({sl['rate_hz']:g} Hz, delay {sl['delay_s']:.3g} s, spectral radius {sl['spectral_radius']:.4g})") + "."]
    if rep.notes:
        lines += ["", "notes:"] + [f"  - {n}" for n in rep.notes]
    if not verbose:
        lines += ["", "(--verbose: the design P, K, gamma, D and what the group columns mean; --json: everything)"]
    return "\n".join(lines)
