"""Communication topology: the Laplacians L1, L2 of Section 3 and Assumptions 4-6.

Conventions (the paper's): ``W[i, j] = w_ij > 0`` when follower i receives from
follower j (edge (j, i)); inter-group weights may be negative, as Assumption 6
needs. ``W0[i, k] = w_i0k > 0`` when follower i is pinned to leader k.

    L1 = diag(sum_j w_ij + sum_k w_i0k) - W        (M, M)
    L2 = -W0                                        (M, N)

so that L_FL = [[L1, L2], [0, 0]] is the Laplacian of the whole graph. Followers
are indexed 0..M-1 and ``group_of[i]`` is the subgroup (0..N-1) of follower i; the
leader of group k is leader k.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import networkx as nx
import numpy as np

__all__ = ["Topology", "Check", "check_A4", "check_A5", "check_A6", "check_pinning", "lemma3_residual"]


@dataclass(frozen=True)
class Check:
    """One preflight check: ``id`` (e.g. "A5"), pass/fail and a one-paragraph diagnosis."""

    id: str
    ok: bool
    detail: str
    data: dict = field(default_factory=dict)
    gating: bool = True          # False: reported only, never decides a preflight (e.g. the paper's (10))


@dataclass(frozen=True)
class Topology:
    """Weighted follower graph plus leader pinning gains.

    W : (M, M) follower adjacency, W0 : (M, N) pinning gains, group_of : (M,) ints.
    follower_names / group_names are for diagnoses only.
    """

    W: np.ndarray
    W0: np.ndarray
    group_of: np.ndarray
    follower_names: tuple[str, ...]
    group_names: tuple[str, ...]

    @property
    def M(self) -> int:
        return self.W.shape[0]

    @property
    def N(self) -> int:
        return self.W0.shape[1]

    @cached_property
    def L1(self) -> np.ndarray:
        """(M, M); computed once (the topology is immutable; do not modify the array)."""
        W = self.W.copy()
        np.fill_diagonal(W, 0.0)
        return np.diag(W.sum(axis=1) + self.W0.sum(axis=1)) - W

    @cached_property
    def L1_sparse(self):
        """L1 as a scipy CSR matrix (computed once; large topologies are sparse)."""
        import scipy.sparse as sps
        return sps.csr_matrix(self.L1)

    @property
    def L2(self) -> np.ndarray:
        return -self.W0.copy()

    def members(self, k: int) -> np.ndarray:
        """Follower indices of group k, ascending."""
        return self._members[k]

    @cached_property
    def _members(self) -> list[np.ndarray]:
        return [np.flatnonzero(self.group_of == k) for k in range(self.N)]

    def group_graph(self) -> nx.DiGraph:
        """Directed graph of groups: s -> k when a follower of k receives from a follower of s."""
        return self._group_graph

    @cached_property
    def _group_graph(self) -> nx.DiGraph:
        G = nx.DiGraph()
        G.add_nodes_from(range(self.N))
        rows, cols = np.nonzero(self.W)
        for i, j in zip(rows, cols):
            gi, gj = int(self.group_of[i]), int(self.group_of[j])
            if gi != gj:
                G.add_edge(gj, gi)
        return G

    def group_order(self) -> list[int]:
        """Groups in an upstream-first (topological) order; requires Assumption 4."""
        return list(nx.lexicographical_topological_sort(self.group_graph()))

    def ancestors(self, k: int) -> set[int]:
        """Groups whose followers influence group k through inter-group edges."""
        return set(nx.ancestors(self.group_graph(), k))

    def neighbours(self, i: int) -> dict[int, float]:
        """Followers j that follower i receives from, with weight w_ij."""
        return {int(j): float(self.W[i, j]) for j in np.flatnonzero(self.W[i]) if j != i}

    def pins(self, i: int) -> dict[int, float]:
        """Leaders k that follower i is pinned to, with gain w_i0k."""
        return {int(k): float(self.W0[i, k]) for k in np.flatnonzero(self.W0[i])}


def check_A4(top: Topology) -> Check:
    """Assumption 4: the partition is acyclic (the group graph is a DAG); names a cycle if not."""
    G = top.group_graph()
    try:
        cyc = nx.find_cycle(G)
    except nx.NetworkXNoCycle:
        order = [top.group_names[k] for k in top.group_order()]
        return Check("A4", True, "the group graph is acyclic; upstream-first order: " + " -> ".join(order),
                     {"order": order})
    names = [top.group_names[a] for a, _ in cyc] + [top.group_names[cyc[0][0]]]
    return Check("A4", False, "groups form a cycle of information flow: " + " -> ".join(names)
                 + "; remove an inter-group edge on it", {"cycle": names})


def check_A5(top: Topology) -> Check:
    """Assumption 5: inside each group, a spanning tree rooted at the group's leader.

    Only intra-group edges and pins from the group's own leader count.
    """
    problems = []
    for k in range(top.N):
        mem = top.members(k)
        G = nx.DiGraph()
        G.add_node("leader")
        G.add_nodes_from(int(i) for i in mem)
        for i in mem:
            if top.W0[i, k] > 0:
                G.add_edge("leader", int(i))
            for j in mem:
                if i != j and top.W[i, j] > 0:
                    G.add_edge(int(j), int(i))
        reached = nx.descendants(G, "leader")
        missing = [top.follower_names[i] for i in mem if int(i) not in reached]
        if missing:
            problems.append(f"group {top.group_names[k]}: {', '.join(missing)} not reachable from its leader")
    if problems:
        return Check("A5", False, "; ".join(problems) + " (add a pin or a positive edge to them)",
                     {"unreachable": problems})
    return Check("A5", True, "every group has a spanning tree rooted at its leader")


def check_A6(top: Topology, tol: float = 1e-9) -> Check:
    """Assumption 6: every row of every inter-group block L_fij sums to zero."""
    onehot = np.zeros((top.M, top.N))
    onehot[np.arange(top.M), top.group_of] = 1.0
    sums = top.W @ onehot                                   # (M, N): sum_j in group s of w_ij
    present = (top.W != 0).astype(float) @ onehot > 0       # follower i hears group s
    foreign = onehot == 0
    bad_i, bad_s = np.nonzero(present & foreign & (np.abs(sums) > tol))
    if len(bad_i):
        bad = [(top.follower_names[i], top.group_names[s], float(-sums[i, s])) for i, s in zip(bad_i, bad_s)]
        txt = "; ".join(f"row {f} of block to group {g} sums to {v:+.6g}" for f, g, v in bad)
        return Check("A6", False, txt + " (inter-group weights into one follower from one group must sum to 0)",
                     {"rows": [{"follower": f, "from_group": g, "sum": v} for f, g, v in bad]})
    inter = (top.W != 0) & (top.group_of[:, None] != top.group_of[None, :])
    return Check("A6", True, f"all inter-group blocks have zero row sums ({int(inter.sum())} inter-group edges)")


def check_pinning(top: Topology) -> Check:
    """Pinning only from the follower's own group leader, and non-negative (needed by Lemma 3)."""
    bad = []
    for i in range(top.M):
        for k in np.flatnonzero(top.W0[i]):
            if k != top.group_of[i] or top.W0[i, k] < 0:
                bad.append(f"{top.follower_names[i]} <- leader of {top.group_names[k]} (w={top.W0[i, k]:g})")
    ni, nj = np.nonzero((top.W < 0) & (top.group_of[:, None] == top.group_of[None, :]))
    neg_intra = [f"{top.follower_names[i]} <- {top.follower_names[j]} (w={top.W[i, j]:g})" for i, j in zip(ni, nj)]
    if bad or neg_intra:
        parts = []
        if bad:
            parts.append("pins must come from the follower's own leader with a positive gain: " + ", ".join(bad))
        if neg_intra:
            parts.append("intra-group weights must be positive: " + ", ".join(neg_intra))
        return Check("pinning", False, "; ".join(parts))
    return Check("pinning", True, "every pin comes from the follower's own leader; intra-group weights positive")


def lemma3_residual(top: Topology) -> float:
    """max |(-L1^-1 L2) - blockdiag(1_g1, ..., 1_gN)|: Lemma 3 (read as -L1^-1 L2)."""
    expected = np.zeros((top.M, top.N))
    expected[np.arange(top.M), top.group_of] = 1.0
    return float(np.abs(-np.linalg.solve(top.L1, top.L2) - expected).max())
