"""Benchmark of `tvgf simulate` (issue 3): the 13-agent paper-3d-corrected scenario for 30 s.

Scenario: missions/paper-3d-corrected.yaml (10 followers, 3 leaders, n = 3; the printed
paper-3d violates (7), so its closed loop has no exact solution to measure accuracy against).

Accuracy measure: the largest absolute state error, over all followers, all 3 components and
a 0.01 s grid on [0, 30] s, against the exact solution of the paper's continuous-time closed
loop, x_i = e_i + x_0k + h_i with e(t) = expm((I (x) A + L1 (x) B K) t) e(0). States are
O(10-75) state units. For the ZOH simulator this error is its sampling deviation (the
integration itself is exact); for RK45 it is its truncation error.

Timed in the same run:
  1. RK45 (scipy.integrate.solve_ivp, default rtol 1e-3 / atol 1e-6, and rtol 1e-6) on the
     continuous closed loop, leaders in the ODE state, u from protocol_vectorised, h(t) and
     dh/dt from the exact Formation at every right-hand-side call;
  2. gcs.simulation.loop, vectorised path (protocol_vectorised, exact ZOH), dt = 0.01 s;
  3. gcs.simulation.loop, per-agent path (10 AgentControllers, what `tvgf simulate` runs), dt = 0.01 s;
  1b. RK45 with the leanest right-hand side we could write (see rk45_lean);
  4. RK45 with the per-agent controllers in the right-hand side (h served the same way: one
     vectorised Formation call per evaluation, sliced per agent), for the per-agent ratio;
  5. 1,000 Monte Carlo runs (gcs.montecarlo.run_montecarlo, the CLI's --runs 1000), batched.

    python3 benchmarks/bench_simulate.py [--skip-slow]
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from gcs.core.design import design
from gcs.mission.loader import load_mission
from gcs.simulation.montecarlo import distribution_for, run_montecarlo
from gcs.core.protocol import Shared, controllers_for, protocol_vectorised
from gcs.simulation.loop import continuous_reference, simulate

ROOT = Path(__file__).resolve().parents[1]


def rk45_vectorised(ms, des, T, t_eval, rtol, atol):
    A, B = ms.dyn.A, ms.dyn.B
    M, n, N = ms.top.M, ms.dyn.n, ms.top.N

    def f(t, y):
        X, XL = y[:M * n].reshape(M, n), y[M * n:].reshape(N, n)
        U = protocol_vectorised(ms.dyn, ms.top, des.K, X, ms.formation.h(t), ms.formation.hdot(t), XL)
        return np.concatenate([(X @ A.T + U @ B.T).ravel(), (XL @ A.T).ravel()])

    y0 = np.concatenate([ms.x_init.ravel(), ms.x0_leaders.ravel()])
    sol = solve_ivp(f, (0.0, T), y0, method="RK45", t_eval=t_eval, rtol=rtol, atol=atol)
    return sol.y[:M * n].T.reshape(len(t_eval), M, n), sol.nfev


def rk45_lean(ms, des, T, t_eval, rtol=1e-3, atol=1e-6):
    """The fastest RHS we could write for RK45: the linear part of (6) as one matrix
    (fleet_operator), Bbar precomputed; only h(t), dh/dt (exact Formation) per call.
    (A benchmark-side re-expression of (6) for the competitor, checked against the others.)"""
    from gcs.core.dynamics import input_transform
    from gcs.core.sampled import fleet_operator
    A, B = ms.dyn.A, ms.dyn.B
    M, n, N = ms.top.M, ms.dyn.n, ms.top.N
    G = fleet_operator(ms.dyn, ms.top, des.K)
    L1K, L2K = np.kron(ms.top.L1, des.K), np.kron(ms.top.L2, des.K)
    Bbar, _ = input_transform(B)
    IA, IB = np.kron(np.eye(M), A), np.kron(np.eye(M), B)

    def f(t, y):
        x, xl = y[:M * n], y[M * n:]
        h, hd = ms.formation.h(t), ms.formation.hdot(t)
        u = G @ x - L1K @ h.ravel() + L2K @ xl - ((h @ A.T - hd) @ Bbar.T).ravel()
        return np.concatenate([IA @ x + IB @ u, (xl.reshape(N, n) @ A.T).ravel()])

    y0 = np.concatenate([ms.x_init.ravel(), ms.x0_leaders.ravel()])
    sol = solve_ivp(f, (0.0, T), y0, method="RK45", t_eval=t_eval, rtol=rtol, atol=atol)
    return sol.y[:M * n].T.reshape(len(t_eval), M, n), sol.nfev


def rk45_agents(ms, des, T, t_eval):
    A, B = ms.dyn.A, ms.dyn.B
    M, n, N = ms.top.M, ms.dyn.n, ms.top.N
    ctrls = controllers_for(ms.dyn, ms.top, ms.formation, des.K)
    cur = {}
    for c in ctrls:
        c.h = (lambda i: (lambda t: (cur["H"][i], cur["Hd"][i])))(c.index)

    def f(t, y):
        X, XL = y[:M * n].reshape(M, n), y[M * n:].reshape(N, n)
        cur["H"], cur["Hd"] = ms.formation.h(t), ms.formation.hdot(t)
        sh = [c.shared(t, X[i]) for i, c in enumerate(ctrls)]
        ld = [Shared(XL[q], t) for q in range(N)]
        U = np.stack([c.control(t, X[i], {j: sh[j] for j in c.weights}, {q: ld[q] for q in c.pins}).u
                      for i, c in enumerate(ctrls)])
        return np.concatenate([(X @ A.T + U @ B.T).ravel(), (XL @ A.T).ravel()])

    y0 = np.concatenate([ms.x_init.ravel(), ms.x0_leaders.ravel()])
    sol = solve_ivp(f, (0.0, T), y0, method="RK45", t_eval=t_eval)
    return sol.y[:M * n].T.reshape(len(t_eval), M, n), sol.nfev


def timed(fn, repeat=1):
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--skip-slow", action="store_true", help="skip the per-agent RK45 run")
    args = ap.parse_args()
    ms = load_mission(ROOT / "missions" / "paper-3d-corrected.yaml")
    des = design(ms.dyn.A, ms.dyn.B, ms.top, ms.Q, ms.R)
    T, dt = 30.0, 0.01
    grid = np.round(np.arange(0, 3001) * 0.01, 10)
    ref = continuous_reference(ms, des, ms.x_init, ms.x0_leaders, grid)
    print(f"scenario: {ms.name}, {ms.top.M} followers + {ms.top.N} leaders, n = {ms.dyn.n}, {T:g} s")
    print("accuracy: max |x - x_exact| over followers, components and a 0.01 s grid "
          "(exact continuous closed loop; states up to ~75 units)\n")

    rows = []
    t_rk, (X_rk, nfev) = timed(lambda: rk45_vectorised(ms, des, T, grid, 1e-3, 1e-6))
    rows.append(("RK45 rtol 1e-3 (default), vectorised", t_rk, np.abs(X_rk - ref).max(), f"{nfev} f-evals"))
    t_rk6, (X_rk6, nfev6) = timed(lambda: rk45_vectorised(ms, des, T, grid, 1e-6, 1e-9))
    rows.append(("RK45 rtol 1e-6, vectorised", t_rk6, np.abs(X_rk6 - ref).max(), f"{nfev6} f-evals"))
    t_rl, (X_rl, nfl) = timed(lambda: rk45_lean(ms, des, T, grid), repeat=2)
    rows.append(("RK45 rtol 1e-3, lean RHS (fastest)", t_rl, np.abs(X_rl - ref).max(), f"{nfl} f-evals"))
    t_v, rv = timed(lambda: simulate(ms, T, dt, des=des, path="vectorised"), repeat=5)
    rows.append((f"ZOH dt={dt:g}, vectorised", t_v, np.abs(rv.X - ref).max(), f"{len(rv.times) - 1} steps"))
    t_v3, rv3 = timed(lambda: simulate(ms, T, 0.02, des=des, path="vectorised"), repeat=5)
    err3, err_rk_on3 = np.abs(rv3.X - ref[::2]).max(), np.abs(X_rl[::2] - ref[::2]).max()
    rows.append(("ZOH dt=0.02, vectorised", t_v3, err3, f"{len(rv3.times) - 1} steps; RK45 on this grid: {err_rk_on3:.3g}"))
    t_v2, rv2 = timed(lambda: simulate(ms, T, 0.001, des=des, path="vectorised"))
    rows.append(("ZOH dt=0.001, vectorised", t_v2, np.abs(rv2.X[::10] - ref).max(), f"{len(rv2.times) - 1} steps"))
    t_a, ra = timed(lambda: simulate(ms, T, dt, des=des), repeat=2)
    rows.append((f"ZOH dt={dt:g}, per-agent (tvgf simulate)", t_a, np.abs(ra.X - ref).max(), f"{len(ra.times) - 1} steps"))
    if not args.skip_slow:
        t_ra, (X_ra, nfa) = timed(lambda: rk45_agents(ms, des, T, grid))
        rows.append(("RK45 rtol 1e-3, per-agent", t_ra, np.abs(X_ra - ref).max(), f"{nfa} f-evals"))
    print(f"{'method':<42} {'time (s)':>9} {'max error':>10}  notes")
    for name, t, err, note in rows:
        print(f"{name:<42} {t:>9.3f} {err:>10.3g}  {note}")
    print(f"\nspeed-up, vectorised ZOH vs lean RK45 (default tol):       {t_rl / t_v:7.1f}x "
          f"(error {np.abs(rv.X - ref).max():.3g} vs {np.abs(X_rl - ref).max():.3g})")
    print(f"speed-up, vectorised ZOH dt=0.02 vs lean RK45:             {t_rl / t_v3:7.1f}x "
          f"(error {err3:.3g} vs {err_rk_on3:.3g} on the 0.02 s grid)")
    print(f"speed-up, vectorised ZOH vs vectorised RK45 (default tol): {t_rk / t_v:7.1f}x")
    print(f"speed-up, per-agent ZOH vs vectorised RK45 (default tol):  {t_rk / t_a:7.1f}x")
    if not args.skip_slow:
        print(f"speed-up, per-agent ZOH vs per-agent RK45 (default tol):   {t_ra / t_a:7.1f}x")

    dist = distribution_for(ms, "slots", [0.5, 0.1, 0.5])
    t_mc, mc = timed(lambda: run_montecarlo(ms, des, 1000, 0, dist))
    s = mc.summary(ms.r_min, ms.top.group_names)
    print(f"\nMonte Carlo, 1000 runs ({dist.describe()}), 601 samples over {T:g} s: {t_mc:.2f} s "
          f"(target < 10 s); (10) holds {s['paper_condition_holds']}, collision-free "
          f"{s['prediction_collision_free']}, rechecked {s['runs_rechecked_with_refinement']}")
    dist2 = distribution_for(ms, "slots", [5.0, 1.0, 5.0])
    t_mc2, _ = timed(lambda: run_montecarlo(ms, des, 1000, 0, dist2))
    print(f"Monte Carlo, 1000 runs ({dist2.describe()}): {t_mc2:.2f} s")


if __name__ == "__main__":
    main()
