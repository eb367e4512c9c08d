"""gcs.preflight.check + gcs.cli: the preflight report and `tvgf check` end to end (subprocesses)."""
import copy
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from gcs.preflight.check import check_times, run_check
from gcs.cli.main import main
from gcs.mission.loader import load_mission, mission_from_dict

ROOT = Path(__file__).resolve().parents[1]
CHECK_IDS = ["A1", "A2", "A3", "A4", "A5", "A6", "pinning", "feasibility_7", "hurwitz", "sampled_loop",
             "collision_paper", "collision_rigorous", "collision_certified", "collision_predicted"]
REPORTED_ONLY = {"collision_paper", "collision_rigorous"}         # never gate (sampled_loop gates with a flight section)
GROUP_KEYS = {"name", "gamma_k", "e0_norm", "bound_paper", "margin_paper", "min_distance_predicted",
              "guaranteed_min_distance", "tolerable_radius", "tolerable_radius_paper", "tolerable_radius_rigorous",
              "level_set", "exact_norm", "min_distance_sampled"}


def _tvgf():
    exe = shutil.which("tvgf")
    if exe is None:
        subprocess.run([sys.executable, "-m", "pip", "install", "-q", "-e", str(ROOT)], check=True, cwd=ROOT)
        exe = shutil.which("tvgf")
    assert exe is not None, "the tvgf console script is not installed"
    return exe


def _start(args, exe=None):
    cmd = ([exe] if exe else [sys.executable, "-m", "gcs.cli"]) + ["check"] + [str(a) for a in args]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONWARNINGS": "ignore"})


def _finish(p):
    out, err = p.communicate(timeout=300)
    return p.returncode, out, err


def _bad_files(tmp: Path) -> dict:
    """One bad mission file per kind of problem: name -> (path, text the error must contain)."""
    good = yaml.safe_load((ROOT / "missions/demo-uav.yaml").read_text())
    cases = {}

    def put(name, data=None, text=None, must=""):
        p = tmp / f"{name}.yaml"
        p.write_text(text if text is not None else yaml.safe_dump(data, sort_keys=False))
        cases[name] = (p, must)

    d = copy.deepcopy(good); del d["r_min"]; put("missing_field", d, must="r_min")
    d = copy.deepcopy(good); d["horizn"] = 5; put("unknown_field", d, must="horizn")
    d = copy.deepcopy(good); d["design"]["R"] = [[1, 0, 0]]; put("matrix_shape", d, must="design.R")
    d = copy.deepcopy(good); d["groups"][0]["followers"][0]["position"] = ["__import__('os')", "0"]
    put("import_formula", d, must="groups[0].followers[0].position[0]")
    d = copy.deepcopy(good); d["groups"][0]["followers"][0]["position"] = ["os.system('x')", "0"]
    put("attribute_formula", d, must="groups[0].followers[0].position[0]")
    d = copy.deepcopy(good); d["topology"]["edges"][0]["from"] = "F99"; put("unknown_agent", d, must="F99")
    d = copy.deepcopy(good); d["groups"][1]["followers"][0]["name"] = "F1"; put("duplicate_name", d, must="used twice")
    d = copy.deepcopy(good); d["groups"][1]["leader"]["vehicle"]["sysid"] = 11; put("duplicate_sysid", d, must="sysid")
    d = copy.deepcopy(good); del d["groups"][2]["followers"][3]["x0"]; put("missing_x0", d, must="groups[2].followers[3].x0")
    put("yaml_syntax", text="name: [unclosed\n  groups: {\n", must="not valid YAML")
    put("not_mapping", text="- just\n- a list\n", must="expected a mapping")
    d = yaml.safe_load((ROOT / "missions/paper-3d.yaml").read_text())
    d["groups"][0]["followers"][0] = {"name": "F1", "position": ["sin(t)", "cos(t)", "0"]}
    put("non_flat_positions", d, must="flat_output")
    cases["not_found"] = (tmp / "does-not-exist.yaml", "file not found")
    return cases


