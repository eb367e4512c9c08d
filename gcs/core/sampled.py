"""The sampled-data loop: protocol (6) computed every dt seconds and held in between (ZOH).

A ground station (or an autopilot) runs (6) at a rate, not continuously. Over one period the
linear plant (1) gives exactly x_{k+1} = Ad x_k + Bd u_k (:func:`zoh`), so the error dynamics
of the fleet under (6) become e_{k+1} = (I_M (x) Ad + L1 (x) Bd K) e_k, whose spectral radius
decides stability (:func:`sampled_closed_loop_radius`). The paper's analysis is continuous
time; this module is where the loop that really flies is described.

Shapes: A (n, n), B (n, m), K (m, n), L1 (M, M); dt in s.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from gcs.core.dynamics import Dynamics
from gcs.core.protocol import protocol_vectorised
from gcs.core.topology import Topology

__all__ = ["zoh", "fleet_operator", "sampled_closed_loop_radius", "SampledLoop", "delayed_zoh", "laplacian_eigenvalues",
           "delayed_radius", "largest_stable_period", "SampledTrajectory", "sampled_trajectory", "sampled_track",
           "cross_shard_edges", "sharded_lifted_matrix", "sharded_radius"]


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation: Ad = expm(A dt), Bd = int_0^dt expm(A s) ds B."""
    n, m = B.shape
    Mx = np.zeros((n + m, n + m))
    Mx[:n, :n], Mx[:n, n:] = A, B
    E = sla.expm(Mx * dt)
    return E[:n, :n], E[:n, n:]


def fleet_operator(dyn: Dynamics, top: Topology, K: np.ndarray) -> np.ndarray:
    """The linear part of protocol (6) for the fleet as one matrix G (M m, M n): u = G x + c(t).

    Obtained by applying :func:`gcs.core.protocol.protocol_vectorised` to the unit vectors
    (h = dh/dt = x_0 = 0), so it is (6) by construction, not a re-derivation.
    """
    M, n, N = top.M, dyn.n, top.N
    basis = np.eye(M * n).reshape(M * n, M, n)
    Gb = protocol_vectorised(dyn, top, K, basis, np.zeros((M, n)), np.zeros((M, n)), np.zeros((N, n)))
    return Gb.reshape(M * n, -1).T


def sampled_closed_loop_radius(A: np.ndarray, B: np.ndarray, L1: np.ndarray, K: np.ndarray, dt: float) -> float:
    """Spectral radius of the sampled-data error dynamics I (x) Ad + L1 (x) Bd K (< 1: stable).

    With the Schur form L1 = U T U^*, the matrix is similar to the block-triangular
    I (x) Ad + T (x) Bd K, so its eigenvalues are those of Ad + lambda Bd K over the
    eigenvalues lambda of L1: M small eigenproblems instead of one (M n)^2 one.
    """
    Ad, Bd = zoh(A, B, dt)
    BdK = Bd @ K
    lams = np.linalg.eigvals(np.asarray(L1))
    return float(max(np.abs(np.linalg.eigvals(Ad + lam * BdK)).max() for lam in lams))


# ============================================================================ the loop that flies
#
# A ground station measures the fleet, computes (6) and sends the setpoints; the vehicle holds each
# setpoint until the next (ZOH). Between measurement and application there is a delay: the bridge
# applies on [t_k, t_k+1) the input computed from the states measured at t_k - tau, tau = delay_ticks
# periods plus a transport latency. With tau = d dt + f (0 <= f < dt) the input switches inside the
# period, at t_k + f, from u_{k-d-1} to u_{k-d}, and the plant (1) gives exactly
#     x_{k+1} = Ad x_k + B_new u_{k-d} + B_old u_{k-d-1},
#     B_new = int_0^(dt-f) expm(A s) ds B,   B_old = expm(A (dt - f)) int_0^f expm(A s) ds B.
# u_j = K delta_j + r_j is protocol (6) on the snapshot measured at t_j (delta, h, dh/dt, x_0k all at t_j).
# The tracking errors then obey, per eigenvalue lambda of L1 (Schur form, as in
# :func:`sampled_closed_loop_radius`), the augmented system z = [e_k, u_{k-1}, ..., u_{k-d-1}] with
# u_j = lambda K e_j: its spectral radius decides stability.

