"""The preflight on measured states: ``tvgf check`` with the vehicles' own positions.

* **ground**: the followers where they stand, mapped to the formation altitude, at rest; real
  leaders at their measured position with the mission's leader velocity. Nothing arms unless it
  passes (``--force`` overrides; the override is an event and in summary.json).
* **hover**: the states measured while hovering at the formation altitude: the formation's initial
  states at t = 0 (x_0k(0) of real leaders too). Failing (without ``--force``) lands everything.

The check runs in a worker thread (``asyncio.to_thread``): the event loop goes on reading
telemetry, sending the GCS HEARTBEAT (ArduCopter's GCS failsafe counts only those: 5 s without one
is a failsafe) and streaming setpoints while it computes. The report is written to
``preflight-<which>.json`` and printed.
"""
from __future__ import annotations

import asyncio

import numpy as np

from gcs.errors import PreflightFailed
from gcs.preflight.check import run_check
from gcs.preflight.text import format_report

__all__ = ["measured_initial", "run_preflight"]


def _state(f, v, ground: bool) -> np.ndarray:
    p, vel = v.mission_pos_vel()
    if ground:                                            # on the formation plane, at rest
        p, vel = np.array([p[0], p[1], -f.opt.altitude_m]), np.zeros(3)
    return f.formation_states(p[None], vel[None])[0]


def measured_initial(f, ground: bool) -> tuple[np.ndarray, np.ndarray]:
    """(x_init (M, n), x0_leaders (N, n)) from the vehicles' latest telemetry."""
    ms = f.ms
    xi = np.array([_state(f, f.followers[i], ground) for i in range(ms.top.M)])
    xL = ms.x0_leaders.copy()
    for k, v in f.leaders.items():
        s = _state(f, v, True)
        for pi in ms.dyn.position_index:
            xL[k, pi] = s[pi]
    return xi, xL


async def run_preflight(f, which: str):
    """Run the check on the measured ``which`` (ground | hover) states; returns the Report or raises
    PreflightFailed (unless --force, which is recorded)."""
    xi, xL = measured_initial(f, ground=(which == "ground"))
    rep = await asyncio.to_thread(run_check, f.ms, x_init=xi, x0_leaders=xL)
    f.preflight[which] = {"ok": rep.ok, "failed": [c.id for c in rep.checks if not c.ok]}
    js = rep.to_json()
    js["measured"] = {"x_init": xi.tolist(), "x0_leaders": xL.tolist(), "which": which}
    f.rec.write_json(f"preflight-{which}.json", js)
    f.log(f"\npreflight on the measured {which} states:")
    f.log(format_report(rep))
    if not rep.ok:
        failed = ", ".join(c.id for c in rep.checks if not c.ok)
        if f.opt.force:
            f.forced.append(which)
            f.event("override", f"preflight ({which}) FAILED ({failed}); continuing because of --force")
        else:
            raise PreflightFailed(f"preflight on the measured {which} states failed ({failed}); "
                                  "nothing armed" + (" further" if which == "hover" else "")
                                  + " (use --force to override, at your own risk)")
    return rep
