"""Monte Carlo over initial conditions: how conservative is Theorem 1's condition (10)?

For each of R runs an initial condition is drawn (:class:`InitialDistribution`), and

* the paper's condition (10) and the rigorous Lyapunov (14) bound are evaluated at t = 0
  (:func:`gcs.certificate.paper_bound`, :func:`gcs.certificate.rigorous_bound`);
* the nominal continuous closed loop is predicted exactly. The errors obey
  e' = (I (x) A + L1 (x) B K) e (+ w(t) if (7) fails), linear and autonomous, so with
  Phi = expm(A_cl dt) one step is E_{k+1} = E_k Phi^T for *all runs at once*; the forced
  part w (the same for every run, as it depends on h only) is integrated once and added.
  Positions x_i = e_i + x_0k + h_i on a uniform grid (``samples`` points over the
  horizon, 601 by default: dt = 0.05 s over 30 s); runs whose grid minimum lies within
  10 % of r_min, and every run that would contradict Theorem 1, are recomputed on a grid
  ``refine`` (8) times finer up to the latest time such a run's grid minimum occurred, so
  grid resolution does not decide a verdict near r_min.

Run r draws from ``numpy.random.default_rng(seed + r)``: ``tvgf simulate MISSION --seed
S+r`` replays run r (same initial states) in the sampled-data simulator.

A contradiction of Theorem 1 is a group k for which (10) holds and yet two of its
followers come within r_min (the theorem's hypotheses (7) and Assumptions 2-6 holding).
Every such run is kept and reported with its seed.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.linalg as sla
import yaml

from gcs.core.certificate import _forced_error_trajectory, formation_separation, paper_bound, rigorous_bound
from gcs.core.choices import DrawMode
from gcs.core.design import Design
from gcs.core.dynamics import input_transform
from gcs.core.formation import residual_7
from gcs.mission.loader import Mission

__all__ = ["InitialDistribution", "distribution_for", "MonteCarloResult", "run_montecarlo"]


@dataclass(frozen=True)
class InitialDistribution:
    """Initial states with independent w ~ U(-0.5, 0.5) per component.

    mode "paper": Section 4.1's draw, absolute: x_i(0) = follower_scale * w
        (the paper: [5w, w, 5w]) and x_0k(0) = leader_scale * w ([w, w, w]); leaders keep
        the mission's x_0k(0) if leader_scale is None.
    mode "slots": around each follower's formation slot: x_i(0) = x_0k(0) + h_i(0) +
        follower_scale * w, leaders at the mission's x_0k(0).
    The draw order (followers (M, n) then leaders (N, n)) is the mission loader's, so
    mode "paper" with the mission's seed reproduces the mission's own initial states.
    """

    mode: DrawMode
    follower_scale: np.ndarray
    leader_scale: np.ndarray | None = None

    def draw(self, ms: Mission, seed: int, h0: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(x_init (M, n), x0_leaders (N, n)) for one run; h0 = h(0) (M, n) if already known."""
        rng = np.random.default_rng(seed)
        M, n, N = ms.top.M, ms.dyn.n, ms.top.N
        w = rng.uniform(-0.5, 0.5, size=(M, n)) * self.follower_scale
        if self.leader_scale is not None:
            xL = rng.uniform(-0.5, 0.5, size=(N, n)) * self.leader_scale
        else:
            xL = ms.x0_leaders.copy()
        if self.mode == "paper":
            return w, xL
        return xL[ms.top.group_of] + (ms.formation.h(0.0) if h0 is None else h0) + w, xL

    def describe(self) -> str:
        fs = ", ".join(f"{v:g}" for v in self.follower_scale)
        if self.mode == "paper":
            ls = "mission's" if self.leader_scale is None else "[" + ", ".join(f"{v:g}" for v in self.leader_scale) + "] * w"
            return f"paper: x_i(0) = [{fs}] * w, x_0k(0) = {ls}, w ~ U(-0.5, 0.5)"
        return f"slots: x_i(0) = x_0k(0) + h_i(0) + [{fs}] * w, w ~ U(-0.5, 0.5)"


