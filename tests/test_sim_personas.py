"""The personas without sockets: messages handed to Persona.handle, what it sends captured, the
dynamics stepped by hand (fast tier; the same behaviour over the wire is in test_fleet_hardening)."""
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from gcs.mavlink import ardupilot as am
from gcs.mavlink import px4 as pm
from sim.fleet import Fleet
from sim.spec import AutopilotKind, FleetOptions, grid_specs

NAN, INF = math.nan, math.inf
VELOCITY_ONLY = (M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE |
                 M.POSITION_TARGET_TYPEMASK_Z_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE |
                 M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE |
                 M.POSITION_TARGET_TYPEMASK_YAW_IGNORE | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)


class Gcs:
    """A client's side of one persona: sends by calling handle, records what the persona sends."""

    def __init__(self, autopilot=AutopilotKind.PX4):
        opt = FleetOptions(api_port_base=0, listen_port_base=0, gcs_link=False, boot_delay_s=0.0, arm_delay_s=0.0,
                           ekf_delay_s=0.0, autopilot=autopilot)     # ArduCopter: its EKF at once
        self.fleet = Fleet(grid_specs(1), opt)
        self.v = self.fleet.vehicles[0]
        self.v.update(self.fleet.now())                   # booted
        self.sent = []
        self.v.send = self.sent.append
        self.enc = M.MAVLink(None, srcSystem=245, srcComponent=190)

    def __call__(self, msg):
        msg.pack(self.enc)                                # gives it a source system and component
        self.v.handle(msg, self.v.links[0])

    def command(self, cmd, *p):
        p = list(p) + [0.0] * (7 - len(p))
        self(M.MAVLink_command_long_message(1, 1, cmd, 0, *p))
        return [m for m in self.sent if m.get_type() == "COMMAND_ACK" and m.command == cmd][-1].result

    def of(self, mtype):
        return [m for m in self.sent if m.get_type() == mtype]

    def fly(self, seconds, step_s=0.01):
        """Step dynamics and commander as the fleet's loop does (100 Hz physics, 20 Hz commander)."""
        for k in range(int(seconds / step_s)):
            self.fleet.dyn.step(step_s)
            self.fleet._now += step_s
            if k % 5 == 0:
                self.v.update(self.fleet.now())

    def close(self):
        self.fleet.close()


@pytest.fixture
def px4():
    g = Gcs()
    yield g
    g.close()


@pytest.fixture
def acm():
    g = Gcs(AutopilotKind.ARDUPILOT)
    yield g
    g.close()


def test_dispatch_tables_name_methods_of_each_persona(px4, acm):
    for v in (px4.v, acm.v):
        assert all(callable(getattr(v, name)) for name in {**v.MESSAGE_HANDLERS, **v.COMMAND_HANDLERS}.values())
    assert M.MAV_CMD_DO_REPOSITION in px4.v.COMMAND_HANDLERS and M.MAV_CMD_DO_REPOSITION not in acm.v.COMMAND_HANDLERS
    assert "HEARTBEAT" in acm.v.MESSAGE_HANDLERS and "HEARTBEAT" not in px4.v.MESSAGE_HANDLERS
    assert type(px4.v).__mro__[1] is type(acm.v).__mro__[1]        # siblings under one base, not parent and child


def test_timesync_reply(px4):
    px4(M.MAVLink_timesync_message(tc1=0, ts1=987654321))
    (reply,) = px4.of("TIMESYNC")
    assert reply.ts1 == 987654321 and reply.tc1 >= 0
    px4(M.MAVLink_timesync_message(tc1=5, ts1=1))        # a reply to someone else's request: no answer
    assert len(px4.of("TIMESYNC")) == 1


def test_px4_offboard_non_finite_field_is_not_set_and_an_empty_target_is_invalid(px4):
    """As PX4's mavlink_receiver (measured on PX4 SIH by the calibration probe): a non-finite value in
    a used field is that field not set (NaN), silently, and the target is flown and counts as the
    stream; a target with no finite position, velocity or acceleration is refused with
    'SET_POSITION_TARGET_LOCAL_NED invalid' every time and does not count."""
    v = px4.v
    assert px4.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    vel = lambda vx, vy: M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY, 0, 0, 0, vx, vy, -1.0, 0, 0, 0, 0, 0)
    px4(vel(0.0, 2.0))
    assert px4.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, pm.MAIN_OFFBOARD) == \
        M.MAV_RESULT_ACCEPTED
    for _ in range(10):
        px4(vel(0.0, 2.0))
        px4.fly(0.1)
    px4(vel(INF, 2.0))                                     # vx not set: north uncontrolled (damped)
    d = px4.fleet.dyn
    assert math.isnan(d.sp_vel[0, 0]) and d.sp_vel[0, 1] == 2.0
    t_valid = v.last_sp_time
    px4(M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY,
                                                        0, 0, 0, NAN, INF, NAN, 0, 0, 0, 0, 0))   # nothing finite
    px4(M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY,
                                                        0, 0, 0, NAN, NAN, NAN, 0, 0, 0, 0, 0))
    px4.fly(0.5)
    assert np.isfinite(d.pos).all() and np.isfinite(d.vel).all()
    assert math.isnan(d.sp_vel[0, 0]) and d.sp_vel[0, 1] == 2.0      # the last valid target, still flown
    assert v.mode == pm.OFFBOARD and 1.0 < d.vel[0, 1] < 2.3     # 1.5 s into the step, against SIH drag
    assert v.last_sp_time == t_valid                                 # the invalid ones are no stream
    invalid = [m for m in px4.of("STATUSTEXT") if m.text == "SET_POSITION_TARGET_LOCAL_NED invalid"]
    assert len(invalid) == 2 and not [m for m in px4.of("STATUSTEXT") if "NaN" in m.text]
    assert px4.fleet.refused_inputs == 2


