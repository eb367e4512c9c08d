"""`tvgf report RUN` on a real (short) flight against the built-in fleet: the figures of
`tvgf simulate` for the flight, the ideal simulation from the same measured initial states,
and the comparison."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parents[1]


def tvgf(*args, timeout=240):
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.run([sys.executable, "-m", "gcs.cli", *args], cwd=str(ROOT), env=env, capture_output=True,
                          text=True, timeout=timeout)


def test_report_draws_flight_and_ideal_figures(demo_run):
    """On the run folder of tests/conftest.py's demo_run (`tvgf demo --duration 20 --altitude 3`, the
    flight tests/test_fly_e2e.py checks): one flight fewer than a demo of its own (61 s in CI)."""
    r, run = demo_run
    assert r.returncode == 0, r.stderr[-2000:]
    r = tvgf("report", str(run), "--json")
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads(r.stdout)
    names = {Path(f).name for f in res["figures"]}
    assert {"flight-trajectories.png", "flight-errors.png", "flight-distances.png", "flight-snapshots.png",
            "ideal-trajectories.png", "ideal-errors.png", "ideal-distances.png", "flight-vs-ideal.png"} <= names
    for f in res["figures"]:
        assert Path(f).stat().st_size > 10_000
    s = json.loads((run / "summary.json").read_text())
    fl, ideal = res["flight"], res["ideal"]
    # the report's flight numbers are the flight's own records
    assert abs(fl["final_position_error_max"] - s["final_position_error_max"]) < 0.05
    assert abs(fl["min_distance"]["G1"] - s["min_distance"]["groups"]["G1"]["value"]) < 0.05
    # the ideal loop from the same measured start tracks at least as well as the flight
    assert ideal["final_position_error_max"] <= fl["final_position_error_max"] + 1e-9
    assert abs(ideal["duration"] - fl["duration"]) < 0.2
    assert (run / "report" / "comparison.json").exists()


def test_report_of_a_folder_that_is_not_a_run(tmp_path):
    r = tvgf("report", str(tmp_path))
    assert r.returncode == 2 and "not a complete run folder" in r.stderr and r.stderr.count("\n") == 1
