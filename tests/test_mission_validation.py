"""Issue 11, items 5 and 6: every class of bad mission file gives exit 2 and ONE line on stderr naming the
file, the field and what was expected; never a traceback, never exit 1 (a failed check) for bad input,
never a silent acceptance; within a bounded time. Through ``tvgf check`` in process (gcs.cli.main.main),
and for the files that crashed or hung the process (``/dev/zero``, a FIFO, a deep nesting that overflowed
libyaml's C stack) as subprocesses with a time and memory limit.

Each case is a mutation of missions/sitl-px4.yaml (6 followers in 2 groups); ``field`` is the field path
the message must name, ``must`` a part of what it must say.
"""
from __future__ import annotations

import contextlib
import copy
import io
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from gcs.cli.main import main
from gcs.mission import limits
from gcs.mission.loader import load_mission, mission_from_dict

ROOT = Path(__file__).resolve().parents[1]
BASE = yaml.safe_load((ROOT / "missions/sitl-px4.yaml").read_text())
NAN, INF = float("nan"), float("inf")
CASE_SECONDS = 10.0            # every refusal in process, well inside (most take a few ms)


def _set(*path):
    """A mutation setting BASE[path[:-1]] = path[-1]."""
    *keys, value = path

    def mut(d):
        obj = d
        for k in keys[:-1]:
            obj = obj[k]
        obj[keys[-1]] = value
    return mut


def _explicit(A=None, B=None, positions=(0, 1)):
    dyn = {"preset": "explicit", "A": A if A is not None else [[0, 0, 1, 0], [0, 0, 0, 1], [0, 0, 0, 0], [0, 0, 0, 0]],
           "B": B if B is not None else [[0, 0], [0, 0], [1, 0], [0, 1]], "positions": list(positions)}
    return _set("dynamics", dyn)


def _formula(kind, text):
    def mut(d):
        f = {"name": "F4", "x0": [4, 25, 0, 0]}
        f[kind] = [text, "25"] if kind == "position" else [text, "25", "0", "0"]
        d["groups"][1]["followers"][0] = f
    return mut


def _chain(n):
    def mut(d):
        d["dynamics"] = {"preset": "explicit", "A": [[1.0 if j == i + 1 else 0.0 for j in range(n)] for i in range(n)],
                         "B": [[1.0 if i == n - 1 else 0.0] for i in range(n)], "positions": [0]}
        d["groups"] = [{"name": "G1", "leader": {"name": "L1", "x0": [0.0] * n},
                        "followers": [{"name": "F1", "flat_output": ["0"], "x0": [0.0] * n},
                                      {"name": "F2", "flat_output": ["5"], "x0": [5.0] + [0.0] * (n - 1)}]}]
        d["topology"] = {"edges": [{"from": "F1", "to": "F2"}], "pins": [{"leader": "L1", "follower": "F1"}]}
        d.pop("design", None)
    return mut


def _many(M):
    def mut(d):
        d["groups"] = [{"name": "G1", "leader": {"name": "L1", "x0": [0, 0, 0, 0]},
                        "formation": {"shape": "polygon", "radius": M * 0.5, "rate": 0.0},
                        "followers": [{"name": f"F{i}"} for i in range(M)]}]
        d["initial"] = {"random": {"seed": 1, "follower_scale": [1, 1, 0, 0]}}
        d["topology"] = {"edges": [{"from": f"F{i}", "to": f"F{i + 1}"} for i in range(M - 1)],
                         "pins": [{"leader": "L1", "follower": "F0"}]}
    return mut


