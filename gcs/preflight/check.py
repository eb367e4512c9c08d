"""The preflight: Assumptions 1-6, Algorithm 1 and Theorem 1 for a mission (``tvgf check``).

:func:`run_check` is pure (arrays in, a :class:`Report` out); ``tvgf fly`` calls it with
the measured initial states. Check ids: A1..A6, pinning, feasibility_7, hurwitz,
collision_paper, collision_rigorous, collision_predicted.

It runs in steps, each a small function over one :class:`_Context`:
structure (A3, A4-A6, pinning) -> time-dependent checks ((7), A2, A1) -> design (Algorithm 1)
-> collision certificates (Theorem 1 and beyond) -> the groups table.

Which figure is what (all three are checks; ``ok`` needs every check):
* ``collision_paper``: Theorem 1's sufficient condition (10) exactly as printed. It is kept
  because users follow the paper, but it is not a valid guarantee (see gcs.core.certificate).
* ``collision_rigorous``: the guarantee that follows from the Lyapunov function (14).
* ``collision_predicted``: the exact nominal trajectories over the horizon (a prediction).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gcs.core.certificate import (GroupBound, Prediction, formation_separation, paper_bound, predict,
                                  reference_separation, rigorous_bound)
from gcs.core.design import Design, design
from gcs.core.dynamics import input_transform, leader_states, uncontrollable_unstable_modes
from gcs.core.formation import residual_7
from gcs.core.topology import Check, check_A4, check_A5, check_A6, check_pinning, lemma3_residual
from gcs.mission.model import Mission

__all__ = ["Report", "run_check", "check_times"]

FEASIBILITY_TOL = 1e-8
CHECK_ORDER = ["A1", "A2", "A3", "A4", "A5", "A6", "pinning", "feasibility_7"]


def check_times(horizon_s: float, max_step_s: float = 0.05, min_samples: int = 201, max_samples: int = 2001) -> np.ndarray:
    """Uniform sample times (s) over [0, horizon_s] on which the time-dependent checks evaluate h, x_0k and e."""
    k = int(np.clip(np.ceil(horizon_s / max_step_s) + 1, min_samples, max_samples))
    return np.linspace(0.0, horizon_s, k)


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


@dataclass
class _Context:
    """What the steps of :func:`run_check` share: the mission, the states at t = 0, the sample
    times (s) with h, dh/dt (T, M, n) on them, and what the steps found so far."""

    ms: Mission
    x_init: np.ndarray               # (M, n)
    x0_leaders: np.ndarray           # (N, n)
    horizon_s: float
    times: np.ndarray                # (T,)
    H: np.ndarray                    # (T, M, n) h(times)
    Hd: np.ndarray                   # (T, M, n) dh/dt(times)
    checks: list[Check] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    gamma_k: list[float] = field(default_factory=list)
    design: Design | None = None
    prediction: Prediction | None = None

    def ok(self, cid: str) -> bool:
        return next(c for c in self.checks if c.id == cid).ok

    @property
    def e0(self) -> np.ndarray:
        """Initial tracking errors e_i(0) = x_i(0) - x_0k(0) - h_i(0), (M, n)."""
        return self.x_init - self.x0_leaders[self.ms.top.group_of] - self.H[0]


def run_check(mission: Mission, x_init: np.ndarray | None = None, x0_leaders: np.ndarray | None = None,
              horizon: float | None = None) -> Report:
    """Run the whole preflight on ``mission`` (optionally with measured initial states).

    x_init (M, n) follower states and x0_leaders (N, n) leader states at t = 0
    override the mission's; ``horizon`` (s) overrides the mission's horizon.
    """
    ms = mission
    H_s = ms.horizon if horizon is None else float(horizon)
    times = check_times(H_s)
    ctx = _Context(ms=ms, x_init=ms.x_init if x_init is None else np.asarray(x_init, dtype=float),
                   x0_leaders=ms.x0_leaders if x0_leaders is None else np.asarray(x0_leaders, dtype=float),
                   horizon_s=H_s, times=times, H=ms.formation.h(times), Hd=ms.formation.hdot(times),
                   notes=list(ms.notes))
    _structure_checks(ctx)
    _time_checks(ctx)
    ctx.checks.sort(key=lambda c: CHECK_ORDER.index(c.id))
    groups = _groups_table(ctx)
    if _designable(ctx):
        _design_step(ctx)
        _collision_certificates(ctx, groups)
    else:
        _skip_design(ctx, groups)
    return Report(mission=ms, checks=ctx.checks, design=ctx.design, groups=groups, prediction=ctx.prediction,
                  notes=ctx.notes, horizon=H_s)


# ----------------------------------------------------------------------------- structure
def _structure_checks(ctx: _Context) -> None:
    """A3 (stabilizability, rank B = m), A4-A6 and the pinning rules; Lemma 3 as a note."""
    dyn, top = ctx.ms.dyn, ctx.ms.top
    bad = uncontrollable_unstable_modes(dyn.A, dyn.B)
    rank = int(np.linalg.matrix_rank(dyn.B))
    if bad or rank != dyn.m:
        parts = []
        if rank != dyn.m:
            parts.append(f"rank B = {rank} < m = {dyn.m}")
        if bad:
            parts.append("uncontrollable modes with Re >= 0 (PBH): " + ", ".join(f"{z:.4g}" for z in bad))
        ctx.checks.append(Check("A3", False, "; ".join(parts)))
    else:
        ctx.checks.append(Check("A3", True, f"(A, B) stabilizable (PBH), rank B = m = {dyn.m}"))
    topo = [check_A4(top), check_A5(top), check_A6(top), check_pinning(top)]
    ctx.checks += topo
    if all(c.ok for c in topo):
        ctx.notes.append(f"Lemma 3 (-L1^-1 L2 = blockdiag(1_gk)) holds to {lemma3_residual(top):.1e}")


def _topology_ok(ctx: _Context) -> bool:
    return all(ctx.ok(c) for c in ("A4", "A5", "A6", "pinning"))


def _designable(ctx: _Context) -> bool:
    return _topology_ok(ctx) and ctx.ok("A3")


# ----------------------------------------------------------------------------- over the horizon
def _time_checks(ctx: _Context) -> None:
    _feasibility_7(ctx)
    _formation_separation(ctx)
    _reference_separation(ctx)


def _feasibility_7(ctx: _Context) -> None:
    """Condition (7), Bhat (A h_i - dh_i/dt) = 0, on the sample times."""
    dyn, top = ctx.ms.dyn, ctx.ms.top
    res, tres = residual_7(dyn, ctx.ms.formation, ctx.times, ctx.H, ctx.Hd)
    worst = int(np.argmax(res)) if len(res) else 0
    if np.all(res <= FEASIBILITY_TOL):
        ctx.checks.append(Check("feasibility_7", True, f"Bhat (A h_i - dh_i/dt) = 0 for every follower (max residual {res.max():.1e})",
                                {"residual": res.tolist()}))
        return
    badlist = [f"{top.follower_names[i]} {res[i]:.4g} at t={tres[i]:.2f}s" for i in np.flatnonzero(res > FEASIBILITY_TOL)]
    ctx.checks.append(Check("feasibility_7", False,
                            "condition (7) fails, largest residual per agent: " + ", ".join(badlist[:6])
                            + (f" (+{len(badlist) - 6} more)" if len(badlist) > 6 else "")
                            + "; redesign h (give positions or flat outputs so the tool completes h)",
                            {"residual": res.tolist(), "time": tres.tolist(), "worst": top.follower_names[worst]}))


def _formation_separation(ctx: _Context) -> None:
    """A2: gamma_k, the smallest distance between formation positions of two followers of group k."""
    ms, top = ctx.ms, ctx.ms.top
    seps = formation_separation(ctx.H[..., ms.dist_index], top, ctx.times)
    ctx.gamma_k = [s.value for s in seps]
    bad = [f"group {top.group_names[k]}: {s.a}-{s.b} only {s.value:.4g} m apart at t={s.t:.2f}s"
           for k, s in enumerate(seps) if not s.value > ms.r_min]
    if bad:
        ctx.checks.append(Check("A2", False, "; ".join(bad) + f" (need gamma_k > r_min = {ms.r_min:g})"))
    else:
        ctx.checks.append(Check("A2", True, "gamma_k > r_min in every group: " + ", ".join(
            f"{top.group_names[k]} {_fmt(g)}" for k, g in enumerate(ctx.gamma_k))))


def _reference_separation(ctx: _Context) -> None:
    """A1: the references x_0k + h_i of different groups (and real leader vehicles) keep r_min apart."""
    ms, top, di = ctx.ms, ctx.ms.top, ctx.ms.dist_index
    XL = leader_states(ms.dyn.A, ctx.x0_leaders, ctx.times)                      # (T, N, n), eq. (2)
    ref = (XL[:, top.group_of, :] + ctx.H)[..., di]
    labels, names = top.group_of.copy(), list(top.follower_names)
    real_leaders = [v for v in ms.vehicles if v.role == "leader"]
    if real_leaders:
        ref = np.concatenate([ref, XL[:, [v.index for v in real_leaders], :][..., di]], axis=1)
        labels = np.concatenate([labels, [v.index for v in real_leaders]])
        names += [v.agent for v in real_leaders]
    sep = reference_separation(ref, labels, names, ctx.times)
    if top.N < 2:
        ctx.checks.append(Check("A1", True, "single group: nothing to separate"))
    elif sep.value >= ms.r_min:
        ctx.checks.append(Check("A1", True, f"groups' references stay {sep.value:.4g} m >= r_min apart (closest {sep.a}-{sep.b} at t={sep.t:.2f}s)",
                                {"min": sep.as_dict()}))
    else:
        ctx.checks.append(Check("A1", False, f"references of different groups come {sep.value:.4g} m close ({sep.a}-{sep.b} at t={sep.t:.2f}s) "
                                f"< r_min = {ms.r_min:g}: move the leaders or shrink the formations", {"min": sep.as_dict()}))


# ----------------------------------------------------------------------------- Algorithm 1
def _design_step(ctx: _Context) -> None:
    """Algorithm 1, Step 3 (P, D, gamma, K) and the Hurwitz check of I (x) A + L1 (x) B K."""
    ms = ctx.ms
    des = ctx.design = design(ms.dyn.A, ms.dyn.B, ms.top, ms.Q, ms.R)
    ctx.checks.append(Check("hurwitz", des.hurwitz,
                            f"I (x) A + L1 (x) B K has max real eigenvalue {des.max_real_eig:.4g} "
                            + ("< 0 (Hurwitz)" if des.hurwitz else ">= 0: NOT Hurwitz")))


def _skip_design(ctx: _Context, groups: list[dict]) -> None:
    why = "topology fails A4-A6/pinning" if not _topology_ok(ctx) else "(A, B) fails A3"
    for cid in ("hurwitz", "collision_paper", "collision_rigorous", "collision_predicted"):
        ctx.checks.append(Check(cid, False, f"not computed: {why}"))
    e0, top = ctx.e0, ctx.ms.top
    for k, g in enumerate(groups):
        g.update({"e0_norm": float(np.linalg.norm(e0[top.members(k)])), "bound_paper": None,
                  "margin_paper": None, "min_distance_predicted": None})


# ----------------------------------------------------------------------------- Theorem 1 and beyond
def _collision_certificates(ctx: _Context, groups: list[dict]) -> None:
    """collision_paper ((10) as printed), collision_rigorous (Lyapunov (14)), collision_predicted."""
    ms, top, des = ctx.ms, ctx.ms.top, ctx.design
    e0 = ctx.e0
    pb = paper_bound(des, top, e0, ctx.gamma_k, ms.r_min)
    rb = rigorous_bound(des, top, e0, ctx.gamma_k, ms.r_min)
    pred = ctx.prediction = _predict(ctx)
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
    ctx.checks.append(_bound_check("collision_paper", pb, "paper's (10): ||e_k(0)|| < (gamma_k - r_min)/(k_e sqrt(g_k))",
                                   lambda b: f"{b.group} {b.e0_norm:.4g} vs {b.bound:.4g}"))
    ctx.checks.append(_bound_check("collision_rigorous", rb, "Lyapunov (14) guarantee gamma_k - sqrt(2) E_k > r_min",
                                   lambda b: f"{b.group} {b.extra['guaranteed_min_distance']:.4g} m"))
    ctx.checks.append(_prediction_check(ctx, pred))
    upstream = [g["name"] for g in groups if g["upstream_groups"]]
    if upstream:
        ctx.notes.append("the paper's per-group condition (10) ignores coupling from upstream groups; it matters for "
                         + ", ".join(upstream) + " (the rigorous bound includes it)")


def _predict(ctx: _Context) -> Prediction:
    """The exact nominal closed loop from e(0); with the residual of (7) as a forcing term when (7) fails."""
    ms, dyn = ctx.ms, ctx.ms.dyn
    forcing = None
    if not ctx.ok("feasibility_7"):
        Bbar, _ = input_transform(dyn.B)
        Pi = np.eye(dyn.n) - dyn.B @ Bbar

        def forcing(t):
            return (ms.formation.h(t) @ dyn.A.T - ms.formation.hdot(t)) @ Pi.T
        ctx.notes.append("condition (7) fails: the prediction integrates e' = A_cl e + (I - B Bbar)(A h - dh/dt) "
                         "(DOP853, rtol 1e-10); the tracking error does not converge to 0")
    return predict(ctx.design, dyn.A, dyn.B, ms.top, ctx.e0, ms.formation.h, ctx.x0_leaders, ms.dist_index,
                   ctx.horizon_s, forcing=forcing, hdot_fn=ms.formation.hdot, grid=(ctx.times, ctx.H, ctx.Hd))


def _prediction_check(ctx: _Context, pred: Prediction) -> Check:
    ms, top = ctx.ms, ctx.ms.top
    bad = [f"group {top.group_names[k]}: {d.a}-{d.b} {d.value:.4g} m at t={d.t:.2f}s"
           for k, d in enumerate(pred.intra) if not d.value > ms.r_min]
    if np.isfinite(pred.inter.value) and pred.inter.value <= ms.r_min:
        bad.append(f"between groups: {pred.inter.a}-{pred.inter.b} {pred.inter.value:.4g} m at t={pred.inter.t:.2f}s")
    intra_txt = ", ".join(f"{top.group_names[k]} {_fmt(d.value)}" for k, d in enumerate(pred.intra))
    txt = (f"exact nominal trajectories over {ctx.horizon_s:g}s: min distance in group {intra_txt}; between groups "
           f"{_fmt(pred.inter.value)}; final max ||e_i|| {pred.final_error:.3g}")
    return Check("collision_predicted", not bad, txt if not bad else "predicted below r_min: " + "; ".join(bad) + ". " + txt,
                 {"inter": pred.inter.as_dict()})


def _bound_check(cid: str, bounds: list[GroupBound], what: str, fmt) -> Check:
    bad = [b for b in bounds if not b.ok]
    body = ", ".join(fmt(b) for b in bounds)
    return Check(cid, not bad, (what + ": " + body) if not bad else
                 ("fails for " + ", ".join(b.group for b in bad) + "; " + what + ": " + body))


# ----------------------------------------------------------------------------- the groups table
def _groups_table(ctx: _Context) -> list[dict]:
    """One row per group (name, followers, gamma_k); the certificate steps add their columns."""
    top = ctx.ms.top
    return [{"name": top.group_names[k], "followers": [top.follower_names[i] for i in top.members(k)],
             "gamma_k": ctx.gamma_k[k]} for k in range(top.N)]
