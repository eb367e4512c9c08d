"""The fleet's ArduCopter persona (``--autopilot ardupilot``) driven by raw pymavlink on 127.0.0.1.

What is checked is ArduCopter's documented MAVLink behaviour (see sim/autopilots/arducopter.py for the
sources): HEARTBEAT, mode changes and their acks, arming and takeoff rules, GUIDED targets
(whole vectors only, GUID_TIMEOUT), DISARM_DELAY and the GCS failsafe.

ArduCopter streams nothing but HEARTBEAT until asked (:func:`request_streams`). Its EKF uses GPS
~41 s after boot; these tests pass a short ``--ekf-delay`` (:data:`EKF_S`) except
:func:`test_the_real_boot_timeline`, which goes through the real one (~45 s).
"""
import math
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from gcs.cli.fleet_process import FleetProcess
from mavclient import client_for

pytestmark = pytest.mark.e2e

ARM = M.MAV_CMD_COMPONENT_ARM_DISARM
ACM = {name: num for num, name in mavutil.mode_mapping_acm.items()}
AP = ["--autopilot", "ardupilot"]
NAN = math.nan
EKF_S = 1.0          # s: --ekf-delay of these tests (the persona's own, real timeline: 41.3 s)

TM_POS = (M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE |
          M.POSITION_TARGET_TYPEMASK_VZ_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE |
          M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE |
          M.POSITION_TARGET_TYPEMASK_YAW_IGNORE | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
TM_ACC = (M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE |
          M.POSITION_TARGET_TYPEMASK_Z_IGNORE | M.POSITION_TARGET_TYPEMASK_VX_IGNORE |
          M.POSITION_TARGET_TYPEMASK_VY_IGNORE | M.POSITION_TARGET_TYPEMASK_VZ_IGNORE |
          M.POSITION_TARGET_TYPEMASK_YAW_IGNORE | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
# PX4-style: horizontal acceleration with the altitude by position (per-axis ignore bits)
TM_ACC_XY_POS_Z = (M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE |
                   M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE |
                   M.POSITION_TARGET_TYPEMASK_VZ_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE |
                   M.POSITION_TARGET_TYPEMASK_YAW_IGNORE | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)


def acm_client(f, i, **kw):
    """A client whose unused COMMAND_LONG params are 0: ArduCopter computes with some of them (see
    sim/autopilots/arducopter.py) and the persona refuses NaN there."""
    return client_for(f, i, command_pad=0.0, **kw)


def request_streams(c, sysid=1):
    """SET_MESSAGE_INTERVAL for what these tests read (ArduCopter sends nothing else unasked)."""
    for mid, hz in ((M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 30.0), (M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 10.0),
                    (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 5.0)):
        assert result(c.command(sysid, M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / hz, 0)) == M.MAV_RESULT_ACCEPTED


def result(ack):
    assert ack is not None, "no COMMAND_ACK"
    return ack.result


def takeoff(c, sysid, alt):
    return result(c.command(sysid, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, alt))


def guided_hover(c, sysid=1, alt=3.0, keepalive=None):
    """GUIDED, arm (once the EKF gives LOCAL_POSITION_NED), take off to ``alt`` m above home, wait
    until there (2.8 s on the ground, then the shaped climb: ~7 s for 3 m, as ArduCopter SITL);
    ``keepalive()`` is called every 0.5 s meanwhile (a GCS heartbeat)."""
    assert fresh(c, sysid, "HEARTBEAT")      # a client left unread overflows its socket: empty it first
    request_streams(c, sysid)
    assert c.wait(lambda m: m.get_srcSystem() == sysid, 5.0, ("LOCAL_POSITION_NED",)), "no position estimate"
    assert result(c.set_acm_mode(sysid, "GUIDED")) == M.MAV_RESULT_ACCEPTED
    assert result(c.command(sysid, ARM, 1)) == M.MAV_RESULT_ACCEPTED
    assert takeoff(c, sysid, alt) == M.MAV_RESULT_ACCEPTED
    end = time.monotonic() + 12.0
    while time.monotonic() < end:
        if keepalive is not None:
            keepalive()
        if c.wait(lambda m: m.get_srcSystem() == sysid and abs(m.z + alt) < 0.1 and abs(m.vz) < 0.2, 0.5,
                  ("LOCAL_POSITION_NED",)):
            return
    raise AssertionError("takeoff did not reach its altitude")


def fresh(c, sysid, mtype, timeout=3.0):
    """The next ``mtype`` from ``sysid`` after emptying what queued up on the client's socket."""
    c.flush()
    return c.wait_type(mtype, timeout, sysid)


def speed(c, sysid=1):
    lp = c.last[(sysid, "LOCAL_POSITION_NED")]
    return math.hypot(lp.vx, lp.vy)


def test_heartbeat_params_modes_arming_and_takeoff_rules():
    with FleetProcess(["--count", "1", *AP], arm_delay=4.0, ekf_delay=4.0) as f, acm_client(f, 0) as c:
        t_boot = time.monotonic()
        hb = c.heartbeat(1, 5.0)
        assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert hb.custom_mode == ACM["STABILIZE"]                     # ArduCopter boots in STABILIZE
        assert hb.base_mode == (M.MAV_MODE_FLAG_STABILIZE_ENABLED | M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED |
                                M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        assert hb.system_status == M.MAV_STATE_STANDBY
        # parameters: ArduPilot's names, types and float-cast encoding
        c.mav.param_request_read_send(1, 1, b"FS_GCS_TIMEOUT", -1)
        pv = c.wait(lambda m: m.param_id == "FS_GCS_TIMEOUT", 2.0, ("PARAM_VALUE",))
        assert pv.param_value == pytest.approx(5.0) and pv.param_type == M.MAV_PARAM_TYPE_REAL32
        c.mav.param_request_read_send(1, 1, b"DISARM_DELAY", -1)
        pv = c.wait(lambda m: m.param_id == "DISARM_DELAY", 2.0, ("PARAM_VALUE",))
        assert pv.param_value == 10.0 and pv.param_type == M.MAV_PARAM_TYPE_INT8
        c.mav.param_request_read_send(1, 1, b"MPC_XY_VEL_MAX", -1)               # a PX4 name: no answer
        assert c.wait(lambda m: m.param_id == "MPC_XY_VEL_MAX", 1.0, ("PARAM_VALUE",)) is None
        ack = c.command(1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert result(ack) == M.MAV_RESULT_ACCEPTED
        av = c.wait_type("AUTOPILOT_VERSION", 2.0)
        assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
        assert not av.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        # before the position estimate: GUIDED accepted (disarmed, ArduCopter lets any mode in and its
        # arming checks guard it), arming there refused; in STABILIZE refused until --arm-delay
        request_streams(c)
        assert result(c.set_acm_mode(1, "GUIDED")) == M.MAV_RESULT_ACCEPTED
        assert result(c.command(1, ARM, 1)) == M.MAV_RESULT_FAILED
        assert c.wait_text(lambda t: t == "Arm: Need Position Estimate", 1.0)
        assert c.wait_type("LOCAL_POSITION_NED", 0.5) is None                       # no estimate: not sent
        assert result(c.set_acm_mode(1, "STABILIZE")) == M.MAV_RESULT_ACCEPTED
        assert result(c.command(1, ARM, 1)) == M.MAV_RESULT_FAILED
        assert c.wait_text(lambda t: t.startswith("Arm: "), 1.0)
        time.sleep(max(0.0, t_boot + 4.2 - time.monotonic()))          # the position estimate is there
        # modes not emulated, and base_mode without CUSTOM_MODE_ENABLED
        assert result(c.set_acm_mode(1, "AUTO")) == M.MAV_RESULT_FAILED
        assert result(c.command(1, M.MAV_CMD_DO_SET_MODE, 0, ACM["GUIDED"])) == M.MAV_RESULT_DENIED
        # arming in STABILIZE on the ground is allowed; takeoff is refused there; disarm
        assert result(c.command(1, ARM, 1)) == M.MAV_RESULT_ACCEPTED
        assert c.wait_armed(1, True)
        assert takeoff(c, 1, 3.0) == M.MAV_RESULT_FAILED
        c.drain(1.0)
        assert c.last[(1, "LOCAL_POSITION_NED")].z == pytest.approx(0.0, abs=0.01)   # stays on the ground
        assert result(c.command(1, ARM, 0)) == M.MAV_RESULT_ACCEPTED and c.wait_armed(1, False)
        # BRAKE: no arming there ("Arm: Mode not armable"); SET_MODE is acked with command 11
        c.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ACM["BRAKE"])
        ack = c.wait(lambda m: m.command == M.MAVLINK_MSG_ID_SET_MODE, 2.0, ("COMMAND_ACK",))
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        hb = c.wait_acm_mode(1, "BRAKE")
        assert hb is not None and hb.base_mode & M.MAV_MODE_FLAG_GUIDED_ENABLED
        assert result(c.command(1, ARM, 1)) == M.MAV_RESULT_FAILED
        assert c.wait_text(lambda t: t == "Arm: Mode not armable", 1.0)
        # GUIDED: takeoff refused while disarmed, accepted armed; param7 is metres ABOVE HOME (488 m AMSL)
        assert result(c.set_acm_mode(1, "GUIDED")) == M.MAV_RESULT_ACCEPTED
        hb = c.wait_acm_mode(1, "GUIDED")
        assert hb.base_mode & M.MAV_MODE_FLAG_GUIDED_ENABLED and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        assert takeoff(c, 1, 3.0) == M.MAV_RESULT_FAILED
        assert result(c.command(1, ARM, 1)) == M.MAV_RESULT_ACCEPTED
        seen = []
        c.wait(lambda m: seen.append(m.landed_state) and False, 0.6, ("EXTENDED_SYS_STATE",))
        assert seen and set(seen) == {M.MAV_LANDED_STATE_ON_GROUND}
        assert takeoff(c, 1, 3.0) == M.MAV_RESULT_ACCEPTED
        assert c.wait(lambda m: m.landed_state == M.MAV_LANDED_STATE_TAKEOFF, 4.0, ("EXTENDED_SYS_STATE",))
        lp = c.wait(lambda m: abs(m.z + 3.0) < 0.1 and abs(m.vz) < 0.1, 12.0, ("LOCAL_POSITION_NED",))
        assert lp is not None, "did not climb to 3 m above home"
        gp = c.wait_type("GLOBAL_POSITION_INT", 2.0)
        assert gp.relative_alt == pytest.approx(3000, abs=150) and gp.alt == pytest.approx(491000, abs=150)
        hb = c.heartbeat(1)
        assert hb.custom_mode == ACM["GUIDED"] and hb.system_status == M.MAV_STATE_ACTIVE
        assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        assert takeoff(c, 1, 6.0) == M.MAV_RESULT_FAILED             # already flying: "can't takeoff again"
        # airborne: disarm refused; LAND (NAV_LAND) lands and disarms at touchdown
        assert result(c.command(1, ARM, 0)) == M.MAV_RESULT_FAILED
        assert result(c.command(1, M.MAV_CMD_NAV_LAND)) == M.MAV_RESULT_ACCEPTED
        assert c.wait_acm_mode(1, "LAND")
        assert c.wait(lambda m: m.landed_state == M.MAV_LANDED_STATE_LANDING, 2.0, ("EXTENDED_SYS_STATE",))
        assert c.wait(lambda m: m.z > -0.01, 12.0, ("LOCAL_POSITION_NED",))
        t_ground = time.monotonic()
        assert c.wait_armed(1, False, 4.0), "LAND did not disarm after touchdown"
        assert time.monotonic() - t_ground < 2.5                           # land detector ~1 s, not DISARM_DELAY


def test_guided_targets_whole_vectors_and_guid_timeout():
    with FleetProcess(["--count", "1", *AP], arm_delay=0.0, ekf_delay=EKF_S) as f, acm_client(f, 0) as c:
        assert c.heartbeat(1, 5.0)
        guided_hover(c)
        # no "stream before the switch": a single position target is flown; it never expires
        c.position_setpoint(1, 4.0, 0.0, -3.0)
        lp = c.wait(lambda m: abs(m.x - 4.0) < 0.1 and math.hypot(m.vx, m.vy) < 0.1, 10.0, ("LOCAL_POSITION_NED",))
        assert lp is not None and lp.z == pytest.approx(-3.0, abs=0.15)
        # velocity targets: flown, then GUID_TIMEOUT (3 s) after the last one the vehicle stops
        c.stream_for(2.0, lambda: c.velocity_setpoint(1, 0.0, 2.0, 0.0))
        t_last = time.monotonic()
        assert speed(c) == pytest.approx(2.0, abs=0.3)
        c.drain(2.5)
        assert speed(c) > 1.5, "stopped before GUID_TIMEOUT"
        slow = c.wait(lambda m: math.hypot(m.vx, m.vy) < 0.3, 4.0, ("LOCAL_POSITION_NED",))
        assert slow is not None, "did not stop after GUID_TIMEOUT"
        assert 3.0 < time.monotonic() - t_last < 5.5
        y_stop = slow.y
        assert c.wait(lambda m: math.hypot(m.vx, m.vy) < 0.05, 6.0, ("LOCAL_POSITION_NED",))   # and holds
        assert abs(c.last[(1, "LOCAL_POSITION_NED")].y - y_stop) < 1.0
        # acceleration target with all three axes ("Use Acceleration" 0x0C3F): flown
        assert TM_ACC == 0x0C3F
        acc = lambda: c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, TM_ACC, 0, 0, 0,
                                                               0, 0, 0, 1.0, 0.0, 0.0, 0, 0)
        c.stream_for(1.5, acc)
        lp = c.last[(1, "LOCAL_POSITION_NED")]
        assert lp.vx > 0.9
        # PX4-style mixed mask (horizontal accel + vertical position): invalid for ArduCopter -> stops
        mixed = lambda: c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, TM_ACC_XY_POS_Z,
                                                                 0, 0, -3.0, 0, 0, 0, 1.0, 0.0, 0, 0, 0)
        c.stream_for(3.0, mixed)
        assert speed(c) < 0.2, "a mixed type_mask must make ArduCopter stop, not accelerate"
        # body frame velocity (heading north: forward = north) and the unsupported frame -> stop
        body = lambda: c.mav.set_position_target_local_ned_send(
            0, 1, 1, M.MAV_FRAME_BODY_OFFSET_NED, 0x0DC7, 0, 0, 0, 1.5, 0.0, 0.0, 0, 0, 0, 0, 0)
        c.stream_for(2.0, body)
        lp = c.last[(1, "LOCAL_POSITION_NED")]
        assert lp.vx == pytest.approx(1.5, abs=0.25) and abs(lp.vy) < 0.2
        bad = lambda: c.mav.set_position_target_local_ned_send(
            0, 1, 1, M.MAV_FRAME_GLOBAL_INT, 0x0DC7, 0, 0, 0, 1.5, 0.0, 0.0, 0, 0, 0, 0, 0)
        c.stream_for(2.5, bad)
        assert speed(c) < 0.2
        # SET_POSITION_TARGET_GLOBAL_INT, altitude above home
        import pymap3d
        lat, lon, _ = pymap3d.ned2geodetic(0.0, 6.0, 0.0, 47.397742, 8.545594, 488.0)
        c.mav.set_position_target_global_int_send(0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, TM_POS,
                                                  int(lat * 1e7), int(lon * 1e7), 4.0, 0, 0, 0, 0, 0, 0, 0, 0)
        lp = c.wait(lambda m: abs(m.y - 6.0) < 0.15 and abs(m.z + 4.0) < 0.15 and math.hypot(m.vx, m.vy) < 0.1,
                    12.0, ("LOCAL_POSITION_NED",))
        assert lp is not None
        # outside GUIDED targets are ignored: BRAKE holds while velocity targets stream
        assert result(c.set_acm_mode(1, "BRAKE")) == M.MAV_RESULT_ACCEPTED
        c.stream_for(1.5, lambda: c.velocity_setpoint(1, 2.0, 0.0, 0.0))
        assert speed(c) < 0.1


def test_disarm_delay_and_gcs_failsafe():
    """DISARM_DELAY (armed, never taken off) and the GCS failsafe: only after our GCS (SYSID_MYGCS
    255) was heard, FS_GCS_TIMEOUT s without its HEARTBEAT -> the FS_GCS_ENABLE action."""
    params = ["--param", "DISARM_DELAY=2", "--param", "FS_GCS_ENABLE=1"]
    with FleetProcess(["--count", "3", *AP + params], arm_delay=0.0, ekf_delay=EKF_S) as f, \
            acm_client(f, 0, source_system=255) as c1, acm_client(f, 1, source_system=255) as c2, acm_client(f, 2) as c3:
        assert c1.heartbeat(1, 5.0) and c2.heartbeat(2, 5.0) and c3.heartbeat(3, 5.0)
        for c, s in ((c1, 1), (c2, 2), (c3, 3)):
            request_streams(c, s)
        assert c3.wait(lambda m: m.get_srcSystem() == 3, 5.0, ("LOCAL_POSITION_NED",))   # the EKF's position
        # DISARM_DELAY: armed in GUIDED on the ground, no takeoff -> disarmed after ~2 s
        assert result(c3.set_acm_mode(3, "GUIDED")) == M.MAV_RESULT_ACCEPTED
        assert result(c3.command(3, ARM, 1)) == M.MAV_RESULT_ACCEPTED
        t_arm = time.monotonic()
        assert c3.wait_armed(3, False, 5.0)
        assert 1.5 < time.monotonic() - t_arm < 3.5
        # vehicle 2: FS_GCS_ENABLE 5 (Land); vehicle 1 keeps the default set above (1 = RTL)
        assert fresh(c2, 2, "HEARTBEAT")
        c2.mav.param_set_send(2, 1, b"FS_GCS_ENABLE", 5.0, M.MAV_PARAM_TYPE_INT8)
        pv = c2.wait(lambda m: m.param_id == "FS_GCS_ENABLE", 2.0, ("PARAM_VALUE",))
        assert pv.param_value == 5.0
        gcs_hb = lambda c: c.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)
        # vehicle 3 (client sysid 245, not SYSID_MYGCS) is flown too but its GCS is never heard
        guided_hover(c3, 3)
        for c, s in ((c1, 1), (c2, 2)):
            gcs_hb(c)
            guided_hover(c, s, keepalive=lambda: (gcs_hb(c1), gcs_hb(c2)))
            gcs_hb(c)
        # heartbeats keep the failsafe away for longer than FS_GCS_TIMEOUT
        end = time.monotonic() + 6.0
        while time.monotonic() < end:
            gcs_hb(c1)
            gcs_hb(c2)
            t_stop = time.monotonic()          # the last GCS heartbeat
            c1.drain(0.5)
            c2.drain(0.5)
        assert not any("Failsafe" in t for _, t, _ in c1.texts + c2.texts)
        fs = c1.wait_text(lambda t: t == "GCS Failsafe", 8.0, since=t_stop)
        assert fs is not None and 4.8 < fs[2] - t_stop < 5.8                   # FS_GCS_TIMEOUT 5 s
        assert c1.wait_acm_mode(1, "RTL", 2.0)
        hb = fresh(c1, 1, "HEARTBEAT")
        assert hb.system_status == M.MAV_STATE_CRITICAL
        assert fresh(c2, 2, "HEARTBEAT").custom_mode == ACM["LAND"]
        lp = c1.wait(lambda m: m.z < -5.0, 10.0, ("LOCAL_POSITION_NED",))       # RTL climbs to RTL_ALT (15 m)
        assert lp is not None
        assert c2.wait_armed(2, False, 20.0), "failsafe LAND did not land and disarm"
        hb3 = fresh(c3, 3, "HEARTBEAT")
        assert hb3.custom_mode == ACM["GUIDED"]                                   # never heard its GCS: no failsafe
        assert hb3.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        # the GCS comes back: failsafe cleared (the vehicle stays in RTL, as ArduCopter)
        gcs_hb(c1)
        assert c1.wait_text(lambda t: t == "GCS Failsafe Cleared", 3.0)
        assert fresh(c1, 1, "HEARTBEAT").custom_mode == ACM["RTL"]


