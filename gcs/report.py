"""Figures of a recorded flight, and the flight against the ideal simulation of the same mission.

``tvgf report RUN`` reads a run folder of ``tvgf fly``/``tvgf demo`` (ticks.csv, summary.json,
mission.yaml, preflight-hover.json), rebuilds the follower states x_i(t), h_i(t), the leaders'
x_0k(t) and the inputs u_i(t) of the formation phase, and draws with :mod:`gcs.simulation.plots` the same
figures as ``tvgf simulate`` (trajectories, snapshots, errors, distances). It then simulates the
mission (``gcs.simulation.loop``, exact sampled-data loop at the flight's loop period) from the measured
hover states the flight started from, draws the same figures for it, and one comparison figure
(tracking error and smallest distances, flight against ideal). Output: RUN/report/ (or --out).
"""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from gcs.errors import InputError
from gcs.mission.loader import load_mission

__all__ = ["load_run", "load_runs", "shard_folders", "flight_figures", "flight_record", "flight_stats",
           "compare_figure"]

AXIS = {"north": "n", "east": "e", "down": "d"}
VEL = {"north": "vn", "east": "ve", "down": "vd"}


def load_run(folder: str):
    """(mission, summary, rows of the formation phase as dict of float arrays, hover preflight)."""
    run = Path(folder)
    if not run.is_dir():
        raise InputError(f"{folder}: expected a run folder of tvgf fly (not found)")
    killed = not (run / "summary.json").exists() and (run / "shard.json").exists()
    need = ["ticks.csv", "mission.yaml"] + ([] if killed else ["summary.json"])
    missing = [f for f in need if not (run / f).exists()]
    if missing:
        raise InputError(f"{folder}: not a complete run folder (missing {', '.join(missing)})")
    ms = load_mission(run / "mission.yaml")
    summ = _died_summary(run, ms) if killed else json.loads((run / "summary.json").read_text())
    pre = json.loads((run / "preflight-hover.json").read_text()) if (run / "preflight-hover.json").exists() else None
    with open(run / "ticks.csv", newline="") as fh:
        rd = csv.reader(fh)
        head = next(rd)
        rows = [r for r in rd if len(r) == len(head) and r[head.index("phase")] == "formation"]
    if len(rows) < 2:
        raise InputError(f"{folder}: ticks.csv has no formation phase (the flight did not start the formation)")
    cols = {}
    for j, name in enumerate(head):
        if name == "phase" or name.endswith(".state"):
            continue
        cols[name] = np.array([float(r[j]) if r[j] not in ("", "nan") else math.nan for r in rows])
    return ms, summ, cols, pre


def _died_summary(run: Path, ms) -> dict:
    """The summary of a shard whose process died before writing summary.json (SIGKILL, a crash, the
    machine): its shard.json (written at t0: name, partition, t0, what it flew), ``status``
    ``died``, and its last event (events.jsonl is written line by line)."""
    try:
        block = json.loads((run / "shard.json").read_text())
    except (OSError, ValueError):
        raise InputError(f"{run}: shard.json is not JSON (the shard died before writing it whole)") from None
    if not isinstance(block, dict):
        raise InputError(f"{run}: shard.json: expected an object")
    last = None
    try:
        for line in (run / "events.jsonl").read_text().splitlines():
            try:
                last = json.loads(line)
            except ValueError:
                pass                                   # a line cut by the death
    except OSError:
        pass
    return {"mission": ms.name, "status": "died", "died": True, "shard": block,
            "last_event": last if isinstance(last, dict) else None,
            "note": "no summary.json: the process died before writing it; ticks.csv and events.jsonl are "
                    "what it recorded"}


def shard_folders(paths) -> list[Path]:
    """The run folders named by ``paths``: one run folder as it is; a folder without summary.json
    whose subfolders are run folders (the shards of one flight, ``tvgf fly --shard``): those, sorted."""
    paths = [Path(p) for p in paths]
    if len(paths) == 1 and paths[0].is_dir() and not (paths[0] / "summary.json").exists():
        subs = sorted(d for d in paths[0].iterdir() if d.is_dir() and
                      ((d / "summary.json").exists() or (d / "shard.json").exists()))
        if subs:
            return subs
    return paths


