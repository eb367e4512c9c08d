"""tvgf simulate: the sampled-data closed loop of protocol (6), its summary and its files."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from gcs.core.design import design
from gcs.mission.loader import load_mission
from gcs.core.protocol import controllers_for, protocol_vectorised
from gcs.cli.simulate import format_summary
from gcs.core.sampled import sampled_closed_loop_radius, zoh
from gcs.simulation.loop import continuous_reference, intersample, intra_pairs, pair_distances, simulate
from gcs.simulation.summary import summarize

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "missions"


@pytest.fixture(scope="module")
def corrected():
    ms = load_mission(MISSIONS / "paper-3d-corrected.yaml")
    return ms, design(ms.dyn.A, ms.dyn.B, ms.top, ms.Q, ms.R)


@pytest.fixture(scope="module")
def printed():
    ms = load_mission(MISSIONS / "paper-3d.yaml")
    return ms, design(ms.dyn.A, ms.dyn.B, ms.top, ms.Q, ms.R)


@pytest.fixture(scope="module")
def corrected_run(corrected):
    ms, des = corrected
    return simulate(ms, 30.0, 0.01, des=des)            # per-agent path, as the CLI


def test_zoh_is_exact_for_a_held_input():
    A = np.array([[0.0, 1.0, -0.15], [0.0, 0.0, 1.5], [0.0, 0.0, 0.0]])
    B = np.array([[0.0], [0.0], [1.0]])
    x0, u, dt = np.array([1.0, -2.0, 0.5]), np.array([3.0]), 0.37
    Ad, Bd = zoh(A, B, dt)
    ref = solve_ivp(lambda t, x: A @ x + B @ u, (0, dt), x0, rtol=1e-12, atol=1e-12, method="DOP853").y[:, -1]
    assert np.allclose(Ad @ x0 + Bd @ u, ref, atol=1e-10)


def test_feasible_mission_error_converges(corrected, corrected_run):
    """(7) holds: the continuous loop's error decays to ~1e-6 in 30 s; the sampled-data loop
    keeps an O(dt) steady error from holding the time-varying r_i over a period (0.030 measured at
    dt = 0.01 with the gentle gains of gamma = lambda_max(D, S), 0.0103 with the old gamma 7.49).
    Tolerance 0.05 state units; the error must also halve with dt."""
    ms, des = corrected
    s = summarize(ms, corrected_run)
    assert s["feasibility_7"]["holds"]
    assert s["final_error_max"] < 0.05
    e0 = np.linalg.norm(corrected_run.errors(ms.top.group_of)[0], axis=1).max()
    assert s["final_error_max"] < e0 / 2
    fine = summarize(ms, simulate(ms, 30.0, 0.005, des=des, path="vectorised"))
    assert fine["final_error_max"] < 0.6 * s["final_error_max"]
    assert fine["continuous_loop_deviation"] < 0.6 * s["continuous_loop_deviation"]
    assert not s["collision"] and all(v == 0.0 for v in s["time_below_rmin"].values())


def test_violated_7_leaves_a_residual_the_report_shows(printed):
    ms, des = printed
    res = simulate(ms, 30.0, 0.01, des=des, path="vectorised")
    s = summarize(ms, res)
    assert not s["feasibility_7"]["holds"] and s["feasibility_7"]["max_residual"] > 1.0
    en = np.linalg.norm(res.errors(ms.top.group_of), axis=2)
    late = en[res.times >= 20.0]
    assert late.max() > 1.0 and s["final_error_max"] > 1.0        # does not converge
    txt = format_summary(s)
    assert "condition (7) FAILS" in txt and "NOT converged" in txt


def _reference_inputs(ms, des, res):
    """u of protocol_vectorised evaluated on the per-agent run's own states, step by step."""
    return np.stack([protocol_vectorised(ms.dyn, ms.top, des.K, res.X[k], res.H[k],
                                         ms.formation.hdot(float(res.times[k])), res.XL[k])
                     for k in range(len(res.times))])


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**31 - 1), spread=st.floats(0.1, 40.0))
def test_per_agent_inputs_equal_vectorised_reference(printed, seed, spread):
    """Relative 1e-12 (u is O(1e3) on paper-3d): the per-agent AgentControllers, fed only their
    neighbours' broadcasts, give protocol_vectorised's inputs on the same states."""
    ms, des = printed
    rng = np.random.default_rng(seed)
    x0 = rng.uniform(-0.5, 0.5, size=ms.x_init.shape) * spread
    res = simulate(ms, 0.3, 0.01, x_init=x0, des=des)
    Uref = _reference_inputs(ms, des, res)
    scale = np.abs(Uref).max()
    assert np.abs(res.U - Uref).max() <= 1e-12 * scale
    vec = simulate(ms, 0.3, 0.01, x_init=x0, des=des, path="vectorised")
    assert np.abs(vec.X - res.X).max() <= 1e-12 * max(1.0, np.abs(res.X).max())


