"""The preflight on measured states: ``tvgf check`` with the vehicles' own positions.

* **ground**: the followers where they stand, mapped to the formation altitude, at rest; real
  leaders at their measured position with the mission's leader velocity. Nothing arms unless it
  passes (``--force`` overrides; the override is an event and in summary.json).
* **hover**: the states measured while hovering at the formation altitude: the formation's initial
  states at t = 0 (x_0k(0) of real leaders too). Failing (without ``--force``) lands everything.

The check runs in a worker *process* (:class:`PreflightWorker`, started when the flight starts,
with the mission already loaded): the event loop goes on reading telemetry, sending the GCS
HEARTBEAT (ArduCopter's GCS failsafe counts only those: 5 s without one is a failsafe) and
streaming setpoints while it computes. A worker thread was not enough: the check's Python work
holds the interpreter lock, and the setpoint stream paused for up to 95 ms. The report is written
to ``preflight-<which>.json`` and printed.
"""
from __future__ import annotations

import asyncio
import concurrent.futures
import multiprocessing
import os
import threading
import time
from dataclasses import dataclass

import numpy as np

from gcs.errors import PreflightFailed
from gcs.mavlink.modes import loop_to_certify

__all__ = ["measured_initial", "slot_initial", "run_preflight", "PreflightWorker", "Verdict", "own_groups"]


@dataclass(frozen=True)
class Verdict:
    """What the worker process sends back (picklable): the report as JSON and as text, and K."""

    ok: bool
    failed: list
    json: dict
    text: str
    K: np.ndarray | None


_MISSION = {}
PARENT_POLL_S = 0.5      # s: how often the worker looks for its flight process


def _watch_parent(parent_pid: int) -> None:
    """(worker process, its initializer) exit when the flight process that started it is gone: a
    flight killed with SIGKILL runs no cleanup, and its worker (with multiprocessing's resource
    tracker, which lives as long as the worker holds its pipe) stayed behind, orphaned, for good."""
    def watch():
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(0)
    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _load(path: str) -> bool:
    """(worker process) load and keep the mission, so the check later starts at once."""
    from gcs.mission.loader import load_mission
    _MISSION[path] = load_mission(path)
    return True


def _check(path: str, x_init: np.ndarray, x0_leaders: np.ndarray, loop: dict) -> Verdict:
    """(worker process) the preflight on these initial states, certifying the loop that flies
    (``loop``: rate_hz, delay_ticks, latency_s, margin_m of :func:`gcs.preflight.check.run_check`)."""
    from gcs.preflight.check import run_check
    from gcs.preflight.text import format_report
    ms = _MISSION.get(path)
    if ms is None:
        _load(path)
        ms = _MISSION[path]
    rep = run_check(ms, x_init=x_init, x0_leaders=x0_leaders, **loop)
    return Verdict(rep.ok, [c.id for c in rep.checks if not c.ok and getattr(c, "gating", True)], rep.to_json(),
                   format_report(rep),
                   None if rep.design is None else np.asarray(rep.design.K))


class PreflightWorker:
    """One worker process for the flight's preflights (spawned, so no thread of this process is
    copied into it), warmed up with the mission at the start of the flight; it exits by itself
    within PARENT_POLL_S of its flight process's death (:func:`_watch_parent`)."""

    def __init__(self, mission_path: str):
        self.path = mission_path
        self.pool = concurrent.futures.ProcessPoolExecutor(max_workers=1,
                                                           mp_context=multiprocessing.get_context("spawn"),
                                                           initializer=_watch_parent, initargs=(os.getpid(),))
        self.warm = self.pool.submit(_load, mission_path)
        self.broken = False

    async def check(self, x_init: np.ndarray, x0_leaders: np.ndarray, certify: dict) -> Verdict:
        loop = asyncio.get_running_loop()
        if self.pool is not None:
            try:
                return await loop.run_in_executor(self.pool, _check, self.path, x_init, x0_leaders, certify)
            except concurrent.futures.process.BrokenProcessPool:
                # the worker could not start (e.g. an embedding program whose main module runs on
                # import): the same check in a thread of this process; the stream may pause a little
                self.pool, self.broken = None, True
        return await asyncio.to_thread(_check, self.path, x_init, x0_leaders, certify)

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=False, cancel_futures=True)


