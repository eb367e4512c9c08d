"""Benchmark of the bridge's formation tick with and without the runtime safety filter, in process.

    python3 benchmarks/bench_fly_tick.py [--count 100] [--ticks 400] [--noise 0.3] [--rate 20]

The mission of ``bench_fly.py`` (groups of 1 real leader + 3 followers on 4 m triangles, 20 m apart;
``--count`` vehicles), pva on the reference loop (PX4's default), driven by the bridge's own
:class:`gcs.bridge.formation_loop.FormationLoop` and :class:`gcs.bridge.ticker.SafetyStage` with a
stub flight (no sockets) and a point-mass plant that flies what the bridge expects of it. Starts
are ``--noise`` m (standard deviation) off the slots; 1.5 m makes the filter act. Printed: CPU
time (thread_time) per tick of protocol (6)'s step (the tick's control part without the filter)
and of the safety stage (what the filter adds), p50 and p99, and the filter's activity. Target:
the stage adds <= 2 ms to the tick's p50 at 100 vehicles (issue 10 item 6).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_fly import make_mission  # noqa: E402  (puts the repository on sys.path)

from gcs.bridge.formation_loop import FormationLoop  # noqa: E402
from gcs.bridge.options import FlyOptions  # noqa: E402
from gcs.bridge.ticker import SafetyStage  # noqa: E402
from gcs.bridge.vehicle import SetpointKind  # noqa: E402
from gcs.mavlink.modes import PX4_SIH  # noqa: E402
from gcs.mission.loader import load_mission  # noqa: E402
from gcs.preflight.check import run_check  # noqa: E402


class _Vehicle:
    def __init__(self, name, kind):
        self.name, self.setpoint_kind = name, kind


class _Flight:
    """What SafetyStage reads of a Flight."""

    def __init__(self, ms, loop_, opt):
        self.ms, self.opt, self.formation_loop = ms, opt, loop_
        fol = [_Vehicle(n, SetpointKind.FORMATION) for n in ms.top.follower_names]
        lead = [_Vehicle(n, SetpointKind.LEADER) for n in ms.leader_names]
        self.vehicles = fol + lead
        self.followers = dict(enumerate(fol))
        self.leaders = dict(enumerate(lead))

    def event(self, *a, **k):
        pass

    def response(self):
        return PX4_SIH


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--count", type=int, default=100)
    ap.add_argument("--ticks", type=int, default=400)
    ap.add_argument("--noise", type=float, default=0.3)
    ap.add_argument("--rate", type=float, default=20.0)
    a = ap.parse_args()
    path = make_mission(a.count, Path(tempfile.mkdtemp()) / "bench.yaml")
    ms = load_mission(str(path))
    M, N = ms.top.M, ms.top.N
    alt, dt = 3.0, 1.0 / a.rate
    opt = FlyOptions(urls={}, out_dir="/nonexistent", loop="reference", setpoint="pva", altitude_m=alt,
                     rate_hz=a.rate)
    lp = FormationLoop(ms, run_check(ms).design.K, ms.x0_leaders, rate_hz=a.rate, duration_s=a.ticks * dt + 1,
                       stale_after_s=1.0, altitude_m=alt, setpoint="pva", max_velocity_m_s=5.0,
                       max_acceleration_m_s2=4.0, loop="reference", response=PX4_SIH)
    st = SafetyStage.for_flight(_Flight(ms, lp, opt))
    K = M + N
    pi = list(ms.dyn.position_index)
    rng = np.random.default_rng(0)
    P, V = np.zeros((K, 3)), np.zeros((K, 3))
    P[:M, :2] = ms.x_init[:, pi] + rng.normal(0, a.noise, (M, 2))
    P[M:, :2] = ms.x0_leaders[:, pi]
    P[:, 2] = -alt
    rows, kv = np.arange(M), np.full(M, 1.8)
    t_step, t_stage = [], []
    for k in range(a.ticks):
        t = k * dt
        X = lp.states_from(P, V)
        c0 = time.thread_time()
        res = lp.step(t, X[:M], np.full(M, t), np.ones(N, bool), X[M:], np.full(N, t), np.ones(M, bool),
                      P[:M], V[:M], kv)
        c1 = time.thread_time()
        st.tick(t, P, V, np.ones(K, bool), res, rows, kv)
        c2 = time.thread_time()
        t_step.append(c1 - c0)
        t_stage.append(c2 - c1)
        acc = np.zeros((K, 3))
        acc[:M] = np.where(res.filtered[:, None], res.setpoint, res.accel)
        for q in range(N):
            acc[M + q] = lp.leader_vectors(res.XL[q])[2]
        P, V = P + V * dt + 0.5 * acc * dt * dt, V + acc * dt
    s = st.summary()
    ms_ = lambda x, p: 1e3 * float(np.percentile(x, p))   # noqa: E731
    print(f"{K} vehicles ({M} followers, {N} real leaders), {a.ticks} ticks at {a.rate:g} Hz, start noise {a.noise:g} m")
    print(f"  protocol (6) step: p50 {ms_(t_step, 50):.2f} ms, p99 {ms_(t_step, 99):.2f} ms (CPU)")
    print(f"  safety stage:      p50 {ms_(t_stage, 50):.2f} ms, p99 {ms_(t_stage, 99):.2f} ms (CPU; target p50 <= 2 ms)")
    print(f"  filter active on {s['ticks_active']} ticks, largest correction {s['max_correction_m_s2']:.3g} m/s^2, "
          f"slack on {s['ticks_with_slack']} ticks")


if __name__ == "__main__":
    main()
