"""gcs.mission.loader: YAML -> Mission, strict validation, one-line MissionError naming the field."""
import copy

import numpy as np
import pytest
import yaml
from hypothesis import given, settings, strategies as st

from gcs.mission.loader import MissionError, load_mission, mission_from_dict

BASE = {
    "name": "t",
    "dynamics": {"preset": "uav", "beta1": 0.0, "beta2": 0.0, "axes": ["north", "east"]},
    "r_min": 1.0,
    "horizon": 10,
    "groups": [
        {"name": "G1", "leader": {"name": "L1", "x0": [0, 0, 0, 0]},
         "formation": {"shape": "polygon", "radius": 3.0, "rate": 0.2},
         "followers": [{"name": "F1", "x0": [3, 0, 0, 0]}, {"name": "F2", "x0": [-3, 0, 0, 0]}]},
        {"name": "G2", "leader": {"name": "L2", "x0": [0, 30, 0, 0]},
         "followers": [{"name": "F3", "position": ["2*cos(t)", "30 + 2*sin(t)"], "x0": [2, 30, 0, 2]},
                       {"name": "F4", "position": ["-2*cos(t)", "30 - 2*sin(t)"], "x0": [-2, 30, 0, -2]}]},
    ],
    "topology": {
        "edges": [{"from": "F1", "to": "F2"}, ["F3", "F4", 2.0], {"from": "F1", "to": "F3", "weight": 1.0},
                  {"from": "F2", "to": "F3", "weight": -1.0}],
        "pins": [{"leader": "L1", "follower": "F1"}, ["L2", "F3", 1.5]],
    },
}


def base():
    return copy.deepcopy(BASE)


def err(data, path="m.yaml"):
    with pytest.raises(MissionError) as ei:
        mission_from_dict(data, path)
    e = ei.value
    s = str(e)
    assert "\n" not in s and s.startswith(path + ": ")
    return e


def test_valid_mission_arrays():
    ms = mission_from_dict(base(), "m.yaml")
    assert ms.top.M == 4 and ms.top.N == 2 and ms.dyn.n == 4 and ms.dyn.m == 2
    assert ms.top.follower_names == ("F1", "F2", "F3", "F4") and ms.leader_names == ("L1", "L2")
    np.testing.assert_array_equal(ms.top.group_of, [0, 0, 1, 1])
    W = np.zeros((4, 4))
    W[1, 0], W[3, 2], W[2, 0], W[2, 1] = 1.0, 2.0, 1.0, -1.0
    np.testing.assert_array_equal(ms.top.W, W)
    np.testing.assert_array_equal(ms.top.W0, [[1, 0], [0, 0], [0, 1.5], [0, 0]])
    np.testing.assert_array_equal(ms.x0_leaders, [[0, 0, 0, 0], [0, 30, 0, 0]])
    np.testing.assert_array_equal(ms.x_init[2], [2, 30, 0, 2])
    np.testing.assert_array_equal(ms.Q, np.eye(4))
    np.testing.assert_array_equal(ms.R, np.eye(2))
    assert ms.dist_index == [0, 1] and not ms.full_state_distance
    # polygon of 2 around 0 with radius 3, completed velocities
    np.testing.assert_allclose(ms.formation.h(0.0)[:2], [[3, 0, 0, 0.6], [-3, 0, 0, -0.6]], atol=1e-12)
    np.testing.assert_allclose(ms.formation.h(0.0)[2], [2, 30, 0, 2], atol=1e-12)
    assert [v.sysid for v in ms.vehicles] == [1, 2, 3, 4] and all(v.role == "follower" for v in ms.vehicles)
    assert any("polygon" in n for n in ms.notes) and any("given positions" in n for n in ms.notes)


