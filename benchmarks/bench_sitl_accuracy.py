"""Formation accuracy on real PX4 SITL against PX4's own position hold, measured in the same run.

On 6 PX4 SIH instances (missions/sitl-px4.yaml's groups, booted 1-3 m off their slots), two
flights one after the other on the same instances:

1. **hold**: the same mission with the polygons not rotating (rate 0): every vehicle is told to
   hold a fixed point (pva setpoints with zero velocity and acceleration, i.e. PX4's own position
   hold of a fixed setpoint) - the baseline: PX4's position-hold error in this run;
2. **formation**: the mission as shipped (polygons rotating at 0.4 rad/s, 1.6 m/s), in the chosen
   setpoint mode.

Printed: per flight the mean position tracking error over the last 10 s (per follower and
overall), the largest, and the ratio formation / hold (the goal: <= 1.5). Needs TVGF_PX4_SITL
(tests/sitl.py finds it); 127.0.0.1 only.

Usage: python benchmarks/bench_sitl_accuracy.py [--setpoint pva|accel|velocity] [--duration 25]
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import sitl as S  # noqa: E402
from test_sitl_flights import PX4_MISSION, fly, formation_errors, off_slot_homes  # noqa: E402


def static_variant(src: Path, dst: Path) -> Path:
    text = src.read_text().replace("rate: 0.4", "rate: 0.0")
    dst.write_text(text.replace("name: sitl-px4", "name: sitl-px4-hold"))
    return dst


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--setpoint", default="pva", choices=("pva", "accel", "velocity"))
    ap.add_argument("--duration", type=float, default=25.0)
    a = ap.parse_args()
    os.environ.setdefault("CI", "")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        hold_mission = static_variant(PX4_MISSION, tmp / "hold.yaml")
        with S.px4_sitl(6, off_slot_homes(PX4_MISSION, seed=1), run_dir=tmp / "sitl") as run:
            res = {}
            for name, mission in (("hold", hold_mission), ("formation", PX4_MISSION)):
                out = tmp / name
                code, s, err = fly(mission, run.urls, out, "--setpoint", a.setpoint, "--duration", f"{a.duration:g}")
                if code != 0:
                    print(f"{name}: exit {code}: {s.get('error')} {err[-400:]}")
                e = formation_errors(out)
                res[name] = e
                print(f"{name:>9} ({a.setpoint}): mean error over the last 10 s {e.mean():.3f} m "
                      f"(per follower {', '.join(f'{x:.2f}' for x in e)}), final max "
                      f"{s.get('final_position_error_max')}, loop p99 {1000 * s['loop']['period_p99']:.1f} ms")
        ratio = res["formation"].mean() / res["hold"].mean()
        print(f"formation / PX4's own hold = {ratio:.2f} (goal <= 1.5)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
