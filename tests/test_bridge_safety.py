"""The distance monitor and the geofence test (gcs.bridge.safety)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from gcs.bridge.safety import DistanceMonitor, outside_geofence



def test_distance_monitor_groups_between_and_time_below():
    mon = DistanceMonitor(["a", "b", "c", "d"], [0, 0, 1, 1], ["G1", "G2"])
    P = np.array([[0, 0, 0], [1.0, 0, 0], [10, 0, 0], [10, 3, 0]], dtype=float)
    g, b, d = mon.update(0.0, P, 0.1, 1.5)
    assert np.allclose(g, [1.0, 3.0]) and np.isclose(b, 9.0)
    assert mon.min_group[0] == {"value": 1.0, "a": "a", "b": "b", "t": 0.0}
    assert np.isclose(mon.time_below[0], 0.1) and mon.time_below[1] == 0
    assert [(i, j) for i, j, _ in mon.pairs_below(d, 1.5)] == [(0, 1)]
    P[1, 0] = 5.0
    mon.update(0.1, P, 0.1, 1.5, valid=np.array([True, True, True, False]))
    assert mon.min_group[0]["value"] == 1.0 and np.isclose(mon.min_between["value"], 5.0)
    assert outside_geofence(np.array([150.0, 150.0]), 200) and not outside_geofence(np.array([10.0, 0.0]), 200)
