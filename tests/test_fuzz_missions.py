"""Issue 11 item 5: a property-based fuzzer of mission files (hypothesis), seeded from the shipped missions.

Each case takes one of ``missions/*.yaml`` and applies one to three mutations to its data or its text:
a value replaced by a hostile one (NaN, inf, 1e308, 1e-308, huge integers, booleans, null, text, lists,
mappings, long strings), a number scaled or negated, a key deleted, renamed or added, a value wrapped in
a list or a list cut to its first item, a list item duplicated (names, edges, pins), a formula replaced or
composed with a singular, costly or hostile one (``log``, poles, towers of powers, ``__import__``), or
the YAML text truncated, duplicated or given a stray character. Then ``tvgf check`` runs in process
(``gcs.cli.main.main``) and the contract is asserted:

* exit 2 with exactly one line on stderr, ``tvgf check: error: FILE: ...``, and nothing on stdout; or
* exit 0 / 1 with the report (its first line the verdict, ``PREFLIGHT PASSED`` / ``PREFLIGHT FAILED``);
* never a traceback, never another status, and every case ends within ``CASE_GUARD_S`` (a hang guard:
  SIGALRM turns a hang into a failing example instead of a stuck test).

Most accepted mutations are checked with ``--horizon 5`` (about 1 s each instead of 2-6 s); one in
five keeps the mission's horizon. The examples are derandomized, so the case set is the same on every
run; the outcome classes are printed at the end (``-s`` shows them; they are in the lead's notes).
A few cases run as real subprocesses (``e2e``) to show the same contract holds for the console script.
"""
from __future__ import annotations

import collections
import contextlib
import copy
import io
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.cli.main import main

ROOT = Path(__file__).resolve().parents[1]
MISSION_FILES = sorted((ROOT / "missions").glob("*.yaml"))
SEEDS = {p.name: yaml.safe_load(p.read_text()) for p in MISSION_FILES}
SEED_TEXT = {p.name: p.read_text() for p in MISSION_FILES}
CASE_GUARD_S = 60.0          # hang guard per in-process case (the slowest accepted check takes ~6 s alone)
FUZZ_EXAMPLES = 150          # in-process cases (about 30 s on the shared 2-core machine)
_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)

HOSTILE = [math.nan, math.inf, -math.inf, 0, -0.0, -1, 1e308, -1e308, 1e-308, 5e-324, 2 ** 63, -(2 ** 63) - 1,
           10 ** 30, True, False, None, "", "x", "1.5", "nan", ".inf", [], {}, [1, 2], [[1]], {"a": 1}, "F\n1",
           "../../etc/passwd", "x" * 3000, 1e6, 1e6 + 1, 1e-6, 0.999e-6, 3600, 3601, 255, 256]
FORMULAS = ["log(t)", "1/t", "sqrt(t-1)", "tan(t)", "1/0", "exp(exp(exp(t)))", "t**0.5", "2**t**100",
            "1/(t-3)", "sign(t-2)", "abs(t-1)", "t**1000", "exp(700*t)", "sin(t)*" * 40 + "1",
            "__import__('os').system('true')", "t.__class__", "(lambda: 1)()", "[t]", "t if t else 1",
            "sin(", "t" * 3000, "t @ t", "x", "nan", "inf", "1e308*t", "-t", "0", "4*cos(0.4*t)",
            "*".join(f"sin({i}*t)" for i in range(1, 14))]
WRAPPERS = ["({})/(t-{k})", "log({})", "({})**{k}", "exp({})", "sqrt({}-{k})", "({})*1e{k}", "1/({})",
            "({})+({})", "({})*({})*({})", "({})*1.01", "({})+0.1*sin(t)", "({})+{k}"]


def _paths(obj, prefix=()):
    """Every (path, value) inside the mission data, containers included."""
    yield prefix, obj
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _paths(v, prefix + (i,))


def _parent(d, path):
    obj = d
    for k in path[:-1]:
        obj = obj[k]
    return obj


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


