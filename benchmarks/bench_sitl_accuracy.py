"""Formation accuracy on real PX4 SITL against PX4's own position hold, measured in the same run.

On 6 PX4 SIH instances (missions/sitl-px4.yaml's groups, booted 1-3 m off their slots), three
flights one after the other on the same instances:

1. **hold**: the same mission with the polygons not rotating (rate 0): every vehicle is told to
   hold a fixed point (pva setpoints with zero velocity and acceleration, i.e. PX4's own position
   hold of a fixed setpoint) - the baseline: PX4's position-hold error in this run;
2. **formation**: the mission as shipped (polygons rotating at 0.4 rad/s, 1.6 m/s), in the chosen
   setpoint mode;
3. **hold again**: the hold once more. PX4 SIH's hold error wanders from run to run (0.20-0.46 m
   on 2026-12-22), so the ratio is taken against the mean of the two holds (and printed against each).

A third figure comes from the formation flight's own telemetry.tlog: **PX4's own tracking** of the
position setpoints the bridge sent it (pva mode), i.e. the horizontal distance between each
LOCAL_POSITION_NED and the SET_POSITION_TARGET_LOCAL_NED position in force at that instant (both
in the vehicle's local NED frame, metres), over the same last 10 s. It is what PX4 itself does
with the motion it was asked for, whatever computed it; the formation error (against the
paper's nominal trajectory h_i + x_0k) can only be that small if protocol (6)'s references have
converged to the nominal trajectory. The bridge sends each reference its lead ahead (pva with the drag fed forward: 0 s, then adapted)
to make up for PX4's lag, so the reference of instant t is the setpoint sent at t - lead_s. So: formation / hold is issue 13's goal (<= 1.5), formation /
own tracking says how much of the error is ours rather than PX4's.

Printed: per flight the mean position tracking error over the last 10 s (per follower and
overall), the largest, the own-tracking figure and both ratios. Needs TVGF_PX4_SITL
(tests/sitl.py finds it); 127.0.0.1 only.

Usage: python benchmarks/bench_sitl_accuracy.py [--setpoint pva|accel|velocity] [--duration 25] [--keep DIR]
       [--setpoint-lead S|auto] [--vehicle-drag 1/S]
"""
from __future__ import annotations

import argparse
import bisect
import csv
import math
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import numpy as np  # noqa: E402
from pymavlink import mavutil  # noqa: E402

mavlink = mavutil.mavlink

import sitl as S  # noqa: E402
from gcs.mavlink.modes import PX4_SIH  # noqa: E402
from test_sitl_flights import PX4_MISSION, fly, formation_errors, off_slot_homes  # noqa: E402


def static_variant(src: Path, dst: Path) -> Path:
    text = src.read_text().replace("rate: 0.4", "rate: 0.0")
    dst.write_text(text.replace("name: sitl-px4", "name: sitl-px4-hold"))
    return dst


