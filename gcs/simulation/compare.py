"""Section 4.1.3 / Fig. 8 of the paper: group 1 three ways (initial errors that meet (10), the paper's
draw until one collides, and the APF baseline from that violating start).

Pure: a mission and a design in, initial states and per-case metrics out.
"""
from __future__ import annotations
from pathlib import Path
import numpy as np

from gcs.simulation.loop import (DEFAULT_DT, INTERSAMPLE, SimResult, intersample, intra_pairs, pair_distances, simulate)
from gcs.core.certificate import formation_separation, paper_bound
from gcs.core.design import Design
from gcs.core.formation import residual_7
from gcs.errors import MissionError
from gcs.mission.loader import Mission, load_mission


def _compare_mission(ms: Mission) -> tuple[Mission, str | None]:
    """The mission --compare runs: the given one if (7) holds, else its ``-corrected`` sibling."""
    res7, _ = residual_7(ms.dyn, ms.formation, np.linspace(0.0, ms.horizon, 301))
    if np.all(res7 <= 1e-8):
        return ms, None
    p = Path(ms.path)
    sib = p.with_name(p.stem + "-corrected" + p.suffix)
    if not sib.is_file():
        raise MissionError(ms.path, "groups", "condition (7) fails, so (10) says nothing; --compare needs a feasible "
                           f"formation (no {sib.name} next to it to fall back on)")
    ms2 = load_mission(sib)
    note = (f"{p.name} violates condition (7) (max residual {res7.max():.3g}), so Theorem 1 cannot apply to it; "
            f"--compare uses {sib.name} instead (same A, B, topology and r_min; formation completed so that (7) "
            f"holds, leaders 60 apart)")
    return ms2, note


def compare_cases(ms: Mission, des: Design, seed: int, dt: float = DEFAULT_DT, duration: float | None = None,
                  group: int = 0, tries: int = 200):
    """Initial states for group ``group``: (a) meeting (10), (b) violating it with a predicted
    collision. Returns (x_ok, x_bad, info); other groups keep the mission's initial states.

    (a) e_k(0) = 0.5 * bound(10) * a random unit direction (seeded);
    (b) Section 4.1's draw around the leader, x_i(0) = x_0k(0) + [5w, w, 5w] (w ~ U(-0.5, 0.5)),
        redrawn (seed+1, seed+2, ...) until the followers start more than r_min apart and
        the simulated loop (same dt, distances between ticks included) has a pair of the group
        within r_min later (Fig. 8(a)); if none in ``tries`` draws, the closest one is used
        and info says so.
    """
    from gcs.simulation.montecarlo import distribution_for
    top = ms.top
    duration = ms.horizon if duration is None else duration
    mem = top.members(group)
    H0 = ms.formation.h(0.0)
    seps = formation_separation(ms.formation.h(np.linspace(0, ms.horizon, 601))[..., ms.dist_index], top,
                                np.linspace(0, ms.horizon, 601))
    gamma_k = [s.value for s in seps]
    e_mis = ms.x_init - ms.x0_leaders[top.group_of] - H0
    bound = paper_bound(des, top, e_mis, gamma_k, ms.r_min)[group].bound
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(len(mem), ms.dyn.n))
    x_ok = ms.x_init.copy()
    x_ok[mem] = ms.x0_leaders[group] + H0[mem] + 0.5 * bound * d / np.linalg.norm(d)
    scale = distribution_for(ms, "paper", None).follower_scale if ms.dyn.preset != "paper-3d" else np.array([5.0, 1.0, 5.0])
    best = None
    for q in range(tries):
        r = np.random.default_rng(seed + 1 + q)
        x = ms.x_init.copy()
        x[mem] = ms.x0_leaders[group] + rng_w(r, len(mem), ms.dyn.n) * scale
        P0 = x[mem][:, ms.dist_index]
        d0 = np.linalg.norm(P0[:, None, :] - P0[None, :, :], axis=2)[np.triu_indices(len(mem), 1)]
        if d0.size and d0.min() <= ms.r_min:
            continue                     # already within r_min at t = 0: no controller could help
        res = simulate(ms, duration, dt, "tvgf", x_init=x, des=des, path="vectorised")
        v = _group_metrics(ms, res, group)["min_distance"]
        if best is None or v < best[0]:
            best = (v, x, seed + 1 + q)
        if v <= ms.r_min:
            break
    info = {"bound_paper": bound, "e0_norm_ok": 0.5 * bound,
            "violating_seed": best[2], "violating_predicted_min": best[0],
            "violating_collides": bool(best[0] <= ms.r_min),
            "e0_norm_violating": float(np.linalg.norm((best[1] - ms.x0_leaders[top.group_of] - H0)[mem]))}
    return x_ok, best[1], info


def rng_w(r: np.random.Generator, rows: int, n: int) -> np.ndarray:
    """w ~ U(-0.5, 0.5), (rows, n)."""
    return r.uniform(-0.5, 0.5, size=(rows, n))


def _group_metrics(ms: Mission, res: SimResult, group: int) -> dict:
    top = ms.top
    mem = top.members(group)
    pairs = intra_pairs(top.group_of)
    sel = [p for p in range(len(pairs)) if top.group_of[pairs[p, 0]] == group]
    tf, Xf = intersample(ms, res, INTERSAMPLE)
    D = pair_distances(Xf[..., ms.dist_index], pairs[sel])
    flat = int(np.argmin(D))
    ti, _ = divmod(flat, D.shape[1])
    E = res.errors(top.group_of)[:, mem]
    return {"min_distance": float(D.min()), "t_min": float(tf[ti]),
            "time_below_rmin": float(res.dt / INTERSAMPLE * np.count_nonzero(D[:-1].min(axis=1) < ms.r_min)),
            "final_error": float(np.linalg.norm(E[-1], axis=1).max()),
            "control_effort": float((np.linalg.norm(res.U[:-1, mem], axis=2) ** 2).sum() * res.dt)}