def test_px4_offboard_available_while_the_last_setpoint_is_younger_than_com_of_loss_t(px4):
    """PX4's commander (HealthAndArmingChecks/checks/offboardCheck.cpp): armed, OFFBOARD is available
    while the last setpoint is younger than COM_OF_LOSS_T (1 s): 0.7 s is a live stream (the persona
    once refused it past 0.5 s, stricter than PX4), 1.1 s is not: the mode stays, the STATUSTEXT says
    so, and of the two ACKs only the second says TEMPORARILY_REJECTED."""
    v = px4.v
    assert v.params["COM_OF_LOSS_T"] == 1.0
    assert px4.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    vel = M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY, 0, 0, 0, 0.0, 0.0, 0.0, 0, 0, 0, 0, 0)
    offboard = lambda: px4.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, pm.MAIN_OFFBOARD)
    hold = lambda: px4.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, pm.MAIN_AUTO,
                               pm.SUB_AUTO_LOITER)
    px4(vel)
    px4.fly(0.7)
    assert offboard() == M.MAV_RESULT_ACCEPTED and v.mode == pm.OFFBOARD
    px4(vel)
    assert hold() == M.MAV_RESULT_ACCEPTED and v.mode == pm.HOLD
    px4.fly(1.1)
    n = len(px4.of("COMMAND_ACK"))
    assert offboard() == M.MAV_RESULT_TEMPORARILY_REJECTED and v.mode == pm.HOLD
    assert px4.of("STATUSTEXT")[-1].text == "Switching to Offboard is currently not available"
    # as PX4 SIH answers it (calibration probe, offboard_after_pause): ACCEPTED first, then the refusal
    assert [a.result for a in px4.of("COMMAND_ACK")[n:]] == [M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_TEMPORARILY_REJECTED]
    assert [a.result for a in px4.of("COMMAND_ACK")[n - 2:n]] == [M.MAV_RESULT_ACCEPTED] * 2     # the Hold before


def test_px4_param_set_refused_with_the_unchanged_value(px4):
    px4(M.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", -1e30, M.MAV_PARAM_TYPE_REAL32))
    (pv,) = px4.of("PARAM_VALUE")
    assert pv.param_id == "COM_OF_LOSS_T" and pv.param_value == 1.0 and px4.v.params["COM_OF_LOSS_T"] == 1.0
    assert px4.of("STATUSTEXT")[-1].text == "COM_OF_LOSS_T refused: out of range [0, 60]"
    px4(M.MAVLink_param_set_message(1, 1, b"MPC_XY_VEL_P_ACC", 10.0, M.MAV_PARAM_TYPE_REAL32))
    assert px4.of("STATUSTEXT")[-1].text == "MPC_XY_VEL_P_ACC refused: out of range [1.2, 5]"   # fits in 50
    assert px4.of("PARAM_VALUE")[-1].param_value == pytest.approx(1.8)


def test_arducopter_denies_nan_in_params_it_reads(acm):
    assert acm.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, am.GUIDED) == M.MAV_RESULT_ACCEPTED
    assert acm.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, NAN) == M.MAV_RESULT_DENIED
    assert not acm.v.armed
    assert acm.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert acm.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, NAN, 0, 0, 0, 3.0) == M.MAV_RESULT_DENIED
    assert acm.v.takeoff_target is None
    text = acm.of("STATUSTEXT")[-1]
    assert text.severity == M.MAV_SEVERITY_CRITICAL and text.text == "NAV_TAKEOFF: param3=nan refused"
    assert acm.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 3.0) == M.MAV_RESULT_ACCEPTED  # 4-6 unread
    assert acm.command(M.MAV_CMD_NAV_LAND, NAN, NAN, NAN, NAN, NAN, NAN, NAN) == M.MAV_RESULT_ACCEPTED   # none read
