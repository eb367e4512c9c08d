"""The entry phase: after takeoff, every vehicle to its slot for t = 0 (:mod:`gcs.core.entry`).

Runs in offboard with position setpoints (the ticker streams each vehicle's ``hold_target_m``): the
plan's three steps (climb to the vehicle's transit layer, transit above its slot, descend to the
formation plane), each until every vehicle is within ``ENTRY_TOL_M`` of its waypoint (horizontal
and vertical) or the step's timeout. With ``assignment: auto`` the vehicles are first matched to
the agents' slots (followers among followers, real leaders among leaders): the run folder's
``entry.json`` and an event say which vehicle flies which agent. Distances are monitored all the
way (the supervisor's r_min policy applies).
"""
from __future__ import annotations

import asyncio
import json

import numpy as np

from gcs.core.entry import plan_entry
from gcs.errors import FlightError

__all__ = ["plan", "fly_entry", "ENTRY_TOL_M"]

ENTRY_TOL_M = 0.8            # a waypoint counts as reached within this (PX4 SIH holds to 0.5 m mean)
STEP_SPEED_M_S = 2.0         # for the step timeouts: distance / speed + 20 s
VERTICAL_ERROR_M = 0.5       # vertical tracking error assumed between layers (PX4 SIH: z std 0.06-0.18 m)


def slots_m(f) -> np.ndarray:
    """(K, 3) mission-NED t = 0 slot of each vehicle row (followers x_0k(0) + h_i(0), leaders x_0k(0))."""
    ms = f.ms
    h0 = ms.formation.h(0.0)
    out = np.zeros((len(f.vehicles), 3))
    for r, v in enumerate(f.vehicles):
        if v.role == "follower":
            x = f.x0_leaders[ms.top.group_of[v.index]] + h0[v.index]
        else:
            x = f.x0_leaders[v.index]
        p = np.array([0.0, 0.0, -f.opt.altitude_m])
        for c, pi in enumerate(ms.dyn.position_index):
            k = f.axes[c]
            p[k] = x[pi] - (f.opt.altitude_m if k == 2 else 0.0)
        out[r] = p
    return out


def plan(f):
    """The entry plan from the vehicles' hover positions; with assignment, the vehicles are renamed
    to the agents they now fly. Raises FlightError when the takeoff points are too close."""
    now = np.array([v.mission_pos_vel()[0] for v in f.vehicles])
    rows_f = [r for r, v in enumerate(f.vehicles) if v.role == "follower"]
    rows_l = [r for r, v in enumerate(f.vehicles) if v.role != "follower"]
    groups = [rows_f, rows_l] if f.opt.assignment == "auto" else None
    layer = f.ms.r_min + 2 * VERTICAL_ERROR_M
    p = plan_entry(now, slots_m(f), f.opt.altitude_m, layer, groups)
    if p.ground_min_m < f.ms.r_min:
        msg = f"entry: two vehicles took off {p.ground_min_m:.2f} m apart (< r_min {f.ms.r_min:g} m)"
        if not f.opt.force:
            raise FlightError(msg + "; place them farther apart")
        f.event("override", msg + "; continuing because of --force (the ground separation was forced)")
    moved = [(r, int(p.order[r])) for r in range(len(f.vehicles)) if p.order[r] != r]
    if moved:
        f.reassign(p.order)
        f.event("info", "assignment: " + ", ".join(f"{f.vehicles[s].name} (sysid {f.vehicles[s].sysid})"
                                                 for _, s in moved) + " fly other agents than the mission named")
    f.rec.write_text("entry.json", json.dumps({
        "assignment": {v.name: v.sysid for v in f.vehicles}, "layers_m": p.layers_m.tolist(),
        "transit_m": p.transit_m.tolist(), "ground_min_m": p.ground_min_m,
        "waypoints_m": p.waypoints.tolist()}, indent=2) + "\n")
    return p


async def fly_entry(f, p) -> None:
    """Fly the plan's steps with position holds (the ticker streams them). When every flying vehicle
    already hovers within ENTRY_TOL_M of its slot for t = 0 (vehicles placed on their slots), the
    layers are not flown: climbing 13 vehicles through their layers and back took 38 s for nothing."""
    f.phase = "entry"
    final = p.waypoints[-1]
    if all(np.linalg.norm(v.mission_pos_vel()[0] - w) <= ENTRY_TOL_M
           for v, w in zip(f.vehicles, final) if v.held is None):
        f.event("info", f"entry: every vehicle is within {ENTRY_TOL_M:g} m of its slot; no layers flown")
        return
    for step, name in enumerate(("climb", "transit", "descend")):
        wp = p.waypoints[step]
        order = [f.vehicles[r] for r in range(len(f.vehicles))]
        for v, w in zip(order, wp):
            if v.held is None:
                v.hold_target_m = w.copy()
        flying = [(v, w) for v, w in zip(order, wp) if v.held is None]   # a held vehicle stays where it is
        dist = max((float(np.linalg.norm(v.mission_pos_vel()[0] - w)) for v, w in flying), default=0.0)
        timeout = dist / STEP_SPEED_M_S + 20.0
        end = f.now() + timeout
        while f.now() < end:
            far = [v for v, w in flying if v.held is None and np.linalg.norm(v.mission_pos_vel()[0] - w) > ENTRY_TOL_M]
            if not far:
                break
            await asyncio.sleep(0.1)
        else:
            raise FlightError(f"entry ({name}): " + ", ".join(v.label() for v in far) +
                              f" not within {ENTRY_TOL_M:g} m of the waypoint after {timeout:.0f} s")
        f.event("info", f"entry: {name} done")
