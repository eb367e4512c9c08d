"""Real SITL: our launcher (gcs/cli/sitl.py), the test helpers (tests/sitl.py) and ``tvgf demo --px4`` /
``--ardupilot`` against real PX4 (SIH) and ArduCopter SITL.

The ``sitl``-marked tests need TVGF_PX4_SITL / TVGF_ARDUPILOT_SITL (a launcher script or a build
folder, see tests/sitl.py); in CI they fail without them, elsewhere they are skipped with the
reason. Every SITL test checks that no simulator process outlives it. The tests without the marker
need no SITL (fake builds, port rules, bad input).
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pymap3d
import pytest
from pymavlink import mavutil

import sitl as S
from gcs.cli import sitl as L
from gcs.errors import InputError
from gcs.mission.loader import load_mission

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "missions" / "demo-uav.yaml"
HOME0 = S.DEFAULT_HOME
HOME1 = tuple(float(x) for x in pymap3d.ned2geodetic(20.0, 0.0, 0.0, *HOME0))   # 20 m north of HOME0
M = mavutil.mavlink


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def tvgf(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "gcs.cli", *args], cwd=str(ROOT), env=_env(),
                          capture_output=True, text=True, timeout=timeout)


def ned_of(lat, lon, alt, home):
    """(north, east, down) m of a geodetic point from ``home`` (lat deg, lon deg, alt m)."""
    return tuple(float(x) for x in pymap3d.geodetic2ned(lat, lon, alt, *home))


def recv(conn, types, cond=lambda m: True, timeout=10.0, resend=None):
    """First message of ``types`` meeting ``cond`` within ``timeout`` s; ``resend()`` once a second."""
    end = time.monotonic() + timeout
    last = 0.0
    while time.monotonic() < end:
        if resend is not None and time.monotonic() - last > 1.0:
            last = time.monotonic()
            resend()
        m = conn.recv_match(type=types, blocking=True, timeout=0.2)
        if m is not None and cond(m):
            return m
    return None


def gcs_heartbeat(conn):
    conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)


def read_param(conn, sysid: int, name: str, timeout=10.0):
    """PARAM_VALUE of ``name`` (PARAM_REQUEST_READ by name, re-sent every second)."""
    def ask():
        gcs_heartbeat(conn)
        conn.mav.param_request_read_send(sysid, 1, name.encode(), -1)
    return recv(conn, "PARAM_VALUE", lambda m: m.get_srcSystem() == sysid and m.param_id == name,
                timeout, ask)


def assert_all_gone(pids):
    end = time.monotonic() + 5
    while time.monotonic() < end and any(S.alive(p) for p in pids):
        time.sleep(0.1)
    assert not [p for p in pids if S.alive(p)], "SITL processes left running"


# ---------------------------------------------------------------- no SITL needed
def _fake_px4_tree(root: Path, px4_script: str) -> Path:
    (root / "bin").mkdir(parents=True)
    (root / "etc" / "init.d-posix").mkdir(parents=True)
    (root / "etc" / "init.d-posix" / "rcS").write_text("# fake\n")
    exe = root / "bin" / "px4"
    exe.write_text("#!/bin/sh\n" + px4_script + "\n")
    exe.chmod(0o755)
    for name in ("px4-param", "px4-commander"):             # flattened by a copy: text "px4"
        (root / "bin" / name).write_text("px4")
    (root / "bin" / "px4-alias.sh").write_text("# a real file of the tree\n" * 10)
    return root


def test_flattened_command_links_are_repaired_in_a_shadow_bin(tmp_path):
    tree = _fake_px4_tree(tmp_path / "build", "exit 0")
    before = {f.name: f.read_bytes() for f in (tree / "bin").iterdir()}
    assert L.flattened_links(tree / "bin") == ["px4-commander", "px4-param"]
    shadow = L.repair_px4_bin(tree / "bin", tmp_path / "shadow" / "bin")
    assert shadow == tmp_path / "shadow" / "bin"
    assert os.readlink(shadow / "px4-param") == "px4" and os.readlink(shadow / "px4-commander") == "px4"
    assert (shadow / "px4").resolve() == (tree / "bin" / "px4").resolve()
    assert (shadow / "px4-alias.sh").resolve() == (tree / "bin" / "px4-alias.sh").resolve()
    assert {f.name: f.read_bytes() for f in (tree / "bin").iterdir()} == before      # the build untouched
    # an intact tree is used as it is
    os.unlink(tree / "bin" / "px4-param")
    os.unlink(tree / "bin" / "px4-commander")
    os.symlink("px4", tree / "bin" / "px4-param")
    assert L.flattened_links(tree / "bin") == []
    assert L.repair_px4_bin(tree / "bin", tmp_path / "other") == (tree / "bin").resolve()
    assert not (tmp_path / "other").exists()


def test_ports_follow_px4_and_ardupilot_rules():
    assert [L.px4_api_port(i) for i in (0, 1, 8, 9, 10, 12)] == [14540, 14541, 14548, 14549, 14549, 14549]
    assert L.px4_url(11) == "udpin:127.0.0.1:14549"
    assert [L.ardupilot_url(i) for i in (0, 2)] == ["tcp:127.0.0.1:5760", "tcp:127.0.0.1:5780"]
    assert L.ports("px4", 10) == [(14590, 2), (18580, 2)]           # 14549 belongs to instance 9
    assert [p for p, _ in L.ports("ardupilot", 1)] == [5770, 5772]


def test_homes_come_from_the_ground_slots_in_sysid_order(tmp_path):
    names, homes = L.homes_from_mission(load_mission(str(DEMO)))
    assert len(homes) == 13 and names[:3] == ["F1", "F2", "F3"] and names[10:] == ["L1", "L2", "L3"]
    n, e, d = ned_of(*homes[0], (47.397742, 8.545594, 488.0))          # F1 starts 4 m north of the origin
    assert abs(n - 4.0) < 1e-3 and abs(e) < 1e-3 and abs(d) < 1e-3
    n, e, _ = ned_of(*homes[11], (47.397742, 8.545594, 488.0))         # L2 at (0, 25)
    assert abs(n) < 1e-3 and abs(e - 25.0) < 1e-3
    bad = tmp_path / "bad.yaml"
    bad.write_text(small_mission(2).replace("{name: F2, x0", "{name: F2, vehicle: {sysid: 5}, x0"))
    with pytest.raises(InputError, match="sysid i\\+1"):
        L.homes_from_mission(load_mission(str(bad)))


def test_parameters_are_names_and_finite_numbers():
    assert L.parse_params(["mpc_xy_cruise=4.5", "SYSID_THISMAV=3"]) == {"MPC_XY_CRUISE": "4.5", "SYSID_THISMAV": "3"}
    for bad in ("NOVALUE", "A=nan", "A=x", "1A=2", "TOO_LONG_NAME_OVER_16=1"):
        with pytest.raises(InputError):
            L.parse_params([bad])


def test_silent_or_dying_instance_is_named_with_its_log(tmp_path):
    """wait_ready names the instance and its log (ports chosen by the OS: no real SITL involved)."""
    silent = subprocess.Popen(["sleep", "30"], start_new_session=True)
    dying = subprocess.Popen(["sh", "-c", "exit 3"], start_new_session=True)
    try:
        a = L.Instance(0, 1, HOME0, "udpin:127.0.0.1:0", tmp_path, tmp_path / "i0.log", silent, silent.pid, port=0)
        t0 = time.monotonic()
        with pytest.raises(L.SitlError) as exc:
            L.wait_ready("px4", [a], timeout_s=1.0)
        assert time.monotonic() - t0 < 3
        msg = str(exc.value)
        assert "instance 0 (sysid 1)" in msg and "no HEARTBEAT" in msg and str(tmp_path / "i0.log") in msg
        assert "\n" not in msg
        dying.wait(5)
        b = L.Instance(1, 2, HOME0, "tcp:127.0.0.1:9", tmp_path, tmp_path / "i1.log", dying, dying.pid, port=9)
        with pytest.raises(L.SitlError, match=r"instance 1 \(sysid 2\) exited \(status 3\).*i1.log"):
            L.wait_ready("ardupilot", [b], timeout_s=5.0)
    finally:
        silent.kill()
        silent.wait()


@pytest.mark.e2e
def test_launcher_stops_every_process_of_a_silent_build(tmp_path, monkeypatch):
    """A fake ArduPilot build that never answers and ignores SIGTERM: start() fails with one line
    naming instance 1 and its log, and stop() (SIGKILL after the grace time) leaves nothing behind."""
    import socket
    with socket.socket() as probe:                       # an OS-chosen base instead of 5760 (SITL may run)
        probe.bind(("127.0.0.1", 0))
        base = probe.getsockname()[1]
    monkeypatch.setattr(L, "ARDUPILOT_PORT", base)
    build = tmp_path / "build"
    (build / "bin").mkdir(parents=True)
    exe = build / "bin" / "arducopter"
    exe.write_text("#!/bin/sh\ntrap '' TERM\necho \"$@\" > args.txt\nsleep 60\n")
    exe.chmod(0o755)
    (build / "copter.parm").write_text("FRAME_CLASS 1\n")
    s = L.ArduPilotSitl(build, [HOME0, HOME1], tmp_path / "run", ["FS_GCS_TIMEOUT=7"], ready_timeout_s=1.5,
                        stop_grace_s=0.5)
    t0 = time.monotonic()
    with pytest.raises(L.SitlError) as exc:
        s.start()
    assert time.monotonic() - t0 < 10
    msg = str(exc.value)
    assert "ArduPilot instance 0 (sysid 1) sent no HEARTBEAT" in msg and str(tmp_path / "run" / "i0" / "sitl.log") in msg
    pids = [int((tmp_path / "run" / f"i{i}" / "pid").read_text()) for i in (0, 1)]
    assert_all_gone(pids)
    assert s.instances == [] and L._LIVE == set()
    args = (tmp_path / "run" / "i1" / "args.txt").read_text().split()
    assert args[args.index("-I1") + 2].startswith("47.39792")                # --home lat,lon,alt,0 of instance 1
    assert args[args.index("--defaults") + 1] == f"{build / 'copter.parm'},{tmp_path / 'run' / 'i1' / 'extra.parm'}"
    assert (tmp_path / "run" / "i1" / "extra.parm").read_text() == "SYSID_THISMAV 2\nFS_GCS_TIMEOUT 7\n"


def test_busy_ports_are_named_and_the_shadow_bin_is_removed(tmp_path):
    import glob
    import socket
    import tempfile
    tree = _fake_px4_tree(tmp_path / "build", "sleep 60")
    before = set(glob.glob(os.path.join(tempfile.gettempdir(), "tvgf-px4-bin-*")))
    hold = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        try:
            hold.bind(("127.0.0.1", 18570))        # instance 0's GCS-link port (if nobody has it already)
        except OSError:
            pass
        s = L.Px4Sitl(tree, [HOME0], tmp_path / "run")
        with pytest.raises(L.SitlError, match=r"port\(s\) in use: .*udp 127.0.0.1:18570 \(instance 0\)"):
            s.start()
    finally:
        hold.close()
    assert s._tmp is None and set(glob.glob(os.path.join(tempfile.gettempdir(), "tvgf-px4-bin-*"))) <= before
    assert not (tmp_path / "run").exists() and L._LIVE == set()


@pytest.mark.e2e
def test_instances_sharing_one_port_are_told_apart_by_sysid(tmp_path):
    """PX4 instances 9.. all send their API link to 14549: one socket waits for each sysid's own
    HEARTBEAT (fake senders on an OS-chosen port, no real SITL)."""
    import socket
    import threading
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    stop = threading.Event()

    def send(sysid, delay):
        mav = M.MAVLink(None, srcSystem=sysid, srcComponent=1)
        hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 3, 3)
        gcs = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            time.sleep(delay)
            while not stop.is_set():
                s.sendto(gcs.pack(mav), ("127.0.0.1", port))      # forwarded GCS traffic: not a vehicle
                s.sendto(hb.pack(mav), ("127.0.0.1", port))
                time.sleep(0.1)

    procs = [subprocess.Popen(["sleep", "30"]) for _ in range(3)]
    threads = [threading.Thread(target=send, args=(s, d), daemon=True) for s, d in ((10, 0.0), (12, 0.5))]
    try:
        for t in threads:
            t.start()
        ins = [L.Instance(i, i + 1, HOME0, L.px4_url(i), tmp_path, tmp_path / f"{i}.log", p, p.pid, port=port)
               for i, p in zip((9, 10, 11), procs)]
        ready = L.wait_ready("px4", ins[::2], timeout_s=5.0)        # sysid 10 and 12
        assert sorted(ready) == [9, 11] and ready[11] >= 0.4
        with pytest.raises(L.SitlError, match=r"instance 10 \(sysid 11\) sent no HEARTBEAT to udpin:127.0.0.1:14549"):
            L.wait_ready("px4", ins, timeout_s=1.5)
    finally:
        stop.set()
        for p in procs:
            p.kill()
            p.wait()


def test_sitl_is_found_from_the_environment_and_never_skipped_in_ci(tmp_path, monkeypatch):
    monkeypatch.delenv("TVGF_PX4_SITL", raising=False)
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="TVGF_PX4_SITL is not set: in CI"):
        S.locate("px4")
    monkeypatch.delenv("CI")
    with pytest.raises(pytest.skip.Exception, match="set TVGF_PX4_SITL=/path/to/PX4-Autopilot/build/px4_sitl_default"):
        S.locate("px4")
    monkeypatch.setenv("TVGF_PX4_SITL", str(tmp_path / "absent"))
    with pytest.raises(pytest.fail.Exception, match="no such file"):
        S.locate("px4")                                     # set but wrong: a failure even outside CI
    tree = _fake_px4_tree(tmp_path / "build", "exit 0")
    monkeypatch.setenv("TVGF_PX4_SITL", str(tree))
    assert S.locate("px4").script is None and S.build_dir("px4") == tree.resolve()
    script = tree / "px4-sitl"
    script.write_text("#!/bin/sh\n")
    script.chmod(0o755)
    monkeypatch.setenv("TVGF_PX4_SITL", str(script))
    src = S.locate("px4")
    assert src.script == script.resolve() and src.build == tree.resolve()


@pytest.mark.e2e
def test_demo_refuses_a_bad_dir_and_fleet_options_in_one_line(tmp_path, capsys):
    from gcs.cli.main import main
    cases = [(["--px4", str(tmp_path / "nothing")], "--px4"),
             (["--ardupilot", str(tmp_path)], "--ardupilot"),
             (["--px4", str(_fake_px4_tree(tmp_path / "b", "exit 0")), "--loss", "5"], "--loss"),
             (["--ardupilot", str(tmp_path), "--ardupilot-defaults", str(tmp_path / "no.parm")], "--ardupilot"),
             (["--sitl-param", "A=1"], "--sitl-param")]
    for args, word in cases:
        assert main(["demo", *args, "--out", str(tmp_path / "run")]) == 2, args
        err = capsys.readouterr().err
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len(lines) == 1 and word in lines[0], err
    assert not (tmp_path / "run").exists()
    r = tvgf("demo", "--px4", str(tmp_path / "nothing"), timeout=60)          # the console script's path
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "--px4" in r.stderr, r.stderr


# ---------------------------------------------------------------- real SITL
def small_mission(n: int, radius: float = 3.0) -> str:
    """One group of n followers (sysid 1..n) on a rotating polygon about a virtual leader at rest."""
    fs = "\n".join(f"      - {{name: F{k + 1}, x0: [{radius * math.cos(2 * math.pi * k / n):.3f}, "
                   f"{radius * math.sin(2 * math.pi * k / n):.3f}, 0, 0]}}" for k in range(n))
    edges = "\n".join(f"    - {{from: F{k + 1}, to: F{(k + 1) % n + 1}}}" for k in range(n))
    return textwrap.dedent("""\
        name: sitl-small
        dynamics: {preset: uav, beta1: 0.0, beta2: 0.0, axes: [north, east]}
        r_min: 1.5
        design: {R: [25, 25]}
        horizon: 60
        flight:
          origin: {lat: 47.397742, lon: 8.545594, alt: 488.0}
          altitude: 3.0
          rate: 20
          setpoint: accel
          duration: 5
          tolerance: 1.0
        groups:
          - name: G1
            leader: {name: L1, x0: [0, 0, 0, 0]}
            formation: {shape: polygon, radius: %s, rate: 0.3, phase: 0.0, spin_up: 2.0}
            followers:
        """) % radius + fs + "\ntopology:\n  edges:\n" + edges + "\n  pins:\n    - {leader: L1, follower: F1}\n"


@pytest.mark.sitl
@pytest.mark.parametrize("use", ["env", "launcher"])
def test_px4_two_instances_boot_at_their_homes(tmp_path, use):
    """2 PX4 SIH instances, homes 20 m apart: each sends HEARTBEAT as sysid i+1 on udp 14540+i, its
    GPS_GLOBAL_ORIGIN is its home within 0.5 m (SIH_LOC_LAT0/LON0 are float32: ~0.42 m steps north),
    a --param reaches both, and nothing is left running."""
    t0 = time.monotonic()
    with S.px4_sitl(2, [HOME0, HOME1], ["MPC_XY_CRUISE=4.5"], run_dir=tmp_path / "run", use=use) as run:
        assert run.how == ("script" if use == "env" and S.locate("px4").script else "launcher")
        assert sorted(run.ready_s) == [0, 1] and max(run.ready_s.values()) < 30
        pids = run.pids
        origins = []
        for ins in run.instances:
            conn = mavutil.mavlink_connection(ins.url, source_system=255, source_component=190)
            try:
                hb = recv(conn, "HEARTBEAT", lambda m: m.get_srcSystem() == ins.sysid and m.get_srcComponent() == 1)
                assert hb is not None and hb.autopilot == M.MAV_AUTOPILOT_PX4, f"no HEARTBEAT on {ins.url}"
                org = recv(conn, "GPS_GLOBAL_ORIGIN", lambda m: m.get_srcSystem() == ins.sysid, timeout=10,
                           resend=lambda: conn.mav.command_long_send(
                               ins.sysid, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
                               0, 0, 0, 0, 0, 0))
                assert org is not None, f"instance {ins.index}: no GPS_GLOBAL_ORIGIN"
                o = (org.latitude * 1e-7, org.longitude * 1e-7, org.altitude * 1e-3)
                assert math.dist(ned_of(*o, ins.home), (0, 0, 0)) < 0.5, (ins.index, o, ins.home)
                origins.append(o)
                pv = read_param(conn, ins.sysid, "MPC_XY_CRUISE")
                assert pv is not None and abs(pv.param_value - 4.5) < 1e-6
            finally:
                conn.close()
        n, e, _ = ned_of(*origins[1], origins[0])
        assert abs(n - 20.0) < 0.5 and abs(e) < 0.5
    assert_all_gone(pids)
    print(f"PX4 x2 via {use}: {time.monotonic() - t0:.1f} s")


@pytest.mark.sitl
@pytest.mark.parametrize("use", ["env", "launcher"])
def test_ardupilot_boots_and_answers_over_tcp(tmp_path, use):
    """1 ArduCopter instance: HEARTBEAT from sysid 1 on TCP 5760, PARAM_REQUEST_READ answers
    SYSID_THISMAV = 1 and a --param reaches it; nothing is left running."""
    t0 = time.monotonic()
    with S.ardupilot_sitl(1, [HOME1], ["FS_GCS_TIMEOUT=7"], run_dir=tmp_path / "run", use=use) as run:
        ins = run.instances[0]
        assert ins.url == "tcp:127.0.0.1:5760" and run.ready_s[0] < 30
        pids = run.pids
        conn = mavutil.mavlink_connection(ins.url, source_system=255, source_component=190, autoreconnect=False)
        try:
            hb = recv(conn, "HEARTBEAT", lambda m: m.get_srcSystem() == 1 and m.type != M.MAV_TYPE_GCS)
            assert hb is not None and hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
            pv = read_param(conn, 1, "SYSID_THISMAV")
            assert pv is not None and pv.param_value == 1
            pv = read_param(conn, 1, "FS_GCS_TIMEOUT")
            assert pv is not None and pv.param_value == 7
        finally:
            conn.close()
    assert_all_gone(pids)
    print(f"ArduPilot x1 via {use}: {time.monotonic() - t0:.1f} s")


def _demo_checks(out: Path, r, n: int):
    assert r.returncode in (0, 1), r.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    events = (out / "events.jsonl").read_text()
    assert s["status"] == "completed", (s.get("error"), r.stderr[-2000:])
    assert "formation started" in events
    assert sorted(s["landed_at_end"]) == [f"F{k + 1}" for k in range(n)] and all(s["landed_at_end"].values())
    assert s["armed_at_end"] == []
    assert s["demo"]["sitl"]["instances"] == n
    pids = [int((p / "pid").read_text()) for p in sorted((out / "sitl").glob("i*")) if (p / "pid").exists()]
    assert len(pids) == n
    assert_all_gone(pids)
    return s


@pytest.mark.sitl
def test_demo_px4_flies_real_sitl_and_stops_it(tmp_path):
    """`tvgf demo MISSION --px4 BUILD`: 3 PX4 instances at their ground slots; the flight connects,
    arms, takes off, runs the formation and lands with every vehicle disarmed; the SITL is stopped.
    The formation accuracy on real PX4 is not asserted here (issue 13 item 2)."""
    build = S.build_dir("px4")
    mission = tmp_path / "m.yaml"
    mission.write_text(small_mission(3))
    out = tmp_path / "run"
    t0 = time.monotonic()
    with S.exclusive("px4", 3):
        r = tvgf("demo", str(mission), "--px4", str(build), "--duration", "5", "--force", "--out", str(out),
                 "--quiet", timeout=240)
    s = _demo_checks(out, r, 3)
    print(f"demo --px4 x3: {time.monotonic() - t0:.1f} s, exit {r.returncode}, final error max "
          f"{s['final_position_error_max']}, preflight forced {s['forced']}")


@pytest.mark.sitl
def test_demo_ardupilot_flies_real_sitl_and_stops_it(tmp_path):
    """`tvgf demo MISSION --ardupilot BUILD`: 2 ArduCopter instances (their EKF uses GPS ~41 s after
    boot); connects, arms, takes off, runs the formation, lands disarmed; the SITL is stopped."""
    build = S.build_dir("ardupilot")
    mission = tmp_path / "m.yaml"
    mission.write_text(small_mission(2))
    out = tmp_path / "run"
    t0 = time.monotonic()
    with S.exclusive("ardupilot", 2):
        r = tvgf("demo", str(mission), "--ardupilot", str(build), "--duration", "5", "--force",
                 "--out", str(out), "--quiet", timeout=300)
    s = _demo_checks(out, r, 2)
    print(f"demo --ardupilot x2: {time.monotonic() - t0:.1f} s, exit {r.returncode}, final error max "
          f"{s['final_position_error_max']}")
