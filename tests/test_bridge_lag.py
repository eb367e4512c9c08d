"""The in-flight lag estimate of position setpoints (gcs.bridge.lag) and the adaptive lead of the
reference loop (gcs.bridge.formation_loop, ``adaptive_lead``)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from gcs.bridge.lag import LagEstimator

ROOT = Path(__file__).resolve().parents[1]
DT = 0.05


def circle(t, radius=4.0, rate=0.4, phase=0.0):
    """(len(t), 2) north/east on a circle (m), t in s."""
    a = rate * np.asarray(t) + phase
    return np.stack([radius * np.cos(a), radius * np.sin(a)], axis=-1)


def fly_delayed(est: LagEstimator, delays_s, seconds: float, noise_m: float = 0.0, seed: int = 0, **kw):
    """Followers that are where their setpoint was delays_s ago (plus white noise): returns the estimator."""
    rng = np.random.default_rng(seed)
    M = len(delays_s)
    for k in range(int(seconds / DT)):
        t = k * DT
        sent = np.stack([circle(t, phase=i, **kw) for i in range(M)])
        seen = np.stack([circle(t - d, phase=i, **kw) for i, d in enumerate(delays_s)])
        est.observe(sent, seen + rng.normal(0.0, noise_m, seen.shape))
    return est


def test_a_pure_delay_is_found_from_any_prior():
    """Hand-checked: vehicles 0.15, 0.3 and 0.55 s behind a 4 m circle at 0.4 rad/s; from a prior of
    0.3 s the leads converge to the delays (the parabola refines below one 50 ms tick)."""
    est = fly_delayed(LagEstimator(3, DT, 0.3), [0.15, 0.3, 0.55], 40.0)
    np.testing.assert_allclose(est.lead_s, [0.15, 0.3, 0.55], atol=0.01)
    np.testing.assert_allclose(est.estimate_s, [0.15, 0.3, 0.55], atol=0.01)
    assert (est.updates > 20).all()
    s = est.summary()
    assert s["lead_s"] == pytest.approx([0.15, 0.3, 0.55], abs=0.01) and s["window_s"] == pytest.approx(8.0)


def test_no_estimate_from_a_hover_a_gap_or_a_delay_outside_the_range():
    est = LagEstimator(2, DT, 0.3)
    for _ in range(400):                                   # a hover: every shift fits equally
        p = np.array([[1.0, 2.0], [3.0, 4.0]])
        est.observe(p, p + 0.01)
    assert (est.updates == 0).all() and (est.lead_s == 0.3).all()
    # a delay of 1.5 s: the best shift is at the edge of 0..1 s: kept at the prior
    est = fly_delayed(LagEstimator(1, DT, 0.3), [1.5], 30.0)
    assert est.updates[0] == 0 and est.lead_s[0] == 0.3
    # one follower without measurements: it keeps its lead, the other is estimated
    est = LagEstimator(2, DT, 0.3)
    for k in range(600):
        t = k * DT
        sent = np.stack([circle(t), circle(t, phase=1.0)])
        seen = np.stack([circle(t - 0.5), np.full(2, np.nan)])
        est.observe(sent, seen)
    assert est.lead_s[0] == pytest.approx(0.5, abs=0.01) and est.updates[1] == 0 and est.lead_s[1] == 0.3
    # a sample the safety filter replaced is not a sample: no estimate from a window that holds it
    est = LagEstimator(1, DT, 0.3, every_s=DT)
    fly_delayed(est, [0.5], 10.0)
    n0 = est.updates[0]
    est.forget_last([0])
    fly_delayed(est, [0.5], 1.0)
    assert est.updates[0] == n0
    with pytest.raises(ValueError):
        LagEstimator(1, DT, 2.0)


@settings(max_examples=30, deadline=None, derandomize=True)
@given(delay=st.floats(0.1, 0.9), radius=st.floats(2.0, 10.0), rate=st.floats(0.2, 0.8),
       noise=st.floats(0.0, 0.1), prior=st.floats(0.0, 1.0))
def test_property_the_estimate_is_the_delay_under_noise(delay, radius, rate, noise, prior):
    """Random circles, delays and white position noise (up to 0.1 m): within 30 ms of the delay."""
    est = fly_delayed(LagEstimator(1, DT, prior), [delay], 40.0, noise_m=noise, radius=radius, rate=rate)
    assert abs(est.lead_s[0] - delay) < 0.03, (est.lead_s, est.estimate_s)


def _flight(adaptive: bool, delay_s: float, seconds: float = 30.0):
    """sitl-px4's 6 followers on a plant that is exactly where its pva setpoint was delay_s ago (its
    velocity too), flown by FormationLoop: returns (loop, the mean error over the last 10 s, m)."""
    from gcs.bridge.formation_loop import FormationLoop
    from gcs.mission.loader import load_mission
    from gcs.mavlink.modes import PX4_SIH
    from gcs.preflight.check import run_check
    ms = load_mission(ROOT / "missions" / "sitl-px4.yaml")
    K = run_check(ms).design.K
    M, N, n = ms.top.M, ms.top.N, ms.dyn.n
    loop = FormationLoop(ms, K, ms.x0_leaders, rate_hz=1 / DT, duration_s=seconds, stale_after_s=1.0,
                         altitude_m=10.0, setpoint="pva", max_velocity_m_s=5.0, max_acceleration_m_s2=4.0,
                         loop="reference", response=PX4_SIH, adaptive_lead=adaptive)
    lag = int(round(delay_s / DT))
    X0 = ms.x_init.copy()
    P0 = np.zeros((M, 3))
    P0[:, :2], P0[:, 2] = X0[:, :2], -10.0
    sent_p, sent_v = [P0.copy()] * (lag + 1), [np.zeros((M, 3))] * (lag + 1)
    errs = []
    for k in range(int(seconds / DT)):
        t = k * DT
        P, V = sent_p[-lag], sent_v[-lag]           # what was sent lag ticks ago (lag >= 1)
        X = loop.states_from(P, V)
        res = loop.step(t, X, np.full(M, t), np.zeros(N, bool), np.full((N, n), np.nan), np.full(N, np.nan),
                        np.ones(M, bool), P, V, np.full(M, 1.8))
        p_ref, v_ref, _ = res.ref
        sent_p.append(np.where(res.flown[:, None], p_ref, P))
        sent_v.append(np.where(res.flown[:, None], v_ref, V))
        errs.append(res.err_m)
    E = np.array(errs)
    return loop, float(np.mean(E[-int(10 / DT):]))


@pytest.mark.slow
def test_the_adaptive_lead_removes_the_error_a_wrong_fixed_lead_leaves():
    """A plant 0.55 s behind its setpoints (what PX4 SIH showed on a loaded machine): the shipped
    fixed lead (0.3 s) leaves ~0.2 m of formation error on sitl-px4's polygons (1.6 m/s); the
    adaptive lead finds 0.55 s for every follower and the error falls to the ZOH residue."""
    _, e_fixed = _flight(False, 0.55)
    loop, e_adapt = _flight(True, 0.55)
    np.testing.assert_allclose(loop.lag.lead_s, 0.55, atol=0.02)
    assert e_fixed > 0.2 and e_adapt < 0.3 * e_fixed, (e_fixed, e_adapt)
    with pytest.raises(ValueError):
        from gcs.bridge.formation_loop import FormationLoop
        from gcs.mission.loader import load_mission
        ms = load_mission(ROOT / "missions" / "sitl-px4.yaml")
        FormationLoop(ms, np.zeros((2, 4)), ms.x0_leaders, rate_hz=20, duration_s=5, stale_after_s=1.0,
                      altitude_m=10.0, setpoint="accel", max_velocity_m_s=5.0, max_acceleration_m_s2=4.0,
                      loop="reference", adaptive_lead=True)


def test_the_cli_option_auto_and_its_errors():
    """`--setpoint-lead S|auto`: auto (the default with pva) turns the estimator on (pva only: otherwise a
    one-line InputError);
    seconds outside [0, 1] or not a number are refused by the parser (exit 2)."""
    import argparse
    from gcs.cli import fly as cli_fly
    from gcs.errors import InputError
    from gcs.mission.loader import load_mission
    ms = load_mission(ROOT / "missions" / "sitl-px4.yaml")
    p = cli_fly.add_arguments(argparse.ArgumentParser())
    base = [str(ms.path), "--port-base", "24540"] if "--port-base" in p.format_help() else [str(ms.path)]
    opt = cli_fly.options_from_args(p.parse_args(base + ["--setpoint-lead", "auto"]), ms)
    assert opt.adaptive_lead and opt.setpoint_lead_s is None
    opt = cli_fly.options_from_args(p.parse_args(base), ms)            # sitl-px4 flies pva: auto by default
    assert opt.adaptive_lead and opt.setpoint_lead_s is None
    opt = cli_fly.options_from_args(p.parse_args(base + ["--setpoint", "velocity"]), ms)   # fixed otherwise
    assert not opt.adaptive_lead
    opt = cli_fly.options_from_args(p.parse_args(base + ["--setpoint-lead", "0.4"]), ms)
    assert not opt.adaptive_lead and opt.setpoint_lead_s == 0.4
    with pytest.raises(InputError, match="--setpoint-lead auto.*needs --setpoint pva"):
        cli_fly.options_from_args(p.parse_args(base + ["--setpoint-lead", "auto", "--setpoint", "accel"]), ms)
    for bad in ("nan", "-0.1", "1.5", "soon"):
        with pytest.raises(SystemExit) as e:
            p.parse_args(base + ["--setpoint-lead", bad])
        assert e.value.code == 2
