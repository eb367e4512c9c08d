"""`tvgf fly` against real autopilots: 6 PX4 SIH instances in 2 groups and 3 ArduCopter instances.

The vehicles boot 1-3 m off their formation slots (seeded offsets); every flight must pass both
preflights without --force, fly the entry, reach the formation within the mission's tolerance (1 m)
and end with every vehicle landed and disarmed. Flights follow one another on the same instances
(each starts from where the previous one landed: the "second flight" case), in the setpoint
modes and backends the bridge offers; the last PX4 flight kills one vehicle mid-formation.
SITL is found through TVGF_PX4_SITL / TVGF_ARDUPILOT_SITL (tests/sitl.py): in CI these tests run,
elsewhere they skip with the how-to.

Every flight is flown at ``ALTITUDE_M`` = 5 m (the missions' 10 m otherwise) for ``DURATION_S`` =
20 s of formation (the missions' 25 s): the landing from 10 m took ~20 s on PX4 and ~22 s on
ArduCopter (LAND_SPEED 0.5 m/s) in every flight of the CI run of 2026-12-22, the climb ~3 s more;
the entry's transit layers are the same above the formation plane (altitude + k * 2.5 m), and the
last 10 s of formation, which the error checks average, start 6 s after the 4-s spin-up.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pymap3d
import pytest

import sitl as S
from gcs.mission.loader import load_mission

pytestmark = pytest.mark.sitl

ROOT = Path(__file__).resolve().parents[1]
PX4_MISSION = ROOT / "missions" / "sitl-px4.yaml"
AP_MISSION = ROOT / "missions" / "sitl-ardupilot.yaml"
ALTITUDE_M = 5.0               # m above the origin for the formation plane (the missions': 10 m)
DURATION_S = 20.0              # s of formation flight (the missions': 25 s)


def off_slot_homes(mission: Path, seed: int, lo: float = 1.0, hi: float = 3.0) -> list:
    """(lat, lon, alt) per sysid 1..K: each vehicle's ground slot moved lo..hi m in a random direction."""
    ms = load_mission(mission)
    o = ms.flight.origin
    rng = np.random.default_rng(seed)
    homes = []
    for v in sorted(ms.vehicles, key=lambda v: v.sysid):
        x = ms.x_init[v.index] if v.role == "follower" else ms.x0_leaders[v.index]
        ang, r = rng.uniform(0, 2 * np.pi), rng.uniform(lo, hi)
        n, e = x[0] + r * np.cos(ang), x[1] + r * np.sin(ang)
        lat, lon, alt = pymap3d.ned2geodetic(n, e, 0.0, o.lat, o.lon, o.alt)
        homes.append((float(lat), float(lon), float(alt)))
    return homes


def fly(mission: Path, urls: list, out: Path, *extra, timeout=420) -> tuple[int, dict, str]:
    """`tvgf fly` in a subprocess against instance i = sysid i+1, at ALTITUDE_M for DURATION_S of
    formation (``extra`` may override them); returns (exit, summary, stderr)."""
    ms = load_mission(mission)
    args = []
    for v in ms.vehicles:
        args += ["--connect", f"{v.agent}={urls[v.sysid - 1]}"]
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "fly", str(mission), *args, "--out", str(out), "--quiet",
                        "--altitude", f"{ALTITUDE_M:g}", "--duration", f"{DURATION_S:g}", *extra],
                       cwd=str(ROOT), env=env, capture_output=True, text=True, timeout=timeout)
    s = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {}
    return r.returncode, s, r.stderr


def formation_errors(out: Path, last_s: float = 10.0, only: tuple = ()) -> np.ndarray:
    """Per follower (those named in ``only``, or all), the mean position tracking error (m) over the
    last ``last_s`` of the formation."""
    import csv
    rows = [r for r in csv.DictReader(open(out / "ticks.csv")) if r["phase"] == "formation"]
    t = np.array([float(r["t"]) for r in rows])
    names = [k[:-4] for k in rows[0] if k.endswith(".err") and (not only or k[:-4] in only)]
    assert names, f"no .err columns for {only} in ticks.csv"
    E = np.array([[float(r[f"{n}.err"]) for n in names] for r in rows])
    return np.nanmean(E[t > t[-1] - last_s], axis=0)


def assert_reached(code: int, s: dict, err: str, what: str, n: int) -> None:
    assert code == 0, f"{what}: exit {code}: {s.get('error')} | {err[-1500:]}"
    assert s["formation_reached"] and s["final_position_error_max"] <= s["tolerance"], what
    assert s["forced"] == [] and all(p["ok"] for p in s["preflight"].values()), (what, s["preflight"])
    for g in s["min_distance"]["groups"].values():
        assert g["value"] is None or g["value"] > s["r_min"], (what, g)
    between = (s["min_distance"]["between_groups"] or {}).get("value")
    assert between is None or between > s["r_min"], (what, between)
    assert s["armed_at_end"] == [] and len(s["landed_at_end"]) == n and all(s["landed_at_end"].values()), what
    print(f"{what}: final error max {s['final_position_error_max']:.3f} m, min distance "
          f"{min(g['value'] for g in s['min_distance']['groups'].values()):.2f} m in groups, loop p99 "
          f"{1000 * s['loop']['period_p99']:.1f} ms, largest setpoint gap {1000 * s['link']['setpoint_gap_max']:.0f} ms")


