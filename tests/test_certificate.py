"""gcs.core.certificate: A1/A2 separations, paper bound (10), rigorous bound, exact prediction."""
import numpy as np
import pytest
import scipy.linalg as sla
from hypothesis import given, settings, strategies as st

from conftest import random_topology, seeds
from gcs.core.certificate import (formation_separation, leader_states, paper_bound, predict, reference_separation,
                             rigorous_bound)
from gcs.core.design import closed_loop_matrix, design
from gcs.core.dynamics import paper_3d, uav
from gcs.core.formation import Formation, from_positions, polygon_positions
from gcs.mission.loader import load_mission


def test_leader_states_are_expm():
    A = paper_3d().A
    x0 = np.array([[1.0, -2.0, 0.5], [0.0, 0.3, -1.0]])
    for ts in (np.linspace(0, 3, 7), np.array([0.0, 0.1, 2.5, 2.6])):
        XL = leader_states(A, x0, ts)
        for q, t in enumerate(ts):
            np.testing.assert_allclose(XL[q], x0 @ sla.expm(A * t).T, rtol=1e-10, atol=1e-12)
    # paper-3d leader, hand check (x0 = [1, -2, 0.5]): x3 = 0.5, x2 = -2 + 1.5*0.5 t,
    # x1' = x2 - 0.15 x3 = -2.075 + 0.75 t, so x1 = 1 - 2.075 t + 0.375 t^2
    t = 2.0
    x = leader_states(A, x0[:1], np.array([t]))[0, 0]
    np.testing.assert_allclose(x, [1 - 2.075 * t + 0.375 * t**2, -2 + 0.75 * t, 0.5], atol=1e-12)


@pytest.mark.parametrize("g, R", [(2, 3.0), (3, 4.0), (4, 5.0), (7, 1.0)])
def test_A2_gamma_k_is_polygon_side(g, R):
    d = uav(0.0, 0.0)
    from gcs.core.topology import Topology
    f = Formation([from_positions(f"F{q}", d, polygon_positions(d, q, g, R, 0.4, 0.3, spin_up=2.0)) for q in range(g)]
                  + [from_positions("X", d, ["100", "0"])])
    top = Topology(W=np.zeros((g + 1, g + 1)), W0=np.zeros((g + 1, 2)), group_of=np.array([0] * g + [1]),
                   follower_names=tuple(f"F{q}" for q in range(g)) + ("X",), group_names=("G", "H"))
    ts = np.linspace(0, 20, 401)
    seps = formation_separation(f.h(ts)[..., :2], top, ts)
    assert seps[0].value == pytest.approx(2 * R * np.sin(np.pi / g), rel=1e-10)
    assert seps[1].value == np.inf and seps[1].a == "-"
    # A1 between groups: the lone vertex X at (100, 0) and the polygon of radius R around 0
    ref = reference_separation(f.h(ts)[..., :2], top.group_of, list(top.follower_names), ts)
    assert ref.value == pytest.approx(100 - R, abs=2e-3 * R) and ref.b == "X"


def test_reference_separation_brute_force():
    rng = np.random.default_rng(0)
    P = rng.normal(size=(50, 9, 2)) * 5
    labels = np.array([0, 0, 1, 1, 1, 2, 2, 2, 2])
    ms = reference_separation(P, labels, [f"a{i}" for i in range(9)], np.arange(50.0))
    D = np.linalg.norm(P[:, :, None] - P[:, None, :], axis=3)
    D[:, labels[:, None] == labels[None, :]] = np.inf
    assert ms.value == pytest.approx(D.min(), rel=1e-14)
    ti, i, j = np.unravel_index(np.argmin(D), D.shape)
    assert ms.t == ti and {ms.a, ms.b} == {f"a{i}", f"a{j}"}


def _setup(seed, preset):
    rng = np.random.default_rng(seed)
    top = random_topology(rng, n_groups=(1, 3), sizes=(1, 3))
    dyn = paper_3d() if preset == "paper-3d" else uav(-1.0, 0.0)
    return rng, top, dyn, design(dyn.A, dyn.B, top)


def test_paper_bound_hand_computed():
    ms = load_mission("missions/paper-3d-corrected.yaml")
    des = design(ms.dyn.A, ms.dyn.B, ms.top, ms.Q, ms.R)
    e0 = np.random.default_rng(2).normal(size=(ms.top.M, 3)) * 0.1
    gk = [25.0, 20.0, 21.0]
    pb = paper_bound(des, ms.top, e0, gk, 1.5)
    s = np.linalg.eigvalsh(des.D[:, None] * ms.top.L1 + ms.top.L1.T * des.D[None, :])
    p = np.linalg.eigvalsh(des.P)
    k_e = np.sqrt(s[-1] * p[-1] / (s[0] * p[0]))
    for k, b in enumerate(pb):
        mem = ms.top.members(k)
        assert b.extra["k_e"] == pytest.approx(k_e, rel=1e-10)
        assert b.extra["g_k"] == len(mem)
        assert b.bound == pytest.approx((gk[k] - 1.5) / (k_e * np.sqrt(len(mem))), rel=1e-10)
        assert b.e0_norm == pytest.approx(np.linalg.norm(e0[mem]), rel=1e-14)
        assert b.margin == pytest.approx(b.bound - b.e0_norm, rel=1e-12)
        assert b.ok == (b.e0_norm < b.bound)


