"""gcs.core.separation: the pruned search returns exactly the brute-force minimum over samples."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from conftest import seeds

import gcs.core.separation as sep
from gcs.core.separation import Samples, closest_between_labels, closest_pair, closest_within


def brute(P, ia, ib=None):
    ia = np.asarray(ia)
    if ib is None:
        u, v = np.triu_indices(len(ia), 1)
        pi, pj = ia[u], ia[v]
    else:
        pi, pj = np.repeat(ia, len(ib)), np.tile(np.asarray(ib), len(ia))
    if len(pi) == 0:
        return np.inf
    return float(np.linalg.norm(P[:, pi] - P[:, pj], axis=2).min())


def walk(rng, T, K, d, speed):
    """Random-walk trajectories (T, K, d) with a spread of start points."""
    return np.cumsum(rng.normal(size=(T, K, d)) * speed, axis=0) + rng.normal(size=(1, K, d)) * 5


def test_two_points_hand_checked():
    # point 0 fixed at the origin, point 1 passes at 0.5 m at sample 30 of 61
    t = np.arange(61.0)
    P = np.zeros((61, 2, 2))
    P[:, 1, 0] = (t - 30) * 0.2
    P[:, 1, 1] = 0.5
    for force_pruned in (False, True):
        c = closest_pair(Samples(P, 4) if force_pruned else P, [0, 1])
        assert (c.value, c.i, c.j, c.q) == (pytest.approx(0.5), 0, 1, 30)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), T=st.integers(1, 150), K=st.integers(2, 30), d=st.integers(1, 3),
       speed=st.sampled_from([0.0, 0.01, 0.3, 3.0]), stride=st.integers(2, 12),
       chunk=st.sampled_from([40, 1000, 2_000_000]))
def test_pruned_search_equals_brute_force(seed, T, K, d, speed, stride, chunk):
    rng = np.random.default_rng(seed)
    P = walk(rng, T, K, d, speed)
    perm = rng.permutation(K)
    ia, ib = np.sort(perm[:K // 2]), perm[K // 2:]
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sep, "BRUTE_MAX", 0)           # always the pruned path (unless T <= 2 stride)
        mp.setattr(sep, "CHUNK", chunk)           # and several memory blocks
        for a, b in ((perm, None), (ia, ib)):
            ref = brute(P, a, b)
            c = closest_pair(Samples(P, stride), a, b)
            if not np.isfinite(ref):
                assert c.i == -1
                continue
            assert c.value == pytest.approx(ref, rel=1e-12, abs=1e-12)
            # the reported pair and sample really are at that distance
            assert np.linalg.norm(P[c.q, c.i] - P[c.q, c.j]) == pytest.approx(ref, rel=1e-12, abs=1e-12)
            if b is None:
                assert c.i != c.j and c.i in a and c.j in a
            else:
                assert c.i in a and c.j in b


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), T=st.integers(2, 120), K=st.integers(2, 25), groups=st.integers(1, 5))
def test_between_labels_and_within_sets_equal_brute_force(seed, T, K, groups):
    rng = np.random.default_rng(seed)
    P = walk(rng, T, K, 2, 0.2)
    labels = rng.integers(0, groups, size=K)
    ref = min([brute(P, np.flatnonzero(labels == a), np.flatnonzero(labels == b))
               for a in range(groups) for b in range(a + 1, groups)], default=np.inf)
    c = closest_between_labels(P, labels, stride=4)
    if np.isfinite(ref):
        assert c.value == pytest.approx(ref, rel=1e-12) and labels[c.i] != labels[c.j]
    else:
        assert c.i == -1 and c.value == np.inf
    sets = [np.flatnonzero(labels == a) for a in range(groups)]
    for s, cw in zip(sets, closest_within(P, sets, stride=4)):
        assert cw.value == pytest.approx(brute(P, s), rel=1e-12) if len(s) > 1 else cw.i == -1


def test_below_returns_nothing_when_nothing_is_closer():
    P = np.zeros((50, 2, 2))
    P[:, 1, 0] = 3.0
    assert closest_pair(P, [0, 1], below=2.0).i == -1
    assert closest_pair(P, [0, 1], below=4.0).value == pytest.approx(3.0)


def test_rigid_rotating_polygons_prune_and_stay_exact():
    # two 40-gons of radius 20 rotating at 0.2 rad/s, centres 60 m apart: the closest pair
    # between them is 20 m, neighbours inside one are 2 R sin(pi/40) apart at every sample
    t = np.linspace(0, 30, 601)
    q = np.arange(40)
    ang = 0.2 * t[:, None] + 2 * np.pi * q[None, :] / 40
    ring = np.stack([20 * np.cos(ang), 20 * np.sin(ang)], axis=2)
    P = np.concatenate([ring, ring + np.array([60.0, 0.0])], axis=1)
    labels = np.repeat([0, 1], 40)
    c = closest_between_labels(P, labels)
    assert c.value == pytest.approx(brute(P, np.arange(40), np.arange(40, 80)), rel=1e-12)
    assert c.value == pytest.approx(20.0, abs=0.05)
    w = closest_within(P, [np.arange(40)])[0]
    assert w.value == pytest.approx(2 * 20 * np.sin(np.pi / 40), rel=1e-9)


# ============================================================================ certified minima
from gcs.core.certificate import formation_track, reference_track  # noqa: E402
from gcs.core.dynamics import uav  # noqa: E402
from gcs.core.formation import Formation, from_positions  # noqa: E402
from gcs.core.separation import certified_min_between, certified_min_within  # noqa: E402


def _formation(texts):
    d = uav(0.0, 0.0)
    return Formation([from_positions(f"F{i}", d, t) for i, t in enumerate(texts)])


@settings(max_examples=60, deadline=None)
@given(st.floats(0.05, 0.95), st.floats(0.5, 8.0), st.floats(0.0, 0.3), st.integers(0, 40), st.floats(0.01, 0.5))
def test_crossing_between_knots_is_never_missed(frac, speed, offset, q, step):
    """Two slots pass each other at relative speed `speed` (m/s) with lateral offset `offset` at a time
    strictly between two knots: the certified minimum is never above the true minimum (`offset`,
    exact here) and resolves it to the tolerance; the knots alone see much more."""
    t_star = (q + frac) * step
    v = speed / 2
    f = _formation([[f"{v!r}*(t - {t_star!r})", "0"], [f"-{v!r}*(t - {t_star!r})", repr(offset)]])
    knots = np.arange(q + 3) * step
    tr = formation_track(f, [0, 1], knots)
    c = certified_min_within(tr, [np.array([0, 1])])[0]
    true = offset
    assert c.lower <= true + 1e-12
    assert c.upper >= true - 1e-12
    assert c.upper - c.lower <= max(sep.CERT_ATOL, sep.CERT_RTOL * c.upper) * 1.01
    at_knots = np.linalg.norm(tr.P[:, 0] - tr.P[:, 1], axis=1).min()
    assert at_knots >= min(frac, 1 - frac) * step * speed * 0.999 or at_knots > true


@pytest.mark.slow
@settings(max_examples=12, deadline=None)
@given(seeds, st.integers(2, 5), st.integers(2, 3))
def test_certified_minimum_bounds_a_dense_brute_force(seed, K, groups):
    """Random sinusoidal slots in groups, with leaders: the certified minima inside groups (A2) and
    between groups (A1) never exceed a dense brute force (which is itself >= the true minimum)."""
    rng = np.random.default_rng(seed)
    texts, labels = [], []
    for g in range(groups):
        for _ in range(K):
            a, w, ph = rng.uniform(0.5, 3), rng.uniform(0.2, 3), rng.uniform(0, 6.3)
            texts.append([f"{a!r}*cos({w!r}*t + {ph!r}) + {rng.uniform(-2, 2)!r}",
                          f"{a!r}*sin({w!r}*t + {ph!r})*cos(0.3*t) + {rng.uniform(-2, 2)!r}"])
            labels.append(g)
    f = _formation(texts)
    labels = np.array(labels)
    d = uav(0.0, 0.0)
    x0L = np.zeros((groups, 4))
    x0L[:, 0] = rng.uniform(-3, 3, groups)
    x0L[:, 2] = rng.uniform(-0.5, 0.5, groups)          # leaders moving: x_0k(t) = x_0k(0) + v t
    knots = np.linspace(0, 6, 25)
    tr = formation_track(f, [0, 1], knots)
    dense = np.linspace(0, 6, 30001)
    H = f.h(dense)[..., :2]
    for g, c in enumerate(certified_min_within(tr, [np.flatnonzero(labels == g) for g in range(groups)])):
        ix = np.flatnonzero(labels == g)
        D = np.linalg.norm(H[:, ix, None] - H[:, None, ix], axis=3)
        D[:, np.arange(len(ix)), np.arange(len(ix))] = np.inf
        tol = max(sep.CERT_ATOL, sep.CERT_RTOL * c.upper) * 1.01
        # sound: never above the brute force; tight: the attained distance is within tol of the true minimum
        assert c.lower <= D.min() + 1e-12 and c.upper <= D.min() + tol and c.upper - c.lower <= tol
    rt = reference_track(d.A, x0L, f, labels, [0, 1], knots)
    R = H + (x0L[labels][:, :2][None] + dense[:, None, None] * x0L[labels][:, 2:][None])
    c = certified_min_between(rt, labels)
    D = np.linalg.norm(R[:, :, None] - R[:, None, :], axis=3)
    D[:, labels[:, None] == labels[None, :]] = np.inf
    tol = max(sep.CERT_ATOL, sep.CERT_RTOL * c.upper) * 1.01
    assert c.lower <= D.min() + 1e-12 and c.upper <= D.min() + tol and c.upper - c.lower <= tol
