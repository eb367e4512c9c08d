"""gcs.core.design: Riccati (9), Lemma 2's D, gamma, K, closed-loop spectrum, Lyapunov decrease."""
import numpy as np
import pytest
import scipy.linalg as sla
from hypothesis import given, settings, strategies as st

from conftest import random_topology, seeds
from gcs.core.design import (SDP_CONDITIONING_SLACK, best_D, closed_loop_eigenvalues, closed_loop_matrix, design,
                             gamma_gevp, gamma_of, lemma2_D, optimise_D, riccati, sdp_D)
from gcs.core.dynamics import paper_3d, uav
from gcs.mission.loader import load_mission

MISSIONS = ["missions/paper-3d-corrected.yaml", "missions/demo-uav.yaml", "missions/paper-uav.yaml"]


def _match(a, b, tol):
    """Every eigenvalue of a has one of b within tol (scaled) and vice versa, counts equal."""
    assert len(a) == len(b)
    for x, y in ((a, b), (b, a)):
        d = np.abs(x[:, None] - y[None, :]).min(axis=1)
        assert np.all(d <= tol * (1 + np.abs(x))), d.max()


@pytest.mark.parametrize("path", MISSIONS)
def test_design_of_shipped_missions(path):
    ms = load_mission(path)
    des = design(ms.dyn.A, ms.dyn.B, ms.top, ms.Q, ms.R)
    P, Q, R, A, B = des.P, ms.Q, ms.R, ms.dyn.A, ms.dyn.B
    res = P @ A + A.T @ P - P @ B @ np.linalg.solve(R, B.T) @ P + Q
    assert np.abs(res).max() < 1e-9 and des.riccati_residual < 1e-9
    np.testing.assert_allclose(P, P.T, atol=0)
    assert np.linalg.eigvalsh(P).min() > 0
    # gamma = lambda_max(D, S): the smallest gamma with gamma S >= D, recomputed by scipy's generalized eigh
    S = np.diag(des.D) @ ms.top.L1 + ms.top.L1.T @ np.diag(des.D)
    np.testing.assert_allclose(des.S, S, atol=1e-14)
    assert des.gamma == pytest.approx(sla.eigh(np.diag(des.D), S, eigvals_only=True).max(), rel=1e-8)
    assert des.gamma == pytest.approx(gamma_gevp(ms.top.L1, des.D), rel=1e-12)
    assert np.linalg.eigvalsh(des.gamma * S - np.diag(des.D)).min() >= -1e-9          # gamma S >= D holds
    assert np.linalg.eigvalsh(0.999 * des.gamma * S - np.diag(des.D)).min() < 0       # and is tight
    # the printed Algorithm 1 gamma is reported for the same D, and is never smaller
    assert des.gamma_printed == pytest.approx(gamma_of(ms.top.L1, des.D), rel=1e-10)
    assert des.gamma <= des.gamma_printed * (1 + 1e-12)
    # K = -gamma R^-1 B^T P
    np.testing.assert_allclose(des.K, -des.gamma * np.linalg.inv(R) @ B.T @ P, rtol=1e-12, atol=1e-12)
    # spectrum vs the dense Kronecker matrix
    dense = np.linalg.eigvals(closed_loop_matrix(A, B, des.K, ms.top.L1))
    _match(closed_loop_eigenvalues(A, B, des.K, ms.top), dense, 1e-6)
    assert des.max_real_eig == pytest.approx(dense.real.max(), abs=1e-6) and des.hurwitz


def test_demo_uav_R_weight_changes_K():
    ms = load_mission("missions/demo-uav.yaml")
    np.testing.assert_array_equal(ms.R, 25 * np.eye(2))
    d1 = design(ms.dyn.A, ms.dyn.B, ms.top, ms.Q, ms.R)
    d2 = design(ms.dyn.A, ms.dyn.B, ms.top)
    assert np.abs(d1.K).max() < np.abs(d2.K).max()          # heavier input weight, gentler gains
    # closed form for p'' = u, Q = I, R = r: P12 = sqrt(r), P22 = sqrt(r) sqrt(1 + 2 sqrt(r)), P11 = sqrt(1 + 2 sqrt(r))
    for r in (1.0, 25.0):
        P, _ = riccati(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]), R=np.array([[r]]))
        s = np.sqrt(r)
        np.testing.assert_allclose(P, [[np.sqrt(1 + 2 * s), s], [s, s * np.sqrt(1 + 2 * s)]], rtol=1e-10)


