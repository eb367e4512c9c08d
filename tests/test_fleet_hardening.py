"""Hostile and careless input to the fleet (issue 11, item 4), over the wire as a client sends it.

Each test fails on the fleet before the fix: an infinite setpoint turned a PX4 vehicle's state NaN
for good, TIMESYNC crashed the handler (constructor arity of the installed pymavlink), PARAM_SET
stored COM_OF_LOSS_T = -1e30, and the ArduCopter persona accepted commands with NaN where real
ArduCopter computes with them (SITL traps floating-point exceptions and dies; a non-finite GUIDED
position kills it, and the persona aborts as it does).
"""
import math
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from gcs.cli.fleet_process import FleetProcess
from gcs.mavlink import px4 as pm
from mavclient import client_for

pytestmark = pytest.mark.e2e

ARM = M.MAV_CMD_COMPONENT_ARM_DISARM
ACM = {name: num for num, name in mavutil.mode_mapping_acm.items()}
NAN, INF = math.nan, math.inf
ONLY_POSITION = (M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE |
                 M.POSITION_TARGET_TYPEMASK_VZ_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE |
                 M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE |
                 M.POSITION_TARGET_TYPEMASK_YAW_IGNORE | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
ONLY_VELOCITY = (M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE |
                 M.POSITION_TARGET_TYPEMASK_Z_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE |
                 M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE |
                 M.POSITION_TARGET_TYPEMASK_YAW_IGNORE | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)


def result(ack):
    assert ack is not None, "no COMMAND_ACK"
    return ack.result


def finite(m) -> bool:
    return all(math.isfinite(x) for x in (m.x, m.y, m.z, m.vx, m.vy, m.vz))


def test_px4_ignores_non_finite_setpoints_and_keeps_the_previous_one():
    """As PX4's mavlink_receiver (measured on PX4 SIH, tests/test_persona_calibration.py): a non-finite
    field is that field not set, so a target with other finite fields is flown (silently); a target with
    nothing finite is 'SET_POSITION_TARGET_LOCAL_NED invalid', every time, and no stream: the previous
    setpoint is flown until the offboard-loss failsafe."""
    with FleetProcess(["--count", "1"], arm_delay=0.0) as f, client_for(f, 0) as c:
        assert c.heartbeat(1, 5.0)
        assert result(c.command(1, ARM, 1)) == M.MAV_RESULT_ACCEPTED
        assert result(c.command(1, M.MAV_CMD_NAV_TAKEOFF)) == M.MAV_RESULT_ACCEPTED    # NaN: 2.5 m
        assert c.wait(lambda m: m.z < -2.3, 12.0, ("LOCAL_POSITION_NED",))   # PX4 SIH's takeoff: ~7 s
        go = lambda: c.velocity_setpoint(1, 0.0, 2.0, 0.0)
        c.stream_for(0.4, go)
        assert result(c.set_mode(1, pm.OFFBOARD)) == M.MAV_RESULT_ACCEPTED
        c.stream_for(1.5, go)
        t_bad = time.monotonic()

        def hostile():     # x = +inf in a position target, NaN in a used velocity field, then a good one
            c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, ONLY_POSITION,
                                                     INF, 0.0, -3.0, 0, 0, 0, 0, 0, 0, 0, 0)
            c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, ONLY_VELOCITY,
                                                     0, 0, 0, NAN, 2.0, 0.0, 0, 0, 0, 0, 0)
            go()
        lps = []
        c.stream_for(1.5, hostile, on_msg=lambda m: lps.append(m) if m.get_type() == "LOCAL_POSITION_NED" else None)
        # nothing finite, for less than COM_OF_LOSS_T: the previous setpoint (vy 2 m/s) is flown
        bad_only = lambda: c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, ONLY_POSITION,
                                                                    INF, NAN, NAN, 0, 0, 0, 0, 0, 0, 0, 0)
        c.stream_for(0.6, bad_only, on_msg=lambda m: lps.append(m) if m.get_type() == "LOCAL_POSITION_NED" else None)
        assert len(lps) > 30 and all(finite(m) for m in lps), "a non-finite setpoint reached the state"
        last = c.last[(1, "LOCAL_POSITION_NED")]
        # vy: 0.85 of the step against SIH's drag, with the estimate's wander; z: PX4 SIH's hold
        assert 1.0 < last.vy < 2.6 and abs(last.vx) < 1.0 and last.z == pytest.approx(-2.5, abs=0.6)
        assert c.last[(1, "HEARTBEAT")].custom_mode == pm.OFFBOARD.custom_mode
        assert c.wait_text(lambda t: t == "SET_POSITION_TARGET_LOCAL_NED invalid", 1.0, since=t_bad)
        assert not c.wait_text(lambda t: "NaN" in t, 0.1, since=t_bad)          # the partial ones: silently
        # ...and the invalid targets did not count as a stream: the offboard-loss failsafe comes
        fs = c.wait_text(lambda t: t == "Failsafe activated", 3.0, since=t_bad)
        assert fs is not None
        gp = c.wait_type("GLOBAL_POSITION_INT", 2.0)          # telemetry that converts to integers still works
        assert gp is not None
    assert "internal error" not in f.stderr and "refused a setpoint" in f.stderr


