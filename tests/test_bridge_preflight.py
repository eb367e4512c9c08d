"""The flight's preflight worker process (gcs.bridge.preflight.PreflightWorker)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "missions" / "demo-uav.yaml"

# a flight process stand-in: starts the worker as tvgf fly does, prints its pid once warm, then waits
_FLIGHT = f"""
import sys, time
sys.path.insert(0, {str(ROOT)!r})
from gcs.bridge.preflight import PreflightWorker
w = PreflightWorker({str(DEMO)!r})
w.warm.result(timeout=120)
print(next(iter(w.pool._processes)), flush=True)
time.sleep(600)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    return not (stat.exists() and stat.read_text().rsplit(")", 1)[1].split()[0] == "Z")


def test_the_worker_exits_when_its_flight_process_is_killed():
    """SIGKILL runs no cleanup in the flight: its spawned worker (and multiprocessing's resource
    tracker with it) used to stay behind, orphaned; now it sees its parent gone and exits within
    PARENT_POLL_S (0.5 s)."""
    p = subprocess.Popen([sys.executable, "-c", _FLIGHT], stdout=subprocess.PIPE, text=True)
    try:
        worker = int(p.stdout.readline())
        assert _alive(worker)
        time.sleep(1.0)
        assert _alive(worker), "the worker must live as long as its flight"
        p.send_signal(signal.SIGKILL)
        p.wait(10)
        end = time.monotonic() + 10
        while time.monotonic() < end and _alive(worker):
            time.sleep(0.1)
        assert not _alive(worker), f"preflight worker {worker} outlived its killed flight process"
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
