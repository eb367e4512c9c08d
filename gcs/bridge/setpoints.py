"""SET_POSITION_TARGET_LOCAL_NED setpoints and limit clipping.

Every setpoint is in the vehicle's OWN local NED frame (MAV_FRAME_LOCAL_NED): positions are
converted with its origin offset, vectors rotated (see :mod:`.geodesy`). type_mask bits are the
POSITION_TARGET_TYPEMASK_* flags of the common dialect (a set bit = "ignore this field").

Kinds (every vector is given on all three axes: the input combinations PX4 documents for
multicopters, and what ArduCopter requires: "When providing Pos, Vel and/or Accel all 3 axis must
be provided", copter-commands-in-guided-mode):
* ``position``: p (3,) only (hold; takeoff hover before offboard);
* ``accel``: acceleration a (3,) m/s^2 only; when the model has no vertical axis the bridge holds
  the altitude itself (a_z from a PD on the formation plane);
* ``velocity``: velocity v (3,) m/s only; without a vertical model axis v_z from a P on the altitude;
* ``pva``: position, velocity and acceleration (3,) each (leaders along x_0k(t)).
"""
from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

M = mavlink
_X, _Y, _Z = M.POSITION_TARGET_TYPEMASK_X_IGNORE, M.POSITION_TARGET_TYPEMASK_Y_IGNORE, M.POSITION_TARGET_TYPEMASK_Z_IGNORE
_VX, _VY, _VZ = M.POSITION_TARGET_TYPEMASK_VX_IGNORE, M.POSITION_TARGET_TYPEMASK_VY_IGNORE, M.POSITION_TARGET_TYPEMASK_VZ_IGNORE
_AX, _AY, _AZ = M.POSITION_TARGET_TYPEMASK_AX_IGNORE, M.POSITION_TARGET_TYPEMASK_AY_IGNORE, M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
_YAW = M.POSITION_TARGET_TYPEMASK_YAW_IGNORE | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE

MASK_POSITION = _VX | _VY | _VZ | _AX | _AY | _AZ | _YAW
MASK_PVA = _YAW
MASK_ACCEL = _X | _Y | _Z | _VX | _VY | _VZ | _YAW          # PX4 "acceleration setpoint", ArduCopter "Use Acceleration" (0x0C3F)
MASK_VELOCITY = _X | _Y | _Z | _AX | _AY | _AZ | _YAW       # PX4 "velocity setpoint", ArduCopter "Use Velocity" (0x0DC7)

# altitude hold by the bridge when the model has no vertical axis (setpoints are whole vectors)
ALT_ACC_KP, ALT_ACC_KD = 1.0, 2.0   # a_z = KP (z_sp - z) - KD v_z  (1/s^2, 1/s)
ALT_VEL_KP, ALT_VEL_MAX = 1.0, 1.0  # v_z = KP (z_sp - z), |v_z| <= MAX  (1/s, m/s; ArduCopter PSC_POSZ_P)
ALT_ACC_MAX = 2.0                   # m/s^2


def _scalar_or_array(x):
    x = np.asarray(x, dtype=float)
    return float(x) if x.ndim == 0 else x


def altitude_accel(z_sp, z, vz):
    """Vertical acceleration (NED, m/s^2) holding z_sp by a PD (floats, or arrays of vehicles)."""
    return _scalar_or_array(np.clip(ALT_ACC_KP * (np.subtract(z_sp, z)) - ALT_ACC_KD * np.asarray(vz),
                                    -ALT_ACC_MAX, ALT_ACC_MAX))


def altitude_velocity(z_sp, z):
    """Vertical velocity (NED, m/s) holding z_sp by a P (floats, or arrays of vehicles)."""
    return _scalar_or_array(np.clip(ALT_VEL_KP * np.subtract(z_sp, z), -ALT_VEL_MAX, ALT_VEL_MAX))


def message(target_system: int, target_component: int, time_boot_ms: int, mask: int,
            p=(0.0, 0.0, 0.0), v=(0.0, 0.0, 0.0), a=(0.0, 0.0, 0.0)):
    """One SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED); ignored fields are sent as 0. A
    non-finite value in a field the mask uses is a ValueError (never sent: ArduCopter SITL aborts on
    it, PX4 falls back to zero velocity); in an ignored field it is sent as 0."""
    used = {"p": not (mask & _X), "v": not (mask & _VX), "a": not (mask & _AX)}
    vecs = {}
    for name, vec in (("p", p), ("v", v), ("a", a)):
        vec = [float(x) for x in vec]
        if not all(math.isfinite(x) for x in vec):
            if used[name]:
                raise ValueError(f"non-finite {name} in a setpoint: {vec}")
            vec = [0.0, 0.0, 0.0]
        vecs[name] = vec
    p, v, a = vecs["p"], vecs["v"], vecs["a"]
    return M.MAVLink_set_position_target_local_ned_message(
        time_boot_ms & 0xFFFFFFFF, target_system, target_component, M.MAV_FRAME_LOCAL_NED, mask,
        p[0], p[1], p[2], v[0], v[1], v[2], a[0], a[1], a[2], 0.0, 0.0)


def clip_accel(a: np.ndarray, v: np.ndarray, a_max: float, v_max: float):
    """Horizontal acceleration a (..., 2) limited to |a| <= a_max; at or above v_max (|v|, m/s) the
    component that would increase the speed is removed. Returns (a, clipped): clipped is a bool for
    one vehicle (a of shape (2,)), a (...,) bool array for a batch."""
    a = np.array(a, dtype=float)
    v = np.asarray(v, dtype=float)
    speed = np.hypot(v[..., 0], v[..., 1])
    vhat = v / np.where(speed > 0, speed, 1.0)[..., None]
    along = np.sum(a * vhat, axis=-1)
    cut = (speed >= v_max) & (speed > 0) & (along > 0)
    a -= np.where(cut, along, 0.0)[..., None] * vhat
    na = np.hypot(a[..., 0], a[..., 1])
    big = na > a_max
    a *= np.where(big, a_max / np.where(big, na, 1.0), 1.0)[..., None]
    clipped = cut | big
    return a, (bool(clipped) if clipped.ndim == 0 else clipped)


def clip_velocity(v: np.ndarray, v_max: float):
    """|v| <= v_max (horizontal, m/s; v (..., 2)). Returns (v, clipped) as :func:`clip_accel`."""
    v = np.array(v, dtype=float)
    nv = np.hypot(v[..., 0], v[..., 1])
    big = nv > v_max
    v *= np.where(big, v_max / np.where(big, nv, 1.0), 1.0)[..., None]
    return v, (bool(big) if big.ndim == 0 else big)
