"""`tvgf check --shards SPEC --share-latency-ms MS` (issue 12): the sampled loop with the neighbour terms
across shards using shared data up to latency + one period old (gcs.core.sampled.sharded_lifted_matrix,
sharded_radius; gcs.preflight.check run_check(shard_of=, share_latency_s=); docs/check.md)."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from conftest import random_topology, seeds
from gcs.core.design import design
from gcs.core.dynamics import Dynamics, uav
from gcs.core.protocol import Shared, controllers_for
from gcs.core.sampled import (SampledLoop, cross_shard_edges, delayed_radius, delayed_zoh, laplacian_eigenvalues,
                              largest_stable_period, sampled_trajectory, sharded_lifted_matrix, sharded_radius)
from gcs.core.dynamics import leader_states
from gcs.mavlink.modes import PX4_SIH, loop_to_certify
from gcs.mission.loader import load_mission
from gcs.preflight.check import run_check

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "missions/demo-uav.yaml"
SPLIT = {"G1": "A", "G3": "A", "G2": "B"}                    # demo-uav split A=G1,G3;B=G2


def _shard_of(ms, split=SPLIT):
    return [split[ms.top.group_names[g]] for g in ms.top.group_of]


def _blocks(L1, groups):
    return [np.flatnonzero(np.asarray(groups) == k) for k in sorted(set(groups))]


# ------------------------------------------------------------------- hand-checked small cases
def _scalar(a_dt_k: float):
    """p' = u (A = 0, B = 1) with u = -k delta: over one period dt, e_{k+1} = e_k - (k dt) delta_k."""
    A, B = np.zeros((1, 1)), np.ones((1, 1))
    K = np.array([[-a_dt_k]])          # with dt = 1
    return A, B, K


def test_two_groups_across_shards_hand_companion_matrix():
    """G1 = {F1, F2} in shard A, G2 = {F3} in shard B; F3 hears +1 F1 and -1 F2 (Assumption 6).
    With a = k dt: e1' = (1-a) e1, e2' = e2 - a (2 e2 - e1), e3' = e3 - a (e3 + e1(k-q) - e2(k-q)).
    Built by hand for q = 2 on [e_k, e_{k-1}, e_{k-2}] (reference loop: input applied at once)."""
    a = 0.6
    A, B, K = _scalar(a)
    L1 = np.array([[1.0, 0, 0], [-1, 2, 0], [-1, 1, 1]])
    W = np.array([[0.0, 0, 0], [1, 0, 0], [1, -1, 0]])
    cross = cross_shard_edges(W, ["A", "A", "B"])
    assert cross.tolist() == [[False] * 3, [False] * 3, [True, True, False]]
    loop = SampledLoop(1.0, 0.0, 0.0, share_latency_s=1.0)           # age 1 + 1 = 2 periods: q = 2
    assert loop.share_ticks == 2 and loop.share_age_s == 2.0
    F = np.zeros((9, 9))
    F[0, 0] = 1 - a
    F[1, 0], F[1, 1] = a, 1 - 2 * a
    F[2, 2] = 1 - a
    F[2, 6], F[2, 7] = -a, a                                          # e1(k-2), e2(k-2)
    F[3:6, 0:3] = np.eye(3)                                           # history shifts
    F[6:9, 3:6] = np.eye(3)
    lifted = sharded_lifted_matrix(A, B, L1, K, loop, cross)
    assert lifted.shape == (9 + 1 * 3, 9 + 1 * 3)                     # + one u register (d = 0)
    want = np.abs(np.linalg.eigvals(F)).max()
    assert np.abs(np.linalg.eigvals(lifted)).max() == pytest.approx(want, abs=1e-12)
    assert sharded_radius(A, B, L1, K, loop, cross, _blocks(L1, [0, 0, 1])) == pytest.approx(want, abs=1e-12)
    # block triangular: the eigenvalues are 1 - a lambda over L1's diagonal, whatever the delay
    assert want == pytest.approx(max(abs(1 - a * 1), abs(1 - a * 2)), abs=1e-12)
    for q in range(6):
        assert sharded_radius(A, B, L1, K, loop.with_share_ticks(q), cross, _blocks(L1, [0, 0, 1])) == \
            pytest.approx(delayed_radius(A, B, np.diag(L1), K, SampledLoop(1.0, 0.0)), abs=1e-12)