ALL_KINDS = ["missing_field", "unknown_field", "matrix_shape", "import_formula", "attribute_formula", "unknown_agent",
             "duplicate_name", "duplicate_sysid", "missing_x0", "yaml_syntax", "not_mapping", "non_flat_positions",
             "not_found"]
# every kind runs through main() in process; these also as real subprocesses (each costs ~2.5 s of imports)
SUBPROCESS_KINDS = ["import_formula", "unknown_field", "yaml_syntax", "non_flat_positions", "not_found"]


@pytest.fixture(scope="module")
def bad(tmp_path_factory):
    return _bad_files(tmp_path_factory.mktemp("bad"))


@pytest.fixture(scope="module")
def runs(bad):
    """All subprocesses of this module, started together (they are import-bound) and collected."""
    exe = _tvgf()
    jobs = {
        "corrected": _start(["missions/paper-3d-corrected.yaml", "--horizon", "20", "--verbose"], exe=exe),
        "corrected_json": _start(["--json", "missions/paper-3d-corrected.yaml"]),
        "demo_json": _start(["--json", "missions/demo-uav.yaml"]),
        "paper_json": _start(["--json", "missions/paper-3d.yaml"]),
        "uav_json": _start(["--json", "missions/paper-uav.yaml", "--horizon", "15"]),
        "horizon_neg": _start(["missions/demo-uav.yaml", "--horizon", "-1"]),
    }
    for name in SUBPROCESS_KINDS:
        jobs["bad:" + name] = _start([bad[name][0]])
    jobs["bad_tvgf:import_formula"] = _start([bad["import_formula"][0], "--json"], exe=exe)
    return {name: _finish(p) for name, p in jobs.items()}


@pytest.mark.e2e
def test_corrected_passes(runs):
    rc, out, err = runs["corrected"]                    # the installed `tvgf` entry point, --verbose
    assert rc == 0, err
    assert out.splitlines()[0].startswith("PREFLIGHT PASSED") and "horizon 20 s" in out      # the verdict first
    for cid in CHECK_IDS:
        if cid in REPORTED_ONLY or cid == "sampled_loop":         # no flight section: the loop is reported
            assert any(line.startswith(cid + " ") and ("(ok)" in line or "(fail)" in line) for line in out.splitlines()), cid
        else:
            assert any(line.startswith(cid + " ") and " ok " in line for line in out.splitlines()), cid
    assert "2.2575" in out and "Traceback" not in err


@pytest.mark.e2e
def test_demo_uav_passes_json(runs):
    rc, out, err = runs["demo_json"]
    assert rc == 0, err
    d = json.loads(out)
    assert d["ok"] is True and d["mission"] == "demo-uav"
    assert [c["id"] for c in d["checks"]] == CHECK_IDS
    assert all(c["ok"] for c in d["checks"] if c["gating"])
    assert {c["id"] for c in d["checks"] if not c["gating"]} == REPORTED_ONLY
    assert all(GROUP_KEYS <= set(g) for g in d["groups"])
    # the flown loop (flight.loop: reference, as `tvgf fly` certifies it): the reference states are
    # integrated exactly at 20 Hz (no delay); stable, and the largest stable period is named
    sl = d["sampled_loop"]
    assert sl["gating"] and sl["stable"] and sl["safe"] and sl["rate_hz"] == 20 and sl["delay_s"] == 0.0
    assert sl["largest_stable_period_s"] == pytest.approx(0.4576, rel=2e-3)


