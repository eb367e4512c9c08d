"""Algorithm 1, Step 3: the Riccati matrix P of (9), the diagonal D of Lemma 2, gamma and K.

    P A + A^T P - P B R^-1 B^T P + Q = 0          (9); the paper has Q = I, R = I
    D = diag(d_i) > 0 with S = D L1 + L1^T D > 0   (Lemma 2)
    gamma = lambda_max(D, S)                       the smallest gamma with gamma S >= D (Loewner)
    K = -gamma R^-1 B^T P                          (m, n)

Which gamma. The proof's step (16) needs delta^T ((gamma S - D) (x) P B R^-1 B^T P) delta >= 0,
i.e. the matrix inequality gamma S >= D, whose smallest solution is the largest generalized
eigenvalue lambda_max(D, S) = lambda_max(S^-1/2 D S^-1/2) = 1 / lambda_min(D^-1/2 S D^-1/2)
(:func:`gamma_gevp`). Algorithm 1 prints gamma = lambda_max(D) / lambda_min(S) (:func:`gamma_of`,
"lambda_min" of D in the OCR is lambda_max), which also satisfies the inequality but is larger:
it is kept as a reported figure (``Design.gamma_printed``).

Which D. gamma_gevp is invariant under scaling D, and the design picks the D with the smallest
gamma_gevp among: the block construction and classical candidates (:func:`best_D`), their
refinement by L-BFGS-B on log d (:func:`optimise_D`, up to OPTIMISE_D_MAX_FOLLOWERS), and, up to
SDP_MAX_FOLLOWERS followers, the optimum of the generalized eigenvalue problem
"minimise gamma over diagonal D > 0 with gamma S(D) >= D" solved as a quasi-convex problem:
bisection on gamma, each step one semidefinite feasibility problem (CVXPY with the Clarabel
solver, :func:`sdp_D`). Whatever the solver returns, gamma is recomputed exactly from D, so an
inaccurate solve can only cost gentleness, never soundness.

The closed loop of the tracking errors is e' = (I_M (x) A + L1 (x) B K) e (eq. (13)
written for e); :func:`design` checks it is Hurwitz.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs.core.topology import Topology

__all__ = ["Design", "riccati", "lemma2_D", "best_D", "gamma_of", "gamma_gevp", "optimise_D", "sdp_D", "design",
           "closed_loop_matrix", "closed_loop_eigenvalues", "SDP_MAX_FOLLOWERS"]


@dataclass(frozen=True)
class Design:
    """Result of Algorithm 1 (Step 3).

    P : (n, n) Riccati solution, K : (m, n) gain, gamma : float = lambda_max(D, S) (the smallest
    gamma with gamma S >= D, what the proof's (16) needs), D : (M,) diagonal of D (max 1),
    S : (M, M) = D L1 + L1^T D (a numpy array up to DENSE_MAX followers, scipy CSR above), riccati_residual : max |residual of (9)|,
    max_real_eig : the largest real part of the eigenvalues of I (x) A + L1 (x) B K,
    gamma_printed : lambda_max(D) / lambda_min(S) for the same D (Algorithm 1 as printed),
    D_method : which construction gave D ("sdp", "lbfgsb" or "construction").
    """

    P: np.ndarray
    K: np.ndarray
    gamma: float
    D: np.ndarray
    S: object                       # (M, M) np.ndarray, or a scipy.sparse matrix for large M
    riccati_residual: float
    max_real_eig: float
    S_eigs: tuple[float, float] = (float("nan"), float("nan"))   # (lambda_min, lambda_max) of S
    gamma_printed: float = float("nan")
    D_method: str = "construction"

    @property
    def hurwitz(self) -> bool:
        return self.max_real_eig < 0.0


def riccati(A: np.ndarray, B: np.ndarray, Q: np.ndarray | None = None, R: np.ndarray | None = None):
    """P of eq. (9) with python-control's CARE solver; returns (P, max |residual|).

    python-control is imported here, not at module level: importing it costs about 1 s
    (it loads scipy.signal), which every ``tvgf`` command would otherwise pay."""
    import control
    n, m = B.shape
    Q = np.eye(n) if Q is None else Q
    R = np.eye(m) if R is None else R
    P, _, _ = control.care(A, B, Q, R)
    P = 0.5 * (P + P.T)
    res = P @ A + A.T @ P - P @ B @ np.linalg.solve(R, B.T) @ P + Q
    return P, float(np.abs(res).max())


DENSE_MAX = 400


def pd_factor(S):
    """Sparse proof that a symmetric matrix is positive definite, and its factorisation.

    SuperLU with a symmetric fill-reducing ordering and diagonal pivots only gives
    P S P^T = L U with U = D L^T; S > 0 exactly when every pivot d_i > 0 (Sylvester's
    criterion on P S P^T, whose leading minors are products of the d_i). Returns the
    factorisation (its ``solve`` applies S^-1) or None when S is not positive definite
    (a non-positive or zero pivot, or a row exchange).
    """
    import scipy.sparse as sps
    from scipy.sparse.linalg import splu
    try:
        lu = splu(sps.csc_matrix(S), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                  options={"SymmetricMode": True})
    except RuntimeError:                     # exactly singular
        return None
    if not np.array_equal(lu.perm_r, lu.perm_c) or not np.all(lu.U.diagonal() > 0):
        return None
    return lu


def sym_extreme_eigs(S, need_max: bool = True, factor=None) -> tuple[float, float]:
    """(lambda_min, lambda_max) of a symmetric matrix: dense up to DENSE_MAX rows; above,
    a sparse factorisation proves positive definiteness (:func:`pd_factor`), ARPACK
    shift-invert at 0 with that factorisation gives lambda_min and Lanczos lambda_max
    (dense eigvalsh when S is indefinite or ARPACK fails). ``need_max=False`` skips
    lambda_max (returned as nan) on the sparse path; ``factor``: a :func:`pd_factor` of S already made."""
    import scipy.sparse as sps
    n = S.shape[0]
    if n <= DENSE_MAX:
        Sd = S.toarray() if sps.issparse(S) else S
        w = np.linalg.eigvalsh(0.5 * (Sd + Sd.T))
        return float(w[0]), float(w[-1])
    from scipy.sparse.linalg import ArpackNoConvergence, LinearOperator, eigsh
    Ss = sps.csc_matrix(S)
    Ss = sps.csc_matrix(0.5 * (Ss + Ss.T))
    lu = factor if factor is not None else pd_factor(Ss)
    if lu is None:
        w = np.linalg.eigvalsh(Ss.toarray())
        return float(w[0]), float(w[-1])
    try:
        inv = LinearOperator(Ss.shape, matvec=lu.solve, dtype=float)
        lo = eigsh(Ss, k=1, sigma=0.0, which="LM", OPinv=inv, tol=1e-12, return_eigenvectors=False)[0]
        hi = (eigsh(Ss, k=1, which="LA", tol=1e-10, maxiter=50 * n, return_eigenvectors=False)[0]
              if need_max else np.nan)
        return float(lo), float(hi)
    except (ArpackNoConvergence, RuntimeError):
        w = np.linalg.eigvalsh(Ss.toarray())
        return float(w[0]), float(w[-1])


def _mmatrix_weights(L: np.ndarray) -> np.ndarray:
    """Diagonal d > 0 with diag(d) L + L^T diag(d) > 0 for a nonsingular M-matrix L.

    The classical construction: theta = L^-1 1, xi = L^-T 1, d_i = xi_i / theta_i.
    """
    one = np.ones(L.shape[0])
    theta = np.linalg.solve(L, one)
    xi = np.linalg.solve(L.T, one)
    return xi / theta


def _solve_columns(G, cols: np.ndarray) -> np.ndarray:
    """Columns ``cols`` of G^-1 (G symmetric positive definite, dense or sparse), sparse LU when G is large."""
    import scipy.sparse as sps
    rhs = np.zeros((G.shape[0], len(cols)))
    rhs[cols, np.arange(len(cols))] = 1.0
    if G.shape[0] <= DENSE_MAX:
        return np.linalg.solve(G.toarray() if sps.issparse(G) else G, rhs)
    from scipy.sparse.linalg import splu
    return splu(sps.csc_matrix(G), permc_spec="MMD_AT_PLUS_A").solve(rhs)


def lemma2_D(top: Topology) -> np.ndarray:
    """A diagonal D > 0 with D L1 + L1^T D > 0 that exists under Assumptions 4-6 (Lemma 2).

    With negative inter-group weights L1 is not an M-matrix, so the classical
    construction is applied per group to the diagonal blocks L_fk (which are
    nonsingular M-matrices under A5), and the groups are then weighted
    epsilon_k, upstream first: with G the already-built leading block and X the
    coupling rows D_k L_fk,s, the Schur complement epsilon_k (S_k - epsilon_k X G^-1 X^T)
    stays positive definite for epsilon_k = min(1, lambda_min(S_k) / (2 lambda_max(X G^-1 X^T))).
    Returns the diagonal (M,).
    """
    import scipy.sparse as sps
    L1, L1s = top.L1, top.L1_sparse
    d = np.zeros(top.M)
    done: list[int] = []
    for k in top.group_order():
        mem = top.members(k)
        Lk = L1[np.ix_(mem, mem)]
        dk = _mmatrix_weights(Lk)
        Sk = dk[:, None] * Lk + Lk.T * dk[None, :]
        eps = 1.0
        if done:
            X = dk[:, None] * L1[np.ix_(mem, done)]
            cols = np.flatnonzero(np.any(X != 0, axis=0))     # the few upstream followers heard
            if len(cols):
                Dd = sps.diags(d[done])
                Ldd = L1s[done][:, done]
                G = Dd @ Ldd + Ldd.T @ Dd
                # X G^-1 X^T needs G^-1 only on the columns X touches
                Ginv_cols = _solve_columns(G, cols)            # (len(done), len(cols))
                Xc = X[:, cols]
                Z = Xc @ Ginv_cols[cols, :] @ Xc.T
                zmax = np.linalg.eigvalsh(0.5 * (Z + Z.T)).max()
                if zmax > 0:
                    eps = min(1.0, np.linalg.eigvalsh(Sk).min() / (2.0 * zmax))
        d[mem] = eps * dk
        done.extend(int(i) for i in mem)
    return d / d.max()


def _S(top: Topology, d: np.ndarray):
    """S = D L1 + L1^T D, dense for small M, sparse CSR above DENSE_MAX."""
    import scipy.sparse as sps
    if top.M <= DENSE_MAX:
        L1 = top.L1
        return d[:, None] * L1 + L1.T * d[None, :]
    L1s = top.L1_sparse
    Dg = sps.diags(d)
    return sps.csr_matrix(Dg @ L1s + L1s.T @ Dg)


def gamma_of(L1: np.ndarray, d: np.ndarray, top: Topology | None = None) -> float:
    """gamma = lmax(D) / lmin(D L1 + L1^T D) of Algorithm 1, inf if D L1 + L1^T D is not > 0."""
    if np.any(d <= 0) or not np.all(np.isfinite(d)):
        return np.inf
    S = _S(top, d) if top is not None else d[:, None] * L1 + L1.T * d[None, :]
    factor = None
    if S.shape[0] > DENSE_MAX:
        factor = pd_factor(S)
        if factor is None:
            return np.inf
    lo, _ = sym_extreme_eigs(S, need_max=False, factor=factor)
    return float(d.max() / lo) if lo > 0 else np.inf


def best_D(top: Topology) -> np.ndarray:
    """The candidate D of Lemma 2 with the smallest gamma.

    Candidates: the block construction :func:`lemma2_D` (always valid under A4-A6, but its
    group weights shrink geometrically along a deep chain of groups), D = I (valid when the
    inter-group coupling is weak), and the classical d = (L1^-T 1) / (L1^-1 1) applied to
    the whole L1 when both vectors are positive.
    """
    from scipy.sparse.linalg import splu
    L1 = top.L1
    cands = [lemma2_D(top), np.ones(top.M)]
    try:
        one = np.ones(top.M)
        if top.M > DENSE_MAX:
            lu = splu(top.L1_sparse.tocsc())
            theta, xi = lu.solve(one), lu.solve(one, trans="T")
        else:
            theta, xi = np.linalg.solve(L1, one), np.linalg.solve(L1.T, one)
        if np.all(theta > 0) and np.all(xi > 0):
            cands.append(xi / theta)
    except (np.linalg.LinAlgError, RuntimeError):
        pass
    scored = [(gamma_of(L1, c, top), q) for q, c in enumerate(cands)]
    g, q = min(scored)
    if not np.isfinite(g):
        return cands[0] / cands[0].max()
    return cands[q] / cands[q].max()


def gamma_gevp(L1, d: np.ndarray, top: Topology | None = None) -> float:
    """gamma = lambda_max(D, S) = 1 / lambda_min(D^-1/2 S D^-1/2), S = D L1 + L1^T D: the smallest gamma
    with gamma S >= D (Loewner order), which is what the proof's step (16) needs; inf if S is not > 0.

    D^-1/2 S D^-1/2 = X + X^T with X = D^1/2 L1 D^-1/2 (a diagonal similarity of L1), so gamma does not
    depend on the scale of D. Dense up to DENSE_MAX followers, sparse (factorisation + ARPACK) above."""
    if np.any(d <= 0) or not np.all(np.isfinite(d)):
        return np.inf
    r = np.sqrt(d)
    if top is not None and top.M > DENSE_MAX:
        import scipy.sparse as sps
        Ls = top.L1_sparse
        X = sps.diags(r) @ Ls @ sps.diags(1.0 / r)
        Ssc = sps.csr_matrix(X + X.T)
        factor = pd_factor(Ssc)
        if factor is None:
            return np.inf
        lo, _ = sym_extreme_eigs(Ssc, need_max=False, factor=factor)
    else:
        L1 = top.L1 if top is not None else np.asarray(L1)
        X = r[:, None] * L1 / r[None, :]
        lo = np.linalg.eigvalsh(X + X.T)[0]
    return float(1.0 / lo) if lo > 0 else np.inf


def optimise_D(L1: np.ndarray, d0: np.ndarray, maxiter: int = 150) -> np.ndarray:
    """Refine D to make gamma_gevp small (gentler gains K): L-BFGS-B on u = log d.

    With X = D^1/2 L1 D^-1/2 and M(u) = X + X^T, 1/gamma = lambda_min(M(u)); for its unit eigenvector v,
    d lambda_min / d u_k = v_k ((X v)_k - (X^T v)_k) (where lambda_min is simple). gamma_gevp does not
    depend on the scale of d; u is bounded to [log D_RATIO_MIN, 0] (the infimum is often approached only as
    downstream groups' weights go to 0, which would make the Lyapunov certificates of those groups
    useless). Returns the better of d0 and the optimum, normalised to max 1.
    """
    from scipy.optimize import minimize
    L1 = np.asarray(L1)

    def neg_lmin(u):
        r = np.exp(0.5 * u)
        X = r[:, None] * L1 / r[None, :]
        w, V = np.linalg.eigh(X + X.T)
        v = V[:, 0]
        return -w[0], -v * (X @ v - X.T @ v)

    x0 = d0 / d0.max()
    u0 = np.log(np.clip(x0, 1e-13, None))
    u0 = np.clip(u0 - u0.max(), np.log(D_RATIO_MIN), 0.0)
    res = minimize(neg_lmin, u0, jac=True, method="L-BFGS-B", bounds=[(np.log(D_RATIO_MIN), 0.0)] * len(u0),
                   options={"maxiter": maxiter})
    d = np.exp(res.x - res.x.max())
    best = d if gamma_gevp(L1, d) < gamma_gevp(L1, x0) else x0
    return best / best.max()


D_RATIO_MIN = 1e-6             # smallest d_i / max d allowed by the refinement
SDP_MAX_FOLLOWERS = 60          # the SDP takes ~0.5 s at 60 followers (15 Clarabel solves), ~7 s at 150
SDP_REL_TOL = 1e-4


def sdp_D(L1: np.ndarray, d0: np.ndarray, rel_tol: float = SDP_REL_TOL, max_solves: int = 40) -> tuple[np.ndarray, int]:
    """D minimising gamma_gevp: the generalized eigenvalue problem min gamma s.t. gamma S(D) >= D, D > 0
    diagonal, solved by bisection on gamma (it is quasi-convex).

    For a fixed gamma, "exists d >= 0, sum d = M, with gamma S(d) - D >= s I for some s > 0" is a
    semidefinite program (maximise s; CVXPY + Clarabel). A feasible d proves gamma_gevp(d) <= gamma, and
    the exact gamma_gevp(d) (usually much lower) becomes the new upper end; an infeasible gamma is a
    lower end. Starts from d0 (upper end gamma_gevp(d0)) and stops at relative width rel_tol.
    Returns (d normalised to max 1, number of SDP solves). Falls back to d0 if the solver fails.
    """
    import cvxpy as cp
    L1 = np.asarray(L1)
    M = L1.shape[0]
    best = d0 / d0.max()
    hi = gamma_gevp(L1, best)
    if not np.isfinite(hi):
        return best, 0
    lo = hi / 8.0
    d = cp.Variable(M)
    s = cp.Variable()
    g = cp.Parameter(nonneg=True)
    E = cp.diag(d) @ L1
    Z = g * (E + E.T) - cp.diag(d) - s * np.eye(M)
    prob = cp.Problem(cp.Maximize(s), [0.5 * (Z + Z.T) >> 0, d >= 0, cp.sum(d) == M, s <= 1.0])
    solves = 0
    while hi - lo > rel_tol * hi and solves < max_solves:
        mid = np.sqrt(lo * hi) if hi > 1.5 * lo else 0.5 * (lo + hi)
        g.value = mid
        try:
            prob.solve(solver=cp.CLARABEL)
        except cp.error.SolverError:
            break
        solves += 1
        if prob.status in ("optimal", "optimal_inaccurate") and s.value is not None and s.value > 0:
            dv = np.clip(np.asarray(d.value, dtype=float), 0.0, None)
            gv = gamma_gevp(L1, dv) if np.all(dv > 0) else np.inf
            if gv < hi:
                hi, best = gv, dv / dv.max()
            else:
                hi = mid if mid < hi else hi                 # the certificate at mid holds for dv (up to the solver)
        elif prob.status in ("infeasible", "optimal", "optimal_inaccurate"):
            if mid <= lo * (1 + 1e-12):
                break
            lo = mid
        else:
            break
    return best, solves


SDP_CONDITIONING_SLACK = 1e-3   # gamma may exceed the bisection's best by 0.1 % to get a D with entries of one order


def _well_conditioned(L1: np.ndarray, d_best: np.ndarray, gamma_max: float) -> np.ndarray:
    """Among the D with gamma_gevp(D) <= gamma_max, one whose smallest entry is largest (max d = 1):
    maximise t s.t. gamma_max S(d) >= D, t <= d_i <= 1 (one SDP). The optimum D of the generalized
    eigenvalue problem is not unique and the bisection may end on a badly scaled one; a D with
    entries of one order keeps lambda_min(S) and lambda_min(L1^T D L1), hence the paper's (10) and the
    Lyapunov certificates, meaningful. Returns d_best if the solve fails or does not meet gamma_max."""
    import cvxpy as cp
    M = L1.shape[0]
    d = cp.Variable(M)
    t = cp.Variable()
    E = cp.diag(d) @ L1
    Z = gamma_max * (E + E.T) - cp.diag(d)
    prob = cp.Problem(cp.Maximize(t), [0.5 * (Z + Z.T) >> 0, d >= t, d <= 1.0])
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.error.SolverError:
        return d_best
    if d.value is None or prob.status not in ("optimal", "optimal_inaccurate"):
        return d_best
    dv = np.asarray(d.value, dtype=float)
    if not np.all(dv > 0) or gamma_gevp(L1, dv) > gamma_max * (1.0 + 1e-6):    # solver tolerance
        return d_best
    return dv / dv.max()


def closed_loop_matrix(A: np.ndarray, B: np.ndarray, K: np.ndarray, L1: np.ndarray) -> np.ndarray:
    """I_M (x) A + L1 (x) B K, the (Mn, Mn) matrix of e' (and of delta' in (13))."""
    M = L1.shape[0]
    return np.kron(np.eye(M), A) + np.kron(L1, B @ K)


def closed_loop_eigenvalues(A: np.ndarray, B: np.ndarray, K: np.ndarray, top: Topology) -> np.ndarray:
    """Eigenvalues of I (x) A + L1 (x) B K without forming the (Mn, Mn) matrix.

    They are the eigenvalues of A + lambda B K over the eigenvalues lambda of L1
    (Schur-triangularise L1), and under A4 L1 is block triangular, so lambda runs
    over the eigenvalues of the diagonal blocks L_fk.
    """
    L1 = top.L1
    lams = np.concatenate([np.linalg.eigvals(L1[np.ix_(top.members(k), top.members(k))])
                           for k in range(top.N)])
    BK = B @ K
    return np.concatenate([np.linalg.eigvals(A + lam * BK) for lam in lams])


OPTIMISE_D_MAX_FOLLOWERS = 120


def design(A: np.ndarray, B: np.ndarray, top: Topology,
           Q: np.ndarray | None = None, R: np.ndarray | None = None, optimise: bool | None = None,
           sdp: bool | None = None) -> Design:
    """Algorithm 1, Step 3, for a topology that meets Assumptions 4-6.

    D: the best of :func:`best_D`, the SDP optimum (:func:`sdp_D`, by default up to SDP_MAX_FOLLOWERS
    followers, or as ``sdp`` says) or else its L-BFGS-B refinement (:func:`optimise_D`, by default up
    to OPTIMISE_D_MAX_FOLLOWERS followers, or as ``optimise`` says), by gamma_gevp. Then
    gamma = lambda_max(D, S) (the smallest gamma with gamma S >= D) and K = -gamma R^-1 B^T P.
    """
    m = B.shape[1]
    R_ = np.eye(m) if R is None else R
    P, res = riccati(A, B, Q, R_)
    d = best_D(top)
    cands = [("construction", d)]
    use_sdp = bool(sdp or (sdp is None and top.M <= SDP_MAX_FOLLOWERS))
    if optimise or (optimise is None and not use_sdp and top.M <= OPTIMISE_D_MAX_FOLLOWERS):
        d = optimise_D(top.L1, d)
        cands.append(("lbfgsb", d))
    if use_sdp:
        d_sdp, _ = sdp_D(top.L1, min(cands, key=lambda c: gamma_gevp(top.L1, c[1], top))[1])
        cands.append(("sdp", d_sdp))
        g_all = min(gamma_gevp(top.L1, c, top) for _, c in cands)
        cands.append(("sdp", _well_conditioned(top.L1, d_sdp, g_all * (1.0 + 0.9 * SDP_CONDITIONING_SLACK))))
    gammas = [gamma_gevp(top.L1, c, top) for _, c in cands]
    g_best = min(gammas)
    # within SDP_CONDITIONING_SLACK of the smallest gamma, the D whose smallest entry is largest
    ok = [q for q, g in enumerate(gammas) if g <= g_best * (1.0 + SDP_CONDITIONING_SLACK)]
    q = max(ok, key=lambda q: cands[q][1].min() / cands[q][1].max())
    gamma = gammas[q]
    method, d = cands[q]
    d = d / d.max()
    S = _S(top, d)
    lam_min_S, lam_max_S = sym_extreme_eigs(S)
    K = -gamma * np.linalg.solve(R_, B.T @ P)
    eigs = closed_loop_eigenvalues(A, B, K, top)
    return Design(P=P, K=K, gamma=float(gamma), D=d, S=S, riccati_residual=res,
                  max_real_eig=float(eigs.real.max()), S_eigs=(lam_min_S, lam_max_S),
                  gamma_printed=float(d.max() / lam_min_S), D_method=method)
