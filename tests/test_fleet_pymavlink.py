"""The fleet as a subprocess, driven by a raw pymavlink client over loopback."""
import math
import time

import pytest
from pymavlink.dialects.v20 import common as M

from gcs.mavlink import px4 as pm
from sim.autopilots.params import wire_to_int
from gcs.cli.fleet_process import FleetProcess
from mavclient import client_for

pytestmark = pytest.mark.e2e

ARM = M.MAV_CMD_COMPONENT_ARM_DISARM


def ack_result(ack):
    assert ack is not None, "no COMMAND_ACK"
    return ack.result


#: s for a takeoff to 2-2.5 m as PX4 SIH flies it (tests/test_persona_calibration.py): COM_SPOOLUP_TIME,
#: the MPC_TKO_RAMP_T ramp from zero thrust, then MPC_TKO_SPEED against SIH's drag (~7 s), with margin
TAKEOFF_S = 12.0


def take_off(c, sysid=1, alt=None):
    assert ack_result(c.command(sysid, ARM, 1)) == M.MAV_RESULT_ACCEPTED
    p = [math.nan] * 7
    if alt is not None:
        p[6] = alt
    assert ack_result(c.command(sysid, M.MAV_CMD_NAV_TAKEOFF, *p)) == M.MAV_RESULT_ACCEPTED


def test_full_flow_offboard_and_failsafe():
    """Heartbeat format, health/arm delay, NaN takeoff -> 2.5 m then LOITER,
    velocity offboard moves the vehicle, stop streaming -> failsafe RTL."""
    with FleetProcess(["--count", "1"], arm_delay=3.0) as f, client_for(f, 0) as c:
        t_boot = time.monotonic()
        hb = c.heartbeat(1, 5.0)
        assert hb is not None
        assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4
        assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.custom_mode == pm.HOLD.custom_mode == (4 << 16) | (3 << 24)
        assert hb.system_status == M.MAV_STATE_STANDBY
        # arming refused until healthy
        ack = c.command(1, ARM, 1)
        assert ack_result(ack) == M.MAV_RESULT_TEMPORARILY_REJECTED
        assert c.wait_text(lambda t: t.startswith("Arming denied"), 2.0)
        time.sleep(max(0.0, t_boot + 3.2 - time.monotonic()))         # healthy now
        # takeoff with every param NaN = MIS_TAKEOFF_ALT (2.5 m)
        take_off(c)
        seen = set()
        c.wait(lambda m: seen.add(m.custom_mode) or m.custom_mode == pm.HOLD.custom_mode and
               pm.TAKEOFF.custom_mode in seen, 10.0, ("HEARTBEAT",))
        assert pm.TAKEOFF.custom_mode in seen
        # like PX4 SIH: Hold (AUTO.LOITER) with IN_AIR within NAV_MC_ALT_RAD (0.8 m), still climbing
        lp = c.wait_type("LOCAL_POSITION_NED", 2.0)
        assert -2.5 + 0.05 < lp.z < -2.5 + 0.8 + 0.3, lp.z
        lp = c.wait(lambda m: abs(m.z + 2.5) < 0.2, 8.0, ("LOCAL_POSITION_NED",))
        assert lp is not None, "the takeoff altitude not reached in Hold"
        hb = c.heartbeat(1)
        assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == M.MAV_STATE_ACTIVE
        x0 = lp.x
        # offboard: stream velocity setpoints first, then switch
        c.stream_for(0.4, lambda: c.velocity_setpoint(1, 0.0, 2.0, 0.0))
        assert ack_result(c.set_mode(1, pm.OFFBOARD)) == M.MAV_RESULT_ACCEPTED
        c.stream_for(3.0, lambda: c.velocity_setpoint(1, 0.0, 2.0, 0.0))
        t_stop = time.monotonic()  # last setpoint sent at most 1/20 s before
        lp = c.last[(1, "LOCAL_POSITION_NED")]
        # PX4 SIH (tests/test_persona_calibration.py): ~0.85 of a velocity step after 3 s (SIH drag against
        # MPC_XY_VEL_I_ACC), and the reported velocity wanders (EKF2, ~0.2-0.4 m/s just after lift-off), so
        # holding vx = 0 on the estimate lets the position drift by its integral
        assert lp.y > 3.0 and 1.2 < lp.vy < 2.5 and abs(lp.x - x0) < 1.5
        assert c.last[(1, "HEARTBEAT")].custom_mode == pm.OFFBOARD.custom_mode
        # echo of the active setpoint
        pt = c.last[(1, "POSITION_TARGET_LOCAL_NED")]
        assert pt.vy == pytest.approx(2.0)
        assert pt.type_mask & M.POSITION_TARGET_TYPEMASK_X_IGNORE
        # stop streaming: failsafe within COM_OF_LOSS_T (1 s) + heartbeat period + margin
        fs = c.wait_text(lambda t: t == "Failsafe activated", 3.0, since=t_stop)
        assert fs is not None
        assert 1.0 - 0.2 < fs[2] - t_stop < 1.0 + 0.6
        hb = c.wait(lambda m: m.custom_mode != pm.OFFBOARD.custom_mode, 2.0, ("HEARTBEAT",))
        assert hb is not None and hb.custom_mode == pm.RTL.custom_mode  # COM_OBL_RC_ACT default
        assert time.monotonic() - t_stop < 1.0 + 1.0 + 0.5
        # RTL climbs
        lp = c.wait(lambda m: m.z < -4.0, 5.0, ("LOCAL_POSITION_NED",))
        assert lp is not None