def test_shipped_missions_load():
    for p, M, N in (("missions/paper-3d.yaml", 10, 3), ("missions/paper-3d-corrected.yaml", 10, 3),
                    ("missions/paper-uav.yaml", 10, 3), ("missions/demo-uav.yaml", 10, 3)):
        ms = load_mission(p)
        assert (ms.top.M, ms.top.N) == (M, N) and np.all(np.isfinite(ms.x_init))
    ms = load_mission("missions/paper-3d.yaml")
    assert ms.full_state_distance and ms.dist_index == [0, 1, 2]
    # initial.random: x_i(0) = [5w, w, 5w], w ~ U(-0.5, 0.5)
    assert np.all(np.abs(ms.x_init) <= np.array([2.5, 0.5, 2.5]))
    assert np.all(np.abs(ms.x0_leaders) <= 0.5)
    demo = load_mission("missions/demo-uav.yaml")
    assert {v.sysid for v in demo.vehicles if v.role == "leader"} == {11, 12, 13}
    assert len({v.sysid for v in demo.vehicles}) == 13


def test_missing_field():
    d = base()
    del d["r_min"]
    e = err(d)
    assert e.field_path == "r_min" and "required field is missing" in str(e)
    d = base()
    del d["groups"][1]["leader"]["x0"]
    assert err(d).field_path == "groups[1].leader.x0"


def test_unknown_field_typo():
    d = base()
    d["horizn"] = 3
    e = err(d)
    assert e.field_path == "horizn" and "unknown field" in str(e)
    d = base()
    d["groups"][0]["followers"][1]["postion"] = ["0", "0"]
    e = err(d)
    assert e.field_path == "groups[0].followers[1].postion" and "unknown field" in str(e)
    d = base()
    d["topology"]["edges"][0]["wieght"] = 2
    assert "topology.edges[0]" in err(d).field_path


