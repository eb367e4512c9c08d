"""Flight modes by autopilot (gcs.mavlink.modes)."""
from __future__ import annotations

from pathlib import Path

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from gcs.mavlink.modes import Autopilot, autopilot_of



def test_modes_by_autopilot():
    px4 = autopilot_of(M.MAV_AUTOPILOT_PX4)
    assert px4.mode_params("offboard")[1:] == (6.0, 0.0)
    assert px4.mode_params("hold")[1:] == (4.0, 3.0) and px4.mode_params("land")[1:] == (4.0, 6.0)
    assert px4.mode_params("offboard")[0] == M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert px4.is_mode((3 << 24) | (4 << 16), "hold") and not px4.is_mode((6 << 24) | (4 << 16), "hold")
    apm = autopilot_of(M.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert mavutil.mode_mapping_acm[int(apm.mode_params("offboard")[1])] == "GUIDED" and apm.mode_name(4) == "GUIDED"
    assert not apm.takeoff_alt_is_amsl and Autopilot("px4").takeoff_alt_is_amsl
    assert autopilot_of(M.MAV_AUTOPILOT_GENERIC) is None
