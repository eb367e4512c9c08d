"""End-to-end: `tvgf fly` / `tvgf demo` against the built-in fleet running as its own process.

Everything on 127.0.0.1 with free ports; flights are shortened (altitude 3 m, 15-25 s of
formation) so the file runs in a few minutes on 2 cores.
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from gcs.cli.demo import fleet_arguments
from gcs.cli.fleet_process import FleetProcess
from gcs.mission.loader import load_mission

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parents[1]
DEMO = str(ROOT / "missions" / "demo-uav.yaml")
PAPER = str(ROOT / "missions" / "paper-uav.yaml")
KEY = "00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff"


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def tvgf(cmd: str, *args, timeout=240):
    """Run ``tvgf CMD ARGS`` (the console script's module, gcs.cli) in a subprocess."""
    return subprocess.run([sys.executable, "-m", "gcs.cli", cmd, *args], cwd=str(ROOT), env=_env(),
                          capture_output=True, text=True, timeout=timeout)


def connect_args(mission_path: str, fleet: FleetProcess, override: dict | None = None) -> list[str]:
    ms = load_mission(mission_path)
    urls = fleet.urls_by_name()
    out = []
    for v in ms.vehicles:
        url = (override or {}).get(v.agent, urls[v.agent])
        out += ["--connect", f"{v.agent}={url}"]
    return out


class running_fleet:
    def __init__(self, mission=DEMO, faults=None, loss=0.0, key=None, model="px4"):
        self.fleet = FleetProcess(fleet_arguments(mission, model, loss, faults, key, []))

    def __enter__(self) -> FleetProcess:
        self.fleet.start()
        return self.fleet

    def __exit__(self, *exc):
        self.fleet.stop()


def formation_started(out: Path, timeout: float) -> bool:
    """Wait until the run folder's events.jsonl says the formation started (False on timeout)."""
    end = time.monotonic() + timeout
    ev = out / "events.jsonl"
    while time.monotonic() < end:
        if ev.exists() and "formation started" in ev.read_text():
            return True
        time.sleep(0.2)
    return False


def summary(folder) -> dict:
    return json.loads((Path(folder) / "summary.json").read_text())


def test_demo_converges_keeps_rmin_and_writes_the_run_folder(demo_run):
    """`tvgf demo --duration 20 --altitude 3` (tests/conftest.py's demo_run, which test_report.py
    reports on too)."""
    r, out = demo_run
    assert r.returncode == 0, r.stderr[-2000:]
    s = json.loads(r.stdout)
    assert s["formation_reached"] and s["status"] == "completed"
    assert s["final_position_error_max"] <= s["tolerance"] == 1.0
    assert s["final_error_max"] < 1.0
    for g, m in s["min_distance"]["groups"].items():
        assert m["value"] > s["r_min"], g
    assert s["min_distance"]["between_groups"]["value"] > s["r_min"]
    assert all(v == 0 for v in s["time_below_rmin"].values())
    assert s["link"]["setpoint_gap_max"] < 0.5
    assert s["loop"]["scheduling"] == "normal priority"          # --realtime is opt-in
    assert s["failsafes"] == [] and s["forced"] == []
    assert all(s["landed_at_end"].values()) and s["armed_at_end"] == []
    assert s["preflight"]["ground"]["ok"] and s["preflight"]["hover"]["ok"]
    # records: ticks.csv header and formation rows, events, tlog readable by pymavlink
    rows = (out / "ticks.csv").read_text().splitlines()
    head = rows[0].split(",")
    assert {"t", "phase", "F1.n", "F1.ux", "F1.err", "L1.refn", "dmin.G1", "dmin.between"} <= set(head)
    assert sum(1 for ln in rows if ",formation," in ln) > 300
    log = mavutil.mavlink_connection(str(out / "telemetry.tlog"))
    types = set()
    gpi: dict[int, list[float]] = {}         # GLOBAL_POSITION_INT receive times per vehicle
    masks = set()
    while True:
        m = log.recv_match()
        if m is None:
            break
        types.add(m.get_type())
        if m.get_type() == "GLOBAL_POSITION_INT":
            gpi.setdefault(m.get_srcSystem(), []).append(m._timestamp)
        if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            masks.add(m.type_mask)
    assert {"HEARTBEAT", "LOCAL_POSITION_NED", "SET_POSITION_TARGET_LOCAL_NED", "COMMAND_ACK"} <= types
    # only the input combinations PX4 documents for multicopters (position, velocity, acceleration
    # only; position + velocity; position + velocity + acceleration; yaw ignored): no partial vectors
    assert masks and masks <= {0x0DF8, 0x0DC7, 0x0C3F, 0x0DC0, 0x0C00}, masks
    assert 0x0C00 in masks                   # the formation itself (demo-uav's pva): position, velocity, acceleration
    # the bridge's stream requests took effect: GLOBAL_POSITION_INT asked for at 2 Hz (the fleet's
    # default is 10 Hz, as PX4's onboard link streams it faster than the bridge needs)
    assert len(gpi) == 13
    for sysid, ts in gpi.items():
        late = [x for x in ts if x > ts[0] + 15.0]
        assert late and len(late) / (late[-1] - late[0] + 1e-9) < 3.0, (sysid, len(late))
    assert (out / "preflight-hover.json").exists() and (out / "mission.yaml").exists()


def test_packet_loss_10_percent_still_converges(tmp_path):
    """The fleet drops 10 % of the datagrams both ways: the formation is still reached without a
    failsafe. Flown with --no-entry from the hover after takeoff (the fleet boots every vehicle on its
    slot): with the loss a vehicle often hovers > 0.8 m off its slot (an origin estimated from
    GLOBAL_POSITION_INT - LOCAL_POSITION_NED), and the entry's layers then took 35 s of the CI run;
    the entry is not what this test checks."""
    with running_fleet(loss=10) as fl:
        r = tvgf("fly", DEMO, *connect_args(DEMO, fl), "--no-entry", "--duration", "20", "--altitude", "3",
                 "--out", str(tmp_path / "r"), "--json")
    assert r.returncode == 0, r.stderr[-2000:]
    s = json.loads(r.stdout)
    assert s["formation_reached"]
    assert 0.06 < s["link"]["loss_fraction"] < 0.15          # telemetry sequence gaps: ~10 %
    assert s["failsafes"] == []


def test_signed_flight_and_unsigned_telemetry_ignored(tmp_path):
    # the fleet signs with KEY and the bridge requires signed telemetry: the flight works
    r = tvgf("demo", "--duration", "10", "--altitude", "3", "--signing-key", KEY, "--out",
                str(tmp_path / "signed"), "--json")
    assert r.returncode == 0, r.stderr[-2000:]
    s = json.loads(r.stdout)
    assert s["formation_reached"] and s["link"]["signed"]
    assert KEY not in r.stdout + r.stderr
    for f in (tmp_path / "signed").rglob("*"):          # the run folder and its report/ figures
        if f.is_file() and f.suffix != ".tlog":
            assert KEY not in f.read_text(errors="replace"), f
    # an unsigned fleet: the bridge (requiring signatures) hears nothing and says so
    with running_fleet() as fl:
        r = tvgf("fly", DEMO, *connect_args(DEMO, fl), "--signing-key", KEY, "--require-signed",
                    "--connect-timeout", "3", "--out", str(tmp_path / "unsigned"))
    assert r.returncode == 1
    assert "no HEARTBEAT" in r.stderr and "signing" in r.stderr
    s = summary(tmp_path / "unsigned")
    assert s["link"]["unsigned_rejected"] > 0 and s["armed_at_end"] == []


def test_link_cut_failsafes_that_vehicle_and_its_group_while_the_rest_go_on(tmp_path):
    faults = tmp_path / "faults.yaml"
    # fleet time: with PX4 SIH's takeoff (~9 s) the formation starts ~29 s after the fleet (CI
    # 2026-12-22: 28.2 s of the run); --no-entry (the fleet boots every vehicle on its slot) keeps the
    # entry's layers out, which otherwise pushed the start to ~45 s whenever a vehicle hovered > 0.8 m
    # off its slot after lift-off. The cut at 42 s then falls ~13 s into the 22-s formation
    faults.write_text("vehicles:\n  - name: F10\n    link_cut: [42, 300]\n")
    with running_fleet(faults=str(faults)) as fl:
        r = tvgf("fly", DEMO, *connect_args(DEMO, fl), "--no-entry", "--duration", "22", "--altitude", "3",
                    "--land-timeout", "15", "--out", str(tmp_path / "r"))
    assert r.returncode == 1, r.stdout[-3000:]                  # the whole formation was not reached
    s = summary(tmp_path / "r")
    reasons = {(f["vehicle"], f["reason"].split(";")[0][:20]) for f in s["failsafes"]}
    assert any(v == "F10" and "telemetry stale" in why for v, why in reasons), s["failsafes"]
    assert "formation started" in (tmp_path / "r" / "events.jsonl").read_text(), "the cut came before the formation"
    assert "G3" in s["held_groups"] and "G1" not in s["held_groups"] and "G2" not in s["held_groups"]
    assert s["final_error_group"]["G1"] < 1.0 and s["final_error_group"]["G2"] < 1.0
    assert all(s["landed_at_end"][v] for v in s["landed_at_end"] if v != "F10")
    ev = [json.loads(ln) for ln in (tmp_path / "r" / "events.jsonl").read_text().splitlines()]
    assert any(e["kind"] == "failsafe" and e["vehicle"] == "F10" for e in ev)


def test_sigint_lands_everything(tmp_path):
    out = tmp_path / "r"
    with running_fleet() as fl:
        p = subprocess.Popen([sys.executable, "-m", "gcs.cli", "fly", DEMO, *connect_args(DEMO, fl), "--duration", "60",
                              "--altitude", "3", "--no-entry", "--out", str(out)], cwd=str(ROOT), env=_env(),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        # PX4 SIH's takeoff (~9 s): the formation ~30 s after the start (--no-entry: the entry's layers,
        # flown when the wander after lift-off leaves a vehicle > 0.8 m off its slot, are not what this
        # checks)
        if not formation_started(out, 120):
            p.kill()
            pytest.fail("formation never started")
        time.sleep(2.0)
        p.send_signal(signal.SIGINT)
        stdout, stderr = p.communicate(timeout=90)
    assert p.returncode == 130, stderr[-2000:]
    s = summary(out)
    assert s["status"] == "interrupted"
    assert s["armed_at_end"] == [] and all(s["landed_at_end"].values()) and len(s["landed_at_end"]) == 13


def test_refused_arm_names_the_vehicle_and_disarms_the_others(tmp_path):
    faults = tmp_path / "faults.yaml"
    faults.write_text("vehicles:\n  - name: F3\n    refuse_arm: true\n")
    with running_fleet(faults=str(faults)) as fl:
        r = tvgf("fly", DEMO, *connect_args(DEMO, fl), "--arm-timeout", "3", "--out", str(tmp_path / "r"))
    assert r.returncode == 1
    err = r.stderr.strip().splitlines()[-1]
    assert "F3 (sysid 3" in err and "arming refused" in err and "refuse_arm" in err, err
    s = summary(tmp_path / "r")
    assert s["armed_at_end"] == []


def test_missing_vehicle_is_named(tmp_path):
    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)     # a port that answers nothing
    silent.bind(("127.0.0.1", 0))
    with silent, running_fleet() as fl:
        r = tvgf("fly", DEMO, *connect_args(DEMO, fl, {"F3": "udpout:127.0.0.1:%d" % silent.getsockname()[1]}),
                 "--connect-timeout", "3", "--out", str(tmp_path / "r"), "--realtime")
    assert r.returncode == 1
    err = r.stderr.strip().splitlines()[-1]
    assert "1 of 13 vehicle(s) not ready" in err and "F3 (sysid 3" in err and "no HEARTBEAT" in err, err
    # --realtime: what the kernel granted is logged and in the summary, whichever it was
    sched = summary(tmp_path / "r")["loop"]["scheduling"]
    assert sched == "SCHED_RR priority 10" or sched.startswith("normal priority (SCHED_RR refused")
    assert f"--realtime: {sched}" in (tmp_path / "r" / "events.jsonl").read_text()


def test_bad_url_is_one_line_exit_2(tmp_path):
    r = tvgf("fly", DEMO, "--connect", "F3=udpin:127.0.0.1:99999", "--out", str(tmp_path / "r"))
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "F3 (sysid 3)" in r.stderr and "99999" in r.stderr
    r = tvgf("fly", DEMO, "--connect", "L2=serial-port-7", "--out", str(tmp_path / "r"))
    assert r.returncode == 2 and "L2 (sysid 12)" in r.stderr and "expected udpin:HOST:PORT" in r.stderr
    r = tvgf("fly", DEMO, "--connect", "F99=udpin:127.0.0.1:14540", "--out", str(tmp_path / "r"))
    assert r.returncode == 2 and "'F99' is not an agent name" in r.stderr


def test_failing_preflight_refuses_to_arm_unless_forced(tmp_path):
    with running_fleet(mission=PAPER) as fl:
        r = tvgf("fly", PAPER, *connect_args(PAPER, fl), "--out", str(tmp_path / "r"))
        assert r.returncode == 1
        # the paper's initial states put F5 and F10 0.78 m apart: the ground separation refuses first
        assert "F5 and F10 stand 0.78 m apart on the ground" in r.stderr and "nothing armed" in r.stderr
        s = summary(tmp_path / "r")
        assert s["armed_at_end"] == [] and s["status"] == "preflight_failed"
        log = mavutil.mavlink_connection(str(tmp_path / "r" / "telemetry.tlog"))
        while True:
            m = log.recv_match(type="COMMAND_LONG")
            if m is None:
                break
            assert m.command != mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM


def test_mavsdk_backend_flies_the_same_mission(tmp_path):
    with running_fleet() as fl:
        r = tvgf("fly", DEMO, *connect_args(DEMO, fl), "--backend", "mavsdk", "--duration", "15",
                    "--altitude", "3", "--out", str(tmp_path / "r"), "--json")
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads(r.stdout)
    assert s["backend"] == "mavsdk" and s["formation_reached"]
    assert s["min_distance"]["between_groups"]["value"] > s["r_min"]
    assert s["link"]["setpoint_gap_max"] < 0.5
    assert s["armed_at_end"] == [] and all(s["landed_at_end"].values())
    assert "Debug" not in r.stderr


def test_demo_sigint_lands_everything_stops_its_fleet_and_flushes_the_run_folder(tmp_path):
    """Ctrl-C on `tvgf demo` (which starts the fleet itself): exit 130, every vehicle landed and
    disarmed, the fleet process gone, summary.json written and saying 'interrupted'."""
    import psutil
    import threading
    out = tmp_path / "r"
    p = subprocess.Popen([sys.executable, "-m", "gcs.cli", "demo", "--duration", "60", "--altitude", "3",
                          "--out", str(out)], cwd=str(ROOT), env=_env(), stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    started = threading.Event()

    def read():
        for ln in p.stdout:
            lines.append(ln)
            if "formation started" in ln:
                started.set()
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        assert started.wait(90), "formation never started:\n" + "".join(lines[-20:])
        children = psutil.Process(p.pid).children(recursive=True)
        fleets = [c for c in children if "gcs.cli fleet" in " ".join(c.cmdline())]
        assert len(fleets) == 1, [c.cmdline() for c in children]
        time.sleep(2.0)
        p.send_signal(signal.SIGINT)
        p.wait(120)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    reader.join(5)
    stderr = p.stderr.read()
    assert p.returncode == 130, stderr[-2000:]
    text = "".join(lines)
    assert "Ctrl-C: stopping the formation, landing everything" in text
    assert "all vehicles landed and disarmed" in text
    assert "flight demo-uav: interrupted" in text                       # the summary was printed
    s = summary(out)                                                    # logs flushed on this path too
    assert s["status"] == "interrupted" and s["exit_code"] == 130
    assert s["armed_at_end"] == [] and len(s["landed_at_end"]) == 13 and all(s["landed_at_end"].values())
    assert any(json.loads(ln)["text"].startswith("interrupted") for ln in
               (out / "events.jsonl").read_text().splitlines())
    assert (out / "ticks.csv").read_text().count(",formation,") > 20
    for f in fleets:                                                    # no orphan fleet process
        assert not f.is_running() or f.status() == psutil.STATUS_ZOMBIE, f.cmdline()


def test_demo_third_ctrl_c_quits_at_once_and_takes_its_fleet_along(tmp_path):
    """Ctrl-C three times ("quit without waiting"): exit 130 at once, summary written, and the fleet
    the demo started does not outlive it (no orphan simulator left running)."""
    import psutil
    out = tmp_path / "r"
    p = subprocess.Popen([sys.executable, "-m", "gcs.cli", "demo", "--duration", "60", "--altitude", "3",
                          "--out", str(out), "--quiet"], cwd=str(ROOT), env=_env(), stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE, text=True)
    try:
        if not formation_started(out, 90):
            pytest.fail("formation never started")
        fleets = [c for c in psutil.Process(p.pid).children(recursive=True) if "gcs.cli fleet" in " ".join(c.cmdline())]
        assert len(fleets) == 1
        for _ in range(3):
            p.send_signal(signal.SIGINT)
            time.sleep(0.3)
        p.wait(20)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130, p.stderr.read()[-2000:]
    s = summary(out)
    assert s["status"] == "interrupted"
    gone, alive = psutil.wait_procs(fleets, timeout=10)
    for a in alive:                      # do not leave it behind even when the test fails
        a.kill()
    assert not alive, f"fleet still running after the demo exited: {[a.pid for a in alive]}"