@pytest.mark.e2e
def test_paper_3d_fails_with_ids(runs):
    rc, out, err = runs["paper_json"]
    assert rc == 1, err
    d = json.loads(out)
    assert d["ok"] is False
    ids = [c["id"] for c in d["checks"]]
    assert ids == CHECK_IDS
    failing = {c["id"] for c in d["checks"] if not c["ok"] and c["gating"]}
    # the printed h violates (7) and the overlapping circles violate A1; the collision checks
    # then fail too (the tracking error does not converge under the residual forcing of (7))
    assert failing == {"A1", "feasibility_7", "collision_certified", "collision_predicted"}
    f7 = next(c for c in d["checks"] if c["id"] == "feasibility_7")
    assert "7.83" in f7["detail"]                                    # sqrt(2.25^2 + 7.5^2), group G1
    des = d["design"]
    assert set(des) >= {"P", "K", "gamma", "D"}
    np.testing.assert_allclose(des["P"], [[2.257, 2.048, 1], [2.048, 3.652, 2.257], [1, 2.257, 2.734]], atol=1e-3)
    K = np.array(des["K"])
    np.testing.assert_allclose(K, -des["gamma"] * np.array(des["P"])[2:3], rtol=1e-9)
    D = np.array(des["D"])
    assert D.shape == (10, 10) and np.all(np.diag(D) > 0) and np.all(D == np.diag(np.diag(D)))
    assert [g["name"] for g in d["groups"]] == ["G1", "G2", "G3"]
    for g in d["groups"]:
        assert GROUP_KEYS <= set(g)
        assert g["gamma_k"] > 1.5 and g["e0_norm"] > 0 and g["bound_paper"] > 0


def _in_process(argv):
    """main() in this process (the subprocess path is covered above): (exit code, stdout, stderr)."""
    import contextlib
    import io
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def test_theorem1_counterexample_is_refused():
    """(10) holds in every group, the followers of G2 start on their slots, yet G1's errors reach G2
    through the inter-group pair and two of its followers come within r_min: check refuses it."""
    rc, out, err = _in_process(["check", "--json", "missions/theorem1-counterexample.yaml"])
    assert rc == 1, err
    d = json.loads(out)
    checks = {c["id"]: c for c in d["checks"]}
    assert checks["collision_paper"]["ok"] and not checks["collision_paper"]["gating"]     # (10) holds ...
    for g in d["groups"]:
        assert g["e0_norm"] < g["bound_paper"]
    assert d["groups"][1]["e0_norm"] == 0.0
    g2 = d["groups"][1]
    assert g2["min_distance_predicted_upper"] < 1.5 and g2["min_distance_predicted"] <= g2["min_distance_predicted_upper"]
    assert g2["min_distance_predicted_pair"] == ["F3", "F4"] and 0.2 < g2["min_distance_predicted_t"] < 1.0
    assert not checks["collision_predicted"]["ok"] and not checks["collision_certified"]["ok"]   # ... and yet
    assert d["ok"] is False


def test_crossing_slots_are_refused():
    """Slots crossing at 4 m/s half-way between two knots: 1.0 m apart at every knot, 0 in between."""
    rc, out, err = _in_process(["check", "--json", "missions/crossing-slots.yaml"])
    assert rc == 1, err
    d = json.loads(out)
    checks = {c["id"]: c for c in d["checks"]}
    assert not checks["A2"]["ok"] and "500.25" in checks["A2"]["detail"]
    assert d["groups"][0]["gamma_k"] < 1e-3 and not checks["collision_predicted"]["ok"]
    # what a minimum over the check's knots saw
    ms = load_mission("missions/crossing-slots.yaml")
    ts = check_times(ms.horizon)
    P = ms.formation.h(ts)[..., ms.dist_index]
    assert np.linalg.norm(P[:, 0] - P[:, 1], axis=1).min() == pytest.approx(1.0, abs=1e-9)