def test_wrong_matrix_shape():
    d = base()
    d["design"] = {"R": [[1, 0, 0], [0, 1, 0]]}
    e = err(d)
    assert e.field_path == "design.R" and "2x2" in str(e)
    d = base()
    d["design"] = {"Q": [1, 2, 3]}
    assert err(d).field_path == "design.Q"
    d = base()
    d["design"] = {"Q": [[1, 2, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}
    assert "symmetric positive definite" in str(err(d))
    d = base()
    d["dynamics"] = {"preset": "explicit", "A": [[0, 1, 0], [0, 0, 1]], "B": [[0], [1]], "positions": [0]}
    assert err(d).field_path == "dynamics.A"
    d["dynamics"] = {"preset": "explicit", "A": [[0, 1], [0, 0]], "B": [[0], [1], [0]], "positions": [0]}
    assert err(d).field_path == "dynamics.B"
    d = base()
    d["groups"][0]["leader"]["x0"] = [0, 0, 0]
    e = err(d)
    assert e.field_path == "groups[0].leader.x0" and "expected 4 numbers" in str(e)
    d = base()
    d["groups"][0]["followers"][0]["x0"] = [0, 0]
    assert err(d).field_path == "groups[0].followers[0].x0"


@pytest.mark.parametrize("formula", ["__import__('os')", "os.system('x')", "().__class__", "t**1000", "x + 1",
                                     "sin(t", "lambda: 0", "'str'"])
def test_bad_formula(formula):
    d = base()
    d["groups"][1]["followers"][1]["position"] = ["0", formula]
    e = err(d)
    assert e.field_path == "groups[1].followers[1].position[1]"
    d = base()
    d["groups"][1]["followers"][0] = {"name": "F3", "h": ["0", "0", formula, "0"], "x0": [0, 0, 0, 0]}
    assert err(d).field_path == "groups[1].followers[0].h[2]"


def test_unknown_agent_in_edge_and_pin():
    d = base()
    d["topology"]["edges"][1] = ["F3", "F9", 1.0]
    e = err(d)
    assert e.field_path == "topology.edges[1].to" and "unknown follower 'F9'" in str(e)
    d = base()
    d["topology"]["edges"][0] = {"from": "L1", "to": "F2"}
    e = err(d)
    assert e.field_path == "topology.edges[0].from" and "pins" in str(e)
    d = base()
    d["topology"]["pins"][0] = {"leader": "L7", "follower": "F1"}
    assert err(d).field_path == "topology.pins[0].leader"
    d = base()
    d["topology"]["edges"].append({"from": "F2", "to": "F2"})
    assert "self-loop" in str(err(d))
    d = base()
    d["topology"]["edges"].append({"from": "F1", "to": "F2", "weight": 3})
    assert "duplicate edge" in str(err(d))


def test_duplicate_names():
    d = base()
    d["groups"][1]["followers"][0]["name"] = "F1"
    e = err(d)
    assert e.field_path == "groups[1].followers[0].name" and "'F1' is used twice (also at groups[0].followers[0].name)" in str(e)
    d = base()
    d["groups"][1]["leader"]["name"] = "F2"
    assert "'F2' is used twice" in str(err(d))


def test_duplicate_sysid():
    d = base()
    d["groups"][0]["followers"][0]["vehicle"] = {"sysid": 7}
    d["groups"][1]["followers"][1]["vehicle"] = {"sysid": 7}
    e = err(d)
    assert e.field_path == "groups[1].followers[1].vehicle.sysid" and "already used by F1" in str(e)
    d = base()
    d["groups"][0]["followers"][0]["vehicle"] = {"sysid": 300}
    assert err(d).field_path == "groups[0].followers[0].vehicle.sysid"
    # automatic ids skip the explicit ones
    d = base()
    d["groups"][0]["followers"][1]["vehicle"] = {"sysid": 1}
    ms = mission_from_dict(d)
    assert sorted(v.sysid for v in ms.vehicles) == [1, 2, 3, 4]


def test_a_sysid_repeats_only_on_different_urls():
    """System ids are per MAVLink network (<= 255 each): two fleets may both have a sysid 7, each
    vehicle naming its own url; the same url, or no url (its default is derived from the sysid), is refused."""
    d = base()
    d["groups"][0]["followers"][0]["vehicle"] = {"sysid": 7, "url": "udpout:127.0.0.1:14001"}
    d["groups"][1]["followers"][1]["vehicle"] = {"sysid": 7, "url": "udpout:127.0.0.1:14002"}
    ms = mission_from_dict(d)
    assert sorted((v.sysid, v.url) for v in ms.vehicles if v.sysid == 7) == [
        (7, "udpout:127.0.0.1:14001"), (7, "udpout:127.0.0.1:14002")]
    d["groups"][1]["followers"][1]["vehicle"]["url"] = "udpout:127.0.0.1:14001"
    e = err(d)
    assert e.field_path == "groups[1].followers[1].vehicle.sysid" and "already used by F1 on the same url" in str(e)
    d["groups"][1]["followers"][1]["vehicle"] = {"sysid": 7}                 # no url: refused as before
    assert "already used by F1" in str(err(d))
    d["groups"][0]["followers"][0]["vehicle"] = {"sysid": 7}
    d["groups"][1]["followers"][1]["vehicle"] = {"sysid": 7, "url": "udpout:127.0.0.1:14002"}
    assert err(d).field_path == "groups[1].followers[1].vehicle.sysid"


def test_missing_x0():
    d = base()
    del d["groups"][0]["followers"][1]["x0"]
    e = err(d)
    assert e.field_path == "groups[0].followers[1].x0" and "initial state missing" in str(e)
    d["initial"] = {"random": {"seed": 3, "follower_scale": [1, 1, 0, 0]}}
    ms = mission_from_dict(d)
    assert abs(ms.x_init[1, 0]) <= 0.5 and ms.x_init[1, 2] == 0 and ms.x_init[0, 0] == 3
    d["initial"] = {"random": {"seed": 3, "follower_scale": [1, 1]}}
    assert err(d).field_path == "initial.random.follower_scale"


def test_no_formation_and_two_formations():
    d = base()
    del d["groups"][0]["formation"]
    assert "no formation" in str(err(d))
    d = base()
    d["groups"][1]["followers"][0]["flat_output"] = ["0", "0"]
    assert "only one of" in str(err(d))


def test_non_flat_positions_for_paper_3d():
    d = {"name": "p", "dynamics": {"preset": "paper-3d"}, "r_min": 1.0, "distance": "full_state",
         "groups": [{"name": "G", "leader": {"name": "L", "x0": [0, 0, 0]},
                     "followers": [{"name": "F", "position": ["sin(t)", "cos(t)", "0"], "x0": [0, 0, 0]}]}],
         "topology": {"pins": [["L", "F"]]}}
    e = err(d)
    assert e.field_path == "groups[0].followers[0]"
    assert "flat_output" in str(e) and "C =" in str(e)
    d["groups"][0]["followers"][0] = {"name": "F", "flat_output": ["sin(t)"], "x0": [0, 0, 0]}
    ms = mission_from_dict(d)
    np.testing.assert_allclose(ms.formation.h(0.0)[0] @ [1, 0.1, 0], 0, atol=1e-14)
    d["dynamics"]["beta1"] = 1.0
    assert err(d).field_path == "dynamics.beta1"


def test_file_level_errors(tmp_path):
    with pytest.raises(MissionError, match="file not found"):
        load_mission(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\ngroups: {\n")
    with pytest.raises(MissionError) as ei:
        load_mission(bad)
    assert "not valid YAML at line" in str(ei.value) and "\n" not in str(ei.value)
    for text in ("- a\n- b\n", "just a string\n", "", "42\n"):
        bad.write_text(text)
        with pytest.raises(MissionError, match="expected a mapping"):
            load_mission(bad)
    bad.write_bytes(b"\xff\xfe\x00bad")
    with pytest.raises(MissionError, match="cannot read"):
        load_mission(bad)
    # yaml tags are not constructed (safe_load)
    bad.write_text("name: !!python/object/apply:os.system ['echo hi']\n")
    with pytest.raises(MissionError):
        load_mission(bad)
    good = tmp_path / "good.yaml"
    good.write_text(yaml.safe_dump(base()))
    assert load_mission(good).name == "t"


def test_bad_values():
    for mut, fld in ((lambda d: d.update(r_min=-1), "r_min"), (lambda d: d.update(horizon=0), "horizon"),
                     (lambda d: d["dynamics"].update(preset="quad"), "dynamics.preset"),
                     (lambda d: d["dynamics"].pop("beta2"), "dynamics.beta2"),
                     (lambda d: d["dynamics"].update(axes=["north", "north"]), "dynamics.axes"),
                     (lambda d: d["groups"][0]["formation"].update(radius=-2), "groups[0].formation.radius"),
                     (lambda d: d["groups"][0]["formation"].update(plane=[0, 0]), "groups[0].formation.plane"),
                     (lambda d: d["topology"]["edges"][0].update(weight=0), "topology.edges[0].weight"),
                     (lambda d: d.update(groups=[]), "groups")):
        d = base()
        mut(d)
        assert err(d).field_path == fld


@settings(max_examples=30, deadline=None)
@given(st.data())
def test_random_mutations_give_one_line_errors_or_missions(data):
    """Random junk in random fields: either a Mission or a one-line MissionError, never another exception."""
    d = base()
    junk = data.draw(st.one_of(st.none(), st.integers(-5, 5), st.floats(allow_nan=True), st.text(max_size=8),
                               st.lists(st.integers(0, 3), max_size=3), st.dictionaries(st.text(max_size=3), st.integers(), max_size=2)))
    target = data.draw(st.sampled_from([("r_min",), ("name",), ("dynamics", "beta1"), ("groups", 0, "name"),
                                        ("groups", 0, "followers", 0, "x0"), ("groups", 1, "followers", 0, "position"),
                                        ("topology", "edges", 1), ("topology", "pins"), ("design",), ("groups", 0, "formation")]))
    obj = d
    for key in target[:-1]:
        obj = obj[key]
    obj[target[-1]] = junk
    try:
        mission_from_dict(d, "m.yaml")
    except MissionError as e:
        assert "\n" not in str(e) and str(e).startswith("m.yaml: ")
