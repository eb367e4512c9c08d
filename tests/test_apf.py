"""APF baseline: Khatib's repulsion, its input map, and its effect in the loop."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from gcs.core.apf import ApfParams, input_map, repulsion, repulsion_input
from gcs.core.dynamics import paper_3d, uav
from gcs.mission.loader import load_mission
from gcs.simulation.loop import simulate

ROOT = Path(__file__).resolve().parents[1]
vec = st.lists(st.floats(-5, 5), min_size=3, max_size=3).map(np.array)


@settings(max_examples=60, deadline=None)
@given(p=vec, q=vec, rad=st.floats(0.5, 6.0), gain=st.floats(0.1, 100.0))
def test_firas_force(p, q, rad, gain):
    prm = ApfParams(rad, gain, np.inf)
    d = np.linalg.norm(p - q)
    assume(d == 0 or d > 1e-3)          # below that the 1/d^3 force overflows (the input clip handles it)
    F = repulsion(p, q[None, :], prm)
    if d >= rad or d == 0:
        assert np.all(F == 0)
    else:
        assert np.allclose(F, gain * (1 / d - 1 / rad) / d ** 2 * (p - q) / d)
        assert np.dot(F, p - q) > 0                                   # pushes away
        assert np.allclose(repulsion(q, p[None, :], prm), -F)         # action = reaction


def test_force_is_minus_gradient_of_potential():
    prm = ApfParams(3.0, 7.0, np.inf)
    p, q = np.array([0.3, -0.4, 1.0]), np.array([1.0, 0.5, 0.2])

    def U(x):
        d = np.linalg.norm(x - q)
        return 0.5 * prm.gain * (1 / d - 1 / prm.radius) ** 2 if d < prm.radius else 0.0
    g = np.array([(U(p + 1e-6 * e) - U(p - 1e-6 * e)) / 2e-6 for e in np.eye(3)])
    assert np.allclose(repulsion(p, q[None, :], prm), -g, rtol=1e-6)


def test_input_map_per_model():
    d3 = paper_3d()
    assert np.allclose(input_map(d3.A, d3.B, [0, 1, 2]), [[0, 0, 1]])
    du = uav(-1.0, 0.0)
    assert np.allclose(input_map(du.A, du.B, [0, 1]), np.eye(2))      # repulsion is an acceleration


def test_clip():
    prm = ApfParams(3.0, 1e6, 5.0)
    u = repulsion_input(np.eye(2), np.zeros(2), np.array([[0.1, 0.0]]), prm)
    assert np.isclose(np.linalg.norm(u), 5.0) and u[0] < 0


@pytest.mark.slow
def test_apf_equals_tvgf_when_far_apart_and_differs_when_close():
    ms = load_mission(ROOT / "missions" / "paper-3d-corrected.yaml")
    a = simulate(ms, 2.0, 0.01, "tvgf")
    b = simulate(ms, 2.0, 0.01, "apf")
    assert np.array_equal(a.U, b.U)                  # all followers > rho_0 apart: no repulsion
    x = ms.x_init.copy()
    x[1] = x[0] + np.array([0.5, 0.0, 0.5])          # F2 next to F1
    a = simulate(ms, 0.2, 0.01, "tvgf", x_init=x)
    b = simulate(ms, 0.2, 0.01, "apf", x_init=x)
    assert not np.allclose(a.U[0], b.U[0])
