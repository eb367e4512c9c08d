"""The runtime safety filter in `tvgf fly` (gcs.bridge.ticker.SafetyStage, FormationLoop.apply_filter).

Fast tests drive the bridge's own SafetyStage and FormationLoop with a stub flight and a
point-mass plant (no sockets); the e2e tests fly a crossing-slots mission against the built-in
fleet with and without the filter.

The shipped missions/crossing-slots.yaml crosses at t = 500.25 s, its slots 1,000 m from the
origin at t = 0 (beyond the 200 m geofence, and a 1,000 m entry): :func:`crossing_mission` writes
the same mission with the crossing moved to t = 6 s (slots 12 m either side of the leader at
t = 0, closing at 4 m/s). `tvgf check` refuses it the same way (A2 etc.), so it is flown with --force.
"""
from __future__ import annotations

import argparse
import math
import types
from pathlib import Path

import numpy as np
import pytest
import yaml

from gcs.bridge.formation_loop import FormationLoop
from gcs.bridge.options import FlyOptions, LoopKind
from gcs.bridge.ticker import SafetyStage, filter_latency_s
from gcs.bridge.vehicle import SetpointKind
from gcs.mavlink.modes import ARDUCOPTER_SITL, PX4_SIH
from gcs.mission.loader import load_mission

ROOT = Path(__file__).resolve().parents[1]
CROSSING = ROOT / "missions" / "crossing-slots.yaml"
DEMO = ROOT / "missions" / "demo-uav.yaml"
ALT = 3.0


def crossing_mission(folder: Path, t_cross: float = 6.0, duration: float = 12.0) -> str:
    """missions/crossing-slots.yaml with its slots crossing at t_cross (s) instead of 500.25 s."""
    d = yaml.safe_load(CROSSING.read_text())
    f1, f2 = d["groups"][0]["followers"]
    f1["position"], f1["x0"] = ["0", f"2*(t - {t_cross:g})"], [0, -2 * t_cross, 0, 2]
    f2["position"], f2["x0"] = ["0", f"-2*(t - {t_cross:g})"], [0, 2 * t_cross, 0, -2]
    d["name"], d["horizon"] = "crossing-slots-short", 2 * duration
    d["flight"] = {"duration": duration}
    path = Path(folder) / "crossing-short.yaml"
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    return str(path)


# ----------------------------------------------------------------------------- stub flight
class _Vehicle:
    def __init__(self, name):
        self.name = name
        self.setpoint_kind = SetpointKind.FORMATION


class _Flight:
    """What SafetyStage and filter_latency_s read of a Flight."""

    def __init__(self, ms, loop_, opt, response=PX4_SIH):
        self.ms, self.opt, self.formation_loop = ms, opt, loop_
        self.vehicles = [_Vehicle(n) for n in ms.top.follower_names]
        self.followers = dict(enumerate(self.vehicles))
        self.leaders = {}
        self.events = []
        self.forced = []
        self._response = response

    def event(self, kind, text, v=None, **extra):
        self.events.append((kind, text, v.name if v else None))

    def response(self):
        return self._response


def _options(**kw):
    return FlyOptions(urls={}, out_dir="/nonexistent", loop=kw.pop("loop", "reference"),
                      setpoint=kw.pop("setpoint", "pva"), **kw)


def _design(ms):
    from gcs.preflight.check import run_check
    return run_check(ms).design.K


