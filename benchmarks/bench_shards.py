"""Issue 12's benchmark: N vehicles on F `tvgf fleet` processes, flown by S `tvgf fly --shard` processes
over Zenoh, then the same mission by one `tvgf fly` process, on this machine, in the same run.

    python3 benchmarks/bench_shards.py                       # 500 vehicles, 2 fleets, 4 shards, 20 Hz, 20 s
    python3 benchmarks/bench_shards.py --quick               # 40 vehicles in groups of 5, 2 fleets, 2 shards, 12 s (the test's)
    python3 benchmarks/bench_shards.py --vehicles 200 --shards 2 --rate 20 --duration 10 --keep /tmp/b

The mission is generated in a temporary folder (or ``--keep DIR``): ``vehicles / group_size`` groups
of one leader vehicle and ``group_size - 1`` followers on a rotating polygon (radius 8 m, 0.25 rad/s,
4 s spin-up; horizon duration + 10 s), groups 30 m apart on a grid, a directed ring in each group, the leader pinned to its
first follower, and one zero-row-sum inter-group link from the previous group (G_{k-1} -> G_k:
follower 0 of G_k hears followers 0 (+1) and 1 (-1) of G_{k-1}) except at every third group: A4-A6
hold, the group graph is chains of 3 (with 4 shards of 12-13 groups, three chains cross a shard
boundary). The groups are split into contiguous blocks, one per fleet (each <= 250 vehicles:
MAVLink system ids stop at 255 per network, so every fleet numbers its vehicles 1..n and the
mission names each vehicle's url, docs/missions.md) and one per shard (``--shards``, the partition
by groups). Flights use ``--no-entry`` (followers start on their slots), ``--on-finish hold`` (the
landing is not measured; the fleets are stopped after each flight), altitude 3 m, the mission's
reference loop with pva setpoints, and batched shared states (``--share-batch``) unless
``--per-agent``. The Zenoh sessions form a full mesh on 127.0.0.1 (shard i listens, connects to
every shard before it).

Figures are read from each run folder's summary.json (``loop``, ``link``, ``shard``), not measured
again; CPU comes from the processes' own CPU times (/proc/PID/stat, utime + stime of every thread,
and /proc/PID/task/TID/stat for the split between the Python main thread and the others, which are
Zenoh's runtime threads and the preflight worker) over the formation window: from the moment every
flight process has logged "formation started" to ``duration - 1`` s later. Printed per flight
process: loop period p50/p99 against the period (target: p99 within 10 %), overruns, tick work
p50/p99, largest setpoint gap (target <= 100 ms), age of the needed cross-shard neighbour data
p50/p99 (target p99 <= one period + 5 ms), CPU (cores); the fleets' CPU separately; total
ground-station CPU per vehicle (ms of CPU per vehicle per s, and us per vehicle-update = per
vehicle per Hz). Baselines measured in the same run: a bare asyncio loop's p99 period on the same
schedule (with the fleets running, before the flights), and the single-process flight of the same
mission (its p99, gap and CPU; ratios sharded / single).

Also timed: ``tvgf check`` of the generated mission with the partition (``--check``), since the
preflight runs the same checks at 500 vehicles; a preflight that fails makes the flight exit 1 and
is reported; ``--force`` flies anyway (recorded in the run folder as ``forced``).

Heavy: run under ``flock /tmp/tvgf-heavy.lock``. Network: 127.0.0.1 only. Every wait is bounded.
Exit 0 when every flight ran (whatever its figures; they are the measurement), 1 when a flight
process failed to run, 2 on bad options.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gcs.cli.fleet_process import FleetProcess  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_fly import bare_loop_p99  # noqa: E402  (the same baseline loop as bench_fly's)

#: groups per chain of the group graph: G_{k-1} -> G_k inside a chain. One chain of 50 groups failed
#: the sampled loop's certified minima from the 13th group on (errors grow along a long chain); in
#: chains of 5 the 4th group's collision certificate is a level set of radius 0.6 mm, which the
#: measured ground states of the fleet exceed (preflight failed); the first 3 get the exact norm
#: (radius 1.8-2.8 m)
CHAIN = 3
#: m: 9 followers on a polygon of 8 m have 5.47 m sides; at 6 m (4.10 m) the preflight refused the
#: slots (below r_min + the flight margin, 4.65 m)
RADIUS = 8.0
MAX_PER_FLEET = 250            # MAVLink system ids 1..255 per network, a margin for ground stations
TICK = os.sysconf("SC_CLK_TCK")


# ------------------------------------------------------------------------------ the mission
def layout(vehicles: int, group_size: int, fleets: int, shards: int):
    """Groups (list of dicts: name, leader, followers, center NED m, fleet index, shard index).
    ValueError with a one-line reason when the numbers do not fit."""
    if group_size < 4:
        raise ValueError(f"--group-size: expected >= 4 (a leader and >= 3 followers), got {group_size}")
    if vehicles % group_size:
        raise ValueError(f"--vehicles {vehicles}: expected a multiple of --group-size {group_size}")
    G = vehicles // group_size
    if not 1 <= shards <= G:
        raise ValueError(f"--shards {shards}: expected 1..{G} (one group at least per shard)")
    if not 1 <= fleets <= G:
        raise ValueError(f"--fleets {fleets}: expected 1..{G}")
    fb = _blocks(G, fleets)
    if max(len(b) for b in fb) * group_size > MAX_PER_FLEET:
        raise ValueError(f"--vehicles {vehicles} on --fleets {fleets}: "
                         f"{max(len(b) for b in fb) * group_size} on one fleet, at most {MAX_PER_FLEET} "
                         "(MAVLink system ids per network); give more fleets")
    sb = _blocks(G, shards)
    fleet_of = {k: i for i, b in enumerate(fb) for k in b}
    shard_of = {k: i for i, b in enumerate(sb) for k in b}
    cols = math.ceil(math.sqrt(G))
    out = []
    for k in range(G):
        out.append({"name": f"G{k}", "leader": f"L{k}", "followers": [f"F{k}_{q}" for q in range(group_size - 1)],
                    "center": (30.0 * (k // cols), 30.0 * (k % cols)), "fleet": fleet_of[k], "shard": shard_of[k]})
    return out


def _blocks(n: int, parts: int) -> list[list[int]]:
    """0..n-1 in ``parts`` contiguous blocks of sizes differing by at most one."""
    q, r = divmod(n, parts)
    out, i = [], 0
    for p in range(parts):
        m = q + (1 if p < r else 0)
        out.append(list(range(i, i + m)))
        i += m
    return out


def shard_names(shards: int) -> list[str]:
    return [chr(ord("A") + i) if shards <= 26 else f"S{i}" for i in range(shards)]


def partition(groups, shards: int) -> str:
    names = shard_names(shards)
    return ";".join(f"{names[s]}=" + ",".join(g["name"] for g in groups if g["shard"] == s) for s in range(shards))


def mission_dict(groups, name: str, rate: float, duration: float, urls: dict | None, fleet: int | None) -> dict:
    """The mission (all groups, or only fleet ``fleet``'s with sysids 1..n for that fleet's process).
    ``urls``: vehicle name -> URL (the full mission: every vehicle names its fleet's port)."""
    radius, gs = RADIUS, None
    sel = [g for g in groups if fleet is None or g["fleet"] == fleet]
    sysid = {}
    for f in sorted({g["fleet"] for g in groups}):
        sid = 1
        for g in groups:
            if g["fleet"] == f:
                for nm in g["followers"] + [g["leader"]]:
                    sysid[nm] = sid
                    sid += 1
    G, edges, pins = [], [], []
    names = {g["name"] for g in sel}

    def veh(nm):
        v = {"sysid": sysid[nm]}
        if urls is not None:
            v["url"] = urls[nm]
        return v
    for g in sel:
        cn, ce = g["center"]
        fol = g["followers"]
        gs = len(fol)
        fl = []
        for q, nm in enumerate(fol):
            a = 2 * math.pi * q / gs
            fl.append({"name": nm, "x0": [round(cn + radius * math.cos(a), 6), round(ce + radius * math.sin(a), 6),
                                          0.0, 0.0], "vehicle": veh(nm)})
        G.append({"name": g["name"], "leader": {"name": g["leader"], "x0": [cn, ce, 0.0, 0.0], "vehicle": veh(g["leader"])},
                  "formation": {"shape": "polygon", "radius": radius, "rate": 0.25, "spin_up": 4.0},
                  "followers": fl})
        edges += [{"from": fol[q], "to": fol[(q + 1) % gs]} for q in range(gs)]
        pins.append({"leader": g["leader"], "follower": fol[0]})
    for k, g in enumerate(groups):    # G_{k-1} -> G_k unless k % CHAIN == 0, zero row sum (Assumption 6)
        if k % CHAIN and g["name"] in names and groups[k - 1]["name"] in names:
            prev = groups[k - 1]["followers"]
            edges += [{"from": prev[0], "to": g["followers"][0], "weight": 1.0},
                      {"from": prev[1], "to": g["followers"][0], "weight": -1.0}]
    return {"name": name, "description": f"bench_shards: {len(sel)} groups of {gs + 1} vehicles",
            "dynamics": {"preset": "uav", "beta1": 0.0, "beta2": 0.0, "axes": ["north", "east"]},
            "r_min": 1.5, "design": {"R": [25, 25]}, "horizon": int(duration) + 10,
            "flight": {"origin": {"lat": 47.397742, "lon": 8.545594, "alt": 488.0}, "altitude": 3.0,
                       "rate": rate, "loop": "reference", "setpoint": "pva", "max_velocity": 5.0,
                       "max_acceleration": 4.0, "duration": duration, "tolerance": 1.0,
                       "geofence_radius": 1000},
            "groups": G, "topology": {"edges": edges, "pins": pins}}


def write_yaml(obj, path: Path) -> Path:
    path.write_text(yaml.safe_dump(obj, sort_keys=False))
    return path


# ------------------------------------------------------------------------------ measurement helpers
def proc_cpu(pid: int) -> dict | None:
    """CPU seconds of process ``pid`` from /proc: ``total`` (every thread, dead ones included),
    ``main`` (the thread whose id is the pid: Python's), ``threads`` {comm: s} of the others alive."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            f = fh.read().rsplit(")", 1)[1].split()
        total = (int(f[11]) + int(f[12])) / TICK
        main, threads = 0.0, {}
        for tid in os.listdir(f"/proc/{pid}/task"):
            try:
                with open(f"/proc/{pid}/task/{tid}/stat") as fh:
                    raw = fh.read()
            except OSError:
                continue
            comm = raw[raw.index("(") + 1:raw.rindex(")")]
            g = raw.rsplit(")", 1)[1].split()
            s = (int(g[11]) + int(g[12])) / TICK
            if int(tid) == pid:
                main = s
            else:
                key = comm.rstrip("0123456789").rstrip("-_") or comm
                threads[key] = threads.get(key, 0.0) + s
        return {"total": total, "main": main, "threads": threads}
    except (OSError, ValueError, IndexError):
        return None


def cpu_delta(a: dict | None, b: dict | None, dt: float) -> dict | None:
    if a is None or b is None or dt <= 0:
        return None
    th = {k: (b["threads"].get(k, 0.0) - a["threads"].get(k, 0.0)) / dt for k in b["threads"]}
    return {"cores": (b["total"] - a["total"]) / dt, "main_thread_cores": (b["main"] - a["main"]) / dt,
            "other_threads_cores": max(0.0, (b["total"] - a["total"]) - (b["main"] - a["main"])) / dt,
            "threads_cores": {k: round(v, 4) for k, v in sorted(th.items(), key=lambda kv: -kv[1]) if v > 0.0005}}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _events(folder: Path) -> list[dict]:
    try:
        text = (folder / "events.jsonl").read_text()
    except OSError:
        return []
    out = []
    for line in text.splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            pass
    return out


def _started(folder: Path) -> float | None:
    for e in _events(folder):
        if "formation started" in e.get("text", ""):
            return e.get("wall")
    return None


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


# ------------------------------------------------------------------------------ one flight
def start_fleets(groups, tmp: Path, tag: str, rate: float, duration: float, timeout: float) -> list[FleetProcess]:
    fleets = []
    try:
        for f in sorted({g["fleet"] for g in groups}):
            sub = write_yaml(mission_dict(groups, f"bench-fleet{f}", rate, duration, None, f),
                             tmp / f"fleet{f}-{tag}.yaml")
            fleets.append(FleetProcess(["--mission", str(sub), "--model", "px4", "--quiet"],
                                       own_session=False).start(timeout))
    except Exception:
        for fp in fleets:
            fp.stop()
        raise
    return fleets


def fly(groups, a, tmp: Path, sharded: bool) -> dict:
    """Start the fleets, write the mission with their URLs, fly it (S shards or one process),
    measure CPU over the formation window, stop the fleets; the figures."""
    tag = "shards" if sharded else "single"
    t_begin = time.monotonic()
    fleets = start_fleets(groups, tmp, tag, a.rate, a.duration, 120.0)
    t_fleets = time.monotonic() - t_begin
    procs: dict[str, subprocess.Popen] = {}
    files = []
    try:
        urls = {}
        for fp in fleets:
            urls.update(fp.urls_by_name())
        mpath = write_yaml(mission_dict(groups, f"bench-shards-{len(urls)}", a.rate, a.duration, urls, None),
                           tmp / f"mission-{tag}.yaml")
        base_p99 = bare_loop_p99(a.rate)                  # fleets up, no flight yet
        common = ["--rate", f"{a.rate:g}", "--duration", f"{a.duration:g}", "--no-entry", "--on-finish", "hold",
                  "--altitude", "3", "--quiet", "--connect-timeout", "180", "--arm-timeout", "120",
                  "--takeoff-timeout", "180"] + (["--force"] if a.force else [])
        names = shard_names(a.shards) if sharded else ["single"]
        spec = partition(groups, a.shards)
        ports = [free_port() for _ in names]
        folders = {}
        for i, nm in enumerate(names):
            out = tmp / f"run-{tag}" / nm
            folders[nm] = out
            cmd = [sys.executable, "-m", "gcs.cli", "fly", str(mpath), *common, "--out", str(out)]
            if sharded:
                cmd += ["--shard", nm, "--shards", spec, "--barrier-timeout", f"{a.barrier_timeout:g}",
                        "--share-listen", f"tcp/127.0.0.1:{ports[i]}"]
                for j in range(i):
                    cmd += ["--share-connect", f"tcp/127.0.0.1:{ports[j]}"]
                if not a.per_agent:
                    cmd.append("--share-batch")
            fo, fe = open(tmp / f"{tag}-{nm}.out", "w+"), open(tmp / f"{tag}-{nm}.err", "w+")
            files += [fo, fe]
            procs[nm] = subprocess.Popen(cmd, cwd=str(ROOT), env=_env(), stdout=fo, stderr=fe, text=True)
        t_launch = time.monotonic()
        all_pids = {**{nm: p.pid for nm, p in procs.items()}, **{f"fleet{i}": fp.proc.pid for i, fp in enumerate(fleets)}}
        c0 = c1 = None
        t0w = t1w = None
        starts = {}
        deadline = t_launch + a.timeout
        while any(p.poll() is None for p in procs.values()) and time.monotonic() < deadline:
            if c0 is None:
                for nm in names:
                    if nm not in starts:
                        w = _started(folders[nm])
                        if w is not None:
                            starts[nm] = w
                if len(starts) == len(names):
                    c0 = {k: proc_cpu(pid) for k, pid in all_pids.items()}
                    t0w = time.monotonic()
            elif c1 is None and time.monotonic() - t0w >= a.duration - 1.0:
                c1 = {k: proc_cpu(pid) for k, pid in all_pids.items()}
                t1w = time.monotonic()
            time.sleep(0.1)
        timed_out = any(p.poll() is None for p in procs.values())
        for p in procs.values():
            if p.poll() is None:
                p.kill()
            p.wait()
        t_done = time.monotonic()
    finally:
        for fp in fleets:
            fp.stop(30.0)
        for fh in files:
            fh.close()
    res = {"mode": tag, "processes": len(names), "rate": a.rate, "period_ms": 1000.0 / a.rate,
           "vehicles": sum(len(g["followers"]) + 1 for g in groups), "groups": len(groups),
           "fleets": len(fleets), "partition": spec if sharded else None,
           "baseline_bare_loop_p99_ms": 1000 * base_p99, "fleet_start_s": round(t_fleets, 2),
           "wall_s": round(t_done - t_begin, 1), "timed_out": timed_out, "flights": {}}
    dt = (t1w - t0w) if (t0w is not None and t1w is not None) else 0.0
    res["cpu_window_s"] = round(dt, 2)
    if starts:
        res["formation_start_spread_ms"] = round(1000 * (max(starts.values()) - min(starts.values())), 2)
    for nm in names:
        res["flights"][nm] = flight_figures(folders[nm], procs[nm].returncode, tmp / f"{tag}-{nm}.err",
                                            cpu_delta((c0 or {}).get(nm), (c1 or {}).get(nm), dt), t_launch)
    res["fleet_cpu"] = {f"fleet{i}": cpu_delta((c0 or {}).get(f"fleet{i}"), (c1 or {}).get(f"fleet{i}"), dt)
                        for i in range(len(fleets))}
    gcs = [f["cpu"]["cores"] for f in res["flights"].values() if f.get("cpu")]
    fl = [c["cores"] for c in res["fleet_cpu"].values() if c]
    if len(gcs) == len(names):
        tot = sum(gcs)
        res["gcs_cpu_cores"] = tot
        res["gcs_cpu_ms_per_vehicle_s"] = 1000 * tot / res["vehicles"]
        res["gcs_cpu_us_per_vehicle_update"] = 1e6 * tot / (res["vehicles"] * a.rate)
        res["gcs_main_thread_cores"] = sum(f["cpu"]["main_thread_cores"] for f in res["flights"].values())
        res["gcs_other_threads_cores"] = sum(f["cpu"]["other_threads_cores"] for f in res["flights"].values())
    if len(fl) == len(fleets):
        res["fleets_cpu_cores"] = sum(fl)
        res["fleets_cpu_ms_per_vehicle_s"] = 1000 * sum(fl) / res["vehicles"]
    return res


def flight_figures(folder: Path, code: int | None, errfile: Path, cpu: dict | None, t_launch: float) -> dict:
    """One flight process's figures from its run folder's summary.json (loop, link, shard blocks)."""
    out = {"exit_code": code, "cpu": cpu}
    try:
        s = json.loads((folder / "summary.json").read_text())
    except (OSError, json.JSONDecodeError):
        lines = [ln for ln in errfile.read_text().splitlines() if ln.strip()] if errfile.exists() else []
        out["error"] = lines[-1] if lines else "no summary.json"
        return out
    lp, ln = s.get("loop", {}), s.get("link", {})

    def ms(x):
        return None if x is None else 1000 * x
    out.update({
        "status": s.get("status"), "error": s.get("error"), "forced": s.get("forced"),
        "formation_reached": s.get("formation_reached"), "final_position_error_max": s.get("final_position_error_max"),
        "vehicles": len(s.get("autopilot", {})), "followers": len(s.get("final_position_error", {})),
        "period_p50_ms": ms(lp.get("period_p50")), "period_p99_ms": ms(lp.get("period_p99")),
        "overruns": lp.get("overruns"), "ticks": lp.get("ticks"),
        "tick_work_p50_ms": ms(lp.get("tick_work_p50")), "tick_work_p99_ms": ms(lp.get("tick_work_p99")),
        "tick_parts_p50_ms": {k: round(1000 * v, 2) for k, v in (lp.get("tick_parts_p50") or {}).items() if v is not None},
        "setpoint_gap_max_ms": ms(ln.get("setpoint_gap_max")), "setpoint_gaps_over_100ms": ln.get("setpoint_gaps_over_100ms"),
        "lost": ln.get("lost"),
    })
    ev = _events(folder)
    walls = [e["wall"] for e in ev if e.get("wall") is not None]
    st = next((e["wall"] for e in ev if "formation started" in e.get("text", "")), None)
    if walls and st is not None:
        out["setup_s"] = round(st - walls[0], 1)          # first event (connect) to the formation start
    pf = [e for e in ev if "preflight" in e.get("text", "").lower()]
    if pf:
        out["preflight_events"] = [e["text"][:160] for e in pf[:4]]
    sh = s.get("shard")
    if sh:
        age = sh.get("remote_age_s", {})
        out.update({"needs": len(sh.get("needs", [])), "remote_age_p50_ms": ms(age.get("p50")),
                    "remote_age_p99_ms": ms(age.get("p99")), "remote_age_max_ms": ms(age.get("max")),
                    "remote_age_n": age.get("n"), "remote_age_never": age.get("never"),
                    "counters": sh.get("counters"), "stale_rule": sh.get("stale_rule"),
                    "barriers_s": sh.get("barriers_s")})
    return out


# ------------------------------------------------------------------------------ report
def _fmt(x, nd=1):
    return "-" if x is None else f"{x:.{nd}f}"


def report(runs: list[dict], check: dict | None) -> None:
    for r in runs:
        per = r["period_ms"]
        print(f"\n== {r['mode']}: {r['vehicles']} vehicles ({r['groups']} groups) on {r['fleets']} fleet(s), "
              f"{r['processes']} flight process(es) at {r['rate']:g} Hz (period {per:.1f} ms)"
              + (f", partition {r['partition']}" if r["partition"] else ""))
        print(f"   baseline: bare asyncio loop p99 {r['baseline_bare_loop_p99_ms']:.1f} ms (fleets running); "
              f"fleets started in {r['fleet_start_s']} s; wall {r['wall_s']} s; CPU window {r['cpu_window_s']} s"
              + (f"; formation starts spread {r['formation_start_spread_ms']} ms" if "formation_start_spread_ms" in r else ""))
        print(f"   {'proc':<7} {'exit':>4} {'status':<17} {'veh':>4} {'p50':>6} {'p99':>6} {'p99/T':>6} {'/bare':>6} "
              f"{'ovr':>4} {'work50':>6} {'work99':>6} {'gap':>6} {'>100':>4} {'age50':>6} {'age99':>6} {'cpu':>6} "
              f"{'main':>5} {'other':>5} {'setup':>6}")
        for nm, f in r["flights"].items():
            c = f.get("cpu") or {}
            p99 = f.get("period_p99_ms")
            print(f"   {nm:<7} {str(f.get('exit_code')):>4} {str(f.get('status')):<17} {f.get('vehicles', 0):>4} "
                  f"{_fmt(f.get('period_p50_ms')):>6} {_fmt(p99):>6} {_fmt(p99 / per if p99 else None, 2):>6} "
                  f"{_fmt(p99 / r['baseline_bare_loop_p99_ms'] if p99 else None, 2):>6} {str(f.get('overruns')):>4} "
                  f"{_fmt(f.get('tick_work_p50_ms')):>6} {_fmt(f.get('tick_work_p99_ms')):>6} "
                  f"{_fmt(f.get('setpoint_gap_max_ms')):>6} {str(f.get('setpoint_gaps_over_100ms')):>4} "
                  f"{_fmt(f.get('remote_age_p50_ms')):>6} {_fmt(f.get('remote_age_p99_ms')):>6} "
                  f"{_fmt(c.get('cores'), 3):>6} {_fmt(c.get('main_thread_cores'), 2):>5} "
                  f"{_fmt(c.get('other_threads_cores'), 2):>5} {_fmt(f.get('setup_s')):>6}")
            if f.get("error"):
                print(f"           error: {f['error']}")
            if c.get("threads_cores"):
                print(f"           threads (cores): {c['threads_cores']}")
        fc = {k: (None if v is None else round(v["cores"], 3)) for k, v in r["fleet_cpu"].items()}
        print(f"   fleets CPU (cores): {fc}" + (f", {r['fleets_cpu_ms_per_vehicle_s']:.2f} ms/vehicle/s"
                                              if "fleets_cpu_ms_per_vehicle_s" in r else ""))
        if "gcs_cpu_cores" in r:
            print(f"   ground station CPU: {r['gcs_cpu_cores']:.3f} cores in all (Python main threads "
                  f"{r['gcs_main_thread_cores']:.3f}, other threads {r['gcs_other_threads_cores']:.3f}); "
                  f"{r['gcs_cpu_ms_per_vehicle_s']:.3f} ms per vehicle per s = {r['gcs_cpu_us_per_vehicle_update']:.0f} us "
                  "per vehicle-update (per vehicle per Hz)")
        print(f"   targets: p99 <= {1.1 * per:.1f} ms, gap <= 100 ms"
              + (f", age p99 <= {per + 5:.1f} ms" if r["processes"] > 1 or r["mode"] == "shards" else ""))
    if len(runs) == 2 and all("gcs_cpu_cores" in r for r in runs):
        s, u = runs
        sp = max((f.get("period_p99_ms") or math.nan) for f in s["flights"].values())
        up = u["flights"]["single"].get("period_p99_ms") or math.nan
        sg = max((f.get("setpoint_gap_max_ms") or math.nan) for f in s["flights"].values())
        ug = u["flights"]["single"].get("setpoint_gap_max_ms") or math.nan
        print(f"\n== ratios, sharded / single process (same mission, same run): worst shard p99 {sp:.1f} / {up:.1f} ms "
              f"= {sp / up:.2f}; largest gap {sg:.0f} / {ug:.0f} ms = {sg / ug:.2f}; ground-station CPU "
              f"{s['gcs_cpu_cores']:.3f} / {u['gcs_cpu_cores']:.3f} cores = {s['gcs_cpu_cores'] / u['gcs_cpu_cores']:.2f}")
    if check:
        print(f"\n== tvgf check of the mission with the partition: exit {check['exit_code']} in {check['wall_s']:.1f} s"
              f" ({check.get('last_line', '')})")
    print("load average now: " + " ".join(f"{x:.2f}" for x in os.getloadavg()))


def run_check(groups, a, tmp: Path) -> dict:
    urls = {}
    for g in groups:                      # placeholder urls: check does not connect
        for i, nm in enumerate(g["followers"] + [g["leader"]]):
            urls[nm] = f"udpout:127.0.0.1:{20000 + 1000 * g['fleet'] + len(urls) % 1000}"
    m = write_yaml(mission_dict(groups, "bench-shards-check", a.rate, a.duration, urls, None), tmp / "mission-check.yaml")
    cmd = [sys.executable, "-m", "gcs.cli", "check", str(m)] + (["--shards", partition(groups, a.shards), "--share-latency-ms", "50"] if a.shards > 1 else [])
    t = time.monotonic()
    try:
        r = subprocess.run(cmd, cwd=str(ROOT), env=_env(), capture_output=True, text=True, timeout=a.timeout)
        code, text = r.returncode, (r.stdout + r.stderr)
    except subprocess.TimeoutExpired:
        code, text = None, f"timed out after {a.timeout:g} s"
    lines = [ln for ln in text.splitlines() if ln.strip()]
    return {"exit_code": code, "wall_s": time.monotonic() - t, "last_line": lines[0][:200] if lines else ""}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=500)
    ap.add_argument("--group-size", type=int, default=10, help="vehicles per group: 1 leader + followers (default 10)")
    ap.add_argument("--fleets", type=int, default=2, help="tvgf fleet processes (MAVLink networks; <= 250 vehicles each)")
    ap.add_argument("--shards", type=int, default=4)
    ap.add_argument("--rate", type=float, default=20.0)
    ap.add_argument("--duration", type=float, default=20.0, help="s of formation flight")
    ap.add_argument("--quick", action="store_true", help="40 vehicles in groups of 5, 2 fleets, 2 shards, 12 s (options given override)")
    ap.add_argument("--per-agent", action="store_true", help="per-agent Zenoh keys instead of --share-batch")
    ap.add_argument("--force", action="store_true", help="tvgf fly --force (fly even if the preflight fails; recorded)")
    ap.add_argument("--no-single", action="store_true", help="skip the single-process flight (no ratio)")
    ap.add_argument("--no-sharded", action="store_true", help="only the single-process flight")
    ap.add_argument("--check", action="store_true", help="also time tvgf check of the mission with the partition")
    ap.add_argument("--barrier-timeout", type=float, default=180.0)
    ap.add_argument("--timeout", type=float, default=420.0, help="s a flight may take from launch to exit")
    ap.add_argument("--keep", metavar="DIR", help="keep missions, run folders and logs here (default: a temp dir)")
    ap.add_argument("--json", action="store_true", help="print the figures as one JSON document")
    raw = sys.argv[1:] if argv is None else argv
    a = ap.parse_args(raw)
    if a.quick:
        given = {x.split("=")[0] for x in raw}
        # groups of 5 (a square of 4 followers, sides 11.3 m): with 10 (sides 5.5 m against the 4.65 m the
        # reference loop's margin asks) the hover preflight on the persona's wandering hover states
        # failed now and then (sampled_loop, collision_predicted)
        # 12 s of formation: the final error is the mean over the last 10 s (gcs.bridge.ticker.FINAL_WINDOW_S);
        # over a 5-s formation it was the whole formation, and the followers start it from their hover
        # (0.7 m mean, 1.2-1.5 m worst in its first 2 s, 0.42 m mean at 5 s): 0.77-1.07 m against the 1-m
        # tolerance, reached or not by chance (2026-12-25)
        for opt, val in (("--vehicles", 40), ("--shards", 2), ("--duration", 12.0), ("--fleets", 2), ("--group-size", 5)):
            if opt not in given:
                setattr(a, opt[2:].replace("-", "_"), val)
    if not (0 < a.rate <= 50) or not (0 < a.duration <= 600):
        print("bench_shards: --rate expected in (0, 50] Hz and --duration in (0, 600] s", file=sys.stderr)
        return 2
    try:
        groups = layout(a.vehicles, a.group_size, a.fleets, a.shards)
    except ValueError as exc:
        print(f"bench_shards: {exc}", file=sys.stderr)
        return 2
    tmpctx = None
    if a.keep:
        tmp = Path(a.keep)
        tmp.mkdir(parents=True, exist_ok=True)
    else:
        tmpctx = tempfile.TemporaryDirectory(prefix="bench-shards-")
        tmp = Path(tmpctx.name)
    runs, check = [], None
    try:
        if a.check:
            check = run_check(groups, a, tmp)
        if not a.no_sharded:
            runs.append(fly(groups, a, tmp, sharded=True))
        if not a.no_single:
            runs.append(fly(groups, a, tmp, sharded=False))
    finally:
        if tmpctx is not None:
            tmpctx.cleanup()
    if a.json:
        print(json.dumps({"runs": runs, "check": check, "loadavg": os.getloadavg()}, default=str))
    else:
        report(runs, check)
    ok = all(f.get("status") is not None for r in runs for f in r["flights"].values()) and not any(r["timed_out"] for r in runs)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
