"""sim.autopilots.targets: how each persona reads SET_POSITION_TARGET_* (pure functions, no sockets)."""
import math

import pytest
from pymavlink.dialects.v20 import common as M

from sim.autopilots import ArduCopterPersona, Px4Persona
from sim.autopilots import targets as T

PX4, ACM = Px4Persona.TARGET_RULES, ArduCopterPersona.TARGET_RULES
X, Y = M.POSITION_TARGET_TYPEMASK_X_IGNORE, M.POSITION_TARGET_TYPEMASK_Y_IGNORE
VEL_ACC_YAW = (T.VEL_MASK | T.ACC_MASK | T.YAW_IGNORE | T.YAW_RATE_IGNORE)
POS_ACC_YAW = (T.POS_MASK | T.ACC_MASK | T.YAW_IGNORE | T.YAW_RATE_IGNORE)


def local(mask, frame=M.MAV_FRAME_LOCAL_NED, pos=(1.0, 2.0, -3.0), vel=(0.0, 0.0, 0.0), yaw=0.0, yaw_rate=0.0):
    return M.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, *pos, *vel, 0.0, 0.0, 0.0,
                                                           yaw, yaw_rate)


def at(pos=(0.0, 0.0, 0.0), yaw=0.0):
    """A vehicle pose (position m NED, yaw rad) for local_target."""
    return lambda: (pos, yaw)


def nan_equal(a, b):
    return all((math.isnan(x) and math.isnan(y)) or x == pytest.approx(y) for x, y in zip(a, b))


def test_one_ignore_bit_ignores_an_axis_for_px4_and_the_vector_for_arducopter():
    t, problem = T.local_target(local(VEL_ACC_YAW | X), PX4, at())
    assert problem is None and nan_equal(t.pos, (math.nan, 2.0, -3.0))
    t, problem = T.local_target(local(VEL_ACC_YAW | X), ACM, at())
    assert problem is None and all(math.isnan(v) for v in t.pos)


@pytest.mark.parametrize("rules", [PX4, ACM], ids=["px4", "arducopter"])
@pytest.mark.parametrize("pos, vel, yaw, mask, ok", [
    ((math.inf, 0, 0), (0, 0, 0), 0.0, VEL_ACC_YAW, False),               # used position x = +inf
    ((math.nan, 0, 0), (0, 0, 0), 0.0, VEL_ACC_YAW, False),               # used position x = NaN
    ((math.nan, math.inf, 0), (1, 2, 0), 0.0, POS_ACC_YAW, True),         # non-finite but ignored
    ((0, 0, 0), (1, -math.inf, 0), 0.0, POS_ACC_YAW, False),              # used velocity
    ((0, 0, 0), (1, 2, 0), math.nan, T.POS_MASK | T.ACC_MASK, False),     # used yaw (and yaw rate)
])
def test_non_finite_in_a_used_field_makes_the_target_unusable(rules, pos, vel, yaw, mask, ok):
    t, problem = T.local_target(local(mask, pos=pos, vel=vel, yaw=yaw), rules, at())
    assert (problem is None) == ok and (problem == T.NON_FINITE or ok)
    if ok:
        assert all(math.isfinite(v) for v in t.vel)


def test_frames_body_rotation_offsets_force_and_unsupported():
    east = math.pi / 2                                                     # heading east: forward = east
    t, _ = T.local_target(local(POS_ACC_YAW, M.MAV_FRAME_BODY_NED, vel=(1.0, 0.0, 0.5)), PX4, at(yaw=east))
    assert nan_equal(t.vel, (0.0, 1.0, 0.5))
    here = at((10.0, 20.0, -5.0), east)
    t, _ = T.local_target(local(VEL_ACC_YAW, M.MAV_FRAME_BODY_OFFSET_NED, pos=(2.0, 0.0, -1.0)), PX4, here)
    assert nan_equal(t.pos, (10.0, 22.0, -6.0))
    t, _ = T.local_target(local(VEL_ACC_YAW, M.MAV_FRAME_BODY_NED, pos=(2.0, 0.0, -1.0)), PX4, here)
    assert nan_equal(t.pos, (2.0, 0.0, -1.0))                             # PX4: BODY_NED position as is
    t, _ = T.local_target(local(VEL_ACC_YAW, M.MAV_FRAME_BODY_NED, pos=(2.0, 0.0, -1.0)), ACM, here)
    assert nan_equal(t.pos, (10.0, 22.0, -6.0))                           # ArduCopter: an offset, rotated
    force = T.VEL_MASK | T.POS_MASK | M.POSITION_TARGET_TYPEMASK_FORCE_SET
    assert T.local_target(local(force), PX4, at()) == (None, T.FORCE)
    assert T.local_target(local(VEL_ACC_YAW, M.MAV_FRAME_GLOBAL_INT), ACM, at()) == \
        (None, (T.FRAME, M.MAV_FRAME_GLOBAL_INT))


def test_global_targets():
    home_alt = 488.0
    ned_of = lambda lat, lon, alt: (lat, lon, -(alt - home_alt))          # a stand-in conversion
    msg = lambda frame, lat, alt: M.MAVLink_set_position_target_global_int_message(
        0, 1, 1, frame, VEL_ACC_YAW, int(lat * 1e7), int(8.5 * 1e7), alt, 0, 0, 0, 0, 0, 0, 0, 0)
    t, problem = T.global_target(msg(M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 47.0, 4.0), PX4, home_alt, ned_of)
    assert problem is None and nan_equal(t.pos, (47.0, 8.5, -4.0))
    assert T.global_target(msg(M.MAV_FRAME_GLOBAL_INT, 47.0, math.nan), PX4, home_alt, ned_of) == (None, T.NON_FINITE)
    assert T.global_target(msg(M.MAV_FRAME_GLOBAL_INT, 123.0, 500.0), ACM, home_alt, ned_of) == (None, T.OUT_OF_RANGE)
    assert T.global_target(msg(M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, 47.0, 5.0), ACM, home_alt, ned_of)[1][0] == T.FRAME
