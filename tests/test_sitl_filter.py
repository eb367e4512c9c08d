"""The runtime safety filter on real PX4 SITL: two SIH vehicles whose formation slots cross.

The crossing mission of tests/test_fly_filter.py (crossing-slots.yaml with the slots meeting at
t = 6 s, closing at 4 m/s, r_min 0.5 m; refused by check, so flown with --force) on 2 real PX4 SIH
instances booted on their slots, the reference loop with pva setpoints (PX4's default here). With
the filter (the default) the pair never comes below r_min; with --no-filter it does (and the
on_rmin hold acts after the fact). Both flights exit 1: the slots themselves collide, so the
formation is not reached. Measured 2026-12-20: 2.46 m with the filter (active on 118 of 241 ticks,
largest correction 4.0 m/s^2), 0.373 m without. SITL is found through TVGF_PX4_SITL (tests/sitl.py).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import sitl as S
from gcs.mission.loader import load_mission
from test_fly_filter import crossing_mission
from test_sitl_flights import off_slot_homes

pytestmark = pytest.mark.sitl

ROOT = Path(__file__).resolve().parents[1]


def _fly(mission: Path, urls: list, out: Path, *extra, codes=(1,)) -> dict:
    """One flight of the crossing mission; exit status in ``codes`` (1: the formation not reached, the
    filter keeping the pair apart or the r_min hold holding it; 0: reached, which a flight without
    the filter can be when PX4's own errors make the pair miss r_min)."""
    ms = load_mission(mission)
    args = []
    for v in ms.vehicles:
        args += ["--connect", f"{v.agent}={urls[v.sysid - 1]}"]
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "fly", str(mission), *args, "--altitude", "5", "--loop",
                        "reference", "--setpoint", "pva", "--force", "--out", str(out), "--quiet", *extra],
                       cwd=str(ROOT), env=env, capture_output=True, text=True, timeout=400)
    assert (out / "summary.json").exists(), r.stderr[-1500:]
    s = json.loads((out / "summary.json").read_text())
    assert r.returncode in codes and s["status"] == "completed", (r.returncode, s.get("error"), r.stderr[-800:])
    assert s["armed_at_end"] == [] and all(s["landed_at_end"].values()), s["landed_at_end"]
    return s


def test_px4_crossing_slots_kept_apart_by_the_filter_and_breached_without(tmp_path):
    mission = Path(crossing_mission(tmp_path))
    homes = off_slot_homes(mission, seed=3, lo=0.0, hi=0.01)          # on their slots for t = 0
    with S.px4_sitl(len(load_mission(mission).vehicles), homes, run_dir=tmp_path) as r:
        on = _fly(mission, r.urls, tmp_path / "filter")
        off = _fly(mission, r.urls, tmp_path / "no-filter", "--no-filter", codes=(0, 1))
    r_min = on["r_min"]
    sf = on["safety_filter"]
    assert sf["enabled"] and sf["ticks_active"] > 0 and sf["ticks_with_slack"] == 0, sf
    assert on["min_distance"]["groups"]["G1"]["value"] > r_min and on["time_below_rmin"]["G1"] == 0, on["min_distance"]
    assert not off["safety_filter"]["enabled"] and "safety filter off" in off["forced"]
    d_off = off["min_distance"]["groups"]["G1"]["value"]
    held = [f for f in off["failsafes"] if "< r_min" in f["reason"]]
    # without the filter the slots pass through each other (nominal distance 0), but real PX4's own
    # tracking error (0.4-0.6 m) decides by how much they miss: 0.20 / 0.26 / 0.39 m in three CI runs, 0.62 m once
    # (r_min 0.5 m). So: they came within r_min + 0.5 m, far closer than with the filter, and when
    # they breached r_min the supervisor held them
    assert d_off < r_min + 0.5 and on["min_distance"]["groups"]["G1"]["value"] > d_off + 0.5, (d_off, on["min_distance"])
    assert d_off >= r_min or held, (d_off, off["failsafes"])
    print(f"real PX4 crossing slots: with the filter {on['min_distance']['groups']['G1']['value']:.2f} m "
          f"(active {sf['ticks_active']} of {sf['ticks']} ticks), without {d_off:.3f} m")