def own_tracking(out: Path, lead_s: float, last_s: float = 10.0) -> np.ndarray:
    """Per vehicle (sysid order), the mean horizontal distance (m) between the vehicle's reported
    position (LOCAL_POSITION_NED, received at t) and the reference it was following: the position of
    the SET_POSITION_TARGET_LOCAL_NED sent at t - ``lead_s`` (the bridge sends each reference
    ``lead_s`` ahead, :class:`gcs.mavlink.modes.VehicleResponse`; with ``lead_s`` 0 it is the raw
    setpoint in force), over the last ``last_s`` of the formation, from the run folder's
    telemetry.tlog (both local NED, m; tlog stamps are wall-clock s)."""
    rows = [r for r in csv.DictReader(open(out / "ticks.csv")) if r["phase"] == "formation"]
    t_end = float(rows[-1]["wall"])
    t_start = t_end - last_s
    ignore_pos = mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    log = mavutil.mavlink_connection(str(out / "telemetry.tlog"))
    sent: dict = {}                      # sysid -> ([t], [(x, y)])
    seen: dict = {}                      # sysid -> [(t, x, y)] reported
    while True:
        m = log.recv_match(type=["SET_POSITION_TARGET_LOCAL_NED", "LOCAL_POSITION_NED"])
        if m is None:
            break
        t = getattr(m, "_timestamp", 0.0)
        if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            if not (m.type_mask & ignore_pos) and math.isfinite(m.x) and math.isfinite(m.y):
                ts, xy = sent.setdefault(m.target_system, ([], []))
                ts.append(t)
                xy.append((m.x, m.y))
        elif t_start <= t <= t_end:
            seen.setdefault(m.get_srcSystem(), []).append((t, m.x, m.y))
    err = {}
    for sysid, pts in seen.items():
        if sysid not in sent:
            continue
        ts, xy = sent[sysid]
        e = [math.hypot(x - xy[k][0], y - xy[k][1]) for t, x, y in pts
             if (k := bisect.bisect_right(ts, t - lead_s) - 1) >= 0]
        err[sysid] = float(np.mean(e))
    return np.array([err[k] for k in sorted(err)])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--setpoint", default="pva", choices=("pva", "accel", "velocity"))
    ap.add_argument("--duration", type=float, default=25.0)
    ap.add_argument("--setpoint-lead", default=None, metavar="S|auto",
                    help="passed to tvgf fly (default: the autopilot's VehicleResponse.lead_s; auto: estimated "
                         "in flight, gcs.bridge.lag)")
    ap.add_argument("--keep", type=Path, default=None, metavar="DIR", help="keep the run folders in DIR")
    ap.add_argument("--vehicle-drag", type=float, default=None, metavar="1/S",
                    help="passed to tvgf fly: the drag the pva/accel setpoints cancel (default the autopilot's, "
                         "PX4 SIH 1; 0 sends the reference's own acceleration as pva feed-forward)")
    a = ap.parse_args()
    os.environ.setdefault("CI", "")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = a.keep.resolve() if a.keep else Path(tmp)
        tmp.mkdir(parents=True, exist_ok=True)
        hold_mission = static_variant(PX4_MISSION, tmp / "hold.yaml")
        with S.px4_sitl(6, off_slot_homes(PX4_MISSION, seed=1), run_dir=tmp / "sitl") as run:
            res = {}
            # the hold is flown before and after the formation: PX4 SIH's hold error wanders from run to
            # run (0.20-0.46 m on 2026-12-22), so the baseline is the mean of the two
            for name, mission in (("hold", hold_mission), ("formation", PX4_MISSION), ("hold again", hold_mission)):
                out = tmp / name.replace(" ", "-")
                extra = ["--setpoint-lead", a.setpoint_lead] if a.setpoint_lead is not None else []
                if a.vehicle_drag is not None:
                    extra += ["--vehicle-drag", f"{a.vehicle_drag:g}"]
                code, s, err = fly(mission, run.urls, out, "--setpoint", a.setpoint, "--duration", f"{a.duration:g}", *extra)
                if code != 0:
                    print(f"{name}: exit {code}: {s.get('error')} {err[-400:]}")
                e = formation_errors(out)
                res[name] = e
                if name == "formation" and a.setpoint == "pva":
                    adaptive = (s.get("setpoint_lead") or {}).get("lead_s")
                    if adaptive:
                        print(f"  adaptive leads at the end (s): {', '.join(f'{x:.2f}' for x in adaptive)}; last "
                              f"estimates {s['setpoint_lead']['estimate_s']}")
                    lead = (PX4_SIH.pva_lead_s if (a.vehicle_drag is None or a.vehicle_drag > 0) else PX4_SIH.lead_s) \
                        if a.setpoint_lead in (None, "auto") else float(a.setpoint_lead)
                    if adaptive:
                        lead = float(np.mean(adaptive))
                    raw, own = own_tracking(out, 0.0), own_tracking(out, lead)
                    res["own"] = own
                    print(f"PX4's own tracking of its references (setpoints sent {lead:g} s ahead), same "
                          f"flight, last 10 s: mean {own.mean():.3f} m (per vehicle "
                          f"{', '.join(f'{x:.2f}' for x in own)}); of the raw setpoints in force {raw.mean():.3f} m")
                    shifts = np.arange(0.0, 0.81, 0.05)
                    scan = [own_tracking(out, float(x)).mean() for x in shifts]
                    best = int(np.argmin(scan))
                    print(f"  the same against the setpoint sent s seconds earlier, s = 0..0.8: "
                          f"{', '.join(f'{x:.2f}' for x in scan)} m; smallest {scan[best]:.3f} m at s = {shifts[best]:.2f}")
                print(f"{name:>9} ({a.setpoint}): mean error over the last 10 s {e.mean():.3f} m "
                      f"(per follower {', '.join(f'{x:.2f}' for x in e)}), final max "
                      f"{s.get('final_position_error_max')}, loop p99 {1000 * s['loop']['period_p99']:.1f} ms")
        hold = 0.5 * (res["hold"].mean() + res["hold again"].mean())
        ratio = res["formation"].mean() / hold
        print(f"formation / PX4's own hold (mean of the two holds, {hold:.3f} m) = {ratio:.2f} (goal <= 1.5); "
              f"against each: {res['formation'].mean() / res['hold'].mean():.2f}, "
              f"{res['formation'].mean() / res['hold again'].mean():.2f}")
        if "own" in res:
            print(f"formation / PX4's own tracking of its setpoints = {res['formation'].mean() / res['own'].mean():.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
