"""summary.json of a flight: ``tvgf simulate``'s fields plus the flight's own.

Criterion: the formation is *reached* when the flight completed its formation phase, every
follower's final position tracking error ||p_i - h_i,p - p_0k|| (its mean over the last
``FINAL_WINDOW_S`` of the formation: one tick's error on a real vehicle is mostly its autopilot's
hold noise) is at most ``tolerance_m``, no distance between followers went below r_min, and no
group was held by a safety policy (:class:`gcs.bridge.supervisor.Supervisor`, the loop's period
:mod:`gcs.bridge.period_monitor`). Units: m, s, m/s^2; times are formation time.
"""
from __future__ import annotations

import math
import os

import numpy as np

from gcs.bridge.ticker import FINAL_WINDOW_S, STREAM_GAP_LIMIT_S

__all__ = ["build_summary"]


def _f(x):
    try:
        x = float(x)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _nanmax(a):
    a = np.asarray(a, dtype=float)
    if a.size == 0 or np.all(np.isnan(a)):
        return None
    return float(np.nanmax(a))


def build_summary(f, status: str, exit_code: int) -> dict:
    ms, opt, tk, sup = f.ms, f.opt, f.ticker, f.supervisor
    gnames = ms.top.group_names
    M = ms.top.M
    final = tk.final_errors()
    fe, fx = final if final is not None else (np.full(M, np.nan), np.full(M, np.nan))
    last = tk.last_err if tk.last_err is not None else np.full(M, np.nan)
    mon_f = sup.monitor_followers if sup is not None else None
    mon_a = sup.monitor_all if sup is not None else None
    below = sup.below_rmin() if sup is not None else False
    own = np.asarray(getattr(f, "own_followers", np.arange(M)), dtype=int)   # sharded: ours only
    if len(own) < M:
        fe, fx, last = (np.where(np.isin(np.arange(M), own), a, np.nan) for a in (fe, fx, last))
    fmax = _nanmax(fe[own]) if len(own) else None
    # a group a safety policy held (a stale leader or vehicle, r_min, the geofence, the loop's period)
    # did not fly its formation to the end, wherever it stands
    held = bool(sup.held_groups) if sup is not None else False
    reached = bool(f.formation_started and f.formation_end_t is not None and fmax is not None
                   and not np.isnan(fe[own]).any() and fmax <= opt.tolerance_m and not below and not held)
    link = f.transport.stats(f.vehicles) if f.transport is not None else {}
    link.update({
        "setpoints_sent": sum(v.setpoints_sent for v in f.vehicles),
        "setpoint_gap_max": max((v.max_setpoint_gap_s for v in f.vehicles), default=0.0),
        "setpoint_gaps_over_100ms": sum(v.setpoint_gaps_over_100ms for v in f.vehicles),
        "setpoint_gap_limit": STREAM_GAP_LIMIT_S,
        "signed": opt.key is not None,
        "rejected_messages": {v.name: dict(v.rejected) for v in f.vehicles if v.rejected},
        # what each vehicle was asked for (gcs.bridge.streams): requests per message, the origin's, what
        # never came (unavailable) and the unread streams turned off
        "requests": {v.name: v.requests.summary() for v in f.vehicles if v.requests is not None},
        "origin_changes_refused": {v.name: v.origin_refused for v in f.vehicles if v.origin_refused},
    })
    loop = tk.figures()
    loop["scheduling"] = f.scheduling
    out = {
        "mission": ms.name,
        "backend": opt.backend.value,
        "status": status,
        "exit_code": exit_code,
        "formation_reached": reached,
        "tolerance": opt.tolerance_m,
        "r_min": ms.r_min,
        "criterion": "formation reached: final_position_error_max <= tolerance (m), no follower "
                     "distance below r_min and no group held by a safety policy; "
                     f"final = mean over the last {FINAL_WINDOW_S:g} s of the formation",
        "final_window_s": FINAL_WINDOW_S,
        "final_position_error_max": fmax,
        "final_position_error": {ms.top.follower_names[i]: _f(fe[i]) for i in own},
        "final_error_group": {gnames[k]: _nanmax(fe[ms.top.members(k)]) for k in range(ms.top.N)
                              if np.isin(ms.top.members(k), own).any()},
        "final_position_error_last_tick": {ms.top.follower_names[i]: _f(last[i]) for i in own},
        "final_error_max": _nanmax(fx[own]) if len(own) else None,
        "final_error": {ms.top.follower_names[i]: _f(fx[i]) for i in own},
        "min_distance": {
            "groups": {gnames[k]: mon_f.min_group[k] for k in range(ms.top.N)} if mon_f else {},
            "between_groups": mon_f.min_between if mon_f else None,
        },
        "min_distance_vehicles": {
            "groups": {gnames[k]: mon_a.min_group[k] for k in range(ms.top.N)} if mon_a else {},
            "between_groups": mon_a.min_between if mon_a else None,
        },
        "time_below_rmin": {gnames[k]: float(mon_f.time_below[k]) if mon_f else 0.0 for k in range(ms.top.N)},
        "time_below_rmin_between": float(mon_f.time_below_between) if mon_f else 0.0,
        "control_effort": tk.effort if tk is not None else 0.0,
        "duration": f.formation_end_t if f.formation_end_t is not None else (f.t() if f.t_form is not None else 0.0),
        "rate": opt.rate_hz,
        "altitude": opt.altitude_m,
        "setpoint": opt.setpoint.value,
        "clipped_ticks": {v.name: v.clipped_ticks for v in f.vehicles if v.role == "follower"},
        "clipping_note": "clipped setpoints void the Theorem 1 guarantee for the ticks concerned",
        "preflight": f.preflight,
        "forced": f.forced,
        "held_groups": {("geofence" if k < 0 else gnames[k]): r for k, r in (sup.held_groups if sup else {}).items()},
        "failsafes": [{"t": e["t"], "vehicle": e["vehicle"], "reason": e["text"]} for e in f.failsafes],
        "link": link,
        "loop": loop,
        "autopilot": {v.name: (v.autopilot.kind if v.autopilot else None) for v in f.vehicles},
        "formation_mode": dict(f.formation_modes),
        "landed_at_end": {v.name: bool(v.landed()) for v in f.vehicles if v.heartbeat_time_s is not None},
        "armed_at_end": [v.name for v in f.vehicles if v.armed],
        "mode_at_end": {v.name: v.mode_name for v in f.vehicles if v.heartbeat_time_s is not None},
        "run_folder": os.path.abspath(f.rec.folder),
    }
    out["safety_filter"] = safety_block(f)
    lag = getattr(getattr(f, "formation_loop", None), "lag", None)
    if lag is not None:                 # --setpoint-lead auto: the leads flown and estimated per follower
        out["setpoint_lead"] = {"adaptive": True, **lag.summary()}
    if getattr(f, "share", None) is not None:
        out["shard"] = shard_block(f)
    out.update(opt.extra_summary)
    return out