def test_offboard_rules_disarmed_and_either_order():
    """Measured PX4 SITL behaviour: OFFBOARD while disarmed accepted without
    setpoints, then arming refused; with a stream, arm->offboard and
    offboard->arm both work; armed offboard without stream is rejected."""
    with FleetProcess(["--count", "2"], arm_delay=0.0) as f, client_for(f, 0) as c0, client_for(f, 1) as c1:
        assert c0.heartbeat(1) and c1.heartbeat(2)
        # vehicle 1: offboard while disarmed, no setpoints
        assert ack_result(c0.set_mode(1, pm.OFFBOARD)) == M.MAV_RESULT_ACCEPTED
        assert c0.wait_mode(1, pm.OFFBOARD)
        assert ack_result(c0.command(1, ARM, 1)) == M.MAV_RESULT_TEMPORARILY_REJECTED
        # ...now stream (climb at 1 m/s): arming works and it follows
        climb = lambda: c0.velocity_setpoint(1, 0.0, 0.0, -1.0)
        c0.stream_for(0.3, climb)
        assert ack_result(c0.command(1, ARM, 1)) == M.MAV_RESULT_ACCEPTED
        c0.stream_for(2.0, climb)
        assert c0.last[(1, "LOCAL_POSITION_NED")].z < -1.0
        # vehicle 2: arm in Hold, then armed offboard without stream -> rejected
        assert ack_result(c1.command(2, ARM, 1)) == M.MAV_RESULT_ACCEPTED
        # as PX4 SIH answers it (tests/test_persona_calibration.py, offboard_after_pause): two ACKs,
        # ACCEPTED and then TEMPORARILY_REJECTED, and the mode stays Hold
        assert ack_result(c1.set_mode(2, pm.OFFBOARD)) == M.MAV_RESULT_ACCEPTED
        second = c1.wait(lambda m: m.command == M.MAV_CMD_DO_SET_MODE, 1.0, ("COMMAND_ACK",))
        assert ack_result(second) == M.MAV_RESULT_TEMPORARILY_REJECTED
        assert c1.wait_text(lambda t: t.startswith("Switching to Offboard is currently not available"), 1.0)
        assert c1.wait_mode(2, pm.HOLD, 1.5) and not c1.wait_mode(2, pm.OFFBOARD, 1.2)
        climb2 = lambda: c1.velocity_setpoint(2, 0.0, 0.0, -1.0)
        c1.stream_for(0.3, climb2)
        assert ack_result(c1.set_mode(2, pm.OFFBOARD)) == M.MAV_RESULT_ACCEPTED
        c1.stream_for(2.0, climb2)
        assert c1.last[(2, "LOCAL_POSITION_NED")].z < -1.0
        assert c1.last[(2, "HEARTBEAT")].custom_mode == pm.OFFBOARD.custom_mode


