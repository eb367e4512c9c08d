"""Exact solution of a linear autonomous system x' = A x on a uniform time grid.

x(k dt) = expm(A k dt) x(0) for k = 0..steps, with A large and sparse (the closed loop
I (x) A + L1 (x) B K of the error equation has M n states). scipy's ``expm_multiply``
(Al-Mohy and Higham 2011) computes this, but in interval mode it tests a norm per Taylor
term per output sample in Python; here the same truncated-Taylor scheme is organised so
that every output sample of a sub-step comes from one dense product:

* shift: A = mu I + As with mu = trace(A)/N, so exp(A t) = exp(mu t) exp(As t);
* sub-steps of length tau = j dt (j samples each) with theta = ||As tau||_1 <= THETA, or, when one
  sample step is already longer, r sub-steps tau = dt / r per sample;
* in a sub-step, with Z = x at its start and K_p = (As tau)^p Z / p! (p = 0..m, m matvecs),
  x(start + k dt) = exp(mu k dt) sum_p (k/j)^p K_p for k = 1..j: one (j, m+1) @ (m+1, N) product.

Truncation: ||sum_{p>m} (As k dt)^p / p! Z|| <= sum_{p>m} theta^p / p! ||Z||_1, which the
choice of (THETA, m) keeps below 2^-53 relative to ||Z||_1 (checked by :func:`_tail`).
"""
from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sps

__all__ = ["expm_grid"]

M_TERMS = 55              # Taylor degree per sub-step
TOL = 2.0 ** -53


def _tail(theta: float, m: int) -> float:
    """sum_{p > m} theta^p / p! (bound on the relative truncation error), by its series."""
    term = math.exp((m + 1) * math.log(theta) - math.lgamma(m + 2)) if theta > 0 else 0.0
    total, p = 0.0, m + 1
    while term > 1e-300 and term > total * 1e-17:
        total += term
        p += 1
        term *= theta / p
    return total


def _theta(m: int, tol: float = TOL) -> float:
    """Largest theta (bisection) with _tail(theta, m) <= tol."""
    lo, hi = 0.0, float(m)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _tail(mid, m) <= tol else (lo, mid)
    return lo


THETA = _theta(M_TERMS)   # ~ 11 for m = 55


def expm_grid(A, x0: np.ndarray, dt: float, steps: int) -> np.ndarray:
    """x(k dt) = expm(A k dt) x0 for k = 0..steps.

    A (N, N) sparse or dense; x0 (N,) or (N, R) (R right-hand sides at once); dt > 0 s.
    Returns (steps + 1, N) or (steps + 1, N, R).
    """
    A = sps.csr_matrix(A)
    x0 = np.asarray(x0, dtype=float)
    N = A.shape[0]
    mu = float(A.diagonal().sum()) / N if N else 0.0
    As = sps.csr_matrix(A - mu * sps.identity(N, format="csr"))
    out = np.empty((steps + 1,) + x0.shape)
    out[0] = x0
    if steps == 0 or N == 0:
        return out
    norm = float(abs(As).sum(axis=0).max()) * dt if As.nnz else 0.0     # ||As dt||_1
    if norm > THETA:
        # one sample step is too long for one Taylor polynomial: r sub-steps per sample
        j, r_sub = 1, int(math.ceil(norm / THETA))
    else:
        j, r_sub = (max(1, min(steps, int(THETA // norm))) if norm > 0 else steps), 1   # samples per sub-step
    m = M_TERMS if norm > 0 else 0
    tau = j * dt / r_sub                                                 # sub-step, ||As tau||_1 <= THETA
    Atau = As * tau
    p = np.arange(m + 1)
    W = (np.arange(1, j + 1, dtype=float)[:, None] / j) ** p[None, :]    # (j, m+1): (k/j)^p <= 1
    decay = np.exp(mu * dt * np.arange(1, j + 1))                        # (j,)
    flat = x0.reshape(N, -1)
    Kp = np.empty((m + 1,) + flat.shape)

    def taylor(Z: np.ndarray, jj: int) -> np.ndarray:
        """exp(As k tau / j) Z for k = 1..jj: (jj, N, R)."""
        Kp[0] = Z
        for r in range(1, m + 1):
            Kp[r] = (Atau @ Kp[r - 1]) / r                               # (As tau)^r Z / r!
        return np.tensordot(W[:jj], Kp, axes=(1, 0))

    q = 0
    Z = flat
    while q < steps:
        jj = min(j, steps - q)
        if r_sub == 1:
            X = taylor(Z, jj) * decay[:jj, None, None]                   # (jj, N, R)
        else:
            # the shift exp(mu tau) per sub-step, not once per sample: with a large |mu| the unshifted
            # exp(As dt) Z alone can overflow (or underflow) although the solution is representable
            step_decay = math.exp(mu * tau)
            for _ in range(r_sub):
                Z = taylor(Z, 1)[0] * step_decay
            X = Z[None]
        out[q + 1:q + 1 + jj] = X.reshape((jj,) + x0.shape)
        Z = X[-1]
        q += jj
    return out
