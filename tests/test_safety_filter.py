"""The runtime safety filter (gcs.core.safety_filter) and its hook in ``tvgf simulate``.

Unit and property tests of the barrier, the margin and the exact solver (against CVXPY + Clarabel),
then closed loops of protocol (6) at 20 Hz with what the sampled loop does not model (a gust, a
vehicle that ignores its setpoints, 200 ms of latency, saturation, slots that cross): each scenario
asserts a breach of r_min without the filter and none with it, on distances taken 10 times per
tick from the plant's own integration (so the test fails if the filter is removed or broken).
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.core.safety_filter import (SafetyFilter, agent_constraints, cbf_residual, closing_margin, default_omega,
                                    pair_terms)
from gcs.core.sampled import zoh
from gcs.mission.loader import load_mission, mission_from_dict
from gcs.simulation.loop import intersample, mission_filter, simulate
from gcs.simulation.summary import record, summarize

ROOT = Path(__file__).resolve().parents[1]
DT = 0.05                                   # 20 Hz, the flight's default rate


# ----------------------------------------------------------------------------- helpers
def shares_of(flt: SafetyFilter, P, V, A0, ctrl):
    """Every share of every pair (no pruning): owner, G, b."""
    t = flt.terms(P, V, ctrl)
    owner, _, G, b, _ = agent_constraints(t, ctrl, A0, list(flt.axes), flt.a_max_m_s2, flt.a_unfiltered_m_s2,
                                          flt.disturbance_m_s2)
    return owner, G, b, t


def states(draw_k, rng_seed, spread=3.0, speed=3.0, acc=6.0):
    rng = np.random.default_rng(rng_seed)
    P = rng.uniform(-spread, spread, (draw_k, 2))
    V = rng.uniform(-speed, speed, (draw_k, 2))
    A0 = rng.uniform(-acc, acc, (draw_k, 2))
    return P, V, A0


# ----------------------------------------------------------------------------- the margin
@settings(max_examples=200, deadline=None)
@given(c=st.floats(-5, 10), a_cl=st.floats(0, 12), a_br=st.floats(0.2, 12), T=st.floats(0.0, 0.5),
       seed=st.integers(0, 10_000))
def test_margin_covers_the_blind_window_and_the_stop(c, a_cl, a_br, T, seed):
    """(margin) = the worst 1-D case: closing at c, relative acceleration up to a_cl for T (any
    piecewise-constant sequence, here random and bang-bang), then braking at a_br until the closing
    stops. The distance lost never exceeds delta, and the all-out case loses exactly delta (c >= 0)."""
    delta = float(closing_margin(c, a_cl, a_br, T))
    rng = np.random.default_rng(seed)
    for _ in range(20):
        n = rng.integers(1, 8)
        cuts = np.sort(rng.uniform(0, T, n - 1))
        durs = np.diff(np.concatenate([[0.0], cuts, [T]]))
        accs = rng.choice([-1.0, 1.0, rng.uniform(-1, 1)], n) * a_cl        # towards (+) or away (-)
        lost, v = 0.0, c                                                  # v: closing speed
        for d_, a_ in zip(durs, accs):
            lost += v * d_ + 0.5 * a_ * d_ * d_
            v += a_ * d_
        if v > 0:
            lost += v * v / (2 * a_br)                                     # braking at a_br until it stops
        worst_so_far = max(lost, 0.0)
        assert worst_so_far <= delta + 1e-9
    if c >= 0:
        v = c + a_cl * T
        assert c * T + 0.5 * a_cl * T * T + v * v / (2 * a_br) == pytest.approx(delta, rel=1e-12, abs=1e-12)


def test_barrier_terms_are_the_derivatives_of_the_distance():
    """(ECBF): h' = n . dv and h'' = n . da + (||dv||^2 - (n . dv)^2) / d are the derivatives of
    d(t) = ||dp + dv t + da t^2 / 2|| at t = 0 (central differences of the exact trajectory)."""
    rng = np.random.default_rng(3)
    for _ in range(50):
        P, V, A = rng.normal(0, 3, (3, 2, 3))
        t = pair_terms(P, V, np.array([0]), np.array([1]), 1.0, 3.0, 2.0, 0.0, np.zeros(2), np.ones(2))
        dp, dv, da = P[0] - P[1], V[0] - V[1], A[0] - A[1]
        d = lambda s: np.linalg.norm(dp + dv * s + 0.5 * da * s * s)
        e = 1e-4
        d1 = (d(e) - d(-e)) / (2 * e)
        d2 = (d(e) - 2 * d(0.0) + d(-e)) / (e * e)
        assert t.d[0] == pytest.approx(d(0.0), rel=1e-12)
        assert t.hdot[0] == pytest.approx(d1, rel=1e-6, abs=1e-8)
        hdd = float(t.n[0] @ da + (dv @ dv - t.hdot[0] ** 2) / t.d[0])
        assert hdd == pytest.approx(d2, rel=1e-4, abs=1e-5)
        # beta is the bound of (ECBF) on n . da with this h, h'
        k1, k2 = 3.0, 2.0
        lhs_without_da = (dv @ dv - t.hdot[0] ** 2) / t.d[0] + k1 * t.hdot[0] + k2 * t.h[0]
        assert t.beta[0] == pytest.approx(-lhs_without_da, rel=1e-12, abs=1e-12)


def test_default_gains():
    assert default_omega(0.05) == 2.5
    assert default_omega(0.25) == pytest.approx(1.4)
    f = SafetyFilter(1.0, 4.0, 0.05, 0.2)
    assert (f.k1, f.k2) == (pytest.approx(2.8), pytest.approx(1.96))
    assert f.horizon_s == pytest.approx(0.25)


# ----------------------------------------------------------------------------- the QP, property tests
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(K=st.integers(2, 9), seed=st.integers(0, 100_000), latency=st.sampled_from([0.0, 0.2]),
       a_max=st.sampled_from([0.5, 2.0, 4.0]), frac=st.floats(0.3, 1.0), dim=st.sampled_from([2, 3]),
       w=st.sampled_from([0.0, 0.2]), axes=st.sampled_from([(0, 1), (0, 1), (1,)]))
def test_filtered_accelerations_meet_the_barrier_and_the_limits(K, seed, latency, a_max, frac, dim, w, axes):
    """Random states: the output is finite, within the disc, unfiltered rows untouched, the fixed
    components untouched, and every share of (ECBF) (all pairs, none pruned) holds up to the
    reported slack; where both vehicles are filtered the pair's condition n . (a_i - a_j) >= beta
    holds up to their slacks (and the disturbance allowance)."""
    rng = np.random.default_rng(seed)
    P = rng.uniform(-3, 3, (K, dim))
    V = rng.uniform(-3, 3, (K, dim))
    A0 = rng.uniform(-6, 6, (K, dim))
    if dim == 3:
        P[:, 2] = rng.uniform(-1, 1, K)                    # altitude offsets (down), the filter acts on N, E
    ctrl = rng.random(K) < frac
    flt = SafetyFilter(0.8, a_max, DT, latency, disturbance_m_s2=min(w, 0.4 * a_max), axes=axes)
    r = flt.filter(P, V, A0, ctrl)
    ax = list(axes)
    fixed = [c for c in range(dim) if c not in ax]
    assert np.isfinite(r.A).all() and np.isfinite(r.slack).all() and (r.slack >= 0).all()
    nh = np.linalg.norm(r.A[:, ax], axis=1)
    assert (nh[ctrl] <= a_max * (1 + 1e-9)).all()
    assert np.array_equal(r.A[~ctrl], A0[~ctrl])
    assert np.array_equal(r.A[:, fixed], A0[:, fixed])      # the vertical (and any fixed axis) is not the filter's
    owner, G, b, t = shares_of(flt, P, V, A0, ctrl)
    own_ctrl = ctrl[owner]
    g_a = np.einsum("ef,ef->e", G, r.A[owner][:, ax])
    tol = 1e-6 * (1 + np.abs(b))
    assert (g_a[own_ctrl] >= b[own_ctrl] - r.slack[owner][own_ctrl] - tol[own_ctrl]).all()
    both = ctrl[t.a] & ctrl[t.b]
    res = cbf_residual(t, r.A)
    wpair = 2 * flt.disturbance_m_s2
    assert (res[both] - wpair >= -(r.slack[t.a] + r.slack[t.b])[both] - 1e-6 * (1 + np.abs(t.beta[both]))).all()
    # slack is reported exactly when needed: a vehicle without slack meets all its shares
    ok = (r.slack == 0) & ctrl
    sel = ok[owner]
    assert (g_a[sel] >= b[sel] - tol[sel]).all()


def _reference_qp(G, b, a0, a_max):
    """The same QP solved by CVXPY + Clarabel: the smallest common slack, then the nearest action."""
    import cvxpy as cp
    a, s = cp.Variable(2), cp.Variable(nonneg=True)
    cons = [cp.norm(a) <= a_max] + [G[k] @ a >= b[k] - s for k in range(len(b))]
    cp.Problem(cp.Minimize(s), cons).solve(solver="CLARABEL")
    smin = float(s.value)
    a2 = cp.Variable(2)
    cp.Problem(cp.Minimize(cp.sum_squares(a2 - a0)),
               [cp.norm(a2) <= a_max] + [G[k] @ a2 >= b[k] - smin - 1e-7 for k in range(len(b))]).solve(solver="CLARABEL")
    return np.asarray(a2.value), smin


@pytest.mark.slow
def test_exact_solver_equals_clarabel():
    """The closed-form active-set solution is the QP's optimum: same slack as Clarabel's SOCP (to 1e-6),
    and on feasible rows an action as near the nominal as Clarabel's (never farther than 1e-6) that
    meets the shares (Clarabel's own answer may break one by ~1e-7, so it may be 1e-4 away)."""
    pytest.importorskip("cvxpy")
    rng = np.random.default_rng(11)
    n_rows = n_slack = 0
    for trial in range(50):
        K = int(rng.integers(2, 8))
        P, V, A0 = rng.uniform(-2, 2, (K, 2)), rng.uniform(-3, 3, (K, 2)), rng.uniform(-5, 5, (K, 2))
        ctrl = rng.random(K) < 0.8
        flt = SafetyFilter(0.5, 3.0, DT, float(rng.choice([0.0, 0.2])))
        r = flt.filter(P, V, A0, ctrl)
        owner, G, b, _ = shares_of(flt, P, V, A0, ctrl)
        for i in np.flatnonzero(ctrl):
            sel = owner == i
            a_ref, s_ref = _reference_qp(G[sel], b[sel], A0[i], 3.0)
            n_rows += 1
            assert r.slack[i] == pytest.approx(s_ref, abs=1e-6)
            if s_ref < 1e-7:
                d_ours = np.linalg.norm(r.A[i] - A0[i])
                d_ref = np.linalg.norm(a_ref - A0[i])
                assert d_ours <= d_ref + 1e-6
                assert np.linalg.norm(r.A[i] - a_ref) < 1e-3
            else:                  # the set at the optimal slack is a point or a sliver: relaxed by Clarabel's
                n_slack += 1       # 1e-7 it grows to ~sqrt(1e-7 a_max) ~ 6e-4 across
                assert np.linalg.norm(r.A[i] - a_ref) < 5e-3
    assert n_rows > 120 and n_slack > 5


# ----------------------------------------------------------------------------- the filter's behaviour
def test_no_neighbour_in_reach_changes_nothing():
    f = SafetyFilter(1.0, 4.0, DT)
    P = np.array([[0.0, 0.0], [50.0, 0.0]])
    V = np.array([[1.0, 0.0], [-1.0, 0.0]])
    A0 = np.array([[0.5, 0.2], [-0.3, 0.1]])
    r = f.filter(P, V, A0)
    assert np.array_equal(r.A, A0) and not r.any_active and (r.shares == 0).all()
    assert r.min_distance.tolist() == [50.0, 50.0] and r.nearest.tolist() == [1, 0]
    # a nominal beyond the limit is clipped, and that is not an intervention of the barrier
    r = f.filter(P, V, np.array([[8.0, 0.0], [0.0, 0.0]]))
    assert r.A[0] == pytest.approx([4.0, 0.0]) and r.clipped[0] and not r.active[0]


def test_a_closing_pair_is_slowed_by_the_least_change():
    """Head-on at 2 m/s each, 5 m apart: each takes half of (ECBF) along the line; the change is
    along n only (the least one) and the pair's condition holds with equality."""
    f = SafetyFilter(1.0, 4.0, DT)
    P = np.array([[0.0, 0.0], [0.0, 5.0]])
    V = np.array([[0.0, 2.0], [0.0, -2.0]])
    A0 = np.array([[0.3, 0.0], [-0.2, 0.0]])                  # sideways nominal: kept
    r = f.filter(P, V, A0)
    assert r.active.all() and (r.slack == 0).all()
    assert r.A[:, 0] == pytest.approx(A0[:, 0])
    t = f.terms(P, V, np.ones(2, bool))
    assert cbf_residual(t, r.A)[0] == pytest.approx(0.0, abs=1e-9)
    assert r.A[0, 1] == pytest.approx(-r.A[1, 1])            # the two halves
    assert r.A[0, 1] == pytest.approx(-t.beta[0] / 2)


def test_infeasible_tick_brakes_away_at_the_limit_and_reports_slack():
    """Closing at 10 m/s, 1.2 m apart, r_min 1: no action meets (ECBF): the filter returns full braking
    straight away from the other vehicle (the max-min action), slack > 0, nothing NaN."""
    f = SafetyFilter(1.0, 4.0, DT)
    P = np.array([[0.0, 0.0], [0.0, 1.2]])
    V = np.array([[0.0, 5.0], [0.0, -5.0]])
    r = f.filter(P, V, np.zeros((2, 2)))
    assert np.isfinite(r.A).all() and (r.slack > 0).all()
    assert r.A[0] == pytest.approx([0.0, -4.0], abs=1e-6) and r.A[1] == pytest.approx([0.0, 4.0], abs=1e-6)
    # squeezed between two: the least worst margin, then the action nearest the nominal
    P3 = np.array([[0.0, 0.0], [0.0, 0.8], [0.0, -0.8]])            # inside r_min on both sides
    r = f.filter(P3, np.zeros((3, 2)), np.array([[2.0, 0.0], [0.0, 0.0], [0.0, 0.0]]))
    assert np.isfinite(r.A).all() and r.slack[0] > 0
    assert r.A[0] == pytest.approx([2.0, 0.0], abs=1e-6)      # no side preferred along the line, the nominal across


def test_unfiltered_neighbour_gets_no_share():
    """A vehicle that ignores setpoints (controlled False): its row is untouched and the filtered one
    takes all of (ECBF): n . a_i >= beta (twice the half it takes against a filtered neighbour)."""
    f = SafetyFilter(1.0, 4.0, DT)
    P = np.array([[0.0, 0.0], [0.0, 3.0]])
    V = np.array([[0.0, 1.0], [0.0, -1.0]])
    A0 = np.zeros((2, 2))
    both = f.filter(P, V, A0)
    one = f.filter(P, V, A0, np.array([True, False]))
    t1 = f.terms(P, V, np.array([True, False]))
    assert np.array_equal(one.A[1], A0[1]) and not one.active[1]
    assert float(t1.n[0] @ one.A[0]) == pytest.approx(t1.beta[0], abs=1e-9)
    assert (one.slack == 0).all() and (both.slack == 0).all()
    assert abs(one.A[0, 1]) > 2 * abs(both.A[0, 1]) > 0     # all of it, and a larger margin (one vehicle brakes)


def test_vertical_offsets_count_as_distance():
    """3-D distances: two vehicles 3 m apart in altitude at the same north/east are not a conflict for
    r_min = 1.5 (2-D they would coincide); stacked 1 m apart and closing vertically, the horizontal
    filter cannot separate them: slack is reported, nothing NaN."""
    f = SafetyFilter(1.5, 4.0, DT)
    P = np.array([[0.0, 0.0, -10.0], [0.0, 0.0, -13.0]])
    A0 = np.array([[0.2, 0.0, 0.0], [0.0, 0.1, 0.0]])
    r = f.filter(P, np.zeros((2, 3)), A0)
    assert np.array_equal(r.A, A0) and not r.any_active and r.min_distance[0] == pytest.approx(3.0)
    P2 = np.array([[0.0, 0.0, -10.0], [0.0, 0.0, -11.0]])
    V2 = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]])           # closing vertically
    r = f.filter(P2, V2, A0)
    assert np.isfinite(r.A).all() and (r.slack > 0).all() and np.array_equal(r.A[:, 2], A0[:, 2])


