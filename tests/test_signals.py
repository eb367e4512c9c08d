"""Issue 11 item 7: SIGINT and SIGTERM at every phase of ``tvgf fly`` exit 130 with a run folder whose
files parse, and nothing is left armed.

For each phase (connect, preflight, arm, takeoff, entry, formation, landing) and each signal, one flight
of missions/sitl-px4.yaml (6 vehicles; its horizon cut to 10 s so that the preflights take a second)
against its own built-in fleet, at 3 m with 2 s of formation and without the entry except in the entry
case; the 14 flights run WORKERS at a time. The moment is found from the flight's own output (the line
that starts the phase, then a short wait well inside it); in the connect case the fleet boots 20 s late
so that the phase lasts, and in the entry case the polygons are turned so that the vehicles are off
their slots (on them the entry is skipped). The flight's events.jsonl names the phase the signal arrived in, and the test
checks it is the intended one. Afterwards: exit status 130, the summary line and no traceback,
summary.json (status interrupted), events.jsonl (one JSON object a line) and ticks.csv (rows as long
as the header) parse, summary.json says nothing is armed, and the fleet itself, asked over MAVLink,
reports every vehicle disarmed. A last case signals the process while Python is still importing
(before any handler of the flight exists); two more send the signal from inside code that swallows
it (an import, the mission's loading), as an imported library once did in CI.

The table of outcomes is printed at the end of each case (``-s``).
"""
from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from gcs.cli.demo import fleet_arguments  # noqa: E402
from gcs.cli.fleet_process import FleetProcess  # noqa: E402
from gcs.mission.loader import load_mission  # noqa: E402

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parents[1]
MISSION = str(ROOT / "missions" / "sitl-px4.yaml")
#: flights at a time (each: a fleet and a bridge, mostly waiting); 4 when another pytest-xdist worker
#: flies real SITL next to this one (the README's ``-n 2``)
WORKERS = 4 if os.environ.get("PYTEST_XDIST_WORKER") else 7

CONNECT_BOOT_DELAY_S = 20.0

# phase -> (what in the flight's output starts it, seconds to wait after it, the flight's phase name)
PHASES = {
    "connect": ("connecting to ", 0.3, "connect"),
    "preflight": ("agent    sysid", 0.3, "preflight"),
    "arm": ("arming ...", 0.05, "arm"),         # the arm takes a HEARTBEAT or two (~0.5-1 s)
    "takeoff": ("taking off ...", 1.0, "takeoff"),
    "entry": ("vehicles in OFFBOARD", 0.5, "entry"),
    "formation": ("formation started", 1.0, "formation"),
    "landing": ("landing 6 vehicle(s) (completed)", 1.0, "finish"),
}


def _env():
    return {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}


