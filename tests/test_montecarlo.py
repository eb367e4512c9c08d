"""Monte Carlo: the batched exact prediction against gcs.core.certificate, draws, and the loud report."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import gcs.simulation.montecarlo as mc
from gcs.core.certificate import predict
from gcs.core.design import design
from gcs.mission.loader import load_mission

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def corrected():
    ms = load_mission(ROOT / "missions" / "paper-3d-corrected.yaml")
    return ms, design(ms.dyn.A, ms.dyn.B, ms.top, ms.Q, ms.R)


def test_paper_draw_reproduces_the_mission_loader():
    ms = load_mission(ROOT / "missions" / "paper-3d.yaml")          # initial.random, seed 1
    dist = mc.distribution_for(ms)
    assert dist.mode == "paper"
    xi, xl = dist.draw(ms, 1)
    assert np.array_equal(xi, ms.x_init) and np.array_equal(xl, ms.x0_leaders)


def test_batched_prediction_matches_certificate(corrected):
    ms, des = corrected
    dist = mc.distribution_for(ms, "slots", [3.0, 1.0, 3.0])
    res = mc.run_montecarlo(ms, des, 6, 11, dist)
    for r in range(6):
        xi, xl = dist.draw(ms, 11 + r)
        e0 = xi - xl[ms.top.group_of] - ms.formation.h(0.0)
        pr = predict(des, ms.dyn.A, ms.dyn.B, ms.top, e0, ms.formation.h, xl, ms.dist_index, ms.horizon)
        for k in range(ms.top.N):
            # same 601-point grid; predict also refines its minimum locally
            assert res.min_intra[r, k] == pytest.approx(pr.intra[k].value, rel=2e-3)
            assert res.min_intra[r, k] >= pr.intra[k].value - 1e-9
        assert res.min_inter[r] == pytest.approx(pr.inter.value, rel=2e-3)


def test_counts_are_consistent(corrected):
    ms, des = corrected
    # (10)'s bound is about 0.03-0.04 per group with the design's D: draws of that size make both outcomes
    res = mc.run_montecarlo(ms, des, 60, 0, mc.distribution_for(ms, "slots", [0.03, 0.006, 0.03]))
    s = res.summary(ms.r_min, ms.top.group_names)
    assert s["theorem1_applies"]
    assert 0 < s["paper_condition_holds"] < 60                         # both outcomes occur
    assert s["paper_fails_but_collision_free"] == 60 - s["paper_condition_holds"]   # all collision-free here
    assert s["contradictions_of_theorem1"] == [] and s["rigorous_bound_violations"] == []
    assert s["rigorous_bound_holds"] <= s["paper_condition_holds"]


def test_forced_error_when_7_fails():
    ms = load_mission(ROOT / "missions" / "paper-3d.yaml")
    des = design(ms.dyn.A, ms.dyn.B, ms.top, ms.Q, ms.R)
    res = mc.run_montecarlo(ms, des, 5, 1, mc.distribution_for(ms), horizon=6.0, samples=121)
    s = res.summary(ms.r_min, ms.top.group_names)
    assert not s["theorem1_applies"] and "condition (7) fails" in s["theorem1_not_applicable_because"]
    assert res.final_error.min() > 1.0                                   # the residual of (7) stays


def test_contradiction_is_reported_loudly_with_its_seed(corrected, monkeypatch):
    """Plumbing check with a deliberately wrong (10) (always 'holds'): every colliding run
    must come back as a contradiction with its seed."""
    ms, des = corrected
    real = mc.paper_bound

    def always_ok(*a, **k):
        return [b.__class__(b.group, b.e0_norm, b.bound, b.margin, True, b.extra) for b in real(*a, **k)]
    monkeypatch.setattr(mc, "paper_bound", always_ok)
    dist = mc.distribution_for(ms, "paper", [5.0, 1.0, 5.0])          # everyone near the origin
    res = mc.run_montecarlo(ms, des, 8, 100, dist)
    coll = (res.min_intra <= ms.r_min).any(axis=1)
    assert coll.any()
    seeds = {c["seed"] for c in res.contradictions}
    assert seeds == {100 + r for r in np.flatnonzero(coll)}


@pytest.mark.e2e
def test_cli_prints_contradictions_loudly(tmp_path):
    code = (
        "import sys, gcs.simulation.montecarlo as mc\n"
        "real = mc.paper_bound\n"
        "mc.paper_bound = lambda *a, **k: [b.__class__(b.group, b.e0_norm, b.bound, b.margin, True, b.extra) "
        "for b in real(*a, **k)]\n"
        "from gcs.cli import main\n"
        f"sys.exit(main(['simulate', r'{ROOT / 'missions' / 'paper-3d-corrected.yaml'}', '--runs', '5', "
        f"'--mc-mode', 'paper', '--mc-scale', '5,1,5', '--quiet', '--out', r'{tmp_path / 'o'}']))\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "CONTRADICTS THEOREM 1" in p.stderr and "--seed" in p.stderr
