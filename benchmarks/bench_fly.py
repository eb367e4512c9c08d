"""Benchmark of the ground station: N vehicles at R Hz against the built-in fleet in another process.

    python benchmarks/bench_fly.py                      # 100 vehicles, 50 Hz, pymavlink and mavsdk
    python benchmarks/bench_fly.py --counts 100 250 --backends pymavlink

For each (count, backend): a generated mission (groups of 1 leader vehicle + 3 followers on
4 m triangles, groups 20 m apart), the fleet (`tvgf fleet --mission`, model px4) and
`tvgf fly` as two processes on 127.0.0.1. Printed: loop period p50/p99 (target: p99 within 10 %
of nominal), largest setpoint gap while in offboard (target <= 100 ms), CPU of the ground station
during the formation phase (target < 1 core), its peak RSS and RSS per vehicle, final error, and
a baseline measured in the same run: the p99 period of a bare asyncio loop on the same schedule
(no work), with the ratio of the bridge's p99 to it.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gcs.cli.fleet_process import FleetProcess  # noqa: E402
from gcs.mission.loader import load_mission  # noqa: E402


def make_mission(count: int, path: Path) -> Path:
    groups = count // 4
    cols = math.ceil(math.sqrt(groups))
    G, edges, pins = [], [], []
    sid = 1
    for k in range(groups):
        cn, ce = 20.0 * (k // cols), 20.0 * (k % cols)
        fol = []
        for q in range(3):
            a = 2 * math.pi * q / 3
            fol.append({"name": f"F{k}_{q}", "x0": [cn + 4 * math.cos(a), ce + 4 * math.sin(a), 0.0, 0.0],
                        "vehicle": {"sysid": sid}})
            sid += 1
        G.append({"name": f"G{k}", "leader": {"name": f"L{k}", "x0": [cn, ce, 0.0, 0.0], "vehicle": {"sysid": sid}},
                  "formation": {"shape": "polygon", "radius": 4.0, "rate": 0.4, "spin_up": 4.0},
                  "followers": fol})
        sid += 1
        edges += [{"from": f"F{k}_0", "to": f"F{k}_1"}, {"from": f"F{k}_1", "to": f"F{k}_2"},
                  {"from": f"F{k}_2", "to": f"F{k}_0"}]
        pins.append({"leader": f"L{k}", "follower": f"F{k}_0"})
    m = {"name": f"bench-{count}", "dynamics": {"preset": "uav", "beta1": 0.0, "beta2": 0.0},
         "r_min": 1.5, "horizon": 30, "design": {"R": [25, 25]},
         "flight": {"rate": 50, "duration": 20, "altitude": 3.0, "geofence_radius": 1000}, "groups": G,
         "topology": {"edges": edges, "pins": pins}}
    path.write_text(yaml.safe_dump(m, sort_keys=False))
    return path


def bare_loop_p99(rate: float, seconds: float = 3.0) -> float:
    """Baseline: p99 period (s) of an asyncio loop that only sleeps to the same fixed-rate schedule
    as the bridge's tick, on this machine now (timer and scheduler jitter, no work)."""
    async def run():
        dt, periods = 1.0 / rate, []
        nxt = last = time.monotonic()
        while len(periods) < seconds * rate:
            nxt += dt
            await asyncio.sleep(max(0.0, nxt - time.monotonic()))
            now = time.monotonic()
            periods.append(now - last)
            last = now
        return sorted(periods)[int(0.99 * (len(periods) - 1))]
    return asyncio.run(run())


