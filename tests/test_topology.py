"""gcs.core.topology: L1, L2, Assumptions 4-6, pinning, Lemmas 1 and 3; random graphs."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from conftest import add_zero_sum_row, random_topology, seeds
from gcs.core.design import best_D, closed_loop_eigenvalues, design, lemma2_D
from gcs.core.dynamics import paper_3d, uav
from gcs.core.topology import Topology, check_A4, check_A5, check_A6, check_pinning, lemma3_residual


def two_groups(W_extra=None, W0_extra=None):
    """Group A = {F0, F1}, group B = {F2, F3}.
    F0 <- leader A (1); F1 <- F0 (2); F2 <- leader B (3); F3 <- F2 (1); F2 <- F3 (0.5);
    F2 <- F0 (1.5), F2 <- F1 (-1.5): a zero-row-sum inter-group block (A6)."""
    W = np.zeros((4, 4))
    W[1, 0] = 2.0
    W[3, 2] = 1.0
    W[2, 3] = 0.5
    W[2, 0], W[2, 1] = 1.5, -1.5
    W0 = np.zeros((4, 2))
    W0[0, 0] = 1.0
    W0[2, 1] = 3.0
    for (i, j), w in (W_extra or {}).items():
        W[i, j] = w
    for (i, k), w in (W0_extra or {}).items():
        W0[i, k] = w
    return Topology(W=W, W0=W0, group_of=np.array([0, 0, 1, 1]), follower_names=("F0", "F1", "F2", "F3"),
                    group_names=("A", "B"))


def test_hand_checked_laplacians():
    top = two_groups()
    L1 = np.array([[1, 0, 0, 0],
                   [-2, 2, 0, 0],
                   [-1.5, 1.5, 3.5, -0.5],
                   [0, 0, -1, 1]])
    L2 = np.array([[-1, 0], [0, 0], [0, -3], [0, 0]])
    np.testing.assert_array_equal(top.L1, L1)
    np.testing.assert_array_equal(top.L2, L2)
    # [L1 L2] is a Laplacian of the whole graph: rows sum to zero
    np.testing.assert_allclose(np.hstack([top.L1, top.L2]).sum(axis=1), 0)
    assert top.M == 4 and top.N == 2
    assert top.neighbours(2) == {0: 1.5, 1: -1.5, 3: 0.5}
    assert top.pins(2) == {1: 3.0} and top.pins(1) == {}
    assert list(top.group_graph().edges()) == [(0, 1)]
    assert top.group_order() == [0, 1] and top.ancestors(1) == {0} and top.ancestors(0) == set()
    for c in (check_A4(top), check_A5(top), check_A6(top), check_pinning(top)):
        assert c.ok, c.detail
    assert check_A4(top).data["order"] == ["A", "B"]
    expected = np.array([[1, 0], [1, 0], [0, 1], [0, 1]], dtype=float)
    np.testing.assert_allclose(-np.linalg.solve(top.L1, top.L2), expected, atol=1e-14)
    assert lemma3_residual(top) < 1e-14
    assert np.all(np.linalg.eigvals(top.L1).real > 0)


def test_A4_names_the_cycle():
    top = two_groups(W_extra={(0, 2): 1.0, (0, 3): -1.0})     # A now also hears B
    c = check_A4(top)
    assert not c.ok
    assert set(c.data["cycle"]) == {"A", "B"} and c.data["cycle"][0] == c.data["cycle"][-1]
    assert "A -> B -> A" in c.detail or "B -> A -> B" in c.detail
    assert check_A6(top).ok     # still zero row sums: only A4 is violated


def test_A5_names_unreachable_followers():
    top = two_groups(W_extra={(1, 0): 0.0})                    # F1 hears nobody in its group
    c = check_A5(top)
    assert not c.ok and "F1" in c.detail and "group A" in c.detail
    assert "F0" not in c.detail.split("not reachable")[0].split("group A:")[1]
    # a pin from the wrong leader does not count for A5, and the pinning check names it
    top2 = two_groups(W_extra={(1, 0): 0.0}, W0_extra={(1, 1): 1.0})
    c2 = check_A5(top2)
    assert not c2.ok and "F1" in c2.detail
    p = check_pinning(top2)
    assert not p.ok and "F1 <- leader of B" in p.detail
    # a node reachable only through an unreachable one is named too
    top3 = two_groups(W_extra={(3, 2): 0.0, (2, 3): 0.5}, W0_extra={(2, 1): 0.0, (3, 1): 0.0})
    c3 = check_A5(top3)
    assert not c3.ok and "F2" in c3.detail and "F3" in c3.detail


def test_A6_names_rows_and_sums():
    top = two_groups(W_extra={(2, 1): -1.0})                   # 1.5 - 1.0 = 0.5 from group A into F2
    c = check_A6(top)
    assert not c.ok
    assert c.data["rows"] == [{"follower": "F2", "from_group": "A", "sum": -0.5}]
    assert "row F2 of block to group A sums to -0.5" in c.detail


def test_pinning_from_foreign_leader_fails():
    top = two_groups(W0_extra={(0, 1): 0.7})
    c = check_pinning(top)
    assert not c.ok and "F0 <- leader of B" in c.detail
    neg = two_groups(W_extra={(3, 2): -1.0})
    c2 = check_pinning(neg)
    assert not c2.ok and "F3 <- F2" in c2.detail
    # Lemma 3 no longer holds with a foreign pin
    assert lemma3_residual(top) > 0.1


# ------------------------------------------------------------------- property tests
def _S(top, d):
    return d[:, None] * top.L1 + top.L1.T * d[None, :]


@settings(max_examples=60, deadline=None)
@given(seeds)
def test_random_valid_topologies(seed):
    top = random_topology(np.random.default_rng(seed))
    for c in (check_A4(top), check_A5(top), check_A6(top), check_pinning(top)):
        assert c.ok, c.detail
    lam = np.linalg.eigvals(top.L1)
    assert lam.real.min() > 1e-9                                   # Lemma 1
    assert lemma3_residual(top) < 1e-8                              # Lemma 3
    for d in (lemma2_D(top), best_D(top)):                         # Lemma 2
        assert np.all(d > 0) and abs(d.max() - 1) < 1e-12
        assert np.linalg.eigvalsh(_S(top, d)).min() > 0


@pytest.mark.slow
@settings(max_examples=30, deadline=None)
@given(seeds, st.sampled_from(["paper-3d", "uav"]))
def test_random_valid_topologies_design_hurwitz(seed, preset):
    top = random_topology(np.random.default_rng(seed))
    dyn = paper_3d() if preset == "paper-3d" else uav(-1.0, 0.0)
    des = design(dyn.A, dyn.B, top)
    assert np.linalg.eigvalsh(des.S).min() > 0
    np.testing.assert_allclose(des.S, _S(top, des.D), atol=1e-12)
    assert des.hurwitz and des.max_real_eig < 0
    dense = np.linalg.eigvals(np.kron(np.eye(top.M), dyn.A) + np.kron(top.L1, dyn.B @ des.K))
    assert dense.real.max() < 0
    assert abs(dense.real.max() - closed_loop_eigenvalues(dyn.A, dyn.B, des.K, top).real.max()) < 1e-6 * (
        1 + abs(dense.real.max()))


def _pick(rng, top, pred):
    ks = [k for k in range(top.N) if pred(k)]
    return ks[int(rng.integers(0, len(ks)))] if ks else None


@settings(max_examples=50, deadline=None)
@given(seeds)
def test_random_cycle_fails_A4_only(seed):
    rng = np.random.default_rng(seed)
    top = random_topology(rng, n_groups=(2, 4), sizes=(2, 4), p_inter=0.6)
    order = top.group_order()
    W = top.W.copy()
    up, down = order[0], order[-1]
    # make sure down hears up, then make up hear down: a cycle
    add_zero_sum_row(rng, W, top.members(down)[0], top.members(up))
    add_zero_sum_row(rng, W, top.members(up)[0], top.members(down))
    bad = Topology(W, top.W0, top.group_of, top.follower_names, top.group_names)
    c = check_A4(bad)
    assert not c.ok
    cyc = c.data["cycle"]
    assert cyc[0] == cyc[-1] and len(cyc) >= 3
    G = bad.group_graph()
    names = list(bad.group_names)
    for a, b in zip(cyc[:-1], cyc[1:]):                             # the named cycle exists
        assert G.has_edge(names.index(a), names.index(b))
    assert check_A5(bad).ok and check_A6(bad).ok and check_pinning(bad).ok


@settings(max_examples=50, deadline=None)
@given(seeds)
def test_random_unreachable_follower_fails_A5(seed):
    rng = np.random.default_rng(seed)
    top = random_topology(rng, sizes=(1, 4))
    i = int(rng.integers(0, top.M))
    k = int(top.group_of[i])
    W, W0 = top.W.copy(), top.W0.copy()
    W[i, top.members(k)] = 0.0                                      # no intra in-edges
    W0[i, k] = 0.0                                                  # no pin
    bad = Topology(W, W0, top.group_of, top.follower_names, top.group_names)
    c = check_A5(bad)
    assert not c.ok
    assert f"group G{k}:" in c.detail and top.follower_names[i] in c.detail.split(f"group G{k}:")[1].split(";")[0]
    assert check_A4(bad).ok and check_A6(bad).ok
    # L1 becomes singular or loses Lemma 3 (the group is no longer anchored to its leader)
    if np.linalg.matrix_rank(bad.L1) == bad.M:
        assert lemma3_residual(bad) > 1e-6


@settings(max_examples=50, deadline=None)
@given(seeds, st.floats(0.05, 3.0))
def test_random_nonzero_row_sum_fails_A6(seed, extra):
    rng = np.random.default_rng(seed)
    top = random_topology(rng, n_groups=(2, 4), sizes=(1, 4))
    order = top.group_order()
    up, down = order[0], order[1]
    i = int(rng.choice(top.members(down)))
    j = int(rng.choice(top.members(up)))
    W = top.W.copy()
    W[i, j] += extra if W[i, j] + extra != 0 else 2 * extra
    bad = Topology(W, top.W0, top.group_of, top.follower_names, top.group_names)
    c = check_A6(bad)
    assert not c.ok
    rows = [r for r in c.data["rows"] if r["follower"] == top.follower_names[i] and r["from_group"] == f"G{up}"]
    assert len(rows) == 1
    assert rows[0]["sum"] == pytest.approx(-W[i, top.members(up)].sum(), abs=1e-12)
    assert check_A4(bad).ok and check_A5(bad).ok
    assert lemma3_residual(bad) > 1e-9                              # Lemma 3 needs A6