G0F, G1F = "groups[0].formation", "groups[1].followers[0]"
# (id, mutation, field the message names, part of what it says)
CASES = [
    # NaN / inf in numeric fields
    *[(f"formation.{f}={v}", _set("groups", 0, "formation", f, v), f"{G0F}.{f}", "finite")
      for f in ("radius", "rate", "phase", "spin_up") for v in (NAN, INF, -INF)],
    ("formation.center=nan", _set("groups", 0, "formation", "center", [NAN, 0]), f"{G0F}.center[0]", "finite"),
    ("beta1=nan", _set("dynamics", "beta1", NAN), "dynamics.beta1", "finite"),
    ("beta2=inf", _set("dynamics", "beta2", INF), "dynamics.beta2", "finite"),
    ("beta1=1e308", _set("dynamics", "beta1", 1e308), "dynamics.beta1", "limit"),
    ("A nan", _explicit(A=[[0, 0, NAN, 0], [0, 0, 0, 1], [0, 0, 0, 0], [0, 0, 0, 0]]), "dynamics.A[0][2]", "finite"),
    ("A inf", _explicit(A=[[0, 0, INF, 0], [0, 0, 0, 1], [0, 0, 0, 0], [0, 0, 0, 0]]), "dynamics.A[0][2]", "finite"),
    ("B nan", _explicit(B=[[0, 0], [0, 0], [NAN, 0], [0, 1]]), "dynamics.B[2][0]", "finite"),
    ("B inf", _explicit(B=[[0, 0], [0, 0], [INF, 0], [0, 1]]), "dynamics.B[2][0]", "finite"),
    ("edge weight nan", _set("topology", "edges", 0, "weight", NAN), "topology.edges[0].weight", "finite"),
    ("pin weight inf", _set("topology", "pins", 0, "weight", INF), "topology.pins[0].weight", "finite"),
    ("Q nan", _set("design", {"Q": [NAN, 1, 1, 1]}), "design.Q", "finite"),
    ("R inf", _set("design", {"R": [INF, 1]}), "design.R", "finite"),
    ("leader x0 nan", _set("groups", 0, "leader", "x0", [NAN, 0, 0, 0]), "groups[0].leader.x0[0]", "finite"),
    ("follower x0 nan", _set("groups", 0, "followers", 0, "x0", [NAN, 0, 0, 0]), "groups[0].followers[0].x0[0]",
     "expected a finite number, got nan"),
    ("follower x0 inf", _set("groups", 0, "followers", 1, "x0", [0, INF, 0, 0]), "groups[0].followers[1].x0[1]", "finite"),
    *[(f"origin.{f}={v}", _set("flight", "origin", f, v), f"flight.origin.{f}", "finite")
      for f in ("lat", "lon", "alt") for v in (NAN, INF)],
    ("r_min nan", _set("r_min", NAN), "r_min", "finite"),
    ("initial scale nan", _set("initial", {"random": {"seed": 1, "follower_scale": [NAN, 1, 0, 0]}}),
     "initial.random.follower_scale[0]", "finite"),
    ("flight.rate inf", _set("flight", "rate", INF), "flight.rate", "finite"),
    # extreme weights, Q/R
    *[(f"edge weight {w:g}", _set("topology", "edges", 0, "weight", w), "topology.edges[0].weight", "limit")
      for w in (1e308, 1e-308)],
    *[(f"pin weight {w:g}", _set("topology", "pins", 0, "weight", w), "topology.pins[0].weight", "limit")
      for w in (1e308, 1e-308)],
    ("Q 1e308", _set("design", {"Q": [1e308, 1, 1, 1]}), "design.Q", "limit"),
    ("Q 1e-308", _set("design", {"Q": [1e-308, 1, 1, 1]}), "design.Q", "limit"),
    ("R 1e308", _set("design", {"R": [1e308, 1e308]}), "design.R", "limit"),
    ("R 1e-308", _set("design", {"R": [1e-308, 1]}), "design.R", "limit"),
    ("ragged Q", _set("design", {"Q": [[1, 0], [0]]}), "design.Q", "rows"),
    ("ragged R", _set("design", {"R": [[1, 0], [0]]}), "design.R", "rows"),
    ("Q null", _set("design", {"Q": None}), "design.Q", "got null"),
    # null / list / dict weights
    *[(f"edge weight {k}", _set("topology", "edges", 0, "weight", v), "topology.edges[0].weight", f"got {k}")
      for k, v in (("null", None), ("a list", [1]), ("a mapping", {"a": 1}))],
    *[(f"list edge weight {k}", _set("topology", "edges", 0, ["F1", "F2", v]), "topology.edges[0][2]", f"got {k}")
      for k, v in (("null", None), ("a list", [1]), ("a mapping", {"a": 1}))],
    ("seed -1", _set("initial", {"random": {"seed": -1, "follower_scale": [1, 1, 0, 0]}}), "initial.random.seed",
     "greater than or equal to 0"),
    # horizons
    *[(f"horizon {h:g}", _set("horizon", h), "horizon", "limit") for h in (1e9, 1e308, 1e5)],
    ("horizon inf", _set("horizon", INF), "horizon", "finite"),
    # formulas singular or non-finite on the horizon
    *[(f"position {f}", _formula("position", f), f"{G1F}.position", what) for f, what in (
        ("log(t)", "infinite at t = 0 s"), ("1/t", "infinite at t = 0 s"), ("sqrt(t-1)", "NaN (undefined) at t = 0 s"),
        ("tan(t)", "between t = 1.56 and 1.62 s"), ("1/0", "infinite at t = 0 s"),
        ("exp(exp(exp(t)))", "above the limit at t = 1.0"), ("t**0.5", "infinite at t = 0 s"),
        ("2**t**100", "at t = 1.0"), ("1/(t-10)", "between t = 9.96 and 10.02 s"))],
    *[(f"h {f}", _formula("h", f), f"{G1F}.h", "t = ") for f in ("log(t)", "1/t", "tan(t)", "t**0.5")],
    ("formula too costly", _formula("position", "*".join(f"sin({i}*t)" for i in range(1, 12))), f"{G1F}.position",
     "formula too costly"),
    # sizes
    ("150-state chain", _chain(150), "dynamics.A", "limit of 12"),
    ("2,000 followers", _many(2000), "groups[0].followers", "limit of 200"),
    ("20,000 followers", _many(20000), "groups[0].followers", "limit of 200"),
    # empty or malformed explicit B or positions
    ("B empty", _explicit(B=[]), "dynamics.B", "non-empty"),
    ("B empty rows", _explicit(B=[[], [], [], []]), "dynamics.B", "non-empty"),
    ("B ragged", _explicit(B=[[0, 0], [0], [1, 0], [0, 1]]), "dynamics.B", "different lengths"),
    ("A empty", _explicit(A=[]), "dynamics.A", "non-empty"),
    ("positions empty", _explicit(positions=[]), "dynamics.positions", "position components"),
    ("positions duplicate", _explicit(positions=[0, 0]), "dynamics.positions[1]", "listed twice"),
    ("positions out of range", _explicit(positions=[0, 9]), "dynamics.positions[1]", "0..3"),
    ("positions boolean", _explicit(positions=[True, 1]), "dynamics.positions[0]", "boolean"),
    # silently accepted before
    ("duplicate group names", _set("groups", 1, "name", "G1"), "groups[1].name", "used twice"),
    ("r_min true", _set("r_min", True), "r_min", "got a boolean"),
    ("r_min text", _set("r_min", "1.5"), "r_min", "got text"),
    ("duplicate pin", lambda d: d["topology"]["pins"].append({"leader": "L1", "follower": "F1", "weight": 5.0}),
     "topology.pins[2]", "duplicate pin L1 -> F1"),
    ("name with a newline", _set("groups", 0, "followers", 0, "name", "F\n1"), "groups[0].followers[0].name",
     "expected a name"),
    ("mission name a path", _set("name", "../../etc"), "name", "expected a name"),
    # found by tests/test_fuzz_missions.py: a non-text key was named as the field "None"
    ("integer key", _set("groups", 0, "followers", 0, 1, 2), "groups[0].followers[0]", "a key that is int"),
    ("null key", _set(None, 1), "(top level)", "a key that is null"),
]


