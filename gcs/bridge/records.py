"""The run folder of one flight.

Files (all written as the flight goes, flushed at least once a second and on every exit path):

* ``ticks.csv``     one row per loop tick. Columns: ``t`` (s of formation time; negative before the
  formation starts), ``wall`` (UNIX s), ``phase`` (hover|formation|finish), ``loop_dt`` (s since the
  previous tick), then per agent ``NAME.n, NAME.e, NAME.d`` (mission NED m), ``NAME.vn, NAME.ve``
  (m/s), ``NAME.age`` (s since its last position), and for followers ``NAME.ux, NAME.uy`` (u_i of
  protocol (6), m/s^2 along the state's position axes), ``NAME.spx, NAME.spy`` (the horizontal
  setpoint sent: acceleration m/s^2 or velocity m/s in the mission frame), ``NAME.err`` (position
  tracking error ||p_i - h_i,p - p_0k|| m), ``NAME.clip`` (1 if clipped this tick), ``NAME.state``
  (F formation, H held, X failsafe, - not streaming); for leaders ``NAME.refn, NAME.refe`` (x_0k(t));
  then ``dmin.GROUP`` per group and ``dmin.between`` (m, smallest distance among followers).
* ``events.jsonl``  one JSON object per event (``t``, ``wall``, ``kind`` info|warn|failsafe|override|
  error, ``vehicle``, ``text``): every failsafe with its reason, warnings, the --force override.
* ``telemetry.tlog`` every MAVLink message received and sent (see :mod:`.link`).
* ``preflight-ground.json``, ``preflight-hover.json``  the `tvgf check` reports on measured states.
* ``mission.yaml``  the mission as flown (signing key removed), for ``tvgf report``.
* ``summary.json``  see :func:`gcs.bridge.session.Session.summary`.
"""
from __future__ import annotations

import json
import os
import time

import yaml

from gcs.jsonable import json_default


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
        self._fmt = ",".join("%s" if c in text_cols else "%.5g" for c in columns) + "\n"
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
