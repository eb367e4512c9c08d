"""Benchmark of the runtime safety filter (issue 10 item 6): its time per tick at 100 vehicles.

Target: the filter adds <= 2 ms to the tick's p50 at 100 vehicles.

Scenarios (20 Hz, a_max 4 m/s^2, r_min 1 m, no latency unless said):
  A. closed loop: 100 followers in 10 groups of 10 on polygons of radius 3 m whose centres are 6.5 m
     apart (neighbouring groups' slots pass 0.5 m from each other; the groups spin at +-0.3 rad/s)
     and starts up to 0.6 m off the slots (some pairs start inside r_min), protocol (6) per agent
     with the filter on every tick (``simulate(safety=...)``) for 20 s: the filter's time per tick
     as the loop calls it, and the pairs below r_min with and without it.
  B. stress: 100 vehicles in 10 clusters of 10 on circles of radius 2 m (0.3 m of noise), random
     nominal accelerations N(0, 2^2) and velocities (cluster-wide N(0, 1) + N(0, 0.5^2) each), 200 ms
     latency: most vehicles have active shares every tick, some ticks are infeasible (slack).

Baselines measured in the same run, on the same ticks:
  * the protocol's own tick: the 100 AgentController.control calls of protocol (6) (what simulate
    and fly run per tick), from the states of scenario A;
  * a numpy no-op of the same arrays (copies of P, V, A and a clip of A to the disc).

Solver choice: the exact active-set solution (gcs.core.safety_filter.solve_projection) against the
same per-vehicle QPs solved by Clarabel called directly (no modelling layer) and through CVXPY, on the
vehicles with shares of some ticks of B: time per vehicle and the largest difference of the actions.

Times are wall clock (perf_counter) and this thread's CPU time (thread_time): the machine is shared,
so the CPU time is the steadier figure; the target is checked on both.

    python3 benchmarks/bench_filter.py [--ticks 400] [--no-cvxpy]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from gcs.core.design import design
from gcs.core.protocol import Shared, controllers_for
from gcs.core.formation import FormationTable
from gcs.core.safety_filter import SafetyFilter, agent_constraints
from gcs.mission.loader import mission_from_dict
from gcs.simulation.loop import intersample, mission_filter, simulate

DT = 0.05
TARGET_MS = 2.0


def fleet100(groups=10, n=10, radius=3.0, spacing=6.5, r_min=1.0, seed=0):
    rng = np.random.default_rng(seed)
    gs, edges, pins = [], [], []
    for g in range(groups):
        c = np.array([spacing * (g % 5), spacing * (g // 5)])
        names = [f"F{g * n + q + 1}" for q in range(n)]
        fol = []
        for q, nm in enumerate(names):
            th = 2 * np.pi * q / n
            p = c + radius * np.array([np.cos(th), np.sin(th)]) + rng.uniform(-0.6, 0.6, 2)
            fol.append({"name": nm, "x0": [float(p[0]), float(p[1]), 0.0, 0.0]})
        gs.append({"name": f"G{g + 1}", "leader": {"name": f"L{g + 1}", "x0": [float(c[0]), float(c[1]), 0, 0]},
                   "formation": {"shape": "polygon", "radius": radius, "rate": 0.3 if g % 2 == 0 else -0.3,
                                 "phase": 0.0, "spin_up": 2.0},
                   "followers": fol})
        edges += [{"from": names[q], "to": names[(q + 1) % n]} for q in range(n)]
        pins.append({"leader": f"L{g + 1}", "follower": names[0]})
    return mission_from_dict({"name": "fleet100", "dynamics": {"preset": "uav", "beta1": 0, "beta2": 0,
                                                               "axes": ["north", "east"]},
                              "r_min": r_min, "horizon": 30.0, "design": {"R": [25, 25]}, "groups": gs,
                              "topology": {"edges": edges, "pins": pins}})


def timed(fn, *args):
    w0, c0 = time.perf_counter(), time.thread_time()
    out = fn(*args)
    return out, time.perf_counter() - w0, time.thread_time() - c0


def pct(x):
    x = np.asarray(x) * 1e3
    return np.percentile(x, 50), np.percentile(x, 99)


def row(name, wall, cpu):
    (w50, w99), (c50, c99) = pct(wall), pct(cpu)
    print(f"  {name:<44} wall p50 {w50:7.3f} p99 {w99:7.3f} ms   cpu p50 {c50:7.3f} p99 {c99:7.3f} ms")
    return w50, c50


def stress_states(T, seed=1):
    rng = np.random.default_rng(seed)
    K = 100
    ctr = np.array([[10.0 * (g % 5), 8.0 * (g // 5)] for g in range(10)])
    out = []
    for k in range(T):
        th = 2 * np.pi * np.arange(10) / 10 + 0.4 * k * DT
        ring = np.stack([np.cos(th), np.sin(th)], -1)
        P = (ctr[:, None, :] + 2.0 * ring[None]).reshape(K, 2) + rng.normal(0, 0.3, (K, 2))
        V = ((0.8 * np.stack([-np.sin(th), np.cos(th)], -1))[None].repeat(10, 0).reshape(K, 2)
             + rng.normal(0, 0.5, (K, 2)) + rng.normal(0, 1, (10, 1, 2)).repeat(10, 1).reshape(K, 2))
        out.append((P, V, rng.normal(0, 2, (K, 2))))
    return out


def clarabel_qp(G, b, a0, a_max):
    """min ||a - a0||^2 s.t. G a >= b, ||a|| <= a_max with Clarabel's own API (P = 2 I, q = -2 a0)."""
    import clarabel
    from scipy import sparse
    m = len(b)
    P = sparse.csc_matrix(2.0 * np.eye(2))
    q = -2.0 * a0
    A = sparse.csc_matrix(np.vstack([-G, np.zeros((1, 2)), -np.eye(2)]))
    bb = np.concatenate([-b, [a_max, 0.0, 0.0]])
    cones = [clarabel.NonnegativeConeT(m), clarabel.SecondOrderConeT(3)]
    st = clarabel.DefaultSettings()
    st.verbose = False
    sol = clarabel.DefaultSolver(P, q, A, bb, cones, st).solve()
    return np.asarray(sol.x), str(sol.status)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--ticks", type=int, default=400)
    ap.add_argument("--no-cvxpy", action="store_true")
    args = ap.parse_args()
    T = args.ticks

    # ------------------------------------------------------------------ A: closed loop
    ms = fleet100()
    des = design(ms.dyn.A, ms.dyn.B, ms.top, ms.Q, ms.R)
    flt = mission_filter(ms, DT)
    print(f"A. closed loop, 100 followers in 10 groups of 10, {T} ticks at 20 Hz, filter {flt.describe()}")
    res = simulate(ms, T * DT, DT, des=des, safety=flt)
    res0 = simulate(ms, T * DT, DT, des=des)
    lg = res.safety
    i, j = np.triu_indices(ms.top.M, 1)
    for r, nm in ((res0, "without the filter"), (res, "with the filter   ")):
        t, X = intersample(ms, r, 4)
        D = np.linalg.norm(X[:, i, :2] - X[:, j, :2], axis=2)
        late = t >= 3.0
        print(f"  {nm}: smallest distance at t = 0 {D[0].min():.3f} m, after 3 s {D[late].min():.3f} m; pairs below "
              f"r_min after 3 s {(D[late].min(axis=0) < ms.r_min).sum()}")
    print(f"  filter active on {lg.active.any(axis=1).mean() * 100:.0f} % of the ticks, {lg.active.sum(axis=1).mean():.1f} "
          f"vehicles per tick on average (max {lg.active.sum(axis=1).max()}), slack on {(lg.slack > 0).any(axis=1).sum()} ticks")

    # the same ticks again, timed: the protocol's tick, the filter, a numpy no-op
    ctrls = controllers_for(ms.dyn, ms.top, ms.formation, des.K,
                            table=FormationTable(0.0, DT, ms.formation.h(res.times), ms.formation.hdot(res.times)))
    nbrs = [list(c.weights) for c in ctrls]
    pins = [list(c.pins) for c in ctrls]

    def protocol_tick(k):
        t = float(res.times[k])
        Xk = res.X[k]
        shared = [c.shared(t, Xk[q]) for q, c in enumerate(ctrls)]
        lead = [Shared(res.XL[k, q], t) for q in range(ms.top.N)]
        return [c.control(t, Xk[q], {jj: shared[jj] for jj in nbrs[q]}, {p: lead[p] for p in pins[q]}).u
                for q, c in enumerate(ctrls)]

    A = ms.dyn.A
    Pk = [res.X[k][:, :2] for k in range(T)]
    Vk = [res.X[k][:, 2:] for k in range(T)]
    Ak = [(res.X[k] @ A.T)[:, 2:] + lg.U_nominal[k] for k in range(T)]

    def noop(P, V, A0):
        P, V, A0 = P.copy(), V.copy(), A0.copy()
        na = np.sqrt((A0 * A0).sum(axis=1))
        return A0 * np.minimum(1.0, 4.0 / np.maximum(na, 1e-300))[:, None]

    w = {"protocol": [], "filter": [], "noop": []}
    c = {"protocol": [], "filter": [], "noop": []}
    for k in range(T):
        for key, fn, a in (("protocol", protocol_tick, (k,)), ("filter", flt.filter, (Pk[k], Vk[k], Ak[k])),
                           ("noop", noop, (Pk[k], Vk[k], Ak[k]))):
            _, dw, dc = timed(fn, *a)
            w[key].append(dw)
            c[key].append(dc)
    print("  per tick:")
    (f50, f99) = pct(lg.filter_s)
    print(f"  {'filter inside simulate (SafetyLog.filter_s)':<44} wall p50 {f50:7.3f} p99 {f99:7.3f} ms")
    pw, pc = row("protocol (6), 100 AgentController.control", w["protocol"], c["protocol"])
    fw, fc = row("safety filter", w["filter"], c["filter"])
    row("numpy no-op of the same arrays", w["noop"], c["noop"])
    print(f"  protocol + filter p50: wall {pw + fw:.3f} ms (+{fw:.3f}), cpu {pc + fc:.3f} ms (+{fc:.3f}); "
          f"target +{TARGET_MS:g} ms: {'met' if max(fw, fc) <= TARGET_MS else 'NOT met'}")

    # ------------------------------------------------------------------ B: stress
    sflt = SafetyFilter(1.0, 4.0, DT, 0.2)
    cases = stress_states(T)
    print(f"\nB. stress, 100 vehicles in 10 clusters of 10, random nominal, 200 ms latency, {T} ticks, "
          f"filter {sflt.describe()}")
    ws, cs, act, slk, shares = [], [], [], [], []
    for P, V, A0 in cases:
        r, dw, dc = timed(sflt.filter, P, V, A0)
        ws.append(dw)
        cs.append(dc)
        act.append(r.active.sum())
        slk.append((r.slack > 0).sum())
        shares.append(r.shares.max())
    print(f"  {np.mean(act):.0f} vehicles active per tick, {np.mean(slk):.1f} with slack, up to {max(shares)} shares "
          f"per vehicle")
    sw, sc = row("safety filter", ws, cs)
    print(f"  target +{TARGET_MS:g} ms: {'met' if max(sw, sc) <= TARGET_MS else 'NOT met'} (cpu p50 {sc:.3f} ms)")

    # ------------------------------------------------------------------ solver: exact vs Clarabel (vs CVXPY)
    print("\nSolver: the same per-vehicle QPs (feasible ones) of 20 ticks of B")
    ctrl = np.ones(100, dtype=bool)
    t_exact, t_clar, t_cvx, diff, n, n_exact = 0.0, 0.0, 0.0, 0.0, 0, 0
    cvx = None
    if not args.no_cvxpy:
        import cvxpy as cp
        a_v, a0_p = cp.Variable(2), cp.Parameter(2)
        cvx = (cp, a_v, a0_p)
    for P, V, A0 in cases[:20]:
        r, dw, _ = timed(sflt.filter, P, V, A0)
        rows = np.flatnonzero((r.shares > 0) & (r.slack == 0))
        t_exact += dw                                      # the whole filter, every vehicle with shares
        n_exact += int(np.count_nonzero(r.shares))
        terms = sflt.terms(P, V, ctrl)
        owner, _, G, b, use = agent_constraints(terms, ctrl, A0, [0, 1], 4.0, 0.0)
        for q in rows:
            sel = (owner == q) & use
            (a, status), dw, _ = timed(clarabel_qp, G[sel], b[sel], A0[q], 4.0)
            t_clar += dw
            diff = max(diff, float(np.linalg.norm(a - r.A[q])))
            if cvx is not None:
                cp, a_v, a0_p = cvx
                a0_p.value = A0[q]
                prob = cp.Problem(cp.Minimize(cp.sum_squares(a_v - a0_p)),
                                  [cp.norm(a_v) <= 4.0, G[sel] @ a_v >= b[sel]])
                _, dw, _ = timed(prob.solve, "CLARABEL")
                t_cvx += dw
            n += 1
    ex = t_exact / max(1, n_exact)
    print(f"  {n} QPs: the exact filter {1e6 * ex:.1f} us per vehicle with shares (the whole tick, infeasible ones and "
          f"the pair search included); Clarabel API {1e6 * t_clar / n:.0f} us per QP ({t_clar / n / ex:.0f}x)"
          + (f"; CVXPY + Clarabel {1e6 * t_cvx / n:.0f} us ({t_cvx / n / ex:.0f}x)" if cvx else "")
          + f"; largest difference of the actions {diff:.2e} m/s^2")
    print(f"  at 100 vehicles with shares: Clarabel ~{100 * t_clar / n * 1e3:.0f} ms per tick"
          + (f", CVXPY ~{100 * t_cvx / n * 1e3:.0f} ms" if cvx else ""))


if __name__ == "__main__":
    main()
