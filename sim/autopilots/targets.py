"""Position targets as a vehicle reads them: SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT converted
into one :class:`Target` in the vehicle's local NED frame, or the reason it cannot be used.

Pure functions of the message, the persona's :class:`TargetRules` (data: how the two autopilots
read the type mask and the frames) and the vehicle's state; no I/O. Units: local NED m, m/s,
m/s^2 relative to the vehicle's home; yaw rad, yaw rate rad/s; lat/lon degE7 and alt m on the
wire of SET_POSITION_TARGET_GLOBAL_INT.

Validation, one place for both personas: a NaN or infinite value in a field the type mask does not
ignore makes the whole target unusable (:data:`NON_FINITE`); so do a force setpoint with an
acceleration (:data:`FORCE`), an unsupported frame (``(FRAME, frame)``) and a latitude or
longitude outside the globe (:data:`OUT_OF_RANGE`). What a persona then does (ignore, stop) is
its own business.
"""
from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass
from typing import Callable, NamedTuple, Optional, Sequence, Tuple

from pymavlink.dialects.v20 import common as mavlink

__all__ = ["Target", "TargetRules", "local_target", "global_target", "NAN3", "FORCE", "FRAME", "NON_FINITE",
           "OUT_OF_RANGE", "VECTOR_BITS", "DEG_E7", "AMSL_FRAMES", "RELATIVE_ALT_FRAMES"]

NAN3 = (math.nan, math.nan, math.nan)
DEG_E7 = 1e7                    # *_INT messages carry degrees * 1e7

_POS_BITS = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE, mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE,
             mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE)
_VEL_BITS = (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE, mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE,
             mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
_ACC_BITS = (mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE, mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE,
             mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
_VECTOR_BIT_LIST = _POS_BITS + _VEL_BITS + _ACC_BITS
POS_MASK = _POS_BITS[0] | _POS_BITS[1] | _POS_BITS[2]
VEL_MASK = _VEL_BITS[0] | _VEL_BITS[1] | _VEL_BITS[2]
ACC_MASK = _ACC_BITS[0] | _ACC_BITS[1] | _ACC_BITS[2]
VECTOR_BITS = POS_MASK | VEL_MASK | ACC_MASK              # every position/velocity/acceleration bit
YAW_IGNORE = mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
YAW_RATE_IGNORE = mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
FORCE_SET = mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET

LOCAL_FRAMES = (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED, mavlink.MAV_FRAME_BODY_NED,
                mavlink.MAV_FRAME_BODY_OFFSET_NED)
BODY_FRAMES = (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED)
AMSL_FRAMES = (mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL)
RELATIVE_ALT_FRAMES = (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT)

# why a target cannot be used
FORCE, FRAME, NON_FINITE, OUT_OF_RANGE = "force", "frame", "non-finite", "out of range"


class Target(NamedTuple):
    """A position target in the vehicle's local NED: pos (3,) m, vel (3,) m/s, acc (3,) m/s^2, yaw
    rad, yaw_rate rad/s; NaN = not given (ignored by the type mask); mask = the type mask sent."""

    pos: Tuple[float, float, float]
    vel: Tuple[float, float, float]
    acc: Tuple[float, float, float]
    yaw: float
    yaw_rate: float
    mask: int


@dataclass(frozen=True)
class TargetRules:
    """How an autopilot reads a target. ``whole_vectors``: one ignore bit ignores the whole vector
    (ArduCopter) instead of one axis (PX4); ``position_offset_frames``: frames whose position is an
    offset from the current position; ``position_rotated_frames``: frames whose position is
    rotated by the heading (velocity and acceleration are rotated in the BODY frames always);
    ``non_finite_unset``: a non-finite value in a used field is that field not set (NaN), and the
    target is :data:`NON_FINITE` only when no position, velocity or acceleration field is left
    finite (PX4's mavlink_receiver: it copies the fields as sent, NaN meaning "not controlled", and
    answers "SET_POSITION_TARGET_LOCAL_NED invalid" when offboard_control_mode would have neither
    position, velocity nor acceleration); otherwise one non-finite used field makes the whole
    target :data:`NON_FINITE`."""

    whole_vectors: bool
    position_offset_frames: Tuple[int, ...]
    position_rotated_frames: Tuple[int, ...]
    non_finite_unset: bool = False


def _finite_or_nan(v):
    return tuple(x if math.isfinite(x) else math.nan for x in v)


def _unset_non_finite(pos, vel, acc, yaw, yaw_rate):
    """(pos, vel, acc, yaw, yaw_rate) with non-finite values as NaN, and whether no vector field
    is left (PX4: "invalid")."""
    pos, vel, acc = _finite_or_nan(pos), _finite_or_nan(vel), _finite_or_nan(acc)
    empty = all(math.isnan(x) for x in pos + vel + acc)
    return pos, vel, acc, (yaw if math.isfinite(yaw) else math.nan), \
        (yaw_rate if math.isfinite(yaw_rate) else math.nan), empty


@functools.lru_cache(maxsize=None)
def _uses(mask: int, whole_vectors: bool) -> Tuple[bool, ...]:
    """Which of (x, y, z, vx, vy, vz, afx, afy, afz, yaw, yaw_rate) a type mask uses."""
    if whole_vectors:
        vectors = (not mask & POS_MASK,) * 3 + (not mask & VEL_MASK,) * 3 + (not mask & ACC_MASK,) * 3
    else:
        vectors = tuple(not mask & bit for bit in _VECTOR_BIT_LIST)
    return vectors + (not mask & YAW_IGNORE, not mask & YAW_RATE_IGNORE)


def _vectors(msg, mask: int, whole_vectors: bool, position: bool = True):
    """(pos, vel, acc, yaw, yaw_rate) as the type mask gives them, NaN where ignored, and whether a
    used field is not finite. (The wire carries float32: a sum of used fields is finite exactly
    when each one is.) ``position``: the message has x, y, z (not so SET_POSITION_TARGET_GLOBAL_INT)."""
    nan = math.nan
    u = _uses(mask if position else mask | POS_MASK, whole_vectors)
    x, y, z = (msg.x, msg.y, msg.z) if position else (0.0, 0.0, 0.0)
    vals = (x, y, z, msg.vx, msg.vy, msg.vz, msg.afx, msg.afy, msg.afz, msg.yaw, msg.yaw_rate)
    bad = not math.isfinite(sum(itertools.compress(vals, u)))
    pos = (x if u[0] else nan, y if u[1] else nan, z if u[2] else nan)
    vel = (vals[3] if u[3] else nan, vals[4] if u[4] else nan, vals[5] if u[5] else nan)
    acc = (vals[6] if u[6] else nan, vals[7] if u[7] else nan, vals[8] if u[8] else nan)
    return pos, vel, acc, vals[9] if u[9] else nan, vals[10] if u[10] else nan, bad


def local_target(msg, rules: TargetRules, pose: Callable[[], Tuple[Sequence[float], float]]
                 ) -> Tuple[Optional[Target], Optional[object]]:
    """SET_POSITION_TARGET_LOCAL_NED -> (Target, None) or (None, problem). ``pose()`` -> the
    vehicle's (position (3,) m NED, yaw rad), asked only for the offset and body frames."""
    mask = msg.type_mask
    frame = msg.coordinate_frame
    if mask & FORCE_SET and (mask & ACC_MASK) != ACC_MASK:      # neither autopilot flies forces
        return None, FORCE
    if frame not in LOCAL_FRAMES:
        return None, (FRAME, frame)
    pos, vel, acc, yaw, yaw_rate, non_finite = _vectors(msg, mask, rules.whole_vectors)
    if non_finite and rules.non_finite_unset:
        pos, vel, acc, yaw, yaw_rate, non_finite = _unset_non_finite(pos, vel, acc, yaw, yaw_rate)
    if non_finite:
        return None, NON_FINITE
    if frame != mavlink.MAV_FRAME_LOCAL_NED:
        cur_pos, yaw_rad = pose()
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)

        def rot(v):  # body (forward, right, down) -> NED, yaw only
            return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])
        if frame in rules.position_rotated_frames:
            pos = rot(pos)
        if frame in rules.position_offset_frames:
            pos = (cur_pos[0] + pos[0], cur_pos[1] + pos[1], cur_pos[2] + pos[2])
        if frame in BODY_FRAMES:
            vel, acc = rot(vel), rot(acc)
    return Target(pos, vel, acc, yaw, yaw_rate, mask), None


