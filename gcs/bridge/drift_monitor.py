"""The other processes' formation clocks against ours, during a sharded formation (issue 12).

Every shared z_j carries its measurement time on the sender's formation clock. The clocks are
aligned once, at the common start t0: the coordinator's t0 is read with the two-way skew estimate of
the phase samples, and the formation is refused when a peer's clock is known worse than the
certified share latency (:meth:`gcs.bridge.share.Share.clock_check`). After t0 each process's
formation clock runs on its own monotonic clock, and two machines' clocks drift apart (tens of
ppm without synchronisation: 0.1 s an hour). A stamp then reads younger or older on our clock than
it is, and the ages the preflight certified (share latency + one period) no longer bound the
true ones.

So during the formation every process keeps measuring, from the 1-Hz phase keepalives, which
carry the sender's formation time (:meth:`gcs.bridge.share.Share.formation_clock`): per peer the
two-way estimate ``skew`` (our formation clock minus its, s) over the last 10 s and its
``uncertainty`` (half the round trip). This monitor

* keeps, per follower flown by that peer, the **age correction** ``max(0, uncertainty - skew)``
  (s): a true age is at most the measured one (t - stamp) plus it. The ticker adds it before it
  counts the shared data older than certified (``remote_age_s.over_certified``), so that count
  stays a bound when the clocks drift; the controller itself uses the stamps as they are;
* **warns** once per peer when ``|skew| + uncertainty`` exceeds the certified share latency (the
  same bound as the check before t0): the clocks are not synchronised well enough for the
  certificate, so synchronise them (chrony, PTP) or certify a larger latency;
* records first, last and largest figures per peer (summary.json ``shard.formation_clock``).

It does not correct the stamps: on one machine (every test here) the clocks cannot drift, and a
correction the tests cannot exercise against a real drifting clock would be untested code in the
control loop.
"""
from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

__all__ = ["DriftMonitor"]


class DriftMonitor:
    """Follows each peer's formation-clock skew against ``bound_s`` (the certified share latency, s).

    ``names`` (M,) the mission's follower names, ``owner`` follower -> the process that flies it,
    ``shard`` ours. :attr:`correction_s` (M,) is each follower's age correction (s; 0 for ours and
    for peers without an estimate yet)."""

    def __init__(self, bound_s: float, names: Sequence[str], owner: Mapping[str, str], shard: str):
        self.bound_s = float(bound_s)
        self.shard = shard
        self.correction_s = np.zeros(len(names))
        rows: dict[str, list[int]] = {}
        for i, a in enumerate(names):
            o = owner.get(a)
            if o is not None and o != shard:
                rows.setdefault(o, []).append(i)
        self._rows = {p: np.array(r, dtype=int) for p, r in rows.items()}   # peer -> its followers' rows
        self.peers: dict[str, dict] = {}          # peer -> figures (summary)
        self.over_t: dict[str, float] = {}        # peer -> formation t of the warning

    def update(self, t: float, clock: Mapping[str, Mapping]) -> list[str]:
        """One estimate per peer (``Share.formation_clock()``) at formation time ``t`` (s); returns the
        warnings to record (at most one per peer per flight). Entries without a two-way estimate,
        or with values that are not finite, change nothing."""
        out = []
        for peer, d in clock.items():
            skew, u = d.get("skew"), d.get("uncertainty")
            if skew is None or u is None or not (math.isfinite(skew) and math.isfinite(u)):
                continue
            rows = self._rows.get(peer)
            if rows is not None:
                self.correction_s[rows] = max(0.0, u - skew)
            rec = self.peers.get(peer)
            if rec is None:
                rec = self.peers[peer] = {"first_t": float(t), "first_skew_s": float(skew), "n": 0,
                                          "max_abs_skew_s": 0.0, "max_uncertainty_s": 0.0}
            rec.update(n=rec["n"] + 1, last_t=float(t), last_skew_s=float(skew), last_uncertainty_s=float(u),
                       max_abs_skew_s=max(rec["max_abs_skew_s"], abs(float(skew))),
                       max_uncertainty_s=max(rec["max_uncertainty_s"], float(u)))
            rec["drift_s"] = rec["last_skew_s"] - rec["first_skew_s"]
            if abs(skew) + u > self.bound_s and peer not in self.over_t:
                self.over_t[peer] = float(t)
                out.append(f"clock: {peer}'s formation clock is {skew * 1e3:+.1f} ms (+-{u * 1e3:.1f} ms) off ours at "
                           f"t={t:.1f} s, beyond the certified share latency {self.bound_s * 1e3:g} ms: its stamps "
                           "no longer bound the shared data's age as the certificate assumed (the over-certified "
                           "count includes the skew); synchronise the clocks (chrony, PTP) or certify a larger "
                           "--share-latency-ms")
        return out

    def summary(self) -> dict:
        """``shard.formation_clock`` of summary.json: per peer the figures, and the bound."""
        return {"bound_s": self.bound_s,
                "peers": {p: {k: (round(v, 6) if isinstance(v, float) else v) for k, v in rec.items()}
                          for p, rec in sorted(self.peers.items())},
                "over_bound_t": dict(self.over_t)}
