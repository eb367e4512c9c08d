"""gcs.core.formation: h_i(t) builders, condition (7) and the compensation (8)."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from gcs.core.dynamics import input_transform, paper_3d, uav
from gcs.core.formation import (Formation, FormationError, compensation, from_flat_output, from_positions,
                           from_state, polygon_positions, residual_7)

TIMES = np.linspace(0, 2 * np.pi, 2001)      # contains t = pi/2 (index 500) exactly enough


def printed_paper_3d(sign):
    """Section 4.1 as printed: group 1 sign=+1, groups 2, 3 sign=-1 on the first component."""
    return Formation([from_state(f"F{q}", [f"{15 * sign}*sin(t + {ph})", f"15*cos(t + {ph})", f"-15*sin(t + {ph})"])
                      for q, ph in enumerate((0.0, 2 * np.pi / 3, 4 * np.pi / 3))])


def test_residual_printed_paper_3d_group1():
    """A h - h' = [2.25 sin, -7.5 sin, 15 cos] for h = 15 [sin, cos, -sin]; Bhat keeps the first two."""
    dyn = paper_3d()
    res, tmax = residual_7(dyn, printed_paper_3d(+1), TIMES)
    np.testing.assert_allclose(res, np.hypot(2.25, 7.5), rtol=1e-6)
    assert np.hypot(2.25, 7.5) == pytest.approx(7.830, abs=1e-3)
    assert abs(np.sin(tmax[0])) == pytest.approx(1.0, abs=1e-5)
    # pointwise: ||Bhat (A h - h')|| = 7.830 |sin t| for F0
    ts = np.array([0.0, 0.3, 1.0, 2.0])
    for t in ts:
        r, _ = residual_7(dyn, printed_paper_3d(+1).subset([0]), np.array([t]))
        assert r[0] == pytest.approx(np.hypot(2.25, 7.5) * abs(np.sin(t)), abs=1e-12)


def test_residual_printed_paper_3d_group2():
    """h = [-15 sin, 15 cos, -15 sin]: A h - h' = [30 cos + 2.25 sin, -7.5 sin, 15 cos]; the max over t
    of the first two components' norm is sqrt(lmax([[900, 67.5], [67.5, 2.25^2 + 7.5^2]]))."""
    res, _ = residual_7(paper_3d(), printed_paper_3d(-1), np.linspace(0, 2 * np.pi, 20001))
    Q = np.array([[900, 67.5], [67.5, 2.25**2 + 7.5**2]])
    np.testing.assert_allclose(res, np.sqrt(np.linalg.eigvalsh(Q).max()), rtol=1e-6)


def test_residual_zero_for_completed_h():
    d3 = paper_3d()
    f = Formation([from_flat_output(f"F{q}", d3, [f"15*sin(t + {q}*2*pi/3)"]) for q in range(3)])
    res, _ = residual_7(d3, f, TIMES)
    assert res.max() < 1e-10
    du = uav(-1.0, 0.3, ("north", "east", "down"))
    g = Formation([from_positions("F", du, ["3*cos(0.5*t) + t^2", "exp(-t)*sin(2*t)", "-10 + 0.1*t"])])
    res, _ = residual_7(du, g, TIMES)
    assert res.max() < 1e-10
    # uav: the completed velocity part is dh_p/dt
    H, Hd = g.h(TIMES), g.hdot(TIMES)
    np.testing.assert_allclose(H[:, 0, 3:], Hd[:, 0, :3], atol=1e-12)
    np.testing.assert_allclose(H[:, 0, 3], -1.5 * np.sin(0.5 * TIMES) + 2 * TIMES, atol=1e-12)