def _q(a, p):
    a = np.asarray(a, dtype=float)
    a = a[np.isfinite(a)]
    return float(np.percentile(a, p)) if a.size else None


def shard_block(f) -> dict:
    """summary.json ``shard`` (sharded flights, :mod:`gcs.bridge.share`): the partition and what this
    shard flew, the barriers (s waited per phase), the common formation start (``t0_wall`` UNIX s,
    who proposed it; ``formation_start_wall`` when this shard's t = 0 came), the clock offsets per
    other shard (s, :meth:`Share.clock`), the age of the needed remote agents' shared states at our
    ticks (t - stamp, s; ``never`` ticks without one; ``certified`` the oldest the preflight certified
    the loop with, share latency + one period, and ``over_certified`` how many were older), the stale rule's drops (follower -> groups
    dropped whole, first/last t, ticks), the formation t at which a shard was found silent
    (nothing for ``stale_after``), how long ago each was last heard when the summary was written
    (s) and the data plane's counters (:meth:`Share.counters`)."""
    so, sh, tk, ms = f.opt.shard, f.share, f.ticker, f.ms
    names, gn = ms.top.follower_names, ms.top.group_names
    ages = np.asarray(tk.remote_age_s, dtype=float)
    return {
        "name": so.name,
        "partition": so.spec,
        "partition_from": so.source,
        "shards": list(f.partition.shards),
        "own_followers": [names[i] for i in f.own_followers],
        "own_vehicles": [v.name for v in f.vehicles],
        "needs": sorted(f.needs),
        "listen": list(so.listen), "connect": list(so.connect), "batch": so.batch,
        "signed": so.key is not None,                  # --share-key (the key itself is never written)
        "barrier_timeout_s": so.barrier_timeout_s,
        "share_latency_certified_s": so.share_latency_s,
        "barriers_s": dict(f.barriers),
        **f.shard_record,
        "formation_start_wall": f.formation_start_wall,
        "clock": sh.clock(),
        "formation_clock": None if f.drift is None else f.drift.summary(),
        "remote_age_s": {"p50": _q(ages, 50), "p99": _q(ages, 99), "max": _q(ages, 100), "n": int(ages.size),
                         "never": int(np.isinf(ages).sum()), "certified": tk.remote_age_certified_s,
                         "over_certified": tk.remote_over_certified},
        "stale_rule": {names[i]: {"groups": [gn[k] for k in sorted(d["groups"])], "first_t": d["first_t"],
                                  "last_t": d.get("last_t"), "ticks": d["ticks"]}
                       for i, d in sorted(tk.stale_drops.items())},
        "silent_peers_t": dict(tk.silent_peers),
        "last_heard_s_ago": {k: (None if v is None else round(v, 3)) for k, v in sh.silence().items()},
        "counters": sh.counters(),
    }


def safety_block(f) -> dict:
    """summary.json ``safety_filter``: what the runtime filter did (gcs.bridge.ticker.SafetyStage), or
    that it was turned off (``--no-filter``: recorded as an unsafe choice, as the override event says)."""
    st = f.ticker.safety if f.ticker is not None else None
    if st is not None:
        return st.summary()
    if not f.opt.safety_filter:
        return {"enabled": False, "unsafe": True,
                "note": "turned off with --no-filter: nothing kept the vehicles r_min apart before a breach"}
    return {"enabled": True, "ticks": 0, "note": "no formation tick ran"}
