"""``tvgf report RUN``: figures of a recorded flight and the flight against the ideal simulation
(:mod:`gcs.report`); output in RUN/report/ (or ``--out``).

A sharded flight (``tvgf fly --shard``) leaves one run folder per shard: ``tvgf report A B`` (the
shards' run folders) or ``tvgf report PARENT`` (a folder holding them) merges them into one report
over all vehicles (:func:`gcs.report.load_runs`), in PARENT/report (several folders: their common
parent's report/)."""
from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path

import numpy as np

from gcs.errors import InputError, MissionError
from gcs.core.design import design
from gcs.report import compare_figure, flight_record, flight_stats, load_runs, shard_folders
from gcs.simulation import plots
from gcs.simulation.loop import simulate
from gcs.simulation.summary import record


def add_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("run", nargs="+", help="run folder written by tvgf fly / tvgf demo; or the run folders of the "
                                          "shards of one sharded flight (or a folder holding them): merged")
    p.add_argument("--out", metavar="DIR", help="figure folder (default RUN/report)")
    p.add_argument("--no-ideal", action="store_true", help="only the flight's figures, no simulation")
    p.add_argument("--json", action="store_true", help="print the comparison as JSON")
    return p


def _num(x) -> str:
    return "-" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{x:.3g}"


def _table(f: dict, i: dict | None) -> str:
    """The flight against the ideal simulation, columns aligned to the longest label and value."""
    rows = [("final position error max (m)", f["final_position_error_max"], i and i["final_position_error_max"]),
            ("final error max ||e_i||", f["final_error_max"], i and i["final_error_max"])]
    rows += [(f"min distance {g} (m)", v, i["min_distance"].get(g) if i else None)
             for g, v in f["min_distance"].items()]
    cells = [(a, _num(b), _num(c) if i else "") for a, b, c in rows]
    head = ("", "flight", "ideal" if i else "")
    w = [max(len(r[k]) for r in cells + [head]) for k in range(3)]
    return "\n".join(f"{a:<{w[0]}}  {b:>{w[1]}}  {c:>{w[2]}}".rstrip() for a, b, c in [head] + cells)


def run(args) -> int:
    folders = shard_folders(args.run)
    label = ", ".join(args.run)
    try:
        ms, summ, cols, pre = load_runs(folders)
    except MissionError as exc:
        raise InputError(f"{label}: mission.yaml: {exc}") from None
    if args.out:
        out = Path(args.out)
    elif len(args.run) == 1:
        out = Path(args.run[0]) / "report"
    else:
        out = Path(os.path.commonpath([os.path.abspath(f) for f in folders])) / "report"
    out.mkdir(parents=True, exist_ok=True)
    fl = flight_record(ms, summ, cols, pre)
    files = [plots.trajectories(ms, fl, out / "flight-trajectories.png", title="flight"),
             plots.snapshots(ms, fl, out / "flight-snapshots.png",
                             at=tuple(np.linspace(0, fl["t"][-1], 4).round(1))),
             plots.errors(ms, fl, out / "flight-errors.png"),
             plots.distances(ms, fl, out / "flight-distances.png")]
    w = summ.get("final_window_s", 0.0)          # the flight's own statistic (untrusted file: checked)
    window_s = float(w) if isinstance(w, (int, float)) and math.isfinite(w) and 0 <= w <= 3600 else 0.0
    result = {"flight": flight_stats(ms, fl, window_s)}
    if not args.no_ideal:
        x_init = np.asarray(pre["measured"]["x_init"]) if pre else None
        xL0 = np.asarray(pre["measured"]["x0_leaders"]) if pre else None
        des = design(ms.dyn.A, ms.dyn.B, ms.top, ms.Q, ms.R)
        dt = 1.0 / float(summ.get("rate", ms.flight.rate))
        res = simulate(ms, float(fl["t"][-1]), dt, x_init=x_init, x0_leaders=xL0, des=des)
        sim = record(ms, res)
        files += [plots.trajectories(ms, sim, out / "ideal-trajectories.png", title="ideal simulation"),
                  plots.errors(ms, sim, out / "ideal-errors.png"),
                  plots.distances(ms, sim, out / "ideal-distances.png"),
                  compare_figure(ms, fl, sim, out / "flight-vs-ideal.png")]
        result["ideal"] = flight_stats(ms, sim, window_s)
    result["figures"] = [str(f) for f in files]
    if len(folders) > 1:
        result["shards"] = [str(f) for f in folders]
    died = summ.get("died_shards") or {}
    if died:
        result["died_shards"] = died
    (out / "comparison.json").write_text(json.dumps(result, indent=2) + "\n")
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        f, i = result["flight"], result.get("ideal")
        merged = f", {len(folders)} shards merged" if len(folders) > 1 else ""
        print(f"report of {label} ({ms.name}, {f['duration']:.1f} s of formation flight{merged})")
        print(_table(f, i))
        for nm, d in died.items():
            ev = d.get("last_event") or {}
            print(f"shard {nm} died: no summary.json, its record ends at t={d['record_ends_t']:.2f} s"
                  + (f"; its last event: {ev.get('text')}" if ev.get("text") else ""))
        print("figures: " + ", ".join(Path(p).name for p in result["figures"]) + f" in {out}")
    return 0