def test_timesync_is_answered_as_px4_does():
    with FleetProcess(["--count", "1"], arm_delay=0.0) as f, client_for(f, 0) as c:
        assert c.heartbeat(1, 5.0)
        ts1 = 1_234_567_890_123
        fields = dict(tc1=0, ts1=ts1)
        if "target_system" in M.MAVLink_timesync_message.fieldnames:
            fields.update(target_system=1, target_component=1)
        c.send(M.MAVLink_timesync_message(**fields))
        reply = c.wait(lambda m: m.get_srcSystem() == 1 and m.tc1 != 0, 2.0, ("TIMESYNC",))
        assert reply is not None, "no TIMESYNC answer"
        assert reply.ts1 == ts1 and 0 < reply.tc1 < 3600 * 10**9      # ns since boot, request's ts1 echoed
    assert "internal error" not in f.stderr


def test_px4_param_set_out_of_range_or_non_finite_is_refused():
    with FleetProcess(["--count", "1"], arm_delay=0.0) as f, client_for(f, 0) as c:
        assert c.heartbeat(1, 5.0)
        for value in (-1e30, NAN, INF, 61.0):
            t0 = time.monotonic()
            c.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", value, M.MAV_PARAM_TYPE_REAL32)
            pv = c.wait(lambda m: m.param_id == "COM_OF_LOSS_T", 2.0, ("PARAM_VALUE",))
            assert pv is not None and pv.param_value == pytest.approx(1.0), f"{value}: value changed"
            assert c.wait_text(lambda t: t.startswith("COM_OF_LOSS_T refused"), 1.0, since=t0)
        c.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 0.5, M.MAV_PARAM_TYPE_REAL32)     # in range: set
        pv = c.wait(lambda m: m.param_id == "COM_OF_LOSS_T", 2.0, ("PARAM_VALUE",))
        assert pv.param_value == pytest.approx(0.5)
        c.mav.param_request_read_send(1, 1, b"COM_OF_LOSS_T", -1)
        assert c.wait(lambda m: m.param_id == "COM_OF_LOSS_T", 2.0, ("PARAM_VALUE",)).param_value == pytest.approx(0.5)