def test_land_disarms_after_touchdown_and_failsafe_land_action():
    with FleetProcess(["--count", "1"], arm_delay=0.0) as f, client_for(f, 0) as c:
        assert c.heartbeat(1)
        # failsafe action = Land (4)
        c.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", 4.0, M.MAV_PARAM_TYPE_REAL32)
        pv = c.wait(lambda m: m.param_id == "COM_OBL_RC_ACT", 2.0, ("PARAM_VALUE",))
        assert pv is not None and wire_to_int(pv.param_value) == 4
        take_off(c, alt=488.0 + 2.0)  # absolute altitude param7 (AMSL)
        assert c.wait(lambda m: m.z < -1.9, TAKEOFF_S, ("LOCAL_POSITION_NED",))
        c.stream_for(0.3, lambda: c.position_setpoint(1, 0.0, 0.0, -2.0))
        assert ack_result(c.set_mode(1, pm.OFFBOARD)) == M.MAV_RESULT_ACCEPTED
        c.stream_for(0.5, lambda: c.position_setpoint(1, 0.0, 0.0, -2.0))
        assert c.wait_mode(1, pm.LAND, 3.0)
        # touchdown, then disarm ~2 s later (COM_DISARM_LAND)
        assert c.wait(lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND, 8.0, ("EXTENDED_SYS_STATE",))
        t_ground = time.monotonic()
        assert c.wait_armed(1, False, 5.0)
        assert 1.0 < time.monotonic() - t_ground < 4.0
        # explicit NAV_LAND from a hover works too (accepted)
        take_off(c)
        assert c.wait(lambda m: m.z < -2.0, TAKEOFF_S, ("LOCAL_POSITION_NED",))
        assert ack_result(c.command(1, M.MAV_CMD_NAV_LAND)) == M.MAV_RESULT_ACCEPTED
        assert c.wait_armed(1, False, 10.0)


