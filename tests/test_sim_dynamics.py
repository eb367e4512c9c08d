"""Unit tests of sim.dynamics (no sockets)."""
import math

import numpy as np
import pytest

from sim.dynamics import GRAVITY, FleetDynamics

DT = 0.01


def airborne(model, n=1, alt=10.0):
    d = FleetDynamics(n, model)
    d.pos[:, 2] = -alt
    d.on_ground[:] = False
    d.armed[:] = True
    return d


def run(d, seconds, dt=DT):
    for _ in range(int(round(seconds / dt))):
        d.step(dt)


def test_ideal_constant_acceleration_is_exact():
    d = airborne("ideal", 2, alt=50.0)
    d.vel[:] = [[1.0, -2.0, 0.0], [0.0, 0.0, 0.0]]
    a = np.array([[0.5, 0.25, -0.1], [-1.0, 2.0, 0.3]])
    for i in range(2):
        d.set_setpoint(i, acc=a[i])
    p0, v0 = d.pos.copy(), d.vel.copy()
    T = 3.0
    run(d, T)
    np.testing.assert_allclose(d.vel, v0 + a * T, atol=1e-9)
    np.testing.assert_allclose(d.pos, p0 + v0 * T + 0.5 * a * T * T, atol=1e-9)


def test_ideal_is_unlimited():
    d = airborne("ideal", alt=100.0)
    d.set_setpoint(0, acc=(30.0, 0.0, 0.0))  # far beyond any tilt limit
    run(d, 1.0)
    assert d.vel[0, 0] == pytest.approx(30.0, abs=1e-9)


def test_ideal_velocity_first_order_exact():
    d = airborne("ideal")
    d.set_setpoint(0, vel=(2.0, 0.0, 0.0))
    T = 0.3
    run(d, T)
    from sim.dynamics import IDEAL_VEL_TAU as tau
    assert d.vel[0, 0] == pytest.approx(2.0 * (1 - math.exp(-T / tau)), abs=1e-9)
    assert d.pos[0, 0] == pytest.approx(2.0 * T - 2.0 * tau * (1 - math.exp(-T / tau)), abs=1e-9)


@pytest.mark.parametrize("model", ["px4", "ideal"])
def test_converges_to_position_setpoint(model):
    d = airborne(model)
    d.set_setpoint(0, pos=(20.0, -10.0, -15.0))
    run(d, 30.0)
    np.testing.assert_allclose(d.pos[0], [20.0, -10.0, -15.0], atol=0.05)
    assert np.linalg.norm(d.vel[0]) < 0.05


def test_px4_respects_velocity_limits():
    d = airborne("px4", alt=200.0)
    d.limits.xy_vel_max[0] = 4.0
    d.limits.z_vel_up[0] = 2.0
    d.set_setpoint(0, pos=(500.0, 500.0, -400.0))
    vmax_h = vmax_up = 0.0
    for _ in range(1500):
        d.step(DT)
        vmax_h = max(vmax_h, math.hypot(d.vel[0, 0], d.vel[0, 1]))
        vmax_up = max(vmax_up, -d.vel[0, 2])
    assert 3.8 < vmax_h < 4.0 * 1.1  # reaches and holds the limit (small PI overshoot)
    assert 1.9 < vmax_up < 2.0 * 1.1
    d2 = airborne("px4", alt=200.0)
    d2.set_setpoint(0, vel=(0.0, 0.0, 10.0))  # descend request above MPC_Z_VEL_MAX_DN
    run(d2, 5.0)
    assert d2.vel[0, 2] == pytest.approx(d2.limits.z_vel_dn[0], rel=0.05)


def test_px4_respects_tilt_limit():
    d = airborne("px4", alt=100.0)
    d.limits.tilt_max[0] = math.radians(20.0)
    d.set_setpoint(0, acc=(20.0, 0.0, 0.0))
    run(d, 1.0)
    roll, pitch = d.attitude()
    assert abs(pitch[0]) == pytest.approx(math.radians(20.0), abs=1e-3)
    assert d.acc[0, 0] == pytest.approx(GRAVITY * math.tan(math.radians(20.0)), rel=1e-3)


def test_px4_feedforward_tracks_moving_setpoint():
    """pos + vel + acc setpoints of a circle: feed-forward makes the error small."""
    d = airborne("px4", alt=20.0)
    R, w = 10.0, 0.3
    d.pos[0] = [R, 0.0, -20.0]
    d.vel[0] = [0.0, R * w, 0.0]
    err = []
    t = 0.0
    for k in range(2000):
        p = (R * math.cos(w * t), R * math.sin(w * t), -20.0)
        v = (-R * w * math.sin(w * t), R * w * math.cos(w * t), 0.0)
        a = (-R * w * w * math.cos(w * t), -R * w * w * math.sin(w * t), 0.0)
        d.set_setpoint(0, pos=p, vel=v, acc=a)
        d.step(DT)
        t += DT
        if k > 500:
            err.append(np.linalg.norm(d.pos[0] - np.array(p)))
    assert max(err) < 0.1


def test_ground_contact_and_disarmed_fall():
    d = FleetDynamics(2, "px4")
    d.armed[:] = False
    d.pos[1, 2] = -5.0
    d.on_ground[1] = False
    run(d, 3.0)
    assert d.pos[0, 2] == 0.0 and d.pos[1, 2] == 0.0  # fell and stopped at the ground
    assert d.on_ground.all()
    np.testing.assert_array_equal(d.vel, 0.0)


def test_takeoff_from_ground_when_armed():
    d = FleetDynamics(1, "px4")
    d.armed[0] = True
    d.set_setpoint(0, pos=(0.0, 0.0, -3.0))
    run(d, 10.0)
    assert d.pos[0, 2] == pytest.approx(-3.0, abs=0.05)
    assert not d.on_ground[0]


def test_wind_pushes_vehicle_without_control_of_that_axis_in_ideal():
    d = FleetDynamics(1, "ideal", wind=np.array([5.0, 0.0, 0.0]))
    d.pos[0, 2] = -10.0
    d.on_ground[0] = False
    d.armed[0] = True
    d.set_setpoint(0, acc=(0.0, 0.0, 0.0))
    run(d, 2.0)
    assert d.vel[0, 0] > 0.5


def test_vectorised_fleet_rows_are_independent():
    d = airborne("px4", n=50)
    targets = np.random.default_rng(1).uniform(-20, 20, (50, 3))
    targets[:, 2] = -np.abs(targets[:, 2]) - 5
    for i in range(50):
        d.set_setpoint(i, pos=targets[i])
    run(d, 40.0)
    np.testing.assert_allclose(d.pos, targets, atol=0.05)
