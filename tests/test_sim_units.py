"""Unit tests of the sim package pieces (no sockets, except CLI subprocesses)."""
import argparse
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pymap3d
import pytest
from hypothesis import given, strategies as st
from pymavlink.dialects.v20 import common as M

from gcs.cli import fleet as fleetcli
from sim import spec as simspec
from gcs.mavlink import px4 as pm
from gcs.errors import InputError
from sim.faults import load_fault_file
from sim.autopilots import ArduCopterPersona, Px4Persona
from sim.autopilots.params import int_to_wire, wire_to_int
from sim.autopilots.px4_params import PARAM_DEFS


REPO_ROOT = str(Path(__file__).resolve().parents[1])


def test_px4_custom_mode_encoding():
    # px4_custom_mode.h: union {uint16 reserved; uint8 main_mode; uint8 sub_mode}
    assert pm.OFFBOARD.custom_mode == 6 << 16
    assert pm.HOLD.custom_mode == (4 << 16) | (3 << 24)
    assert pm.decode_custom_mode(pm.RTL.custom_mode) == pm.RTL
    assert pm.HOLD.name == "AUTO.LOITER" and pm.OFFBOARD.name == "OFFBOARD"


@given(st.integers(1, 8), st.integers(0, 6))
def test_custom_mode_roundtrip(main, sub):
    assert pm.decode_custom_mode(pm.encode_custom_mode(main, sub)) == (main, sub)


@given(st.integers(-2**22, 0x7F800000))
def test_bytewise_int_params_roundtrip(v):
    # Outside this range some int32 bit patterns are float32 *signalling* NaNs, which
    # CPython quiets when converting float32 -> float: they cannot survive a Python float.
    assert wire_to_int(int_to_wire(v)) == v


def test_param_store_defaults_and_set():
    p = Px4Persona.new_params()
    assert p["COM_OF_LOSS_T"] == 1.0 and p["MIS_TAKEOFF_ALT"] == 2.5
    i, why = p.set_from_wire("COM_OBL_RC_ACT", int_to_wire(4), M.MAV_PARAM_TYPE_INT32)
    assert i is not None and why is None and p["COM_OBL_RC_ACT"] == 4
    assert p.set_from_wire("COM_OBL_RC_ACT", 5.0, M.MAV_PARAM_TYPE_REAL32) == (i, None)  # float-sending client
    assert p["COM_OBL_RC_ACT"] == 5
    assert p.set_from_wire("NOPE", 1.0, M.MAV_PARAM_TYPE_REAL32)[0] is None
    assert len({d.name for d in PARAM_DEFS}) == len(PARAM_DEFS)
    assert all(len(d.name) <= 16 for d in PARAM_DEFS)
    for d in PARAM_DEFS:                      # every default inside its documented range
        assert p.check(d.name, d.default) is None, d.name


@pytest.mark.parametrize("name, value, needle", [
    ("MPC_XY_VEL_MAX", math.nan, "finite"), ("COM_OF_LOSS_T", -1e30, "out of range [0, 60]"),
    ("COM_OF_LOSS_T", math.inf, "finite"), ("COM_OBL_RC_ACT", 8, "out of range [0, 7]"),
    ("MPC_TILTMAX_AIR", 90.0, "out of range [20, 89]"), ("BAT1_N_CELLS", 2**31, "out of range"),
])
def test_px4_params_refuse_values_outside_their_range(name, value, needle):
    p = Px4Persona.new_params()
    before = p[name]
    idx, why = p.set_from_wire(name, value, M.MAV_PARAM_TYPE_REAL32)
    assert idx == p.index(name) and needle in why
    assert p[name] == before                 # unchanged