@dataclass(frozen=True)
class SampledLoop:
    """The sampled-data loop: period_s (s, 1/rate), the delay between measurement and application in
    periods (delay_ticks; the bridge measures one) plus a transport latency latency_s (s).

    ``share_latency_s`` (s; None: one process, nothing crosses a process boundary): the worst-case
    transport latency of the shared states z_j = x_j - h_j that cross between shards (issue 12). A
    cross-shard z_j is then at most ``share_age_s`` = share_latency_s + period_s older than the
    receiver's own measurement, and the loop uses it ``share_ticks`` = ceil(share_age_s / period_s)
    ticks old (the age rounded up to the receiver's tick grid; see :func:`sharded_lifted_matrix`)."""

    period_s: float
    delay_ticks: float = 1.0
    latency_s: float = 0.0
    share_latency_s: float | None = None
    share_age_ticks: int | None = None     # a fixed age of cross-shard z_j in ticks (None: from the latency)

    @property
    def delay_s(self) -> float:
        return self.delay_ticks * self.period_s + self.latency_s

    @property
    def share_age_s(self) -> float | None:
        """Worst-case age (s) of a cross-shard z_j at its use: transport latency + one period."""
        return None if self.share_latency_s is None else self.share_latency_s + self.period_s

    @property
    def share_ticks(self) -> int:
        """q: ticks by which a cross-shard z_j lags the receiver's own snapshot (0 without shards)."""
        if self.share_latency_s is None:
            return 0
        if self.share_age_ticks is not None:
            return int(self.share_age_ticks)
        return int(np.ceil(self.share_age_s / self.period_s - 1e-9))

    def with_share_ticks(self, q: int) -> "SampledLoop":
        """The same loop with every cross-shard z_j exactly q ticks old (0 <= q <= share_ticks: the
        ages a flight can see, each certified on its own by the preflight)."""
        return SampledLoop(self.period_s, self.delay_ticks, self.latency_s, self.share_latency_s, int(q))

    def split(self) -> tuple[int, float]:
        """(d, f): tau = d period + f with 0 <= f < period."""
        d = int(np.floor(self.delay_s / self.period_s + 1e-9))
        f = self.delay_s - d * self.period_s
        return d, (0.0 if f < 1e-12 * self.period_s else f)

    def with_period(self, period_s: float) -> "SampledLoop":
        """The same loop at another period (a fixed share_age_ticks is dropped: the age follows the latency)."""
        return SampledLoop(period_s, self.delay_ticks, self.latency_s, self.share_latency_s)