def test_degenerate_inputs_never_give_nan():
    f = SafetyFilter(1.0, 4.0, DT, 0.2)
    P = np.array([[0.0, 0.0], [0.0, 0.0], [np.nan, 1.0], [5.0, 5.0]])   # two coincident, one unknown
    V = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [np.inf, 0.0]])
    A0 = np.array([[np.nan, 1.0], [0.0, 0.0], [1.0, 1.0], [0.0, 0.0]])
    r = f.filter(P, V, A0)
    assert np.isfinite(r.A).all() and np.isfinite(r.slack).all()
    assert r.unknown.tolist() == [False, False, True, True]
    assert r.A[0, 0] == pytest.approx(-r.A[1, 0]) and r.A[0, 0] > 0       # pushed apart along a fixed axis (north)
    for K in (0, 1):
        r = f.filter(np.zeros((K, 2)), np.zeros((K, 2)), np.ones((K, 2)))
        assert r.A.shape == (K, 2) and not r.any_active


def test_parameters_are_validated():
    for kw in ({"r_min_m": 0.0}, {"a_max_m_s2": -1.0}, {"dt_s": np.nan}, {"k1": 1.0, "k2": 4.0},
               {"a_unfiltered_m_s2": 4.0}, {"disturbance_m_s2": 2.0, "a_unfiltered_m_s2": 2.0}, {"axes": (0, 1, 2)}):
        args = {"r_min_m": 1.0, "a_max_m_s2": 4.0, "dt_s": DT, **kw}
        with pytest.raises(ValueError):
            SafetyFilter(**args)
    with pytest.raises(ValueError):
        SafetyFilter(1.0, 4.0, DT).filter(np.zeros((2, 2)), np.zeros((2, 3)), np.zeros((2, 2)))


