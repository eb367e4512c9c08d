"""The loop's measured period against its certified period (gcs.bridge.period_monitor)."""
from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.bridge.period_monitor import WARN_FRACTION, PeriodMonitor


def test_nominal_periods_say_nothing_and_the_window_is_one_second():
    pm = PeriodMonitor(0.05, 0.2)
    assert pm.n == 20
    assert all(pm.observe(0.05 * k, 0.05 + (0.002 if k % 2 else -0.002)) is None for k in range(200))
    assert pm.ticks_over == 0 and pm.warned_t is None and pm.held_t is None
    assert abs(pm.mean_max_s - 0.05) < 0.001


def test_warns_once_when_the_window_mean_passes_the_certified_period_by_ten_percent():
    pm = PeriodMonitor(0.05, 0.2)
    for k in range(20):
        assert pm.observe(k * 0.05, 0.05) is None
    # 0.06 s periods: the mean reaches 0.055 after 10 of them (20 in the window: (10 x 0.05 + 10 x 0.06) / 20
    # = 0.055, not above), and passes it at the 11th
    out = [pm.observe(1.0 + k * 0.06, 0.06) for k in range(40)]
    assert out.index("warn") == 10 and out.count("warn") == 1 and "hold" not in out
    assert pm.warned_t == 1.0 + 10 * 0.06
    assert pm.ticks_over == 30
    assert "above the certified 50 ms" in pm.warning() and "largest stable period 200 ms" in pm.warning()
    assert pm.figures()["warn_above_s"] == round(0.05 * (1 + WARN_FRACTION), 6)


def test_holds_once_at_the_largest_stable_period():
    pm = PeriodMonitor(0.05, 0.1, window_s=0.25)           # 5 ticks
    assert pm.n == 5
    out = [pm.observe(k * 0.1, p) for k, p in enumerate([0.05] * 5 + [0.1] * 10)]
    # the mean: (4 x 0.05 + 0.1) / 5 = 0.06 > 0.055 -> warn at the 6th; 0.1 (all five) -> hold at the 10th
    assert out[5] == "warn" and out[9] == "hold" and out.count("hold") == 1 and out.count("warn") == 1
    assert "reached the largest stable period 100 ms" in pm.hold_reason()
    f = pm.figures()
    assert f["held_t"] == round(0.9, 6) and f["warned_t"] == round(0.5, 6) and f["window_ticks"] == 5


def test_a_jump_to_the_largest_stable_period_warns_and_holds_on_the_same_tick():
    pm = PeriodMonitor(0.05, 0.1, window_s=0.25)
    out = [pm.observe(k, 0.5) for k in range(5)]
    assert out == [None] * 4 + ["hold"] and pm.warned_t == pm.held_t == 4


def test_no_largest_stable_period_never_holds_and_bad_samples_are_ignored():
    for ls in (None, math.inf, 0.0, -1.0):
        pm = PeriodMonitor(0.05, ls)
        out = [pm.observe(k, 1.0) for k in range(40)]
        assert "hold" not in out and out.count("warn") == 1 and pm.figures()["largest_stable_period_s"] is None
    pm = PeriodMonitor(0.05, 0.1)
    for bad in (math.nan, math.inf, -0.01):
        assert pm.observe(0.0, bad) is None
    assert len(pm.window) == 0


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(0.0, 0.5), min_size=1, max_size=120), st.floats(0.01, 0.1), st.floats(0.02, 0.6))
def test_the_events_follow_the_window_mean(periods, T, ls):
    """Property: 'warn' exactly once, at the first full window whose mean exceeds T (1 + 10 %); 'hold'
    at the first whose mean reaches T_s; never before the window is full."""
    pm = PeriodMonitor(T, ls, window_s=10 * T)
    n = pm.n
    warned = held = False
    for k, p in enumerate(periods):
        got = pm.observe(float(k), p)
        win = periods[max(0, k - n + 1):k + 1]
        full = len(win) == n
        m = math.fsum(win) / n if full else None
        want_warn = full and not warned and m > T * (1 + WARN_FRACTION)
        want_hold = full and not held and m >= ls
        if want_hold:
            assert got == "hold"
            held = True
        elif want_warn:
            assert got == "warn"
        else:
            assert got is None
        warned = warned or want_warn