#: mutation -> which values it applies to (the path is drawn among those, so no draw is wasted)
_APPLIES = {
    "hostile": lambda parent, v: True,
    "perturb": lambda parent, v: _is_number(v),
    "scale": lambda parent, v: _is_number(v),
    "delete": lambda parent, v: True,
    "rename": lambda parent, v: isinstance(parent, dict),
    "add_key": lambda parent, v: isinstance(v, dict),
    "wrap": lambda parent, v: True,
    "unwrap": lambda parent, v: isinstance(v, list) and len(v) > 0,
    "duplicate": lambda parent, v: isinstance(parent, list),
    "formula": lambda parent, v: isinstance(v, str) or _is_number(v),
    "to_text": lambda parent, v: _is_number(v),
}


def _mutate_data(d, draw) -> str:
    """One mutation of the data in place; returns its description (``op@path``)."""
    op = draw(st.sampled_from(sorted(_APPLIES)))
    paths = [p for p, v in _paths(d) if p and _APPLIES[op](_parent(d, p), v)]
    if not paths:
        op, paths = "hostile", [p for p, _ in _paths(d) if p]
    path = draw(st.sampled_from(paths))
    parent, key = _parent(d, path), path[-1]
    value = parent[key]
    if op == "hostile":
        parent[key] = copy.deepcopy(draw(st.sampled_from(HOSTILE)))
    elif op == "perturb":
        parent[key] = value * draw(st.sampled_from([0.5, 0.9, 1.1, 2.0, 10.0])) + draw(st.sampled_from([0, 0.1, 1]))
    elif op == "scale":
        parent[key] = value * draw(st.sampled_from([-1, 0, 1e6, 1e-6, 1e300, -1e-300])) + draw(
            st.sampled_from([0, 1, 1e-9]))
    elif op == "delete":
        del parent[key]
    elif op == "rename":
        parent[str(key) + draw(st.sampled_from(["_", "s", "X"]))] = parent.pop(key)
    elif op == "add_key":
        value[draw(st.sampled_from(["extra", "name", "x0", "weight", "__class__", "shape"]))] = draw(
            st.sampled_from([1, "x", None, [1]]))
    elif op == "wrap":
        parent[key] = [value]
    elif op == "unwrap":
        parent[key] = value[0]
    elif op == "duplicate":
        parent.append(copy.deepcopy(value))
    elif op == "formula":
        if draw(st.booleans()):
            k = draw(st.sampled_from([0, 1, 3, 100, 308]))
            parent[key] = draw(st.sampled_from(WRAPPERS)).format(value, value, value, k=k)
        else:
            parent[key] = draw(st.sampled_from(FORMULAS))
    elif op == "to_text":
        parent[key] = str(value)
    return f"{op}@{'.'.join(map(str, path))}"


def _mutate_text(text: str, draw) -> tuple[str, str]:
    lines = text.splitlines(keepends=True)
    op = draw(st.sampled_from(["truncate", "dup_line", "stray", "tab", "bytes"]))
    i = draw(st.integers(0, max(0, len(lines) - 1)))
    if op == "truncate":
        return text[: draw(st.integers(0, len(text)))], op
    if op == "dup_line":
        return "".join(lines[: i + 1] + lines[i:]), f"{op}@{i + 1}"
    if op == "stray":
        ch = draw(st.sampled_from(["[", "{", "&a", "*a", "!!python/object:os.system", ":", "- ", "? ", "%"]))
        return "".join(lines[:i] + [ch + (lines[i] if lines else "")] + lines[i + 1:]), f"{op}@{i + 1}"
    if op == "tab":
        return "".join(lines[:i] + ["\t" + (lines[i] if lines else "")] + lines[i + 1:]), f"{op}@{i + 1}"
    return text + draw(st.sampled_from(["\x00", "\udc80", "\x1b[2J", "\ufeff", "..."])), op