def test_duplicates_component0_params_and_requests():
    with FleetProcess(["--count", "1"], arm_delay=0.0) as f, client_for(f, 0) as c:
        assert c.heartbeat(1)
        # a client resending a command 4 times: every copy acked, no harm
        for _ in range(4):
            c.mav.command_long_send(1, 1, ARM, 0, 1, *([math.nan] * 6))
        acks = []
        c.wait(lambda m: acks.append(m) and False, 1.0, ("COMMAND_ACK",))
        assert len(acks) == 4 and all(a.result == M.MAV_RESULT_ACCEPTED for a in acks)
        for conf in range(4):
            c.mav.command_long_send(1, 1, M.MAV_CMD_NAV_TAKEOFF, conf, *([math.nan] * 7))
        acks = []
        c.wait(lambda m: acks.append(m) and False, 1.0, ("COMMAND_ACK",))
        assert [a.result for a in acks] == [M.MAV_RESULT_ACCEPTED] * 4
        assert c.wait(lambda m: m.z < -2.3, TAKEOFF_S, ("LOCAL_POSITION_NED",))
        assert c.wait_mode(1, pm.HOLD, 3.0)
        # component 0 target: answered by sysid 1 / compid 1
        ack = c.command(1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, compid=0)
        assert ack_result(ack) == M.MAV_RESULT_ACCEPTED
        assert ack.get_srcSystem() == 1 and ack.get_srcComponent() == 1
        assert ack.target_system == 245
        av = c.wait_type("AUTOPILOT_VERSION", 2.0)
        assert av is not None and av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        # legacy capability request and home request
        assert ack_result(c.command(1, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)) == M.MAV_RESULT_ACCEPTED
        ack = c.command(1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
        assert ack_result(ack) == M.MAV_RESULT_ACCEPTED
        home = c.wait_type("HOME_POSITION", 2.0)
        assert home.latitude == pytest.approx(473977420, abs=2) and home.altitude == pytest.approx(488000, abs=2)
        # unsupported command and message
        assert ack_result(c.command(1, M.MAV_CMD_DO_SET_SERVO, 1, 1500)) == M.MAV_RESULT_UNSUPPORTED
        assert ack_result(c.command(1, M.MAV_CMD_REQUEST_MESSAGE, 9999)) == M.MAV_RESULT_UNSUPPORTED
        # message interval: LOCAL_POSITION_NED at 50 Hz
        ack = c.command(1, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20000)
        assert ack_result(ack) == M.MAV_RESULT_ACCEPTED
        c.drain(0.3)
        n = sum(1 for m in c.drain(1.0) if m.get_type() == "LOCAL_POSITION_NED")
        assert 40 <= n <= 60
        # parameters: read by name, by index, list, set float
        c.mav.param_request_read_send(1, 1, b"MIS_TAKEOFF_ALT", -1)
        pv = c.wait(lambda m: m.param_id == "MIS_TAKEOFF_ALT", 2.0, ("PARAM_VALUE",))
        assert pv.param_value == pytest.approx(2.5) and pv.param_type == M.MAV_PARAM_TYPE_REAL32
        c.mav.param_request_read_send(1, 1, b"", 0)
        pv0 = c.wait(lambda m: m.param_index == 0, 2.0, ("PARAM_VALUE",))
        assert pv0.param_id == "COM_OF_LOSS_T" and pv0.param_value == pytest.approx(1.0)
        c.mav.param_request_list_send(1, 1)
        names = {}
        c.wait(lambda m: names.setdefault(m.param_id, m) and len(names) == m.param_count, 3.0, ("PARAM_VALUE",))
        for key in ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP",
                    "MPC_Z_VEL_MAX_DN", "MPC_ACC_HOR", "MIS_TAKEOFF_ALT", "MPC_TILTMAX_AIR"):
            assert key in names
        assert len(names) == next(iter(names.values())).param_count
        c.mav.param_set_send(1, 1, b"MPC_XY_VEL_MAX", 1.0, M.MAV_PARAM_TYPE_REAL32)
        pv = c.wait(lambda m: m.param_id == "MPC_XY_VEL_MAX", 2.0, ("PARAM_VALUE",))
        assert pv.param_value == pytest.approx(1.0)
        # ...and the new limit is flown: fast velocity request capped at 1 m/s
        go = lambda: c.velocity_setpoint(1, 5.0, 0.0, 0.0)
        c.stream_for(0.3, go)
        assert ack_result(c.set_mode(1, pm.OFFBOARD)) == M.MAV_RESULT_ACCEPTED
        c.stream_for(3.0, go)
        vx = []
        c.stream_for(1.0, go, on_msg=lambda m: m.get_type() == "LOCAL_POSITION_NED" and vx.append(m.vx))
        # the reported velocity carries PX4's estimate wander (sim/autopilots/px4_params.py: 0.15 m/s
        # std per axis plus 0.6 m/s settling over 8 s of flight, correlation 3 s: ~0.3 m/s here), so
        # one sample is not the cap (CI once read 0.85); the mean over 1 s within 0.5 m/s of it is,
        # and the uncapped 5 m/s request would read > 3 m/s by now
        assert len(vx) >= 20 and sum(vx) / len(vx) == pytest.approx(1.0, abs=0.5), vx
        assert max(vx) < 2.0, vx
        # back to Hold via SET_MODE message (acked as DO_SET_MODE)
        c.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, pm.HOLD.custom_mode)
        ack = c.wait(lambda m: m.command == M.MAV_CMD_DO_SET_MODE, 2.0, ("COMMAND_ACK",))
        assert ack.result == M.MAV_RESULT_ACCEPTED
        assert c.wait_mode(1, pm.HOLD)
        # modes needing RC are refused
        assert ack_result(c.set_mode(1, pm.Px4Mode(pm.MAIN_MANUAL))) == M.MAV_RESULT_TEMPORARILY_REJECTED