def load_runs(folders):
    """:func:`load_run` of one run folder, or of several shard run folders of one sharded flight merged
    into one record (every vehicle's columns on the first shard's formation times: the shards share
    the formation clock t, so the others' columns are interpolated linearly onto it). The shards must be of one flight: the same
    mission, partition and formation start t0 (summary.json ``shard``), each once. A shard whose
    process died (no summary.json, a shard.json written at t0) is merged from what it recorded, its
    columns NaN after its end, and named in ``died_shards``. The merged
    summary is the first whole shard's with ``shards`` (name -> summary); the record spans the formation
    times every shard that lived recorded (the others' ticks fall up to a tick later or earlier); the hover preflight's measured
    x_init and x0_leaders take each follower's and leader's row from the shard that flew it."""
    folders = [Path(f) for f in folders]
    runs = [load_run(str(f)) for f in folders]
    if len(runs) == 1:
        ms, summ, cols, _ = runs[0]
        missing = [nm for nm in ms.top.follower_names if f"{nm}.n" not in cols]
        if missing:
            b = summ.get("shard") if isinstance(summ.get("shard"), dict) else {}
            raise InputError(f"{folders[0]}: {'shard ' + str(b.get('name')) + ' of a sharded flight' if b else 'a run'}"
                             f" without {', '.join(missing)}: give every shard's run folder (tvgf report A B, or "
                             "the folder holding them)")
        return runs[0]
    blocks = [r[1].get("shard") for r in runs]
    bad = [str(f) for f, b in zip(folders, blocks) if not isinstance(b, dict)]
    if bad:
        raise InputError(f"{bad[0]}: not a shard's run folder (tvgf fly --shard); several run folders are merged "
                         "only when they are the shards of one flight")
    first = blocks[0]
    for f, b, r in zip(folders, blocks, runs):
        same_part = (b.get("partition_digest", b.get("partition"))
                     == first.get("partition_digest", first.get("partition")))
        if r[1].get("mission") != runs[0][1].get("mission") or not same_part \
                or b.get("t0_wall") != first.get("t0_wall"):
            raise InputError(f"{f}: not a shard of the same flight as {folders[0]} (mission, --shards and t0 differ)")
    names = [b.get("name") for b in blocks]
    if len(set(names)) != len(names):
        raise InputError(f"{folders[0]}: shard {names[0]} given twice")
    whole = [k for k, r in enumerate(runs) if not r[1].get("died")]
    if not whole:
        raise InputError(f"{folders[0]}: every shard died before writing its summary.json")
    ms, summ, cols, pre = runs[whole[0]]                 # the first shard that wrote its summary
    # the span every shard that lived recorded (a shard that died: its columns end where it did, NaN after)
    alive = [runs[k] for k in whole]
    lo, hi = max(float(np.nanmin(r[2]["t"])) for r in alive), min(float(np.nanmax(r[2]["t"])) for r in alive)
    keep = (cols["t"] >= lo - 1e-9) & (cols["t"] <= hi + 1e-9)
    if keep.sum() < 2:
        raise InputError(f"{folders[0]}: the shards' formation records do not overlap in time")
    merged = {k: v[keep] for k, v in cols.items()}
    t = merged["t"]
    for k, (_, _, c, _) in enumerate(runs):
        if k == whole[0]:
            continue
        tc = c["t"]
        order = np.argsort(tc)
        for name, col in c.items():
            if name in merged or name in ("t", "t_run", "wall", "loop_dt") or name.startswith("dmin."):
                continue
            y = col[order]
            ok = np.isfinite(y)
            merged[name] = np.interp(t, tc[order][ok], y[ok], left=math.nan, right=math.nan) if ok.sum() >= 2 \
                else np.full(len(t), math.nan)
    missing = [nm for nm in ms.top.follower_names if f"{nm}.n" not in merged]
    if missing:
        raise InputError(f"{folders[0]}: no shard given flew {', '.join(missing)} (give every shard's run folder)")
    if all(r[3] is not None for r in runs):
        pre = json.loads(json.dumps(pre))
        x = np.asarray(pre["measured"]["x_init"], dtype=float)
        xl = np.asarray(pre["measured"]["x0_leaders"], dtype=float)
        for (_, sm, _, pr), b in zip(runs, blocks):
            own = set(b.get("own_followers") or [])
            vs = set(b.get("own_vehicles") or [])
            for i, nm in enumerate(ms.top.follower_names):
                if nm in own:
                    x[i] = pr["measured"]["x_init"][i]
            for k, nm in enumerate(ms.leader_names):
                if nm in vs:
                    xl[k] = pr["measured"]["x0_leaders"][k]
        pre["measured"]["x_init"], pre["measured"]["x0_leaders"] = x.tolist(), xl.tolist()
    else:
        pre = None
    summ = dict(summ)
    summ["shards"] = {b["name"]: r[1] for b, r in zip(blocks, runs)}
    summ["died_shards"] = {b["name"]: {"record_ends_t": float(np.nanmax(r[2]["t"])), "last_event": r[1].get("last_event")}
                           for b, r in zip(blocks, runs) if r[1].get("died")}
    return ms, summ, merged, pre


