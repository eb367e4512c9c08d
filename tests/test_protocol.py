"""gcs.core.protocol: per-agent controller (6) vs the whole-fleet reference; stale messages."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from conftest import random_topology, seeds
from gcs.core.design import design
from gcs.core.dynamics import paper_3d, uav
from gcs.core.formation import Formation, from_flat_output, from_positions, polygon_positions
from gcs.mission.loader import load_mission
from gcs.core.protocol import AgentController, Shared, controllers_for, protocol_vectorised


def _inputs(ctrls, t, x, x0):
    followers = {i: c.shared(t, x[i]) for i, c in enumerate(ctrls)}
    leaders = {k: Shared(x0[k].copy(), t) for k in range(x0.shape[0])}
    return [c.control(t, x[i], followers, leaders) for i, c in enumerate(ctrls)]


def _random_case(seed, preset):
    rng = np.random.default_rng(seed)
    top = random_topology(rng)
    if preset == "uav":
        dyn = uav(-1.0, 0.2, ("north", "east", "down"))
        agents = []
        for k in range(top.N):
            mem = top.members(k)
            for q, i in enumerate(mem):
                agents.append((i, from_positions(top.follower_names[i], dyn, polygon_positions(
                    dyn, q, len(mem), 3.0 + k, 0.5, 0.1 * k, spin_up=2.0 * (k % 2)))))
    else:
        dyn = paper_3d()
        agents = [(i, from_flat_output(top.follower_names[i], dyn, [f"{2 + i}*sin(0.7*t + {i})"])) for i in range(top.M)]
    formation = Formation([a for _, a in sorted(agents, key=lambda p: p[0])])
    K = rng.normal(size=(dyn.m, dyn.n)) * 5
    return rng, top, dyn, formation, K


@settings(max_examples=50, deadline=None)
@given(seeds, st.sampled_from(["uav", "paper-3d"]), st.floats(0, 30), st.floats(0.01, 100))
def test_per_agent_equals_vectorised(seed, preset, t, scale):
    rng, top, dyn, formation, K = _random_case(seed, preset)
    x = rng.normal(size=(top.M, dyn.n)) * scale
    x0 = rng.normal(size=(top.N, dyn.n)) * scale
    ctrls = controllers_for(dyn, top, formation, K)
    outs = _inputs(ctrls, t, x, x0)
    U = np.array([o.u for o in outs])
    h, hd = formation.h(t), formation.hdot(t)
    ref = protocol_vectorised(dyn, top, K, x, h, hd, x0)
    assert U.shape == ref.shape == (top.M, dyn.m)
    # relative to the size of the summands (cancellation in u itself is legitimate)
    size = max(((np.abs(top.L1) @ np.abs(x - h) + np.abs(top.L2) @ np.abs(x0)) @ np.abs(K).T).max(),
               (np.abs(h) @ np.abs(dyn.A).T + np.abs(hd)).max())
    assert np.all(np.abs(U - ref) <= 1e-12 * (size + 1))
    for i, o in enumerate(outs):
        assert o.stale == () and not o.leader_stale
        np.testing.assert_allclose(o.h, h[i], atol=1e-13)
        delta = (top.L1 @ (x - h) + top.L2 @ x0)[i]
        np.testing.assert_allclose(o.delta, delta, rtol=1e-12, atol=1e-12 * (size + 1))


def test_per_agent_equals_vectorised_on_shipped_missions():
    rng = np.random.default_rng(4)
    for path in ("missions/paper-3d.yaml", "missions/demo-uav.yaml"):
        ms = load_mission(path)
        des = design(ms.dyn.A, ms.dyn.B, ms.top, ms.Q, ms.R)
        ctrls = controllers_for(ms.dyn, ms.top, ms.formation, des.K)
        for t in (0.0, 1.3, 17.0):
            x = ms.x_init + rng.normal(size=ms.x_init.shape)
            outs = _inputs(ctrls, t, x, ms.x0_leaders)
            ref = protocol_vectorised(ms.dyn, ms.top, des.K, x, ms.formation.h(t), ms.formation.hdot(t), ms.x0_leaders)
            np.testing.assert_allclose([o.u for o in outs], ref, rtol=1e-12, atol=1e-10)


def _ring():
    """uav, one group F0 <- leader, F1 <- F0 (1), F1 <- F2 (2), F2 <- F1 (0.5)."""
    from gcs.core.topology import Topology
    W = np.zeros((3, 3))
    W[1, 0], W[1, 2], W[2, 1] = 1.0, 2.0, 0.5
    W0 = np.array([[1.5], [0.0], [0.0]])
    top = Topology(W, W0, np.zeros(3, dtype=int), ("F0", "F1", "F2"), ("G",))
    dyn = uav(0.0, 0.0)
    f = Formation([from_positions(f"F{q}", dyn, polygon_positions(dyn, q, 3, 2.0, 0.3, 0.0)) for q in range(3)])
    K = np.array([[-1.0, 0.0, -2.0, 0.0], [0.0, -1.0, 0.0, -2.0]])
    return top, dyn, f, K


def test_stale_neighbour_is_dropped_and_reported():
    top, dyn, f, K = _ring()
    ctrls = controllers_for(dyn, top, f, K, stale_after=0.5)
    rng = np.random.default_rng(0)
    x, x0, t = rng.normal(size=(3, 4)), rng.normal(size=(1, 4)), 10.0
    fol = {i: c.shared(t, x[i]) for i, c in enumerate(ctrls)}
    fol[2] = Shared(fol[2].z, t - 0.8)                              # F2's message is 0.8 s old
    lead = {0: Shared(x0[0], t)}
    o = ctrls[1].control(t, x[1], fol, lead)
    z = x - f.h(t)
    np.testing.assert_allclose(o.delta, 1.0 * (z[1] - z[0]), atol=1e-14)     # F2 term dropped, weights unchanged
    assert o.stale == ("F2",) and not o.leader_stale
    np.testing.assert_allclose(o.u, K @ o.delta + o.r, atol=1e-14)
    # a fresh-enough message (0.4 s old) is used
    fol[2] = Shared(fol[2].z, t - 0.4)
    o2 = ctrls[1].control(t, x[1], fol, lead)
    np.testing.assert_allclose(o2.delta, (z[1] - z[0]) + 2.0 * (z[1] - z[2]), atol=1e-14)
    assert o2.stale == ()
    # a missing message counts as stale
    o3 = ctrls[1].control(t, x[1], {0: fol[0]}, lead)
    assert o3.stale == ("F2",)
    np.testing.assert_allclose(o3.delta, o.delta, atol=0)


def test_stale_leader_sets_leader_stale():
    top, dyn, f, K = _ring()
    ctrls = controllers_for(dyn, top, f, K, stale_after=1.0)
    x, x0, t = np.ones((3, 4)), np.zeros((1, 4)), 5.0
    fol = {i: c.shared(t, x[i]) for i, c in enumerate(ctrls)}
    o = ctrls[0].control(t, x[0], fol, {0: Shared(x0[0], t - 2.0)})
    assert o.leader_stale and o.stale == ("leader 0",)
    np.testing.assert_allclose(o.delta, 0.0)                         # F0 hears only its leader
    o_none = ctrls[0].control(t, x[0], fol, {})
    assert o_none.leader_stale
    fresh = ctrls[0].control(t, x[0], fol, {0: Shared(x0[0], t)})
    assert not fresh.leader_stale
    np.testing.assert_allclose(fresh.delta, 1.5 * (x[0] - f.h(t)[0] - x0[0]), atol=1e-14)
    # followers not pinned never report a stale leader
    assert not ctrls[1].control(t, x[1], fol, {}).leader_stale


def test_controller_knows_only_its_row():
    top, dyn, f, K = _ring()
    ctrls = controllers_for(dyn, top, f, K)
    assert ctrls[1].weights == {0: 1.0, 2: 2.0} and ctrls[1].pins == {}
    assert ctrls[0].weights == {} and ctrls[0].pins == {0: 1.5}
    assert ctrls[2].formation is f.agents[2]
    # unknown keys are ignored
    t, x = 1.0, np.zeros((3, 4))
    fol = {i: c.shared(t, x[i]) for i, c in enumerate(ctrls)}
    a = ctrls[2].control(t, x[2], fol, {0: Shared(np.zeros(4), t)})
    b = ctrls[2].control(t, x[2], {**fol, 99: Shared(np.ones(4) * 1e6, t)}, {0: Shared(np.zeros(4), t), 5: Shared(np.ones(4), t)})
    np.testing.assert_array_equal(a.u, b.u)


def test_a_stale_inter_group_neighbour_drops_its_whole_zero_sum_set():
    """Assumption 6 when data goes stale: F4 hears F1 (+1) and F2 (-1) of group G1. F1 stale: dropping
    F1 alone would leave +... -1 from F2: a non-zero row sum that pulls F4 towards G1's leader. The
    whole set from G1 is dropped instead, so F4's input is exactly what it would be without G1."""
    from pathlib import Path
    from gcs.mission.loader import load_mission
    from gcs.preflight.check import run_check
    ms = load_mission(Path(__file__).resolve().parents[1] / "missions" / "demo-uav.yaml")
    K = run_check(ms).design.K
    ctrl = controllers_for(ms.dyn, ms.top, ms.formation, K, stale_after=1.0)
    i4 = ms.top.follower_names.index("F4")
    c = ctrl[i4]
    rng = np.random.default_rng(0)
    t = 5.0
    z = {j: Shared(rng.normal(0, 2, 4), t) for j in range(ms.top.M)}
    lead = {k: Shared(ms.x0_leaders[k], t) for k in range(ms.top.N)}
    x = ms.x_init[i4] + rng.normal(0, 0.5, 4)
    i1 = ms.top.follower_names.index("F1")
    stale = dict(z)
    stale[i1] = Shared(z[i1].z, t - 5.0)                    # F1's data is 5 s old
    out = c.control(t, x, stale, lead)
    g1 = int(ms.top.group_of[i1])
    assert out.dropped_groups == (g1,) and "F1" in out.stale
    # the same as a controller that never had the G1 links
    own = {j: w for j, w in c.weights.items() if ms.top.group_of[j] == ms.top.group_of[i4]}
    ref = AgentController(i4, "F4", ms.dyn, K, c.formation, own, c.pins, stale_after=1.0)
    np.testing.assert_allclose(out.u, ref.control(t, x, z, lead).u, atol=1e-12)
    # an own-group neighbour going stale is dropped alone
    i5 = ms.top.follower_names.index("F6")
    stale2 = dict(z)
    stale2[i5] = Shared(z[i5].z, t - 5.0)
    out2 = c.control(t, x, stale2, lead)
    assert out2.dropped_groups == () and "F6" in out2.stale