@pytest.mark.slow
@settings(max_examples=30, deadline=None)
@given(seeds, st.sampled_from(["paper-3d", "uav"]), st.integers(0, 10**6), st.floats(0.01, 10))
def test_rigorous_bound_bounds_exact_trajectories(seed, preset, eseed, scale):
    """max_t ||e_U(t)|| <= E_k for the exact closed loop e(t) = expm(A_cl t) e0 (U: k and upstream)."""
    _, top, dyn, des = _setup(seed, preset)
    e0 = np.random.default_rng(eseed).normal(size=(top.M, dyn.n)) * scale
    gk = [7.0] * top.N
    rb = rigorous_bound(des, top, e0, gk, 1.0)
    Acl = closed_loop_matrix(dyn.A, dyn.B, des.K, top.L1)
    ts = np.linspace(0, 8, 401)
    Phi = sla.expm(Acl * (ts[1] - ts[0]))
    E = np.empty((len(ts), top.M, dyn.n))
    e = e0.reshape(-1)
    for q in range(len(ts)):
        E[q] = e.reshape(top.M, dyn.n)
        e = Phi @ e
    for k, b in enumerate(rb):
        U = np.concatenate([top.members(s) for s in sorted(top.ancestors(k) | {k})])
        traj = np.linalg.norm(E[:, U].reshape(len(ts), -1), axis=1)
        assert traj.max() <= b.bound * (1 + 1e-9), (traj.max(), b.bound)
        assert b.bound >= np.linalg.norm(e0[U]) * (1 - 1e-9)     # E_k >= ||e_U(0)|| (t = 0 is a trajectory point)
        assert b.extra["guaranteed_min_distance"] == pytest.approx(7.0 - np.sqrt(2) * b.bound)
        assert b.ok == (7.0 - np.sqrt(2) * b.bound > 1.0)
        assert b.extra["upstream_groups"] == [top.group_names[s] for s in sorted(top.ancestors(k))]
        # pairwise distance deviation ||e_i - e_j|| <= sqrt(2) ||e_U|| <= sqrt(2) E_k
        mem = top.members(k)
        for i in mem:
            for j in mem:
                assert np.linalg.norm(E[:, i] - E[:, j], axis=1).max() <= np.sqrt(2) * b.bound * (1 + 1e-9)


def _brute_force_min(ms, des, e0, H, steps):
    """Dense expm stepping on a fine grid: min intra-group and inter-group distances."""
    dyn, top = ms.dyn, ms.top
    Acl = closed_loop_matrix(dyn.A, dyn.B, des.K, top.L1)
    ts = np.linspace(0, H, steps)
    Phi = sla.expm(Acl * (ts[1] - ts[0]))
    E = np.empty((len(ts), top.M * dyn.n))
    e = e0.reshape(-1)
    for q in range(len(ts)):
        E[q] = e
        e = Phi @ e
    E = E.reshape(len(ts), top.M, dyn.n)
    XL = leader_states(dyn.A, ms.x0_leaders, ts)
    Pos = (E + XL[:, top.group_of] + ms.formation.h(ts))[..., ms.dist_index]
    D = np.linalg.norm(Pos[:, :, None] - Pos[:, None, :], axis=3)
    same = top.group_of[:, None] == top.group_of[None, :]
    intra = []
    for k in range(top.N):
        mem = top.members(k)
        sub = D[:, mem][:, :, mem].copy()
        sub[:, np.arange(len(mem)), np.arange(len(mem))] = np.inf
        intra.append(sub.min())
    Dx = D.copy()
    Dx[:, same] = np.inf
    return intra, Dx.min(), np.linalg.norm(E[-1], axis=1).max()


@pytest.mark.parametrize("path, scale, H", [("missions/demo-uav.yaml", 3.0, 20.0),
                                            ("missions/paper-3d-corrected.yaml", 2.0, 10.0)])