def _dump(d) -> str:
    """YAML text of a mutated mission (libyaml's emitter when PyYAML has it: the 20,000-follower file
    takes 0.7 s instead of 1.8 s)."""
    return yaml.dump(d, Dumper=getattr(yaml, "CSafeDumper", yaml.SafeDumper), sort_keys=False)


def _run(argv):
    """main(argv) in this process: (rc, stdout, stderr, CPU seconds it took). CPU time, not wall time:
    the bound is on the refusal's work, and under two workers a compute-only test runs niced next to
    the flights (CI, 2026-12-25: the 20,000-follower refusal took 29.9 s of wall time at niceness +10)."""
    out, err = io.StringIO(), io.StringIO()
    t0 = time.process_time()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue(), time.process_time() - t0


def _assert_refused(result, path, field, must, command="check"):
    rc, out, err, seconds = result
    lines = err.strip().splitlines()
    assert rc == 2, (rc, err[-2000:], out[-500:])
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(f"tvgf {command}: error: {path}: {field}: "), lines[0]
    assert must in lines[0], lines[0]
    assert seconds < CASE_SECONDS, f"{seconds:.1f} s"


# the 20,000-follower file takes 3 s to parse before its refusal (5.5 s on a loaded machine): not in the fast tier
_SLOW = {"20,000 followers"}