def test_flat_output_state_paper_3d():
    """h = M0 y + M1 y' + M2 y'': y = C h with C = [1, 0.1, 0], and the third component is y''/1.5."""
    d = paper_3d()
    a = from_flat_output("F", d, ["15*sin(t)"])
    f = Formation([a])
    H = f.h(TIMES)[:, 0]
    np.testing.assert_allclose(H @ np.array([1, 0.1, 0]), 15 * np.sin(TIMES), atol=1e-12)
    np.testing.assert_allclose(H[:, 2], -15 * np.sin(TIMES) / 1.5, atol=1e-12)
    assert a.source == "flat output (completed)"
    with pytest.raises(FormationError, match="expected 1 flat-output"):
        from_flat_output("F", d, ["t", "t"])


def test_positions_not_flat_for_paper_3d():
    with pytest.raises(FormationError) as ei:
        from_positions("F", paper_3d(), ["sin(t)", "cos(t)", "0"])
    msg = str(ei.value)
    assert "flat_output" in msg and "C =" in msg and "0.1" in msg


def test_compensation_uav_circle_natural_mode():
    """beta1 = -1, beta2 = 0: p'' = -p + u, and a unit-rate circle is a natural mode: r = 0."""
    d = uav(-1.0, 0.0)
    f = Formation([from_positions("F", d, polygon_positions(d, 0, 1, 15.0, 1.0, 0.3))])
    r = compensation(d, f.h(TIMES), f.hdot(TIMES))
    assert r.shape == (len(TIMES), 1, 2)
    assert np.abs(r).max() < 1e-11


@pytest.mark.parametrize("omega", [0.4, 1.0, 2.5])
def test_compensation_double_integrator_circle(omega):
    """beta1 = beta2 = 0: r = h_p'' = -omega^2 h_p on a circle of rate omega around the origin."""
    d = uav(0.0, 0.0)
    f = Formation([from_positions("F", d, polygon_positions(d, 1, 3, 4.0, omega, 0.2))])
    H = f.h(TIMES)
    r = compensation(d, H, f.hdot(TIMES))
    np.testing.assert_allclose(r, -omega**2 * H[..., :2], atol=1e-11)


def test_compensation_formula():
    """r = -Bbar (A h - h') on random data, any (A, B)."""
    rng = np.random.default_rng(3)
    d = uav(-0.4, -0.2, ("north", "east", "down"))
    h, hd = rng.normal(size=(5, 6)), rng.normal(size=(5, 6))
    Bbar, _ = input_transform(d.B)
    np.testing.assert_allclose(compensation(d, h, hd), -(h @ d.A.T - hd) @ Bbar.T, atol=1e-14)
    # for the uav: r = -(beta1 h_p + beta2 h_v - dh_v/dt)
    np.testing.assert_allclose(compensation(d, h, hd), -(-0.4 * h[:, :3] - 0.2 * h[:, 3:] - hd[:, 3:]), atol=1e-14)


@settings(max_examples=30, deadline=None)
@given(st.integers(2, 9), st.floats(0.5, 20), st.floats(-2, 2), st.floats(-np.pi, np.pi))
def test_polygon_vertex_distances(g, R, rate, phase):
    d = uav(0.0, 0.0)
    f = Formation([from_positions(f"F{q}", d, polygon_positions(d, q, g, R, rate, phase, center=[3.0, -7.0]))
                   for q in range(g)])
    ts = np.linspace(0, 10, 11)
    P = f.h(ts)[..., :2]                                         # (T, g, 2)
    side = 2 * R * np.sin(np.pi / g)
    for q in range(g):
        np.testing.assert_allclose(np.linalg.norm(P[:, q] - P[:, (q + 1) % g], axis=1), side, rtol=1e-10)
        np.testing.assert_allclose(np.linalg.norm(P[:, q] - [3.0, -7.0], axis=1), R, rtol=1e-10)
    D = np.linalg.norm(P[:, :, None] - P[:, None, :], axis=3)
    D[:, np.arange(g), np.arange(g)] = np.inf
    np.testing.assert_allclose(D.min(axis=(1, 2)), side, rtol=1e-10)   # adjacent vertices are closest
    # speed of each vertex is |rate| R
    V = f.hdot(ts)[..., :2]
    np.testing.assert_allclose(np.linalg.norm(V, axis=2), abs(rate) * R, rtol=1e-9, atol=1e-12)