# ----------------------------------------------------------------------------- closed loops (simulate)
def crossing(offset=0.2, t_cross=10.0, speed=2.0, r_min=1.0, horizon=30.0):
    """Two slots of one group on parallel lines 2 offset apart, crossing at t_cross at 2 speed m/s closing."""
    def f(name, s, n):
        return {"name": name, "position": [f"{n}", f"{s * speed}*(t - {t_cross})"], "x0": [n, -s * speed * t_cross, 0, s * speed]}
    return mission_from_dict({
        "name": "crossing", "dynamics": {"preset": "uav", "beta1": 0, "beta2": 0, "axes": ["north", "east"]},
        "r_min": r_min, "horizon": horizon,
        "groups": [{"name": "G1", "leader": {"name": "L1", "x0": [0, 0, 0, 0]},
                    "followers": [f("F1", 1, offset), f("F2", -1, -offset)]}],
        "topology": {"edges": [{"from": "F1", "to": "F2"}, {"from": "F2", "to": "F1"}],
                     "pins": [{"leader": "L1", "follower": "F1"}]}})


def ring(n=4, radius=2.0, rate=0.4, r_min=1.0, R=25.0):
    """One group of n followers on a rotating polygon (slots 2 radius sin(pi / n) apart)."""
    names = [f"F{q + 1}" for q in range(n)]
    fol = [{"name": nm, "x0": [radius * np.cos(2 * np.pi * q / n), radius * np.sin(2 * np.pi * q / n), 0, 0]}
           for q, nm in enumerate(names)]
    return mission_from_dict({
        "name": "ring", "dynamics": {"preset": "uav", "beta1": 0, "beta2": 0, "axes": ["north", "east"]},
        "r_min": r_min, "horizon": 30.0, "design": {"R": [R, R]},
        "groups": [{"name": "G1", "leader": {"name": "L1", "x0": [0, 0, 0, 0]},
                    "formation": {"shape": "polygon", "radius": radius, "rate": rate, "phase": 0.0, "spin_up": 2.0},
                    "followers": fol}],
        "topology": {"edges": [{"from": names[q], "to": names[(q + 1) % n]} for q in range(n)],
                     "pins": [{"leader": "L1", "follower": names[0]}]}})