def test_hand_checked_single_group_gamma():
    """One follower pinned with weight 2: L1 = [2], D = [1], S = [4], gamma = 1/4, K = -B^T P / 4."""
    from gcs.core.topology import Topology
    top = Topology(W=np.zeros((1, 1)), W0=np.array([[2.0]]), group_of=np.array([0]),
                   follower_names=("F",), group_names=("G",))
    d = paper_3d()
    des = design(d.A, d.B, top)
    np.testing.assert_allclose(des.D, [1.0])
    assert des.gamma == pytest.approx(0.25)
    P, _ = riccati(d.A, d.B)
    np.testing.assert_allclose(des.K, -0.25 * d.B.T @ P, rtol=1e-12)
    # the closed loop A + 2 B K = A - B B^T P / 2: its eigenvalues
    _match(closed_loop_eigenvalues(d.A, d.B, des.K, top), np.linalg.eigvals(d.A - 0.5 * d.B @ d.B.T @ P), 1e-9)


@settings(max_examples=40, deadline=None)
@given(seeds, st.sampled_from(["paper-3d", "uav2", "uav3"]))
def test_closed_loop_eigenvalues_equal_dense(seed, preset):
    rng = np.random.default_rng(seed)
    top = random_topology(rng, n_groups=(1, 3), sizes=(1, 3))
    dyn = {"paper-3d": paper_3d(), "uav2": uav(-1.0, 0.0), "uav3": uav(0.0, -0.5, ("north", "east", "down"))}[preset]
    K = rng.normal(size=(dyn.m, dyn.n))          # any K: the identity is structural
    dense = np.linalg.eigvals(np.kron(np.eye(top.M), dyn.A) + np.kron(top.L1, dyn.B @ K))
    _match(closed_loop_eigenvalues(dyn.A, dyn.B, K, top), dense, 1e-4)


@settings(max_examples=40, deadline=None)
@given(seeds)
def test_D_candidates_and_refinement(seed):
    top = random_topology(np.random.default_rng(seed))
    L1 = top.L1
    d_blk, d_best = lemma2_D(top), best_D(top)
    g_best = gamma_of(L1, d_best)
    assert np.isfinite(g_best)
    assert g_best <= gamma_of(L1, d_blk) * (1 + 1e-12)
    assert g_best <= gamma_of(L1, np.ones(top.M)) * (1 + 1e-12)
    # the matrix inequality's gamma is never above the printed one, for any valid D
    for d in (d_blk, d_best, np.ones(top.M)):
        if np.isfinite(gamma_of(L1, d)):
            assert gamma_gevp(L1, d) <= gamma_of(L1, d) * (1 + 1e-12)
    d_opt = optimise_D(L1, d_best, maxiter=60)
    assert np.all(d_opt > 0) and d_opt.max() == pytest.approx(1.0)
    assert gamma_gevp(L1, d_opt) <= gamma_gevp(L1, d_best) * (1 + 1e-12)
    assert np.linalg.eigvalsh(d_opt[:, None] * L1 + L1.T * d_opt[None, :]).min() > 0
    # gamma_of / gamma_gevp refuse an invalid D
    assert gamma_of(L1, -d_opt) == np.inf and gamma_gevp(L1, -d_opt) == np.inf