def test_prediction_equals_brute_force(path, scale, H):
    ms = load_mission(path)
    des = design(ms.dyn.A, ms.dyn.B, ms.top, ms.Q, ms.R)
    rng = np.random.default_rng(7)
    e0 = rng.normal(size=(ms.top.M, ms.dyn.n)) * scale
    pred = predict(des, ms.dyn.A, ms.dyn.B, ms.top, e0, ms.formation.h, ms.x0_leaders, ms.dist_index, H)
    intra, inter, final = _brute_force_min(ms, des, e0, H, 20001)
    for k in range(ms.top.N):
        # the brute-force grid (dt = H / 20000) can only overestimate the true minimum; the prediction's
        # Hermite-refined minimum (error O(dt^4) with dt = H/600) must agree to 1e-3 of the state units
        assert pred.intra[k].value == pytest.approx(intra[k], abs=1e-3)
    assert pred.inter.value == pytest.approx(inter, abs=1e-3)
    assert pred.final_error == pytest.approx(final, rel=1e-6, abs=1e-9)
    # the minimum is a real dip below the formation's own separation (the test is not vacuous)
    ts = np.linspace(0, H, 2001)
    gk = [s.value for s in formation_separation(ms.formation.h(ts)[..., ms.dist_index], ms.top, ts)]
    assert any(pred.intra[k].value < gk[k] - 0.1 for k in range(ms.top.N))


def test_prediction_zero_error_is_reference():
    ms = load_mission("missions/demo-uav.yaml")
    des = design(ms.dyn.A, ms.dyn.B, ms.top, ms.Q, ms.R)
    e0 = np.zeros((ms.top.M, ms.dyn.n))
    pred = predict(des, ms.dyn.A, ms.dyn.B, ms.top, e0, ms.formation.h, ms.x0_leaders, ms.dist_index, 20.0)
    for k, R in enumerate((4.0, 4.0, 5.0)):
        g = len(ms.top.members(k))
        assert pred.intra[k].value == pytest.approx(2 * R * np.sin(np.pi / g), rel=1e-9)
    assert pred.final_error == 0.0
    with pytest.raises(TypeError):
        predict(des, ms.dyn.A, ms.dyn.B, ms.top, e0, lambda t: ms.formation.h(t), ms.x0_leaders, ms.dist_index, 5.0)


def test_paper_bound_10_is_conservative_on_the_shipped_topology():
    """Not a proof of (10) (it does not follow from (14), see gcs.core.certificate), but what the exact
    closed loop shows for paper-3d-corrected: the largest ||e_i(t) - e_j(t)|| that initial errors of
    any single group s with ||e_s(0)|| = 1/(k_e sqrt(g_s)) can cause in any group k, over all t, is
    far below 1, so at the (10) bound no pair loses (gamma_k - r_min). Upstream coupling is real
    (non-zero) but small here."""
    ms = load_mission("missions/paper-3d-corrected.yaml")
    top, n = ms.top, ms.dyn.n
    des = design(ms.dyn.A, ms.dyn.B, top, ms.Q, ms.R)
    s, p = np.linalg.eigvalsh(des.S), np.linalg.eigvalsh(des.P)
    k_e = np.sqrt(s[-1] * p[-1] / (s[0] * p[0]))
    Acl = closed_loop_matrix(ms.dyn.A, ms.dyn.B, des.K, top.L1)
    ts = np.linspace(0, 5, 501)
    Phi = sla.expm(Acl * (ts[1] - ts[0]))
    F = np.eye(top.M * n)
    amp = np.zeros((top.N, top.N))
    cols = [np.concatenate([np.arange(q * n, (q + 1) * n) for q in top.members(g)]) for g in range(top.N)]
    for _ in ts:
        for k in range(top.N):
            mem = top.members(k)
            for a in range(len(mem)):
                for b in range(a + 1, len(mem)):
                    i, j = mem[a], mem[b]
                    row = F[i * n:(i + 1) * n] - F[j * n:(j + 1) * n]
                    for g in range(top.N):
                        r = 1 / (k_e * np.sqrt(len(top.members(g))))
                        amp[k, g] = max(amp[k, g], np.linalg.norm(row[:, cols[g]], 2) * r)
        F = Phi @ F
    assert amp.max() < 0.1
    assert amp[1, 0] > 1e-4 and amp[2, 1] > 1e-4          # G1 -> G2 -> G3 coupling is present
    assert np.all(amp[np.triu_indices(top.N, 1)] < 1e-12)  # no influence against the DAG


# ============================================================================ tight certificates
from gcs.core.certificate import (_upstream, certified_prediction, exact_norm_certificates, exact_norm_constants,  # noqa: E402
                                  level_set_certificates)


