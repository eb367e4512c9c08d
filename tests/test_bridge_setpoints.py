"""Setpoints (gcs.bridge.setpoints): type masks, limits, batched arithmetic equal to one vehicle at a time."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from gcs.bridge import setpoints as spt
from gcs.bridge.safety import outside_geofence



def test_type_masks_name_what_is_ignored():
    # whole vectors only: PX4's documented multicopter inputs and ArduCopter's rule
    for mask, used in ((spt.MASK_ACCEL, ("AX", "AY", "AZ")), (spt.MASK_VELOCITY, ("VX", "VY", "VZ")),
                       (spt.MASK_POSITION, ("X", "Y", "Z")), (spt.MASK_PVA, ("X", "Y", "Z", "VX", "VY", "VZ", "AX", "AY", "AZ"))):
        for ax in ("X", "Y", "Z", "VX", "VY", "VZ", "AX", "AY", "AZ"):
            bit = getattr(M, f"POSITION_TARGET_TYPEMASK_{ax}_IGNORE")
            assert bool(mask & bit) == (ax not in used), (mask, ax)
        assert mask & M.POSITION_TARGET_TYPEMASK_YAW_IGNORE and mask & M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    assert (spt.MASK_ACCEL, spt.MASK_VELOCITY) == (0x0C3F, 0x0DC7)   # ArduCopter's "Use Acceleration/Velocity"
    msg = spt.message(7, 1, 1234, spt.MASK_ACCEL, p=(math.nan, 0, -10), a=(1.5, -0.5, 0.25))
    assert msg.coordinate_frame == M.MAV_FRAME_LOCAL_NED and msg.target_system == 7
    assert (msg.afx, msg.afy, msg.afz, msg.x, msg.y, msg.z) == (1.5, -0.5, 0.25, 0.0, 0.0, 0.0)   # ignored: zeros
    msg.pack(M.MAVLink(None))          # valid on the wire
    # a non-finite value in a used field is never sent as something else (it used to become 0)
    with pytest.raises(ValueError, match="non-finite a"):
        spt.message(7, 1, 1234, spt.MASK_ACCEL, a=(1.5, -0.5, math.nan))
    with pytest.raises(ValueError, match="non-finite p"):
        spt.message(7, 1, 1234, spt.MASK_PVA, p=(math.inf, 0, 0))


def test_clipping_limits_acceleration_and_speed():
    a, c = spt.clip_accel(np.array([3.0, 4.0]), np.array([0.0, 0.0]), 4.0, 5.0)
    assert c and np.isclose(np.hypot(*a), 4.0) and np.isclose(a[0] / a[1], 0.75)
    a, c = spt.clip_accel(np.array([1.0, 1.0]), np.array([0.0, 0.0]), 4.0, 5.0)
    assert not c and np.allclose(a, [1, 1])
    # at the speed limit the speeding-up component goes, the turning one stays
    a, c = spt.clip_accel(np.array([2.0, 1.0]), np.array([5.0, 0.0]), 4.0, 5.0)
    assert c and np.allclose(a, [0.0, 1.0])
    a, c = spt.clip_accel(np.array([-2.0, 1.0]), np.array([5.0, 0.0]), 4.0, 5.0)
    assert not c                        # braking is allowed
    v, c = spt.clip_velocity(np.array([6.0, 8.0]), 5.0)
    assert c and np.isclose(np.hypot(*v), 5.0)


def test_batched_clipping_and_altitude_hold_equal_one_vehicle_at_a_time():
    """The tick clips all followers at once: row j of the batch is the single-vehicle answer."""
    rng = np.random.default_rng(3)
    A, V = rng.normal(0, 4, (50, 2)), rng.normal(0, 4, (50, 2))
    V[:5] = [[5.0, 0.0], [0.0, 0.0], [3.0, 4.0], [0.0, -6.0], [1e-9, 0.0]]
    ab, cb = spt.clip_accel(A, V, 3.0, 5.0)
    vb, cvb = spt.clip_velocity(V, 5.0)
    assert cb.shape == (50,) and cvb.shape == (50,) and cb.any() and not cb.all()
    for j in range(50):
        a1, c1 = spt.clip_accel(A[j], V[j], 3.0, 5.0)
        v1, cv1 = spt.clip_velocity(V[j], 5.0)
        assert np.allclose(ab[j], a1) and cb[j] == c1 and np.allclose(vb[j], v1) and cvb[j] == cv1
    z, vz = rng.normal(-3, 2, 50), rng.normal(0, 1, 50)
    np.testing.assert_allclose(spt.altitude_accel(-3.0, z, vz), [spt.altitude_accel(-3.0, a, b) for a, b in zip(z, vz)])
    np.testing.assert_allclose(spt.altitude_velocity(-3.0, z), [spt.altitude_velocity(-3.0, a) for a in z])
    assert isinstance(spt.altitude_accel(-3.0, -2.0, 0.1), float)
    P = np.array([[150.0, 150.0, 0.0], [10.0, 0.0, -3.0]])
    assert outside_geofence(P, 200).tolist() == [True, False]