def _fly_crossing(path, filter_on: bool, setpoint="pva", loop="reference", steps=240, delay_ticks=0, held=(),
                  ignores=(), **kw):
    """Fly the crossing mission on a point-mass plant at 20 Hz: each vehicle realises the
    acceleration the bridge expects of it (TickResult.accel: the autopilot's position loop around
    its pva reference), or the filter's acceleration when its setpoint is the filter's,
    ``delay_ticks`` ticks late; followers in ``held`` hold (hover where they are, not controlled);
    followers in ``ignores`` fly on at their slot's velocity of t = 0 whatever they are sent (the
    bridge does not know: it counts them as controlled).
    Returns (the smallest distance (m), the stage, the loop, the stub flight)."""
    ms = load_mission(path)
    opt = _options(loop=loop, setpoint=setpoint, safety_filter=filter_on, altitude_m=ALT, **kw)
    resp = PX4_SIH if loop == "reference" else None
    lp = FormationLoop(ms, _design(ms), ms.x0_leaders, rate_hz=opt.rate_hz, duration_s=steps * opt.period_s,
                       stale_after_s=1.0, altitude_m=ALT, setpoint=setpoint, max_velocity_m_s=5.0,
                       max_acceleration_m_s2=4.0, loop=loop, response=resp)
    f = _Flight(ms, lp, opt)
    stage = SafetyStage.for_flight(f)
    M, N, n = ms.top.M, ms.top.N, ms.dyn.n
    P = np.zeros((M, 3))
    P[:, :2] = ms.x_init[:, list(ms.dyn.position_index)]
    P[:, 2] = -ALT
    V = np.zeros((M, 3))                    # hovering at the slots of t = 0
    dt = opt.period_s
    rows = np.arange(M)
    kv = np.full(M, 1.8)
    dmin = math.inf
    for i in held:
        f.followers[i].setpoint_kind = SetpointKind.HOLD
    for i in ignores:
        V[i, :2] = ms.x_init[i, list(ms.dyn.velocity_index)]
    queue = [np.zeros((M, 3))] * delay_ticks
    for k in range(steps):
        t = k * dt
        X = lp.states_from(P, V)
        res = lp.step(t, X, np.full(M, t), np.zeros(N, bool), np.full((N, n), np.nan), np.full(N, np.nan),
                      np.ones(M, bool), P, V, kv)
        if stage is not None:
            stage.tick(t, P, V, np.ones(M, bool), res, rows, kv)
        flown = res.setpoint if not (loop == "measured" and setpoint == "velocity") else kv[:, None] * (res.setpoint - V)
        a = np.where(res.filtered[:, None], flown, res.accel)
        a[list(held) + list(ignores)] = 0.0
        queue.append(a)
        a = queue.pop(0)
        P, V = P + V * dt + 0.5 * a * dt * dt, V + a * dt
        dmin = min(dmin, float(np.linalg.norm(P[0] - P[1])))
    return dmin, stage, lp, f


# ----------------------------------------------------------------------------- fast tests
def test_crossing_slots_keep_r_min_with_the_filter_and_cross_without(tmp_path):
    """The bridge's own stage and loop, pva on the reference loop (PX4's default): with the filter
    the pair stays r_min apart, and the filter flew them; without it the slots carry them through
    each other."""
    path = crossing_mission(tmp_path)
    r_min = load_mission(path).r_min
    d_on, st, lp, f = _fly_crossing(path, True)
    d_off, none, _, f_off = _fly_crossing(path, False)
    assert none is None and any(k == "override" and "--no-filter" in t for k, t, _ in f_off.events)
    assert f_off.forced == ["safety filter off"] and f.forced == []
    assert d_off < r_min
    assert d_on >= r_min
    s = st.summary()
    assert s["ticks"] == 240 and s["ticks_active"] > 10 and s["max_correction_m_s2"] > 0.5
    assert set(s["reanchored"]) == {"F1", "F2"} and lp.filter_anchored.min() > 0
    assert s["filter_time_s"]["p50"] is not None
    firsts = [t for k, t, v in f.events if k == "info" and "first active" in t]
    assert len([t for t in firsts if "pair" in t]) == 1 and len(firsts) == 3     # F1, F2 and the pair F1-F2


def test_crossing_slots_measured_accel_loop_keeps_r_min(tmp_path):
    """The mission's own loop (measured, accel setpoints): the filter's A is the setpoint."""
    path = crossing_mission(tmp_path)
    d_on, st, _, _ = _fly_crossing(path, True, setpoint="accel", loop="measured")
    d_off, _, _, _ = _fly_crossing(path, False, setpoint="accel", loop="measured")
    assert d_off < 0.5 <= d_on and st.ticks_active > 10


def test_a_held_vehicle_in_a_followers_path_is_avoided_by_that_follower_alone(tmp_path):
    """F2 holds at its start (a held vehicle gets no share) while F1's slot runs through it: F1 takes
    the whole constraint and stops short; without the filter F1 flies into it."""
    path = crossing_mission(tmp_path)
    d_on, st, _, _ = _fly_crossing(path, True, held=(1,), steps=200)
    d_off, _, _, _ = _fly_crossing(path, False, held=(1,), steps=200)
    assert d_off < 0.5 <= d_on
    assert st.active_count[0] > 10 and st.active_count[1] == 0


def test_a_vehicle_that_ignores_its_setpoints_is_avoided(tmp_path):
    """F2's autopilot ignores its setpoints and flies on at 2 m/s along its slot straight at F1; the
    bridge still counts F2 as controlled (half shares), and F1 keeps r_min anyway (the barrier's
    feedback grows as h shrinks); without the filter they collide."""
    path = crossing_mission(tmp_path)
    d_on, st, _, _ = _fly_crossing(path, True, ignores=(1,))
    d_off, _, _, _ = _fly_crossing(path, False, ignores=(1,))
    assert d_off < 0.5 <= d_on and st.active_count[0] > 10