def mission_random_spec(ms: Mission) -> dict | None:
    """The mission file's ``initial.random`` block (seed, scales), or None."""
    try:
        data = yaml.safe_load(Path(ms.path).read_text(encoding="utf-8"))
        spec = (data.get("initial") or {}).get("random")
        return dict(spec) if spec else None
    except (OSError, AttributeError, yaml.YAMLError):
        return None


def distribution_for(ms: Mission, mode: str | None = None, scale: list[float] | None = None) -> InitialDistribution:
    """Default: the mission's ``initial.random`` (the paper's distribution) if it has one,
    else "slots" with unit scale; ``mode`` / ``scale`` override."""
    spec = mission_random_spec(ms)
    n = ms.dyn.n
    mode = DrawMode(mode) if mode is not None else (DrawMode.PAPER if spec else DrawMode.SLOTS)
    if scale is not None:
        fs = np.asarray(scale, float)
        if fs.size == 1:
            fs = np.full(n, float(fs[0]))
    elif spec and mode == "paper":
        fs = np.asarray(spec["follower_scale"], float)
    elif ms.dyn.preset == "paper-3d":
        fs = np.array([5.0, 1.0, 5.0])          # Section 4.1's shape of the draw
    else:
        fs = np.ones(n)
    ls = None
    if mode == "paper" and spec and spec.get("leader_scale") is not None:
        ls = np.asarray(spec["leader_scale"], float)
    return InitialDistribution(mode, fs, ls)


@dataclass
class MonteCarloResult:
    runs: int
    seed: int
    distribution: str
    theorem_applies: bool
    why_not: list[str]
    paper_ok: np.ndarray            # (R, N) (10) holds per group
    rigorous_ok: np.ndarray         # (R, N)
    min_intra: np.ndarray           # (R, N) predicted smallest distance per group
    min_inter: np.ndarray           # (R,) between groups
    final_error: np.ndarray         # (R,)
    contradictions: list[dict] = field(default_factory=list)
    rigorous_violations: list[dict] = field(default_factory=list)
    rechecked: int = 0

    def summary(self, r_min: float, group_names) -> dict:
        R = self.runs
        coll = self.min_intra <= r_min                      # (R, N)
        paper_all = self.paper_ok.all(axis=1)
        free = ~coll.any(axis=1)
        fails_free = (~self.paper_ok) & (~coll)
        per_group = {}
        for k, g in enumerate(group_names):
            nf = int((~self.paper_ok[:, k]).sum())
            per_group[g] = {
                "paper_holds": int(self.paper_ok[:, k].sum()),
                "rigorous_holds": int(self.rigorous_ok[:, k].sum()),
                "collision_free": int((~coll[:, k]).sum()),
                "paper_fails_but_collision_free": int(fails_free[:, k].sum()),
                "fraction_of_failures_collision_free": (float(fails_free[:, k].sum()) / nf) if nf else None,
                "min_distance_over_runs": float(np.min(self.min_intra[:, k])),
            }
        nfa = int((~paper_all).sum())
        return {
            "runs": R, "seed": self.seed, "seeds": f"run r uses seed {self.seed} + r",
            "distribution": self.distribution,
            "theorem1_applies": self.theorem_applies, "theorem1_not_applicable_because": self.why_not,
            "paper_condition_holds": int(paper_all.sum()),
            "rigorous_bound_holds": int(self.rigorous_ok.all(axis=1).sum()),
            "prediction_collision_free": int(free.sum()),
            "prediction_collision_free_between_groups": int((self.min_inter > r_min).sum()),
            "paper_fails_but_collision_free": int(((~paper_all) & free).sum()),
            "fraction_of_paper_failures_collision_free": (float(((~paper_all) & free).sum()) / nfa) if nfa else None,
            "contradictions_of_theorem1": self.contradictions,
            "rigorous_bound_violations": self.rigorous_violations,
            "runs_rechecked_with_refinement": self.rechecked,
            "final_error_max_over_runs": float(self.final_error.max()),
            "per_group": per_group,
        }


