"""The loop's measured period against the period its certificate is for.

The preflight certifies the sampled-data loop at the nominal period T = 1 / rate (zero-order hold,
the measured delay) and names the largest constant period at which that loop is still stable, T_s
(``sampled_loop`` of :mod:`gcs.preflight.check`, ``largest_stable_period_s``). A ground station that
cannot keep its rate flies a loop the certificate does not cover: in issue 12's 200-vehicle shard
benchmark the periods stretched to 75-188 ms at T = 50 ms, the bridge only counted overruns, and
a group ended 14.8 m off its slots. So, over the formation, on the mean of the measured periods
over the last ``window_s`` (1 s):

* **warn** when the mean exceeds T by more than :data:`WARN_FRACTION` (10 %): one ``warn`` event
  naming both periods; every such tick is counted (``loop.period_monitor`` in summary.json);
* **hold** when the mean reaches T_s: even the constant-period loop is unstable there. Every group
  this process flies holds (its vehicles on a position setpoint where they are, which the
  autopilots' own loops keep at any rate the stream still has), once, with the reason.

A window mean is a monitor, not a certificate: a loop whose period varies from tick to tick is
covered by neither figure. Only the formation ticks are watched (the certificate is the formation
loop's); the first window starts full at the first formation tick, not before.
"""
from __future__ import annotations

import math
from collections import deque

__all__ = ["PeriodMonitor", "WARN_FRACTION", "WINDOW_S"]

WARN_FRACTION = 0.10       # warn when the window mean exceeds the certified period by more than this
WINDOW_S = 1.0             # s of ticks in the window


class PeriodMonitor:
    """Watches the measured periods (s) of the formation ticks.

    ``period_s``: the certified (nominal) period T; ``largest_stable_s``: T_s from the preflight
    (None or inf: no hold). :meth:`observe` returns ``"warn"`` or ``"hold"`` on the tick that first
    crosses each threshold, else None."""

    def __init__(self, period_s: float, largest_stable_s: float | None, window_s: float = WINDOW_S):
        self.period_s = float(period_s)
        ls = None if largest_stable_s is None else float(largest_stable_s)
        self.largest_stable_s = ls if ls is not None and math.isfinite(ls) and ls > 0 else None
        self.n = max(5, int(round(window_s / self.period_s)))
        self.window: deque[float] = deque(maxlen=self.n)
        self.mean_s = None                 # the last full window's mean (s)
        self.mean_max_s = None
        self.ticks_over = 0                # formation ticks whose window mean was above T (1 + WARN_FRACTION)
        self.warned_t = None               # formation t (s) of the warning / of the hold
        self.held_t = None

    def observe(self, t: float, period_s: float) -> str | None:
        if not (math.isfinite(period_s) and period_s >= 0.0):
            return None
        self.window.append(float(period_s))
        if len(self.window) < self.n:
            return None
        m = math.fsum(self.window) / self.n
        self.mean_s = m
        self.mean_max_s = m if self.mean_max_s is None else max(self.mean_max_s, m)
        out = None
        if m > self.period_s * (1.0 + WARN_FRACTION):
            self.ticks_over += 1
            if self.warned_t is None:
                self.warned_t, out = t, "warn"
        if self.largest_stable_s is not None and m >= self.largest_stable_s and self.held_t is None:
            self.held_t, out = t, "hold"
        return out

    def warning(self) -> str:
        ls = "" if self.largest_stable_s is None else f"; largest stable period {self.largest_stable_s * 1e3:.4g} ms"
        return (f"the loop's period is {self.mean_s * 1e3:.4g} ms (mean over the last {self.n} ticks), above the "
                f"certified {self.period_s * 1e3:.4g} ms by more than {WARN_FRACTION:.0%}: the preflight's "
                f"sampled-loop certificate does not cover this loop{ls} (the ground station is overloaded: "
                "a lower --rate, fewer vehicles per process or shards)")

    def hold_reason(self) -> str:
        return (f"the loop's period {self.mean_s * 1e3:.4g} ms (mean over the last {self.n} ticks) reached the "
                f"largest stable period {self.largest_stable_s * 1e3:.4g} ms of the certified loop")

    def figures(self) -> dict:
        r = lambda x: None if x is None else round(x, 6)     # noqa: E731
        return {"certified_period_s": self.period_s, "largest_stable_period_s": r(self.largest_stable_s),
                "window_ticks": self.n, "window_mean_max_s": r(self.mean_max_s),
                "warn_above_s": round(self.period_s * (1.0 + WARN_FRACTION), 6),
                "ticks_over_certified": self.ticks_over, "warned_t": r(self.warned_t), "held_t": r(self.held_t)}
