"""The public in-process API (sim.fleet.Fleet) and options that need no subprocess."""
import threading
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from gcs.mavlink import px4 as pm
from mavclient import Client
from sim.fleet import Fleet
from sim.spec import DynamicsModel, FleetOptions, grid_specs

#: an in-process fleet runs on the wall clock (3-s runs, 3-s waits): not niced next to the other
#: worker's flights (CI, 2026-12-25: at niceness +10 beside the real-SITL group it missed its waits)
pytestmark = pytest.mark.realtime


def start(fleet, seconds):
    t = threading.Thread(target=fleet.run, args=(seconds,), daemon=True)
    t.start()
    return t


def test_in_process_fleet_with_gcs_link_noise_and_gps_offset():
    n = 3
    gcs = Client(0, listen=True)     # one GCS port for all vehicles (the OS chose it)
    opt = FleetOptions(api_port_base=0, listen_port_base=0, gcs_link=True, gcs_port=gcs.port,
                       gcs_listen_base=0, boot_delay_s=0.0, arm_delay_s=0.0, noise_m=0.5, gps_offset_m=3.0, seed=3)
    fleet = Fleet(grid_specs(n), opt)
    gcs.talk_to(fleet.ports()[1]["gcs"]["listen_port"])   # commands go to vehicle 2's GCS listen port
    api = Client(fleet.ports()[0]["api"]["listen_port"])
    t = start(fleet, 3.0)
    try:
        seen = set()
        gcs.wait(lambda m: seen.add(m.get_srcSystem()) or len(seen) == n, 3.0, ("HEARTBEAT",))
        assert seen == {1, 2, 3}  # every vehicle on the GCS link
        ack = gcs.command(2, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)  # via vehicle 2's GCS listen port
        assert ack is not None and ack.get_srcSystem() == 2 and ack.result == M.MAV_RESULT_ACCEPTED
        xs = [m.x for m in api.drain(1.0) if m.get_type() == "LOCAL_POSITION_NED"]
        assert len(xs) > 20 and 0.3 < np.std(xs) < 0.8  # --noise 0.5 m on a vehicle at rest
        home = api.wait_type("HOME_POSITION", 3.0)
        assert home is not None
        import pymap3d
        true_home = grid_specs(n)[0].home
        bn, be, _ = pymap3d.geodetic2ned(home.latitude / 1e7, home.longitude / 1e7, home.altitude / 1e3, *true_home)
        bias = np.array([bn, be])
        assert 0.2 < np.hypot(*bias) < 15.0  # GNSS bias: reported home is off the true start point
        assert np.allclose(bias, fleet.gps_offset_ne[0], atol=0.05)
        gps = [m for m in api.drain(0.6) if m.get_type() == "GLOBAL_POSITION_INT"]
        gn, ge, _ = pymap3d.geodetic2ned(gps[-1].lat / 1e7, gps[-1].lon / 1e7, 488.0, *true_home)
        assert np.hypot(gn - bn, ge - be) < 2.5  # global position carries the same bias (plus 0.5 m noise)
    finally:
        t.join(5.0)
        gcs.close()
        api.close()
        fleet.close()
    st = fleet.stats()
    assert st["internal_errors"] == 0 and st["physics_ticks"] > 250


def test_sending_to_closed_ports_keeps_running():
    """Nobody listens on any of the fleet's destination ports (ECONNREFUSED
    on Linux for connected/ICMP-reporting sockets): it keeps going."""
    import socket
    closed = []
    for _ in range(2):                      # two ports the OS gave out and nobody holds any more
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        closed.append(s.getsockname()[1])
        s.close()
    opt = FleetOptions(api_port_base=closed[0], listen_port_base=0, gcs_link=True, gcs_port=closed[1],
                       gcs_listen_base=0, boot_delay_s=0.0, arm_delay_s=0.0)
    fleet = Fleet(grid_specs(1), opt)
    fleet.run(1.0)
    st = fleet.stats()
    fleet.close()
    assert st["tx_frames"] > 40 and st["internal_errors"] == 0