def test_a_group_split_between_shards_is_delay_dependent_and_exact():
    """Not reachable from --shards (a partition by groups), but the lifted matrix is general: F1 and F2
    of one group hear each other across shards, F1 is pinned: e1' = e1 - a (2 e1 - e2(k-q)),
    e2' = e2 - a (e2 - e1(k-q)). Hand companion for q = 1, and the growth rate of a simulation."""
    a = 0.7
    A, B, K = _scalar(a)
    L1 = np.array([[2.0, -1], [-1, 1]])
    cross = cross_shard_edges(np.array([[0.0, 1], [1, 0]]), ["A", "B"])
    loop = SampledLoop(1.0, 0.0, 0.0, share_latency_s=0.0)             # q = 1
    F = np.array([[1 - 2 * a, 0, 0, a], [0, 1 - a, a, 0], [1, 0, 0, 0], [0, 1, 0, 0]])
    want = np.abs(np.linalg.eigvals(F)).max()
    got = sharded_radius(A, B, L1, K, loop, cross, [np.array([0, 1])])
    assert got == pytest.approx(want, abs=1e-12)
    unsharded = delayed_radius(A, B, np.linalg.eigvals(L1), K, SampledLoop(1.0, 0.0))
    assert abs(got - unsharded) > 1e-3                                # the delay inside a group matters
    # simulate e with the delayed neighbour values; the growth rate tends to the radius
    for q, rad in ((1, want), (3, sharded_radius(A, B, L1, K, loop.with_share_ticks(3), cross, [np.array([0, 1])]))):
        E = [np.array([1.0, -0.3])] * (q + 1)
        for _ in range(400):
            e, old = E[-1], E[-1 - q]
            E.append(np.array([e[0] - a * (2 * e[0] - old[1]), e[1] - a * (e[1] - old[0])]))
        g = (np.linalg.norm(E[-1]) / np.linalg.norm(E[-201])) ** (1 / 200)
        assert g == pytest.approx(rad, rel=2e-3)


# ------------------------------------------------------------------- the theorem, on random topologies
@settings(max_examples=25, deadline=None)
@given(seeds, st.integers(0, 6), st.sampled_from([0.0, 1.0, 1.4]), st.floats(0.02, 0.2))
def test_partition_by_groups_never_changes_the_radius(seed, q, ticks, dt):
    """Every partition by groups on a random A4-A6 topology: the dense per-edge lifted recursion has the
    unsharded spectral radius, for every age q (the delayed edges are below the block diagonal)."""
    rng = np.random.default_rng(seed)
    top = random_topology(rng, n_groups=(2, 3), sizes=(2, 3))
    dyn = uav(0.0, -0.3)
    K = design(dyn.A, dyn.B, top).K
    shard_of_group = rng.integers(0, 2, size=top.N)
    cross = cross_shard_edges(top.W, shard_of_group[top.group_of])
    loop = SampledLoop(dt, ticks, share_latency_s=0.0).with_share_ticks(q)
    dense = np.abs(np.linalg.eigvals(sharded_lifted_matrix(dyn.A, dyn.B, top.L1, K, loop, cross))).max()
    plain = delayed_radius(dyn.A, dyn.B, laplacian_eigenvalues(top), K, SampledLoop(dt, ticks))
    assert dense == pytest.approx(plain, rel=1e-6, abs=1e-9)
    assert sharded_radius(dyn.A, dyn.B, top.L1, K, loop, cross, [top.members(k) for k in range(top.N)]) == \
        pytest.approx(plain, rel=1e-12)


