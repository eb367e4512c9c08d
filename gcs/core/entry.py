"""Formation entry: from wherever the vehicles are to their slots for t = 0, without collisions.

Vehicles placed by hand on a field, or where a previous flight left them, are not on the
formation's slots. After takeoff (each vehicle straight up to the formation plane) the entry

1. optionally **assigns** vehicles to agents (``assignment: auto``): the followers to the
   followers' slots and the real leaders to the leaders' x_0k(0), each by a linear assignment that
   minimises the summed horizontal distance (scipy's ``linear_sum_assignment``, the Hungarian
   method); a follower is then whichever vehicle is nearest its slot, not the one the mission named;
2. gives each vehicle an **altitude layer**: vehicle k (in order of transit length, shortest
   lowest) transits at altitude_m + k * layer_m. Layers are ``layer_m`` >= r_min + 2 * tracking
   error apart, so two vehicles in different layers never come closer than that whatever their
   horizontal paths; vertical moves happen over points that are themselves far apart (the takeoff
   points, checked here, and the slots, which A1/A2 certify);
3. flies, in three steps: climb to the layer above the takeoff point, transit to above the slot,
   descend to the formation plane. Each step waits until every vehicle is within a tolerance.

Pure: positions in the mission NED frame (m) in, a plan out. ``down`` is negative up.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = ["EntryPlan", "plan_entry", "assign"]


@dataclass(frozen=True)
class EntryPlan:
    """``order`` (K,): vehicle row -> slot row (the identity without assignment); ``layers_m`` (K,)
    transit altitude of each vehicle row, m above the origin; ``waypoints`` (3, K, 3): per step
    (climb, transit, descend) the mission-NED target of each vehicle row; ``ground_min_m``: the
    smallest horizontal distance between takeoff points; ``transit_m`` (K,) horizontal transit
    lengths."""

    order: np.ndarray
    layers_m: np.ndarray
    waypoints: np.ndarray
    ground_min_m: float
    transit_m: np.ndarray


def assign(start_ne: np.ndarray, slots_ne: np.ndarray) -> np.ndarray:
    """order (K,) with order[r] = the slot of vehicle r, minimising sum ||start_r - slot||
    (horizontal, m); start_ne, slots_ne (K, 2)."""
    cost = np.linalg.norm(start_ne[:, None, :] - slots_ne[None, :, :], axis=2)
    rows, cols = linear_sum_assignment(cost)
    order = np.empty(len(start_ne), dtype=int)
    order[rows] = cols
    return order


def plan_entry(start_m: np.ndarray, slots_m: np.ndarray, altitude_m: float, layer_m: float,
               groups: list[np.ndarray] | None = None) -> EntryPlan:
    """The entry of K vehicles now at ``start_m`` (K, 3) (hovering after takeoff) to ``slots_m``
    (K, 3) (their t = 0 positions on the formation plane at ``altitude_m``).

    ``groups``: lists of vehicle rows that may be assigned among themselves (None: no assignment,
    vehicle r flies to slot r). ``layer_m``: vertical spacing of the transit layers.
    """
    K = len(start_m)
    order = np.arange(K)
    if groups is not None:
        for rows in groups:
            rows = np.asarray(rows, dtype=int)
            if len(rows) > 1:
                order[rows] = rows[assign(start_m[rows, :2], slots_m[rows, :2])]
    target = slots_m[order]
    transit = np.linalg.norm(target[:, :2] - start_m[:, :2], axis=1)
    rank = np.empty(K, dtype=int)
    rank[np.argsort(transit, kind="stable")] = np.arange(K)
    layers = altitude_m + (rank + 1) * layer_m
    climb = start_m.copy()
    climb[:, 2] = -layers
    over = target.copy()
    over[:, 2] = -layers
    d = np.linalg.norm(start_m[:, None, :2] - start_m[None, :, :2], axis=2)
    ground_min = float(d[np.triu_indices(K, 1)].min()) if K > 1 else np.inf
    return EntryPlan(order=order, layers_m=layers, waypoints=np.stack([climb, over, target]),
                     ground_min_m=ground_min, transit_m=transit)