def test_bad_port_is_input_error():
    import socket
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    try:
        from gcs.errors import InputError
        with pytest.raises(InputError, match="bind"):
            Fleet(grid_specs(1), FleetOptions(api_port_base=0, listen_port_base=s.getsockname()[1], gcs_link=False))
    finally:
        s.close()


@pytest.mark.slow
def test_reboot_command_when_disarmed():
    opt = FleetOptions(api_port_base=0, listen_port_base=0, gcs_link=False, boot_delay_s=0.0,
                       arm_delay_s=0.0, reboot_duration_s=0.8)
    fleet = Fleet(grid_specs(1), opt)
    c = Client(fleet.ports()[0]["api"]["listen_port"])
    t = start(fleet, 4.0)
    try:
        assert c.heartbeat(1, 2.0)
        ack = c.command(1, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        c.drain(0.3)
        assert c.heartbeat(1, 0.3) is None  # silent while rebooting
        hb = c.heartbeat(1, 2.0)
        assert hb is not None and hb.custom_mode == pm.HOLD.custom_mode
    finally:
        t.join(5.0)
        c.close()
        fleet.close()


@pytest.mark.slow
def test_failsafe_hold_action_and_command_int():
    opt = FleetOptions(api_port_base=0, listen_port_base=0, gcs_link=False, boot_delay_s=0.0,
                       arm_delay_s=0.0, model=DynamicsModel.IDEAL)
    fleet = Fleet(grid_specs(1), opt)
    c = Client(fleet.ports()[0]["api"]["listen_port"])
    t = start(fleet, 16.0)           # PX4's takeoff to 3 m alone takes ~8 s
    try:
        assert c.heartbeat(1, 2.0)
        c.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", 5.0, M.MAV_PARAM_TYPE_REAL32)  # 5 = Hold
        c.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 0.5, M.MAV_PARAM_TYPE_REAL32)
        assert c.wait(lambda m: m.param_id == "COM_OF_LOSS_T", 2.0, ("PARAM_VALUE",))
        # COMMAND_INT arm + takeoff (MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, z = 3 m above home)
        c.mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0,
                               1, 0, 0, 0, 0, 0, 0)
        ack = c.wait(lambda m: m.command == M.MAV_CMD_COMPONENT_ARM_DISARM, 2.0, ("COMMAND_ACK",))
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        nan = float("nan")
        c.mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_TAKEOFF, 0, 0,
                               nan, nan, nan, nan, 0, 0, 3.0)
        ack = c.wait(lambda m: m.command == M.MAV_CMD_NAV_TAKEOFF, 2.0, ("COMMAND_ACK",))
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        lp = c.wait(lambda m: m.z < -2.85, 12.0, ("LOCAL_POSITION_NED",))   # PX4 SIH's takeoff: ~8 s
        # x = y = 0: "unset", straight up (within PX4 SIH's estimator wander just after lift-off)
        assert lp is not None and abs(lp.x) < 1.0 and abs(lp.y) < 1.0
        hold = lambda: c.velocity_setpoint(1, 1.0, 0.0, 0.0)
        c.stream_for(0.3, hold)
        assert c.set_mode(1, pm.OFFBOARD).result == M.MAV_RESULT_ACCEPTED
        c.stream_for(1.0, hold)
        t_stop = time.monotonic()
        assert c.wait_text(lambda s: s == "Failsafe activated", 2.0, since=t_stop)
        hb = c.wait(lambda m: m.custom_mode != pm.OFFBOARD.custom_mode, 2.0, ("HEARTBEAT",))
        assert hb is not None and hb.custom_mode == pm.HOLD.custom_mode
        assert time.monotonic() - t_stop < 0.5 + 1.0 + 0.4
        vx = c.wait(lambda m: abs(m.vx) < 0.05, 3.0, ("LOCAL_POSITION_NED",))
        assert vx is not None  # holding position
    finally:
        fleet.stop()
        t.join(5.0)
        c.close()
        fleet.close()


