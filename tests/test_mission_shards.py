"""A mission's ``flight.shards`` (issue 12): the partition of a sharded flight named in the file.

Hand cases: demo-uav (G1, G2, G3) split in two shards with an onboard agent; every malformed
section is refused in one line naming the field (``flight.shards[k].…``). Property (hypothesis):
any assignment of the groups to shards loads, and its partition spec parses
(:class:`gcs.bridge.share.Partition`) to the owners the file says, each shard connecting to the
``listen`` endpoints of the shards before it.
"""
from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.bridge.share import Partition
from gcs.errors import MissionError
from gcs.mission.loader import mission_from_dict

ROOT = Path(__file__).resolve().parents[1]
DEMO = yaml.safe_load((ROOT / "missions" / "demo-uav.yaml").read_text())


def _with(shards, **flight) -> dict:
    d = copy.deepcopy(DEMO)
    d["flight"]["shards"] = shards
    d["flight"].update(flight)
    return d


def test_two_shards_and_an_onboard_agent_load_with_their_endpoints():
    ms = mission_from_dict(_with([
        {"name": "A", "groups": ["G1", "G3"], "listen": ["tcp/127.0.0.1:7447"]},
        {"name": "B", "groups": ["G2"], "listen": ["tcp/127.0.0.1:7448"]},
        {"name": "F6", "onboard": True}], share_latency_ms=20), "m.yaml")
    assert ms.shards_spec == "A=G1,G3;B=G2;F6=@onboard"
    a, b, f6 = ms.shards
    assert (a.connect, b.connect, f6.connect) == ((), ("tcp/127.0.0.1:7447",),
                                                   ("tcp/127.0.0.1:7447", "tcp/127.0.0.1:7448"))
    assert f6.listen == () and ms.shard("B") is b and ms.shard("C") is None
    assert ms.flight.share_latency_ms == 20
    part = Partition.of_mission(ms.shards_spec, ms)
    assert part.owner["F6"] == "F6" and part.owner["F5"] == "B" and part.owner["F1"] == "A"
    assert part.shards[0] == "A"                      # the first shard listed coordinates t0


def test_a_mission_without_shards_has_none_and_the_default_latency():
    ms = mission_from_dict(copy.deepcopy(DEMO), "m.yaml")
    assert ms.shards == () and ms.shards_spec is None and ms.flight.share_latency_ms == 50


BAD = [
    ([{"name": "A", "groups": ["G1", "G3"]}, {"name": "B", "groups": ["G2"]}],
     "flight.shards[0].listen", "only the last may omit it"),
    ([{"name": "A", "groups": ["G1"], "listen": ["tcp/127.0.0.1:7447"]}, {"name": "B", "groups": ["G2"]}],
     "flight.shards", "groups G3 are in no shard"),
    ([{"name": "A", "groups": ["G1", "G3"], "listen": ["tcp/127.0.0.1:7447"]}, {"name": "B", "groups": ["G2", "G3"]}],
     "flight.shards[1].groups[1]", "group G3 is already flown by shard A"),
    ([{"name": "A", "groups": ["G1", "G2", "G9"]}], "flight.shards[0].groups[2]", "unknown group 'G9'"),
    ([{"name": "A", "groups": ["G1", "G2", "G3"], "listen": ["tcp/127.0.0.1:7447"]}, {"name": "A", "onboard": True}],
     "flight.shards[1].name", "shard name 'A' is used twice"),
    ([{"name": "A", "groups": ["G1", "G2", "G3"], "listen": ["tcp/127.0.0.1:7447"]}, {"name": "F99", "onboard": True}],
     "flight.shards[1].name", "'F99' is not a follower"),
    ([{"name": "A", "groups": ["G1", "G2", "G3"], "listen": ["tcp/127.0.0.1:7447"]},
      {"name": "F6", "onboard": True, "groups": ["G2"]}], "flight.shards[1].groups", "no groups"),
    ([{"name": "F6", "onboard": True}], "flight.shards", "in no shard"),
    ([{"name": "A"}], "flight.shards[0].groups", "expected the names of the groups"),
    ([{"name": "A/B", "groups": ["G1", "G2", "G3"]}], "flight.shards[0].name", "expected a shard name"),
    ([{"name": "A", "groups": ["G1", "G2", "G3"], "listen": ["udp/127.0.0.1:7447"]}],
     "flight.shards[0].listen[0]", "expected a Zenoh endpoint tcp/HOST:PORT"),
    ([{"name": "A", "groups": ["G1", "G2", "G3"], "listen": ["tcp/127.0.0.1:70000"]}],
     "flight.shards[0].listen[0]", "expected a TCP port in 1..65535"),
    ([{"name": "A", "groups": ["G1", "G3"], "listen": ["tcp/127.0.0.1:7447"]},
      {"name": "B", "groups": ["G2"], "listen": ["tcp/127.0.0.1:7447"]}],
     "flight.shards[1].listen[0]", "already listened on by shard A"),
    ([{"name": "A", "groups": ["G1", "G2", "G3"], "port": 7447}], "flight.shards[0].port", "unknown field"),
    ([], "flight.shards", "at least 1"),
]


@pytest.mark.parametrize("shards,field,words", BAD)
def test_bad_shards_are_refused_naming_the_field(shards, field, words):
    with pytest.raises(MissionError) as exc:
        mission_from_dict(_with(shards), "m.yaml")
    msg = str(exc.value)
    assert msg.startswith(f"m.yaml: {field}: "), msg
    assert words in msg and "\n" not in msg, msg


def test_a_bad_share_latency_is_refused():
    with pytest.raises(MissionError, match=r"^m.yaml: flight.share_latency_ms: "):
        mission_from_dict(_with([{"name": "A", "groups": ["G1", "G2", "G3"]}], share_latency_ms=-1), "m.yaml")


@settings(max_examples=60, deadline=None)
@given(owner=st.lists(st.integers(0, 3), min_size=3, max_size=3),
       onboard=st.sets(st.sampled_from(["F1", "F5", "F9"]), max_size=2),
       base=st.integers(2000, 60000))
def test_any_assignment_of_groups_loads_to_the_partition_it_names(owner, onboard, base):
    groups = ["G1", "G2", "G3"]
    used = sorted(set(owner))                      # the shards that own a group, in index order
    shards = [{"name": f"S{s}", "groups": [g for g, o in zip(groups, owner) if o == s],
               "listen": [f"tcp/127.0.0.1:{base + s}"]} for s in used]
    shards += [{"name": f, "onboard": True, "listen": [f"tcp/127.0.0.1:{base + 10 + i}"]}
               for i, f in enumerate(sorted(onboard))]
    shards[-1].pop("listen")                       # the last shard may omit its endpoint
    ms = mission_from_dict(_with(shards), "m.yaml")
    part = Partition.of_mission(ms.shards_spec, ms)
    assert list(part.shards) == [s["name"] for s in shards]
    gof = {f: ms.top.group_names[int(ms.top.group_of[i])] for i, f in enumerate(ms.top.follower_names)}
    for f, g in gof.items():
        want = f if f in onboard else f"S{owner[groups.index(g)]}"
        assert part.owner[f] == want
    for k, sp in enumerate(ms.shards):            # one link per pair: connect to every earlier listener
        assert sp.connect == tuple(e for s in ms.shards[:k] for e in s.listen)