# ------------------------------------------------------------------- the trajectory: per-agent code
@pytest.mark.parametrize("delay_ticks,latency_s,share_latency_s", [(0.0, 0.0, 0.02), (1.0, 0.2, 0.12)])
def test_sampled_trajectory_equals_agent_controllers_with_old_remote_data(delay_ticks, latency_s, share_latency_s):
    """sampled_trajectory(cross=...) against the flight's own per-agent code (AgentController.control) fed
    the other shard's z_j q ticks old, on demo-uav split A=G1,G3;B=G2 with displaced initial states."""
    ms = load_mission(DEMO)
    top, dyn = ms.top, ms.dyn
    K = run_check(ms).design.K
    cross = cross_shard_edges(top.W, _shard_of(ms))
    loop = SampledLoop(0.05, delay_ticks, latency_s, share_latency_s)
    q, (d, _) = loop.share_ticks, loop.split()
    x_init = ms.x_init + np.random.default_rng(3).normal(0, 0.8, ms.x_init.shape)
    traj = sampled_trajectory(dyn, top, K, ms.formation, x_init, ms.x0_leaders, loop, 6.0, cross=cross)
    ctl = controllers_for(dyn, top, ms.formation, K)
    Ad, Bn, Bo = delayed_zoh(dyn.A, dyn.B, loop)
    S = len(traj.ticks) - 1
    XL = leader_states(dyn.A, ms.x0_leaders, traj.ticks)
    X, U, Z = [x_init], [], []
    for k in range(S + 1):
        t = traj.ticks[k]
        Z.append(np.array([c.shared(t, X[k][i]).z for i, c in enumerate(ctl)]))
        u = np.empty((top.M, dyn.m))
        for i, c in enumerate(ctl):
            nb = {j: Shared(Z[max(k - q, 0)][j] if cross[i, j] else Z[k][j], t) for j in c.weights}
            u[i] = c.control(t, X[k][i], nb, {g: Shared(XL[k][g], t) for g in c.pins}).u
        U.append(u)
        if k < S:
            X.append(X[k] @ Ad.T + U[max(k - d, 0)] @ Bn.T + U[max(k - d - 1, 0)] @ Bo.T)
    np.testing.assert_allclose(traj.X, np.array(X), atol=1e-9)
    np.testing.assert_allclose(traj.U, np.array(U), atol=1e-9)
    plain = sampled_trajectory(dyn, top, K, ms.formation, x_init, ms.x0_leaders, loop, 6.0)
    assert np.abs(plain.X - traj.X).max() > 1e-3                      # the old data does change the flight


# ------------------------------------------------------------------- run_check
@pytest.fixture(scope="module")
def demo():
    return load_mission(DEMO)


@pytest.fixture(scope="module")
def plain(demo):
    return run_check(demo)


def test_unsharded_path_unchanged(demo, plain):
    """No shard_of: loop_to_certify's dicts and run_check's report are those of before."""
    assert loop_to_certify("reference", 20.0, PX4_SIH, 1.5) == {"rate_hz": 20.0, "delay_ticks": 0.0, "latency_s": 0.0,
                                                               "margin_m": 3.15}
    assert loop_to_certify("measured", 20.0, PX4_SIH, 1.5) == {"rate_hz": 20.0, "delay_ticks": 1.0, "latency_s": 0.2}
    assert "shared_data" not in plain.sampled and "ages" not in plain.sampled
    assert "shards" not in plain.check("sampled_loop").detail
    again = run_check(demo, shard_of=None, share_latency_s=0.5)
    assert again.to_json() == plain.to_json()
    one = run_check(demo, shard_of=["A"] * demo.top.M, share_latency_s=0.1)    # one shard: nothing crosses
    assert one.sampled["shared_data"]["cross_edges"] == []
    for key in ("spectral_radius", "largest_stable_period_s", "intra", "inter", "safe"):
        assert one.sampled[key] == plain.sampled[key]


def test_demo_split_states_the_age_and_keeps_the_radius(demo):
    loop = loop_to_certify("reference", 20.0, PX4_SIH, demo.r_min, shard_of=_shard_of(demo), share_latency_s=0.02)
    assert loop["shard_of"][3] == "B" and loop["share_latency_s"] == 0.02
    loop.pop("rate_hz")
    rep = run_check(demo, **loop)
    plain = run_check(demo, **{k: v for k, v in loop.items() if k not in ("shard_of", "share_latency_s")})
    assert plain.sampled["spectral_radius"] == pytest.approx(0.9917273579848391, abs=1e-12)
    sd = rep.sampled["shared_data"]
    assert sd["age_ms"] == pytest.approx(70.0) and sd["age_ticks"] == 2 and sd["share_latency_ms"] == pytest.approx(20)
    assert sd["cross_edges"] == [["F1", "F4"], ["F2", "F4"], ["F5", "F9"], ["F6", "F9"]]
    assert [a["ticks"] for a in rep.sampled["ages"]] == [2, 1, 0]
    assert rep.sampled["spectral_radius"] == pytest.approx(plain.sampled["spectral_radius"], abs=1e-12)
    assert rep.sampled["largest_stable_period_s"] == pytest.approx(plain.sampled["largest_stable_period_s"], rel=1e-9)
    assert rep.ok
    assert "at most 70 ms old (latency 20 ms + one period, used 2 ticks old)" in rep.check("sampled_loop").detail