def test_demo_uav_at_5_hz_is_refused():
    """The one-tick delay makes the 5 Hz sampled loop unstable; check names the largest stable period.
    By default check certifies the measured loop as `tvgf fly` flies it on PX4 (one tick plus PX4
    SIH's 0.2 s response delay): more unstable still, and a shorter largest stable period."""
    rc, out, err = _in_process(["check", "--json", "missions/demo-uav-5hz.yaml"])
    assert rc == 1, err
    sl = json.loads(out)["sampled_loop"]
    assert sl["delay_s"] == pytest.approx(0.4) and not sl["stable"] and sl["spectral_radius"] == pytest.approx(1.146, abs=2e-3)
    assert sl["largest_stable_period_s"] == pytest.approx(0.0613, rel=5e-3)
    # the facts: the one-tick delay alone
    rc, out, err = _in_process(["check", "--json", "missions/demo-uav-5hz.yaml", "--delay-ticks", "1"])
    assert rc == 1, err
    d = json.loads(out)
    checks = {c["id"]: c for c in d["checks"]}
    failing = {c["id"] for c in d["checks"] if not c["ok"] and c["gating"]}
    assert failing == {"sampled_loop"}
    sl = d["sampled_loop"]
    assert sl["rate_hz"] == 5 and not sl["stable"] and sl["spectral_radius"] == pytest.approx(1.011, abs=2e-3)
    assert sl["largest_stable_period_s"] == pytest.approx(0.1929, rel=2e-3) and sl["largest_stable_period_s"] < 0.2
    assert "largest stable period 0.1929 s" in checks["sampled_loop"]["detail"]


@pytest.mark.e2e
def test_paper_uav_fails_A1(runs):
    rc, out, err = runs["uav_json"]
    assert rc == 1, err
    d = json.loads(out)
    failing = {c["id"] for c in d["checks"] if not c["ok"]}
    assert "A1" in failing and "feasibility_7" not in failing and "hurwitz" not in failing


@pytest.mark.e2e
def test_corrected_json_groups(runs):
    rc, out, err = runs["corrected_json"]
    assert rc == 0, err
    d = json.loads(out)
    for g in d["groups"]:
        assert GROUP_KEYS <= set(g)
        assert g["margin_paper"] == pytest.approx(g["bound_paper"] - g["e0_norm"], rel=1e-9)
        assert g["min_distance_predicted"] > 1.65
        # both are sound lower bounds of the same true minimum: neither is above the attained one
        assert g["guaranteed_min_distance"] <= g["min_distance_predicted_upper"] + 1e-9
        assert g["min_distance_predicted"] <= g["min_distance_predicted_upper"]
        # issue 10's "done when": the guarantee is within 10 % of the prediction
        assert g["guaranteed_min_distance"] >= 0.9 * g["min_distance_predicted_upper"]
        assert g["tolerable_radius"] >= max(g["tolerable_radius_paper"], g["tolerable_radius_rigorous"])
        assert g["guarantee_method"] in ("exact_norm", "level_set") and g["exact_norm"]["c"] > 0
        assert g["exact_norm"]["guaranteed_min_distance"] >= 0.9 * g["min_distance_predicted_upper"]


def _assert_one_line(rc, out, err, path, must, kind):
    assert rc == 2, (out, err)
    assert "Traceback" not in err and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("tvgf check: error: ") and str(path) in lines[0] and must in lines[0]
    if kind == "non_flat_positions":
        assert "C =" in lines[0]


@pytest.mark.e2e
@pytest.mark.parametrize("kind", SUBPROCESS_KINDS)
def test_bad_files_exit_2_one_line_subprocess(runs, bad, kind):
    _assert_one_line(*runs["bad:" + kind], *bad[kind], kind)


@pytest.mark.parametrize("kind", ALL_KINDS)
def test_bad_files_exit_2_one_line_in_process(bad, kind, capsys):
    path, must = bad[kind]
    rc = main(["check", str(path)])
    cap = capsys.readouterr()
    _assert_one_line(rc, cap.out, cap.err, path, must, kind)


@pytest.mark.e2e
def test_import_formula_refused_by_entry_point(runs):
    rc, out, err = runs["bad_tvgf:import_formula"]
    assert rc == 2 and out == "" and "Traceback" not in err and len(err.strip().splitlines()) == 1