def run_montecarlo(ms: Mission, des: Design, runs: int, seed: int, dist: InitialDistribution,
                   horizon: float | None = None, samples: int = 601, refine: int = 8, chunk: int = 200, progress=None) -> MonteCarloResult:
    """R runs of the exact nominal prediction, batched (see module doc). Pure."""
    dyn, top = ms.dyn, ms.top
    A, B = dyn.A, dyn.B
    M, n, N = top.M, dyn.n, top.N
    H_ = ms.horizon if horizon is None else float(horizon)
    times = np.linspace(0.0, H_, samples)
    dt = times[1] - times[0]
    di = ms.dist_index
    Acl = np.kron(np.eye(M), A) + np.kron(top.L1, B @ des.K)
    PhiT = sla.expm(Acl * dt).T
    AdT = sla.expm(A * dt).T
    Hall = ms.formation.h(times)                                 # (T, M, n)
    res7, _ = residual_7(dyn, ms.formation, times[::4])
    feasible = bool(np.all(res7 <= 1e-8))
    forcing = None
    Ef = np.zeros((samples, M, n))
    if not feasible:
        Bbar, _ = input_transform(B)
        Pi = np.eye(n) - B @ Bbar

        def forcing(t):
            return (ms.formation.h(t) @ A.T - ms.formation.hdot(t)) @ Pi.T
        # one error-controlled solve on the fine grid serves both passes (coarse = every refine-th)
        fine_all = np.linspace(0.0, H_, (samples - 1) * refine + 1)
        Ef_all = _forced_error_trajectory(des, A, B, top, np.zeros((M, n)), fine_all, forcing)
        Ef = Ef_all[::refine]
    seps = formation_separation(Hall[..., di], top, times)
    gamma_k = [s.value for s in seps]
    why = []
    if not feasible:
        why.append("condition (7) fails")
    if not all(g > ms.r_min for g in gamma_k):
        why.append("Assumption 2 fails (gamma_k <= r_min)")
    if not des.hurwitz:
        why.append("closed loop not Hurwitz")
    applies = not why

    paper_ok = np.zeros((runs, N), bool)
    rig_ok = np.zeros((runs, N), bool)
    X0s = np.empty((runs, M, n))
    XLs = np.empty((runs, N, n))
    h0 = Hall[0]
    for r in range(runs):
        X0s[r], XLs[r] = dist.draw(ms, seed + r, h0=h0)
        e0 = X0s[r] - XLs[r][top.group_of] - h0
        paper_ok[r] = [b.ok for b in paper_bound(des, top, e0, gamma_k, ms.r_min)]
        rig_ok[r] = [b.ok for b in rigorous_bound(des, top, e0, gamma_k, ms.r_min)]
    min_intra, min_inter, final, t_min = _batched_minima(ms, des, X0s, XLs, times, Hall, Ef, chunk, progress)

    # borderline and contradicting runs again on a grid `refine` times finer
    coll = min_intra <= ms.r_min
    border = np.abs(min_intra - ms.r_min) <= 0.1 * ms.r_min
    todo = np.flatnonzero((border | (paper_ok & coll) | (rig_ok & coll)).any(axis=1))
    if len(todo):
        # the fine grid runs up to the latest coarse minimum of the runs re-checked (+ one step):
        # as in certificate.predict, the minimum is refined where the grid found it
        t_hi = min(H_, float(t_min[todo].max()) + dt)
        steps_hi = max(1, int(np.ceil(t_hi / dt)))
        fine = np.linspace(0.0, steps_hi * dt, steps_hi * refine + 1)
        Ef_f = np.zeros((len(fine), M, n)) if forcing is None else Ef_all[:len(fine)]
        mi2, mo2, _, _ = _batched_minima(ms, des, X0s[todo], XLs[todo], fine, ms.formation.h(fine), Ef_f, chunk, None)
        min_intra[todo] = np.minimum(min_intra[todo], mi2)
        min_inter[todo] = np.minimum(min_inter[todo], mo2)
    contra, rviol = [], []
    coll = min_intra <= ms.r_min
    for r, k in zip(*np.nonzero(paper_ok & coll)):
        e0 = X0s[r] - XLs[r][top.group_of] - Hall[0]
        b = paper_bound(des, top, e0, gamma_k, ms.r_min)[k]
        contra.append({"run": int(r), "seed": int(seed + r), "group": top.group_names[k],
                       "e0_norm": b.e0_norm, "bound_paper": b.bound, "min_distance": float(min_intra[r, k]),
                       "theorem1_applies": applies})
    for r, k in zip(*np.nonzero(rig_ok & coll)):
        rviol.append({"run": int(r), "seed": int(seed + r), "group": top.group_names[k],
                      "min_distance": float(min_intra[r, k])})
    return MonteCarloResult(runs=runs, seed=seed, distribution=dist.describe(), theorem_applies=applies, why_not=why,
                            paper_ok=paper_ok, rigorous_ok=rig_ok, min_intra=min_intra, min_inter=min_inter,
                            final_error=final, contradictions=contra, rigorous_violations=rviol, rechecked=len(todo))


