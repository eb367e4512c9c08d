"""Shared helpers of the core-module tests: random group topologies meeting Assumptions 4-6.

``random_topology(rng)`` builds a DAG of groups (in a random topological order, so group
indices are not already sorted), a random spanning tree inside each group rooted at its
leader (Assumption 5), extra positive intra-group edges (cycles inside a group allowed),
and inter-group edges from upstream groups whose weights into one follower from one group
sum to zero (Assumption 6, negative weights included).
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import strategies as st

from gcs.core.topology import Topology


def random_topology(rng: np.random.Generator, n_groups: tuple[int, int] = (1, 4),
                    sizes: tuple[int, int] = (1, 4), p_inter: float = 0.5, p_extra: float = 0.3) -> Topology:
    N = int(rng.integers(n_groups[0], n_groups[1] + 1))
    g = [int(rng.integers(sizes[0], sizes[1] + 1)) for _ in range(N)]
    group_of = np.concatenate([[k] * g[k] for k in range(N)]).astype(int)
    M = len(group_of)
    W = np.zeros((M, M))
    W0 = np.zeros((M, N))
    order = list(rng.permutation(N))          # upstream first
    for k in range(N):
        mem = list(rng.permutation(np.flatnonzero(group_of == k)))
        W0[mem[0], k] = rng.uniform(0.2, 3)
        for q in range(1, len(mem)):
            i = mem[q]
            if rng.random() < 0.3:
                W0[i, k] = rng.uniform(0.2, 3)
            else:
                W[i, mem[int(rng.integers(0, q))]] = rng.uniform(0.2, 3)
        for i in mem:
            for j in mem:
                if i != j and W[i, j] == 0 and rng.random() < p_extra:
                    W[i, j] = rng.uniform(0.2, 3)
    for pos, k in enumerate(order):
        for s in order[:pos]:
            src = np.flatnonzero(group_of == s)
            if len(src) < 2:
                continue
            for i in np.flatnonzero(group_of == k):
                if rng.random() < p_inter:
                    add_zero_sum_row(rng, W, i, src)
    return Topology(W=W, W0=W0, group_of=group_of, follower_names=tuple(f"F{i}" for i in range(M)),
                    group_names=tuple(f"G{k}" for k in range(N)))


def add_zero_sum_row(rng, W, i, src):
    """Weights from 2 or 3 followers ``src`` into follower i summing to zero (one negative at least)."""
    q = int(rng.integers(2, min(3, len(src)) + 1))
    js = rng.choice(src, size=q, replace=False)
    w = rng.uniform(-2, 2, size=q)
    w[-1] = -w[:-1].sum()
    if np.any(np.abs(w) < 1e-3):
        w = np.array([1.0, -1.0] + [0.0] * (q - 2))
        js = js[:2] if q == 2 else js
    for j, wj in zip(js, w):      # added to what is there: a zero row sum stays zero
        W[i, j] += wj


def upstream_order(top: Topology) -> list[int]:
    return top.group_order()


seeds = st.integers(0, 2**32 - 1)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def demo_run(tmp_path_factory):
    """One ``tvgf demo --duration 20 --altitude 3 --json`` flight of missions/demo-uav.yaml on the
    built-in fleet (13 vehicles, ~70 s), shared by the tests that read a flown run folder
    (tests/test_fly_e2e.py checks the flight and its records, tests/test_report.py reports on it):
    (the finished subprocess, its run folder). Flown once per session, when first asked for."""
    import os
    import subprocess
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    out = tmp_path_factory.mktemp("demo") / "run"
    env = dict(os.environ, PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "demo", "--duration", "20", "--altitude", "3",
                        "--out", str(out), "--json"], cwd=str(root), env=env, capture_output=True, text=True,
                       timeout=240)
    return r, out


# ================================================================ two workers (pytest-xdist)
#: Modules that fly real SITL (fixed ports 14540+i, 5760+10i; one set of instances at a time) or
#: share one real-SITL run between their tests: one xdist group, run by one worker, first.
SITL_MODULES = {"test_persona_calibration", "test_sitl_filter", "test_sitl_flights", "test_sitl_launcher"}
#: Modules whose end-to-end flights run three to six flight processes at once (shards, onboard agents,
#: the shard benchmark): they join the real-SITL group, after it, so that they never run beside a
#: real-SITL flight. Beside one (CI, 2026-12-25) the mixed flight's three processes ran at mean
#: periods of 74-97 ms for 50 ms (their period monitors warned), and one shard missed the tolerance.
MULTI_PROCESS_MODULES = {"test_fly_shards", "test_fly_agent", "test_bench_shards"}


def _xdist_group(item) -> str:
    """The unit of work one xdist worker runs whole: "sitl" for every real-SITL test and the
    multi-process flights (:data:`MULTI_PROCESS_MODULES`, e2e only), "demo_run" for the tests that
    share the session's demo flight (:func:`demo_run`), else the test's module (its module-scoped
    fixtures are then built once)."""
    module = item.module.__name__.rsplit(".", 1)[-1] if item.module is not None else item.path.stem
    if _is_real_sitl(item):
        return "sitl"
    if module in MULTI_PROCESS_MODULES and item.get_closest_marker("e2e") is not None:
        return "sitl"
    if "demo_run" in getattr(item, "fixturenames", ()):
        return "demo_run"
    return module


def _is_real_sitl(item) -> bool:
    """Does this test fly (or probe) a real autopilot, i.e. a real-SITL module or the sitl marker?"""
    module = item.module.__name__.rsplit(".", 1)[-1] if item.module is not None else item.path.stem
    return module in SITL_MODULES or item.get_closest_marker("sitl") is not None


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    """With ``-n 2`` (the README's test command, .ci/run; pyproject's addopts add ``--dist loadgroup
    --no-loadscope-reorder``: units whole, in this order, not largest first), every test gets the
    xdist group of :func:`_xdist_group`, and the order that keeps both workers busy: the real-SITL
    group first (about 20 min, mostly waiting on real time), then the fast modules, then the other
    end-to-end modules. pytest-xdist hands its first units round-robin and the rest to whichever
    worker is free, so the SITL worker's first share is the small modules and the other worker
    takes the fleet flights. Without xdist nothing changes."""
    if not hasattr(config, "workerinput") or not getattr(config.option, "loadgroup", False):
        return                                 # not an xdist worker (a plain run keeps its order)
    groups = {}
    for item in items:
        g = _xdist_group(item)
        groups.setdefault(g, []).append(item)
        item.add_marker(pytest.mark.xdist_group(g))

    def rank(g: str) -> int:
        if g == "sitl":
            return 0
        heavy = any(it.get_closest_marker(m) is not None for it in groups[g] for m in ("e2e", "slow"))
        return 2 if heavy else 1
    order = sorted(groups, key=rank)          # stable: collection order within each rank
    items[:] = [it for g in order for it in groups[g]]


# ================================================================ real time first
#: niceness of a test that only computes (no e2e, no sitl marker) while another worker may be flying:
#: the flights (a fleet's physics, the bridge's ticks, real SITL) run against the wall clock, so on
#: this 2-core machine a property test must not take the CPU from them (a 1.3-s stall of a fleet
#: flight next to a CPU-bound test made all 13 vehicles go stale once)
COMPUTE_NICENESS = 10
#: how much higher than the worker's own priority the real-SITL group runs (where allowed)
SITL_PRIORITY_BOOST = 5


def _can_renice() -> bool:
    """Can this process raise and lower its own niceness (root, or CAP_SYS_NICE)?"""
    import os
    try:
        now = os.getpriority(os.PRIO_PROCESS, 0)
        os.setpriority(os.PRIO_PROCESS, 0, now + 1)
        os.setpriority(os.PRIO_PROCESS, 0, now)
        return True
    except (OSError, AttributeError):
        return False


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    """Under pytest-xdist (two workers), a compute-only test runs at :data:`COMPUTE_NICENESS` and a
    flight (e2e, sitl, or a realtime in-process one) at the worker's own niceness; its subprocesses inherit it. Only where the
    niceness can be lowered again (root or CAP_SYS_NICE); elsewhere nothing changes."""
    import os
    cfg = item.config
    if not hasattr(cfg, "workerinput"):
        return
    if not hasattr(cfg, "_tvgf_nice"):
        cfg._tvgf_nice = os.getpriority(os.PRIO_PROCESS, 0) if _can_renice() else None
    base = cfg._tvgf_nice
    if base is None:
        return
    flight = any(item.get_closest_marker(m) is not None for m in ("e2e", "sitl", "realtime"))
    want = base if flight else base + COMPUTE_NICENESS
    if _is_real_sitl(item):
        # real SITL (and the persona probes against it) runs on the autopilots' own clocks: ahead
        # of the other worker's fleet flights, where the niceness may go below the worker's own
        # (the probe's 20-Hz stream paused 1.08 s twice next to them once). Not the multi-process
        # flights that share its xdist group: their three to six processes at -5 starved the other
        # worker's fleet flights (CI 2026-12-25, stop 17: four test_fly_e2e flights at 55-60 ms
        # periods, errors of 5-10 m, one formation started after its fault's cut)
        want = base - SITL_PRIORITY_BOOST
    try:
        os.setpriority(os.PRIO_PROCESS, 0, want)
    except OSError:
        os.setpriority(os.PRIO_PROCESS, 0, base if flight else base + COMPUTE_NICENESS)
