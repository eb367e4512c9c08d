"""The formation loop (gcs.bridge.formation_loop): tabulated h_i is the same protocol (6)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from gcs.mission.loader import load_mission

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "missions" / "demo-uav.yaml"


def test_the_loop_reads_h_from_one_formation_table_and_it_is_the_same_protocol():
    """The loop's controllers read h_i from the core's FormationTable: u equals the exact-formula
    controller's (h within 1e-6 m between grid points)."""
    from gcs.bridge.formation_loop import FormationLoop
    from gcs.core.protocol import Shared, controllers_for
    from gcs.preflight.check import run_check
    ms = load_mission(DEMO)
    K = run_check(ms).design.K
    loop = FormationLoop(ms, K, ms.x0_leaders, rate_hz=20, duration_s=20, stale_after_s=1.0, altitude_m=3.0,
                         setpoint="accel", max_velocity_m_s=5.0, max_acceleration_m_s2=4.0)
    exact = controllers_for(ms.dyn, ms.top, ms.formation, K, 1.0)
    rng = np.random.default_rng(1)
    for c, tc in zip(exact[:4], loop.controllers[:4]):
        assert tc.table is loop.table
        for t in rng.uniform(0, 19, 20):
            h0, hd0 = c.h(t)
            h1, hd1 = tc.h(t)
            assert np.abs(h1 - h0).max() < 1e-6 and np.abs(hd1 - hd0).max() < 1e-4
            x = ms.x_init[c.index] + rng.normal(0, 0.3, 4)
            fol = {j: Shared(rng.normal(0, 1, 4), t - 0.05) for j in range(ms.top.M)}
            lead = {k: Shared(ms.x0_leaders[k], t) for k in range(ms.top.N)}
            u0, u1 = c.control(t, x, fol, lead).u, tc.control(t, x, fol, lead).u
            assert np.abs(u1 - u0).max() < 1e-4


def test_one_tick_equals_the_whole_fleet_reference_and_respects_the_limits():
    """FormationLoop.step with fresh data for every agent gives u = (L1 (x) K)(x - h) + (L2 (x) K) x0 + r
    (gcs.core.protocol.protocol_vectorised), and accel setpoints a = (A x + B u)_v clipped to the limits."""
    from gcs.bridge.formation_loop import FormationLoop
    from gcs.core.protocol import protocol_vectorised
    from gcs.preflight.check import run_check
    ms = load_mission(DEMO)
    K = run_check(ms).design.K
    loop = FormationLoop(ms, K, ms.x0_leaders, rate_hz=20, duration_s=10, stale_after_s=1.0, altitude_m=3.0,
                         setpoint="accel", max_velocity_m_s=5.0, max_acceleration_m_s2=4.0)
    M, N, n = ms.top.M, ms.top.N, ms.dyn.n
    rng = np.random.default_rng(7)
    for t in (0.0, 1.37, 6.0):
        H, Hd = ms.formation.h(t), ms.formation.hdot(t)
        XL = loop.leader_ref(t)
        X = XL[ms.top.group_of] + H + rng.normal(0, 0.5, (M, n))
        stamps = np.full(M, t)
        P = np.zeros((M, 3))
        P[:, :2] = X[:, list(ms.dyn.position_index)]
        P[:, 2] = -3.0
        Vv = np.zeros((M, 3))
        Vv[:, :2] = X[:, list(ms.dyn.velocity_index)]
        res = loop.step(t, X, stamps, np.zeros(N, bool), np.full((N, n), np.nan), np.full(N, np.nan),
                        np.ones(M, bool), P, Vv, np.full(M, 1.8))
        U_ref = protocol_vectorised(ms.dyn, ms.top, K, X, H, Hd, XL)
        np.testing.assert_allclose(res.U, U_ref, atol=1e-5)
        a = (X @ ms.dyn.A.T + U_ref @ ms.dyn.B.T)[:, list(ms.dyn.velocity_index)]
        ok = ~res.clipped
        np.testing.assert_allclose(res.setpoint[ok, :2], a[ok], atol=1e-5)
        assert np.all(np.hypot(res.setpoint[:, 0], res.setpoint[:, 1]) <= 4.0 + 1e-9)
        assert res.flown.all() and not res.leader_stale
        e = X - H - XL[ms.top.group_of]
        np.testing.assert_allclose(res.err_state, np.linalg.norm(e, axis=1), rtol=1e-5)
    # a stale neighbour stamp drops that neighbour; a follower without data gets no setpoint
    stamps = np.full(M, 6.0)
    stamps[3] = np.nan
    res = loop.step(6.0, X, stamps, np.zeros(N, bool), np.full((N, n), np.nan), np.full(N, np.nan),
                    np.ones(M, bool), P, Vv, np.full(M, 1.8))
    assert not res.flown[3] and np.isnan(res.setpoint[3]).all() and res.flown[[0, 1, 2]].all()