@st.composite
def mutated_missions(draw):
    name = draw(st.sampled_from(sorted(SEEDS)))
    ops = []
    if draw(st.integers(0, 9)) == 0:                       # one case in ten mutates the text itself
        text, op = _mutate_text(SEED_TEXT[name], draw)
        ops.append(op)
    else:
        d = copy.deepcopy(SEEDS[name])
        for _ in range(draw(st.integers(1, 3))):
            ops.append(_mutate_data(d, draw))
        text = yaml.dump(d, Dumper=_DUMPER, sort_keys=False, allow_unicode=True)
    full_horizon = draw(st.integers(0, 4)) == 0
    return name, ops, text, full_horizon


class _Hang(Exception):
    pass


def _alarm(signum, frame):
    raise _Hang()


def check_in_process(path: Path, full_horizon: bool):
    """(rc, stdout, stderr, seconds) of ``tvgf check`` through gcs.cli.main.main, under the hang guard."""
    argv = ["check", str(path)] + ([] if full_horizon else ["--horizon", "5"])
    out, err = io.StringIO(), io.StringIO()
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, CASE_GUARD_S)
    t0 = time.monotonic()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                rc = main(argv)
            except _Hang:
                rc = "hang"
            except SystemExit as exc:         # argparse
                rc = f"SystemExit({exc.code})"
            except BaseException as exc:     # a traceback the user would see
                import traceback
                traceback.print_exc()
                rc = f"raised {exc.__class__.__name__}"
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    return rc, out.getvalue(), err.getvalue(), time.monotonic() - t0


_KINDS = [  # (kind, what the message says), first match wins
    ("YAML (syntax, duplicate key, nesting, file)", ("YAML", "duplicate key", "mapping of mission fields", "UTF-8",
                                                     "file")),
    ("formula (syntax, cost, singular on the horizon)", ("formula", " at t = ", "between t = ", "syntax")),
    ("non-finite number", ("finite",)),
    ("beyond a limit", ("limit",)),
    ("unknown field", ("unknown field",)),
    ("missing field", ("required field", "missing")),
    ("duplicate name, edge or pin", ("twice", "duplicate")),
    ("wrong type or value", ("Input should", "expected", "got ")),
]


def outcome_class(rc, stdout: str, stderr: str, path: Path) -> tuple[str, str]:
    """(class, section): 'refused: KIND' and the mission section it names for exit 2, 'report: PASSED'
    or 'report: FAILED' for 0 / 1; anything else is a breach."""
    if rc == 2:
        rest = stderr.strip()[len(f"tvgf check: error: {path}: "):]
        field, _, what = rest.partition(": ")
        if not what or " " in field:            # a message about the whole file
            field, what = "", rest
        section = re.split(r"[.\[]", field)[0] or "<file>"
        for kind, words in _KINDS:
            if any(w in what for w in words):
                return f"refused: {kind}", section
        return "refused: semantics (model, topology, ranges)", section
    if rc in (0, 1):
        return "report: " + ("PASSED" if rc == 0 else "FAILED"), ""
    return f"BREACH {rc}", ""


def assert_contract(rc, stdout: str, stderr: str, seconds: float, path: Path, what: str) -> None:
    assert rc in (0, 1, 2), (what, rc, stderr[-3000:])
    assert "Traceback" not in stderr and "Traceback" not in stdout, (what, stderr[-3000:])
    if rc == 2:
        lines = stderr.strip().splitlines()
        assert len(lines) == 1, (what, stderr[-3000:])
        assert lines[0].startswith(f"tvgf check: error: {path}: "), (what, lines[0])
        assert stdout == "", (what, stdout[:500])
    else:
        first = stdout.splitlines()[0] if stdout else ""
        assert first.startswith("PREFLIGHT PASSED" if rc == 0 else "PREFLIGHT FAILED"), (what, first)
        assert stderr.strip() == "", (what, stderr[-2000:])
    assert seconds < CASE_GUARD_S, (what, seconds)


