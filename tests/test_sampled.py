"""gcs.core.sampled: the loop that flies (ZOH, measurement delay), its spectral radius, the largest
stable period, the exact sampled trajectory and its certified minima."""
import dataclasses

import numpy as np
import pytest
import scipy.linalg as sla
from hypothesis import given, settings, strategies as st

from conftest import random_topology, seeds
from gcs.core.design import design, gamma_of
from gcs.core.dynamics import paper_3d, uav
from gcs.core.protocol import protocol_vectorised
from gcs.core.sampled import (SampledLoop, delayed_radius, delayed_zoh, laplacian_eigenvalues, largest_stable_period,
                              sampled_closed_loop_radius, sampled_track, sampled_trajectory, zoh)
from gcs.core.separation import certified_min_within
from gcs.mission.loader import load_mission


def _dense_radius(A, B, L1, K, loop):
    """Spectral radius of the whole fleet's augmented error recursion, built densely:
    z = [e_k, u_{k-1}, ..., u_{k-d-1}] with u_j = (L1 (x) K) e_j."""
    n, m = B.shape
    M = L1.shape[0]
    d, _ = loop.split()
    Ad, Bn, Bo = delayed_zoh(A, B, loop)
    N, Mm = M * n, M * m
    G = np.kron(L1, K)
    S = N + (d + 1) * Mm
    F = np.zeros((S, S))
    F[:N, :N] = np.kron(np.eye(M), Ad)
    if d == 0:
        F[:N, :N] += np.kron(np.eye(M), Bn) @ G
    else:
        F[:N, N + (d - 1) * Mm:N + d * Mm] = np.kron(np.eye(M), Bn)
    F[:N, N + d * Mm:] = np.kron(np.eye(M), Bo)
    F[N:N + Mm, :N] = G
    for r in range(1, d + 1):
        F[N + r * Mm:N + (r + 1) * Mm, N + (r - 1) * Mm:N + r * Mm] = np.eye(Mm)
    return np.abs(np.linalg.eigvals(F)).max()


@pytest.mark.slow
@settings(max_examples=30, deadline=None)
@given(seeds, st.sampled_from(["paper-3d", "uav"]), st.sampled_from([0.0, 1.0, 0.5, 2.0, 1.3]),
       st.floats(0.005, 0.3))
def test_delayed_radius_equals_the_dense_fleet_recursion(seed, preset, ticks, dt):
    rng = np.random.default_rng(seed)
    top = random_topology(rng, n_groups=(1, 3), sizes=(1, 3))
    dyn = paper_3d() if preset == "paper-3d" else uav(0.0, -0.3)
    K = design(dyn.A, dyn.B, top).K
    loop = SampledLoop(dt, ticks)
    got = delayed_radius(dyn.A, dyn.B, laplacian_eigenvalues(top), K, loop)
    assert got == pytest.approx(_dense_radius(dyn.A, dyn.B, top.L1, K, loop), rel=1e-6, abs=1e-9)
    if ticks == 0.0:                                 # no delay: the plain sampled-data loop
        assert got == pytest.approx(sampled_closed_loop_radius(dyn.A, dyn.B, top.L1, K, dt), rel=1e-9)


def test_delayed_zoh_is_the_exact_switched_input():
    A = paper_3d().A
    B = paper_3d().B
    loop = SampledLoop(0.1, 0.0, 0.03)                  # the input switches 0.03 s into the period
    Ad, Bn, Bo = delayed_zoh(A, B, loop)
    x0, u_old, u_new = np.array([1.0, -2.0, 0.5]), np.array([0.7]), np.array([-1.3])
    A1, G1 = zoh(A, B, 0.03)
    x_mid = A1 @ x0 + G1 @ u_old
    A2, G2 = zoh(A, B, 0.07)
    np.testing.assert_allclose(Ad @ x0 + Bn @ u_new + Bo @ u_old, A2 @ x_mid + G2 @ u_new, rtol=1e-13, atol=1e-13)


def _old_design(ms):
    """The design before issue 10: D maximising lambda_min(S) with D <= I, gamma = lmax(D)/lmin(S) (7.49)."""
    import cvxpy as cp
    L1 = ms.top.L1
    d = cp.Variable(ms.top.M)
    E = cp.diag(d) @ L1
    cp.Problem(cp.Maximize(cp.lambda_min(0.5 * (E + E.T + (E + E.T).T))), [d >= 0, d <= 1]).solve(solver=cp.CLARABEL)
    new = design(ms.dyn.A, ms.dyn.B, ms.top, ms.Q, ms.R)
    g = gamma_of(L1, np.asarray(d.value))
    return dataclasses.replace(new, gamma=g, K=-g * np.linalg.solve(ms.R, ms.dyn.B.T @ new.P)), new