class Plant:
    """Model (21) with what the sampled loop leaves out, integrated exactly in ``sub`` steps per tick:
    the input applied ``latency_ticks`` late, the acceleration saturated at ``a_sat`` (the vehicle's
    authority), a disturbance ``gust(t, x)`` (m/s^2) and vehicles that ignore their input and fly
    ``free[i](t) -> (p, v)``. Records every vehicle's position at every sub-step."""

    def __init__(self, ms, dt=DT, sub=10, latency_ticks=0, a_sat=4.0, gust=None, free=None):
        self.dt, self.sub, self.L, self.a_sat, self.gust, self.free = dt, sub, latency_ticks, a_sat, gust, free or {}
        self.A = ms.dyn.A
        self.Ad, self.Bd = zoh(ms.dyn.A, ms.dyn.B, dt / sub)
        self.pidx, self.vidx = list(ms.dyn.position_index), list(ms.dyn.velocity_index)
        self.queue, self.P = [], []

    def start(self, x):
        x = x.copy()
        for i, path in self.free.items():
            x[i, self.pidx], x[i, self.vidx] = path(0.0)
        self.P.append(x[:, self.pidx].copy())
        return x

    def __call__(self, k, t, Xk, Uk):
        self.queue.append(Uk.copy())
        Ua = self.queue[max(0, len(self.queue) - 1 - self.L)]
        x, h = Xk.copy(), self.dt / self.sub
        for s in range(self.sub):
            ts = t + s * h
            drift = (x @ self.A.T)[:, self.vidx]
            a = drift + Ua                                              # model (21): B = [0; I]
            if self.a_sat is not None:
                na = np.linalg.norm(a, axis=1, keepdims=True)
                a = a * np.minimum(1.0, self.a_sat / np.maximum(na, 1e-300))
            if self.gust is not None:
                a = a + self.gust(ts, x)
            x = x @ self.Ad.T + (a - drift) @ self.Bd.T
            for i, path in self.free.items():
                x[i, self.pidx], x[i, self.vidx] = path(ts + h)
            self.P.append(x[:, self.pidx].copy())
        return x

    def min_distance(self) -> float:
        """Smallest distance over every pair of vehicles and every sub-step (m)."""
        P = np.array(self.P)
        i, j = np.triu_indices(P.shape[1], 1)
        return float(np.linalg.norm(P[:, i] - P[:, j], axis=2).min())


