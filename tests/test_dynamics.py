"""gcs.core.dynamics: presets, input transform, PBH (Assumption 3), flat outputs."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.integrate import solve_ivp

from gcs.core.design import riccati
from gcs.core.dynamics import flat_outputs, input_transform, paper_3d, uav, uncontrollable_unstable_modes


def test_paper_3d_matrices_and_printed_P():
    d = paper_3d()
    np.testing.assert_array_equal(d.A, [[0, 1, -0.15], [0, 0, 1.5], [0, 0, 0]])
    np.testing.assert_array_equal(d.B, [[0], [0], [1]])
    assert (d.n, d.m) == (3, 1) and d.position_index == (0, 1, 2)
    P, res = riccati(d.A, d.B)
    printed = np.array([[2.257, 2.048, 1], [2.048, 3.652, 2.257], [1, 2.257, 2.734]])
    np.testing.assert_allclose(P, printed, atol=1e-3)
    assert res < 1e-9
    assert np.all(np.linalg.eigvalsh(P) > 0)


@pytest.mark.parametrize("axes", [("north", "east"), ("north", "east", "down")])
@pytest.mark.parametrize("beta", [(-1.0, 0.0), (0.0, 0.0), (-0.3, -0.7)])
def test_uav_kronecker_structure(axes, beta):
    d = uav(*beta, axes=axes)
    k = len(axes)
    assert d.A.shape == (2 * k, 2 * k) and d.B.shape == (2 * k, k)
    for a in range(k):          # each axis: p' = v, v' = beta1 p + beta2 v + u
        p, v = a, k + a
        row_p = np.zeros(2 * k)
        row_p[v] = 1
        row_v = np.zeros(2 * k)
        row_v[p], row_v[v] = beta
        np.testing.assert_array_equal(d.A[p], row_p)
        np.testing.assert_array_equal(d.A[v], row_v)
        np.testing.assert_array_equal(d.B[v], np.eye(k)[a])
        np.testing.assert_array_equal(d.B[p], np.zeros(k))
    np.testing.assert_array_equal(d.A, np.kron([[0, 1], list(beta)], np.eye(k)))
    assert d.position_index == tuple(range(k)) and d.velocity_index == tuple(range(k, 2 * k))
    x = np.arange(2 * k, dtype=float)
    np.testing.assert_array_equal(d.positions(x), x[:k])
    assert d.state_names[0] == f"p_{axes[0]}" and d.state_names[k] == f"v_{axes[0]}"


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 6).flatmap(lambda n: st.tuples(st.just(n), st.integers(1, n - 1), st.integers(0, 10**6))))
def test_input_transform(args):
    n, m, seed = args
    B = np.random.default_rng(seed).normal(size=(n, m))
    Bbar, Bhat = input_transform(B)
    assert Bbar.shape == (m, n) and Bhat.shape == (n - m, n)
    np.testing.assert_allclose(Bbar @ B, np.eye(m), atol=1e-10)
    np.testing.assert_allclose(Bhat @ B, 0, atol=1e-10)
    T = np.vstack([Bbar, Bhat])
    assert abs(np.linalg.det(T)) > 1e-8
    assert np.linalg.cond(T) < 1e8


def test_input_transform_paper_3d():
    Bbar, Bhat = input_transform(paper_3d().B)
    np.testing.assert_allclose(Bbar, [[0, 0, 1]], atol=1e-15)
    np.testing.assert_allclose(np.abs(Bhat @ Bhat.T), np.eye(2), atol=1e-12)
    np.testing.assert_allclose(Bhat[:, 2], 0, atol=1e-15)


def test_pbh_flags_uncontrollable_unstable_mode():
    A = np.array([[1.0, 0.0], [0.0, -1.0]])
    B = np.array([[0.0], [1.0]])
    bad = uncontrollable_unstable_modes(A, B)
    assert len(bad) == 1 and abs(bad[0] - 1.0) < 1e-12
    # a marginal (Re = 0) uncontrollable mode also violates stabilizability
    A0 = np.array([[0.0, 0.0], [0.0, -1.0]])
    assert len(uncontrollable_unstable_modes(A0, B)) == 1
    assert flat_outputs(A, B) is None


def test_pbh_accepts_stabilizable_but_uncontrollable():
    A = np.array([[-1.0, 0.0], [0.0, 1.0]])
    B = np.array([[0.0], [1.0]])
    assert uncontrollable_unstable_modes(A, B) == []
    assert flat_outputs(A, B) is None            # not controllable: no flat outputs
    for d in (paper_3d(), uav(-1, 0), uav(0, 0, ("north", "east", "down"))):
        assert uncontrollable_unstable_modes(d.A, d.B) == []


def _flat_identities(A, B):
    fo = flat_outputs(A, B)
    assert fo is not None
    n, m = B.shape
    assert sum(fo.kappa) == n and len(fo.M) == max(fo.kappa)
    for j in range(m):
        c = fo.C[j]
        assert abs(np.abs(c).max() - 1.0) < 1e-12
        for k in range(fo.kappa[j] - 1):
            np.testing.assert_allclose(c @ np.linalg.matrix_power(A, k) @ B, 0, atol=1e-8)
    # decoupling matrix rows C_j A^(kappa_j - 1) B are independent
    Dm = np.array([fo.C[j] @ np.linalg.matrix_power(A, fo.kappa[j] - 1) @ B for j in range(m)])
    assert abs(np.linalg.det(Dm)) > 1e-8
    # x = sum_k M_k y^(k) with y_j^(k) = C_j A^k x for k < kappa_j (exact along trajectories)
    rng = np.random.default_rng(1)
    for _ in range(5):
        x = rng.normal(size=n)
        Y = [np.array([fo.C[j] @ np.linalg.matrix_power(A, k) @ x if k < fo.kappa[j] else np.nan
                       for j in range(m)]) for k in range(len(fo.M))]
        rec = sum(fo.M[k] @ np.nan_to_num(Y[k]) for k in range(len(fo.M)))
        np.testing.assert_allclose(rec, x, atol=1e-8 * max(1, np.abs(x).max()))
        for k in range(len(fo.M)):   # M_k only uses outputs with k < kappa_j
            for j in range(m):
                if k >= fo.kappa[j]:
                    assert np.all(fo.M[k][:, j] == 0)
    return fo


def test_flat_outputs_paper_3d():
    d = paper_3d()
    fo = _flat_identities(d.A, d.B)
    np.testing.assert_allclose(fo.C, [[1.0, 0.1, 0.0]], atol=1e-12)
    assert fo.kappa == (3,)


def test_flat_outputs_uav_are_positions():
    for axes in (("north", "east"), ("north", "east", "down")):
        d = uav(-1.0, 0.0, axes)
        fo = _flat_identities(d.A, d.B)
        k = len(axes)
        np.testing.assert_allclose(np.abs(fo.C), np.eye(2 * k)[:k], atol=1e-12)
        assert fo.kappa == (2,) * k


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10**6), st.sampled_from([(3, 1), (4, 2), (5, 2), (4, 1), (6, 3)]))
def test_flat_outputs_random_systems(seed, nm):
    n, m = nm
    rng = np.random.default_rng(seed)
    A, B = rng.normal(size=(n, n)), rng.normal(size=(n, m))
    _flat_identities(A, B)


def test_flat_outputs_reproduce_a_simulated_trajectory():
    """Simulate paper-3d under a polynomial input; x(t) = sum_k M_k y^(k)(t) with y = C x and
    y^(k) = C A^k x + sum_(i<k) C A^(k-1-i) B u^(i) (the u terms vanish for k < kappa)."""
    d = paper_3d()
    fo = flat_outputs(d.A, d.B)
    coeffs = [0.3, -1.2, 0.5, 0.05]

    def u(t):
        return np.array([sum(c * t**q for q, c in enumerate(coeffs))])

    x0 = np.array([1.0, -2.0, 0.5])
    ts = np.linspace(0, 3, 31)
    sol = solve_ivp(lambda t, x: d.A @ x + d.B @ u(t), (0, 3), x0, t_eval=ts, rtol=1e-11, atol=1e-12)
    X = sol.y.T
    C = fo.C[0]
    y = [X @ (C @ np.linalg.matrix_power(d.A, k)) for k in range(3)]
    rec = sum(np.outer(y[k], fo.M[k][:, 0]) for k in range(3))
    np.testing.assert_allclose(rec, X, atol=1e-8)
    # and y' computed by differencing the simulated y agrees with C A x (u does not enter)
    yd = np.gradient(X @ C, ts)
    np.testing.assert_allclose(yd[5:-5], y[1][5:-5], atol=5e-2)