def test_polygon_plane_and_center_3_axes():
    d = uav(0.0, 0.0, ("north", "east", "down"))
    texts = polygon_positions(d, 0, 4, 2.0, 0.0, 0.0, plane=(1, 2), center=[5.0, 1.0, -10.0])
    f = Formation([from_positions("F", d, texts)])
    np.testing.assert_allclose(f.h(0.0)[0, :3], [5.0, 3.0, -10.0], atol=1e-14)


def test_spin_up_starts_at_rest():
    d = uav(0.0, 0.0)
    tau, rate, R = 4.0, 0.4, 5.0
    f = Formation([from_positions(f"F{q}", d, polygon_positions(d, q, 3, R, rate, 0.0, spin_up=tau)) for q in range(3)])
    np.testing.assert_allclose(f.hdot(0.0)[:, :2], 0, atol=1e-14)         # velocity 0 at t = 0
    np.testing.assert_allclose(f.h(0.0)[:, 2:], 0, atol=1e-14)            # h_v(0) = 0 as well
    speed = np.linalg.norm(f.hdot(np.array([60.0]))[0, :, :2], axis=1)
    np.testing.assert_allclose(speed, rate * R, rtol=1e-6)                 # reaches rate after spin-up
    sp_t = np.linalg.norm(f.hdot(np.array([tau]))[0, 0, :2])
    assert sp_t == pytest.approx(rate * R * (1 - np.exp(-1)), rel=1e-9)   # s'(tau) = 1 - 1/e


def test_formation_vectorised_equals_per_formula():
    d = uav(-1.0, 0.0, ("north", "east", "down"))
    agents = [from_positions(f"F{q}", d, polygon_positions(d, q, 4, 3.0, 0.7, 0.1, spin_up=2.0)) for q in range(4)]
    agents.append(from_positions("X", d, ["t^2", "sin(t)", "-3"]))
    f = Formation(agents)
    ts = np.linspace(0, 5, 7)
    H, Hd = f.h(ts), f.hdot(ts)
    assert H.shape == (7, 5, 6) and f.h(1.0).shape == (5, 6)
    for i, a in enumerate(agents):
        for c in range(6):
            np.testing.assert_allclose(H[:, i, c], a.h[c].value(ts), atol=1e-13)
            np.testing.assert_allclose(Hd[:, i, c], a.hdot[c].value(ts), atol=1e-13)
    assert f.subset([4, 0]).agents == (agents[4], agents[0])


def test_second_derivative_and_interval_bounds_of_a_formation():
    """hddot is the exact second derivative (against a central difference of hdot), and
    derivative_bound(order) is never below the sampled |h^(order)| over its windows."""
    from gcs.core.dynamics import uav
    from gcs.core.formation import Formation, from_positions, polygon_positions
    d = uav(0.0, 0.0)
    f = Formation([from_positions(f"F{q}", d, polygon_positions(d, q, 4, 5.0, 0.4, 0.2, spin_up=4.0)) for q in range(4)])
    ts = np.linspace(0.0, 20.0, 401)
    eps = 1e-5
    np.testing.assert_allclose(f.hddot(ts), (f.hdot(ts + eps) - f.hdot(ts - eps)) / (2 * eps), atol=1e-6)
    t0, t1 = ts[:-1], ts[1:]
    for order in (2, 3):
        B = f.derivative_bound(t0, t1, order)                                   # (W, M, n)
        fine = t0[:, None] + (t1 - t0)[:, None] * np.linspace(0, 1, 21)[None]   # (W, 21)
        vals = np.stack([np.stack([g.derivative(order - 1).value(fine) for g in a.hdot]) for a in f.agents])  # (M, n, W, 21)
        sampled = np.abs(vals).max(axis=-1).transpose(2, 0, 1)
        assert np.all(B >= sampled - 1e-12) and np.median(B / np.maximum(sampled, 1e-9)) < 1.5
