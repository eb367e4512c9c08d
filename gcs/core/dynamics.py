"""Agent dynamics x' = A x + B u of eqs. (1)-(2), presets and structural facts.

Shapes: ``A`` is (n, n), ``B`` is (n, m) with rank B = m. States are in the
mission frame: positions in metres (NED axes), velocities in m/s, time in s.

Presets
-------
``paper-3d``  Section 4.1: A = [[0, 1, -0.15], [0, 0, 1.5], [0, 0, 0]], B = [0, 0, 1]^T.
              The paper draws the three state components as a 3-D point, so all
              three count as "positions" (distances use the full state, as the paper).
``uav``       eqs. (21)-(22), per position axis: p' = v, v' = beta1 p + beta2 v + u.
              With d position axes the state is x = [p (d), v (d)] and
              A = [[0, 1], [beta1, beta2]] (x) I_d, B = [0, 1]^T (x) I_d.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

__all__ = [
    "Dynamics", "paper_3d", "uav", "input_transform", "uncontrollable_unstable_modes",
    "FlatOutputs", "flat_outputs", "leader_states",
]


@dataclass(frozen=True)
class Dynamics:
    """Linear agent model of eq. (1).

    Attributes
    ----------
    A, B : arrays (n, n) and (n, m).
    state_names : n names, e.g. ("p_north", "p_east", "v_north", "v_east").
    position_index : indices of the state components that are positions (metres).
    position_axes : the NED axis ("north", "east", "down") of each position index,
        or generic names ("x1", ...) when the model is abstract (paper-3d).
    velocity_index : indices of the velocity of each position axis, if the model has them.
    beta : (beta1, beta2) for the ``uav`` preset, else None.
    """

    A: np.ndarray
    B: np.ndarray
    state_names: tuple[str, ...]
    position_index: tuple[int, ...]
    position_axes: tuple[str, ...]
    velocity_index: tuple[int, ...] | None = None
    preset: str = "explicit"
    beta: tuple[float, float] | None = None
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]

    def positions(self, x: np.ndarray) -> np.ndarray:
        """Position components of states ``x`` (..., n) -> (..., len(position_index))."""
        return np.asarray(x)[..., list(self.position_index)]


def paper_3d() -> Dynamics:
    """The Section 4.1 system (taken from the paper's ref. [23])."""
    A = np.array([[0.0, 1.0, -0.15], [0.0, 0.0, 1.5], [0.0, 0.0, 0.0]])
    B = np.array([[0.0], [0.0], [1.0]])
    return Dynamics(A=A, B=B, state_names=("x1", "x2", "x3"), position_index=(0, 1, 2),
                    position_axes=("x1", "x2", "x3"), preset="paper-3d")


def uav(beta1: float, beta2: float, axes: tuple[str, ...] = ("north", "east")) -> Dynamics:
    """Eqs. (21)-(22) for ``len(axes)`` position axes, built with Kronecker products.

    State order: x = [p_axis1, ..., p_axisd, v_axis1, ..., v_axisd].
    """
    d = len(axes)
    A2 = np.array([[0.0, 1.0], [beta1, beta2]])
    B2 = np.array([[0.0], [1.0]])
    A = np.kron(A2, np.eye(d))
    B = np.kron(B2, np.eye(d))
    names = tuple(f"p_{a}" for a in axes) + tuple(f"v_{a}" for a in axes)
    return Dynamics(A=A, B=B, state_names=names, position_index=tuple(range(d)),
                    position_axes=tuple(axes), velocity_index=tuple(range(d, 2 * d)),
                    preset="uav", beta=(float(beta1), float(beta2)))


def input_transform(B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The nonsingular T = [Bbar; Bhat] of Section 3: Bbar B = I_m, Bhat B = 0.

    Bbar (m, n) is the Moore-Penrose left inverse of B; the rows of Bhat (n-m, n)
    are an orthonormal basis of the left null space of B. The compensation r_i of
    (8) does not depend on this choice when condition (7) holds.
    """
    key = (B.shape, B.tobytes())
    got = _TRANSFORMS.get(key)
    if got is None:
        Bbar = np.linalg.pinv(B)
        Bhat = sla.null_space(B.T).T.reshape(-1, B.shape[0])
        Bbar.setflags(write=False)
        Bhat.setflags(write=False)
        got = _TRANSFORMS[key] = (Bbar, Bhat)
    return got


_TRANSFORMS: dict = {}      # input_transform per B (read-only arrays; B is small)


def uncontrollable_unstable_modes(A: np.ndarray, B: np.ndarray, tol: float = 1e-9) -> list[complex]:
    """PBH test of Assumption 3: eigenvalues with Re >= 0 where rank [A - lam I, B] < n."""
    n = A.shape[0]
    bad = []
    for lam in np.linalg.eigvals(A):
        if lam.real < -tol:
            continue
        M = np.hstack([A - lam * np.eye(n), B])
        s = np.linalg.svd(M, compute_uv=False)   # n singular values
        if s[-1] < tol * max(1.0, s[0]):
            bad.append(complex(lam))
    return bad


@dataclass(frozen=True)
class FlatOutputs:
    """Flat outputs y = C x of a controllable (A, B) (Brunovsky / controllability indices).

    C : (m, n); each row scaled so that its largest coefficient is 1.
    kappa : controllability index of each output (sum = n).
    M : list of (n, m) arrays with x = sum_k M[k] @ y^(k) for every state
        trajectory of (A, B) (k = 0 .. max(kappa) - 1).
    """

    C: np.ndarray
    kappa: tuple[int, ...]
    M: tuple[np.ndarray, ...]


def flat_outputs(A: np.ndarray, B: np.ndarray, tol: float = 1e-9) -> FlatOutputs | None:
    """Flat outputs of (A, B), or None when (A, B) is not controllable.

    Luenberger's ordering picks independent columns of [B, AB, A^2 B, ...]; with
    the controllability indices kappa_j, q_j is row (kappa_1 + ... + kappa_j) of
    the inverse of [b_1, A b_1, ..., A^(kappa_1-1) b_1, b_2, ...]. Then
    y_j^(k) = q_j A^k x for k < kappa_j, and x = T^-1 [y_j^(k)].
    """
    n, m = B.shape
    cols: list[tuple[int, int]] = []   # (input j, power k) of accepted columns
    basis = np.zeros((n, 0))
    for k in range(n):
        for j in range(m):
            if any(jj == j and kk < k for jj, kk in cols) and (j, k - 1) not in cols:
                continue  # once a chain of input j stopped, later powers are dependent
            v = np.linalg.matrix_power(A, k) @ B[:, j]
            trial = np.hstack([basis, v[:, None]])
            if np.linalg.matrix_rank(trial, tol=tol * max(1.0, np.abs(trial).max())) > basis.shape[1]:
                basis = trial
                cols.append((j, k))
    if basis.shape[1] < n:
        return None
    kappa = tuple(sum(1 for jj, _ in cols if jj == j) for j in range(m))
    ordered = [np.linalg.matrix_power(A, k) @ B[:, j] for j in range(m) for k in range(kappa[j])]
    Cc_inv = np.linalg.inv(np.column_stack(ordered))
    C = np.zeros((m, n))
    rows = []
    idx = 0
    for j in range(m):
        idx += kappa[j]
        q = Cc_inv[idx - 1]
        q = q / q[np.argmax(np.abs(q))]
        C[j] = q
        for k in range(kappa[j]):
            rows.append((j, k, q @ np.linalg.matrix_power(A, k)))
    Tm = np.array([r[2] for r in rows])
    Tinv = np.linalg.inv(Tm)
    kmax = max(kappa)
    M = [np.zeros((n, m)) for _ in range(kmax)]
    for col, (j, k, _) in enumerate(rows):
        M[k][:, j] = Tinv[:, col]
    C[np.abs(C) < 1e-12] = 0.0
    return FlatOutputs(C=C, kappa=kappa, M=tuple(M))


def leader_states(A: np.ndarray, x0: np.ndarray, times) -> np.ndarray:
    """Virtual leaders of eq. (2): x_0k(t) = expm(A t) x_0k(0) for every leader and time.

    A (n, n); x0 (N, n) leader states at t = 0 (or (n,) for one leader); times (T,) in s.
    Returns (T, N, n) (or (T, n)). This is the one implementation of (2) in the code base.

    On a uniform grid t_q = t_0 + q dt the values come by doubling: rows [2^j, 2^(j+1)) are
    rows [0, 2^j) times expm(A 2^j dt), so log2(T) matrix products and exponentials (each an
    exact matrix exponential, not a step of an integrator); otherwise one expm per time.
    """
    times = np.atleast_1d(np.asarray(times, dtype=float))
    x0 = np.asarray(x0, dtype=float)
    T = len(times)
    out = np.empty((T,) + x0.shape)
    if T == 0:
        return out
    uniform = T > 2 and np.allclose(np.diff(times), times[1] - times[0], rtol=1e-12, atol=1e-12 * max(1.0, abs(times[-1])))
    if not uniform:
        for q, t in enumerate(times):
            out[q] = x0 @ sla.expm(A * t).T
        return out
    out[0] = x0 if times[0] == 0.0 else x0 @ sla.expm(A * times[0]).T
    dt = float(times[1] - times[0])
    PhiT = sla.expm(A * dt).T
    filled = 1
    while filled < T:
        take = min(filled, T - filled)
        out[filled:filled + take] = out[:take] @ PhiT
        filled += take
        if filled < T:
            PhiT = sla.expm(A * (filled * dt)).T
    return out