@pytest.mark.parametrize("name,mut,field,must", [pytest.param(*c, marks=pytest.mark.slow) if c[0] in _SLOW else c
                                                  for c in CASES], ids=[c[0] for c in CASES])
def test_bad_mission_refused_in_one_line(tmp_path, name, mut, field, must):
    d = copy.deepcopy(BASE)
    mut(d)
    path = tmp_path / "m.yaml"
    path.write_text(_dump(d))
    _assert_refused(_run(["check", str(path)]), path, field, must)


def _text_case(tmp_path, old, new):
    path = tmp_path / "m.yaml"
    text = (ROOT / "missions/sitl-px4.yaml").read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize("old,new,field,must", [
    ("r_min: 1.5", "r_min: 1.5\nr_min: 0.1", "r_min", "duplicate key (line 13 and line 14"),
    ("  beta1: 0.0", "  beta1: 0.0\n  beta1: 5.0", "dynamics.beta1", "duplicate key"),
    ("    - {leader: L1, follower: F1}", "    - {leader: L1, follower: F1, follower: F2}", "topology.pins[0].follower",
     "duplicate key"),
    ("r_min: 1.5", "r_min: true", "r_min", "got a boolean"),
    ("r_min: 1.5", "r_min: .nan", "r_min", "finite"),
    ("alt: 488.0", "alt: .nan", "flight.origin.alt", "finite"),
], ids=["top-level", "nested", "flow mapping", "true", ".nan", "origin .nan"])
def test_yaml_text_refused_in_one_line(tmp_path, old, new, field, must):
    path = _text_case(tmp_path, old, new)
    _assert_refused(_run(["check", str(path)]), path, field, must)


def test_file_limits_in_process(tmp_path):
    big = tmp_path / "big.yaml"
    big.write_text("description: '" + "x" * limits.MAX_FILE_BYTES + "'\n")
    res = _run(["check", str(big)])
    assert res[0] == 2 and res[2].strip().splitlines() == [res[2].strip()] and "larger than the limit" in res[2]
    bomb = tmp_path / "bomb.yaml"
    rows = ["a0: &a0 [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]"] + [
        f"a{k}: &a{k} [" + ", ".join([f"*a{k - 1}"] * 10) + "]" for k in range(1, 9)]
    bomb.write_text("\n".join(rows) + "\n")
    rc, out, err, s = _run(["check", str(bomb)])
    assert rc == 2 and "YAML nodes once aliases are expanded" in err and s < CASE_SECONDS
    folder = tmp_path / "dir.yaml"
    folder.mkdir()
    rc, out, err, s = _run(["check", str(folder)])
    assert rc == 2 and "is a folder" in err and len(err.strip().splitlines()) == 1


def _limited(argv, seconds=60):
    """A subprocess with 2 GB of address space and a time limit: (returncode, stdout, stderr, seconds)."""
    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))
    t0 = time.monotonic()
    try:
        p = subprocess.run([sys.executable, "-m", "gcs.cli", *argv], cwd=ROOT, capture_output=True, text=True,
                           timeout=seconds, preexec_fn=limit, env={**os.environ, "PYTHONWARNINGS": "ignore"})
    except subprocess.TimeoutExpired:
        pytest.fail(f"tvgf {' '.join(argv)} still running after {seconds} s")
    return p.returncode, p.stdout, p.stderr, time.monotonic() - t0


@pytest.mark.e2e
def test_special_and_hostile_files_subprocess(tmp_path):
    """/dev/zero was read until memory ran out, a FIFO blocked the open forever, and ``[[[[...`` 100,000
    deep (200 kB) made libyaml's composer overflow the C stack (exit -11). Each now: exit 2, one line."""
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)
    deep = tmp_path / "deep.yaml"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    for path, must in (("/dev/zero", "not a regular file"), (str(fifo), "not a regular file"),
                       (str(deep), "nested deeper than the limit of 64")):
        rc, out, err, s = _limited(["check", path])
        lines = err.strip().splitlines()
        assert rc == 2 and len(lines) == 1 and must in lines[0] and "Traceback" not in err, (path, rc, err[-500:])
        assert lines[0].startswith(f"tvgf check: error: {path}: ")


# ----------------------------------------------------------------- what simulate adds
def _simulate_refused(tmp_path, mut, field, must):
    d = copy.deepcopy(BASE)
    mut(d)
    path = tmp_path / "m.yaml"
    path.write_text(_dump(d))
    res = _run(["simulate", str(path), "--out", str(tmp_path / "out"), "--quiet", "--duration", "5"])
    _assert_refused(res, path, field, must, command="simulate")


