"""What a command that designs and runs the controller needs of a mission's structure.

``tvgf check`` reports a failing Assumption 3-6 as a failed check (exit 1: the report is its output).
``tvgf simulate`` (and anything else that runs Algorithm 1 straight away) cannot design K without them:
:func:`require_designable` refuses such a mission with one line (exit 2) naming the assumption and why,
instead of a traceback from the Riccati solver or the topological sort (a cycle of groups), or a
misleading "--dt: the sampled loop is unstable" for a pair (A, B) that no K can stabilize.
"""
from __future__ import annotations

import numpy as np

from gcs.core.dynamics import uncontrollable_unstable_modes
from gcs.core.topology import check_A4, check_A5, check_A6, check_pinning
from gcs.errors import MissionError

__all__ = ["require_designable"]


def require_designable(ms, command: str = "simulate") -> None:
    """Raise MissionError unless (A, B) is stabilizable with rank B = m (A3) and the topology meets
    A4, A5, A6 and the pinning rules."""
    dyn = ms.dyn
    rank = int(np.linalg.matrix_rank(dyn.B))
    if rank != dyn.m:
        raise MissionError(ms.path, "dynamics.B", f"A3 fails: rank B = {rank} < m = {dyn.m}; tvgf {command} needs "
                                                  "(A, B) stabilizable (tvgf check reports it)")
    bad = uncontrollable_unstable_modes(dyn.A, dyn.B)
    if bad:
        raise MissionError(ms.path, "dynamics", "A3 fails: (A, B) is not stabilizable (uncontrollable modes with "
                           "Re >= 0: " + ", ".join(f"{z:.4g}" for z in bad[:4]) + f"); no K exists, tvgf {command} "
                           "needs a stabilizable pair")
    for chk in (check_A4(ms.top), check_A5(ms.top), check_A6(ms.top), check_pinning(ms.top)):
        if not chk.ok:
            raise MissionError(ms.path, "topology", f"{chk.id} fails: {chk.detail}; tvgf {command} needs a topology "
                                                    "meeting Assumptions 4-6 (tvgf check reports them)")
