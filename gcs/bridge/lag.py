"""How late each vehicle follows the position setpoints it is sent, estimated in flight.

In the reference loop with position+velocity+acceleration setpoints (``pva``) the bridge sends each
follower its reference state ``lead_s`` ahead, x^_i(t + lead_s), because the autopilot's position
loop follows a moving setpoint late (:class:`gcs.mavlink.modes.VehicleResponse`). A fixed lead is
a guess: on real PX4 SIH the shift that best explains the vehicle's positions by the setpoints it
was sent was 0.55 s in one run (loaded machine) where the shipped lead is 0.3 s
(``benchmarks/bench_sitl_accuracy.py`` measures it). :class:`LagEstimator` measures it per vehicle
from what the bridge already has: the horizontal position setpoints it sent (one per tick) and the
measured positions at the ticks. For each shift of k ticks it takes the mean squared distance

    J_i(k) = mean over the window of || p_i(t) - s_i(t - k dt) ||^2       (m^2)

between the measured position p_i and the setpoint s_i sent k ticks earlier, refines the smallest
J_i by a parabola through its neighbours, and moves the vehicle's lead half way towards it. It
estimates the plant's delay from sent setpoints to positions, so the lead it chooses does not feed
back into what it measures (for a vehicle that follows its setpoints with a pure delay the
estimate is that delay whatever lead is flown). It keeps its current value when the window says
nothing: the setpoints moved less than ``min_motion_m`` (a hover: every shift fits equally), a
sample is missing, or the smallest J lies on the edge of the searched shifts.

Arrays: M followers; positions are mission NED (m, horizontal north/east), times in ticks of the
loop period ``period_s`` (s). Pure numpy, no I/O.
"""
from __future__ import annotations

import numpy as np

__all__ = ["LagEstimator"]


class LagEstimator:
    """Per-follower lead (s) of the setpoints, estimated from the sent setpoints and measured positions.

    Parameters
    ----------
    M : number of followers
    period_s : the loop period (s): one sample per tick
    prior_s : the lead to start from (the autopilot's ``VehicleResponse.lead_s``)
    max_s : the largest shift searched (s); leads stay in [0, max_s]
    window_s : the length of the fit window (s)
    every_s : how often the leads are re-estimated (s)
    min_motion_m : the setpoints must span at least this much (m) in the window to be informative
    gain : the fraction of the way to the new estimate taken at each update (0 < gain <= 1)
    """

    def __init__(self, M: int, period_s: float, prior_s: float, *, max_s: float = 1.0, window_s: float = 8.0,
                 every_s: float = 1.0, min_motion_m: float = 1.0, gain: float = 0.5):
        if not (period_s > 0 and 0 <= prior_s <= max_s and window_s > max_s and 0 < gain <= 1):
            raise ValueError("LagEstimator: need period_s > 0, 0 <= prior_s <= max_s < window_s, 0 < gain <= 1")
        self.period_s = float(period_s)
        self.K = int(round(max_s / period_s))                 # shifts 0..K ticks
        self.W = int(round(window_s / period_s))              # samples in the fit window
        self.every = max(1, int(round(every_s / period_s)))
        self.min_motion_m, self.gain = float(min_motion_m), float(gain)
        self.max_s = self.K * self.period_s
        self.lead_s = np.full(M, float(prior_s))
        self.estimate_s = np.full(M, np.nan)                  # the last raw estimate (NaN: none yet)
        self.updates = np.zeros(M, dtype=int)                 # accepted estimates per follower
        n = self.W + self.K
        self._sent = np.full((n, M, 2), np.nan)               # ring buffers, row = tick % n
        self._seen = np.full((n, M, 2), np.nan)
        self._tick = 0

    def observe(self, sent_ne: np.ndarray, measured_ne: np.ndarray) -> None:
        """One tick: the horizontal position setpoints sent (M, 2) and the measured positions (M, 2)
        at this tick (mission NED m; NaN where a follower had none)."""
        n = len(self._sent)
        row = self._tick % n
        self._sent[row] = sent_ne
        self._seen[row] = measured_ne
        self._tick += 1
        if self._tick >= n and self._tick % self.every == 0:
            self._update()

    def forget_last(self, idx) -> None:
        """The last tick's setpoints of followers ``idx`` were not the position references (the
        safety filter replaced them): no sample, so no estimate from a window holding that tick."""
        if self._tick:
            self._sent[(self._tick - 1) % len(self._sent), idx] = np.nan

    def _update(self) -> None:
        n = len(self._sent)
        order = (np.arange(n) + self._tick) % n             # oldest .. newest
        sent, seen = self._sent[order], self._seen[order]
        meas = seen[self.K:]                                 # (W, M, 2): the window's measurements
        J = np.empty((self.K + 1, meas.shape[1]))
        for k in range(self.K + 1):                          # setpoint sent k ticks before each measurement
            d = meas - sent[self.K - k:n - k]
            J[k] = np.mean(np.sum(d * d, axis=2), axis=0)    # NaN if any sample is missing
        ok = np.isfinite(J).all(axis=0)                      # every sample of the window present
        win = np.where(ok[None, :, None], sent[self.K:], 0.0)
        span = win.max(axis=0) - win.min(axis=0)             # (M, 2) m (no all-NaN warnings for the absent)
        ok &= np.hypot(span[:, 0], span[:, 1]) >= self.min_motion_m
        k = np.argmin(np.where(np.isfinite(J), J, np.inf), axis=0)
        ok &= (k > 0) & (k < self.K)                         # an edge minimum: the shift is outside the range
        for i in np.flatnonzero(ok):
            j0, j1, j2 = J[k[i] - 1, i], J[k[i], i], J[k[i] + 1, i]
            curv = j0 - 2.0 * j1 + j2
            frac = 0.5 * (j0 - j2) / curv if curv > 0 else 0.0
            est = (k[i] + float(np.clip(frac, -0.5, 0.5))) * self.period_s
            self.estimate_s[i] = est
            self.lead_s[i] = float(np.clip(self.lead_s[i] + self.gain * (est - self.lead_s[i]), 0.0, self.max_s))
            self.updates[i] += 1

    def summary(self) -> dict:
        """For summary.json: the leads flown at the end (s), the last estimates (s) and the counts."""
        return {"lead_s": [round(float(x), 3) for x in self.lead_s],
                "estimate_s": [None if not np.isfinite(x) else round(float(x), 3) for x in self.estimate_s],
                "updates": [int(x) for x in self.updates], "window_s": self.W * self.period_s,
                "max_s": self.max_s}
