"""End-to-end safety policies of `tvgf fly` against the built-in fleet (its own process, loopback):
the geofence holds the vehicles outside it, and a pair below r_min is held (on_rmin: hold)."""
from __future__ import annotations

import json

import pytest
import yaml
from test_fly_e2e import DEMO, connect_args, running_fleet, summary, tvgf

pytestmark = pytest.mark.e2e


def _events(folder):
    return [json.loads(ln) for ln in (folder / "events.jsonl").read_text().splitlines() if ln.strip()]


def test_geofence_holds_the_vehicles_outside_it_and_logs_why(tmp_path):
    # demo-uav: G1 around (0, 0), G3 around (0, 50) m: a 40 m fence leaves all of G3 outside
    with running_fleet() as fl:
        r = tvgf("fly", DEMO, *connect_args(DEMO, fl), "--duration", "8", "--altitude", "3",
                 "--geofence-radius", "40", "--land-timeout", "20", "--out", str(tmp_path / "r"))
    s = summary(tmp_path / "r")
    fenced = {f["vehicle"] for f in s["failsafes"] if "geofence" in f["reason"]}
    assert {"F7", "F8", "F9", "F10", "L3"} <= fenced, s["failsafes"]
    assert not fenced & {"F1", "F2", "F3", "L1"}, s["failsafes"]
    assert "geofence" in s["held_groups"]
    ev = [e for e in _events(tmp_path / "r") if e["kind"] == "failsafe" and "geofence" in e.get("text", e.get("reason", ""))]
    assert ev, "geofence failsafes must be in events.jsonl"
    assert all(s["landed_at_end"].values()), s["landed_at_end"]
    assert r.returncode == 1          # the held group did not reach its formation


def test_pair_below_r_min_is_held_and_the_override_is_recorded(tmp_path):
    # r_min raised above the polygon side of G1/G2 (6.93 m): A2 fails, so the flight needs --force,
    # and the live monitor must hold every pair that comes below r_min
    m = yaml.safe_load(open(DEMO))
    m["r_min"] = 7.0
    mission = tmp_path / "tight.yaml"
    mission.write_text(yaml.safe_dump(m, sort_keys=False))
    with running_fleet(mission=str(mission)) as fl:
        r0 = tvgf("fly", str(mission), *connect_args(str(mission), fl), "--out", str(tmp_path / "refused"))
        assert r0.returncode == 1 and "nothing armed" in r0.stderr
        # --no-entry: the policy under test is the formation's live r_min monitor; the entry's altitude
        # layers are r_min + 1 m = 8 m apart here and climbing 13 vehicles through them and back took
        # ~105 s (CI, 2026-12-22: climb done at 60 s, descend done at 131 s of the run). The fleet boots
        # every vehicle on its slot, so the formation starts with the same pairs below 7 m (the polygon
        # sides, 6.93 m, and each follower and its leader, 4 m)
        r = tvgf("fly", str(mission), *connect_args(str(mission), fl), "--force", "--no-entry", "--duration", "8",
                 "--altitude", "3", "--land-timeout", "20", "--out", str(tmp_path / "r"))
    s = summary(tmp_path / "r")
    assert s["forced"], "the override must be recorded"
    held = [f["reason"] for f in s["failsafes"] if "< r_min 7 m: holding both" in f["reason"]]
    # in G1 and in G2 some pair comes below 7 m and is held: a polygon side (6.93 m on the slots) or a
    # follower and its leader (4 m). Which pair is first varies with PX4's estimator wander (~0.2-0.4 m
    # per vehicle, tests/test_persona_calibration.py); a vehicle held with its leader holds where it is,
    # so its sides may then stay just above 7 m
    pairs = [tuple(r.split(" ", 1)[0].split("-")) for r in held]
    for group in ({"F1", "F2", "F3", "L1"}, {"F4", "F5", "F6", "L2"}):
        assert any(set(p) <= group for p in pairs), (group, s["failsafes"])
    assert all(s["landed_at_end"].values()), s["landed_at_end"]
    assert r.returncode == 1