def fly(ms, duration, safety=None, controlled=None, **plant_kw):
    plant = Plant(ms, **plant_kw)
    res = simulate(ms, duration, DT, x_init=plant.start(ms.x_init), safety=safety, plant=plant, controlled=controlled)
    return plant.min_distance(), res


def push(mag, t0, t1, i=0, j=1):
    """A gust of mag m/s^2 on vehicle i towards vehicle j during [t0, t1)."""
    def g(t, x):
        w = np.zeros((x.shape[0], 2))
        if t0 <= t < t1:
            d = x[j, :2] - x[i, :2]
            w[i] = mag * d / np.linalg.norm(d)
        return w
    return g


def test_latency_200ms_needs_the_margin():
    """Head-on slots at 4 m/s closing, the input applied 4 ticks (200 ms) late at 20 Hz. Without the
    filter: 0 m. A filter told latency 0 oscillates on the delay and breaches (0.96 m measured); told
    0.2 s it keeps r_min (1.51 m; head-on it then holds the pair apart: a deadlock, see README)."""
    ms = crossing(offset=0.0)
    d_none, _ = fly(ms, 20.0, latency_ticks=4)
    d_blind, _ = fly(ms, 20.0, mission_filter(ms, DT, 0.0), latency_ticks=4)
    d_ok, res = fly(ms, 20.0, mission_filter(ms, DT, 0.2), latency_ticks=4)
    assert d_none < 0.05 * ms.r_min
    assert d_blind < ms.r_min
    assert d_ok >= ms.r_min
    assert res.safety.active.any() and summarize(ms, res)["safety_filter"]["ticks_active"] > 0