def _state(f, v, ground: bool) -> np.ndarray:
    p, vel = v.mission_pos_vel()
    if ground:                                            # on the formation plane, at rest
        p, vel = np.array([p[0], p[1], -f.opt.altitude_m]), np.zeros(3)
    return f.formation_states(p[None], vel[None])[0]


def slot_initial(f) -> tuple[np.ndarray, np.ndarray]:
    """(x_init (M, n), x0_leaders (N, n)) with every follower on its slot for t = 0, at the slot's
    state x_0k(0) + h_i(0): where the entry brings them."""
    ms = f.ms
    return f.x0_leaders[ms.top.group_of] + ms.formation.h(0.0), f.x0_leaders.copy()


def own_states(f, ground: bool) -> dict:
    """Vehicle name -> mission state x (n,) of the followers (``ground``: on the formation plane, at
    rest) and the real leaders (on the plane, at rest: only their positions are used) flight f flies
    that have a position (for the other processes of a sharded flight,
    :meth:`gcs.bridge.share.Share.offer_states`)."""
    out = {}
    for i, v in f.followers.items():
        if v.frame is not None and v.position_time_s is not None:
            x = _state(f, v, ground)
            if np.isfinite(x).all():
                out[f.ms.top.follower_names[i]] = x
    for k, v in f.leaders.items():
        if v.frame is not None and v.position_time_s is not None:
            x = _state(f, v, True)
            if np.isfinite(x).all():
                out[f.ms.leader_names[k]] = x
    return out


def measured_initial(f, ground: bool) -> tuple[np.ndarray, np.ndarray]:
    """(x_init (M, n), x0_leaders (N, n)) from the vehicles' latest telemetry. A sharded flight's
    other followers, which have no vehicle here: the measured states their processes offered at the
    last barrier (``connected``: ground, ``entry``: hover; :meth:`gcs.bridge.share.Share.offer_states`),
    or, for any not received, their slot state for t = 0 (which takes that follower's error as zero in
    the certificates of the groups downstream of it: named in the report, ``measured.remote_at_slot``)."""
    ms = f.ms
    slot = f.x0_leaders[ms.top.group_of] + ms.formation.h(0.0)
    share = getattr(f, "share", None)
    remote = share.remote_states if share is not None else {}
    names = ms.top.follower_names
    xi = np.array([_state(f, f.followers[i], ground) if i in f.followers else
                   (remote[names[i]] if names[i] in remote else slot[i]) for i in range(ms.top.M)])
    xL = ms.x0_leaders.copy()
    for k, v in f.leaders.items():
        s = _state(f, v, True)
        for pi in ms.dyn.position_index:
            xL[k, pi] = s[pi]
    for k in _remote_real_leaders(f):               # another process's real leader vehicle, as it offered
        s = remote.get(ms.leader_names[k])
        if s is not None:
            for pi in ms.dyn.position_index:
                xL[k, pi] = s[pi]
    return xi, xL


def _remote_real_leaders(f) -> list[int]:
    """Groups whose real leader vehicle another process of a sharded flight flies."""
    if getattr(f, "share", None) is None:
        return []
    return [k for k in getattr(f, "real_leader_groups", ()) if k not in f.leaders]


