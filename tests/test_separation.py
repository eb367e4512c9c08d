"""gcs.core.separation: the pruned search returns exactly the brute-force minimum over samples."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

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