def test_saturation_small_a_max():
    """Offset slots crossing at 4 m/s closing with the vehicles' authority 0.5 m/s^2 (plant and filter):
    the braking margin starts early enough; without the filter they pass 0.4 m apart."""
    ms = crossing()
    d_none, _ = fly(ms, 20.0, a_sat=0.5)
    d_ok, res = fly(ms, 20.0, mission_filter(ms, DT, a_max_m_s2=0.5), a_sat=0.5)
    assert d_none == pytest.approx(0.4, abs=1e-6) and d_none < ms.r_min
    assert d_ok >= ms.r_min
    assert np.linalg.norm(res.safety.U_nominal, axis=2).max() > 0.5 >= np.linalg.norm(res.U, axis=2).max() - 1e-9


def test_gust_pushes_a_vehicle_into_its_neighbour():
    """A tight ring (slots 2.83 m apart, r_min 1.8) flown with gentle gains (R = 400 I), a 3 m/s^2 gust
    on F1 towards F2 for 3 s: the protocol alone lets them within 1.66 m; the filter, told to reject
    1 m/s^2 per vehicle, keeps 2.05 m (without a disturbance bound it only softens the breach)."""
    ms = ring(r_min=1.8, R=400.0)
    gust = push(3.0, 8.0, 11.0)
    d_none, _ = fly(ms, 20.0, gust=gust)
    d_ok, res = fly(ms, 20.0, mission_filter(ms, DT, disturbance_m_s2=1.0), gust=gust)
    assert d_none < ms.r_min
    assert d_ok >= ms.r_min
    assert res.safety.active.any()