# ============================================================================ PX4
@pytest.fixture(scope="module")
def px4(tmp_path_factory):
    run = tmp_path_factory.mktemp("px4")
    with S.px4_sitl(6, off_slot_homes(PX4_MISSION, seed=1), run_dir=run) as r:
        yield r, run


def test_px4_pva_from_off_slot_boots(px4):
    r, run = px4
    code, s, err = fly(PX4_MISSION, r.urls, run / "pva")
    assert_reached(code, s, err, "PX4 reference loop, pva", 6)
    assert "entry: descend done" in (run / "pva" / "events.jsonl").read_text()
    assert formation_errors(run / "pva").mean() < 0.9
    # after "Disarmed by landing" PX4 shows OFFBOARD again; the bridge leaves it for AUTO.LOITER
    assert all(m == "AUTO.LOITER" for m in s["mode_at_end"].values()), s["mode_at_end"]


def test_px4_second_flight_accel_from_where_it_landed(px4):
    """The same instances: PX4 shows OFFBOARD again after 'Disarmed by landing'; the bridge leaves it
    before arming; the entry starts from the landing spots."""
    r, run = px4
    code, s, err = fly(PX4_MISSION, r.urls, run / "accel", "--setpoint", "accel")
    assert_reached(code, s, err, "PX4 reference loop, accel", 6)


def test_px4_velocity(px4):
    r, run = px4
    code, s, err = fly(PX4_MISSION, r.urls, run / "velocity", "--setpoint", "velocity")
    assert_reached(code, s, err, "PX4 reference loop, velocity", 6)


def test_px4_mavsdk_backend(px4):
    r, run = px4
    code, s, err = fly(PX4_MISSION, r.urls, run / "mavsdk", "--backend", "mavsdk")
    assert_reached(code, s, err, "PX4 through MAVSDK, pva", 6)
    assert s["backend"] == "mavsdk"


def test_px4_vehicle_lost_mid_formation(px4):
    """Kill F1's PX4 (group G1) 8 s into the formation: it is failsafed within stale_after, G1 holds,
    and G2 keeps its own formation and its distance from G1 (Assumption 6 kept: F4's zero-sum
    inter-group set from G1 is dropped as a whole)."""
    r, run = px4
    out = run / "lost"
    victim = r.instances[0]                        # sysid 1 = F1
    killer = threading.Thread(target=_kill_when_formation_runs, args=(out, victim.pid, 8.0), daemon=True)
    killer.start()
    code, s, err = fly(PX4_MISSION, r.urls, out)
    killer.join(5)
    assert code == 1 and s["status"] in ("completed", "aborted"), (code, s.get("error"), err[-800:])
    assert "formation started" in (out / "events.jsonl").read_text(), ("the formation never started", s.get("error"))
    assert any(f["vehicle"] == "F1" and "stale" in f["reason"] for f in s["failsafes"]), s["failsafes"]
    assert "G1" in s["held_groups"] and "G2" not in s["held_groups"], s["held_groups"]
    g2 = s["min_distance"]["groups"]["G2"]["value"]
    assert g2 > s["r_min"] and s["min_distance"]["between_groups"]["value"] > s["r_min"]
    # G2 keeps its formation: its mean error over the last 10 s (the measure of issue 13; a 2-s mean
    # after losing F1 was 0.58-1.10 m on real PX4, whose own position hold wanders 0.5 m)
    g2_err = formation_errors(out, only=("F4", "F5", "F6"))
    assert g2_err.mean() <= s["tolerance"], (g2_err, s["final_error_group"])
    assert all(s["landed_at_end"][n] for n in s["landed_at_end"] if n != "F1")
    assert [n for n in s["armed_at_end"] if n != "F1"] == []


def _kill_when_formation_runs(out: Path, pid: int, after_s: float) -> None:
    end = time.monotonic() + 400
    ev = out / "events.jsonl"
    while time.monotonic() < end:
        if ev.exists() and "formation started" in ev.read_text():
            time.sleep(after_s)
            os.kill(pid, signal.SIGKILL)
            return
        time.sleep(0.2)


# ============================================================================ ArduCopter
@pytest.fixture(scope="module")
def ardupilot(tmp_path_factory):
    run = tmp_path_factory.mktemp("ap")
    with S.ardupilot_sitl(3, off_slot_homes(AP_MISSION, seed=2), run_dir=run) as r:
        yield r, run


def test_ardupilot_accel_from_off_slot_boots(ardupilot):
    """ArduCopter's EKF uses GPS ~40 s after boot: connect waits for it. NaN-free command parameters
    (ArduCopter SITL aborts on a NaN it computes with)."""
    r, run = ardupilot
    code, s, err = fly(AP_MISSION, r.urls, run / "accel", "--connect-timeout", "120", "--arm-timeout", "60")
    assert_reached(code, s, err, "ArduCopter measured loop, accel", 3)
    assert formation_errors(run / "accel").mean() <= 0.3


def test_ardupilot_second_flight_velocity(ardupilot):
    r, run = ardupilot
    code, s, err = fly(AP_MISSION, r.urls, run / "velocity", "--setpoint", "velocity", "--connect-timeout", "60")
    assert_reached(code, s, err, "ArduCopter measured loop, velocity", 3)
    assert formation_errors(run / "velocity").mean() <= 0.5
