"""The preflight: Assumptions 1-6, Algorithm 1, Theorem 1 and the loop that flies (``tvgf check``).

:func:`run_check` is pure (arrays in, a :class:`Report` out); ``tvgf fly`` calls it with
the measured initial states (and its rate). Check ids: A1..A6, pinning, feasibility_7, hurwitz,
sampled_loop, collision_paper, collision_rigorous, collision_certified, collision_predicted.

It runs in steps, each a small function over one :class:`_Context`:
structure (A3, A4-A6, pinning) -> time-dependent checks ((7), A2, A1) -> design (Algorithm 1)
-> the sampled-data loop at the flight rate -> collision certificates -> the groups table.

What decides ``ok`` (the checks with ``gating`` True; every minimum over time is a certified lower
bound, :mod:`gcs.core.separation`):
* A1, A2, A3-A6, pinning, (7), hurwitz;
* ``collision_certified``: a sound guarantee for the nominal continuous loop and every initial error
  in a ball (exact norm c_ij = sup_t ||C_ij Phi_UU(t)||, or the level-set projection of the Lyapunov
  function (14), whichever is larger): gamma_k - c ||e_U(0)|| > r_min;
* ``collision_predicted``: the certified minimum of the exact nominal trajectories over the horizon,
  above r_min plus a stated margin for model error (MODEL_MARGIN_FRACTION of r_min);
* ``sampled_loop``: the loop that flies, at ``flight.rate`` with the zero-order hold and the measured
  one-tick delay: spectral radius < 1 and its certified minimum distances above r_min plus the margin;
  it names the largest stable and the largest safe period. It gates missions that give a ``flight``
  section (or a rate); for the others it is reported. With ``shard_of`` (a sharded flight, issue 12)
  the neighbour terms across shards use z_j up to share_latency_s + one period old, and every constant
  age 0..q ticks is certified (docs/check.md, "Shared data across shards").
Reported only (``gating`` False): ``collision_paper`` (Theorem 1's (10) as printed; Theorem 1 is false,
see missions/theorem1-counterexample.yaml) and ``collision_rigorous`` (the earlier Lyapunov bound).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gcs.core.certificate import (CertifiedPrediction, GroupBound, MinDistance, PairCertificate, Prediction,
                                  certified_prediction, exact_norm_certificates, formation_track, level_set_certificates,
                                  paper_bound, predict, reference_track, rigorous_bound)
from gcs.core.sampled import (SampledLoop, cross_shard_edges, delayed_radius, laplacian_eigenvalues,
                              largest_stable_period, sampled_track, sampled_trajectory, sharded_radius)
from gcs.core.separation import CertifiedMin, certified_min_between, certified_min_within
from gcs.core.design import DENSE_MAX, Design, design
from gcs.core.dynamics import input_transform, leader_states, uncontrollable_unstable_modes
from gcs.core.formation import residual_7
from gcs.core.topology import Check, check_A4, check_A5, check_A6, check_pinning, lemma3_residual
from gcs.errors import InputError
from gcs.mission.model import Mission

__all__ = ["Report", "run_check", "check_times"]

FEASIBILITY_TOL = 1e-8
CHECK_ORDER = ["A1", "A2", "A3", "A4", "A5", "A6", "pinning", "feasibility_7"]
MODEL_MARGIN_FRACTION = 0.1     # predicted distances must exceed r_min by 10 % of r_min (model error)
BRIDGE_DELAY_TICKS = 1.0        # the bridge applies the input computed from the previous tick's measurement


def check_times(horizon_s: float, max_step_s: float = 0.06, min_samples: int = 201, max_samples: int = 2001) -> np.ndarray:
    """Uniform knots (s) over [0, horizon_s] on which the time-dependent checks evaluate h and x_0k
    exactly. Minima over time are certified between the knots (:mod:`gcs.core.separation`), so the
    number of knots decides speed, not soundness; condition (7) is checked on them."""
    k = int(np.clip(np.ceil(horizon_s / max_step_s) + 1, min_samples, max_samples))
    return np.linspace(0.0, horizon_s, k)


@dataclass
class Report:
    """Everything ``tvgf check`` prints. ``ok`` is True when every gating check passed."""

    mission: Mission
    checks: list[Check]
    design: Design | None
    groups: list[dict]
    prediction: CertifiedPrediction | Prediction | None
    notes: list[str] = field(default_factory=list)
    horizon: float | None = None      # s actually used by the time-dependent checks (None: the mission's)
    sampled: dict | None = None       # the sampled-data loop at the flight rate (see _sampled_loop)
    margin_m: float = 0.0             # the model-error margin above r_min of the predicted distances

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self.checks if c.gating)

    def check(self, cid: str) -> Check:
        return next(c for c in self.checks if c.id == cid)

    def to_json(self) -> dict:
        d = self.design
        return {
            "ok": self.ok,
            "mission": self.mission.name,
            "file": self.mission.path,
            "checks": [{"id": c.id, "ok": c.ok, "gating": c.gating, "detail": c.detail} for c in self.checks],
            "design": None if d is None else {
                "P": d.P.tolist(), "K": d.K.tolist(), "gamma": d.gamma, "gamma_printed": d.gamma_printed,
                "D_method": d.D_method, "D": np.diag(d.D).tolist(),
                "riccati_residual": d.riccati_residual, "max_real_closed_loop_eig": d.max_real_eig,
            },
            "sampled_loop": self.sampled,
            "model_margin": self.margin_m,
            "groups": self.groups,
            "notes": self.notes,
        }


def _fmt(x: float) -> str:
    return "inf" if not np.isfinite(x) else f"{x:.4g}"


@dataclass
class _Context:
    """What the steps of :func:`run_check` share: the mission, the states at t = 0, the knots (s)
    with h, dh/dt (T, M, n) on them, the flown loop, and what the steps found so far."""

    ms: Mission
    x_init: np.ndarray               # (M, n)
    x0_leaders: np.ndarray           # (N, n)
    horizon_s: float
    times: np.ndarray                # (T,)
    H: np.ndarray                    # (T, M, n) h(times)
    Hd: np.ndarray                   # (T, M, n) dh/dt(times)
    loop: SampledLoop
    loop_gates: bool
    margin_m: float
    shard_of: tuple | None = None    # (M,) the shard of each follower (None: one process)
    cross: np.ndarray | None = None  # (M, M) bool, the cross-shard edges j -> i
    certify_groups: tuple | None = None   # group indices whose collision certificates are computed (None: all)
    checks: list[Check] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    gamma_k: list[float] = field(default_factory=list)          # certified lower bounds (A2)
    gamma_k_upper: list[float] = field(default_factory=list)
    design: Design | None = None
    prediction: CertifiedPrediction | Prediction | None = None
    sampled: dict | None = None
    formation_track: object = None     # the A2 Track (knots = times), reused by A1

    def ok(self, cid: str) -> bool:
        return next(c for c in self.checks if c.id == cid).ok

    @property
    def e0(self) -> np.ndarray:
        """Initial tracking errors e_i(0) = x_i(0) - x_0k(0) - h_i(0), (M, n)."""
        return self.x_init - self.x0_leaders[self.ms.top.group_of] - self.H[0]


def run_check(mission: Mission, x_init: np.ndarray | None = None, x0_leaders: np.ndarray | None = None,
              horizon: float | None = None, rate_hz: float | None = None, delay_ticks: float = BRIDGE_DELAY_TICKS,
              latency_s: float = 0.0, margin_m: float | None = None, shard_of=None,
              share_latency_s: float = 0.0, certify_groups=None) -> Report:
    """Run the whole preflight on ``mission`` (optionally with measured initial states).

    x_init (M, n) follower states and x0_leaders (N, n) leader states at t = 0 override the mission's;
    ``horizon`` (s) overrides the mission's horizon. The sampled-data loop is certified at ``rate_hz``
    (default: the mission's flight.rate) with the input applied ``delay_ticks`` periods plus
    ``latency_s`` seconds after its measurement; it gates when the mission has a flight section or
    ``rate_hz`` is given. ``margin_m``: the model-error margin the predicted distances must clear
    above r_min (default MODEL_MARGIN_FRACTION of r_min; ``tvgf fly`` passes twice the autopilot's
    tracking error when the vehicles track reference states).

    ``shard_of`` (M,): the shard flying each follower (by follower index; None, the default: one
    process, nothing else changes). Then the neighbour terms of protocol (6) across shards use z_j
    ceil((share_latency_s + period) / period) ticks old (``share_latency_s``: the worst-case transport
    latency of shared states, s), :func:`gcs.core.sampled.sharded_lifted_matrix`; the sampled_loop check
    states that age and certifies the loop with it.

    ``certify_groups``: group indices whose collision certificates (collision_certified: the exact norm
    and the level set, each group's own with its upstream groups' errors) this check computes; None:
    every group. A sharded flight's process certifies the groups it flies a vehicle of (every group
    is then certified by each process that flies one of its members); the others are listed as not
    certified here. Everything else (structure, design, the sampled loop, the prediction between
    groups) stays whole-mission. At 500 vehicles the certificates were 43 s of a 51-s check.
    """
    ms = mission
    H_s = ms.horizon if horizon is None else float(horizon)
    times = check_times(H_s)
    rate = float(ms.flight.rate if rate_hz is None else rate_hz)
    if shard_of is not None:
        shard_of = tuple(str(s) for s in shard_of)
        if len(shard_of) != ms.top.M:
            raise InputError(f"shards: {len(shard_of)} followers given a shard, the mission has {ms.top.M}")
        if not (np.isfinite(share_latency_s) and share_latency_s >= 0):
            raise InputError(f"share latency: expected a non-negative number of seconds, got {share_latency_s!r}")
    ctx = _Context(ms=ms, x_init=ms.x_init if x_init is None else np.asarray(x_init, dtype=float),
                   x0_leaders=ms.x0_leaders if x0_leaders is None else np.asarray(x0_leaders, dtype=float),
                   horizon_s=H_s, times=times, H=ms.formation.h(times), Hd=ms.formation.hdot(times),
                   loop=SampledLoop(1.0 / rate, delay_ticks, latency_s,
                                   None if shard_of is None else float(share_latency_s)),
                   loop_gates=bool(ms.flight_given or rate_hz is not None),
                   margin_m=MODEL_MARGIN_FRACTION * ms.r_min if margin_m is None else float(margin_m),
                   shard_of=shard_of, cross=None if shard_of is None else cross_shard_edges(ms.top.W, shard_of),
                   notes=list(ms.notes), certify_groups=_groups_arg(certify_groups, ms.top.N))
    _structure_checks(ctx)
    _time_checks(ctx)
    ctx.checks.sort(key=lambda c: CHECK_ORDER.index(c.id))
    groups = _groups_table(ctx)
    if _designable(ctx):
        _design_step(ctx)
        _sampled_loop(ctx)
        _collision_certificates(ctx, groups)
    else:
        _skip_design(ctx, groups)
    return Report(mission=ms, checks=ctx.checks, design=ctx.design, groups=groups, prediction=ctx.prediction,
                  notes=ctx.notes, horizon=H_s, sampled=ctx.sampled, margin_m=ctx.margin_m)


def _groups_arg(groups, N: int) -> tuple | None:
    if groups is None:
        return None
    out = tuple(sorted({int(k) for k in groups}))
    if any(not 0 <= k < N for k in out):
        raise InputError(f"certify_groups: expected group indices 0..{N - 1}, got {list(groups)}")
    return out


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
    """Condition (7), Bhat (A h_i - dh_i/dt) = 0, on the knots."""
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


def _md(c: CertifiedMin, names) -> MinDistance:
    """The attained end of a certified minimum as a MinDistance (value = the certified lower bound)."""
    if c.i < 0:
        return MinDistance(c.lower, "-", "-", float("nan"))
    return MinDistance(c.lower, names[c.i], names[c.j], c.t)


def _formation_separation(ctx: _Context) -> None:
    """A2: gamma_k, the smallest distance between formation positions of two followers of group k,
    as a certified lower bound over the horizon (and the attained upper end)."""
    ms, top = ctx.ms, ctx.ms.top
    tr = ctx.formation_track = formation_track(ms.formation, ms.dist_index, ctx.times, ctx.H, ctx.Hd)
    found = certified_min_within(tr, [top.members(k) for k in range(top.N)])
    ctx.gamma_k = [c.lower for c in found]
    ctx.gamma_k_upper = [c.upper for c in found]
    seps = [_md(c, top.follower_names) for c in found]
    bad = [f"group {top.group_names[k]}: {s.a}-{s.b} only {s.value:.4g} m apart near t={s.t:.2f}s"
           for k, s in enumerate(seps) if not s.value > ms.r_min]
    if bad:
        ctx.checks.append(Check("A2", False, "; ".join(bad) + f" (certified; need gamma_k > r_min = {ms.r_min:g})"))
    else:
        ctx.checks.append(Check("A2", True, "gamma_k > r_min in every group (certified lower bounds): " + ", ".join(
            f"{top.group_names[k]} {_fmt(g)}" for k, g in enumerate(ctx.gamma_k))))


def _reference_separation(ctx: _Context) -> None:
    """A1: the references x_0k + h_i of different groups (and real leader vehicles) keep r_min apart
    (certified lower bound over the horizon)."""
    ms, top, di = ctx.ms, ctx.ms.top, ctx.ms.dist_index
    if top.N < 2:
        ctx.checks.append(Check("A1", True, "single group: nothing to separate"))
        return
    real_leaders = [v for v in ms.vehicles if v.role == "leader"]
    tr = reference_track(ms.dyn.A, ctx.x0_leaders, ms.formation, top.group_of, di, ctx.times,
                         [v.index for v in real_leaders], ctx.H, ctx.Hd, ft=ctx.formation_track)
    labels = np.concatenate([top.group_of, [v.index for v in real_leaders]]).astype(int)
    names = list(top.follower_names) + [v.agent for v in real_leaders]
    c = certified_min_between(tr, labels)
    sep = _md(c, names)
    if sep.value >= ms.r_min:
        ctx.checks.append(Check("A1", True, f"groups' references stay {sep.value:.4g} m >= r_min apart (certified; closest {sep.a}-{sep.b} near t={sep.t:.2f}s)",
                                {"min": sep.as_dict(), "upper": c.upper}))
    else:
        ctx.checks.append(Check("A1", False, f"references of different groups come {sep.value:.4g} m close ({sep.a}-{sep.b} near t={sep.t:.2f}s) "
                                f"< r_min = {ms.r_min:g}: move the leaders or shrink the formations", {"min": sep.as_dict(), "upper": c.upper}))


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
    for cid in ("hurwitz", "sampled_loop", "collision_paper", "collision_rigorous", "collision_certified",
                "collision_predicted"):
        ctx.checks.append(Check(cid, False, f"not computed: {why}",
                                gating=cid not in ("collision_paper", "collision_rigorous")))
    e0, top = ctx.e0, ctx.ms.top
    for k, g in enumerate(groups):
        g.update({"e0_norm": float(np.linalg.norm(e0[top.members(k)])), "bound_paper": None,
                  "margin_paper": None, "min_distance_predicted": None})


# ----------------------------------------------------------------------------- the loop that flies
def _sampled_certificate(ctx: _Context, loop: SampledLoop) -> dict:
    """Spectral radius of the delayed sampled loop and, when stable, the certified minimum distances of
    its exact trajectory over the horizon (inside each group and between groups).

    With shards, a cross-shard z_j can be any whole number of ticks old from 0 to the worst case
    q = loop.share_ticks, and the distances do not vary monotonically with the age (a slower neighbour
    term can pass through a closer point). So every constant age q, q-1, ..., 0 is certified on its own
    (stopping at the first unsafe one). The result is the worst of them, with one summary per age in
    ``ages``."""
    if ctx.cross is None or not ctx.cross.any():
        return _one_certificate(ctx, loop)
    ages, worst = [], None
    for q in range(loop.share_ticks, -1, -1):
        c = _one_certificate(ctx, loop.with_share_ticks(q))
        low = min([d["value"] for d in (c["intra"] or []) if d["value"] is not None]
                  + ([c["inter"]["value"]] if c["inter"] else []) + [np.inf])
        ages.append({"ticks": q, "age_ms": 1e3 * q * loop.period_s, "spectral_radius": c["spectral_radius"],
                     "stable": c["stable"], "safe": c["safe"], "min_distance": low if np.isfinite(low) else None})
        if worst is None or (not c["safe"] and worst["safe"]) or (c["safe"] == worst["safe"] and low < worst["_low"]):
            worst = c | {"_low": low, "age_ticks": q}
        if not c["safe"]:
            break
    worst.pop("_low")
    worst["spectral_radius"] = max(a["spectral_radius"] for a in ages)
    worst["stable"] = all(a["stable"] for a in ages)
    worst["safe"] = all(a["safe"] for a in ages)
    worst["ages"] = ages
    return worst


def _one_certificate(ctx: _Context, loop: SampledLoop) -> dict:
    """:func:`_sampled_certificate` for one loop (with shards: one constant age of the shared data)."""
    ms, top, des = ctx.ms, ctx.ms.top, ctx.design
    rho = _radius(ctx, loop)
    out = {"period_s": loop.period_s, "rate_hz": 1.0 / loop.period_s, "delay_s": loop.delay_s,
           "spectral_radius": rho, "stable": bool(rho < 1.0), "intra": None, "inter": None, "safe": False}
    if not rho < 1.0 or not ctx.ok("feasibility_7"):
        return out
    traj = sampled_trajectory(ms.dyn, top, des.K, ms.formation, ctx.x_init, ctx.x0_leaders, loop, ctx.horizon_s,
                              cross=ctx.cross)
    tr = sampled_track(traj, ms.dyn, ms.dist_index)
    intra = certified_min_within(tr, [top.members(k) for k in range(top.N)])
    inter = certified_min_between(tr, top.group_of) if top.N > 1 else None
    need = ms.r_min + ctx.margin_m
    out["intra"] = [_md(c, top.follower_names).as_dict() | {"upper": c.upper} for c in intra]
    out["inter"] = None if inter is None else _md(inter, top.follower_names).as_dict() | {"upper": inter.upper}
    out["safe"] = bool(all(c.lower > need for c in intra if c.i >= 0) and (inter is None or inter.lower > need))
    out["final_error"] = float(np.linalg.norm(traj.X[-1] - _ref_at(ctx, traj.ticks[-1]), axis=1).max())
    return out


def _radius(ctx: _Context, loop: SampledLoop) -> float:
    """Spectral radius of the flown loop: :func:`delayed_radius` over L1's eigenvalues in one process,
    :func:`sharded_radius` (the per-edge delayed recursion, group block by group block) with shards."""
    ms, top = ctx.ms, ctx.ms.top
    if ctx.cross is None:
        return delayed_radius(ms.dyn.A, ms.dyn.B, laplacian_eigenvalues(top), ctx.design.K, loop)
    blocks = [top.members(k) for k in range(top.N)]
    split = bool((ctx.cross & (top.group_of[:, None] == top.group_of[None, :])).any())
    # a partition by groups: the radius does not depend on the age (sharded_radius); a group split between
    # shards (not from --shards): every age from 0 to the worst case
    ages = [loop] if not split or loop.share_age_ticks is not None else \
        [loop.with_share_ticks(q) for q in range(loop.share_ticks + 1)]
    return max(sharded_radius(ms.dyn.A, ms.dyn.B, top.L1, ctx.design.K, lp, ctx.cross, blocks) for lp in ages)


def _shared_data(ctx: _Context) -> dict | None:
    """What the sampled_loop check assumes of the shared data across shards (None in one process)."""
    if ctx.cross is None:
        return None
    top, loop = ctx.ms.top, ctx.loop
    names = top.follower_names
    edges = [[names[j], names[i]] for i, j in zip(*np.nonzero(ctx.cross))]
    inside = [e for e, (i, j) in zip(edges, zip(*np.nonzero(ctx.cross))) if top.group_of[i] == top.group_of[j]]
    return {"shards": sorted(set(ctx.shard_of)), "shard_of": dict(zip(names, ctx.shard_of)),
            "share_latency_ms": 1e3 * loop.share_latency_s, "age_ms": 1e3 * loop.share_age_s,
            "age_ticks": loop.share_ticks, "cross_edges": edges, "edges_inside_groups": inside}


def _ref_at(ctx: _Context, t: float) -> np.ndarray:
    """x_0k(t) + h_i(t) of every follower, (M, n)."""
    ms = ctx.ms
    return leader_states(ms.dyn.A, ctx.x0_leaders, np.array([t]))[0][ms.top.group_of] + ms.formation.h(float(t))


def _largest_safe_period(ctx: _Context, p_stable: float) -> float:
    """The largest period (s) at which the sampled loop is stable and certified collision-free, by
    bisection between p_stable / 16 and min(p_stable, the flown period); 0 if none in that range."""
    hi = min(p_stable * (1 - 1e-6), ctx.loop.period_s)
    safe = lambda p: _sampled_certificate(ctx, ctx.loop.with_period(p))["safe"]     # noqa: E731
    if safe(hi):
        return hi
    lo = p_stable / 16.0
    if not safe(lo):
        return 0.0
    for _ in range(10):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if safe(mid) else (lo, mid)
    return lo


def _sampled_loop(ctx: _Context) -> None:
    """sampled_loop: the loop at the flight rate with ZOH and the measurement delay."""
    ms, des = ctx.ms, ctx.design
    loop = ctx.loop
    cert = _sampled_certificate(ctx, loop)
    cert["largest_stable_period_s"] = largest_stable_period(ms.dyn.A, ms.dyn.B, laplacian_eigenvalues(ms.top), des.K, loop,
                                                            radius=lambda lp: _radius(ctx, lp))
    cert["gating"] = ctx.loop_gates
    shared = _shared_data(ctx)
    if shared is not None:
        cert["shared_data"] = shared
    head = (f"{cert['rate_hz']:g} Hz (period {loop.period_s:.4g} s) with the input applied {loop.delay_s:.4g} s after "
            f"its measurement")
    if shared is not None:
        ne = len(shared["cross_edges"])
        head += (f", shared data across shards ({ne} edge{'s' if ne != 1 else ''}"
                 + (": " + ", ".join(f"{a}->{b}" for a, b in shared["cross_edges"][:6])
                    + (f" +{ne - 6} more" if ne > 6 else "") if ne else "")
                 + f") at most {shared['age_ms']:.4g} ms old (latency {shared['share_latency_ms']:.4g} ms + one period, "
                 f"used {shared['age_ticks']} tick{'s' if shared['age_ticks'] != 1 else ''} old)")
    head += f": spectral radius {cert['spectral_radius']:.4g}"
    if not ctx.ok("feasibility_7"):
        ok, txt = cert["stable"], head + "; distances not certified: (7) fails"
    elif not cert["stable"]:
        ok, txt = False, head + " >= 1: UNSTABLE"
    else:
        intra = ", ".join(f"{ms.top.group_names[k]} {_fmt(d['value'])}" for k, d in enumerate(cert["intra"]))
        inter = "" if cert["inter"] is None else f"; between groups {_fmt(cert['inter']['value'])}"
        ok = cert["safe"]
        ages = ""
        if "ages" in cert:
            qs = [a["ticks"] for a in cert["ages"]]
            ages = (f" (the worst of the constant ages {min(qs)}-{max(qs)} ticks, at {cert['age_ticks']})" if ok else
                    f" (with the shared data {cert['age_ticks']} ticks old)")
        txt = (head + f" < 1; certified min distance in group {intra}{inter}{ages}"
               + ("" if ok else f": below r_min + margin = {ms.r_min + ctx.margin_m:g}"))
    # the search for the largest safe period simulates the loop a dozen times: only when it gates
    sharded = ctx.cross is not None and ctx.cross.any()
    cert["largest_safe_period_s"] = (loop.period_s if ok else None if not (ctx.ok("feasibility_7") and ctx.loop_gates)
                                     or sharded else _largest_safe_period(ctx, cert["largest_stable_period_s"]))
    txt += f"; largest stable period {cert['largest_stable_period_s']:.4g} s"
    if not ok and cert["largest_safe_period_s"] is not None:
        ls = cert["largest_safe_period_s"]
        txt += (f"; largest safe period {ls:.4g} s ({1 / ls:.3g} Hz)" if ls > 0 else "; no safe period found")
    elif not ok and sharded and cert["stable"]:
        txt += "; largest safe period not searched with shards"
    if not ctx.loop_gates:
        txt += " (reported only: the mission has no flight section)"
    ctx.sampled = cert
    ctx.checks.append(Check("sampled_loop", ok, txt, {k: v for k, v in cert.items() if k not in ("intra", "inter")},
                            gating=ctx.loop_gates))


# ----------------------------------------------------------------------------- Theorem 1 and beyond
def _collision_certificates(ctx: _Context, groups: list[dict]) -> None:
    """collision_paper ((10) as printed, reported), collision_rigorous (the earlier Lyapunov (14) bound,
    reported), collision_certified (exact norm / level set, gating), collision_predicted (gating)."""
    ms, top, des = ctx.ms, ctx.ms.top, ctx.design
    e0 = ctx.e0
    pb = paper_bound(des, top, e0, ctx.gamma_k, ms.r_min)
    # the earlier Lyapunov bound is a reported figure; above DENSE_MAX followers its eigenvalues (ARPACK per
    # group) would cost a fifth of the check, so it is not computed there
    rb = rigorous_bound(des, top, e0, ctx.gamma_k, ms.r_min) if top.M <= DENSE_MAX else None
    if rb is None:
        ctx.notes.append(f"collision_rigorous not computed above {DENSE_MAX} followers (a reported figure only)")
    sel = ctx.certify_groups
    ls = level_set_certificates(des, top, e0, ctx.gamma_k, ms.r_min, ms.dist_index, groups=sel)
    en = exact_norm_certificates(des, ms.dyn.A, ms.dyn.B, top, e0, ctx.gamma_k, ms.r_min, ms.dist_index, groups=sel)
    best = [None if a is None else max((c for c in (a, b) if c is not None), key=lambda c: c.guaranteed_min_distance)
            for a, b in zip(ls, en)]
    pred = ctx.prediction = _predict(ctx)
    for k, g in enumerate(groups):
        pr = pred.intra[k]
        g.update({
            "min_distance_predicted": _value(pr),
            "min_distance_predicted_upper": _upper(pr),
            "min_distance_predicted_pair": _pair_names(pr, top.follower_names),
            "min_distance_predicted_t": _time(pr),
            "min_distance_sampled": (None if not ctx.sampled or not ctx.sampled.get("intra") else
                                     ctx.sampled["intra"][k]["value"]),
            "upstream_groups": [top.group_names[s_] for s_ in sorted(top.ancestors(k))],
            "e0_norm": pb[k].e0_norm, "bound_paper": pb[k].bound, "margin_paper": pb[k].margin,
            "k_e_paper": pb[k].extra["k_e"], "tolerable_radius_paper": pb[k].bound,
            **_rigorous_columns(ctx, rb, k),
        })
        if best[k] is None:             # another process certifies this group (certify_groups)
            g.update({"e0_norm_upstream": None, "level_set": None, "exact_norm": None,
                      "guaranteed_min_distance": None, "guarantee_method": "not certified here",
                      "tolerable_radius": None})
            continue
        g.update({
            "e0_norm_upstream": best[k].e0_norm_upstream,
            "level_set": ls[k].as_dict(), "exact_norm": None if en[k] is None else en[k].as_dict(),
            "guaranteed_min_distance": best[k].guaranteed_min_distance, "guarantee_method": best[k].method,
            "tolerable_radius": max(c.tolerable_radius for c in (ls[k], en[k]) if c is not None),
        })
    ctx.checks.append(_bound_check("collision_paper", pb, "paper's (10): ||e_k(0)|| < (gamma_k - r_min)/(k_e sqrt(g_k))",
                                   lambda b: f"{b.group} {b.e0_norm:.4g} vs {b.bound:.4g}", gating=False))
    if rb is None:
        ctx.checks.append(Check("collision_rigorous", True, f"not computed above {DENSE_MAX} followers (reported, does not gate)",
                                gating=False))
    else:
        ctx.checks.append(_bound_check("collision_rigorous", rb, "Lyapunov (14) bound gamma_k - sqrt(2) E_k > r_min",
                                       lambda b: f"{b.group} {b.extra['guaranteed_min_distance']:.4g} m", gating=False))
    ctx.checks.append(_certified_check(best, top.group_names))
    ctx.checks.append(_prediction_check(ctx, pred))
    upstream = [g["name"] for g in groups if g["upstream_groups"]]
    if upstream:
        ctx.notes.append("the paper's per-group condition (10) ignores coupling from upstream groups; it matters for "
                         + ", ".join(upstream) + " (the certificates include it)")


def _rigorous_columns(ctx: _Context, rb, k: int) -> dict:
    """The earlier Lyapunov (14) bound of group k for the groups table (None when not computed)."""
    keys = ("bound_rigorous_E", "k_e_rigorous", "guaranteed_min_distance_rigorous", "tolerable_radius_rigorous",
            "margin_rigorous")
    if rb is None:
        return dict.fromkeys(keys)
    b = rb[k]
    size = len(ctx.ms.top.members(k))
    return {"bound_rigorous_E": b.bound, "k_e_rigorous": b.extra["k_e_rigorous"],
            "guaranteed_min_distance_rigorous": b.extra["guaranteed_min_distance"],
            "tolerable_radius_rigorous": ((ctx.gamma_k[k] - ctx.ms.r_min) / (np.sqrt(2.0) * b.extra["k_e_rigorous"])
                                          if size > 1 else np.inf),
            "margin_rigorous": b.margin}


def _pair_names(c, names) -> list[str]:
    if isinstance(c, CertifiedMin):
        return [names[c.i], names[c.j]] if c.i >= 0 else ["-", "-"]
    return [c.a, c.b]


def _value(c):
    v = c.lower if isinstance(c, CertifiedMin) else c.value
    return float(v) if np.isfinite(v) else None


def _upper(c):
    v = c.upper if isinstance(c, CertifiedMin) else c.value
    return float(v) if np.isfinite(v) else None


def _time(c):
    return float(c.t)


def _predict(ctx: _Context) -> CertifiedPrediction | Prediction:
    """The exact nominal closed loop from e(0), certified between knots (:func:`certified_prediction`);
    when (7) fails the residual is a forcing term and the sampled prediction is not certified."""
    ms, dyn = ctx.ms, ctx.ms.dyn
    if ctx.ok("feasibility_7"):
        return certified_prediction(ctx.design, dyn.A, dyn.B, ms.top, ctx.e0, ms.formation, ctx.x0_leaders,
                                    ms.dist_index, ctx.horizon_s, ft=ctx.formation_track)
    Bbar, _ = input_transform(dyn.B)
    Pi = np.eye(dyn.n) - dyn.B @ Bbar

    def forcing(t):
        return (ms.formation.h(t) @ dyn.A.T - ms.formation.hdot(t)) @ Pi.T
    ctx.notes.append("condition (7) fails: the prediction integrates e' = A_cl e + (I - B Bbar)(A h - dh/dt) "
                     "(DOP853, rtol 1e-10, minima over samples, not certified); the tracking error does not converge to 0")
    return predict(ctx.design, dyn.A, dyn.B, ms.top, ctx.e0, ms.formation.h, ctx.x0_leaders, ms.dist_index,
                   ctx.horizon_s, forcing=forcing, hdot_fn=ms.formation.hdot, grid=(ctx.times, ctx.H, ctx.Hd))


def _prediction_check(ctx: _Context, pred) -> Check:
    ms, top = ctx.ms, ctx.ms.top
    need = ms.r_min + ctx.margin_m
    names = top.follower_names
    certified = isinstance(pred, CertifiedPrediction)
    intra = [(_md(c, names) if certified else c) for c in pred.intra]
    inter = _md(pred.inter, names) if certified else pred.inter
    bad = [f"group {top.group_names[k]}: {d.a}-{d.b} {d.value:.4g} m near t={d.t:.2f}s"
           for k, d in enumerate(intra) if not d.value > need]
    if np.isfinite(inter.value) and not inter.value > need:
        bad.append(f"between groups: {inter.a}-{inter.b} {inter.value:.4g} m near t={inter.t:.2f}s")
    intra_txt = ", ".join(f"{top.group_names[k]} {_fmt(d.value)}" for k, d in enumerate(intra))
    what = "certified min distance" if certified else "min distance over samples (NOT certified)"
    txt = (f"exact nominal trajectories over {ctx.horizon_s:g}s: {what} in group {intra_txt}; between groups "
           f"{_fmt(inter.value)}; final max ||e_i|| {pred.final_error:.3g}; need > r_min + margin = {need:g}")
    return Check("collision_predicted", not bad, txt if not bad else "predicted below r_min + margin: " + "; ".join(bad) + ". " + txt,
                 {"inter": inter.as_dict()})


def _certified_check(best: list[PairCertificate | None], names) -> Check:
    done = [c for c in best if c is not None]
    bad = [c for c in done if not c.ok]
    body = ", ".join(f"{c.group} {c.guaranteed_min_distance:.4g} m ({c.method}, radius {c.tolerable_radius:.3g})" for c in done)
    others = [names[k] for k, c in enumerate(best) if c is None]
    if others:
        body += ("; not certified here (the processes that fly them certify them): " + ", ".join(others[:8])
                 + (f" +{len(others) - 8} more" if len(others) > 8 else ""))
    what = "guaranteed for every t >= 0 and every initial error within the radius: gamma_k - c ||e_U(0)|| > r_min"
    return Check("collision_certified", not bad, (what + ": " + body) if not bad else
                 "fails for " + ", ".join(c.group for c in bad) + "; " + what + ": " + body)


def _bound_check(cid: str, bounds: list[GroupBound], what: str, fmt, gating: bool = True) -> Check:
    bad = [b for b in bounds if not b.ok]
    body = ", ".join(fmt(b) for b in bounds)
    return Check(cid, not bad, ((what + ": " + body) if not bad else
                 ("fails for " + ", ".join(b.group for b in bad) + "; " + what + ": " + body))
                 + ("" if gating else " (reported, does not gate)"), gating=gating)


# ----------------------------------------------------------------------------- the groups table
def _groups_table(ctx: _Context) -> list[dict]:
    """One row per group (name, followers, gamma_k certified and attained); the later steps add columns."""
    top = ctx.ms.top
    return [{"name": top.group_names[k], "followers": [top.follower_names[i] for i in top.members(k)],
             "gamma_k": ctx.gamma_k[k], "gamma_k_upper": ctx.gamma_k_upper[k]} for k in range(top.N)]