def test_200_ms_of_latency_is_covered_by_the_latency_margin(tmp_path):
    """Every acceleration applied 200 ms (4 ticks) late: with the filter's latency margin at
    0.2 s the pair stays r_min apart (1.06 m); with no margin the filter is too late (0.47 m);
    without the filter the slots cross."""
    path = crossing_mission(tmp_path)
    d_on, st, _, _ = _fly_crossing(path, True, delay_ticks=4, filter_latency_s=0.2)
    d_late, _, _, _ = _fly_crossing(path, True, delay_ticks=4, filter_latency_s=0.0)
    d_off, _, _, _ = _fly_crossing(path, False, delay_ticks=4)
    assert d_off < d_late < 0.5 <= d_on and st.flt.latency_s == 0.2


@pytest.mark.parametrize("loop", ["measured", "reference"])
def test_crossing_slots_velocity_setpoints_keep_r_min(tmp_path, loop):
    """Velocity setpoints: v + A / k_v (measured loop) or an acceleration-only setpoint (reference)."""
    path = crossing_mission(tmp_path)
    d_on, st, _, _ = _fly_crossing(path, True, setpoint="velocity", loop=loop)
    d_off, _, _, _ = _fly_crossing(path, False, setpoint="velocity", loop=loop)
    assert d_off < 0.5 <= d_on and st.ticks_active > 10


def test_an_inactive_filter_leaves_every_setpoint_bit_for_bit():
    """demo-uav at its slots: nothing in reach of a barrier, the setpoints are the nominal ones."""
    ms = load_mission(DEMO)
    K = _design(ms)
    M, N, n = ms.top.M, ms.top.N, ms.dyn.n

    def one(with_filter):
        lp = FormationLoop(ms, K, ms.x0_leaders, rate_hz=20, duration_s=5, stale_after_s=1.0, altitude_m=ALT,
                           setpoint="pva", max_velocity_m_s=5.0, max_acceleration_m_s2=4.0, loop="reference",
                           response=PX4_SIH)
        P = np.zeros((M, 3))
        P[:, :2] = ms.x_init[:, list(ms.dyn.position_index)]
        P[:, 2] = -ALT
        V = np.zeros((M, 3))
        res = lp.step(0.0, lp.states_from(P, V), np.zeros(M), np.zeros(N, bool), np.full((N, n), np.nan),
                      np.full(N, np.nan), np.ones(M, bool), P, V, np.full(M, 1.8))
        st = None
        if with_filter:
            st = SafetyStage.for_flight(_Flight(ms, lp, _options(altitude_m=ALT)))
            st.tick(0.0, P, V, np.ones(M, bool), res, np.arange(M), np.full(M, 1.8))
        return res, lp, st

    r0, l0, _ = one(False)
    r1, l1, st = one(True)
    assert not r1.filtered.any() and st.ticks_active == 0
    assert np.array_equal(r0.setpoint, r1.setpoint) and np.array_equal(l0.Xref, l1.Xref)