FLIGHT_FIGURES = ("flight-trajectories.png", "flight-snapshots.png", "flight-errors.png", "flight-distances.png")


def flight_figures(folder, out=None) -> list[Path]:
    """The flight's own figures (no simulation: about 2 s), into ``out`` (default RUN/report):
    trajectories with the desired paths, formation snapshots, tracking errors, distances. Raises
    InputError when the run folder has no formation phase to draw."""
    from gcs.simulation import plots
    ms, summ, cols, pre = load_run(folder)
    out = Path(out) if out else Path(folder) / "report"
    out.mkdir(parents=True, exist_ok=True)
    fl = flight_record(ms, summ, cols, pre)
    names = [out / n for n in FLIGHT_FIGURES]
    return [plots.trajectories(ms, fl, names[0], title="flight"),
            plots.snapshots(ms, fl, names[1], at=tuple(np.linspace(0, fl["t"][-1], 4).round(1))),
            plots.errors(ms, fl, names[2]),
            plots.distances(ms, fl, names[3])]


def flight_record(ms, summ: dict, cols: dict, pre: dict | None) -> dict:
    """The flight in the arrays of gcs.simulation.timeseries (t, x, h, e, u, x_leaders, dist, pairs, ...)."""
    from gcs.core.dynamics import leader_states
    from gcs.simulation.loop import inter_min_series, intra_pairs, pair_distances
    dyn, top = ms.dyn, ms.top
    t = cols["t"]
    T = len(t)
    alt = float(summ.get("altitude", ms.flight.altitude))
    X = np.zeros((T, top.M, dyn.n))
    for i, nm in enumerate(top.follower_names):
        for c, ax in enumerate(dyn.position_axes):
            p = cols[f"{nm}.{AXIS[ax]}"]
            X[:, i, dyn.position_index[c]] = p + alt if ax == "down" else p
            vk = f"{nm}.{VEL[ax]}"
            X[:, i, dyn.velocity_index[c]] = cols[vk] if vk in cols else np.gradient(p, t)
    H = ms.formation.h(t)
    if pre is not None:
        xL0 = np.asarray(pre["measured"]["x0_leaders"], dtype=float)
    else:
        xL0 = ms.x0_leaders
    XL = leader_states(dyn.A, xL0, t)
    real = {v.index: v.agent for v in ms.vehicles if v.role == "leader"}
    for k, nm in real.items():                   # real leaders: what the followers were given (measured)
        if f"{nm}.n" in cols:
            for c, ax in enumerate(dyn.position_axes):
                col = f"{nm}.{AXIS[ax]}"
                XL[:, k, dyn.position_index[c]] = cols[col] + (alt if ax == "down" else 0.0)
                vk = f"{nm}.{VEL[ax]}"
                if vk in cols:
                    XL[:, k, dyn.velocity_index[c]] = cols[vk]
    U = np.zeros((T, top.M, dyn.m))
    for i, nm in enumerate(top.follower_names):
        for j, s in enumerate(("ux", "uy")[:dyn.m]):
            U[:, i, j] = cols.get(f"{nm}.{s}", np.zeros(T))
    E = X - H - XL[:, top.group_of, :]
    P = X[..., ms.dist_index]
    pairs = intra_pairs(top.group_of)
    return {"t": t, "x": X, "h": H, "e": E, "u": U, "x_leaders": XL, "dist": pair_distances(P, pairs),
            "pairs": pairs, "dist_inter_min": inter_min_series(P, top.group_of),
            "follower_names": np.array(top.follower_names), "leader_names": np.array(ms.leader_names),
            "group_of": top.group_of, "state_names": np.array(dyn.state_names)}