def _non_stabilizable(d):
    d["dynamics"] = {"preset": "explicit", "A": [[0, 0, 1, 0], [0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 1]],
                     "B": [[0, 0], [1, 0], [1, 0], [0, 1]], "positions": [0, 1]}
    for g in d["groups"]:
        g.pop("formation")
        for f in g["followers"]:
            f["h"] = [str(f["x0"][0] - g["leader"]["x0"][0]), str(f["x0"][1] - g["leader"]["x0"][1]), "0", "0"]


@pytest.mark.parametrize("mut,field,must", [
    (_non_stabilizable, "dynamics", "A3 fails: (A, B) is not stabilizable"),
    (lambda d: d["topology"]["edges"].extend([{"from": "F4", "to": "F1", "weight": 1.0},
                                              {"from": "F5", "to": "F1", "weight": -1.0}]),
     "topology", "A4 fails: groups form a cycle of information flow: G1 -> G2 -> G1"),
    (_set("topology", "edges", []), "topology", "A5 fails: group G1: F2, F3 not reachable from its leader"),
], ids=["non-stabilizable", "cycle of groups", "no edges"])
def test_simulate_refuses_undesignable_missions(tmp_path, mut, field, must):
    _simulate_refused(tmp_path, mut, field, must)


def test_simulate_duration_checks_formulas_past_the_horizon(tmp_path):
    d = copy.deepcopy(BASE)
    _formula("position", "1/(t - 70)")(d)                 # fine on the horizon of 60 s, a pole at 70 s
    path = tmp_path / "m.yaml"
    path.write_text(_dump(d))
    assert load_mission(path).horizon == 60
    res = _run(["simulate", str(path), "--out", str(tmp_path / "out"), "--quiet", "--duration", "80"])
    _assert_refused(res, path, f"{G1F}.position", "between t = 69.9", command="simulate")


def test_check_horizon_option_checks_formulas_past_the_horizon(tmp_path):
    d = copy.deepcopy(BASE)
    _formula("position", "sqrt(70 - t)")(d)
    path = tmp_path / "m.yaml"
    path.write_text(_dump(d))
    res = _run(["check", str(path), "--horizon", "100"])
    _assert_refused(res, path, f"{G1F}.position", "NaN (undefined) at t = 70.0")
    rc, out, err, s = _run(["check", str(path), "--horizon", "5000"])
    assert rc == 2 and "above the limit of 3600 s" in err


# ----------------------------------------------------------------- what is still accepted
def test_good_missions_and_limits_at_the_edge_still_load():
    """The limits leave room: every shipped mission loads, the 1,000-follower benchmark mission loads,
    YAML anchors and merge keys still work, abs() kinks in a position are refused but smooth formulas not."""
    for p in sorted((ROOT / "missions").glob("*.yaml")):
        ms = load_mission(p)
        assert ms.top.M >= 1
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        from bench_check import big_mission
    finally:
        sys.path.pop(0)
    assert mission_from_dict(big_mission(), "<bench>").top.M == limits.MAX_FOLLOWERS
    d = copy.deepcopy(BASE)
    _formula("position", "4 + 0.5*t - 0.01*t**2 + sin(0.3*t)*exp(-0.05*t)")(d)
    assert mission_from_dict(d, "m.yaml").top.M == 6


def test_anchors_and_merge_keys_still_work(tmp_path):
    text = (ROOT / "missions/sitl-px4.yaml").read_text().replace(
        "    formation: {shape: polygon, radius: 4.0, rate: 0.4, phase: 0.0, spin_up: 4.0}",
        "    formation: &shape {shape: polygon, radius: 4.0, rate: 0.4, phase: 0.0, spin_up: 4.0}", 1).replace(
        "    formation: {shape: polygon, radius: 4.0, rate: 0.4, phase: 0.0, spin_up: 4.0}",
        "    formation: {<<: *shape, phase: 0.5}", 1)
    path = tmp_path / "m.yaml"
    path.write_text(text)
    ms = load_mission(path)
    assert ms.top.M == 6


def test_limits_are_documented():
    """docs/limits.md states every limit of gcs.mission.limits.table() with its value."""
    doc = (ROOT / "docs/limits.md").read_text().replace("\\|", "|")      # markdown escapes | in tables
    for what, limit, _ in limits.table():
        assert what in doc and limit in doc, (what, limit)