def test_apply_filter_sends_the_filters_acceleration_and_reanchors_the_reference():
    """pva: an overridden follower's setpoint is the filter's A (no drag added), its reference
    restarts from its measured state one period ahead; the others keep their setpoints."""
    ms = load_mission(DEMO)
    M, N, n = ms.top.M, ms.top.N, ms.dyn.n
    lp = FormationLoop(ms, _design(ms), ms.x0_leaders, rate_hz=20, duration_s=5, stale_after_s=1.0, altitude_m=ALT,
                       setpoint="pva", max_velocity_m_s=5.0, max_acceleration_m_s2=4.0, loop="reference",
                       response=PX4_SIH)
    rng = np.random.default_rng(3)
    P = np.zeros((M, 3))
    P[:, :2] = ms.x_init[:, list(ms.dyn.position_index)] + rng.normal(0, 0.2, (M, 2))
    P[:, 2] = -ALT
    V = np.zeros((M, 3))
    V[:, :2] = rng.normal(0, 0.5, (M, 2))
    res = lp.step(0.0, lp.states_from(P, V), np.zeros(M), np.zeros(N, bool), np.full((N, n), np.nan),
                  np.full(N, np.nan), np.ones(M, bool), P, V, np.full(M, 1.8))
    before = res.setpoint.copy()
    A = res.accel.copy()
    A[2, :2] = [-3.0, 1.0]
    over = np.zeros(M, bool)
    over[2] = True
    lp.apply_filter(res, A, over, P, V, np.full(M, 1.8))
    np.testing.assert_array_equal(res.setpoint[2], A[2])
    assert res.filtered[2] and res.filtered.sum() == 1
    np.testing.assert_array_equal(np.delete(res.setpoint, 2, 0), np.delete(before, 2, 0))
    assert lp.filter_anchored[2] == 1 and lp.filter_anchored.sum() == 1
    # the re-anchoring is applied at the next tick, over the time that elapsed (here a stretched
    # tick of 80 ms, not the nominal 50 ms): where the vehicle is expected then
    others = np.delete(np.arange(M), 2)
    X_before = lp.Xref.copy()
    dt = 0.08
    lp.advance_to(dt)
    x = lp.Xref[2]
    np.testing.assert_allclose(x[list(ms.dyn.position_index)], (P[2] + V[2] * dt + 0.5 * A[2] * dt * dt)[:2])
    np.testing.assert_allclose(x[list(ms.dyn.velocity_index)], (V[2] + A[2] * dt)[:2])
    from gcs.core.sampled import zoh
    Ad, Bd = zoh(ms.dyn.A, ms.dyn.B, dt)
    np.testing.assert_allclose(lp.Xref[others], X_before[others] @ Ad.T + res.U[others] @ Bd.T, atol=1e-12)
    X1 = lp.Xref.copy()
    lp.advance_to(dt)                           # idempotent within the tick
    np.testing.assert_array_equal(lp.Xref, X1)


def test_measured_velocity_mode_sends_v_plus_a_over_kv():
    ms = load_mission(DEMO)
    M, N, n = ms.top.M, ms.top.N, ms.dyn.n
    lp = FormationLoop(ms, _design(ms), ms.x0_leaders, rate_hz=20, duration_s=5, stale_after_s=1.0, altitude_m=ALT,
                       setpoint="velocity", max_velocity_m_s=5.0, max_acceleration_m_s2=4.0, loop="measured")
    P = np.zeros((M, 3))
    P[:, :2] = ms.x_init[:, list(ms.dyn.position_index)]
    P[:, 2] = -ALT
    V = np.full((M, 3), 0.3)
    kv = np.full(M, 2.0)
    res = lp.step(0.0, lp.states_from(P, V), np.zeros(M), np.zeros(N, bool), np.full((N, n), np.nan),
                  np.full(N, np.nan), np.ones(M, bool), P, V, kv)
    np.testing.assert_allclose(res.accel[:, :2], kv[:, None] * (res.setpoint[:, :2] - V[:, :2]))
    A = np.zeros((M, 3))
    A[0, :2] = [1.0, -2.0]
    lp.apply_filter(res, A, np.eye(M, dtype=bool)[0], P, V, kv)
    np.testing.assert_allclose(res.setpoint[0, :2], V[0, :2] + A[0, :2] / 2.0)


def test_filter_latency_defaults_to_the_certified_loop_and_the_acceleration_delay():
    ms = load_mission(DEMO)
    ref = _Flight(ms, None, _options())
    assert filter_latency_s(ref) == pytest.approx(PX4_SIH.accel_lead_s)          # reference loop: 0 certified
    meas = _Flight(ms, None, _options(loop="measured", setpoint="accel", rate_hz=20.0))
    assert filter_latency_s(meas) == pytest.approx(0.05 + PX4_SIH.accel_lead_s)  # one tick + the response delay
    apm = _Flight(ms, None, _options(loop="measured", setpoint="accel", rate_hz=10.0), response=ARDUCOPTER_SITL)
    assert filter_latency_s(apm) == pytest.approx(0.1 + ARDUCOPTER_SITL.lead_s)
    lp = types.SimpleNamespace(filter_anchored=np.zeros(ms.top.M, int))
    st = SafetyStage.for_flight(_Flight(ms, lp, _options(filter_latency_s=0.5, filter_amax_m_s2=2.5)))
    d = st.summary()
    assert d["params"]["latency_s"] == 0.5 and d["params"]["a_max_m_s2"] == 2.5
    assert d["latency_source"] == "--filter-latency" and d["ticks"] == 0


