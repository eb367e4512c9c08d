"""The human-readable ``tvgf check`` report of a :class:`gcs.preflight.check.Report`: the checks, the
design (P, K, gamma, D) and the per-group table, verdict last."""
from __future__ import annotations
import numpy as np


def _fmt_matrix(a: np.ndarray) -> str:
    a = np.atleast_2d(a)
    return "\n".join("    [" + "  ".join(f"{v:9.4f}" for v in row) + "]" for row in a)


def format_report(rep) -> str:
    """The human-readable `tvgf check` report."""
    ms = rep.mission
    lines = [f"mission {ms.name} ({ms.path}): {ms.top.M} followers in {ms.top.N} groups, "
             f"n={ms.dyn.n}, m={ms.dyn.m}, preset {ms.dyn.preset}, r_min={ms.r_min:g} m, "
             f"horizon {(ms.horizon if getattr(rep, 'horizon', None) is None else rep.horizon):g} s",
             "", f"{'check':<20} {'result':<6} detail", f"{'-' * 20} {'-' * 6} {'-' * 50}"]
    for c in rep.checks:
        lines.append(f"{c.id:<20} {'ok' if c.ok else 'FAIL':<6} {c.detail}")
    d = rep.design
    if d is not None:
        lines += ["", "design (Algorithm 1):", "  P (Riccati (9)) =", _fmt_matrix(d.P),
                  "  K = -gamma B^T P =", _fmt_matrix(d.K),
                  f"  gamma = {d.gamma:.6g}   D = diag({', '.join(f'{v:.4g}' for v in d.D[:12])}{', ...' if len(d.D) > 12 else ''})"]
    lines += ["", f"{'group':<10} {'gamma_k':>9} {'||e_k(0)||':>11} {'bound(10)':>10} {'margin':>9} "
              f"{'guar.min':>9} {'pred.min':>9}"]
    for g in rep.groups:
        def f(v):
            return "-" if v is None else ("inf" if not np.isfinite(v) else f"{v:.4g}")
        lines.append(f"{g['name']:<10} {f(g['gamma_k']):>9} {f(g['e0_norm']):>11} {f(g.get('bound_paper')):>10} "
                     f"{f(g.get('margin_paper')):>9} {f(g.get('guaranteed_min_distance')):>9} {f(g.get('min_distance_predicted')):>9}")
    lines += ["", "  bound(10), margin: the paper's Theorem 1 (a published claim, not a proof);",
              "  guar.min: smallest distance guaranteed by the Lyapunov function (14);",
              "  pred.min: smallest distance of the exact nominal trajectories (a prediction)."]
    if rep.notes:
        lines += ["", "notes:"] + [f"  - {n}" for n in rep.notes]
    lines += ["", "PREFLIGHT PASSED" if rep.ok else "PREFLIGHT FAILED: " + ", ".join(c.id for c in rep.checks if not c.ok)]
    return "\n".join(lines)