def test_expected_acceleration_is_what_the_vehicle_flies_under_each_setpoint():
    """TickResult.accel (the safety filter's nominal): accel setpoints minus the drag they cancel
    (the vehicle realises a_sp - d v); pva: the tracking law a^ + kp (p^ - p) + kv (v^ - v), within
    the acceleration limit, the altitude hold vertically."""
    from gcs.bridge import setpoints as spt
    from gcs.bridge.formation_loop import FormationLoop
    from gcs.mavlink.modes import PX4_SIH
    from gcs.preflight.check import run_check
    ms = load_mission(DEMO)
    K = run_check(ms).design.K
    M, N, n = ms.top.M, ms.top.N, ms.dyn.n
    rng = np.random.default_rng(5)
    P = np.zeros((M, 3))
    P[:, :2] = ms.x_init[:, list(ms.dyn.position_index)] + rng.normal(0, 0.5, (M, 2))
    P[:, 2] = -3.2
    V = np.zeros((M, 3))
    V[:, :2] = rng.normal(0, 1.0, (M, 2))
    for sp in ("accel", "pva"):
        loop = FormationLoop(ms, K, ms.x0_leaders, rate_hz=20, duration_s=10, stale_after_s=1.0, altitude_m=3.0,
                             setpoint=sp, max_velocity_m_s=5.0, max_acceleration_m_s2=4.0, loop="reference",
                             response=PX4_SIH)
        res = loop.step(0.0, loop.states_from(P, V), np.zeros(M), np.zeros(N, bool), np.full((N, n), np.nan),
                        np.full(N, np.nan), np.ones(M, bool), P, V, np.full(M, 1.8))
        assert res.flown.all() and not res.filtered.any()
        if sp == "accel":
            np.testing.assert_allclose(res.accel[:, :2], res.setpoint[:, :2] - 1.0 * V[:, :2])
        else:
            p_r, v_r, a_r = res.ref
            a = a_r + 2.0 * (p_r - P) + 3.0 * (v_r - V)
            np.testing.assert_allclose(res.accel[:, :2], spt.clip_accel(a[:, :2], V[:, :2], 4.0, 5.0)[0])
            assert np.all(np.hypot(res.accel[:, 0], res.accel[:, 1]) <= 4.0 + 1e-9)
        np.testing.assert_allclose(res.accel[:, 2], spt.altitude_accel(-3.0, P[:, 2], V[:, 2]))


def test_pva_feedforward_adds_the_vehicles_drag_along_the_reference_velocity():
    """pva: the acceleration feed-forward is a^ + d v^ horizontally (d the vehicle's drag: PX4 SIH
    1/s, ArduCopter 0), built from the reference's velocity only (never the measured one), the
    vertical axis untouched; the filter's nominal (what the vehicle flies) stays the kinematic a^."""
    from gcs.bridge.formation_loop import FormationLoop
    from gcs.mavlink.modes import ARDUCOPTER_SITL, PX4_SIH
    from gcs.preflight.check import run_check
    ms = load_mission(DEMO)
    K = run_check(ms).design.K
    kw = dict(rate_hz=20, duration_s=10, stale_after_s=1.0, altitude_m=3.0, setpoint="pva", max_velocity_m_s=5.0,
              max_acceleration_m_s2=4.0, loop="reference")
    px4 = FormationLoop(ms, K, ms.x0_leaders, response=PX4_SIH, **kw)
    ap = FormationLoop(ms, K, ms.x0_leaders, response=ARDUCOPTER_SITL, **kw)
    acc, vel = np.array([0.3, -0.2, 0.1]), np.array([1.6, -0.5, 0.4])
    np.testing.assert_allclose(px4.pva_feedforward(acc, vel), [0.3 + 1.6, -0.2 - 0.5, 0.1])
    np.testing.assert_allclose(ap.pva_feedforward(acc, vel), acc)
    A, Vr = np.random.default_rng(2).normal(size=(2, 5, 3))
    ff = px4.pva_feedforward(A, Vr)
    np.testing.assert_allclose(ff[:, :2], A[:, :2] + Vr[:, :2])
    np.testing.assert_allclose(ff[:, 2], A[:, 2])
    assert ff is not A and np.isfinite(ff).all()