def test_cli_filter_options_on_by_default_and_shared_with_demo_and_simulate():
    from gcs.cli import demo, fly, simulate
    from gcs.errors import InputError
    ms = load_mission(DEMO)
    p = fly.add_arguments(argparse.ArgumentParser())
    opt = fly.options_from_args(p.parse_args([str(DEMO)]), ms)
    assert opt.safety_filter and opt.filter_latency_s is None and opt.filter_amax_m_s2 is None
    opt = fly.options_from_args(p.parse_args([str(DEMO), "--no-filter", "--filter-latency", "0.3",
                                              "--filter-amax", "3"]), ms)
    assert not opt.safety_filter and opt.filter_latency_s == 0.3 and opt.filter_amax_m_s2 == 3.0
    for bad in (["--filter-latency", "-1"], ["--filter-amax", "0"]):
        with pytest.raises(InputError):
            fly.options_from_args(p.parse_args([str(DEMO), *bad]), ms)
    names = {"--filter", "--no-filter", "--filter-latency", "--filter-amax"}
    for mod in (demo, simulate):
        q = argparse.ArgumentParser()
        mod.add_arguments(q)
        assert names <= set(q._option_string_actions), mod.__name__
    q = argparse.ArgumentParser()
    demo.add_arguments(q)
    assert q.parse_args(["--no-filter"]).filter is False and q.parse_args([]).filter is True
    assert opt.loop == LoopKind.REFERENCE


# ----------------------------------------------------------------------------- e2e on the fleet
@pytest.mark.e2e
@pytest.mark.parametrize("filter_on,latency_ms", [(True, 0), (False, 0), (True, 100)],
                         ids=["filter", "no-filter", "filter-link-latency-2x100ms"])
def test_fleet_crossing_slots_with_and_without_the_filter(tmp_path, filter_on, latency_ms):
    """The built-in fleet flies the crossing mission (pva on the reference loop, PX4's default; --force:
    check refuses it). With the filter: zero time below r_min and the interventions logged in
    ticks.csv, events.jsonl and summary.json, also with 100 ms of added latency each way on every
    link (the fleet's latency_ms fault; the filter's default latency margin, 0.2 s); with
    --no-filter: a breach or a near miss (within r_min + 0.5 m), and the choice recorded. About 47 s each."""
    import csv
    import json
    from test_fly_e2e import connect_args, running_fleet, summary, tvgf
    path = crossing_mission(tmp_path)
    out = tmp_path / "run"
    extra = [] if filter_on else ["--no-filter"]
    faults = None
    if latency_ms:
        faults = tmp_path / "faults.yaml"
        faults.write_text(f"defaults:\n  latency_ms: {latency_ms}\n")
    with running_fleet(path, faults=None if faults is None else str(faults)) as fl:
        r = tvgf("fly", path, *connect_args(path, fl), "--altitude", "3", "--loop", "reference", "--setpoint", "pva",
                 "--force", "--out", str(out), "--json", *extra, timeout=180)
    s = summary(out)
    assert s["status"] == "completed", r.stderr[-3000:]
    md = s["min_distance"]["groups"]["G1"]["value"]
    below = s["time_below_rmin"]["G1"]
    sf = s["safety_filter"]
    events = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]
    rows = [x for x in csv.DictReader((out / "ticks.csv").open()) if x["phase"] == "formation"]
    if filter_on:
        assert below == 0.0 and md >= s["r_min"], (md, below)
        assert sf["enabled"] and sf["ticks_active"] > 10 and sf["max_correction_m_s2"] > 0.5
        assert sf["filter_time_s"]["p50"] < 0.01
        assert any("safety filter first active on the pair F1-F2" in e["text"] for e in events)
        assert sum(float(x["F1.filt"]) for x in rows) == sf["ticks_active_per_follower"]["F1"] > 0
        assert max(float(x["F1.fcorr"]) for x in rows) == pytest.approx(
            sf["max_correction_per_follower_m_s2"]["F1"], rel=1e-3)
    else:
        # the slots pass through each other (nominal distance 0); the persona's hold wander (calibrated to
        # PX4 SIH's, tests/test_persona_calibration.py) decides by how much the pair misses: a breach in
        # most runs, 0.503 m against r_min 0.5 once (CI, 2026-12-25), as real PX4 missed by 0.62 m once
        # (tests/test_sitl_filter.py). So: within r_min + 0.5 m (with the filter: 2.6-2.8 m), and held
        # whenever it breached
        assert md < s["r_min"] + 0.5, (md, below)
        assert (below == 0.0 and md >= s["r_min"]) or any("< r_min" in f["reason"] for f in s["failsafes"]), \
            (md, below, s["failsafes"])
        assert sf == {"enabled": False, "unsafe": True, "note": sf["note"]}
        assert any(e["kind"] == "override" and "--no-filter" in e["text"] for e in events)
        assert "safety filter off" in s["forced"]
        assert all(x["F1.filt"] == "" or math.isnan(float(x["F1.filt"])) for x in rows)
