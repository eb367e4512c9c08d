"""End to end on the ArduCopter persona: `tvgf fleet --mission M --autopilot ardupilot` as its own
process + `tvgf fly M` (GUIDED instead of OFFBOARD), on 127.0.0.1 with free ports.

The fleet runs with the GCS failsafe on (FS_GCS_ENABLE 1, FS_GCS_TIMEOUT 2 s): the bridge's 1 Hz
GCS heartbeat must keep it quiet for the whole flight.
"""
from __future__ import annotations

import json
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M
from test_fly_e2e import DEMO, connect_args, summary, tvgf

from gcs.cli.demo import fleet_arguments
from gcs.cli.fleet_process import FleetProcess

pytestmark = pytest.mark.e2e

# ArduCopter's documented SET_POSITION_TARGET type_masks (copter-commands-in-guided-mode):
# position, velocity, acceleration, pos+vel, pos+vel+accel
ARDUCOPTER_MASKS = {0x0DF8, 0x0DC7, 0x0C3F, 0x0DC0, 0x0C00}
FS_ON = ["--param", "FS_GCS_ENABLE=1", "--param", "FS_GCS_TIMEOUT=2"]


#: s: --ekf-delay of these flights (the persona's own timeline, ArduCopter SITL's, has its EKF use
#: GPS 41.3 s after boot: tests/test_fleet_ardupilot.py::test_the_real_boot_timeline goes through it)
EKF_S = 1.0


class ardupilot_fleet:
    def __init__(self, mission=DEMO, extra=()):
        self.fleet = FleetProcess(fleet_arguments(mission, "px4", 0.0, None, None, list(extra), autopilot="ardupilot"),
                                  ekf_delay=EKF_S)

    def __enter__(self) -> FleetProcess:
        self.fleet.start()
        return self.fleet

    def __exit__(self, *exc):
        self.fleet.stop()


def tlog_facts(path: Path):
    """(type_masks of the setpoints sent, STATUSTEXTs, autopilot of every vehicle HEARTBEAT)."""
    log = mavutil.mavlink_connection(str(path))
    masks, texts, autopilots = set(), [], set()
    while True:
        m = log.recv_match()
        if m is None:
            return masks, texts, autopilots
        t = m.get_type()
        if t == "SET_POSITION_TARGET_LOCAL_NED":
            masks.add(m.type_mask)
        elif t == "STATUSTEXT":
            texts.append(m.text)
        elif t == "HEARTBEAT" and m.type != M.MAV_TYPE_GCS:
            autopilots.add(m.autopilot)


def check_flight(s: dict, out: Path):
    assert s["status"] == "completed" and s["formation_reached"], s.get("error")
    assert s["final_position_error_max"] <= s["tolerance"]
    for g, m in s["min_distance"]["groups"].items():
        assert m["value"] > s["r_min"], g
    assert s["min_distance"]["between_groups"]["value"] > s["r_min"]
    assert s["failsafes"] == [] and s["forced"] == []
    assert set(s["autopilot"].values()) == {"ardupilot"} and len(s["autopilot"]) == 13
    assert set(s["formation_mode"].values()) == {"GUIDED"}
    assert s["armed_at_end"] == [] and all(s["landed_at_end"].values())
    assert s["link"]["setpoint_gap_max"] < 0.5
    ev = (out / "events.jsonl").read_text()
    assert "all 13 vehicles in GUIDED (ardupilot)" in ev
    masks, texts, autopilots = tlog_facts(out / "telemetry.tlog")
    assert autopilots == {M.MAV_AUTOPILOT_ARDUPILOTMEGA}
    assert masks and masks <= ARDUCOPTER_MASKS, f"type_masks ArduCopter does not accept: {masks - ARDUCOPTER_MASKS}"
    assert not any("GCS Failsafe" in t for t in texts), "the bridge's GCS heartbeats did not keep the failsafe off"
    return masks


def test_fly_demo_on_ardupilot_in_guided_accel(tmp_path):
    out = tmp_path / "r"
    with ardupilot_fleet(extra=FS_ON) as fl:
        r = tvgf("fly", DEMO, *connect_args(DEMO, fl), "--duration", "20", "--altitude", "3",
                 "--loop", "measured", "--setpoint", "accel", "--out", str(out), "--json", timeout=150)
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads(r.stdout)
    assert s == summary(out)
    masks = check_flight(s, out)
    assert 0x0C3F in masks                           # followers: "Use Acceleration", all three axes
    print(f"ardupilot accel: final position error max {s['final_position_error_max']:.3f} m, min distance "
          f"groups {min(m['value'] for m in s['min_distance']['groups'].values()):.2f} m, between "
          f"{s['min_distance']['between_groups']['value']:.2f} m")


def test_fly_demo_on_ardupilot_in_guided_velocity(tmp_path):
    out = tmp_path / "r"
    with ardupilot_fleet(extra=FS_ON) as fl:
        r = tvgf("fly", DEMO, *connect_args(DEMO, fl), "--duration", "15", "--altitude", "3",
                 "--setpoint", "velocity", "--out", str(out), "--json", timeout=150)
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads(r.stdout)
    masks = check_flight(s, out)
    assert 0x0DC7 in masks                           # followers: "Use Velocity", all three axes
    print(f"ardupilot velocity: final position error max {s['final_position_error_max']:.3f} m, min distance "
          f"groups {min(m['value'] for m in s['min_distance']['groups'].values()):.2f} m, between "
          f"{s['min_distance']['between_groups']['value']:.2f} m")
