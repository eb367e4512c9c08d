"""The distributed TVGF tracking protocol (6), one agent at a time.

    u_i = K delta_i + r_i,
    delta_i = sum_j w_ij ((x_i - h_i) - (x_j - h_j)) + sum_k w_i0k (x_i - h_i - x_0k),
    r_i = -Bbar (A h_i - dh_i/dt)                                           (8)

"Centrally but per agent": :class:`AgentController` for follower i holds only its own
formation h_i, the gain K, its in-neighbour weights w_ij and its pinning gains w_i0k.
At each tick it is given what its neighbours would share over a radio: each neighbour
j's formation-relative state x_j - h_j (n,), and each pinned leader's state x_0k (n,),
each with the time it was measured. The same class runs in ``tvgf simulate`` and in
``tvgf fly``; :func:`protocol_vectorised` is the whole-fleet reference used by tests.

Stale neighbours (rule, documented in the README): a message older than ``stale_after``
seconds is dropped from delta_i. Inside the follower's own group the remaining weights are used
unchanged. An inter-group neighbour is never dropped alone: Assumption 6 makes the weights into
follower i from one other group sum to zero (that is what makes -L1^-1 L2 = blockdiag(1_gk),
Lemma 3, so that group k tracks its own leader); dropping one of them (+1 from F1 without its -1
partner F2) leaves a non-zero row sum and pulls follower i towards the other group's leader
(measured on real PX4: groups 18 m -> 4.4 m apart). So when any in-neighbour from group s is stale,
every in-neighbour from group s is dropped (the whole zero-sum set). If the pinned leader itself
is stale the controller reports it so the caller holds the group.

Units: x in the mission frame (m, m/s, ...), t in s, u in the units of B u (m/s^2 for uav).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gcs.core.dynamics import Dynamics, input_transform
from gcs.core.formation import AgentFormation, Formation, FormationTable, compensation
from gcs.core.topology import Topology

__all__ = ["Shared", "AgentController", "ControlOutput", "controllers_for", "protocol_vectorised"]


@dataclass(frozen=True)
class Shared:
    """What one agent broadcasts: ``z`` = x_j - h_j for a follower, x_0k for a leader; ``stamp`` in s."""

    z: np.ndarray
    stamp: float


@dataclass(frozen=True)
class ControlOutput:
    u: np.ndarray                 # (m,) the input of eq. (1)
    delta: np.ndarray             # (n,) delta_i
    r: np.ndarray                 # (m,) compensation r_i
    h: np.ndarray                 # (n,) h_i(t)
    stale: tuple[str, ...] = field(default_factory=tuple)   # neighbours dropped as stale
    leader_stale: bool = False
    dropped_groups: tuple[int, ...] = field(default_factory=tuple)   # other groups dropped whole (Assumption 6)


class AgentController:
    """Protocol (6) for one follower, from its own state and its neighbours' shared states."""

    def __init__(self, index: int, name: str, dyn: Dynamics, K: np.ndarray, formation: AgentFormation,
                 weights: dict[int, float], pins: dict[int, float], neighbour_names: dict[int, str] | None = None,
                 stale_after: float = np.inf, table: FormationTable | None = None,
                 neighbour_groups: dict[int, int] | None = None, group: int | None = None):
        self.index, self.name = index, name
        self.group = group
        # group of each in-neighbour (None: unknown, every neighbour treated as of the own group)
        self.neighbour_groups = dict(neighbour_groups or {})
        self.A, self.K = dyn.A, np.asarray(K, dtype=float)
        self.Bbar, _ = input_transform(dyn.B)
        self.formation = formation
        self.weights = dict(weights)
        self.pins = dict(pins)
        self.names = neighbour_names or {}
        self.stale_after = float(stale_after)
        self.table = table

    def use_table(self, table: FormationTable | None) -> None:
        """Serve h_i(t), dh_i/dt from ``table`` (a :class:`gcs.core.formation.FormationTable` of all
        followers, indexed by this follower's ``index``); None: exact formulas again."""
        self.table = table

    def h(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """h_i(t) and dh_i/dt (both (n,)): from the table if one is set and covers t, else exact."""
        if self.table is not None:
            got = self.table.lookup(self.index, t)
            if got is not None:
                return got
        h = np.array([f.value(t) for f in self.formation.h], dtype=float)
        hd = np.array([f.value(t) for f in self.formation.hdot], dtype=float)
        return h, hd

    def shared(self, t: float, x: np.ndarray) -> Shared:
        """What this follower broadcasts at time t: x_i - h_i."""
        return Shared(np.asarray(x, dtype=float) - self.h(t)[0], t)

    def control(self, t: float, x: np.ndarray, followers: dict[int, Shared], leaders: dict[int, Shared]) -> ControlOutput:
        """u_i(t) from the own state x (n,), neighbours' Shared (keyed by follower index)
        and pinned leaders' Shared (keyed by leader index). Unknown keys are ignored."""
        h, hd = self.h(t)
        zi = np.asarray(x, dtype=float) - h
        delta = np.zeros_like(zi)
        stale = []
        fresh = {}
        for j in self.weights:
            s = followers.get(j)
            if s is None or t - s.stamp > self.stale_after:
                stale.append(self.names.get(j, str(j)))
            else:
                fresh[j] = s
        dropped = sorted({self.neighbour_groups[j] for j in self.weights
                          if j not in fresh and self.neighbour_groups.get(j, self.group) != self.group})
        for j, w in self.weights.items():
            s = fresh.get(j)
            if s is None or (dropped and self.neighbour_groups.get(j, self.group) in dropped):
                continue
            delta += w * (zi - s.z)
        leader_stale = False
        for k, w in self.pins.items():
            s = leaders.get(k)
            if s is None or t - s.stamp > self.stale_after:
                leader_stale = True
                stale.append(f"leader {k}")
                continue
            delta += w * (zi - s.z)
        r = compensation_one(self.A, self.Bbar, h, hd)
        return ControlOutput(u=self.K @ delta + r, delta=delta, r=r, h=h, stale=tuple(stale),
                             leader_stale=leader_stale, dropped_groups=tuple(dropped))


def compensation_one(A: np.ndarray, Bbar: np.ndarray, h: np.ndarray, hd: np.ndarray) -> np.ndarray:
    """r_i = -Bbar (A h_i - dh_i/dt), eq. (8), for one agent (n,) -> (m,)."""
    return -Bbar @ (A @ h - hd)


def controllers_for(dyn: Dynamics, top: Topology, formation: Formation, K: np.ndarray,
                    stale_after: float = np.inf, table: FormationTable | None = None) -> list[AgentController]:
    """One AgentController per follower, each knowing only its own row of the graph (and, if
    given, reading its h_i from the shared :class:`FormationTable`)."""
    names = dict(enumerate(top.follower_names))
    group = [int(g) for g in top.group_of]
    return [AgentController(i, top.follower_names[i], dyn, K, formation.agents[i], top.neighbours(i), top.pins(i),
                            names, stale_after, table, {j: group[j] for j in top.neighbours(i)}, group[i])
            for i in range(top.M)]


def protocol_vectorised(dyn: Dynamics, top: Topology, K: np.ndarray, x: np.ndarray, h: np.ndarray,
                        hdot: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """Whole-fleet reference of (6): u = (L1 (x) K)(x - h) + (L2 (x) K) x0 + r; (M, m).

    x, h, hdot (M, n), x0 (N, n). Used to test the per-agent path.
    """
    L1 = top.L1_sparse if top.M > 400 else top.L1                      # large fleets: the sparse Laplacian
    delta = L1 @ (x - h) + top.L2 @ x0
    return delta @ np.asarray(K).T + compensation(dyn, h, hdot)