def global_target(msg, rules: TargetRules, home_alt_m: float,
                  ned_of: Callable[[float, float, float], Tuple[float, float, float]]
                  ) -> Tuple[Optional[Target], Optional[object]]:
    """SET_POSITION_TARGET_GLOBAL_INT -> (Target, None) or (None, problem). Frames GLOBAL(_INT)
    (alt m AMSL) and GLOBAL_RELATIVE_ALT(_INT) (alt m above the home at ``home_alt_m`` AMSL);
    ``ned_of(lat_deg, lon_deg, alt_m)`` -> the vehicle's local NED (m)."""
    mask = msg.type_mask
    frame = msg.coordinate_frame
    if mask & FORCE_SET and (mask & ACC_MASK) != ACC_MASK:
        return None, FORCE
    _, vel, acc, yaw, yaw_rate, non_finite = _vectors(msg, mask, rules.whole_vectors, position=False)
    pos_used = [not mask & b for b in _POS_BITS]
    pos = NAN3
    if all(pos_used) if rules.whole_vectors else any(pos_used):
        if frame in AMSL_FRAMES:
            alt = msg.alt
        elif frame in RELATIVE_ALT_FRAMES:
            alt = msg.alt + home_alt_m
        else:   # terrain frames need terrain data (none here), anything else is invalid
            return None, (FRAME, frame)
        if rules.non_finite_unset and not math.isfinite(alt):
            alt, pos_used = 0.0, [pos_used[0], pos_used[1], False]
        if non_finite and rules.non_finite_unset:
            _, vel, acc, yaw, yaw_rate, _ = _unset_non_finite(NAN3, vel, acc, yaw, yaw_rate)
            non_finite = False
        if non_finite or not math.isfinite(alt):
            return None, NON_FINITE
        lat, lon = msg.lat_int / DEG_E7, msg.lon_int / DEG_E7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return None, OUT_OF_RANGE
        pos = tuple(x if used else math.nan for x, used in zip(ned_of(lat, lon, alt), pos_used))
    elif non_finite and rules.non_finite_unset:
        _, vel, acc, yaw, yaw_rate, empty = _unset_non_finite(NAN3, vel, acc, yaw, yaw_rate)
        if empty:
            return None, NON_FINITE
    elif non_finite:
        return None, NON_FINITE
    return Target(pos, vel, acc, yaw, yaw_rate, mask), None