def test_per_agent_equals_reference_on_uav_demo():
    ms = load_mission(MISSIONS / "demo-uav.yaml")
    des = design(ms.dyn.A, ms.dyn.B, ms.top, ms.Q, ms.R)
    res = simulate(ms, 6.0, 0.05, des=des)            # through the 4 s spin-up of h
    Uref = _reference_inputs(ms, des, res)
    assert np.abs(res.U - Uref).max() <= 1e-12 * np.abs(Uref).max()


def test_formation_table_served_to_controllers(corrected):
    """One FormationTable shared by the controllers: exact on the grid, cubic Hermite h and linear
    dh/dt in between (errors within their Taylor bounds), exact formulas outside."""
    from gcs.core.formation import FormationTable
    ms, des = corrected
    dt = 0.01
    table = FormationTable.of(ms.formation, 0.0, dt, 101)
    ctrls = controllers_for(ms.dyn, ms.top, ms.formation, des.K, table=table)
    exact = controllers_for(ms.dyn, ms.top, ms.formation, des.K)
    for c, e in zip(ctrls[:3], exact[:3]):
        for t in table.times[::25]:
            h, hd = e.h(float(t))
            h2, hd2 = c.h(float(t))
            assert np.allclose(h2, h, atol=1e-12, rtol=1e-12) and np.allclose(hd2, hd, atol=1e-12, rtol=1e-12)
        for t in (0.123456, 0.5551, 0.9999):
            h, hd = e.h(t)
            h2, hd2 = c.h(t)
            # |h| <= 16, derivatives of the sinusoids <= 16: dt^4/384 * 16 and dt^2/8 * 16
            assert np.abs(h2 - h).max() <= 16 * dt**4 / 384 * 1.01 and np.abs(hd2 - hd).max() <= 16 * dt**2 / 8 * 1.01
            assert np.abs(h2 - h).max() > 0                 # really interpolated, not exact
        for t in (-0.5, 1.01, 3.0):                          # outside: exact formulas
            h, hd = e.h(t)
            h2, hd2 = c.h(t)
            np.testing.assert_array_equal(h2, h)
            np.testing.assert_array_equal(hd2, hd)
    c0 = ctrls[0]
    c0.use_table(None)
    np.testing.assert_array_equal(c0.h(0.123456)[0], exact[0].h(0.123456)[0])


def test_sampled_loop_converges_to_the_continuous_loop(corrected):
    ms, des = corrected
    devs = []
    for dt in (0.01, 0.005, 0.0025):
        r = simulate(ms, 5.0, dt, des=des, path="vectorised")
        devs.append(np.abs(r.X - continuous_reference(ms, des, r.x_init, r.x0_leaders, r.times)).max())
    assert devs[0] > devs[1] > devs[2]
    assert 1.6 < devs[0] / devs[1] < 2.4 and 1.6 < devs[1] / devs[2] < 2.4     # first order in dt


def test_unstable_period_is_detected(corrected):
    ms, des = corrected
    assert sampled_closed_loop_radius(ms.dyn.A, ms.dyn.B, ms.top.L1, des.K, 0.01) < 1.0
    assert sampled_closed_loop_radius(ms.dyn.A, ms.dyn.B, ms.top.L1, des.K, 0.2) > 1.0