def flight_stats(ms, rec: dict, window_s: float = 0.0) -> dict:
    """Final errors (per follower, the mean over the last ``window_s`` s of the record, as the
    flight's summary.json computes them; 0: the last tick), minimum distances and the duration."""
    en = np.linalg.norm(rec["e"], axis=2)
    ep = np.linalg.norm(rec["e"][..., list(ms.dyn.position_index)], axis=2)
    t = np.asarray(rec["t"], dtype=float)
    last = t >= t[-1] - window_s - 1e-9 if window_s > 0 else np.arange(len(t)) == len(t) - 1
    with np.errstate(all="ignore"):
        fe, fp = np.nanmean(en[last], axis=0), np.nanmean(ep[last], axis=0)
    out = {"final_error_max": float(np.nanmax(fe)), "final_position_error_max": float(np.nanmax(fp)),
           "final_window_s": float(window_s),
           "min_distance": {}, "duration": float(rec["t"][-1] - rec["t"][0])}
    for k, g in enumerate(ms.top.group_names):
        sel = [p for p in range(len(rec["pairs"])) if ms.top.group_of[rec["pairs"][p, 0]] == k]
        out["min_distance"][g] = float(np.nanmin(rec["dist"][:, sel])) if sel else None
    out["min_distance"]["between_groups"] = float(np.nanmin(rec["dist_inter_min"]))
    return out


def compare_figure(ms, fl: dict, sim: dict, path: Path) -> Path:
    """Flight (solid) against the ideal simulation (dashed): largest tracking error per group and
    smallest intra-group distance, with r_min."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from gcs.simulation.plots import group_colours
    top = ms.top
    cols = group_colours(top.N)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for rec, ls, lab in ((fl, "-", "flight"), (sim, "--", "ideal simulation")):
        en = np.linalg.norm(rec["e"][..., list(ms.dyn.position_index)], axis=2)
        for k in range(top.N):
            idx = np.flatnonzero(top.group_of == k)
            axes[0].plot(rec["t"], np.nanmax(en[:, idx], axis=1), ls=ls, color=cols[k],
                         label=f"{top.group_names[k]} {lab}")
            sel = [p for p in range(len(rec["pairs"])) if top.group_of[rec["pairs"][p, 0]] == k]
            if sel:
                axes[1].plot(rec["t"], np.nanmin(rec["dist"][:, sel], axis=1), ls=ls, color=cols[k],
                             label=f"{top.group_names[k]} {lab}")
        axes[1].plot(rec["t"], rec["dist_inter_min"], ls=ls, color="k", lw=0.8, label=f"between groups {lab}")
    axes[1].axhline(ms.r_min, color="k", ls=":", lw=1.2, label=f"r_min = {ms.r_min:g} m")
    axes[0].set_ylabel("max ||p_i - h_i,p - p_0k|| in group (m)")
    axes[1].set_ylabel("smallest distance (m)")
    for ax in axes:
        ax.set_xlabel("t (s)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
    axes[1].set_ylim(bottom=0)
    fig.suptitle(f"{ms.name}: flight against the ideal simulation", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)

