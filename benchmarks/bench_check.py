"""Benchmark: `tvgf check` on a mission of 1,000 followers in 20 groups (issue 2).

Target: under 2 s on a 2-core machine. Prints the time of each stage, the total (wall and the
process's CPU time, which other jobs on the machine disturb less), and a ratio against a baseline
measured in the same run: one dense (M, M) symmetric eigendecomposition (numpy), the unit of work
the preflight cannot avoid (Lemma 2's lambda_min(D L1 + L1^T D)). Then the figures of issue 10:
the matrix-inequality gamma, the sampled loop, the certified minima.

    python3 benchmarks/bench_check.py [--followers 1000] [--groups 20] [--repeat 3]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from gcs.preflight.check import run_check
from gcs.mission.loader import mission_from_dict


def big_mission(followers: int = 1000, groups: int = 20, seed: int = 0) -> dict:
    """A uav mission: groups on a line 60 m apart, each a ring (plus chords) pinned at every fifth follower,
    rotating polygons of radius 20 m; group k > 0 listens to group k-1 through one
    zero-row-sum pair of edges (Assumption 6)."""
    rng = np.random.default_rng(seed)
    g = followers // groups
    out_groups, edges, pins = [], [], []
    for k in range(groups):
        names = [f"F{k}_{q}" for q in range(g)]
        out_groups.append({
            "name": f"G{k}",
            "leader": {"name": f"L{k}", "x0": [0.0, 60.0 * k, 0.0, 0.0]},
            "formation": {"shape": "polygon", "radius": 20.0, "rate": 0.2, "phase": 0.0},
            "followers": [{"name": nm} for nm in names],
        })
        for q in range(g):
            edges.append({"from": names[q], "to": names[(q + 1) % g], "weight": 1.0})
            edges.append({"from": names[q], "to": names[(q + 7) % g], "weight": 0.5})
        pins += [{"leader": f"L{k}", "follower": names[q], "weight": 1.0} for q in range(0, g, 5)]
        if k > 0:
            prev = [f"F{k - 1}_{q}" for q in range(g)]
            edges.append({"from": prev[0], "to": names[g // 2], "weight": 1.0})
            edges.append({"from": prev[1], "to": names[g // 2], "weight": -1.0})
    mission = {
        "name": f"bench-{followers}", "dynamics": {"preset": "uav", "beta1": 0.0, "beta2": 0.0},
        "groups": out_groups, "topology": {"edges": edges, "pins": pins}, "r_min": 1.5, "horizon": 30,
        "initial": {"random": {"seed": seed, "follower_scale": [0.2, 0.2, 0.0, 0.0]}},
    }
    # start everybody near its formation slot (angle 2*pi*q/g on radius 20)
    for k, grp in enumerate(out_groups):
        for q, f in enumerate(grp["followers"]):
            th = 2 * np.pi * q / g
            f["x0"] = [20 * np.cos(th) + rng.uniform(-0.05, 0.05), 60.0 * k + 20 * np.sin(th) + rng.uniform(-0.05, 0.05),
                       0.0, 0.2 * 20 * np.cos(th)]
    return mission


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--followers", type=int, default=1000)
    ap.add_argument("--groups", type=int, default=20)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    data = big_mission(a.followers, a.groups)
    best = {}
    for _ in range(a.repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        ms = mission_from_dict(data, "<bench>")
        t1 = time.perf_counter()
        rep = run_check(ms)
        t2, c2 = time.perf_counter(), time.process_time()
        for key, v in (("load+validate", t1 - t0), ("check", t2 - t1), ("total", t2 - t0), ("total (cpu)", c2 - c0)):
            best[key] = min(best.get(key, np.inf), v)
    M = ms.top.M
    S = rep.design.S if rep.design is not None else np.eye(M)
    S = S.toarray() if hasattr(S, "toarray") else S
    tb = np.inf
    for _ in range(a.repeat):
        t0 = time.perf_counter()
        np.linalg.eigvalsh(S)
        tb = min(tb, time.perf_counter() - t0)
    print(f"check of {M} followers in {ms.top.N} groups (n={ms.dyn.n}), best of {a.repeat}:")
    for key, v in best.items():
        print(f"  {key:<14} {v:8.3f} s")
    print(f"  baseline: one {M}x{M} eigvalsh {tb:.3f} s; total / baseline = {best['total'] / tb:.1f}")
    print(f"  target < 2 s: {'met' if best['total'] < 2.0 else 'NOT met'}; preflight ok = {rep.ok}; "
          f"failed (gating): {[c.id for c in rep.checks if not c.ok and c.gating]}; "
          f"reported only, failed: {[c.id for c in rep.checks if not c.ok and not c.gating]}")
    d, sl = rep.design, rep.sampled or {}
    print(f"  gamma = lambda_max(D, S) = {d.gamma:.4g} (D by {d.D_method}; the printed formula gives {d.gamma_printed:.4g})")
    print(f"  sampled loop at {sl.get('rate_hz', float('nan')):g} Hz with a one-tick delay: spectral radius "
          f"{sl.get('spectral_radius', float('nan')):.4g}, largest stable period {sl.get('largest_stable_period_s', float('nan')):.4g} s")
    gs = rep.groups
    print(f"  certified minima: A2 gamma_k min {min(g['gamma_k'] for g in gs):.4g}, predicted min in groups "
          f"{min(g['min_distance_predicted'] for g in gs if g['min_distance_predicted'] is not None):.4g}; "
          f"guarantee methods {sorted({g['guarantee_method'] for g in gs})}")


if __name__ == "__main__":
    main()