def test_intersample_distances_catch_what_ticks_miss(printed):
    ms, des = printed
    res = simulate(ms, 1.0, 0.01, des=des, path="vectorised")
    tf, Xf = intersample(ms, res, 8)
    assert np.allclose(Xf[::8], res.X)                                   # ticks reproduced
    pairs = intra_pairs(ms.top.group_of)
    D_tick = pair_distances(res.X[..., ms.dist_index], pairs).min()
    D_fine = pair_distances(Xf[..., ms.dist_index], pairs).min()
    assert D_fine <= D_tick
    # a mid-step point equals the exact ODE solution with the held input
    k, j = 3, 5
    x = solve_ivp(lambda t, y: (y.reshape(ms.top.M, -1) @ ms.dyn.A.T + res.U[k] @ ms.dyn.B.T).ravel(),
                  (0, j * 0.01 / 8), res.X[k].ravel(), rtol=1e-12, atol=1e-12, method="DOP853").y[:, -1]
    assert np.allclose(Xf[8 * k + j].ravel(), x, atol=1e-8)


def test_summary_fields(corrected, corrected_run):
    ms, _ = corrected
    s = summarize(ms, corrected_run)
    for key in ("final_error_max", "min_distance", "time_below_rmin", "control_effort", "duration"):
        assert key in s
    assert s["duration"] == pytest.approx(30.0)
    assert set(s["min_distance"]["groups"]) == {"G1", "G2", "G3"}
    assert s["min_distance"]["between_groups"]["value"] > 30.0
    # effort is the exact integral of ||u||^2 under the hold
    U = corrected_run.U[:-1]
    assert s["control_effort"] == pytest.approx(float((U ** 2).sum() * 0.01), rel=1e-12)
    json.dumps(s)


def test_stability_radius_equals_dense_spectrum(corrected):
    ms, des = corrected
    M = ms.top.M
    for dt in (0.01, 0.05):
        Ad, Bd = zoh(ms.dyn.A, ms.dyn.B, dt)
        dense = np.abs(np.linalg.eigvals(np.kron(np.eye(M), Ad) + np.kron(ms.top.L1, Bd @ des.K))).max()
        assert sampled_closed_loop_radius(ms.dyn.A, ms.dyn.B, ms.top.L1, des.K, dt) == pytest.approx(dense, rel=1e-9)


def test_record_keeps_the_closest_pairs_when_capped(corrected, corrected_run):
    from gcs.simulation.summary import record
    ms, _ = corrected
    full = record(ms, corrected_run, 10)
    capped = record(ms, corrected_run, 10, max_pairs=3)          # one pair per group
    assert len(full["pairs"]) == 3 + 3 + 6 and len(capped["pairs"]) == 3
    for k in range(ms.top.N):
        sel = [p for p in range(len(full["pairs"])) if ms.top.group_of[full["pairs"][p, 0]] == k]
        q = [p for p in range(3) if ms.top.group_of[capped["pairs"][p, 0]] == k]
        assert len(q) == 1 and capped["dist"][:, q[0]].min() == pytest.approx(full["dist"][:, sel].min())


def test_leader_states_doubling_equals_expm():
    import scipy.linalg as sla
    from gcs.core.dynamics import leader_states
    for path in ("paper-3d-corrected.yaml", "demo-uav.yaml"):
        ms = load_mission(MISSIONS / path)
        x0 = ms.x0_leaders + np.random.default_rng(1).normal(size=ms.x0_leaders.shape)
        for count, t0 in ((1, 0.0), (2, 0.0), (3, 0.0), (1000, 0.0), (1025, 0.0), (700, -1.0)):
            ts = t0 + np.arange(count) * 0.01
            a = leader_states(ms.dyn.A, x0, ts)
            for q in range(0, count, max(1, count // 17)):
                np.testing.assert_allclose(a[q], x0 @ sla.expm(ms.dyn.A * ts[q]).T, rtol=1e-11, atol=1e-11)


def test_summary_certifies_a_crossing_between_ticks():
    """The crossing-slots mission flown at 10 Hz: at every tick the two followers are >= 0.2 m apart, in
    between they pass through each other; the summary's minimum is the certified one (and flags it)."""
    ms = load_mission(MISSIONS / "crossing-slots.yaml")
    des = design(ms.dyn.A, ms.dyn.B, ms.top, ms.Q, ms.R)
    res = simulate(ms, 502.0, 0.1, des=des, path="vectorised")
    P = res.X[..., ms.dist_index]
    assert np.linalg.norm(P[:, 0] - P[:, 1], axis=1).min() >= 0.1999
    s = summarize(ms, res, continuous_check=False)
    g = s["min_distance"]["groups"]["G1"]
    assert g["value"] <= 1e-3 and g["value"] <= g["upper"] and abs(g["t"] - 500.25) < 0.01
    assert s["collision"]
