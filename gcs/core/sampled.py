"""The sampled-data loop: protocol (6) computed every dt seconds and held in between (ZOH).

A ground station (or an autopilot) runs (6) at a rate, not continuously. Over one period the
linear plant (1) gives exactly x_{k+1} = Ad x_k + Bd u_k (:func:`zoh`), so the error dynamics
of the fleet under (6) become e_{k+1} = (I_M (x) Ad + L1 (x) Bd K) e_k, whose spectral radius
decides stability (:func:`sampled_closed_loop_radius`). The paper's analysis is continuous
time; this module is where the loop that really flies is described.

Shapes: A (n, n), B (n, m), K (m, n), L1 (M, M); dt in s.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from gcs.core.dynamics import Dynamics
from gcs.core.protocol import protocol_vectorised
from gcs.core.topology import Topology

__all__ = ["zoh", "fleet_operator", "sampled_closed_loop_radius"]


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
