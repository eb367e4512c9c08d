"""The preflight: Assumptions 1-6, Algorithm 1 and Theorem 1 for a mission (``tvgf check``).

:func:`run_check` is pure (arrays in, a :class:`Report` out); ``tvgf fly`` calls it with
the measured initial states. Check ids: A1..A6, pinning, feasibility_7, hurwitz,
collision_paper, collision_rigorous, collision_predicted.

Which figure is what (all three are checks; ``ok`` needs every check):
* ``collision_paper``: Theorem 1's sufficient condition (10) exactly as printed. It is kept
  because users follow the paper, but it is not a valid guarantee (see gcs.core.certificate).
* ``collision_rigorous``: the guarantee that follows from the Lyapunov function (14).
* ``collision_predicted``: the exact nominal trajectories over the horizon (a prediction).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gcs.core.certificate import (GroupBound, Prediction, formation_separation, leader_states,
                          paper_bound, predict, reference_separation, rigorous_bound)
from gcs.core.design import Design, design
from gcs.core.dynamics import input_transform, uncontrollable_unstable_modes
from gcs.core.formation import residual_7
from gcs.mission.loader import Mission
from gcs.core.topology import Check, check_A4, check_A5, check_A6, check_pinning, lemma3_residual

__all__ = ["Report", "run_check", "time_grid"]

FEASIBILITY_TOL = 1e-8


def time_grid(horizon: float, max_step: float = 0.05, min_samples: int = 201, max_samples: int = 2001) -> np.ndarray:
    """Uniform sample times over [0, horizon] (s) for the time-dependent checks."""
    k = int(np.clip(np.ceil(horizon / max_step) + 1, min_samples, max_samples))
    return np.linspace(0.0, horizon, k)


@dataclass
class Report:
    """Everything ``tvgf check`` prints. ``ok`` is True when every check passed."""

    mission: Mission
    checks: list[Check]
    design: Design | None
    groups: list[dict]
    prediction: Prediction | None
    notes: list[str] = field(default_factory=list)
    horizon: float | None = None      # s actually used by the time-dependent checks (None: the mission's)

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self.checks)

    def check(self, cid: str) -> Check:
        return next(c for c in self.checks if c.id == cid)

    def to_json(self) -> dict:
        d = self.design
        return {
            "ok": self.ok,
            "mission": self.mission.name,
            "file": self.mission.path,
            "checks": [{"id": c.id, "ok": c.ok, "detail": c.detail} for c in self.checks],
            "design": None if d is None else {
                "P": d.P.tolist(), "K": d.K.tolist(), "gamma": d.gamma, "D": np.diag(d.D).tolist(),
                "riccati_residual": d.riccati_residual, "max_real_closed_loop_eig": d.max_real_eig,
            },
            "groups": self.groups,
            "notes": self.notes,
        }


def _fmt(x: float) -> str:
    return "inf" if not np.isfinite(x) else f"{x:.4g}"


def run_check(mission: Mission, x_init: np.ndarray | None = None, x0_leaders: np.ndarray | None = None,
              horizon: float | None = None) -> Report:
    """Run the whole preflight on ``mission`` (optionally with measured initial states).

    x_init (M, n) follower states and x0_leaders (N, n) leader states at t = 0
    override the mission's.
    """
    ms = mission
    dyn, top = ms.dyn, ms.top
    xi = ms.x_init if x_init is None else np.asarray(x_init, dtype=float)
    xL = ms.x0_leaders if x0_leaders is None else np.asarray(x0_leaders, dtype=float)
    H = ms.horizon if horizon is None else float(horizon)
    times = time_grid(H)
    checks: list[Check] = []
    notes = list(ms.notes)

    # --- A3: stabilizability (PBH) and rank B = m
    bad = uncontrollable_unstable_modes(dyn.A, dyn.B)
    rank = int(np.linalg.matrix_rank(dyn.B))
    if bad or rank != dyn.m:
        parts = []
        if rank != dyn.m:
            parts.append(f"rank B = {rank} < m = {dyn.m}")
        if bad:
            parts.append("uncontrollable modes with Re >= 0 (PBH): " + ", ".join(f"{z:.4g}" for z in bad))
        checks.append(Check("A3", False, "; ".join(parts)))
    else:
        checks.append(Check("A3", True, f"(A, B) stabilizable (PBH), rank B = m = {dyn.m}"))

    # --- A4-A6 and pinning
    a4, a5, a6, pin = check_A4(top), check_A5(top), check_A6(top), check_pinning(top)
    checks += [a4, a5, a6, pin]
    topo_ok = a4.ok and a5.ok and a6.ok and pin.ok
    if topo_ok:
        r3 = lemma3_residual(top)
        notes.append(f"Lemma 3 (-L1^-1 L2 = blockdiag(1_gk)) holds to {r3:.1e}")

    # --- (7) over the horizon
    Hfull, Hdot = ms.formation.h(times), ms.formation.hdot(times)    # (T, M, n), used by every check below
    res, tres = residual_7(dyn, ms.formation, times, Hfull, Hdot)
    worst = int(np.argmax(res)) if len(res) else 0
    if np.all(res <= FEASIBILITY_TOL):
        checks.append(Check("feasibility_7", True, f"Bhat (A h_i - dh_i/dt) = 0 for every follower (max residual {res.max():.1e})",
                            {"residual": res.tolist()}))
    else:
        badlist = [f"{top.follower_names[i]} {res[i]:.4g} at t={tres[i]:.2f}s" for i in np.flatnonzero(res > FEASIBILITY_TOL)]
        checks.append(Check("feasibility_7", False,
                            "condition (7) fails, largest residual per agent: " + ", ".join(badlist[:6])
                            + (f" (+{len(badlist) - 6} more)" if len(badlist) > 6 else "")
                            + "; redesign h (give positions or flat outputs so the tool completes h)",
                            {"residual": res.tolist(), "time": tres.tolist(), "worst": top.follower_names[worst]}))

    # --- A2: formation separation per group
    di = ms.dist_index
    seps = formation_separation(Hfull[..., di], top, times)
    gamma_k = [s.value for s in seps]
    bad2 = [f"group {top.group_names[k]}: {s.a}-{s.b} only {s.value:.4g} m apart at t={s.t:.2f}s"
            for k, s in enumerate(seps) if not s.value > ms.r_min]
    if bad2:
        checks.append(Check("A2", False, "; ".join(bad2) + f" (need gamma_k > r_min = {ms.r_min:g})"))
    else:
        checks.append(Check("A2", True, "gamma_k > r_min in every group: " + ", ".join(
            f"{top.group_names[k]} {_fmt(g)}" for k, g in enumerate(gamma_k))))

    # --- A1: reference trajectories of the groups keep r_min apart
    XL = leader_states(dyn.A, xL, times)                               # (T, N, n)
    ref = (XL[:, top.group_of, :] + Hfull)[..., di]
    labels, names = top.group_of.copy(), list(top.follower_names)
    real_leaders = [v for v in ms.vehicles if v.role == "leader"]
    if real_leaders:
        ref = np.concatenate([ref, XL[:, [v.index for v in real_leaders], :][..., di]], axis=1)
        labels = np.concatenate([labels, [v.index for v in real_leaders]])
        names += [v.agent for v in real_leaders]
    sep = reference_separation(ref, labels, names, times)
    if top.N < 2:
        checks.append(Check("A1", True, "single group: nothing to separate"))
    elif sep.value >= ms.r_min:
        checks.append(Check("A1", True, f"groups' references stay {sep.value:.4g} m >= r_min apart (closest {sep.a}-{sep.b} at t={sep.t:.2f}s)",
                            {"min": sep.as_dict()}))
    else:
        checks.append(Check("A1", False, f"references of different groups come {sep.value:.4g} m close ({sep.a}-{sep.b} at t={sep.t:.2f}s) "
                            f"< r_min = {ms.r_min:g}: move the leaders or shrink the formations", {"min": sep.as_dict()}))

    order = ["A1", "A2", "A3", "A4", "A5", "A6", "pinning", "feasibility_7"]
    checks.sort(key=lambda c: order.index(c.id))

    # --- Algorithm 1 design and Theorem 1
    des: Design | None = None
    pred: Prediction | None = None
    groups = [{"name": top.group_names[k], "followers": [top.follower_names[i] for i in top.members(k)],
               "gamma_k": gamma_k[k]} for k in range(top.N)]
    e0 = xi - xL[top.group_of] - Hfull[0]
    byid = {c.id: c for c in checks}
    if topo_ok and byid["A3"].ok:
        des = design(dyn.A, dyn.B, top, ms.Q, ms.R)
        checks.append(Check("hurwitz", des.hurwitz,
                            f"I (x) A + L1 (x) B K has max real eigenvalue {des.max_real_eig:.4g} "
                            + ("< 0 (Hurwitz)" if des.hurwitz else ">= 0: NOT Hurwitz")))
        pb = paper_bound(des, top, e0, gamma_k, ms.r_min)
        rb = rigorous_bound(des, top, e0, gamma_k, ms.r_min)
        forcing = None
        if not byid["feasibility_7"].ok:      # (7) fails: the error equation keeps the residual as a forcing term
            Bbar, _ = input_transform(dyn.B)
            Pi = np.eye(dyn.n) - dyn.B @ Bbar

            def forcing(t):
                return (ms.formation.h(t) @ dyn.A.T - ms.formation.hdot(t)) @ Pi.T
            notes.append("condition (7) fails: the prediction integrates e' = A_cl e + (I - B Bbar)(A h - dh/dt) "
                         "(DOP853, rtol 1e-10); the tracking error does not converge to 0")
        pred = predict(des, dyn.A, dyn.B, top, e0, ms.formation.h, xL, di, H, forcing=forcing,
                       hdot_fn=ms.formation.hdot, grid=(times, Hfull, Hdot))
        for k, g in enumerate(groups):
            g.update({
                "e0_norm": pb[k].e0_norm, "bound_paper": pb[k].bound, "margin_paper": pb[k].margin,
                "k_e_paper": pb[k].extra["k_e"],
                "bound_rigorous_E": rb[k].bound, "k_e_rigorous": rb[k].extra["k_e_rigorous"],
                "guaranteed_min_distance": rb[k].extra["guaranteed_min_distance"],
                "margin_rigorous": rb[k].margin, "upstream_groups": rb[k].extra["upstream_groups"],
                "min_distance_predicted": pred.intra[k].value if np.isfinite(pred.intra[k].value) else None,
                "min_distance_predicted_pair": [pred.intra[k].a, pred.intra[k].b],
                "min_distance_predicted_t": pred.intra[k].t,
            })
        checks.append(_bound_check("collision_paper", pb, "paper's (10): ||e_k(0)|| < (gamma_k - r_min)/(k_e sqrt(g_k))",
                                   lambda b: f"{b.group} {b.e0_norm:.4g} vs {b.bound:.4g}"))
        checks.append(_bound_check("collision_rigorous", rb, "Lyapunov (14) guarantee gamma_k - sqrt(2) E_k > r_min",
                                   lambda b: f"{b.group} {b.extra['guaranteed_min_distance']:.4g} m"))
        bad_p = [f"group {top.group_names[k]}: {d.a}-{d.b} {d.value:.4g} m at t={d.t:.2f}s"
                 for k, d in enumerate(pred.intra) if not d.value > ms.r_min]
        inter_bad = np.isfinite(pred.inter.value) and pred.inter.value <= ms.r_min
        if inter_bad:
            bad_p.append(f"between groups: {pred.inter.a}-{pred.inter.b} {pred.inter.value:.4g} m at t={pred.inter.t:.2f}s")
        intra_txt = ", ".join(f"{top.group_names[k]} {_fmt(d.value)}" for k, d in enumerate(pred.intra))
        txt = (f"exact nominal trajectories over {H:g}s: min distance in group {intra_txt}; between groups "
               f"{_fmt(pred.inter.value)}; final max ||e_i|| {pred.final_error:.3g}")
        checks.append(Check("collision_predicted", not bad_p, (txt if not bad_p else
                            "predicted below r_min: " + "; ".join(bad_p) + ". " + txt),
                            {"inter": pred.inter.as_dict()}))
        upstream = [g["name"] for g in groups if g["upstream_groups"]]
        if upstream:
            notes.append("the paper's per-group condition (10) ignores coupling from upstream groups; it matters for "
                         + ", ".join(upstream) + " (the rigorous bound includes it)")
    else:
        why = "topology fails A4-A6/pinning" if not topo_ok else "(A, B) fails A3"
        for cid in ("hurwitz", "collision_paper", "collision_rigorous", "collision_predicted"):
            checks.append(Check(cid, False, f"not computed: {why}"))
        for k, g in enumerate(groups):
            g.update({"e0_norm": float(np.linalg.norm(e0[top.members(k)])), "bound_paper": None,
                      "margin_paper": None, "min_distance_predicted": None})
    return Report(mission=ms, checks=checks, design=des, groups=groups, prediction=pred, notes=notes, horizon=H)


def _bound_check(cid: str, bounds: list[GroupBound], what: str, fmt) -> Check:
    bad = [b for b in bounds if not b.ok]
    body = ", ".join(fmt(b) for b in bounds)
    return Check(cid, not bad, (what + ": " + body) if not bad else
                 ("fails for " + ", ".join(b.group for b in bad) + "; " + what + ": " + body))

