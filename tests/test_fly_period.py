"""End-to-end: a `tvgf fly` whose loop cannot keep its rate warns, then holds its groups
(gcs.bridge.period_monitor), against the built-in fleet on loopback.

The overload is real: the fly process is stopped (SIGSTOP) for 200 ms of every 250 ms once its
formation has started, so its ticks stretch to 200-250 ms, as an overloaded ground station's do. The
mission is demo-uav with stiffer gains (design R = 0.2 I): its certified loop at 20 Hz is stable up to
a constant period of 98.6 ms (demo-uav's own R = 25 I: 458 ms, which the 0.5-s setpoint-gap limit
would meet first)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import yaml
from test_fly_e2e import DEMO, ROOT, _env, connect_args, formation_started, running_fleet, summary

pytestmark = pytest.mark.e2e


def test_a_loop_stretched_past_its_largest_stable_period_warns_then_holds(tmp_path):
    m = yaml.safe_load(open(DEMO))
    m["design"]["R"] = [0.2, 0.2]
    mission = tmp_path / "stiff.yaml"
    mission.write_text(yaml.safe_dump(m, sort_keys=False))
    out = tmp_path / "r"
    with running_fleet(mission=str(mission)) as fl:
        p = subprocess.Popen([sys.executable, "-m", "gcs.cli", "fly", str(mission), *connect_args(str(mission), fl),
                              "--no-entry", "--duration", "14", "--altitude", "3", "--land-timeout", "25",
                              "--out", str(out)], cwd=str(ROOT), env=_env(), stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
        try:
            assert formation_started(out, 120), "the formation never started"
            time.sleep(2.0)                      # 2 s at the nominal rate first
            end = time.monotonic() + 6.0
            while time.monotonic() < end and p.poll() is None:
                os.kill(p.pid, signal.SIGSTOP)
                time.sleep(0.2)
                os.kill(p.pid, signal.SIGCONT)
                time.sleep(0.05)
            _, err = p.communicate(timeout=120)
        finally:
            if p.poll() is None:
                os.kill(p.pid, signal.SIGCONT)
                p.kill()
                p.wait()
    s = summary(out)
    pm = s["loop"]["period_monitor"]
    assert pm["certified_period_s"] == 0.05
    assert 0.09 < pm["largest_stable_period_s"] < 0.11, pm
    # the warning, then the hold. The warning may come before the pulses: in CI (2026-12-25) the
    # machine's own load had the mean at 58 ms at t = 1.1 s, a true warning; the hold came with the
    # pulses (106 ms at t = 3.8 s)
    assert pm["warned_t"] is not None and pm["held_t"] is not None and pm["held_t"] >= pm["warned_t"], pm
    assert pm["window_mean_max_s"] >= pm["largest_stable_period_s"] and pm["ticks_over_certified"] > 0
    events = [json.loads(ln) for ln in (out / "events.jsonl").read_text().splitlines() if ln.strip()]
    warn = [e for e in events if e["kind"] == "warn" and "certificate does not cover this loop" in e.get("text", "")]
    assert len(warn) == 1, warn
    assert set(s["held_groups"]) == {"G1", "G2", "G3"}, s["held_groups"]
    assert all("largest stable period" in r for r in s["held_groups"].values())
    assert not s["formation_reached"] and p.returncode == 1, err[-2000:]
    assert all(s["landed_at_end"].values()), s["landed_at_end"]
