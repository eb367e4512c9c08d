"""What the bridge knows about a vehicle (gcs.bridge.vehicle): origins, modes from telemetry."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pymap3d
from pymavlink.dialects.v20 import common as M

from gcs.bridge.geodesy import MissionFrame
from gcs.bridge.vehicle import Vehicle
from gcs.mission.loader import load_mission

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "missions" / "demo-uav.yaml"
ORIGIN = (47.397742, 8.545594, 488.0)


def wire(msg, sysid=1, compid=1):
    """msg as the bridge receives it: packed by a sender (sysid, compid) and parsed back."""
    enc = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return M.MAVLink(None).parse_char(msg.pack(enc))


def test_vehicle_origin_from_gps_global_origin_or_estimated():
    mf = MissionFrame(*ORIGIN)
    spec = load_mission(DEMO).vehicles[0]
    v = Vehicle(spec, None, "udpin:x:1", mf)
    home = pymap3d.ned2geodetic(4.0, 0.0, 0.0, *ORIGIN)
    now = time.monotonic()
    # estimated first from GLOBAL_POSITION_INT - LOCAL_POSITION_NED
    lat, lon, alt = pymap3d.ned2geodetic(1.0, 2.0, -3.0, *home)
    v.handle(wire(M.MAVLink_global_position_int_message(0, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                                   int(round(alt * 1000)), 3000, 0, 0, 0, 0)), now)
    v.handle(wire(M.MAVLink_local_position_ned_message(0, 1.0, 2.0, -3.0, 0.5, 0, 0)), now)
    assert v.origin_source.startswith("GLOBAL_POSITION_INT")
    p, vel = v.mission_pos_vel()
    assert np.allclose(p, [5.0, 2.0, -3.0], atol=0.05) and np.allclose(vel, [0.5, 0, 0], atol=1e-4)
    # then exactly from GPS_GLOBAL_ORIGIN
    v.handle(wire(M.MAVLink_gps_global_origin_message(int(round(home[0] * 1e7)), int(round(home[1] * 1e7)),
                                                 int(round(home[2] * 1000)), 0)), now)
    assert v.origin_source == "GPS_GLOBAL_ORIGIN"
    assert np.allclose(v.mission_pos_vel()[0], [5.0, 2.0, -3.0], atol=0.02)
    v.handle(wire(M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4,
                                         M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED,
                                         6 << 16, M.MAV_STATE_ACTIVE, 3)), now)
    assert v.armed and v.in_offboard() and v.mode_name == "OFFBOARD"


def test_only_the_autopilot_component_and_acks_to_us_count():
    """PX4 forwards between its links: a camera's heartbeat, a GCS's traffic and COMMAND_ACKs addressed
    to another ground station arrive on the bridge's link too and must not change the vehicle."""
    import asyncio
    v = Vehicle(load_mission(DEMO).vehicles[0], None, "udpin:x:1", MissionFrame(*ORIGIN))
    now = time.monotonic()
    armed_hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4,
                                           M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED,
                                           6 << 16, M.MAV_STATE_ACTIVE, 3)
    v.handle(wire(armed_hb, compid=100), now)                       # a camera component of the same system
    assert v.heartbeat_time_s is None and not v.armed
    v.handle(wire(M.MAVLink_local_position_ned_message(0, 9.0, 9.0, -9.0, 0, 0, 0), compid=191), now)
    assert v.position_time_s is None

    async def acks():
        loop = asyncio.get_running_loop()
        fut = loop.create_future()
        v.acks[M.MAV_CMD_NAV_LAND] = [fut]
        ack = M.MAVLink_command_ack_message(M.MAV_CMD_NAV_LAND, M.MAV_RESULT_DENIED, 0, 0, 200, 190)
        v.handle(wire(ack), now)                                    # to GCS 200: not ours
        assert not fut.done()
        v.handle(wire(M.MAVLink_command_ack_message(M.MAV_CMD_NAV_LAND, M.MAV_RESULT_ACCEPTED, 0, 0, 255, 190)), now)
        return await fut
    assert asyncio.run(acks()) == M.MAV_RESULT_ACCEPTED


def test_non_finite_or_out_of_range_telemetry_never_reaches_the_state():
    """One NaN LOCAL_POSITION_NED (the hardening review's first finding stopped every tick): dropped,
    counted, reported once; the state keeps the last good values."""
    reports = []
    v = Vehicle(load_mission(DEMO).vehicles[0], None, "udpin:x:1", MissionFrame(*ORIGIN))
    v.on_problem = lambda v_, text: reports.append(text)
    now = time.monotonic()
    v.handle(wire(M.MAVLink_local_position_ned_message(0, 1.0, 2.0, -3.0, 0.5, 0, 0)), now)
    nan = float("nan")
    for bad in (M.MAVLink_local_position_ned_message(0, nan, nan, nan, nan, nan, nan),
                M.MAVLink_local_position_ned_message(0, 1e9, 0, 0, 0, 0, 0),
                M.MAVLink_local_position_ned_message(0, 1.0, 2.0, -3.0, float("inf"), 0, 0)):
        v.handle(wire(bad), now + 0.1)
    assert np.allclose(v.position_local_m, [1, 2, -3]) and np.allclose(v.velocity_local_m_s, [0.5, 0, 0])
    assert v.rejected["LOCAL_POSITION_NED"] == 3 and len(reports) == 1 and "non-finite" in reports[0]
    assert v.position_time_s == now                    # a rejected message is not fresh telemetry
    v.handle(wire(M.MAVLink_gps_raw_int_message(0, 99, 0, 0, 0, 0, 0, 0, 0, 0)), now)   # fix type 99
    assert v.gps_fix is None and v.rejected["GPS_RAW_INT"] == 1


def test_origin_is_learned_once_and_refused_while_armed():
    """A GPS_GLOBAL_ORIGIN 30 m off, mid-flight, would re-frame the vehicle (the review flew one 40 m
    off its slot): refused while armed, accepted on the ground, both reported."""
    reports = []
    v = Vehicle(load_mission(DEMO).vehicles[0], None, "udpin:x:1", MissionFrame(*ORIGIN))
    v.on_problem = lambda v_, text: reports.append(text)
    now = time.monotonic()
    home = pymap3d.ned2geodetic(4.0, 0.0, 0.0, *ORIGIN)
    far = pymap3d.ned2geodetic(34.0, 0.0, 0.0, *ORIGIN)

    def origin(p):
        return wire(M.MAVLink_gps_global_origin_message(int(round(p[0] * 1e7)), int(round(p[1] * 1e7)),
                                                        int(round(p[2] * 1000)), 0))
    v.handle(origin(home), now)
    v.handle(wire(M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4,
                                              M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED,
                                              6 << 16, M.MAV_STATE_ACTIVE, 3)), now)
    v.handle(origin(far), now)
    assert np.allclose(v.frame.offset, [4, 0, 0], atol=0.05) and v.origin_refused == 1
    assert "refused" in reports[-1]
    v.armed = False
    v.handle(origin(far), now)
    assert np.allclose(v.frame.offset, [34, 0, 0], atol=0.05) and "accepted" in reports[-1]
