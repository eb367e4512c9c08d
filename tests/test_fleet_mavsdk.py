"""MAVSDK-Python 4.x (native ctypes binding of libmavsdk, no mavsdk_server)
flies a simulated vehicle: connect, health, home, arm, takeoff, offboard
velocity, stop offboard (Hold), land, auto-disarm."""
import time

import pytest

from gcs.cli.fleet_process import FleetProcess
from mavclient import client_for

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.offboard import Offboard, VelocityNedYaw
from mavsdk.plugins.telemetry import FlightMode, Telemetry

pytestmark = pytest.mark.e2e


def wait_until(pred, timeout, period=0.1):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(period)
    return pred()


def test_mavsdk_full_flight():
    with FleetProcess(["--count", "2"], arm_delay=0.5) as f:
        m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            # vehicle 2 (instance 1): MAVSDK sends to its listening port and is answered there
            # (against PX4 SITL users type udpin://0.0.0.0:14541 instead).
            m.add_any_connection(f"udpout://127.0.0.1:{f.port(1)}")
            system = m.first_autopilot(10.0)
            assert system is not None
            assert system.get_system_id() == 2
            tel, act, off = Telemetry(system), Action(system), Offboard(system)
            h = wait_until(lambda: (lambda h: h if h.is_armable and h.is_home_position_ok else None)(tel.health()), 10.0)
            assert h and h.is_gyrometer_calibration_ok and h.is_accelerometer_calibration_ok
            assert h.is_magnetometer_calibration_ok and h.is_local_position_ok and h.is_global_position_ok
            home = tel.home()
            pos = tel.position()
            assert home.latitude_deg == pytest.approx(pos.latitude_deg, abs=1e-6)
            assert home.absolute_altitude_m == pytest.approx(488.0, abs=0.1)
            assert tel.flight_mode() == FlightMode.HOLD
            act.arm()
            assert wait_until(tel.armed, 3.0)
            act.takeoff()
            assert wait_until(lambda: tel.position_velocity_ned().position.down_m < -2.3, 10.0)
            assert wait_until(lambda: tel.flight_mode() == FlightMode.HOLD, 5.0)
            n0 = tel.position_velocity_ned().position.north_m
            off.set_velocity_ned(VelocityNedYaw(1.5, 0.0, 0.0, 0.0))
            off.start()  # MAVSDK requires main mode 6 in the heartbeat within 3 s
            assert wait_until(lambda: tel.flight_mode() == FlightMode.OFFBOARD, 3.0)
            assert off.is_active()
            time.sleep(3.0)
            pv = tel.position_velocity_ned()
            # PX4 SIH reports only ~0.8-0.9 of a velocity step after 3-4 s (its velocity integrator
            # against SIH's 1/s drag; tests/test_persona_calibration.py velocity_step.v_3_to_4_s)
            assert pv.velocity.north_m_s == pytest.approx(0.85 * 1.5, abs=0.3)
            assert pv.position.north_m - n0 > 2.5
            off.stop()
            assert wait_until(lambda: tel.flight_mode() == FlightMode.HOLD, 3.0)
            act.land()
            assert wait_until(lambda: tel.flight_mode() == FlightMode.LAND, 3.0)
            assert wait_until(lambda: not tel.armed(), 15.0)
            assert tel.position_velocity_ned().position.down_m == pytest.approx(0.0, abs=0.05)
        finally:
            m.destroy()
        assert f.stop() == 0