def delayed_zoh(A: np.ndarray, B: np.ndarray, loop: SampledLoop) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Ad, B_new, B_old) of the delayed ZOH recursion above (n x n, n x m, n x m)."""
    dt = loop.period_s
    _, f = loop.split()
    Ad, _ = zoh(A, B, dt)
    A1, G1 = zoh(A, B, dt - f)
    if f == 0.0:
        return Ad, G1, np.zeros_like(G1)
    _, Gf = zoh(A, B, f)
    return Ad, G1, A1 @ Gf


def laplacian_eigenvalues(top: Topology) -> np.ndarray:
    """Eigenvalues of L1, group block by group block (L1 is block triangular under A4)."""
    return np.concatenate([np.linalg.eigvals(top.L1[np.ix_(top.members(k), top.members(k))]) for k in range(top.N)])


def delayed_radius(A: np.ndarray, B: np.ndarray, lams: np.ndarray, K: np.ndarray, loop: SampledLoop) -> float:
    """Spectral radius of the delayed sampled-data error dynamics (< 1: stable), over the eigenvalues
    ``lams`` of L1: one small (n + (d+1) m) eigenproblem per eigenvalue, batched."""
    n, m = B.shape
    d, _ = loop.split()
    Ad, Bn, Bo = delayed_zoh(A, B, loop)
    lams = np.unique(np.round(np.asarray(lams, dtype=complex), 12))
    S = n + (d + 1) * m
    F = np.zeros((len(lams), S, S), dtype=complex)
    lK = lams[:, None, None] * K[None]                                  # (L, m, n): u_j = lambda K e_j
    F[:, :n, :n] = Ad
    if d == 0:
        F[:, :n, :n] += Bn @ lK
    else:
        F[:, :n, n + (d - 1) * m:n + d * m] = Bn                      # u_{k-d} sits in register d
    F[:, :n, n + d * m:n + (d + 1) * m] = Bo                          # u_{k-d-1} in register d+1
    F[:, n:n + m, :n] = lK                                            # new register 1: u_k = lambda K e_k
    for r in range(1, d + 1):                                         # shift registers down
        F[:, n + r * m:n + (r + 1) * m, n + (r - 1) * m:n + r * m] = np.eye(m)
    return float(np.abs(np.linalg.eigvals(F)).max())


def largest_stable_period(A: np.ndarray, B: np.ndarray, lams: np.ndarray, K: np.ndarray, loop: SampledLoop,
                          growth: float = 1.25, rel_tol: float = 1e-4, radius=None) -> float:
    """The period at which the delayed sampled loop loses stability, found from the loop's own period:
    periods grow (or shrink) by ``growth`` until the spectral radius crosses 1, then bisection to
    rel_tol. The scan's resolution is ``growth``: the radius is continuous in the period, so an unstable
    band narrower than that could hide between two scanned periods. inf if stable up to 1e3 s, 0 if
    unstable down to 1e-6 s. ``radius``: a function SampledLoop -> spectral radius to use instead of
    :func:`delayed_radius` over ``lams`` (e.g. :func:`sharded_radius` bound to a partition)."""
    if radius is None:
        radius = lambda lp: delayed_radius(A, B, lams, K, lp)            # noqa: E731
    rad = lambda p: radius(loop.with_period(p))                           # noqa: E731
    p = loop.period_s
    if rad(p) < 1.0:
        lo, hi = p, p * growth
        while rad(hi) < 1.0:
            lo, hi = hi, hi * growth
            if hi > 1e3:
                return np.inf
    else:
        lo, hi = p / growth, p
        while rad(lo) >= 1.0:
            lo, hi = lo / growth, lo
            if lo < 1e-6:
                return 0.0
    while hi - lo > rel_tol * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if rad(mid) < 1.0 else (lo, mid)
    return lo


# ============================================================================ shared data across shards
#
# A sharded ground station (issue 12) flies each shard's followers in its own process; follower i gets
# the z_j = x_j - h_j of an in-neighbour j of another shard over the transport, stamped with j's
# measurement time. Shards tick on a common formation clock; at its tick k, i's shard uses the newest
# z_j that has arrived, so its age a = t_k - stamp is below latency + one period. Rounded up to the tick
# grid, q = ceil((latency + period) / period) (SampledLoop.share_ticks). Protocol (6) of follower i is
# then computed at tick k from
#     delta_i(k) = sum_{j local} w_ij (z_i(k) - z_j(k)) + sum_{j cross} w_ij (z_i(k) - z_j(k - q)) + sum_k w_i0k (z_i(k) - x_0k(k)),
# i.e. u(k) = (L_loc (x) K)(x_k - h_k) + (L_c (x) K)(x_{k-q} - h_{k-q}) + (L2 (x) K) x_0(k) + r(k), with L_c the
# cross-shard entries of L1 (-w_ij) and L_loc = L1 - L_c. Only the neighbour terms are delayed, never the
# agent's own z_i nor its pins. The delayed-ZOH recursion of the loop (above) then applies u(k - d) and
# u(k - d - 1) as before. In the measured loop x are the measured states; in the reference loop (d = 0,
# f = 0) they are the reference states the protocol integrates, and the vehicles' tracking of them is
# untouched. A partition by groups (gcs.bridge.share.Partition) keeps a group and its leader in one
# shard, so every cross-shard row block is a whole zero-sum block L_fij of Assumption 6: the x_0 terms
# cancel and, in the tracking errors e = x - x_0 - h,
#     u(k) = (L_loc (x) K) e_k + (L_c (x) K) e_{k-q}.

def cross_shard_edges(W: np.ndarray, shard_of) -> np.ndarray:
    """(M, M) bool: the edges j -> i (W[i, j] != 0, W (M, M) the follower adjacency) whose ends are
    flown by different shards; ``shard_of`` (M,) the shard of each follower (any labels)."""
    lab = np.asarray(list(shard_of))
    return (np.asarray(W) != 0) & (lab[:, None] != lab[None, :])


def sharded_lifted_matrix(A: np.ndarray, B: np.ndarray, L1: np.ndarray, K: np.ndarray, loop: SampledLoop,
                          cross: np.ndarray) -> np.ndarray:
    """The exact per-edge delayed error recursion as one dense matrix F: xi_{k+1} = F xi_k with
    xi_k = [e_k, e_{k-1}, ..., e_{k-q}, u_{k-1}, ..., u_{k-d-1}] ((q+1) M n + (d+1) M m), where
    u_k = (L_loc (x) K) e_k + (L_c (x) K) e_{k-q} (the block comment above), q = loop.share_ticks,
    (d, f) = loop.split(), e_{k+1} = (I (x) Ad) e_k + (I (x) B_new) u_{k-d} + (I (x) B_old) u_{k-d-1}.
    L1 (M, M), cross (M, M) bool (:func:`cross_shard_edges`). With no cross edge or q = 0 it is the
    unsharded fleet recursion. Dense: for small fleets and tests (:func:`sharded_radius` is the cheap way)."""
    n, m = B.shape
    M = L1.shape[0]
    d, _ = loop.split()
    q = loop.share_ticks if np.any(cross) else 0
    Ad, Bn, Bo = delayed_zoh(A, B, loop)
    Lc = np.where(cross, L1, 0.0)
    Gl, Gc = np.kron(L1 - Lc, K), np.kron(Lc, K)                          # (M m, M n) each
    N, Mm = M * n, M * m
    E0 = (q + 1) * N                                                      # the u registers start here
    S = E0 + (d + 1) * Mm
    F = np.zeros((S, S))
    IAd, IBn, IBo = (np.kron(np.eye(M), X) for X in (Ad, Bn, Bo))
    u_now = np.zeros((Mm, S))                                             # u_k as a row block over xi_k
    u_now[:, :N] += Gl
    u_now[:, q * N:(q + 1) * N] += Gc
    F[:N, :N] = IAd
    if d == 0:
        F[:N] += IBn @ u_now
    else:
        F[:N, E0 + (d - 1) * Mm:E0 + d * Mm] = IBn                        # u_{k-d} sits in register d
    F[:N, E0 + d * Mm:E0 + (d + 1) * Mm] += IBo                           # u_{k-d-1} in register d+1
    for r in range(1, q + 1):                                             # e history shifts down
        F[r * N:(r + 1) * N, (r - 1) * N:r * N] = np.eye(N)
    F[E0:E0 + Mm] = u_now                                                 # new register 1: u_k
    for r in range(1, d + 1):
        F[E0 + r * Mm:E0 + (r + 1) * Mm, E0 + (r - 1) * Mm:E0 + r * Mm] = np.eye(Mm)
    return F


def sharded_radius(A: np.ndarray, B: np.ndarray, L1: np.ndarray, K: np.ndarray, loop: SampledLoop,
                   cross: np.ndarray, blocks) -> float:
    """Spectral radius of the per-edge delayed recursion (:func:`sharded_lifted_matrix`), group by group.

    ``blocks``: the members of each group (K arrays of follower indices) in which L1 (M, M) is block
    triangular (Assumption 4: the graph of groups is acyclic). Ordering xi by group, the lifted matrix
    is block triangular too: the edges between groups, delayed or not, sit below the diagonal, and the
    e-history registers they read are shifts (eigenvalue 0). So its eigenvalues are those of the groups'
    own blocks. A group whose edges stay inside one shard (always, for a partition by groups) gives
    :func:`delayed_radius` over its L1 block's eigenvalues, the unsharded figure; only a group split
    between shards needs its own lifted block. Hence, for a partition by groups, a cross-shard delay
    of any length never changes stability; it changes the trajectory (:func:`sampled_trajectory`)."""
    cross = np.asarray(cross, dtype=bool)
    rad = 0.0
    for mem in blocks:
        mem = np.asarray(mem)
        sub, cx = np.asarray(L1)[np.ix_(mem, mem)], cross[np.ix_(mem, mem)]
        if cx.any() and loop.share_ticks > 0:
            r = float(np.abs(np.linalg.eigvals(sharded_lifted_matrix(A, B, sub, K, loop, cx))).max())
        else:
            r = delayed_radius(A, B, np.linalg.eigvals(sub), K, loop)
        rad = max(rad, r)
    return rad


@dataclass
class SampledTrajectory:
    """The sampled-data loop simulated exactly: ticks (S+1,) s, X (S+1, M, n) states at the ticks,
    U (S+1, M, m) the input computed at each tick (from its measurement), and the piecewise-constant
    input actually applied: on window w = [knots[w], knots[w+1]) the input ``applied[w]`` (W, M, m)."""

    ticks: np.ndarray
    X: np.ndarray
    U: np.ndarray
    knots: np.ndarray
    Xk: np.ndarray
    applied: np.ndarray


def sampled_trajectory(dyn: Dynamics, top: Topology, K: np.ndarray, formation, x_init: np.ndarray,
                       x0_leaders: np.ndarray, loop: SampledLoop, horizon_s: float,
                       cross: np.ndarray | None = None) -> SampledTrajectory:
    """Simulate the loop that flies (delayed ZOH recursion above) over [0, horizon_s], exactly.

    Before the first measurement the vehicles hold the input computed from the t = 0 snapshot (the
    history u_j, j < 0, equals u_0). x_init (M, n), x0_leaders (N, n) at t = 0. ``cross`` (M, M) bool:
    the cross-shard edges (:func:`cross_shard_edges`), whose neighbour terms use z_j = x_j - h_j
    loop.share_ticks ticks old (block comment above; before t = 0, z_j(0))."""
    from gcs.core.dynamics import leader_states
    A, B = dyn.A, dyn.B
    dt = loop.period_s
    d, f = loop.split()
    S = int(np.ceil(horizon_s / dt - 1e-9))
    ticks = np.arange(S + 1) * dt
    H, Hd = formation.h(ticks), formation.hdot(ticks)
    XL = leader_states(A, x0_leaders, ticks)
    Ad, Bn, Bo = delayed_zoh(A, B, loop)
    M, n, m = top.M, dyn.n, dyn.m
    X = np.empty((S + 1, M, n))
    U = np.empty((S + 1, M, m))
    X[0] = x_init
    q = loop.share_ticks if cross is not None and np.any(cross) else 0
    Lc = np.where(cross, top.L1, 0.0) if q else None                  # the cross-shard entries of L1
    for k in range(S + 1):
        U[k] = protocol_vectorised(dyn, top, K, X[k], H[k], Hd[k], XL[k])
        if q:                                                           # z_j(k) -> z_j(k - q) on cross edges
            kq = max(k - q, 0)
            U[k] += (Lc @ ((X[kq] - H[kq]) - (X[k] - H[k]))) @ np.asarray(K).T
        if k < S:
            un, uo = U[max(k - d, 0)], U[max(k - d - 1, 0)]
            X[k + 1] = X[k] @ Ad.T + un @ Bn.T + uo @ Bo.T
    # windows with a constant input: [t_k, t_k + f) under u_{k-d-1}, [t_k + f, t_k+1) under u_{k-d}
    idx_new = np.maximum(np.arange(S) - d, 0)
    idx_old = np.maximum(np.arange(S) - d - 1, 0)
    if f == 0.0:
        knots, Xk, applied = ticks, X, U[idx_new]
    else:
        Af, Gf = zoh(A, B, f)
        Xmid = X[:-1] @ Af.T + U[idx_old] @ Gf.T                        # x(t_k + f)
        knots = np.empty(2 * S + 1)
        knots[0::2], knots[1::2] = ticks, ticks[:-1] + f
        Xk = np.empty((2 * S + 1, M, n))
        Xk[0::2], Xk[1::2] = X, Xmid
        applied = np.empty((2 * S, M, m))
        applied[0::2], applied[1::2] = U[idx_old], U[idx_new]
    return SampledTrajectory(ticks, X, U, knots, Xk, applied)


def sampled_track(traj: SampledTrajectory, dyn: Dynamics, dist_index) -> "Track":
    """The sampled trajectory's positions as a :class:`gcs.core.separation.Track` for certified minima:
    on each window the input is constant, so x(t_w + s) = expm(A s) x_w + Gamma(s) u_w exactly, v = C (A x + B u)
    (one-sided at the knots, where the input switches), p'' = C A x' exact at the ends, and the jerk C A^2 x'
    with x'(t_w + s) = expm(A s) x'(t_w)
    bounded by :func:`gcs.core.certificate.linear_sup_bound`."""
    import scipy.sparse as sps
    from gcs.core.certificate import linear_sup_bound
    from gcs.core.separation import Track
    A, B = dyn.A, dyn.B
    di = list(dist_index)
    kn, Xk, Ua = traj.knots, traj.Xk, traj.applied
    M, n = Xk.shape[1], Xk.shape[2]
    V0f = Xk[:-1] @ A.T + Ua @ B.T                                       # x' at window starts (W, M, n)
    V1f = Xk[1:] @ A.T + Ua @ B.T                                        # x' at window ends
    F = sps.kron(sps.identity(M), sps.csr_matrix(A), format="csr")
    A0f, A1f = V0f @ A.T, V1f @ A.T                                      # x'' = A x' (constant input)
    Y = (A0f @ A.T).reshape(len(kn) - 1, M * n)                          # x^(3) = A^2 x' at window starts
    blocks = np.arange(M)[:, None] * n + np.asarray(di)[None, :]
    jerk = linear_sup_bound(F, Y, np.diff(kn), blocks)
    cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    def evaluate(ts, win):
        ts, win = np.asarray(ts, dtype=float), np.asarray(win, dtype=int)
        s_off = ts - kn[win]
        Xq = np.empty((len(ts), M, n))
        for s_val in np.unique(s_off):
            if s_val not in cache:
                cache[s_val] = zoh(A, B, float(s_val))
            As, Gs = cache[s_val]
            sel = np.flatnonzero(s_off == s_val)
            Xq[sel] = Xk[win[sel]] @ As.T + Ua[win[sel]] @ Gs.T
        Vq = Xq @ A.T + Ua[win] @ B.T
        return Xq[..., di], Vq[..., di]
    return Track(kn, Xk[..., di], V0f[..., di], V1f[..., di], A0f[..., di], A1f[..., di], jerk, evaluate, smooth=False)
