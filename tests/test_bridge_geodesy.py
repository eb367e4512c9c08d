"""Frames (gcs.bridge.geodesy): every vehicle's local NED maps to the one mission frame."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pymap3d

from gcs.bridge.geodesy import MissionFrame

ORIGIN = (47.397742, 8.545594, 488.0)


def test_local_frames_with_different_origins_map_to_one_mission_frame():
    mf = MissionFrame(*ORIGIN)
    # two vehicles whose local origins (homes) are 30 m N / 50 m E and 100 m S of the origin
    homes = [pymap3d.ned2geodetic(30, 50, 0, *ORIGIN), pymap3d.ned2geodetic(-100, 0, 0.5, *ORIGIN)]
    for h in homes:
        lf = mf.local_frame(*h)
        p_local = np.array([5.0, -2.0, -10.0])
        # ground truth: the geodetic point of the local position, seen from the mission origin
        truth = mf.ned(*pymap3d.ned2geodetic(*p_local, *h))
        assert np.allclose(lf.to_mission(p_local), truth, atol=1e-6)
        assert np.allclose(lf.to_local(lf.to_mission(p_local)), p_local, atol=1e-9)
        v = np.array([1.0, 2.0, 0.0])
        assert np.allclose(lf.vec_to_local(lf.vec_to_mission(v)), v, atol=1e-12)
        assert np.linalg.norm(lf.vec_to_mission(v) - v) < 1e-4       # tangent planes nearly parallel