def test_command_results_denied_and_failed():
    opt = FleetOptions(api_port_base=0, listen_port_base=0, gcs_link=False, boot_delay_s=0.0, arm_delay_s=0.0)
    fleet = Fleet(grid_specs(1), opt)
    c = Client(fleet.ports()[0]["api"]["listen_port"])
    t = start(fleet, 4.0)
    try:
        assert c.heartbeat(1, 2.0)
        takeoff = M.MAV_CMD_NAV_TAKEOFF
        nan = float("nan")
        ack = c.command(1, takeoff, nan, nan, nan, nan, 123.0, 8.5, nan)  # latitude 123 deg
        assert ack is not None and ack.result == M.MAV_RESULT_DENIED
        ack = c.command(1, takeoff, nan, nan, nan, nan, nan, nan, 400.0)  # 88 m below home
        assert ack is not None and ack.result == M.MAV_RESULT_DENIED

        def broken(*a):
            raise ValueError("geodesy failed")
        fleet.ned_of = broken  # execution fails inside an otherwise valid command
        ack = c.command(1, takeoff, nan, nan, nan, nan, 47.3978, 8.5456, nan)
        assert ack is not None and ack.result == M.MAV_RESULT_FAILED
        ack = c.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0.5)  # neither arm nor disarm
        assert ack is not None and ack.result == M.MAV_RESULT_DENIED
    finally:
        fleet.stop()
        t.join(5.0)
        c.close()
        fleet.close()


def test_hold_target_is_the_braking_point():
    fleet = Fleet(grid_specs(1), FleetOptions(api_port_base=0, listen_port_base=0, gcs_link=False))
    try:
        v = fleet.vehicles[0]
        v.armed = True
        fleet.dyn.pos[0] = [10.0, 0.0, -5.0]
        fleet.dyn.vel[0] = [3.0, 4.0, -1.0]  # 5 m/s horizontal, climbing 1 m/s
        v._hold_here()
        a_h = v.params["MPC_ACC_HOR"]
        a_up = v.params["MPC_ACC_DOWN_MAX"]  # decelerating a climb = accelerating downwards
        stop = 5.0 ** 2 / (2 * a_h)
        np.testing.assert_allclose(v.hold_target, [10.0 + 0.6 * stop, 0.8 * stop, -5.0 - 1.0 / (2 * a_up)])
    finally:
        fleet.close()


def test_preflight_auto_disarm_and_stream_off():
    opt = FleetOptions(api_port_base=0, listen_port_base=0, gcs_link=False, boot_delay_s=0.0, arm_delay_s=0.0)
    fleet = Fleet(grid_specs(1), opt)
    c = Client(fleet.ports()[0]["api"]["listen_port"])
    t = start(fleet, 6.0)
    try:
        assert c.heartbeat(1, 2.0)
        # interval -1 turns a stream off
        ack = c.command(1, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        c.drain(0.2)
        assert not [m for m in c.drain(0.6) if m.get_type() == "ATTITUDE"]
        # armed on the ground and no takeoff: auto-disarm after COM_DISARM_PRFLT
        c.mav.param_set_send(1, 1, b"COM_DISARM_PRFLT", 1.0, M.MAV_PARAM_TYPE_REAL32)
        assert c.wait(lambda m: m.param_id == "COM_DISARM_PRFLT", 2.0, ("PARAM_VALUE",))
        assert c.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        t_arm = time.monotonic()
        assert c.wait_armed(1, True, 1.5)
        assert c.wait_armed(1, False, 3.0)
        assert 0.8 < time.monotonic() - t_arm < 2.6
        assert c.wait_text(lambda s: "no takeoff" in s, 1.0)
    finally:
        fleet.stop()
        t.join(5.0)
        c.close()
        fleet.close()