def test_arducopter_params_clamp_integers_and_drop_non_finite():
    p = ArduCopterPersona.new_params()
    assert p.set("DISARM_DELAY", 1000.0) is None and p["DISARM_DELAY"] == 127      # INT8, AP_Param::set_float
    assert p.set("LAND_SPEED", -1e9) is None and p["LAND_SPEED"] == -2**15          # INT16
    assert p.set("FS_GCS_ENABLE", 4.996) is None and p["FS_GCS_ENABLE"] == 5        # + 0.01, truncated
    assert p.set("FS_GCS_TIMEOUT", math.nan) == "not a finite number" and p["FS_GCS_TIMEOUT"] == 5.0
    with pytest.raises(InputError, match="DISARM_DELAY"):
        ArduCopterPersona.new_params({"DISARM_DELAY": 300})                          # overrides are checked


def test_fault_file_ok(tmp_path):
    f = tmp_path / "f.yaml"
    f.write_text("defaults: {loss_pct: 1}\nvehicles:\n  - {sysid: 2, link_cut: [[1, 2], [5, 6]], latency_ms: 10}\n"
                 "  - {name: uav3, reboot_at: [3, 9], refuse_arm: true}\n")
    specs = load_fault_file(str(f), [1, 2, 3], ["uav1", "uav2", "uav3"])
    assert specs[0].loss_pct == 1 and not specs[0].link_cuts
    assert specs[1].link_cuts == [(1, 2), (5, 6)] and specs[1].latency_ms == 10 and specs[1].loss_pct == 1
    assert specs[1].link_cut_at(1.5) and not specs[1].link_cut_at(3.0)
    assert specs[2].reboot_at == [3, 9] and specs[2].refuse_arm


@pytest.mark.parametrize("text, needle", [
    ("vehicles:\n  - {sysid: 9, loss_pct: 5}\n", "vehicles[0].sysid"),
    ("vehicles:\n  - {sysid: 1, loss_pct: 500}\n", "vehicles[0].loss_pct"),
    ("vehicles:\n  - {sysid: 1, loss: 5}\n", "vehicles[0].loss"),
    ("vehicles:\n  - {sysid: 1, link_cut: [5, 2]}\n", "link_cut"),
    ("vehicles:\n  - {sysid: 1, refuse_arm: 3}\n", "refuse_arm"),
    ("bogus: 1\n", "bogus"),
    ("vehicles: [\n", "invalid YAML"),
])
def test_fault_file_errors_name_file_and_field(tmp_path, text, needle):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(InputError) as e:
        load_fault_file(str(f), [1, 2], ["uav1", "uav2"])
    msg = str(e.value)
    assert str(f) in msg and needle in msg and "\n" not in msg


def test_grid_placement():
    specs = simspec.grid_specs(4, base_sysid=7)
    assert [s.sysid for s in specs] == [7, 8, 9, 10]
    ned = np.array([s.start_ned for s in specs])
    assert np.allclose(ned.mean(axis=0), 0.0)
    d = np.linalg.norm(ned[0] - ned[1])
    assert d == pytest.approx(simspec.GRID_SPACING_M)


class FakePlacement:
    def __init__(self, name, sysid, ned):
        self.name, self.sysid, self.ned = name, sysid, np.array(ned, dtype=float)


class FakeMission:
    origin = (47.0, 8.0, 400.0)

    def vehicle_placements(self):
        return [FakePlacement("L1", 11, [0.0, 0.0, 0.0]), FakePlacement("F1", 3, [10.0, -20.0, -5.0])]


def test_mission_placement_homes_on_ground():
    specs = fleetcli.specs_from_mission(FakeMission())
    assert [(s.name, s.sysid) for s in specs] == [("L1", 11), ("F1", 3)]
    lat, lon, alt = pymap3d.ned2geodetic(10.0, -20.0, 0.0, 47.0, 8.0, 400.0)
    assert specs[1].home == pytest.approx((lat, lon, alt))
    assert specs[1].start_ned == (10.0, -20.0, -5.0)
    n, e, d = pymap3d.geodetic2ned(*specs[1].home, *FakeMission.origin)
    assert (n, e, d) == pytest.approx((10.0, -20.0, 0.0), abs=1e-6)


