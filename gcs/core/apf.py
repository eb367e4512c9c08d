"""Artificial-potential-field (APF) baseline: protocol (6) plus the classic repulsive term.

The alternative a user would otherwise pick (the paper's Section 4.1.3 / Fig. 8(c)
compares against it without giving its parameters). Follower i applies

    u_i = K delta_i + r_i + G F_i,                                                (6) + APF

where K delta_i + r_i is exactly protocol (6) (computed by the same
:class:`gcs.protocol.AgentController` as ``tvgf simulate`` and ``tvgf fly``) and F_i is
Khatib's FIRAS repulsion (1986) from every other follower j closer than the influence
radius rho_0, measured in the distance components p = x[dist_index]:

    U_ij = 1/2 eta (1/d_ij - 1/rho_0)^2          for d_ij = ||p_i - p_j|| < rho_0, else 0,
    F_i  = -grad_{p_i} sum_j U_ij = sum_j eta (1/d_ij - 1/rho_0) / d_ij^2 * (p_i - p_j) / d_ij.

``G`` maps a "force" on the distance components onto the input: with C the selector of
the distance components and r the smallest integer with C A^(r-1) B != 0 (the relative
degree), G = pinv(C A^(r-1) B). For the uav model (positions, r = 2) G = I: the repulsion
is an acceleration; for paper-3d (distance = the whole state, r = 1) G = [0 0 1], only
the actuated third state is pushed. The magnitude of G F_i is clipped to ``u_max`` (the
1/d^3 singularity would otherwise ask for unbounded inputs at contact).

Defaults (:meth:`ApfParams.default`): rho_0 = 2 r_min; eta and u_max scaled to the inputs
protocol (6) itself uses on the mission's model: paper-3d (inputs O(1e3) when (10) is
violated) eta = 1e4, u_max = 1e4; uav (accelerations, m/s^2) eta = 20 m^3/s^2, u_max =
20 m/s^2. Units of eta: distance^3 x (input units) so that G F_i is in input units. They are
documented choices, not the paper's (which gives none); ``--apf-radius``, ``--apf-gain``,
``--apf-umax`` change them. On paper-3d-corrected's Fig. 8 case (``--compare``) eta = 1e5
with rho_0 = 4 r_min does avoid the collision, at about ten times the control effort.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ApfParams", "input_map", "repulsion", "repulsion_input"]


@dataclass(frozen=True)
class ApfParams:
    """Repulsion parameters: influence radius rho_0 (distance units), gain eta, input clip."""

    radius: float
    gain: float = 1e4
    u_max: float = 1e4

    @classmethod
    def default(cls, r_min: float, preset: str = "paper-3d") -> "ApfParams":
        if preset == "uav":
            return cls(radius=2.0 * r_min, gain=20.0, u_max=20.0)
        return cls(radius=2.0 * r_min, gain=1e4, u_max=1e4)


def input_map(A: np.ndarray, B: np.ndarray, dist_index: list[int], tol: float = 1e-12) -> np.ndarray:
    """G = pinv(C A^(r-1) B), (m, d): the input that pushes the distance components (see module doc)."""
    n = A.shape[0]
    C = np.eye(n)[list(dist_index)]
    Ak = np.eye(n)
    for _ in range(n):
        CAB = C @ Ak @ B
        if np.abs(CAB).max() > tol:
            return np.linalg.pinv(CAB)
        Ak = Ak @ A
    raise ValueError("the distance components are not reachable from the input")


def repulsion(p_i: np.ndarray, others: np.ndarray, params: ApfParams) -> np.ndarray:
    """FIRAS force F_i (d,) on the point p_i (d,) from the points ``others`` (J, d).

    Coincident points (d = 0) give no force (no direction); the caller clips magnitudes.
    """
    if len(others) == 0:
        return np.zeros_like(p_i)
    diff = p_i[None, :] - others                       # (J, d)
    d = np.linalg.norm(diff, axis=1)
    act = (d < params.radius) & (d > 0.0)
    if not act.any():
        return np.zeros_like(p_i)
    dd = d[act]
    mag = params.gain * (1.0 / dd - 1.0 / params.radius) / dd ** 2
    return (mag[:, None] * diff[act] / dd[:, None]).sum(axis=0)


def repulsion_input(G: np.ndarray, p_i: np.ndarray, others: np.ndarray, params: ApfParams) -> np.ndarray:
    """G F_i (m,), its norm clipped to params.u_max."""
    u = G @ repulsion(p_i, others, params)
    nu = float(np.linalg.norm(u))
    if nu > params.u_max:
        u = u * (params.u_max / nu)
    return u
