"""benchmarks/bench_shards.py (issue 12's benchmark) in its quick mode, so the script does not rot:
two `tvgf fleet` processes (two MAVLink networks, each numbering its vehicles from sysid 1), two
`tvgf fly --shard` processes over Zenoh, then one `tvgf fly` of the same mission. Asserts behaviour,
not figures (the machine is shared): every flight completed, every follower flown by exactly one
shard, the cross-shard data measured at the ticks, CPU read for every process, the ratios computed
from the two runs. Also the generator's layout rules (fast)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import bench_shards as bs  # noqa: E402


def test_layout_splits_groups_into_fleets_of_at_most_250_and_contiguous_shards(tmp_path):
    from gcs.mission.loader import load_mission
    g = bs.layout(500, 10, 2, 4)
    assert len(g) == 50 and {x["fleet"] for x in g} == {0, 1}
    assert [sum(1 for x in g if x["shard"] == s) for s in range(4)] == [13, 13, 12, 12]
    assert bs.partition(g, 4).startswith("A=G0,G1,") and ";D=G38," in bs.partition(g, 4)
    urls = {nm: f"udpout:127.0.0.1:{20000 + i}" for i, nm in
            enumerate(n for x in g for n in x["followers"] + [x["leader"]])}
    ms = load_mission(str(bs.write_yaml(bs.mission_dict(g, "b", 20, 20, urls, None), tmp_path / "m.yaml")))
    assert ms.top.M == 450 and len(ms.vehicles) == 500
    assert max(v.sysid for v in ms.vehicles) == 250                  # two networks, sysids 1..250 on each
    f0 = load_mission(str(bs.write_yaml(bs.mission_dict(g, "f0", 20, 20, None, 0), tmp_path / "f0.yaml")))
    assert len(f0.vehicles) == 250 and sorted(v.sysid for v in f0.vehicles) == list(range(1, 251))
    with pytest.raises(ValueError, match="at most 250"):
        bs.layout(500, 10, 1, 4)
    with pytest.raises(ValueError, match="multiple of --group-size"):
        bs.layout(41, 10, 2, 2)


@pytest.mark.e2e
@pytest.mark.slow
def test_quick_benchmark_flies_two_shards_on_two_fleets_and_one_process(tmp_path):
    t = time.monotonic()
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_shards.py"), "--quick", "--json",
                        "--keep", str(tmp_path)], cwd=str(ROOT), env=env, capture_output=True, text=True, timeout=240)
    wall = time.monotonic() - t
    assert r.returncode == 0, r.stderr[-3000:] + r.stdout[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    sharded, single = out["runs"]
    assert sharded["mode"] == "shards" and single["mode"] == "single"
    assert sharded["vehicles"] == single["vehicles"] == 40 and sharded["fleets"] == 2
    followers = []
    # the quick mission's 8 groups of 5: chains G0-G2, G3-G5, G6-G7; A flies G0-G3 and B G4-G7, so B
    # needs A's F3_0 and F3_1 (the zero-sum pair into F4_0) and A needs nothing (edges point down
    # the chains)
    assert sharded["flights"]["A"]["needs"] == 0 and sharded["flights"]["B"]["needs"] == 2
    for nm, f in sharded["flights"].items():
        assert f["exit_code"] == 0 and f["status"] == "completed", (nm, f)
        assert f["vehicles"] == 20 and f["period_p99_ms"] > 0 and f["setpoint_gap_max_ms"] > 0
        if f["needs"]:
            assert f["remote_age_n"] > 0 and f["remote_age_never"] == 0
            assert 0 < f["remote_age_p99_ms"] < 1000
        assert f["cpu"]["cores"] > 0 and f["cpu"]["main_thread_cores"] > 0
        followers.append(f["followers"])
    assert sum(followers) == 32                                      # 8 groups of 1 leader + 4 followers
    u = single["flights"]["single"]
    assert u["exit_code"] == 0 and u["status"] == "completed" and u["vehicles"] == 40 and u["followers"] == 32
    assert "remote_age_p99_ms" not in u
    for run in (sharded, single):
        assert run["gcs_cpu_cores"] > 0 and all(c["cores"] > 0 for c in run["fleet_cpu"].values())
        assert run["gcs_cpu_us_per_vehicle_update"] == pytest.approx(
            1e6 * run["gcs_cpu_cores"] / (40 * run["rate"]))
        assert run["baseline_bare_loop_p99_ms"] > 0
    assert (tmp_path / "run-shards" / "A" / "summary.json").exists()
    print(f"\nquick bench_shards: {wall:.0f} s; shard p99 "
          f"{[round(f['period_p99_ms'], 1) for f in sharded['flights'].values()]} ms, single {u['period_p99_ms']:.1f} ms")