def test_pva_lead_is_the_one_measured_with_the_drag_fed_forward():
    """PX4 SIH's pva lead is 0 s while the drag is fed forward (its best tracking shift then), the
    0.3 s measured without it when the drag is 0 (--vehicle-drag 0); accel keeps its own 0.2 s."""
    import dataclasses
    from gcs.bridge.formation_loop import FormationLoop
    from gcs.mavlink.modes import PX4_SIH
    from gcs.preflight.check import run_check
    ms = load_mission(DEMO)
    K = run_check(ms).design.K
    kw = dict(rate_hz=20, duration_s=10, stale_after_s=1.0, altitude_m=3.0, max_velocity_m_s=5.0,
              max_acceleration_m_s2=4.0, loop="reference")
    assert FormationLoop(ms, K, ms.x0_leaders, setpoint="pva", response=PX4_SIH, **kw).lead_s == 0.0
    nodrag = dataclasses.replace(PX4_SIH, drag_per_s=0.0)
    assert FormationLoop(ms, K, ms.x0_leaders, setpoint="pva", response=nodrag, **kw).lead_s == 0.3
    assert FormationLoop(ms, K, ms.x0_leaders, setpoint="accel", response=PX4_SIH, **kw).lead_s == 0.2


def _perfect_tracking(ms, K, periods_s):
    """Step the reference loop (pva) of demo-uav at formation times spaced by ``periods_s``, every
    vehicle exactly on its reference (the measured state = x^_i at the tick); the tracking errors (m)."""
    from gcs.bridge.formation_loop import FormationLoop
    M, N, n = ms.top.M, ms.top.N, ms.dyn.n
    loop = FormationLoop(ms, K, ms.x0_leaders, rate_hz=20, duration_s=30, stale_after_s=5.0, altitude_m=3.0,
                         setpoint="pva", loop="reference", max_velocity_m_s=5.0, max_acceleration_m_s2=4.0)
    X = loop.leader_ref(0.0)[ms.top.group_of] + ms.formation.h(0.0)
    pi, vi = list(ms.dyn.position_index), list(ms.dyn.velocity_index)
    t, errs = 0.0, []
    for dt in periods_s:
        loop.advance_to(t)
        Xf = X if loop.Xref is None else loop.Xref.copy()
        P = np.zeros((M, 3))
        P[:, :2], P[:, 2] = Xf[:, pi], -3.0
        V = np.zeros((M, 3))
        V[:, :2] = Xf[:, vi]
        res = loop.step(t, Xf, np.full(M, t), np.zeros(N, bool), np.full((N, n), np.nan), np.full(N, np.nan),
                        np.ones(M, bool), P, V, np.full(M, 1.8))
        errs.append(np.nanmax(res.err_m))
        t += dt
    assert loop.anchored.sum() == 0 and loop.long_steps == 0
    return np.array(errs)


def test_the_reference_is_integrated_over_the_time_that_elapsed_not_the_nominal_period():
    """A tick that stretches (an overloaded ground station: 75-188 ms periods at 50 ms in the 200-vehicle
    shard benchmark) must not slow the references against the formation clock h_i(t), x_0k(t) run on.
    With the nominal period integrated per tick, demo-uav's references lagged their slots by 2.1 m
    (periods x1.5), 3.0 m (x2) and 4.0 m (x3) with perfect tracking; integrated over the real time
    they stay within the sampled loop's own error (0.018 m at the nominal period, 0.056 m at x3)."""
    from gcs.preflight.check import run_check
    ms = load_mission(DEMO)
    K = run_check(ms).design.K
    nominal = _perfect_tracking(ms, K, np.full(400, 0.05))          # 20 s
    assert nominal[-200:].max() < 0.03
    for rho in (1.5, 3.0):
        e = _perfect_tracking(ms, K, np.full(int(20 / (0.05 * rho)), 0.05 * rho))
        assert e[-int(10 / (0.05 * rho)):].max() < 0.1, (rho, e.max())
    jitter = np.random.default_rng(5).uniform(0.03, 0.12, 300)      # periods 30-120 ms, mean 75 ms
    e = _perfect_tracking(ms, K, jitter)
    assert e[-130:].max() < 0.1