def test_duplicate_sysid_in_mission_is_input_error():
    class Dup(FakeMission):
        def vehicle_placements(self):
            return [FakePlacement("a", 1, [0, 0, 0]), FakePlacement("b", 1, [1, 0, 0])]
    with pytest.raises(InputError):
        fleetcli.specs_from_mission(Dup())


def test_add_arguments_and_options():
    p = argparse.ArgumentParser()
    fleetcli.add_arguments(p)
    args = p.parse_args(["--count", "3", "--shared-link", "--model", "ideal", "--wind", "1,2,0,0.5",
                         "--loss", "5", "--signing-key", "01" * 32, "--position-rate", "50"])
    specs, opt = fleetcli.options_from_args(args)
    assert len(specs) == 3 and opt.shared_link and opt.model == "ideal"
    assert opt.wind_ned_m_s == (1.0, 2.0, 0.0) and opt.gust_m_s == 0.5 and opt.position_rate_hz == 50
    assert opt.default_fault.loss_pct == 5 and opt.signing_key == bytes([1]) * 32
    args = p.parse_args(["--count", "41"])  # per-vehicle ports collide past 40
    with pytest.raises(InputError):
        fleetcli.options_from_args(args)


def _cli(*argv, timeout=30):
    return subprocess.run([sys.executable, "-m", "gcs.cli", "fleet", *argv], cwd=REPO_ROOT, capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.e2e
@pytest.mark.parametrize("argv, needle", [
    (["--faults", "/nonexistent/faults.yaml"], "/nonexistent/faults.yaml"),
    (["--signing-key", "xyz"], "--signing-key"),
    (["--loss", "150"], "--loss"),
    (["--count", "0"], "--count"),
])
def test_cli_bad_input_exit_2_one_line(argv, needle):
    r = _cli(*argv, "--no-gcs-link", "--api-port-base", "0", "--listen-port-base", "0")
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in r.stderr


@pytest.mark.e2e
def test_cli_runs_prints_table_and_stops_on_sigterm():
    import signal
    proc = subprocess.Popen([sys.executable, "-m", "gcs.cli", "fleet", "--count", "2", "--api-port-base", "0",
                             "--listen-port-base", "0", "--gcs-listen-base", "0"], cwd=REPO_ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert "2 vehicle" in line
        header = proc.stdout.readline()
        assert "sysid" in header and "home lat" in header
        row = proc.stdout.readline()
        assert "-<-" in row and "14550<-" in row and "uav1" in row     # no API destination; GCS link to 14550
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert "Traceback" not in proc.stderr.read()
    r = _cli("--count", "1", "--duration", "0.5", "--quiet", "--api-port-base", "0", "--listen-port-base", "0",
             "--no-gcs-link")
    assert r.returncode == 0


@pytest.mark.e2e
def test_ready_fd_reports_the_ports_the_os_chose():
    from gcs.cli.fleet_process import FleetProcess
    with FleetProcess(["--count", "3"], gcs_link=True) as f:
        ports = [f.port(i) for i in range(3)] + [f.port(i, "gcs") for i in range(3)]
        assert len(set(ports)) == 6 and all(1024 <= p <= 65535 for p in ports)
        assert [v["sysid"] for v in f.vehicles] == [1, 2, 3]
        assert f.vehicles[0]["api"]["send_port"] is None          # answers only who talks to it
        assert f.url(2) == f"udpout:127.0.0.1:{ports[2]}"
        assert f.alive()
    assert f.returncode == 0 and not f.alive()


@pytest.mark.e2e
def test_fleet_process_reports_a_failed_start_in_one_line():
    from gcs.cli.fleet_process import FleetProcess
    from gcs.errors import InputError
    with pytest.raises(InputError, match="fleet did not start: .*--count"):
        FleetProcess(["--count", "0"]).start()