def _batched_minima(ms: Mission, des: Design, X0s: np.ndarray, XLs: np.ndarray, times: np.ndarray,
                    Hall: np.ndarray, Ef: np.ndarray, chunk: int, progress):
    """Exact nominal prediction of R runs on the uniform grid ``times``, batched.

    X0s (R, M, n), XLs (R, N, n) initial states; Hall (T, M, n) formation; Ef (T, M, n) the
    forced error (zero when (7) holds). Returns smallest intra-group distance (R, N),
    smallest inter-group distance (R,), final max ||e_i|| (R,), time of each intra-group
    minimum (R, N).
    """
    dyn, top = ms.dyn, ms.top
    A, B = dyn.A, dyn.B
    M, n, N = top.M, dyn.n, top.N
    runs = len(X0s)
    di = ms.dist_index
    dt = times[1] - times[0]
    Acl = np.kron(np.eye(M), A) + np.kron(top.L1, B @ des.K)
    PhiT = sla.expm(Acl * dt).T
    AdT = sla.expm(A * dt).T
    ia, ib = np.triu_indices(M, 1)
    same = top.group_of[ia] == top.group_of[ib]
    pa, pb, pg = ia[same], ib[same], top.group_of[ia[same]]
    qa, qb = ia[~same], ib[~same]
    min_intra = np.full((runs, N), np.inf)
    t_min = np.zeros((runs, N))
    min_inter = np.full(runs, np.inf)
    final = np.zeros(runs)
    for s in range(0, runs, chunk):
        R = min(chunk, runs - s)
        E = (X0s[s:s + R] - XLs[s:s + R][:, top.group_of] - Hall[0]).reshape(R, M * n)
        XL = XLs[s:s + R].copy()
        mi = np.full((R, len(pa)), np.inf)
        mk = np.zeros((R, len(pa)), dtype=int)
        mo = np.full(R, np.inf)
        for k in range(len(times)):
            if k:
                E = E @ PhiT
                XL = XL @ AdT
            Pos = (E.reshape(R, M, n) + Ef[k] + XL[:, top.group_of] + Hall[k])[..., di]   # (R, M, d)
            if len(pa):
                d = np.sqrt(((Pos[:, pa] - Pos[:, pb]) ** 2).sum(axis=2))
                lower = d < mi
                mi = np.where(lower, d, mi)
                mk = np.where(lower, k, mk)
            if len(qa):
                mo = np.minimum(mo, np.sqrt(((Pos[:, qa] - Pos[:, qb]) ** 2).sum(axis=2)).min(axis=1))
        final[s:s + R] = np.linalg.norm(E.reshape(R, M, n) + Ef[-1], axis=2).max(axis=1)
        for k in range(N):
            sel = pg == k
            if sel.any():
                q = np.argmin(mi[:, sel], axis=1)
                min_intra[s:s + R, k] = mi[:, sel][np.arange(R), q]
                t_min[s:s + R, k] = times[mk[:, sel][np.arange(R), q]]
        min_inter[s:s + R] = mo
        if progress is not None:
            progress(s + R)
    return min_intra, min_inter, final, t_min