async def run_preflight(f, which: str) -> Verdict:
    """Run the check on the measured ``which`` (ground | hover) states; returns the Verdict or raises
    PreflightFailed (unless --force, which is recorded)."""
    ground = which == "ground"
    if ground and f.opt.entry:        # the entry flies everyone to its slot: check the formation from there
        xi, xL = slot_initial(f)
        _ground_separation(f)
    else:
        xi, xL = measured_initial(f, ground=ground)
    rep = await f.preflight_worker.check(xi, xL, certified_loop(f))
    f.preflight[which] = {"ok": rep.ok, "failed": rep.failed}
    js = dict(rep.json)
    js["measured"] = {"x_init": xi.tolist(), "x0_leaders": xL.tolist(), "which": which}
    if getattr(f, "share", None) is not None and not (ground and f.opt.entry):
        names = f.ms.top.follower_names
        others = [names[i] for i in range(f.ms.top.M) if i not in f.followers]
        got = f.share.remote_states
        others += [f.ms.leader_names[k] for k in _remote_real_leaders(f)]
        js["measured"]["remote_measured"] = [a for a in others if a in got]
        js["measured"]["remote_at_slot"] = [a for a in others if a not in got]
        if js["measured"]["remote_at_slot"]:
            f.event("warn", f"preflight ({which}): no measured state from the other processes for "
                            + ", ".join(js["measured"]["remote_at_slot"][:8])
                            + ("" if len(js["measured"]["remote_at_slot"]) <= 8 else " ...")
                            + ": their slot states are used (their errors taken as zero downstream)")
    f.rec.write_json(f"preflight-{which}.json", js)
    f.log(f"\npreflight on the measured {which} states:")
    f.log(rep.text)
    if not rep.ok:
        failed = ", ".join(rep.failed)
        if f.opt.force:
            f.forced.append(which)
            f.event("override", f"preflight ({which}) FAILED ({failed}); continuing because of --force")
        else:
            raise PreflightFailed(f"preflight on the measured {which} states failed ({failed}); "
                                  "nothing armed" + (" further" if which == "hover" else "")
                                  + " (use --force to override, at your own risk)")
    return rep


def certified_loop(f) -> dict:
    """What the check certifies for this flight (run_check's keywords): the flight's loop and rate
    with its autopilots' response (:func:`gcs.mavlink.modes.loop_to_certify`, the same as `tvgf check`);
    a sharded flight also with its partition and the assumed worst-case latency of shared states
    (``ShardOptions.share_latency_s``): cross-shard z_j up to that + one period old."""
    so, part = getattr(f.opt, "shard", None), getattr(f, "partition", None)
    if so is None or part is None:
        return loop_to_certify(f.opt.loop.value, f.opt.rate_hz, f.response(), f.ms.r_min)
    out = loop_to_certify(f.opt.loop.value, f.opt.rate_hz, f.response(), f.ms.r_min,
                          shard_of=[part.owner[a] for a in f.ms.top.follower_names],
                          share_latency_s=so.share_latency_s)
    out["certify_groups"] = own_groups(f)
    return out


def own_groups(f) -> list[int]:
    """The groups a sharded flight's process certifies (run_check's ``certify_groups``): those it flies
    a vehicle of (a follower or the leader). Every group is so certified by each process that flies
    one of its members, and each group's certificate carries its upstream groups' errors; the
    whole-mission checks (the sampled loop, the prediction between groups) stay in every process."""
    top = f.ms.top
    return sorted({int(top.group_of[i]) for i in f.followers} | {int(k) for k in f.leaders})


def _ground_separation(f) -> None:
    """Vehicles take off straight up: their ground points must be r_min apart (horizontal)."""
    P = np.array([v.mission_pos_vel()[0][:2] for v in f.vehicles])
    d = np.linalg.norm(P[:, None] - P[None], axis=2)
    np.fill_diagonal(d, np.inf)
    i, j = np.unravel_index(np.argmin(d), d.shape)
    if d[i, j] < f.ms.r_min:
        msg = (f"{f.vehicles[i].name} and {f.vehicles[j].name} stand {d[i, j]:.2f} m apart on the ground "
               f"(< r_min {f.ms.r_min:g} m): they would take off into each other")
        if not f.opt.force:
            raise PreflightFailed(msg + "; nothing armed")
        f.forced.append("ground separation")
        f.event("override", msg + "; continuing because of --force")