def _failing_mission(tmp: Path) -> Path:
    """demo-uav in the measured loop with strong inter-group weights (F1 -> F4 +10, F2 -> F4 -10) and F1,
    F2 displaced 1.4 m: passes unsharded (G2 2.85 m), fails with 2 s of shared-data latency (G2 1.52 m)."""
    s = DEMO.read_text().replace("loop: reference", "loop: measured")
    s = s.replace("{from: F1, to: F4, weight: 1.0}", "{from: F1, to: F4, weight: 10.0}")
    s = s.replace("{from: F2, to: F4, weight: -1.0}", "{from: F2, to: F4, weight: -10.0}")
    s = s.replace("{name: F1, x0: [4.000, 0.000, 0.000, 0.000]}", "{name: F1, x0: [5.0, 1.0, 0.000, 0.000]}")
    s = s.replace("{name: F2, x0: [-2.000, 3.464, 0.000, 0.000]}", "{name: F2, x0: [-3.0, 2.464, 0.000, 0.000]}")
    p = tmp / "strong-coupling.yaml"
    p.write_text(s)
    return p


@pytest.mark.slow
def test_more_latency_never_certifies_more(tmp_path):
    """Ages 0..q are each certified, so a larger latency (more ages) never passes what a smaller one fails,
    and the largest stable period never grows. On the strong-coupling mission the distances are not
    monotone in one age (21 ticks old: G3 2.30 m; 41: G2 1.52 m; 61 alone: 1.78 m), the sweep is."""
    ms = load_mission(_failing_mission(tmp_path))
    sh = _shard_of(ms)
    lat = [0.0, 0.02, 1.0, 2.0, 3.0]
    reps = [run_check(ms, delay_ticks=1.0, latency_s=0.2, shard_of=sh, share_latency_s=x) for x in lat]
    oks = [r.check("sampled_loop").ok for r in reps]
    assert oks == [True, True, True, False, False]
    periods = [r.sampled["largest_stable_period_s"] for r in reps]
    assert all(b <= a * (1 + 1e-9) for a, b in zip(periods, periods[1:]))
    lows = [min(a["min_distance"] for a in r.sampled["ages"]) for r in reps[:3]]
    assert all(b <= a + 1e-9 for a, b in zip(lows, lows[1:]))


# ------------------------------------------------------------------- the CLI
def _cli(*args):
    p = subprocess.run([sys.executable, "-m", "gcs.cli", "check", *map(str, args)], cwd=ROOT, capture_output=True,
                       text=True, timeout=300, env={**os.environ, "PYTHONWARNINGS": "ignore"})
    return p.returncode, p.stdout, p.stderr


@pytest.mark.e2e
def test_cli_passes_unsharded_and_fails_with_a_large_share_latency(tmp_path):
    path = _failing_mission(tmp_path)
    rc, out, err = _cli(path)
    assert rc == 0, out + err
    assert "PREFLIGHT PASSED" in out
    rc, out, err = _cli(path, "--shards", "A=G1,G3;B=G2", "--share-latency-ms", "20")
    assert rc == 0, out + err
    assert "at most 70 ms old" in out
    rc, out, err = _cli(path, "--shards", "A=G1,G3;B=G2", "--share-latency-ms", "2000")
    assert rc == 1, out + err
    assert out.startswith("PREFLIGHT FAILED: sampled_loop")
    assert "at most 2050 ms old (latency 2000 ms + one period, used 41 ticks old)" in out
    assert "below r_min + margin" in out
    # a mission that names its shards (flight.shards) is certified sharded without --shards: with its
    # flight.share_latency_ms, and by default 50 ms, what `tvgf fly --shard` certifies
    shards = ("  shards:\n    - {name: A, groups: [G1, G3], listen: ['tcp/127.0.0.1:7447']}\n"
              "    - {name: B, groups: [G2]}\n")
    named = tmp_path / "named.yaml"
    named.write_text(path.read_text().replace("flight:\n", "flight:\n" + shards, 1))
    rc, out, err = _cli(named)
    assert rc == 0 and "at most 100 ms old (latency 50 ms + one period" in out, out + err
    slow = tmp_path / "slow.yaml"
    slow.write_text(named.read_text().replace("flight:\n", "flight:\n  share_latency_ms: 2000\n", 1))
    rc, out, err = _cli(slow)
    assert rc == 1 and "at most 2050 ms old (latency 2000 ms" in out, out + err


