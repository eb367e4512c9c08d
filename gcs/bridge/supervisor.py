"""The flight's safety policies, applied every tick: who holds, who lands, and why.

* **hold**: a vehicle keeps streaming in offboard, on a position setpoint where it was (latched);
* **group hold**: every vehicle of a group holds (its pinned leader went stale, one of its vehicles
  failsafed);
* **stale telemetry**: a vehicle with no position for ``stale_after_s`` is told to land (or hold, the
  autopilot's own mode) and its group holds;
* **r_min**: two vehicles closer than r_min: ``on_rmin`` (hold both, warn, or land both); closer than
  r_min + ``warn_margin_m``: a warning, once per pair;
* **geofence**: a vehicle farther than ``geofence_radius_m`` from the origin holds.

Every action is an event (``events.jsonl``) with its reason; failsafes are also in summary.json.
Distances come from :class:`gcs.bridge.safety.DistanceMonitor` on the tick's batched positions.
"""
from __future__ import annotations

import asyncio

import numpy as np

from gcs.bridge.options import RminAction
from gcs.bridge.safety import DistanceMonitor, outside_geofence
from gcs.bridge.vehicle import SetpointKind

__all__ = ["Supervisor"]


class Supervisor:
    def __init__(self, flight):
        self.f = flight
        ms = flight.ms
        vs = flight.vehicles
        self.held_groups: dict[int, str] = {}
        self.warned_pairs: set = set()
        self.failsafe_tasks: set = set()
        self.silent_handled: set = set()     # processes found silent in the formation (handled once)
        labels = [self.group_of(v) for v in vs]
        # sharded flights: the other shards' followers (their shared positions) after our vehicles
        remote = [int(i) for i in getattr(flight, "remote_followers", ())] if getattr(flight, "share", None) else []
        # ... then their real leader vehicles (the leader keys), labelled with their groups
        rl = [flight.real_leader_groups[q] for q in getattr(flight, "remote_leaders", ())] \
            if getattr(flight, "share", None) else []
        names = [v.name for v in vs] + [ms.top.follower_names[i] for i in remote] + [ms.leader_names[k] for k in rl]
        labels = labels + [int(ms.top.group_of[i]) for i in remote] + [int(k) for k in rl]
        self.monitor_all = DistanceMonitor(names, labels, ms.top.group_names)
        self.follower_rows = [j for j, v in enumerate(vs) if v.role == "follower"] + \
            [len(vs) + r for r in range(len(remote))]
        self.monitor_followers = DistanceMonitor([names[j] for j in self.follower_rows],
                                                 [labels[j] for j in self.follower_rows], ms.top.group_names)
        self.dmin_followers = None         # (per-group mins (N,), between) of the last formation tick

    def group_of(self, v) -> int:
        return int(self.f.ms.top.group_of[v.index]) if v.role == "follower" else v.index

    # ------------------------------------------------------------------ actions
    def hold(self, v, reason: str) -> None:
        """Keep v in offboard on a position setpoint where it is now (latched)."""
        if v.held is not None or v.setpoint_kind is None:
            return
        if v.frame is not None:
            p, _ = v.mission_pos_vel()
            v.hold_target_m = p.copy()
        v.setpoint_kind = SetpointKind.HOLD
        v.held = reason

    def hold_group(self, k: int, reason: str) -> None:
        if k in self.held_groups:
            return
        self.held_groups[k] = reason
        f = self.f
        f.event("failsafe", f"group {f.ms.top.group_names[k]} holds: {reason}")
        if getattr(f, "share", None) is not None:      # its members in other processes hold too
            f.share.hold(f.ms.top.group_names[k])
        for i in f.ms.top.members(k):
            if int(i) in f.followers:          # (sharded: another shard's group has no vehicle here)
                self.hold(f.followers[int(i)], f"group hold: {reason}")
        if k in f.leaders:
            self.hold(f.leaders[k], f"group hold: {reason}")

    def failsafe_mode(self, v, what: str) -> None:
        """Keep asking v for mode ``what`` (land | hold) until it confirms (a task of the flight)."""
        task = asyncio.get_running_loop().create_task(self._failsafe_mode(v, what))
        self.failsafe_tasks.add(task)
        task.add_done_callback(self.failsafe_tasks.discard)

    async def _failsafe_mode(self, v, what: str) -> None:
        f = self.f
        while not f.stopping:
            if v.autopilot.is_mode(v.custom_mode, what) or not v.armed:
                if v.in_offboard() is False:
                    v.setpoint_kind = None
                return
            if what == "land":
                await f.transport.land(v)
            else:
                await f.transport.request_mode(v, what)
            await asyncio.sleep(0.2)

    def stale(self, v, now: float) -> None:
        opt = self.f.opt
        reason = f"telemetry stale ({v.position_age_s(now):.2f} s > {opt.stale_after_s:g} s without a position)"
        v.failsafe = reason
        self.f.event("failsafe", f"{reason}; commanding {opt.on_stale.value.upper()}", v)
        self.hold(v, reason)
        self.failsafe_mode(v, opt.on_stale.value)
        self.hold_group(self.group_of(v), f"vehicle {v.name} {reason}")

    # ------------------------------------------------------------------ other processes (sharded flights)
    def _our_groups(self) -> set:
        return {self.group_of(v) for v in self.f.vehicles}

    def remote_holds(self, holds: dict) -> None:
        """Group holds announced by other processes (process -> group names, :meth:`Share.holds`): a
        group of which we fly a vehicle holds here too (an onboard agent and its group's shard are
        one group)."""
        gi = {g: k for k, g in enumerate(self.f.ms.top.group_names)}
        ours = self._our_groups()
        for who, groups in holds.items():
            for g in groups:
                k = gi.get(g)
                if k is not None and k in ours and k not in self.held_groups:
                    self.hold_group(k, f"group hold announced by {who}")

    def peer_silent(self, peer: str, quiet: float) -> None:
        """Process ``peer`` has sent nothing for ``quiet`` s (during the formation, :meth:`check_peers`). If it
        flew members of a group we fly vehicles of: we are an onboard agent and ``peer`` is our
        group's shard, so nobody holds the rest of the group any more: our vehicle is told
        ``on_stale`` (land or hold, as a vehicle with stale telemetry); otherwise (``peer`` is an
        onboard member of our group, gone to its autopilot's failsafe) the group holds, as for a
        member with stale telemetry. Either way the stale rule acts on the in-neighbours it flew."""
        f = self.f
        part, top = f.partition, f.ms.top
        if part is None:
            return
        theirs = {int(top.group_of[i]) for i, a in enumerate(top.follower_names) if part.owner.get(a) == peer}
        theirs |= {top.group_names.index(g) for g in part.groups.get(peer, ())}
        what = "agent" if peer in part.onboard else "shard"
        for k in sorted(theirs & self._our_groups()):
            reason = f"{what} {peer} (members of group {top.group_names[k]}) silent for {quiet:.1f} s"
            if f.onboard and peer == part.shard_of_group(top.group_names[k]):
                for v in f.vehicles:
                    if v.failsafe is None and v.setpoint_kind is not None:
                        v.failsafe = reason
                        f.event("failsafe", f"{reason}; commanding {f.opt.on_stale.value.upper()}", v)
                        self.hold(v, reason)
                        self.failsafe_mode(v, f.opt.on_stale.value)
            self.hold_group(k, reason)

    # ------------------------------------------------------------------ every tick
    def check_staleness(self, now: float) -> None:
        opt = self.f.opt
        for v in self.f.vehicles:
            if v.setpoint_kind is not None and v.failsafe is None and v.position_age_s(now) > opt.stale_after_s:
                self.stale(v, now)
        if getattr(self.f, "share", None) is not None and self.f.phase == "formation":
            self.check_peers()

    def check_peers(self) -> None:
        """Sharded flights, every formation tick: a process silent for more than ``SHARD_SILENT_S``
        (3 s: three of its 1-Hz keepalives, the barriers' rule for a process that is gone; at least
        ``stale_after``) is handled once (:meth:`peer_silent`); the stale rule has acted on its agents
        from their stamps already. The group holds the others announce apply here (:meth:`remote_holds`)."""
        from gcs.bridge.flight import SHARD_SILENT_S      # (flight imports this module)
        f = self.f
        limit = max(f.opt.stale_after_s, SHARD_SILENT_S)
        for peer, quiet in f.share.silence().items():
            if quiet is not None and quiet > limit and peer not in self.silent_handled:
                self.silent_handled.add(peer)
                self.peer_silent(peer, quiet)
        self.remote_holds(f.share.holds())

    def check_distances(self, t: float, P: np.ndarray, has: np.ndarray, dt: float, formation: bool,
                        remote=None) -> None:
        """Distances and geofence on the tick's positions P (K, 3) (mission NED; ``has`` (K,));
        ``remote``: (P (R, 3), fresh (R,)) of the other shards' followers (sharded flights)."""
        f, opt = self.f, self.f.opt
        vs = f.vehicles
        P = np.where(has[:, None], P, 0.0)
        valid = has & np.array([v.setpoint_kind is not None and v.failsafe is None for v in vs])
        K = len(vs)
        r = f.ms.r_min
        if formation:
            Pa, va = P, valid
            if remote is not None:
                Pa = np.concatenate([P, np.where(remote[1][:, None], remote[0], 0.0)])
                va = np.concatenate([valid, remote[1]])
            gm, bm, d = self.monitor_all.update(t, Pa, dt, r, va)
            fr = self.follower_rows
            self.dmin_followers = self.monitor_followers.update(t, Pa[fr], dt, r, va[fr])[:2]
            for a, b, dist in self.monitor_all.pairs_below(d, r + opt.warn_margin_m):
                if a < K and b < K:
                    self._close_pair(vs[a], vs[b], (a, b), dist)
                elif min(a, b) < K:               # ours and another shard's: we act on ours only
                    self._close_remote(vs[min(a, b)], self.monitor_all.names[max(a, b)], (a, b), dist)
        out = valid & outside_geofence(P, opt.geofence_radius_m)
        for j in np.flatnonzero(out):
            v = vs[j]
            if v.held is None:
                f.event("failsafe", f"outside the geofence ({np.hypot(*P[j, :2]):.1f} m > "
                                    f"{opt.geofence_radius_m:g} m from the origin): holding", v)
                self.hold(v, "geofence")
                self.held_groups.setdefault(-1, "geofence")

    def _close_pair(self, va, vb, key, dist: float) -> None:
        f, opt = self.f, self.f.opt
        r = f.ms.r_min
        if dist < r:
            if ("rmin",) + key in self.warned_pairs:
                return
            self.warned_pairs.add(("rmin",) + key)
            act = {RminAction.HOLD: "holding both", RminAction.WARN: "warning only",
                   RminAction.LAND: "landing both"}[opt.on_rmin]
            kind = "warn" if opt.on_rmin == RminAction.WARN else "failsafe"
            f.event(kind, f"{va.name}-{vb.name} {dist:.2f} m < r_min {r:g} m: {act}")
            for vv in (va, vb):
                self._rmin_action(vv, (vb if vv is va else va).name, dist)
        elif key not in self.warned_pairs:
            self.warned_pairs.add(key)
            f.event("warn", f"{va.name}-{vb.name} {dist:.2f} m < r_min + margin = {r + opt.warn_margin_m:g} m")

    def _rmin_action(self, v, other: str, dist: float) -> None:
        """The on_rmin policy for our vehicle v, closer than r_min (``dist`` m) to ``other``: hold it,
        or land it (a failsafe); warn does nothing more than the event."""
        on = self.f.opt.on_rmin
        if on == RminAction.HOLD:
            self.hold(v, f"below r_min with {other}")
        elif on == RminAction.LAND:
            v.failsafe = f"below r_min ({dist:.2f} m)"
            self.hold(v, v.failsafe)
            self.failsafe_mode(v, "land")

    def _close_remote(self, v, other: str, key, dist: float) -> None:
        """Our vehicle v near another shard's follower ``other``: the r_min policy acts on v (that
        shard acts on its own)."""
        f, opt = self.f, self.f.opt
        r = f.ms.r_min
        if dist < r:
            if ("rmin",) + key in self.warned_pairs:
                return
            self.warned_pairs.add(("rmin",) + key)
            kind = "warn" if opt.on_rmin == RminAction.WARN else "failsafe"
            f.event(kind, f"{v.name}-{other} (another shard's) {dist:.2f} m < r_min {r:g} m: "
                          f"{opt.on_rmin.value} {v.name}")
            self._rmin_action(v, other, dist)
        elif key not in self.warned_pairs:
            self.warned_pairs.add(key)
            f.event("warn", f"{v.name}-{other} (another shard's) {dist:.2f} m < r_min + margin = "
                            f"{r + opt.warn_margin_m:g} m")

    # ------------------------------------------------------------------ figures
    def below_rmin(self) -> bool:
        mon = self.monitor_followers
        r = self.f.ms.r_min
        return any(m["value"] is not None and m["value"] < r for m in mon.min_group) or \
            (mon.min_between["value"] is not None and mon.min_between["value"] < r)

