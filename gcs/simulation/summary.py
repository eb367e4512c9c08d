"""What a simulated run says: ``summary.json`` (errors, certified minimum distances inside and between groups,
time below r_min, control effort, deviation from the continuous loop) and the arrays written
to ``timeseries.npz``/``.csv`` (:mod:`gcs.simulation.timeseries`). Pure: a SimResult in, dicts out.

Distances use the mission's distance components (positions, or the full state for paper-3d);
times in s; effort = int ||u||^2 dt. With the runtime safety filter (``simulate(safety=...)``,
``tvgf simulate --filter``) ``safety_filter`` counts its interventions (:func:`safety_summary`).
"""
from __future__ import annotations
import numpy as np

from gcs.simulation.loop import (CONTINUOUS_CHECK_MAX, INTERSAMPLE, SimResult, continuous_reference, inter_min_series, intersample, intra_pairs, pair_distances)
from gcs.core.certificate import formation_track, paper_bound, rigorous_bound
from gcs.core.sampled import SampledTrajectory, sampled_track
from gcs.core.separation import certified_min_between, certified_min_within
from gcs.core.formation import residual_7
from gcs.mission.loader import Mission


def _finite(v):
    v = float(v)
    return v if np.isfinite(v) else None


def summarize(ms: Mission, res: SimResult, continuous_check: bool = True) -> dict:
    """summary.json of a run (pure). Distances use ms.dist_index (positions; the whole state
    for paper-3d, as the paper's norm does); times in s; effort = int ||u||^2 dt."""
    top = ms.top
    di = ms.dist_index
    dt = res.dt
    E = res.errors(top.group_of)
    en = np.linalg.norm(E, axis=2)                                    # (T, M)
    # distances between ticks too (exact ZOH solution, `sub` points per step): a fast transient
    # can bring two followers together and apart again within one controller period
    T_, M_, n_ = res.X.shape
    sub = int(max(1, min(INTERSAMPLE, 4e6 // max(1, T_ * M_ * n_))))
    t, Xf = intersample(ms, res, sub)
    dtf = dt / sub
    P = Xf[..., di]
    pairs = intra_pairs(top.group_of)
    names = list(top.follower_names)
    # certified minima over the whole run: the exact ZOH solution between ticks (gcs.core.sampled.sampled_track)
    track = sampled_track(SampledTrajectory(res.times, res.X, res.U, res.times, res.X, res.U[:-1]), ms.dyn, di)
    cert = certified_min_within(track, [top.members(k) for k in range(top.N)])
    groups = {}
    below = {}
    for k, gname in enumerate(top.group_names):
        sel = np.flatnonzero(top.group_of[pairs[:, 0]] == k) if len(pairs) else np.array([], int)
        c = cert[k]
        if len(sel) == 0 or c.i < 0:
            groups[gname] = {"value": None, "a": None, "b": None, "t": None}
            below[gname] = 0.0
            continue
        groups[gname] = {"value": float(c.lower), "upper": float(c.upper), "a": names[c.i], "b": names[c.j], "t": float(c.t)}
        # time below r_min from the samples between ticks: each sample stands for the interval that follows it
        Dk = pair_distances(P, pairs[sel])                         # one group at a time (memory)
        below[gname] = float(dtf * np.count_nonzero(Dk[:-1].min(axis=1) < ms.r_min))
    inter = certified_min_between(track, top.group_of) if top.N > 1 else None
    inter_d = (None if inter is None or inter.i < 0
               else {"value": float(inter.lower), "upper": float(inter.upper), "a": names[inter.i], "b": names[inter.j],
                     "t": float(inter.t)})
    Ueff = res.U[:-1]
    effort_i = (np.linalg.norm(Ueff, axis=2) ** 2).sum(axis=0) * dt   # (M,) exact under ZOH

    res7, tres7 = residual_7(ms.dyn, ms.formation, res.times[:: max(1, len(res.times) // 2000)])
    feasible = bool(np.all(res7 <= 1e-8))
    tg = res.times
    # gamma_k (A2) certified over the run: the formation's own formulas on at most 2,001 uniform knots
    knots = np.linspace(float(tg[0]), float(tg[-1]), int(min(len(tg), 2001)))
    gamma_k = [c.lower for c in certified_min_within(formation_track(ms.formation, di, knots),
                                                     [top.members(k) for k in range(top.N)])]
    e0 = E[0]
    pb = paper_bound(res.design, top, e0, gamma_k, ms.r_min)
    rb = rigorous_bound(res.design, top, e0, gamma_k, ms.r_min)
    out = {
        "mission": ms.name,
        "file": ms.path,
        "controller": res.controller,
        "integrator": f"exact zero-order-hold discretisation, dt = {dt:g} s (sampled-data loop)",
        "dt": dt,
        "duration": float(res.times[-1] - res.times[0]),
        "steps": len(res.times) - 1,
        "distance_samples_per_step": sub,
        "r_min": ms.r_min,
        "distance_components": [ms.dyn.state_names[i] for i in di],
        "final_error_max": float(en[-1].max()),
        "final_error": {names[i]: float(en[-1, i]) for i in range(top.M)},
        "min_distance": {"groups": groups, "between_groups": inter_d},
        "time_below_rmin": below,
        "control_effort": float(effort_i.sum()),
        "control_effort_per_follower": {names[i]: float(effort_i[i]) for i in range(top.M)},
        "max_input_norm": float(np.linalg.norm(Ueff, axis=2).max()) if len(Ueff) else 0.0,
        "feasibility_7": {"holds": feasible, "max_residual": float(res7.max()),
                          "worst": names[int(np.argmax(res7))],
                          "note": None if feasible else
                          "condition (7) fails: u cannot cancel (I - B Bbar)(A h - dh/dt), the error keeps a residual"},
        "theorem1_at_t0": {b.group: {"e0_norm": b.e0_norm, "bound_paper": b.bound, "holds_paper": b.ok,
                                     "guaranteed_min_distance": rb[k].extra["guaranteed_min_distance"],
                                     "holds_rigorous": rb[k].ok}
                           for k, b in enumerate(pb)},
        "gamma_k": {top.group_names[k]: _finite(g) for k, g in enumerate(gamma_k)},
        "collision": bool(any(v > 0 for v in below.values())
                          or any(g["value"] is not None and g["value"] < ms.r_min for g in groups.values())),
        "wall_time_s": res.wall_time,
    }
    if res.apf is not None:
        out["apf"] = {"radius": res.apf.radius, "gain": res.apf.gain, "u_max": res.apf.u_max}
    out["safety_filter"] = safety_summary(ms, res)
    filtered = res.safety is not None and bool(res.safety.active.any())     # the filter changed the loop: no comparison
    if continuous_check and feasible and res.controller == "tvgf" and M_ * n_ <= CONTINUOUS_CHECK_MAX and not filtered:
        Xc = continuous_reference(ms, res.design, res.x_init, res.x0_leaders, res.times)
        out["continuous_loop_deviation"] = float(np.abs(res.X - Xc).max())
    return out


LARGEST = 5        # the largest interventions listed in summary.json


def safety_summary(ms: Mission, res: SimResult) -> dict:
    """The runtime safety filter's interventions (pure): ticks with an active filter (a CBF share changed
    some a_i), vehicle-ticks, the largest change ||a - a_nominal|| and the largest correction beyond the
    acceleration clip (m/s^2), ticks with slack (the CBF relaxed: the limits could not meet it), the
    filter's time per tick (s), and the LARGEST biggest corrections (t, follower, size)."""
    lg = res.safety
    if lg is None:
        return {"enabled": False}
    names = list(ms.top.follower_names)
    T = len(res.times)
    act = lg.active
    tick_act = act.any(axis=1)
    k_big = np.argsort(lg.correction, axis=None)[::-1][:LARGEST]
    largest = []
    for q in k_big:
        k, i = np.unravel_index(q, lg.correction.shape)
        if lg.correction[k, i] <= 0:
            break
        largest.append({"t": float(res.times[k]), "follower": names[i], "correction_m_s2": float(lg.correction[k, i]),
                        "change_m_s2": float(lg.change[k, i]), "slack_m_s2": float(lg.slack[k, i])})
    first = np.flatnonzero(tick_act)
    return {
        "enabled": True,
        "params": lg.params,
        "ticks": T,
        "ticks_active": int(tick_act.sum()),
        "fraction_active": float(tick_act.mean()) if T else 0.0,
        "vehicle_ticks_active": int(act.sum()),
        "first_active_t": float(res.times[first[0]]) if first.size else None,
        "ticks_active_per_follower": {names[i]: int(act[:, i].sum()) for i in range(len(names))},
        "max_change_m_s2": float(lg.change.max()) if lg.change.size else 0.0,
        "max_correction_m_s2": float(lg.correction.max()) if lg.correction.size else 0.0,
        "ticks_clipped": int(lg.clipped.any(axis=1).sum()),
        "ticks_with_slack": int((lg.slack > 0).any(axis=1).sum()),
        "max_slack_m_s2": float(lg.slack.max()) if lg.slack.size else 0.0,
        "filter_time_s": {"p50": float(np.percentile(lg.filter_s, 50)), "p99": float(np.percentile(lg.filter_s, 99)),
                          "max": float(lg.filter_s.max())} if T else None,
        "largest": largest,
    }


def record(ms: Mission, res: SimResult, every: int = 1, max_pairs: int | None = None) -> dict:
    """The arrays written to timeseries.npz/.csv (see gcs.simulation.timeseries), every ``every``-th sample.

    With ``max_pairs`` and more intra-group pairs than that, each group keeps only its
    max_pairs // N pairs that come closest during the run (``pairs`` says which). With the safety
    filter: ``filter_active`` (T, M) (a tick of the decimation window had the filter active on F),
    ``filter_correction`` (T, M) (its largest correction there, m/s^2) and ``u_nominal`` (T, M, m).
    """
    top = ms.top
    sl = slice(None, None, every)
    idx = np.arange(len(res.times))[sl]
    if idx[-1] != len(res.times) - 1:
        idx = np.append(idx, len(res.times) - 1)
    P = res.X[idx][..., ms.dist_index]
    pairs = intra_pairs(top.group_of)
    if max_pairs is not None and len(pairs) > max_pairs:
        keep = []
        per = max(1, max_pairs // top.N)
        for k in range(top.N):
            sel = np.flatnonzero(top.group_of[pairs[:, 0]] == k)
            if len(sel):
                dmin = pair_distances(P, pairs[sel]).min(axis=0)
                keep.extend(sel[np.argsort(dmin)[:per]])
        pairs = pairs[np.sort(np.asarray(keep, dtype=int))]
    extra = {}
    if res.safety is not None:
        lg = res.safety
        starts = np.concatenate([[0], idx[:-1] + 1])       # sample q stands for ticks (idx[q-1], idx[q]]
        extra = {"filter_active": np.logical_or.reduceat(lg.active, starts, axis=0),
                 "filter_correction": np.maximum.reduceat(lg.correction, starts, axis=0),
                 "u_nominal": lg.U_nominal[idx]}
    return {
        **extra,
        "t": res.times[idx], "x": res.X[idx], "h": res.H[idx], "e": res.errors(top.group_of)[idx],
        "u": res.U[idx], "x_leaders": res.XL[idx], "dist": pair_distances(P, pairs), "pairs": pairs,
        "dist_inter_min": inter_min_series(P, top.group_of),
        "follower_names": np.array(top.follower_names), "leader_names": np.array(ms.leader_names),
        "group_of": top.group_of, "state_names": np.array(ms.dyn.state_names),
    }


def clean_json(o):
    """inf/nan -> None, numpy -> python, recursively (summary.json is strict JSON)."""
    if isinstance(o, dict):
        return {str(k): clean_json(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [clean_json(v) for v in o]
    if isinstance(o, np.ndarray):
        return clean_json(o.tolist())
    if isinstance(o, (np.floating, float)):
        return float(o) if np.isfinite(o) else None
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    return o