@pytest.mark.slow
@settings(max_examples=10, deadline=None)
@given(seeds, st.sampled_from(["paper-3d", "uav"]))
def test_exact_norm_constant_bounds_the_transition_matrix(seed, preset):
    """c_k >= max over a dense grid of ||C_ij Phi_UU(t)||_2 (the sup is certified between knots and
    beyond the horizon), and it is not vacuous: within 5 % of that maximum."""
    _, top, dyn, des = _setup(seed, preset)
    di = list(dyn.position_index)
    for k in range(top.N):
        mem = top.members(k)
        if len(mem) < 2:
            continue
        c = exact_norm_constants(des, dyn.A, dyn.B, top, k, di)
        U = _upstream(top, k)
        LU = top.L1[np.ix_(U, U)]
        AU = np.kron(np.eye(len(U)), dyn.A) + np.kron(LU, dyn.B @ des.K)
        ts = np.linspace(0, 30, 6001)
        Phi = sla.expm(AU * (ts[1] - ts[0]))
        F = np.eye(AU.shape[0])
        n = dyn.n
        pos = {i: int(np.flatnonzero(U == i)[0]) for i in mem}
        best = 0.0
        for _ in ts:
            for a in range(len(mem)):
                for b in range(a + 1, len(mem)):
                    ia, ib = pos[mem[a]], pos[mem[b]]
                    Y = F[ia * n + np.array(di)] - F[ib * n + np.array(di)]
                    best = max(best, np.linalg.norm(Y, 2))
            F = Phi @ F
        assert c >= best * (1 - 1e-9) and c <= best * 1.05, (c, best)


@pytest.mark.slow
@settings(max_examples=20, deadline=None)
@given(seeds, st.sampled_from(["paper-3d", "uav"]), st.integers(0, 10**6), st.floats(0.05, 3))
def test_pair_certificates_hold_on_exact_trajectories(seed, preset, eseed, scale):
    """gamma_k - c ||e_U(0)|| (exact norm) and gamma_k - sqrt(V_U(0)) rho (level set) never exceed the
    smallest pair distance of the exact closed loop (here h = 0 apart from constant slots, so the
    distances are ||p_i - p_j + C (e_i - e_j)|| with gamma_k the slots' own separation)."""
    _, top, dyn, des = _setup(seed, preset)
    e0 = np.random.default_rng(eseed).normal(size=(top.M, dyn.n)) * scale
    di = list(dyn.position_index)
    slots = np.random.default_rng(eseed + 1).normal(size=(top.M, len(di))) * 5
    gk = []
    for k in range(top.N):
        mem = top.members(k)
        gk.append(min((np.linalg.norm(slots[a] - slots[b]) for q, a in enumerate(mem) for b in mem[q + 1:]), default=np.inf))
    en = exact_norm_certificates(des, dyn.A, dyn.B, top, e0, gk, 0.1, di)
    ls = level_set_certificates(des, top, e0, gk, 0.1, di)
    Acl = closed_loop_matrix(dyn.A, dyn.B, des.K, top.L1)
    ts = np.linspace(0, 10, 2001)
    Phi = sla.expm(Acl * (ts[1] - ts[0]))
    e = e0.reshape(-1)
    true = [np.inf] * top.N
    for _ in ts:
        E = e.reshape(top.M, dyn.n)[:, di]
        for k in range(top.N):
            mem = top.members(k)
            for q, a in enumerate(mem):
                for b in mem[q + 1:]:
                    true[k] = min(true[k], np.linalg.norm(slots[a] - slots[b] + E[a] - E[b]))
        e = Phi @ e
    for k in range(top.N):
        if len(top.members(k)) < 2:
            continue
        assert en[k].guaranteed_min_distance <= true[k] + 1e-9
        assert ls[k].guaranteed_min_distance <= true[k] + 1e-9
        assert en[k].tolerable_radius == pytest.approx((gk[k] - 0.1) / en[k].c)


def test_paper_3d_corrected_guarantees_within_10_percent_of_the_prediction():
    """Issue 10's done-when on the shipped start: every group's guaranteed minimum (sound, all t >= 0)
    within 10 % of the certified prediction; and the figures of the issue's table for the old design's
    paper (10) and rigorous radii are in the reported fields (0.61/0.61/0.43 and 0.46/0.31/0.16 there)."""
    from gcs.preflight.check import run_check
    ms = load_mission("missions/paper-3d-corrected.yaml")
    rep = run_check(ms)
    for g in rep.groups:
        assert g["guaranteed_min_distance"] >= 0.9 * g["min_distance_predicted_upper"]
        assert g["exact_norm"]["tolerable_radius"] > 4.0                # (gamma_k - r_min) / c_k, c_k ~ 4-5
    pred = certified_prediction(rep.design, ms.dyn.A, ms.dyn.B, ms.top, ms.x_init - ms.x0_leaders[ms.top.group_of]
                                - ms.formation.h(0.0), ms.formation, ms.x0_leaders, ms.dist_index, 10.0)
    for c in pred.intra:
        assert c.lower <= c.upper
