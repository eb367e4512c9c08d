"""Loop timing (gcs.bridge.realtime)."""
from __future__ import annotations

from pathlib import Path





def test_realtime_priority_reports_what_the_kernel_granted():
    """--realtime: SCHED_RR if permitted, else normal priority; the text says which (run in a child
    process so the test runner keeps its own scheduling)."""
    import subprocess
    import sys
    code = ("import os; from gcs.bridge.realtime import realtime_priority; r = realtime_priority(); "
            "print(r); print(os.sched_getscheduler(0) == os.SCHED_RR)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    said, is_rr = out.stdout.strip().splitlines()
    assert said in ("SCHED_RR priority 10",) or said.startswith("normal priority (SCHED_RR refused")
    assert (is_rr == "True") == said.startswith("SCHED_RR")