BAD = [
    (["--share-latency-ms", "20"], "--share-latency-ms: only with --shards NAME=GROUP,GROUP;NAME=GROUP (or a mission"),
    (["--shards", "A=G1,G3;B=G2", "--share-latency-ms", "abc"], "--share-latency-ms 'abc'"),
    (["--shards", "A=G1,G3;B=G2", "--share-latency-ms", "-5"], "--share-latency-ms '-5'"),
    (["--shards", "A=G1,G3;B=G2", "--share-latency-ms", "inf"], "--share-latency-ms 'inf'"),
    (["--shards", "A=G1;B=G2"], "--shards: groups G3 are in no shard"),
    (["--shards", "A=G1,G3;B=G2,G9"], "--shards: unknown group 'G9'"),
    (["--shards", "garbage"], "--shards 'garbage'"),
]


@pytest.mark.e2e
def test_cli_bad_shard_options():
    """Exit 2, one line naming the option, no traceback (the subprocesses run together: import-bound)."""
    procs = [subprocess.Popen([sys.executable, "-m", "gcs.cli", "check", str(DEMO), *args], cwd=ROOT, text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              env={**os.environ, "PYTHONWARNINGS": "ignore"}) for args, _ in BAD]
    for p, (args, must) in zip(procs, BAD):
        out, err = p.communicate(timeout=300)
        assert p.returncode == 2 and out == "", (args, out, err)
        assert len(err.strip().splitlines()) == 1 and must in err and "Traceback" not in err, (args, err)


# ------------------------------------------------------------------- certify_groups (a shard's own groups)
def test_certify_groups_computes_those_groups_certificates_exactly_and_names_the_others():
    """run_check(certify_groups=): the chosen groups' collision certificates equal the whole check's
    (each carries its upstream groups' errors); the others are not computed here and are named so;
    a large initial error in G3 (no group downstream of it) fails the whole check and the check of
    G3, not the check of G1 and G2 (G1 -> G2 -> G3 in demo-uav)."""
    ms = load_mission(DEMO)
    x = ms.x_init.copy()
    g3 = ms.top.members(2)
    x[g3, 0] += 3.0                                      # 3 m off in north: G3's radius is ~1-2 m
    full = run_check(ms, x_init=x)
    assert not full.check("collision_certified").ok and "fails for G3" in full.check("collision_certified").detail
    part = run_check(ms, x_init=x, certify_groups=[1, 0])
    c = part.check("collision_certified")
    assert c.ok and "not certified here (the processes that fly them certify them): G3" in c.detail, c.detail
    for k in (0, 1):
        a, b = full.groups[k], part.groups[k]
        for key in ("guaranteed_min_distance", "guarantee_method", "tolerable_radius", "e0_norm_upstream",
                    "level_set", "exact_norm", "min_distance_predicted"):
            assert a[key] == b[key], (k, key)
    g = part.groups[2]
    assert g["guaranteed_min_distance"] is None and g["guarantee_method"] == "not certified here"
    assert g["min_distance_predicted"] == full.groups[2]["min_distance_predicted"]    # whole-mission checks stay
    only3 = run_check(ms, x_init=x, certify_groups=[2])
    assert not only3.check("collision_certified").ok and "fails for G3" in only3.check("collision_certified").detail
    from gcs.preflight.text import format_report
    assert "not certified here" in format_report(part)
    from gcs.errors import InputError
    with pytest.raises(InputError, match="certify_groups: expected group indices 0..2"):
        run_check(ms, certify_groups=[3])