@pytest.mark.slow
def test_fuzzed_missions_exit_2_in_one_line_or_report(tmp_path, capsys):
    outcomes: collections.Counter = collections.Counter()
    mutations: collections.Counter = collections.Counter()
    sections: collections.Counter = collections.Counter()
    slowest = [0.0, ""]
    path = tmp_path / "m.yaml"

    @settings(max_examples=FUZZ_EXAMPLES, deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))
    @given(mutated_missions())
    def case(m):
        name, ops, text, full_horizon = m
        path.write_bytes(text.encode("utf-8", "surrogateescape"))
        rc, out, err, s = check_in_process(path, full_horizon)
        what = f"{name} {ops} full_horizon={full_horizon}"
        assert_contract(rc, out, err, s, path, what)
        if os.environ.get("TVGF_FUZZ_LOG"):        # every case's outcome, for reading the classes
            with open(os.environ["TVGF_FUZZ_LOG"], "a") as fh:
                fh.write(f"{rc}\t{what}\t{err.strip()[len(str(path)) + 20:][:200] or out[:60]}\n")
        kind, section = outcome_class(rc, out, err, path)
        outcomes[kind] += 1
        if section:
            sections[section] += 1
        for op in ops:
            mutations[op.split("@")[0]] += 1
        if s > slowest[0]:
            slowest[:] = [s, what]

    t0 = time.monotonic()
    case()
    total = sum(outcomes.values())
    with capsys.disabled():
        print(f"\nmission fuzzer: {total} cases in {time.monotonic() - t0:.0f} s from {len(SEEDS)} shipped missions; "
              f"slowest {slowest[0]:.1f} s ({slowest[1]})")
        print("  mutations: " + ", ".join(f"{k} {v}" for k, v in mutations.most_common()))
        print("  refusals name: " + ", ".join(f"{k} {v}" for k, v in sections.most_common()))
        for k, v in sorted(outcomes.items(), key=lambda kv: (-kv[1], kv[0])):
            print(f"  {v:4d}  {k}")
    assert total >= FUZZ_EXAMPLES * 0.9          # hypothesis ran (nearly) every case
    assert sum(v for k, v in outcomes.items() if k.startswith("refused")) > total * 0.3   # the fuzzer bites
    assert sum(v for k, v in outcomes.items() if k.startswith("report")) > 0              # and not only refusals


# ----------------------------------------------------------------- the console script itself
SUBPROCESS_CASES = [
    ("sitl-px4.yaml", lambda d: d["groups"][0]["formation"].__setitem__("radius", math.nan)),
    ("demo-uav.yaml", lambda d: d["groups"][1]["followers"][0].__setitem__("position", ["2**t**100", "0"])),
    ("crossing-slots.yaml", lambda d: d.setdefault("flight", {}).__setitem__("rate", "__import__('os')")),
    ("sitl-ardupilot.yaml", lambda d: d["dynamics"].__setitem__("beta1", 0.001)),         # accepted: a report
]


@pytest.mark.e2e
def test_fuzzed_missions_through_the_console_script(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    seen = collections.Counter()
    for k, (name, mut) in enumerate(SUBPROCESS_CASES):
        d = copy.deepcopy(SEEDS[name])
        mut(d)
        path = tmp_path / f"m{k}.yaml"
        path.write_text(yaml.dump(d, Dumper=_DUMPER, sort_keys=False))
        t0 = time.monotonic()
        p = subprocess.run([sys.executable, "-m", "gcs.cli", "check", str(path), "--horizon", "5"], cwd=ROOT,
                           env=env, capture_output=True, text=True, timeout=180)
        assert_contract(p.returncode, p.stdout, p.stderr, time.monotonic() - t0, path, f"{name} #{k}")
        seen[outcome_class(p.returncode, p.stdout, p.stderr, path)[0]] += 1
    assert seen["report: PASSED"] + seen["report: FAILED"] == 1, seen
    assert sum(v for c, v in seen.items() if c.startswith("refused")) == 3, seen
