"""The run folder of one flight.

Files (all written as the flight goes, flushed at least once a second and on every exit path):

* ``ticks.csv``     one row per loop tick. Columns: ``t`` (s of formation time; empty before the
  formation starts), ``t_run`` (s since the flight started), ``wall`` (UNIX s, ms resolution),
  ``phase`` (hover|entry|formation|finish), ``loop_dt`` (s since the previous tick), then per agent ``NAME.n, NAME.e, NAME.d`` (mission NED m), ``NAME.vn, NAME.ve``
  (m/s), ``NAME.age`` (s since its last position), and for followers ``NAME.ux, NAME.uy`` (u_i of
  protocol (6), m/s^2 along the state's position axes), ``NAME.spx, NAME.spy`` (the horizontal
  setpoint sent: acceleration m/s^2 or velocity m/s in the mission frame), ``NAME.err`` (position
  tracking error ||p_i - h_i,p - p_0k|| m), ``NAME.clip`` (1 if clipped this tick), ``NAME.state``
  (F formation, H held, X failsafe, - not streaming), ``NAME.filt`` (1 when the runtime safety filter
  was active on it this tick: a barrier share changed its acceleration; empty with ``--no-filter``
  and before the formation) and ``NAME.fcorr`` (the filter's correction ||A - clip(A_nominal)||,
  m/s^2); for leaders ``NAME.refn, NAME.refe`` (x_0k(t));
  then ``dmin.GROUP`` per group and ``dmin.between`` (m, smallest distance among followers).
* ``events.jsonl``  one JSON object per event (``t``, ``wall``, ``kind`` info|warn|failsafe|override|
  error, ``vehicle``, ``text``): every failsafe with its reason, warnings, the --force override.
* ``telemetry.tlog`` every MAVLink message received and sent (see :mod:`.link`).
* ``preflight-ground.json``, ``preflight-hover.json``  the `tvgf check` reports on measured states.
* ``mission.yaml``  the mission as flown (signing key removed), for ``tvgf report``.
* ``summary.json``  see :mod:`gcs.bridge.summary`.
"""
from __future__ import annotations

import json
import math
import os
import time

import numpy as np
import yaml

from gcs.jsonable import json_default

__all__ = ["RunRecorder", "TickTable"]


class RunRecorder:
    def __init__(self, folder: str):
        os.makedirs(folder, exist_ok=True)
        self.folder = folder
        self._ticks = open(os.path.join(folder, "ticks.csv"), "w", buffering=1 << 16)
        self._events = open(os.path.join(folder, "events.jsonl"), "w", buffering=1)
        self.columns: list[str] | None = None
        self._fmt = None
        self.events: list[dict] = []
        self._last_flush = time.monotonic()

    def path(self, name: str) -> str:
        return os.path.join(self.folder, name)

    def set_columns(self, columns: list[str], text_cols: set[str]) -> None:
        self.columns = columns
        fmt = {"wall": "%.3f", "t": "%.4f", "t_run": "%.3f"}
        self._fmt = ",".join("%s" if c in text_cols else fmt.get(c, "%.5g") for c in columns) + "\n"
        self._ticks.write(",".join(columns) + "\n")

    def row(self, values: tuple) -> None:
        self._ticks.write(self._fmt % values)
        now = time.monotonic()
        if now - self._last_flush > 1.0:
            self.flush()
            self._last_flush = now

    def event(self, kind: str, text: str, vehicle: str | None = None, t: float | None = None, **extra) -> dict:
        ev = {"t": None if t is None else round(float(t), 3), "wall": round(time.time(), 3), "kind": kind,
              "vehicle": vehicle, "text": text, **extra}
        self.events.append(ev)
        self._events.write(json.dumps(ev) + "\n")
        return ev

    def write_json(self, name: str, obj) -> None:
        with open(self.path(name), "w") as fh:
            json.dump(obj, fh, indent=2, default=json_default)
            fh.write("\n")

    def write_text(self, name: str, text: str) -> None:
        with open(self.path(name), "w") as fh:
            fh.write(text)

    def write_mission(self, path: str) -> None:
        """Copy the mission file without its signing key."""
        try:
            with open(path, encoding="utf-8") as fh:
                data = yaml.safe_load(fh)
            fl = data.get("flight") if isinstance(data, dict) else None
            if isinstance(fl, dict) and "signing_key" in fl:
                fl["signing_key"] = None
            with open(self.path("mission.yaml"), "w") as fh:
                yaml.safe_dump(data, fh, sort_keys=False)
        except (OSError, yaml.YAMLError):
            pass

    def flush(self) -> None:
        for fh in (self._ticks, self._events):
            if not fh.closed:
                fh.flush()

    def close(self) -> None:
        for fh in (self._ticks, self._events):
            if not fh.closed:
                fh.flush()
                fh.close()


class TickTable:
    """The columns of ticks.csv for a flight's vehicles, and one row per tick (see the module doc)."""

    def __init__(self, recorder: RunRecorder, vehicles, group_names, position_index, leader_index=None):
        self.rec = recorder
        self.vehicles = vehicles
        self.group_names = list(group_names)
        self.pidx = list(position_index)
        cols = ["t", "t_run", "wall", "phase", "loop_dt"]
        text = {"phase"}
        for v in vehicles:
            cols += [f"{v.name}.{c}" for c in ("n", "e", "d", "vn", "ve", "age")]
            if v.role == "follower":
                cols += [f"{v.name}.{c}" for c in ("ux", "uy", "spx", "spy", "err", "clip", "state", "filt", "fcorr")]
                text.add(f"{v.name}.state")
            else:
                cols += [f"{v.name}.refn", f"{v.name}.refe"]
        cols += [f"dmin.{g}" for g in self.group_names] + ["dmin.between"]
        recorder.set_columns(cols, text)

    def row(self, f, t, dt, P, V, has, now, res) -> None:
        """One row: the flight f's phase, the tick's positions P, V (K, 3) and the formation loop's
        result ``res`` (:class:`gcs.bridge.formation_loop.TickResult`, or None before the formation)."""
        row = [t, f.run_time_s(), time.time(), f.phase, dt]
        nan = math.nan
        for j, v in enumerate(self.vehicles):
            if has[j]:
                p, vel = P[j], V[j]
                row += [p[0], p[1], p[2], vel[0], vel[1], min(v.position_age_s(now), 99.0)]
            else:
                row += [nan] * 5 + [99.0]
            if v.role == "follower":
                i = v.index
                if res is not None:
                    u = res.U[i] if res.U.shape[1] >= 2 else np.array([res.U[i, 0], nan])
                    sp, err, clip = res.horizontal[i], res.err_m[i], float(res.clipped[i])
                else:
                    u, sp, err, clip = (nan, nan), (nan, nan), nan, 0.0
                st = "X" if v.failsafe else ("H" if v.held else ("F" if v.setpoint_kind == "formation" else "-"))
                sf = f.ticker.safety if res is not None else None
                filt = (float(sf.last_active[i]), float(sf.last_correction[i])) if sf is not None else (nan, nan)
                row += [u[0], u[1], sp[0], sp[1], err, clip, st, filt[0], filt[1]]
            elif res is not None:
                ref = [res.XL[v.index][self.pidx[c]] for c in range(min(2, len(self.pidx)))]
                row += (ref + [nan, nan])[:2]
            else:
                row += [nan, nan]
        dm = f.supervisor.dmin_followers
        if dm is not None and f.phase == "formation":
            row += [float(x) for x in dm[0]] + [float(dm[1])]
        else:
            row += [nan] * (len(self.group_names) + 1)
        self.rec.row(tuple(row))