@pytest.mark.slow
def test_issue_10_facts_about_the_flown_loop():
    """The figures of issue 10, recomputed: with the old gamma (7.49) demo-uav at 5 Hz has spectral
    radius 1.375 and paper-3d is stable up to dt = 0.041 s (README note 12 said 0.03), at 20 Hz 1.448;
    the new gamma (2.77) makes paper-3d at 20 Hz stable (0.982) without delay, and the bridge's one-tick
    delay makes demo-uav at 5 Hz unstable again (1.011; largest stable period 0.193 s)."""
    demo = load_mission("missions/demo-uav.yaml")
    paper = load_mission("missions/paper-3d-corrected.yaml")
    d_old, d_new = _old_design(demo)
    lam = laplacian_eigenvalues(demo.top)
    A, B = demo.dyn.A, demo.dyn.B
    assert delayed_radius(A, B, lam, d_old.K, SampledLoop(0.2, 0.0)) == pytest.approx(1.375, abs=2e-3)
    assert delayed_radius(A, B, lam, d_new.K, SampledLoop(0.2, 0.0)) < 1.0
    assert delayed_radius(A, B, lam, d_new.K, SampledLoop(0.2, 1.0)) == pytest.approx(1.011, abs=2e-3)
    assert largest_stable_period(A, B, lam, d_new.K, SampledLoop(0.2, 1.0)) == pytest.approx(0.1929, rel=1e-3)
    p_old, p_new = _old_design(paper)
    lam = laplacian_eigenvalues(paper.top)
    A, B = paper.dyn.A, paper.dyn.B
    assert delayed_radius(A, B, lam, p_old.K, SampledLoop(0.05, 0.0)) == pytest.approx(1.448, abs=2e-3)
    assert delayed_radius(A, B, lam, p_new.K, SampledLoop(0.05, 0.0)) == pytest.approx(0.982, abs=2e-3)
    p_stab = largest_stable_period(A, B, lam, p_old.K, SampledLoop(0.01, 0.0))
    assert p_stab == pytest.approx(0.041, abs=1e-3)
    for p, stable in ((p_stab * 0.99, True), (p_stab * 1.01, False)):
        assert (delayed_radius(A, B, lam, p_old.K, SampledLoop(p, 0.0)) < 1.0) == stable


@pytest.mark.slow
@settings(max_examples=15, deadline=None)
@given(seeds, st.sampled_from([0.0, 1.0, 1.5]))
def test_sampled_trajectory_equals_a_step_by_step_simulation(seed, ticks):
    """The recursion equals integrating the plant over each period with the input that is applied
    (computed by protocol (6) from the measurement tau = ticks * dt earlier; u_0 before the start)."""
    rng = np.random.default_rng(seed)
    ms = load_mission("missions/demo-uav.yaml")
    K = design(ms.dyn.A, ms.dyn.B, ms.top, ms.Q, ms.R).K
    x0 = ms.x_init + rng.normal(size=ms.x_init.shape) * 0.5
    dt = 0.1
    loop = SampledLoop(dt, ticks)
    tr = sampled_trajectory(ms.dyn, ms.top, K, ms.formation, x0, ms.x0_leaders, loop, 2.0)
    A, B = ms.dyn.A, ms.dyn.B
    x = x0.copy()
    us = []
    d, f = loop.split()
    for k in range(len(tr.ticks) - 1):
        t = tr.ticks[k]
        us.append(protocol_vectorised(ms.dyn, ms.top, K, x, ms.formation.h(t), ms.formation.hdot(t), ms.x0_leaders))
        u_new, u_old = us[max(k - d, 0)], us[max(k - d - 1, 0)]
        if f > 0:
            Af, Gf = zoh(A, B, f)
            x = x @ Af.T + u_old @ Gf.T
        Ar, Gr = zoh(A, B, dt - f)
        x = x @ Ar.T + u_new @ Gr.T
        np.testing.assert_allclose(tr.X[k + 1], x, rtol=1e-10, atol=1e-10)


@pytest.mark.slow
def test_certified_minimum_of_the_sampled_loop_bounds_the_dense_trajectory():
    ms = load_mission("missions/demo-uav.yaml")
    K = design(ms.dyn.A, ms.dyn.B, ms.top, ms.Q, ms.R).K
    x0 = ms.x_init.copy()
    x0[0, :2] = x0[1, :2] + [0.8, 0.3]                   # F1 starts next to F2: a real dip
    loop = SampledLoop(0.1, 1.0, 0.02)
    tr = sampled_trajectory(ms.dyn, ms.top, K, ms.formation, x0, ms.x0_leaders, loop, 6.0)
    track = sampled_track(tr, ms.dyn, ms.dist_index)
    c = certified_min_within(track, [ms.top.members(0)])[0]
    # dense: 200 points per window of constant input, exact ZOH
    best = np.inf
    for w in range(len(tr.knots) - 1):
        for s in np.linspace(0, tr.knots[w + 1] - tr.knots[w], 200):
            As, Gs = zoh(ms.dyn.A, ms.dyn.B, s)
            P = (tr.Xk[w] @ As.T + tr.applied[w] @ Gs.T)[:3, :2]
            best = min(best, min(np.linalg.norm(P[a] - P[b]) for a in range(3) for b in range(a + 1, 3)))
    assert c.lower <= best + 1e-12 and c.upper <= best + 1e-3 and best < 1.0