def test_setpoint_frames_and_global_int():
    with FleetProcess(["--count", "1", "--model", "ideal"], arm_delay=0.0) as f, client_for(f, 0) as c:
        assert c.heartbeat(1)
        take_off(c)
        assert c.wait_mode(1, pm.HOLD, TAKEOFF_S) and c.wait(lambda m: m.z < -2.3, 3, ("LOCAL_POSITION_NED",))
        hold = lambda: c.position_setpoint(1, 0.0, 0.0, -2.5)
        c.stream_for(0.3, hold)
        assert ack_result(c.set_mode(1, pm.OFFBOARD)) == M.MAV_RESULT_ACCEPTED
        # global int, relative altitude: 10 m north of home at 4 m
        lat0, lon0 = 47.397742, 8.545594
        import pymap3d
        lat, lon, _ = pymap3d.ned2geodetic(10.0, 0.0, 0.0, lat0, lon0, 488.0)
        tm = (M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE |
              M.POSITION_TARGET_TYPEMASK_VZ_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE |
              M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE |
              M.POSITION_TARGET_TYPEMASK_YAW_IGNORE | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
        glob = lambda: c.mav.set_position_target_global_int_send(
            0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, tm, int(lat * 1e7), int(lon * 1e7), 4.0,
            0, 0, 0, 0, 0, 0, 0, 0)
        c.stream_for(4.0, glob)
        lp = c.last[(1, "LOCAL_POSITION_NED")]
        assert lp.x == pytest.approx(10.0, abs=0.2) and lp.z == pytest.approx(-4.0, abs=0.2)
        gp = c.wait_type("GLOBAL_POSITION_INT", 1.0)
        assert gp.relative_alt == pytest.approx(4000, abs=200) and gp.lat == pytest.approx(lat * 1e7, abs=30)
        # body-frame velocity (yaw 0: forward = north)
        tmv = (M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE |
               M.POSITION_TARGET_TYPEMASK_Z_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE |
               M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE |
               M.POSITION_TARGET_TYPEMASK_YAW_IGNORE | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
        body = lambda: c.mav.set_position_target_local_ned_send(
            0, 1, 1, M.MAV_FRAME_BODY_NED, tmv, 0, 0, 0, 0.0, 1.0, 0.0, 0, 0, 0, 0, 0)
        c.stream_for(1.0, body)
        assert c.last[(1, "LOCAL_POSITION_NED")].vy == pytest.approx(1.0, abs=0.1)
        # acceleration-only (ideal model: applied exactly) on a held altitude
        tma = (M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE |
               M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE |
               M.POSITION_TARGET_TYPEMASK_VZ_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE |
               M.POSITION_TARGET_TYPEMASK_YAW_IGNORE | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
        accel = lambda: c.mav.set_position_target_local_ned_send(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, tma, 0, 0, -4.0, 0, 0, 0, -1.0, 0.0, 0, 0, 0)
        v0 = c.last[(1, "LOCAL_POSITION_NED")].vx
        c.stream_for(1.0, accel)
        lp = c.last[(1, "LOCAL_POSITION_NED")]
        assert lp.vx - v0 == pytest.approx(-1.0, abs=0.15)
        # offset frame: +3 m east of wherever it is
        off = lambda: c.position_setpoint(1, 0.0, 3.0, 0.0, frame=M.MAV_FRAME_LOCAL_OFFSET_NED)
        y0 = c.last[(1, "LOCAL_POSITION_NED")].y
        c.stream_for(0.5, off)
        assert c.last[(1, "LOCAL_POSITION_NED")].vy > 1.0 and c.last[(1, "LOCAL_POSITION_NED")].y > y0
        # unsupported frame -> ignored with a STATUSTEXT, vehicle keeps flying
        bad = lambda: c.position_setpoint(1, 0.0, 0.0, -2.0, frame=M.MAV_FRAME_GLOBAL_TERRAIN_ALT)
        got = []
        c.stream_for(1.5, bad, on_msg=lambda m: got.append(m.text) if m.get_type() == "STATUSTEXT" else None)
        assert any("not supported" in t for t in got)
        assert any("Failsafe" in t for t in got)  # unsupported frames do not count as a stream