@pytest.mark.e2e
def test_bad_horizon_exit_2(runs, capsys):
    rc, out, err = runs["horizon_neg"]
    msg = ["tvgf check: error: --horizon: expected a positive number of seconds"]
    assert rc == 2 and "Traceback" not in err and err.strip().splitlines() == msg
    for h in ("0", "nan", "-1e-9"):
        assert main(["check", "missions/demo-uav.yaml", f"--horizon={h}"]) == 2
        assert capsys.readouterr().err.strip().splitlines() == msg


def test_main_in_process(capsys, tmp_path):
    assert main(["check", str(tmp_path / "missing.yaml")]) == 2
    assert "file not found" in capsys.readouterr().err
    with pytest.raises(SystemExit) as ei:          # argparse usage error
        main(["check"])
    assert ei.value.code == 2


# ------------------------------------------------------------------- run_check in process
def test_check_times():
    g = check_times(30.0)
    assert g[0] == 0 and g[-1] == 30.0 and len(g) == 501
    assert len(check_times(0.5)) == 201 and len(check_times(1e4)) == 2001


def test_run_check_measured_states_override():
    ms = load_mission("missions/demo-uav.yaml")
    rep = run_check(ms, horizon=10)
    assert rep.ok and rep.check("hurwitz").ok
    assert all(g["e0_norm"] < 1e-3 for g in rep.groups)
    # followers exactly on their slots: zero error, predicted min = the formation's own separation
    h0 = ms.formation.h(0.0)
    rep0 = run_check(ms, x_init=ms.x0_leaders[ms.top.group_of] + h0, horizon=10)
    assert all(g["e0_norm"] < 1e-12 for g in rep0.groups)
    for g in rep0.groups:
        assert g["min_distance_predicted"] == pytest.approx(g["gamma_k"], rel=2.2e-3)   # both within CERT_RTOL
        assert g["guaranteed_min_distance"] == pytest.approx(g["gamma_k"], rel=1e-12)     # nothing to lose
    # two followers of G1 swapped: a large initial error; the sound checks refuse it
    x = ms.x_init.copy()
    x[[0, 1]] = x[[1, 0]]
    bad = run_check(ms, x_init=x, horizon=10)
    assert not bad.ok and not bad.check("collision_paper").ok and not bad.check("collision_certified").ok
    assert bad.to_json()["ok"] is False
    # a rate passed explicitly gates the sampled loop (the bridge passes its --rate)
    slow = run_check(ms, horizon=10, rate_hz=4.0)
    assert not slow.ok and not slow.check("sampled_loop").ok and slow.check("sampled_loop").gating


def _explicit_mission(A, B, pins=True):
    d = {"name": "x", "r_min": 0.5, "horizon": 5,
         "dynamics": {"preset": "explicit", "A": A, "B": B, "positions": [0]},
         "groups": [{"name": "G", "leader": {"name": "L", "x0": [0, 0]},
                     "followers": [{"name": "F1", "h": ["0", "0"], "x0": [0, 0]},
                                   {"name": "F2", "h": ["3", "0"], "x0": [3, 0]}]}],
         "topology": {"edges": [["F1", "F2"]], "pins": [["L", "F1"]] if pins else []}}
    return mission_from_dict(d)


def test_run_check_A3_failure_skips_design():
    ms = _explicit_mission([[1.0, 0.0], [0.0, -1.0]], [[0.0], [1.0]])
    rep = run_check(ms)
    a3 = rep.check("A3")
    assert not a3.ok and "PBH" in a3.detail
    assert rep.design is None and rep.to_json()["design"] is None
    for cid in ("hurwitz", "sampled_loop", "collision_paper", "collision_rigorous", "collision_certified",
                "collision_predicted"):
        assert not rep.check(cid).ok and "not computed" in rep.check(cid).detail
    # the same shape with a stabilizable pair passes A3 and is designed
    ok = run_check(_explicit_mission([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]]))
    assert ok.check("A3").ok and ok.design is not None and ok.check("hurwitz").ok


