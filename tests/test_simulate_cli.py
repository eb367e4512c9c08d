"""End-to-end: `python3 -m gcs.cli simulate ...` as a user runs it."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gcs.cli.main import main

ROOT = Path(__file__).resolve().parents[1]
CORR = str(ROOT / "missions" / "paper-3d-corrected.yaml")
PRINTED = str(ROOT / "missions" / "paper-3d.yaml")


def tvgf(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "gcs.cli", "simulate", *args], capture_output=True, text=True,
                          cwd=cwd or ROOT, timeout=300)


@pytest.mark.e2e
def test_run_writes_files_that_load_back(tmp_path):
    out = tmp_path / "run"
    p = tvgf(CORR, "--duration", "8", "--out", str(out), "--quiet")
    assert p.returncode == 0, p.stderr
    assert "final max ||e_i||" in p.stdout and p.stderr == ""
    for f in ("timeseries.npz", "timeseries.csv", "summary.json", "trajectories.png", "snapshots.png",
              "errors.png", "distances.png"):
        assert (out / f).stat().st_size > 1000, f
    d = np.load(out / "timeseries.npz")
    T = len(d["t"])
    assert d["x"].shape == (T, 10, 3) and d["u"].shape == (T, 10, 1) and d["x_leaders"].shape == (T, 3, 3)
    assert np.allclose(d["e"], d["x"] - d["h"] - d["x_leaders"][:, d["group_of"]])
    csv = np.genfromtxt(out / "timeseries.csv", delimiter=",", names=True)
    assert len(csv) == T
    assert np.allclose(csv["t"], d["t"]) and np.allclose(csv["x_F3_x2"], d["x"][:, 2, 1], rtol=1e-9)
    assert np.allclose(csv["d_F1_F2"], np.linalg.norm(d["x"][:, 0] - d["x"][:, 1], axis=1), rtol=1e-8)
    s = json.loads((out / "summary.json").read_text())
    assert s["duration"] == pytest.approx(8.0) and s["controller"] == "tvgf"
    png = (out / "errors.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.e2e
def test_json_and_collision_exit_code(tmp_path):
    p = tvgf(PRINTED, "--duration", "2", "--json", "--out", str(tmp_path / "a"), "--quiet")
    assert p.returncode == 1, p.stderr          # paper-3d as printed: followers start within r_min
    s = json.loads(p.stdout)
    assert s["collision"] is True and s["feasibility_7"]["holds"] is False
    assert s["min_distance"]["groups"]["G3"]["value"] < 1.5


def in_process(*args):
    """The same CLI entry point, without the interpreter start-up (for the many-run tests)."""
    return main(["simulate", *args])


@pytest.mark.e2e
def test_seed_reproducible_tvgf_and_apf(tmp_path, capsys):
    outs = {}
    for name, args in {"a": ("--seed", "7"), "b": ("--seed", "7"), "c": ("--seed", "8")}.items():
        for ctrl in ("tvgf", "apf"):
            o = tmp_path / f"{name}-{ctrl}"
            rc = in_process(PRINTED, "--duration", "1", "--controller", ctrl, *args, "--out", str(o), "--quiet", "--json")
            assert rc in (0, 1)
            outs[name, ctrl] = np.load(o / "timeseries.npz")
    for ctrl in ("tvgf", "apf"):
        assert np.array_equal(outs["a", ctrl]["x"], outs["b", ctrl]["x"])
        assert np.array_equal(outs["a", ctrl]["u"], outs["b", ctrl]["u"])
        assert not np.allclose(outs["a", ctrl]["x"][0], outs["c", ctrl]["x"][0])
    assert not np.allclose(outs["a", "tvgf"]["u"], outs["a", "apf"]["u"])     # the repulsion acts


@pytest.mark.e2e
def test_compare_writes_figure_and_table(tmp_path):
    out = tmp_path / "cmp"
    p = tvgf(PRINTED, "--compare", "--duration", "4", "--out", str(out), "--quiet")
    assert p.returncode == 0, p.stderr
    assert "uses paper-3d-corrected.yaml" in p.stdout
    s = json.loads((out / "summary.json").read_text())
    cases = {c["case"]: c for c in s["cases"]}
    assert cases["tvgf, (10) met"]["min_distance"] > 1.5 and cases["tvgf, (10) met"]["time_below_rmin"] == 0
    assert cases["tvgf, (10) violated"]["min_distance"] < 1.5
    assert {"min_distance", "time_below_rmin", "final_error", "control_effort"} <= set(cases["apf, (10) violated"])
    assert (out / "compare_distances.png").stat().st_size > 1000
    assert "tvgf, (10) violated" in (out / "compare.txt").read_text()


@pytest.mark.e2e
def test_runs_monte_carlo(tmp_path):
    out = tmp_path / "mc"
    p = tvgf(CORR, "--runs", "40", "--mc-scale", "0.5,0.1,0.5", "--seed", "3", "--out", str(out), "--quiet")
    assert p.returncode == 0, p.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["runs"] == 40 and s["seed"] == 3
    assert s["paper_fails_but_collision_free"] + s["paper_condition_holds"] <= 40
    assert s["contradictions_of_theorem1"] == []
    assert "(10) holds in every group" in p.stdout and (out / "montecarlo.png").exists()


@pytest.mark.e2e
@pytest.mark.parametrize("args, needle", [
    (["missing.yaml"], "missing.yaml: file not found"),
    ([CORR, "--dt", "0.2"], "unstable"),
])
def test_bad_input_exit_2_one_line(tmp_path, args, needle):
    p = tvgf(*args, "--out", str(tmp_path / "x"), cwd=tmp_path if args[0] == "missing.yaml" else None)
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], p.stderr


@pytest.mark.parametrize("args, needle", [
    ([CORR, "--dt", "-1"], "--dt"),
    ([CORR, "--duration", "0"], "--duration"),
    ([CORR, "--runs", "0"], "--runs"),
    ([CORR, "--runs", "3", "--mc-scale", "a,b"], "--mc-scale"),
    ([CORR, "--compare", "--runs", "3"], "choose one"),
    ([CORR, "--apf-gain", "-2"], "--apf-gain"),
    ([CORR, "--mc-mode", "nope"], "--mc-mode"),
])
def test_bad_option_exit_2_one_line_in_process(tmp_path, capsys, args, needle):
    try:
        rc = in_process(*args, "--out", str(tmp_path / "x"))
    except SystemExit as exc:            # argparse's own usage errors
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("usage:") and not ln.startswith(" ")]
    assert len(lines) == 1 and needle in lines[0], err


@pytest.mark.e2e
def test_bad_mission_field_exit_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text((ROOT / "missions" / "paper-3d-corrected.yaml").read_text().replace("r_min: 1.5", "r_min: -1"))
    p = tvgf(str(bad), "--out", str(tmp_path / "o"))
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and "r_min" in p.stderr
