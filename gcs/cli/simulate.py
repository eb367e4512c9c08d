"""``tvgf simulate MISSION``: the offline closed loop of protocol (6), ``--compare`` (Fig. 8) and
``--runs N`` (Monte Carlo on condition (10)); files, figures and a summary.

Exit status: 0 when the run completes; 1 when a single run brings two followers of one group
within r_min; 2 for bad input. ``--compare`` and ``--runs`` are reports and exit 0.

``--filter`` (off by default: simulate reproduces the paper's protocol) runs the runtime CBF safety
filter of :mod:`gcs.core.safety_filter` on every tick (``--filter-latency``, ``--filter-amax``,
``--filter-disturbance`` its parameters); summary.json's ``safety_filter`` counts its interventions
and distances.png marks where it acted.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import sys
from pathlib import Path

import numpy as np

from gcs.core.apf import ApfParams
from gcs.core.design import Design, design
from gcs.core.sampled import sampled_closed_loop_radius
from gcs.errors import InputError
from gcs.mission.horizon import check_horizon
from gcs.mission.loader import Mission, load_mission
from gcs.mission.structure import require_designable
from gcs.simulation import plots
from gcs.simulation.compare import _compare_mission, _group_metrics, compare_cases
from gcs.simulation.loop import (CONVERGED_TOL, DEFAULT_DT, INTERSAMPLE, MAX_PAIR_COLUMNS, SimResult, intersample,
                                 intra_pairs, mission_filter, pair_distances, simulate)
from gcs.simulation.montecarlo import distribution_for, mission_random_spec, run_montecarlo
from gcs.simulation.summary import clean_json, record, summarize
from gcs.simulation.timeseries import write_summary, write_timeseries


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("mission", help="mission YAML file")
    p.add_argument("--duration", type=float, default=None, help="seconds to simulate (default: the mission's horizon)")
    p.add_argument("--dt", type=float, default=DEFAULT_DT, help=f"controller period in s, input held in between (default {DEFAULT_DT})")
    p.add_argument("--out", default=None, help="output folder (default: a new runs/<mission>-<UTC time>/)")
    p.add_argument("--json", action="store_true", help="print summary.json to stdout instead of the text summary")
    p.add_argument("--controller", choices=("tvgf", "apf"), default="tvgf", help="protocol (6) alone, or (6) plus APF repulsion")
    p.add_argument("--seed", type=int, default=None, help="draw the initial states from the mission's distribution with this seed "
                   "(--runs: first seed, run r uses seed+r; --compare: seed of the draws)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--compare", action="store_true", help="Section 4.1.3 / Fig. 8: group 1 with (10) met, violated, and APF")
    p.add_argument("--runs", type=int, default=None, help="Monte Carlo over N initial conditions (exact nominal prediction)")
    p.add_argument("--mc-mode", choices=("paper", "slots"), default=None,
                   help="Monte Carlo draw: 'paper' (Section 4.1, absolute) or 'slots' (around x_0k + h_i); default: the "
                   "mission's initial.random if it has one, else slots")
    p.add_argument("--mc-scale", default=None, help="comma-separated per-component scale of w (default: the paper's)")
    p.add_argument("--apf-radius", type=float, default=None, help="APF influence radius rho_0 (default 2 r_min)")
    p.add_argument("--apf-gain", type=float, default=None, help="APF gain eta (default 1e4; uav 20)")
    p.add_argument("--apf-umax", type=float, default=None, help="APF clip of the repulsive input (default 1e4; uav 20)")
    p.add_argument("--filter", action=argparse.BooleanOptionalAction, default=False,
                   help="run the runtime CBF safety filter between u_i and the plant on every tick (default off: the "
                   "paper's protocol alone; uav missions)")
    p.add_argument("--filter-latency", type=float, default=0.0,
                   help="latency margin of the filter in s (the input applied this late; default 0)")
    p.add_argument("--filter-amax", type=float, default=None,
                   help="acceleration limit of the filter in m/s^2 (default the mission's flight.max_acceleration)")
    p.add_argument("--filter-disturbance", type=float, default=0.0,
                   help="unmeasured acceleration (gust) per vehicle the filter must reject, m/s^2 (default 0)")


def _out_dir(args, ms: Mission, suffix: str = "") -> Path:
    if args.out:
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise InputError(f"--out: {out} exists and is not a folder")
    else:
        stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%d-%H%M%S")
        base = Path("runs") / f"{ms.name}{suffix}-{stamp}"
        out, q = base, 2
        while out.exists():
            out, q = Path(f"{base}-{q}"), q + 1
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"--out: cannot create {out} ({exc.strerror})")
    return out


def _validate(args) -> None:
    if args.dt is None or not (np.isfinite(args.dt) and args.dt > 0):
        raise InputError("--dt: expected a positive number of seconds")
    if args.duration is not None and not (np.isfinite(args.duration) and args.duration > 0):
        raise InputError("--duration: expected a positive number of seconds")
    if args.duration is not None and args.duration / args.dt > 2e6:
        raise InputError("--duration/--dt: more than 2,000,000 steps; use a larger --dt")
    if args.runs is not None and not (1 <= args.runs <= 1_000_000):
        raise InputError("--runs: expected an integer between 1 and 1000000")
    if args.compare and args.runs is not None:
        raise InputError("--compare and --runs: choose one")
    for nm in ("apf_radius", "apf_gain", "apf_umax", "filter_amax"):
        v = getattr(args, nm, None)
        if v is not None and not (np.isfinite(v) and v > 0):
            raise InputError(f"--{nm.replace('_', '-')}: expected a positive number")
    for nm in ("filter_latency", "filter_disturbance"):
        v = getattr(args, nm, 0.0)
        if not (np.isfinite(v) and v >= 0):
            raise InputError(f"--{nm.replace('_', '-')}: expected a non-negative number")
    if getattr(args, "filter", False) and (args.compare or args.runs is not None):
        raise InputError("--filter: runs on a single simulation, not with --compare or --runs")


def _apf_params(args, ms: Mission) -> ApfParams:
    d = ApfParams.default(ms.r_min, ms.dyn.preset)
    return ApfParams(radius=args.apf_radius or d.radius, gain=args.apf_gain or d.gain, u_max=args.apf_umax or d.u_max)


class _Progress:
    """tqdm bar on stderr for runs expected to take more than ~1.5 s (silenced by --quiet)."""

    def __init__(self, total: int, work: float, quiet: bool, desc: str):
        self.bar = None
        if not quiet and work > 1.5:
            from tqdm import tqdm
            self.bar = tqdm(total=total, desc=desc, unit="step", file=sys.stderr, leave=False)
        self.last = 0

    def __call__(self, k: int) -> None:
        if self.bar is not None:
            self.bar.update(k - self.last)
            self.last = k

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _safety(args, ms: Mission):
    """The safety filter asked for on the command line, or None."""
    if not getattr(args, "filter", False):
        return None
    try:
        return mission_filter(ms, args.dt, args.filter_latency, args.filter_amax,
                              disturbance_m_s2=args.filter_disturbance)
    except ValueError as exc:
        raise InputError(f"--filter: {exc}") from None


def _run_one(ms: Mission, des: Design, args, controller: str, x_init=None, x0_leaders=None, safety=None) -> SimResult:
    dur = ms.horizon if args.duration is None else args.duration
    steps = int(np.ceil(dur / args.dt))
    prog = _Progress(steps, steps * ms.top.M * 25e-6, args.quiet, f"simulate {controller}")
    try:
        return simulate(ms, args.duration, args.dt, controller, x_init=x_init, x0_leaders=x0_leaders, des=des,
                        apf=_apf_params(args, ms) if controller == "apf" else None, progress=prog, safety=safety)
    finally:
        prog.close()


def _check_dt(ms: Mission, des: Design, dt: float) -> None:
    rho = sampled_closed_loop_radius(ms.dyn.A, ms.dyn.B, ms.top.L1, des.K, dt)
    if rho >= 1.0:
        raise InputError(f"--dt {dt:g}: the sampled-data closed loop is unstable at this period (spectral radius "
                           f"{rho:.4g} >= 1); use a smaller --dt")


def _write_run(ms: Mission, res: SimResult, summary: dict, out: Path) -> list[Path]:
    every = max(1, int(np.ceil((len(res.times) - 1) / 6000)))
    rec = record(ms, res, every, max_pairs=MAX_PAIR_COLUMNS)
    files = write_timeseries(out, rec)
    files.append(write_summary(out, clean_json(summary)))
    files.append(plots.trajectories(ms, rec, out / "trajectories.png"))
    files.append(plots.snapshots(ms, rec, out / "snapshots.png"))
    files.append(plots.errors(ms, rec, out / "errors.png"))
    files.append(plots.distances(ms, rec, out / "distances.png"))
    return files


def format_summary(s: dict) -> str:
    lines = [f"{s['mission']}: {s['controller']} for {s['duration']:g} s ({s['integrator']})"]
    f7 = s["feasibility_7"]
    if not f7["holds"]:
        lines.append(f"  condition (7) FAILS (residual {f7['max_residual']:.3g}, {f7['worst']}): the tracking error cannot converge")
    lines.append(f"  final max ||e_i||: {s['final_error_max']:.4g}" + (
        "  (converged)" if s["final_error_max"] < CONVERGED_TOL else "  (NOT converged)"))
    for g, d in s["min_distance"]["groups"].items():
        if d["value"] is None:
            lines.append(f"  group {g}: single follower")
        else:
            lines.append(f"  group {g}: min distance {d['value']:.4g} ({d['a']}-{d['b']} at t={d['t']:.2f} s), "
                         f"below r_min for {s['time_below_rmin'][g]:.3g} s")
    bg = s["min_distance"]["between_groups"]
    if bg:
        lines.append(f"  between groups: min distance {bg['value']:.4g} ({bg['a']}-{bg['b']} at t={bg['t']:.2f} s)")
    lines.append(f"  control effort int ||u||^2 dt: {s['control_effort']:.4g}")
    sf = s.get("safety_filter") or {}
    if sf.get("enabled"):
        lines.append(f"  safety filter: active on {sf['ticks_active']} of {sf['ticks']} ticks "
                     f"({100 * sf['fraction_active']:.2g} %), largest correction {sf['max_correction_m_s2']:.3g} m/s^2 "
                     f"(change from the nominal {sf['max_change_m_s2']:.3g}), slack on {sf['ticks_with_slack']} ticks "
                     f"(max {sf['max_slack_m_s2']:.3g} m/s^2), {1e3 * sf['filter_time_s']['p50']:.2g} ms per tick")
    if "continuous_loop_deviation" in s:
        lines.append(f"  deviation from the continuous-time loop (sampling at dt): {s['continuous_loop_deviation']:.3g}")
    lines.append("  COLLISION: a pair of a group came within r_min" if s["collision"] else "  no pair of a group within r_min")
    return "\n".join(lines)


def run(args) -> int:
    _validate(args)
    ms = load_mission(args.mission)
    require_designable(ms)                          # A3-A6: no K otherwise (one line, exit 2)
    if args.duration is not None and args.duration != ms.horizon:
        check_horizon(ms, args.duration, "--duration")  # the formulas and leaders on the longer span too
    if args.runs is not None:
        return _run_montecarlo(ms, args)
    if args.compare:
        return _run_compare(ms, args)
    des = design(ms.dyn.A, ms.dyn.B, ms.top, ms.Q, ms.R)
    _check_dt(ms, des, args.dt)
    x_init = x0L = None
    notes = []
    if args.seed is not None:
        dist = distribution_for(ms)
        x_init, x0L = dist.draw(ms, args.seed)
        notes.append(f"initial states drawn with seed {args.seed}: {dist.describe()}")
    safety = _safety(args, ms)
    out = _out_dir(args, ms)
    res = _run_one(ms, des, args, args.controller, x_init, x0L, safety=safety)
    s = summarize(ms, res)
    s["notes"] = notes
    s["output"] = str(out)
    files = _write_run(ms, res, s, out)
    if args.json:
        print(json.dumps(clean_json(s), indent=2))
    else:
        print(format_summary(s))
        for n_ in notes:
            print("  note: " + n_)
        print(f"  wrote {', '.join(f.name for f in files)} to {out}/")
    return 1 if s["collision"] else 0


def _run_compare(ms0: Mission, args) -> int:
    ms, note = _compare_mission(ms0)
    des = design(ms.dyn.A, ms.dyn.B, ms.top, ms.Q, ms.R)
    _check_dt(ms, des, args.dt)
    seed = 0 if args.seed is None else args.seed
    x_ok, x_bad, info = compare_cases(ms, des, seed, args.dt, args.duration)
    out = _out_dir(args, ms, "-compare")
    cases = [("tvgf, (10) met", "tvgf", x_ok), ("tvgf, (10) violated", "tvgf", x_bad), ("apf, (10) violated", "apf", x_bad)]
    rows, recs = [], []
    for title, ctrl, x in cases:
        res = _run_one(ms, des, args, ctrl, x_init=x)
        m = _group_metrics(ms, res, 0)
        rows.append({"case": title, **m})
        tf, Xf = intersample(ms, res, INTERSAMPLE)          # distances between ticks too
        pairs = intra_pairs(ms.top.group_of)
        recs.append((title, {"t": tf, "pairs": pairs, "dist": pair_distances(Xf[..., ms.dist_index], pairs)}))
    fig = plots.compare_distances(ms, recs, 0, out / "compare_distances.png")
    g = ms.top.group_names[0]
    apf = _apf_params(args, ms)
    summary = {"mission": ms.name, "file": ms.path, "given_mission": ms0.path, "note": note, "group": g,
               "r_min": ms.r_min, "dt": args.dt, "seed": seed, **info,
               "apf": {"radius": apf.radius, "gain": apf.gain, "u_max": apf.u_max}, "cases": rows}
    write_summary(out, clean_json(summary))
    hdr = f"{'case':<22} {'min dist':>9} {'at t (s)':>9} {'t<r_min (s)':>11} {'final err':>10} {'effort':>11}"
    table = [hdr] + [f"{r['case']:<22} {r['min_distance']:>9.4g} {r['t_min']:>9.3f} {r['time_below_rmin']:>11.3g} "
                     f"{r['final_error']:>10.3g} {r['control_effort']:>11.4g}" for r in rows]
    (out / "compare.txt").write_text("\n".join(([f"note: {note}"] if note else []) + table) + "\n", encoding="utf-8")
    if args.json:
        print(json.dumps(clean_json(summary), indent=2))
    else:
        if note:
            print("note: " + note)
        print(f"group {g} of {ms.name}, r_min = {ms.r_min:g}; (10) bound {info['bound_paper']:.4g}: met with "
              f"||e(0)|| = {info['e0_norm_ok']:.4g}, violated with ||e(0)|| = {info['e0_norm_violating']:.4g} "
              f"(seed {info['violating_seed']}{'' if info['violating_collides'] else ', no colliding draw found'})")
        print("\n".join(table))
        print(f"  APF: rho_0 = {apf.radius:g}, eta = {apf.gain:g}, clip {apf.u_max:g}")
        print(f"  wrote summary.json, compare.txt, {fig.name} to {out}/")
    return 0


def _run_montecarlo(ms: Mission, args) -> int:
    scale = None
    if args.mc_scale:
        try:
            scale = [float(v) for v in args.mc_scale.split(",")]
        except ValueError:
            raise InputError("--mc-scale: expected comma-separated numbers") from None
        if len(scale) not in (1, ms.dyn.n) or not all(np.isfinite(v) and v >= 0 for v in scale):
            raise InputError(f"--mc-scale: expected 1 or {ms.dyn.n} non-negative numbers")
    des = design(ms.dyn.A, ms.dyn.B, ms.top, ms.Q, ms.R)
    spec = mission_random_spec(ms)
    seed = args.seed if args.seed is not None else int(spec.get("seed", 0)) if spec else 0
    dist = distribution_for(ms, args.mc_mode, scale)
    out = _out_dir(args, ms, "-montecarlo")
    prog = _Progress(args.runs, args.runs * 2e-3, args.quiet, "monte carlo")
    try:
        mc = run_montecarlo(ms, des, args.runs, seed, dist, horizon=args.duration, progress=prog)
    finally:
        prog.close()
    s = mc.summary(ms.r_min, ms.top.group_names)
    s.update({"mission": ms.name, "file": ms.path, "r_min": ms.r_min,
              "horizon": ms.horizon if args.duration is None else args.duration})
    write_summary(out, clean_json(s))
    _, unit = plots.axis_labels(ms)
    plots.montecarlo_hist(ms.r_min, mc.min_intra.min(axis=1), mc.paper_ok.all(axis=1), unit, out / "montecarlo.png",
                          f"{ms.name}: {args.runs} runs, {dist.mode} draw")
    if args.json:
        print(json.dumps(clean_json(s), indent=2))
    else:
        R = s["runs"]
        print(f"{ms.name}: {R} runs, {s['distribution']}, seeds {seed}..{seed + R - 1}")
        if not s["theorem1_applies"]:
            print("  Theorem 1 does not apply: " + "; ".join(s["theorem1_not_applicable_because"]))
        frac = s["fraction_of_paper_failures_collision_free"]
        print(f"  (10) holds in every group:          {s['paper_condition_holds']:>7} / {R}")
        print(f"  rigorous (14) bound holds:          {s['rigorous_bound_holds']:>7} / {R}")
        print(f"  exact prediction collision-free:    {s['prediction_collision_free']:>7} / {R} (inside groups), "
              f"{s['prediction_collision_free_between_groups']} between groups")
        print(f"  (10) fails yet no collision:        {s['paper_fails_but_collision_free']:>7} / {R}"
              + (f"  ({100 * frac:.1f} % of the runs where (10) fails)" if frac is not None else ""))
        for g, d in s["per_group"].items():
            print(f"    group {g}: (10) holds {d['paper_holds']}, rigorous {d['rigorous_holds']}, collision-free "
                  f"{d['collision_free']}, smallest distance over runs {d['min_distance_over_runs']:.4g}")
        print(f"  wrote summary.json, montecarlo.png to {out}/")
    if s["contradictions_of_theorem1"]:
        print(f"!!! {len(s['contradictions_of_theorem1'])} run(s) where (10) holds but a collision happens"
              + (" -- this CONTRADICTS THEOREM 1:" if s["theorem1_applies"] else " (Theorem 1's hypotheses fail, see above):"),
              file=sys.stderr)
        for c in s["contradictions_of_theorem1"][:20]:
            print(f"!!!   run {c['run']} seed {c['seed']} group {c['group']}: ||e_k(0)|| {c['e0_norm']:.4g} < bound "
                  f"{c['bound_paper']:.4g}, min distance {c['min_distance']:.4g} <= r_min "
                  f"(replay: tvgf simulate {ms.path} --seed {c['seed']})", file=sys.stderr)
    if s["rigorous_bound_violations"]:
        print(f"!!! {len(s['rigorous_bound_violations'])} run(s) violate the rigorous bound: a bug, please report",
              file=sys.stderr)
    return 0