@pytest.mark.slow
def test_vehicle_that_ignores_setpoints():
    """F3's autopilot ignores setpoints and flies a straight line across the ring at 1 m/s (controlled
    False: it gets no share, the others take all of theirs against it): without the filter two
    followers come 0.31 m apart; with it every pair keeps r_min."""
    ms = ring()

    def line(t):
        return np.array([-6.0 + t, 0.3]), np.array([1.0, 0.0])

    ctrl = np.array([True, True, False, True])
    d_none, _ = fly(ms, 25.0, controlled=ctrl, free={2: line})
    d_ok, res = fly(ms, 25.0, mission_filter(ms, DT), controlled=ctrl, free={2: line})
    assert d_none < ms.r_min
    assert d_ok >= ms.r_min
    assert not res.safety.active[:, 2].any()                      # the free vehicle is never filtered


@pytest.mark.slow
def test_crossing_slots_mission():
    """missions/crossing-slots.yaml (refused by check), simulated through the Python API at 20 Hz: the
    slots pass through each other at 500.25 s; without the filter the followers come 1e-13 m apart;
    with it they never come within r_min (head-on they stop and hold each other off: the formation
    does not recover, a deadlock this filter does not resolve)."""
    ms = load_mission(ROOT / "missions" / "crossing-slots.yaml")
    res0 = simulate(ms, 505.0, DT)
    res1 = simulate(ms, 505.0, DT, safety=mission_filter(ms, DT))
    d = []
    for res in (res0, res1):
        _, X = intersample(ms, res, 8)
        d.append(float(np.linalg.norm(X[:, 0, :2] - X[:, 1, :2], axis=1).min()))
    assert d[0] < 1e-6
    assert d[1] >= ms.r_min
    s = summarize(ms, res1)
    assert not s["collision"] and s["safety_filter"]["ticks_active"] > 0
    assert s["min_distance"]["groups"]["G1"]["value"] >= ms.r_min
    rec = record(ms, res1, 10)
    assert rec["filter_active"].shape == (len(rec["t"]), 2) and rec["filter_active"].any()