def test_arducopter_refuses_nan_where_arducopter_computes_with_it():
    with FleetProcess(["--count", "1", "--autopilot", "ardupilot"], arm_delay=0.0, ekf_delay=1.0) as f, \
            client_for(f, 0, command_pad=0.0) as c:
        assert c.heartbeat(1, 5.0)
        # ArduCopter streams nothing unasked; its EKF gives a position after --ekf-delay
        assert result(c.command(1, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50000, 0)) \
            == M.MAV_RESULT_ACCEPTED
        assert c.wait_type("LOCAL_POSITION_NED", 5.0)
        assert result(c.set_acm_mode(1, "GUIDED")) == M.MAV_RESULT_ACCEPTED
        t0 = time.monotonic()
        assert result(c.command(1, ARM, 1, NAN)) == M.MAV_RESULT_DENIED        # is_equal(param2, magic)
        assert c.wait_text(lambda t: t == "COMPONENT_ARM_DISARM: param2=nan refused", 1.0, since=t0)
        assert result(c.command(1, ARM, 1)) == M.MAV_RESULT_ACCEPTED
        takeoff_nan_param3 = c.command(1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, NAN, 0, 0, 0, 3.0)   # is_zero(param3)
        assert result(takeoff_nan_param3) == M.MAV_RESULT_DENIED
        assert result(c.command(1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, INF)) == M.MAV_RESULT_DENIED
        assert result(c.command(1, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, NAN)) == \
            M.MAV_RESULT_DENIED
        hb = c.heartbeat(1, 2.5)                                                 # nothing changed
        assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hb.custom_mode == ACM["GUIDED"]
        assert result(c.command(1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 3.0)) == M.MAV_RESULT_ACCEPTED
        assert c.wait(lambda m: abs(m.z + 3.0) < 0.15, 12.0, ("LOCAL_POSITION_NED",))   # 2.8 s on the ground first
        # NaN in a used velocity: ArduCopter survives (its shaping gives no correction: it holds)
        nan_vel = lambda: c.velocity_setpoint(1, NAN, 0.0, 0.0)
        lps = []
        c.stream_for(1.5, nan_vel, on_msg=lambda m: lps.append(m) if m.get_type() == "LOCAL_POSITION_NED" else None)
        assert lps and all(finite(m) for m in lps) and math.hypot(lps[-1].vx, lps[-1].vy) < 0.2
        c.stream_for(1.5, lambda: c.velocity_setpoint(1, 2.0, 0.0, 0.0))
        assert c.last[(1, "LOCAL_POSITION_NED")].vx > 1.5
        # a non-finite position in a GUIDED target: ArduCopter SITL dies (Floating point exception);
        # the persona says so on stderr and goes silent
        bad = lambda: c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, ONLY_POSITION,
                                                               10.0, INF, -3.0, 0, 0, 0, 0, 0, 0, 0, 0)
        c.stream_for(0.5, bad)
        c.drain(0.3)
        assert c.wait_type("HEARTBEAT", 2.5) is None and c.wait_type("LOCAL_POSITION_NED", 0.1) is None
    assert "refused a command param" in f.stderr and "internal error" not in f.stderr
    assert "ABORTED: Floating point exception" in f.stderr


def test_arducopter_param_set_clamps_integers_and_drops_non_finite():
    with FleetProcess(["--count", "1", "--autopilot", "ardupilot"], arm_delay=0.0) as f, \
            client_for(f, 0, command_pad=0.0) as c:
        assert c.heartbeat(1, 5.0)
        c.mav.param_set_send(1, 1, b"DISARM_DELAY", 1000.0, M.MAV_PARAM_TYPE_INT8)     # INT8: clamped to 127
        pv = c.wait(lambda m: m.param_id == "DISARM_DELAY", 2.0, ("PARAM_VALUE",))
        assert pv is not None and pv.param_value == 127.0
        c.mav.param_set_send(1, 1, b"FS_GCS_TIMEOUT", NAN, M.MAV_PARAM_TYPE_REAL32)    # dropped, no answer
        assert c.wait(lambda m: m.param_id == "FS_GCS_TIMEOUT", 1.0, ("PARAM_VALUE",)) is None
        c.mav.param_request_read_send(1, 1, b"FS_GCS_TIMEOUT", -1)
        assert c.wait(lambda m: m.param_id == "FS_GCS_TIMEOUT", 2.0, ("PARAM_VALUE",)).param_value == 5.0
