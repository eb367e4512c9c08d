"""Figures: every figure is written for both kinds of mission (3-D paper-3d, XY uav)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gcs.simulation import plots
from gcs.mission.loader import load_mission
from gcs.simulation.loop import simulate
from gcs.simulation.summary import record

ROOT = Path(__file__).resolve().parents[1]


def _check_png(p: Path):
    b = Path(p).read_bytes()
    assert b[:8] == b"\x89PNG\r\n\x1a\n" and len(b) > 5000


@pytest.mark.slow
def test_all_figures_uav_and_3d(tmp_path):
    for name in ("paper-uav", "paper-3d-corrected"):
        ms = load_mission(ROOT / "missions" / f"{name}.yaml")
        res = simulate(ms, 12.0, 0.02, path="vectorised")
        rec = record(ms, res, 5)
        for fn in (plots.trajectories, plots.snapshots, plots.errors, plots.distances):
            _check_png(fn(ms, rec, tmp_path / f"{name}-{fn.__name__}.png"))
        _check_png(plots.compare_distances(ms, [("a", rec), ("b", rec)], 0, tmp_path / f"{name}-cmp.png"))
    _check_png(plots.montecarlo_hist(1.5, np.array([0.5, 2.0, 3.0]), np.array([True, False, True]), "m",
                                     tmp_path / "mc.png"))


def test_units_on_axes():
    ms = load_mission(ROOT / "missions" / "paper-uav.yaml")
    labels, unit = plots.axis_labels(ms)
    assert unit == "m" and labels[0] == "p_north (m)"
    ms3 = load_mission(ROOT / "missions" / "paper-3d.yaml")
    assert plots.axis_labels(ms3)[1] == "state units"