def bench(count: int, rate: float, duration: float, backend: str, tmp: Path, realtime: bool = False) -> dict:
    mpath = make_mission(count, tmp / f"bench-{count}.yaml")
    ms = load_mission(mpath)
    fleet = FleetProcess(["--mission", str(mpath), "--model", "px4", "--quiet"], own_session=False)
    out = tmp / f"run-{count}-{backend}"
    args = [sys.executable, "-m", "gcs.cli", "fly", str(mpath), "--rate", str(rate), "--duration", str(duration),
            "--altitude", "3", "--out", str(out), "--quiet", "--json", "--backend", backend,
            "--connect-timeout", "60", "--arm-timeout", "60", "--takeoff-timeout", "90"] + (["--realtime"] if realtime else [])
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    fleet.start(120.0)
    urls = fleet.urls_by_name()
    for v in ms.vehicles:
        args += ["--connect", f"{v.agent}={urls[v.agent]}"]
    base_p99 = bare_loop_p99(rate)             # same machine, fleet process running, no bridge yet
    try:
        fout = open(tmp / f"fly-{count}-{backend}.out", "w+")        # a file: a big summary must not fill a pipe
        ferr = open(tmp / f"fly-{count}-{backend}.err", "w+")
        p = subprocess.Popen(args, cwd=str(ROOT), env=env, stdout=fout, stderr=ferr, text=True)
        ps = psutil.Process(p.pid)
        fps = psutil.Process(fleet.proc.pid)
        ev = out / "events.jsonl"
        cpu0 = None
        rss = 0
        t_start = None
        while p.poll() is None:
            try:
                rss = max(rss, ps.memory_info().rss)
                if cpu0 is None and ev.exists() and "formation started" in ev.read_text():
                    ct, ft = ps.cpu_times(), fps.cpu_times()
                    cpu0 = (time.monotonic(), ct.user + ct.system, ft.user + ft.system)
                    t_start = cpu0[0]
                if cpu0 is not None and t_start is not None and time.monotonic() - t_start >= duration - 0.5:
                    ct, ft = ps.cpu_times(), fps.cpu_times()
                    cpu1 = (time.monotonic(), ct.user + ct.system, ft.user + ft.system)
                    t_start = None
            except psutil.NoSuchProcess:
                break
            time.sleep(0.2)
        p.wait()
        fout.seek(0)
        ferr.seek(0)
        stdout, stderr = fout.read(), ferr.read()
    finally:
        fleet.stop()
    try:
        s = json.loads(stdout)
    except json.JSONDecodeError:
        return {"count": count, "backend": backend, "error": (stderr.strip().splitlines() or ["?"])[-1]}
    load = os.getloadavg()[0]
    res = {"count": count, "backend": backend, "rate": rate, "status": s["status"],
           "error": s.get("error"),
           "scheduling": s["loop"].get("scheduling"),
           "p50_ms": 1000 * (s["loop"]["period_p50"] or math.nan), "p99_ms": 1000 * (s["loop"]["period_p99"] or math.nan),
           "baseline_bare_loop_p99_ms": 1000 * base_p99,
           "p99_over_baseline": (s["loop"]["period_p99"] or math.nan) / base_p99,
           "max_gap_ms": 1000 * s["link"]["setpoint_gap_max"], "overruns": s["loop"]["overruns"],
           "tick_work_p50_ms": 1000 * (s["loop"].get("tick_work_p50") or math.nan),
           "tick_work_p99_ms": 1000 * (s["loop"].get("tick_work_p99") or math.nan),
           "tick_parts_p50_ms": {k: round(1000 * v, 2) for k, v in (s["loop"].get("tick_parts_p50") or {}).items()
                                 if v is not None},
           "tick_parts_p99_ms": {k: round(1000 * v, 2) for k, v in (s["loop"].get("tick_parts_p99") or {}).items()
                                 if v is not None},
           "rss_mb": rss / 2 ** 20, "rss_kb_per_vehicle": rss / 1024 / count,
           "final_pos_err_max": s["final_position_error_max"], "formation_reached": s["formation_reached"],
           "loadavg_1min_at_end": load}
    if cpu0 is not None and "cpu1" in locals():
        dt = cpu1[0] - cpu0[0]
        res["gcs_cpu_cores"] = (cpu1[1] - cpu0[1]) / dt
        res["fleet_cpu_cores"] = (cpu1[2] - cpu0[2]) / dt
        res["gcs_cpu_ms_per_vehicle_s"] = 1000 * res["gcs_cpu_cores"] / count
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument("--counts", type=int, nargs="+", default=[100])
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--backends", nargs="+", default=["pymavlink", "mavsdk"], choices=["pymavlink", "mavsdk"])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--realtime", action="store_true", help="tvgf fly --realtime (SCHED_RR)")
    a = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as td:
        for c in a.counts:
            for b in a.backends:
                r = bench(c, a.rate, a.duration, b, Path(td), a.realtime)
                rows.append(r)
                print(json.dumps(r) if a.json else
                      "  ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items()),
                      flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