def armed_vehicles(fleet: FleetProcess, seconds: float = 2.0) -> dict[int, bool]:
    """sysid -> armed, from each vehicle's own HEARTBEATs (the fleet, not the bridge's view)."""
    out: dict[int, bool] = {}
    conns = [mavutil.mavlink_connection(f"udpout:127.0.0.1:{fleet.port(i)}", source_system=254)
             for i in range(len(fleet.vehicles))]
    try:
        end = time.monotonic() + seconds
        while time.monotonic() < end and len(out) < len(conns):
            for c in conns:
                c.mav.heartbeat_send(6, 8, 0, 0, 4)          # the vehicle answers whoever talks to it
                m = c.recv_match(type="HEARTBEAT", blocking=False)
                while m is not None:
                    if m.get_srcComponent() == 1 and m.type != 6:
                        out[m.get_srcSystem()] = bool(m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                    m = c.recv_match(type="HEARTBEAT", blocking=False)
            time.sleep(0.1)
    finally:
        for c in conns:
            c.close()
    return out


def _fly_and_signal(phase: str, sig: signal.Signals, tmp: Path) -> dict:
    marker, wait_s, _ = PHASES[phase]
    out = tmp / f"{phase}-{sig.name}"
    # the connect case: vehicles boot 20 s late, so that the phase lasts (the flight itself starts in
    # 2-3 s, but 6-7 s while real SITL flies on the other worker: with a 6-s boot delay the vehicles
    # were up and the signal came in the preflight, CI-like run of 2026-12-25)
    boot_delay = CONNECT_BOOT_DELAY_S if phase == "connect" else 0.5
    fleet = FleetProcess(fleet_arguments(MISSION, "px4", 0.0, None, None, []), boot_delay=boot_delay)
    fleet.start()
    booted = time.monotonic() + boot_delay
    res = {"phase": phase, "signal": sig.name, "out": out}
    try:
        urls = fleet.urls_by_name()
        conn = [a for v in load_mission(MISSION).vehicles for a in ("--connect", f"{v.agent}={urls[v.agent]}")]
        errf = open(tmp / f"{phase}-{sig.name}.stderr", "w+")
        extra = [] if phase == "entry" else ["--no-entry"]      # the entry costs 15-20 s; only its case needs it
        p = subprocess.Popen([sys.executable, "-u", "-m", "gcs.cli", "fly", str(_short_mission(tmp, phase == "entry")), *conn, "--duration", "2",
                              "--altitude", "3", "--out", str(out), "--land-timeout", "40", *extra], cwd=str(ROOT),
                             env=_env(), stdout=subprocess.PIPE, stderr=errf, text=True)
        lines: list[str] = []
        seen = threading.Event()

        def reader():
            for ln in p.stdout:
                lines.append(ln)
                if marker in ln:
                    seen.set()
        th = threading.Thread(target=reader, daemon=True)
        th.start()
        if not seen.wait(240):
            p.kill()
            pytest.fail(f"{phase}: never saw {marker!r}; output: {''.join(lines)[-2000:]}")
        if wait_s is None:           # the entry: its first step is well under way
            time.sleep(1.0)
        else:
            time.sleep(wait_s)
        p.send_signal(sig)
        try:
            p.wait(timeout=120)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
            pytest.fail(f"{phase} {sig.name}: still running 120 s after the signal")
        th.join(10)
        errf.seek(0)
        err = errf.read()
        errf.close()
        res.update(rc=p.returncode, stderr=err, stdout="".join(lines),
                   armed=armed_vehicles(fleet, max(2.0, booted + 3.0 - time.monotonic())))
    finally:
        fleet.stop()
    return res


def _short_mission(tmp: Path, turned: bool = False) -> Path:
    """sitl-px4 with a 10 s horizon: its two preflights take ~1 s instead of ~6 s each (same vehicles).
    ``turned``: the polygons turned by 0.8 rad, so that the vehicles (placed by the fleet on sitl-px4's
    slots) are not on their slots and the entry flies its layers (on the slots it is skipped)."""
    path = tmp / f"sitl-px4-short{'-turned' if turned else ''}.yaml"
    if not path.exists():
        text = Path(MISSION).read_text()
        assert "\nhorizon: 60 " in text and text.count("phase: 0.0,") == 2
        text = text.replace("\nhorizon: 60 ", "\nhorizon: 10 ", 1)
        path.write_text(text.replace("phase: 0.0,", "phase: 0.8,") if turned else text)
    return path


def _check_run_folder(out: Path) -> dict:
    """summary.json, events.jsonl and ticks.csv parse: (summary, events, tick rows)."""
    s = json.loads((out / "summary.json").read_text())
    events = [json.loads(ln) for ln in (out / "events.jsonl").read_text().splitlines() if ln.strip()]
    with open(out / "ticks.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows, "ticks.csv has no header"
    assert all(len(r) == len(rows[0]) for r in rows[1:]), "ticks.csv rows of other lengths than the header"
    return {"summary": s, "events": events, "ticks": len(rows) - 1}


def test_sigint_and_sigterm_at_every_phase_exit_130_with_a_run_folder_and_nothing_armed(tmp_path, capsys):
    """The 14 cases run WORKERS at a time, the longest first (each has its own fleet and ports)."""
    cases = [(ph, sig) for ph in reversed(list(PHASES)) for sig in (signal.SIGINT, signal.SIGTERM)]
    results: dict[tuple, dict] = {}

    def run(case):
        try:
            results[case] = _fly_and_signal(case[0], case[1], tmp_path)
        except BaseException as exc:            # noqa: BLE001 - reported below
            results[case] = {"error": exc}
    t0 = time.monotonic()
    with ThreadPoolExecutor(WORKERS) as pool:
        list(pool.map(run, cases))
    table, problems = [], []
    for phase in PHASES:
        for sig in (signal.SIGINT, signal.SIGTERM):
            r, name = results[(phase, sig)], sig.name
            if "error" in r:
                problems.append(f"{phase} {name}: {r['error']!r}")
                continue
            try:
                rf = _check_run_folder(r["out"])
            except Exception as exc:            # noqa: BLE001
                problems.append(f"{phase} {name}: run folder: {exc!r}")
                continue
            s, ev = rf["summary"], rf["events"]
            where = [e["text"] for e in ev if e["text"].startswith(f"{name} during the ")]
            seen = where[0].split(" during the ")[1].split(" phase")[0] if where else "?"
            fleet_armed = sorted(k for k, a in r["armed"].items() if a)
            table.append(f"{phase:>9} {name:<7} -> exit {r['rc']}, status {s['status']}, in phase {seen}; files parse "
                         f"(ticks.csv {rf['ticks']} rows, {len(ev)} events); armed at end {s['armed_at_end']}, "
                         f"fleet armed {fleet_armed} of {len(r['armed'])}")
            checks = [
                (r["rc"] == 130, f"exit {r['rc']}: {r['stderr'][-600:]}"),
                ("Traceback" not in r["stderr"] + r["stdout"], f"traceback: {r['stderr'][-1500:]}"),
                ("flight sitl-px4: interrupted" in r["stdout"], f"no summary line: {r['stdout'][-600:]}"),
                (s["status"] == "interrupted" and s["exit_code"] == 130, f"summary {s['status']} {s['exit_code']}"),
                (seen == PHASES[phase][2], f"the signal came in the {seen} phase"),
                (s["armed_at_end"] == [], f"armed at end {s['armed_at_end']}"),
                (len(r["armed"]) == 6 and not fleet_armed, f"fleet: {r['armed']}"),
                (phase not in ("formation", "landing") or rf["ticks"] > 0, "no formation ticks"),
            ]
            problems += [f"{phase} {name}: {why}" for ok, why in checks if not ok]
    with capsys.disabled():
        print(f"\nsignals: {len(cases)} flights in {time.monotonic() - t0:.0f} s ({WORKERS} at a time)\n"
              + "\n".join(table))
    assert not problems, "\n".join(problems)


def _free_udp_port_base(n: int = 6) -> int:
    """A base port with n free UDP ports on 127.0.0.1 after it: the start-up cases must not reach the
    PX4 SITL ports (14540...) that a real-SITL test on the other pytest-xdist worker may be using."""
    import random
    import socket
    for _ in range(200):
        base = random.randrange(20000, 60000 - n)
        socks = []
        try:
            for k in range(n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", base + k))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free UDP port range on 127.0.0.1")


def _start_up_command(out: Path) -> list[str]:
    return ["fly", MISSION, "--out", str(out), "--port-base", str(_free_udp_port_base()), "--connect-timeout", "20"]


def test_a_signal_during_start_up_exits_130_without_a_traceback(tmp_path):
    """Before gcs.cli.main has installed anything (Python still importing): one line, exit 130."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        p = subprocess.Popen([sys.executable, "-m", "gcs.cli", *_start_up_command(tmp_path / sig.name)],
                             cwd=str(ROOT), env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(0.3)                 # Python is importing the sub-commands (1-2 s)
        p.send_signal(sig)
        _, err = p.communicate(timeout=60)
        assert p.returncode == 130, (sig.name, p.returncode, err[-2000:])
        assert "Traceback" not in err, err[-2000:]
        assert err.strip().splitlines()[-1].endswith("interrupted"), err[-500:]


#: the console script with one function wrapped so that the signal is sent from inside code that
#: swallows it (as matplotlib's ``except Exception`` around its 3-D axes did in CI: Python 3.11 turns a
#: KeyboardInterrupt inside ``__set_name__`` into a RuntimeError). Arguments: the signal, the module
#: and function to wrap (gcs.cli.main build_parser: while importing; gcs.cli.fly load_mission: after
#: start-up, before the flight's loop), then tvgf's own arguments.
SWALLOWING = """
import importlib, os, signal, sys
sig = getattr(signal, sys.argv[1])
module, name = importlib.import_module(sys.argv[2]), sys.argv[3]
real = getattr(module, name)

def swallowing(*args):
    try:
        os.kill(os.getpid(), sig)
        for _ in range(100000):          # the handler runs here, at the next bytecode boundary
            pass
    except BaseException:                # noqa: BLE001 - the code on the way swallows it
        pass
    return real(*args)

if __name__ == "__main__":
    setattr(module, name, swallowing)
    sys.argv = ["tvgf"] + sys.argv[4:]
    sys.exit(importlib.import_module("gcs.cli.main").main())
"""


def test_a_signal_swallowed_by_an_import_still_exits_130_at_once(tmp_path):
    """CI, 2026-12-25: a SIGTERM while the sub-commands imported was lost inside an import, and the
    flight went on (connecting for 60 s). During start-up a signal now exits at once: exit 130, the
    one-line message, no run folder (nothing had started)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        out = tmp_path / sig.name
        p = subprocess.run([sys.executable, "-c", SWALLOWING, sig.name, "gcs.cli.main", "build_parser", *_start_up_command(out)],
                           cwd=str(ROOT), env=_env(), capture_output=True, text=True, timeout=60)
        assert p.returncode == 130, (sig.name, p.returncode, p.stderr[-2000:])
        assert p.stderr.strip().splitlines() == ["tvgf fly: interrupted"], p.stderr[-2000:]
        assert not out.exists()


def test_a_signal_swallowed_before_the_flight_loop_is_handled_by_the_flight(tmp_path):
    """After start-up a signal raises KeyboardInterrupt and is remembered (gcs.cli.interrupts): one
    swallowed while the mission loads reaches the flight, which stops at once (exit 130, run folder
    with summary.json interrupted and the signal in events.jsonl), instead of connecting and arming."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        out = tmp_path / sig.name
        t0 = time.monotonic()
        p = subprocess.run([sys.executable, "-c", SWALLOWING, sig.name, "gcs.cli.fly", "load_mission", *_start_up_command(out)],
                           cwd=str(ROOT), env=_env(), capture_output=True, text=True, timeout=60)
        assert p.returncode == 130, (sig.name, p.returncode, p.stderr[-2000:])
        assert time.monotonic() - t0 < 15, "the flight waited for its vehicles before stopping"
        assert "Traceback" not in p.stderr, p.stderr[-2000:]
        summ = json.loads((out / "summary.json").read_text())
        assert summ["status"] == "interrupted" and summ["exit_code"] == 130
        events = [json.loads(ln) for ln in (out / "events.jsonl").read_text().splitlines()]
        assert any(e["text"].startswith(f"{sig.name} during the connect phase") for e in events), events
        assert summ["link"]["setpoints_sent"] == 0