def test_real_leader_is_avoided_and_not_filtered():
    """A real leader (a vehicle flying x_0k(t), here at rest at the origin) sits on a follower's
    path: simulate passes it to the filter as an unfiltered vehicle, so the follower goes around it
    (every distance between ticks >= r_min) where without the filter it flies through it."""
    data = {"name": "leader-in-the-way", "dynamics": {"preset": "uav", "beta1": 0, "beta2": 0, "axes": ["north", "east"]},
            "r_min": 1.0, "horizon": 20.0,
            "groups": [{"name": "G1", "leader": {"name": "L1", "x0": [0, 0, 0, 0], "vehicle": {"sysid": 11}},
                        "followers": [{"name": "F1", "position": ["0.1", "1.5*(t - 8)"], "x0": [0.1, -12, 0, 1.5]}]}],
            "topology": {"edges": [], "pins": [{"leader": "L1", "follower": "F1"}]}}
    ms = mission_from_dict(data)
    d = []
    for flt in (None, mission_filter(ms, DT)):
        res = simulate(ms, 16.0, DT, safety=flt)
        _, X = intersample(ms, res, 8)
        d.append(float(np.linalg.norm(X[:, 0, :2] - res.XL[0, 0, :2], axis=1).min()))
    assert d[0] < 0.2
    assert d[1] >= ms.r_min


def test_summary_without_filter_says_so():
    ms = crossing()
    res = simulate(ms, 1.0, DT)
    s = summarize(ms, res)
    assert s["safety_filter"] == {"enabled": False}
    assert "filter_active" not in record(ms, res)


def test_mission_filter_refuses_non_uav_models():
    ms = load_mission(ROOT / "missions" / "paper-3d-corrected.yaml")
    with pytest.raises(ValueError, match="uav"):
        mission_filter(ms, DT)


@pytest.mark.e2e
def test_cli_filter_option(tmp_path):
    """tvgf simulate --filter on a crossing mission: exit 0, no collision, the interventions in
    summary.json and the marks on distances.png; --no-filter (the default) collides, exit 1."""
    mission = tmp_path / "cross.yaml"
    mission.write_text(
        "name: cross\ndynamics: {preset: uav, beta1: 0.0, beta2: 0.0, axes: [north, east]}\nr_min: 1.0\nhorizon: 20\n"
        "groups:\n  - name: G1\n    leader: {name: L1, x0: [0, 0, 0, 0]}\n    followers:\n"
        "      - {name: F1, position: [\"0.2\", \"2*(t - 10)\"], x0: [0.2, -20, 0, 2]}\n"
        "      - {name: F2, position: [\"-0.2\", \"-2*(t - 10)\"], x0: [-0.2, 20, 0, -2]}\n"
        "topology:\n  edges: [{from: F1, to: F2}, {from: F2, to: F1}]\n  pins: [{leader: L1, follower: F1}]\n")
    run = lambda *a: subprocess.run([sys.executable, "-m", "gcs.cli", "simulate", str(mission), "--dt", "0.05",
                                     "--duration", "14", "--quiet", "--json", *a], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    p = run("--filter", "--out", str(tmp_path / "f"))
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    sf = s["safety_filter"]
    assert sf["enabled"] and sf["ticks_active"] > 0 and sf["max_correction_m_s2"] > 0 and not s["collision"]
    assert (tmp_path / "f" / "distances.png").exists()
    with np.load(tmp_path / "f" / "timeseries.npz") as d:
        assert d["filter_active"].any()
    p = run("--no-filter", "--out", str(tmp_path / "n"))
    assert p.returncode == 1 and json.loads(p.stdout)["safety_filter"] == {"enabled": False}
    p = run("--filter", "--runs", "3")
    assert p.returncode == 2 and "--filter" in p.stderr