def test_the_real_boot_timeline():
    """The persona's own timing (no --ekf-delay), as ArduCopter 4.5.7 SITL: a mode set before
    'ArduPilot Ready' (2.28 s) reverts to STABILIZE; only HEARTBEAT, STATUSTEXT, PARAM_VALUE (and
    answers) unasked; the EKF origin at ~19.9 s (GPS_GLOBAL_ORIGIN and HOME_POSITION once, q NaN),
    REQUEST_MESSAGE(origin) before it ACCEPTED with nothing sent; LOCAL_POSITION_NED and GUIDED
    arming only from ~41.3 s ("Arm: Need Position Estimate" before). ~45 s."""
    with FleetProcess(["--count", "1", *AP], ekf_delay=None) as f, acm_client(f, 0) as c:
        c.mav.timesync_send(0, time.monotonic_ns())
        ts = c.wait(lambda m: m.tc1 != 0, 3.0, ("TIMESYNC",))
        assert ts is not None
        offset = time.monotonic() - ts.tc1 / 1e9
        boot = lambda: time.monotonic() - offset               # s of the vehicle's boot clock (TIMESYNC)
        t_set = boot()
        assert t_set < 2.0
        assert result(c.set_acm_mode(1, "GUIDED")) == M.MAV_RESULT_ACCEPTED
        reverted = c.wait(lambda m: m.custom_mode == ACM["STABILIZE"], 4.0, ("HEARTBEAT",))
        assert reverted is not None and 2.0 < boot() < 3.0
        assert c.wait_text(lambda t: t == "ArduPilot Ready", 1.0)
        kinds = {m.get_type() for m in c.drain(2.0)}
        assert kinds <= {"HEARTBEAT", "STATUSTEXT", "PARAM_VALUE", "TIMESYNC", "COMMAND_ACK"}, kinds
        request_streams(c)
        assert result(c.set_acm_mode(1, "GUIDED")) == M.MAV_RESULT_ACCEPTED
        assert result(c.command(1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)) == \
            M.MAV_RESULT_ACCEPTED
        assert c.wait_type("GPS_GLOBAL_ORIGIN", 1.0) is None and c.wait_type("HOME_POSITION", 0.1) is None
        home, origin = [], []
        c.wait(lambda m: (home if m.get_type() == "HOME_POSITION" else origin).append((boot(), m)) and False
               if m.get_type() in ("HOME_POSITION", "GPS_GLOBAL_ORIGIN") else False, max(0.0, 22.0 - boot()))
        assert len(origin) == 1 and 18.9 < origin[0][0] < 20.9, origin
        assert len(home) == 1 and abs(home[0][0] - origin[0][0]) < 0.5 and all(math.isnan(q) for q in home[0][1].q)
        assert result(c.command(1, ARM, 1)) == M.MAV_RESULT_FAILED
        assert c.wait_text(lambda t: t == "Arm: Need Position Estimate", 1.0)
        assert c.wait_type("LOCAL_POSITION_NED", max(0.0, 40.3 - boot())) is None
        assert c.wait_type("LOCAL_POSITION_NED", 2.5) is not None and 40.5 < boot() < 42.5
        assert result(c.command(1, ARM, 1)) == M.MAV_RESULT_ACCEPTED
