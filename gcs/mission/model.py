"""A validated mission in the arrays of the math core: :class:`Mission`, the vehicles that fly it
(:class:`VehicleSpec`) and where the built-in fleet places them (:class:`Placement`).

Frames: follower and leader states are in the mission frame (NED metres about
``flight.origin`` for the uav preset, abstract components x1..x3 for paper-3d).
Shapes: x0_leaders (N, n), x_init (M, n).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from gcs.core.dynamics import Dynamics
from gcs.core.formation import Formation
from gcs.core.topology import Topology
from gcs.mission.schema import FlightModel

__all__ = ["Mission", "VehicleSpec", "Placement", "ShardSpec", "ONBOARD"]

#: ``NAME=@onboard`` in a partition spec: follower NAME flies in its own process (``tvgf agent``)
ONBOARD = "@onboard"


@dataclass(frozen=True)
class VehicleSpec:
    """An agent flown by a real (or simulated) vehicle."""

    agent: str
    role: Literal["leader", "follower"]
    index: int          # follower index (0..M-1) or leader index (0..N-1)
    sysid: int
    compid: int
    url: str | None


@dataclass(frozen=True)
class Placement:
    """Where the built-in fleet puts a vehicle: NED metres from the mission origin."""

    name: str
    sysid: int
    ned: np.ndarray


@dataclass(frozen=True)
class ShardSpec:
    """One process of the mission's ``flight.shards`` (issue 12): the groups it flies (none for an
    onboard agent, which flies the follower it is named after), the Zenoh endpoints it listens on,
    and the ones it connects to: the ``listen`` endpoints of every shard listed before it."""

    name: str
    groups: tuple[str, ...]
    onboard: bool
    listen: tuple[str, ...]
    connect: tuple[str, ...]

    @property
    def part(self) -> str:
        """This shard in the partition spec of ``tvgf fly --shards``: ``A=G1,G3`` or ``F6=@onboard``."""
        return f"{self.name}={ONBOARD if self.onboard else ','.join(self.groups)}"


@dataclass
class Mission:
    """A validated mission in the arrays of the math core.

    x0_leaders (N, n), x_init (M, n), formation: M follower formations, top: Topology.
    """

    path: str
    name: str
    description: str
    dyn: Dynamics
    top: Topology
    formation: Formation
    leader_names: tuple[str, ...]
    x0_leaders: np.ndarray
    x_init: np.ndarray
    r_min: float
    horizon: float
    full_state_distance: bool
    Q: np.ndarray
    R: np.ndarray
    vehicles: list[VehicleSpec]
    flight: FlightModel
    notes: list[str] = field(default_factory=list)
    flight_given: bool = False       # the file has a flight section: it says at which rate it flies
    formation_fields: tuple[str, ...] = ()   # the file's field of each follower's formation (for messages)
    shards: tuple[ShardSpec, ...] = ()       # flight.shards, in file order (the first coordinates t0)

    @property
    def shards_spec(self) -> str | None:
        """flight.shards as the partition spec of ``tvgf fly --shards`` (None: no shards named)."""
        return ";".join(s.part for s in self.shards) if self.shards else None

    def shard(self, name: str) -> ShardSpec | None:
        return next((s for s in self.shards if s.name == name), None)

    @property
    def origin(self) -> tuple[float, float, float]:
        o = self.flight.origin
        return (o.lat, o.lon, o.alt)

    @property
    def dist_index(self) -> list[int]:
        """State components used for distances (positions, or all for the paper's norm)."""
        return list(range(self.dyn.n)) if self.full_state_distance else list(self.dyn.position_index)

    def ned_of(self, x: np.ndarray) -> np.ndarray:
        """NED position (3,) of state x (n,) in the mission frame; missing axes are 0.

        ``paper-3d`` maps its abstract components x1, x2, x3 onto north, east, down.
        """
        ned = np.zeros(3)
        axes = self.dyn.position_axes
        for c, idx in enumerate(self.dyn.position_index):
            ax = axes[c]
            k = {"north": 0, "east": 1, "down": 2, "x1": 0, "x2": 1, "x3": 2}.get(ax, c)
            ned[k] = x[idx]
        return ned

    def vehicle_placements(self) -> list[Placement]:
        """Start positions of the mission's vehicles (on the ground: down = 0 unless modelled)."""
        out = []
        for v in self.vehicles:
            x = self.x_init[v.index] if v.role == "follower" else self.x0_leaders[v.index]
            ned = self.ned_of(x)
            if "down" not in self.dyn.position_axes:
                ned[2] = 0.0
            out.append(Placement(v.agent, v.sysid, ned))
        return out