@pytest.mark.slow
@settings(max_examples=25, deadline=None)
@given(seeds)
def test_sdp_D_is_at_least_as_gentle_as_lbfgsb(seed):
    """The SDP (bisection on the quasi-convex GEVP) never ends above its start, and on random signed
    topologies it is at most the L-BFGS-B refinement (up to its slack); gamma is exact for its D."""
    top = random_topology(np.random.default_rng(seed))
    L1 = top.L1
    d_opt = optimise_D(L1, best_D(top), maxiter=60)
    d_sdp, solves = sdp_D(L1, d_opt)
    g_sdp, g_opt = gamma_gevp(L1, d_sdp), gamma_gevp(L1, d_opt)
    assert solves >= 1 and np.all(d_sdp > 0)
    assert g_sdp <= g_opt * (1 + SDP_CONDITIONING_SLACK) * (1 + 1e-6)
    S = d_sdp[:, None] * L1 + L1.T * d_sdp[None, :]
    assert np.linalg.eigvalsh(g_sdp * S - np.diag(d_sdp)).min() >= -1e-9 * g_sdp * np.abs(S).max()


def test_gevp_gamma_on_the_shipped_topology():
    """Issue 10's figure: on the shipped topology the printed gamma of the old design, 7.49, becomes
    2.77 with the matrix inequality and the SDP's D (infimum about 2.7655; ours within 0.1 % of it)."""
    import cvxpy as cp
    ms = load_mission("missions/paper-3d-corrected.yaml")
    L1 = ms.top.L1
    # the old design: D maximising lambda_min(S) with D <= I, gamma = lmax(D) / lmin(S) as printed
    d = cp.Variable(ms.top.M)
    E = cp.diag(d) @ L1
    cp.Problem(cp.Maximize(cp.lambda_min(0.5 * (E + E.T + (E + E.T).T))), [d >= 0, d <= 1]).solve(solver=cp.CLARABEL)
    d_old = np.asarray(d.value)
    assert gamma_of(L1, d_old) == pytest.approx(7.4859, rel=2e-3)
    des = design(ms.dyn.A, ms.dyn.B, ms.top, ms.Q, ms.R)
    assert 2.765 <= des.gamma <= 2.7655 * (1 + SDP_CONDITIONING_SLACK) * 1.0001
    assert des.D_method == "sdp"
    assert gamma_gevp(L1, d_old) > 1.5 * des.gamma          # the SDP's D, not only the inequality, matters
    no_sdp = design(ms.dyn.A, ms.dyn.B, ms.top, ms.Q, ms.R, sdp=False)
    assert no_sdp.D_method in ("lbfgsb", "construction") and no_sdp.gamma < 2.8


@settings(max_examples=30, deadline=None)
@given(seeds, st.sampled_from(["paper-3d", "uav"]), st.integers(0, 10**6))
def test_lyapunov_nonincreasing_along_exact_closed_loop(seed, preset, eseed):
    """V = delta^T (D (x) P) delta, delta = (L1 (x) I) e, along e(t) = expm(A_cl t) e0:
    dV/dt <= -delta^T (D (x) Q) delta <= 0 (the proof of Theorem 1, (14)-(16))."""
    rng = np.random.default_rng(seed)
    top = random_topology(rng, n_groups=(1, 3), sizes=(1, 3))
    dyn = paper_3d() if preset == "paper-3d" else uav(-1.0, 0.0)
    des = design(dyn.A, dyn.B, top)
    Acl = closed_loop_matrix(dyn.A, dyn.B, des.K, top.L1)
    e0 = np.random.default_rng(eseed).normal(size=top.M * dyn.n)
    ts = np.linspace(0, 4, 81)
    Phi = sla.expm(Acl * (ts[1] - ts[0]))
    L = np.kron(top.L1, np.eye(dyn.n))
    Wv = np.kron(np.diag(des.D), des.P)
    Wq = np.kron(np.diag(des.D), np.eye(dyn.n))
    e = e0.copy()
    V = []
    for _ in ts:
        delta = L @ e
        v = delta @ Wv @ delta
        dv = 2 * delta @ Wv @ (Acl @ delta)              # delta' = A_cl delta (L1 commutes through)
        assert dv <= -(delta @ Wq @ delta) * (1 - 1e-9) + 1e-9 * (1 + v)
        V.append(v)
        e = Phi @ e
    V = np.array(V)
    assert np.all(np.diff(V) <= 1e-9 * (1 + V[0]))
    assert V[-1] < V[0]
