"""gcs.core.propagator: expm_grid equals the matrix exponential on every sample."""
import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse as sps
from hypothesis import assume, given, settings, strategies as st

from gcs.core.propagator import THETA, _tail, expm_grid


def test_truncation_bound_holds_for_the_chosen_theta():
    assert _tail(THETA, 55) <= 2.0**-53
    assert _tail(THETA * 1.05, 55) > 2.0**-53          # THETA is (nearly) the largest such value


def test_double_integrator_hand_checked():
    A = np.array([[0.0, 1.0], [0.0, 0.0]])                 # x' = v, v' = 0
    X = expm_grid(A, np.array([1.0, 2.0]), 0.5, 4)
    np.testing.assert_allclose(X[:, 0], 1 + 2 * 0.5 * np.arange(5), atol=1e-14)
    np.testing.assert_allclose(X[:, 1], 2.0, atol=1e-14)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), N=st.integers(1, 25), scale=st.sampled_from([0.1, 1.0, 10.0, 200.0]),
       dt=st.sampled_from([0.001, 0.05, 0.4]), steps=st.integers(0, 40), rhs=st.integers(0, 3))
def test_expm_grid_matches_expm(seed, N, scale, dt, steps, rhs):
    rng = np.random.default_rng(seed)
    # stiff and non-normal for large scale; scale 200 with dt 0.4 needs several sub-steps per sample
    A = rng.normal(size=(N, N)) * scale - np.eye(N) * scale * np.sqrt(N)
    x0 = rng.normal(size=(N,) if rhs == 0 else (N, rhs))
    # an unstable random A can grow past 1e300 within the grid: no method represents that, and the
    # preflight never propagates such a loop (it refuses a non-Hurwitz one first)
    assume(np.all(np.isfinite(sla.expm(A * steps * dt))) and np.abs(sla.expm(A * steps * dt)).max() < 1e200)
    X = expm_grid(sps.csr_matrix(A), x0, dt, steps)
    assert X.shape == (steps + 1,) + x0.shape
    for k in range(steps + 1):
        ref = sla.expm(A * k * dt) @ x0
        np.testing.assert_allclose(X[k], ref, atol=1e-9 * max(1.0, np.abs(ref).max()), rtol=1e-9)


def test_zero_matrix_and_zero_steps():
    x0 = np.array([1.0, -1.0])
    np.testing.assert_allclose(expm_grid(np.zeros((2, 2)), x0, 0.1, 5), np.tile(x0, (6, 1)))
    assert expm_grid(np.eye(2), x0, 0.1, 0).shape == (1, 2)


def test_sample_step_longer_than_one_taylor_step():
    # ||A dt||_1 = 60 dt = 30 > THETA: several Taylor sub-steps per sample
    A = np.array([[-30.0, 20.0], [0.0, -10.0]])
    x0 = np.array([1.0, 1.0])
    X = expm_grid(A, x0, 0.5, 3)
    for k in range(4):
        np.testing.assert_allclose(X[k], sla.expm(A * 0.5 * k) @ x0, rtol=1e-10, atol=1e-14)