def test_run_check_topology_failure_skips_design():
    ms = _explicit_mission([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], pins=False)
    rep = run_check(ms)
    assert not rep.check("A5").ok and rep.design is None and not rep.ok
    assert all(g["bound_paper"] is None for g in rep.groups)


# ------------------------------------------------------------------- random missions
from hypothesis import given, settings, strategies as st  # noqa: E402

from conftest import random_topology, seeds  # noqa: E402


def mission_dict_from_topology(top, rng, radius=3.0, noise=0.3):
    """A uav mission (YAML-shaped dict) on ``top``: polygon formations, leaders 40 m apart."""
    groups = []
    for k in range(top.N):
        mem = top.members(k)
        g = len(mem)
        c = np.array([40.0 * k, 0.0])
        fol = []
        for q, i in enumerate(mem):
            ang = 2 * np.pi * q / g                      # the polygon slot at t = 0
            slot = c + radius * np.array([np.cos(ang), np.sin(ang)])
            x0 = np.concatenate([slot, [0.0, 0.0]]) + rng.uniform(-noise, noise, 4)
            fol.append({"name": top.follower_names[i], "x0": [float(v) for v in x0]})
        groups.append({"name": top.group_names[k], "leader": {"name": f"L{k}", "x0": [float(c[0]), 0.0, 0.0, 0.0]},
                       "formation": {"shape": "polygon", "radius": radius, "rate": 0.3, "spin_up": 2.0},
                       "followers": fol})
    edges = [{"from": top.follower_names[j], "to": top.follower_names[i], "weight": float(top.W[i, j])}
             for i, j in zip(*np.nonzero(top.W))]
    pins = [[f"L{k}", top.follower_names[i], float(top.W0[i, k])] for i, k in zip(*np.nonzero(top.W0))]
    return {"name": "random", "dynamics": {"preset": "uav", "beta1": 0.0, "beta2": 0.0}, "r_min": 0.5,
            "horizon": 6, "groups": groups, "topology": {"edges": edges, "pins": pins}}


@pytest.mark.slow
@settings(max_examples=15, deadline=None)
@given(seeds)
def test_random_missions_preflight(seed):
    rng = np.random.default_rng(seed)
    top = random_topology(rng, n_groups=(1, 3), sizes=(1, 4))
    ms = mission_from_dict(mission_dict_from_topology(top, rng), "random.yaml")
    np.testing.assert_array_equal(ms.top.W, top.W)
    np.testing.assert_array_equal(ms.top.W0, top.W0)
    rep = run_check(ms)
    for cid in ("A3", "A4", "A5", "A6", "pinning", "feasibility_7", "hurwitz"):
        assert rep.check(cid).ok, rep.check(cid).detail
    assert [c.id for c in rep.checks] == CHECK_IDS
    assert rep.ok == all(c.ok for c in rep.checks if c.gating)
    json.dumps(rep.to_json(), default=lambda o: o.tolist() if hasattr(o, "tolist") else float(o))
    for k, g in enumerate(rep.groups):
        size = len(top.members(k))
        if size < 2:
            assert g["gamma_k"] == np.inf
            continue
        side = 2 * 3.0 * np.sin(np.pi / size)
        assert g["gamma_k"] <= side * (1 + 1e-12) and side <= g["gamma_k_upper"] * (1 + 1e-12)
        assert g["gamma_k"] == pytest.approx(side, rel=1.1e-3)                # CERT_RTOL
        # every guarantee is a sound bound for the nominal loop: never above the attained minimum
        for key in ("guaranteed_min_distance", "guaranteed_min_distance_rigorous", "min_distance_predicted"):
            assert g[key] <= g["min_distance_predicted_upper"] + 1e-9, key
