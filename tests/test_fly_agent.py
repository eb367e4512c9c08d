"""``tvgf agent``: one follower's controller next to its autopilot, in a mixed flight (issue 12).

demo-uav split ``A=G1,G3;B=G2;F6=@onboard``: shard A flies G1 and G3, shard B flies G2's leader
L2 and F4, F5, and the onboard agent F6 flies F6 alone. Dependencies cross every process:
F5 -> F6 (B to the agent, inside G2), F6 -> F4 (the agent to B, inside G2) and F5, F6 -> F9 (B and
the agent to A, G2's zero-sum set into G3). Fast tests: the partition with onboard agents, the
agent's options (the same parser as tvgf fly), the partition digest and the group holds in the
phase samples, an in-process agent Flight. ``e2e``: the mixed flight against the built-in fleet
on loopback (formation reached, one t0, merged report over all vehicles) and shard B SIGKILLed
mid-formation (the agent applies the stale rule and --on-stale, A drops G2's set, exit codes 1).
"""
from __future__ import annotations

import argparse
import asyncio
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gcs.bridge.share import Partition, PhaseSample, Share, decode, encode_phase
from gcs.cli import agent as cli_agent
from gcs.cli import fly as cli_fly
from gcs.errors import FlightError, InputError
from gcs.mission.loader import load_mission
from test_fly_shards import DEMO, ROOT, _env, _fleet, _NoVehicles, _port, _summary, _wait_event

SPEC = "A=G1,G3;B=G2;F6=@onboard"
OWN = {"A": {"F1", "F2", "F3", "F7", "F8", "F9", "F10", "L1", "L3"}, "B": {"F4", "F5", "L2"}, "F6": {"F6"}}


@pytest.fixture(scope="module")
def demo():
    return load_mission(DEMO)


def _agent_args(*argv):
    return cli_agent.add_arguments(argparse.ArgumentParser()).parse_args([DEMO, *argv])


# ------------------------------------------------------------------------------ the partition
def test_the_partition_names_onboard_agents(demo):
    p = Partition.of_mission(SPEC, demo)
    assert p.shards == ("A", "B", "F6") and p.onboard == frozenset({"F6"})
    assert p.owner["F6"] == "F6" and p.owner["F4"] == "B" and p.owner["F5"] == "B" and p.owner["F9"] == "A"
    assert p.groups == {"A": ("G1", "G3"), "B": ("G2",), "F6": ()} and p.shard_of_group("G2") == "B"
    own, needs = p.plan("F6", demo.top)
    assert [demo.top.follower_names[i] for i in own.nonzero()[0]] == ["F6"] and needs == {"F5"}
    assert p.plan("B", demo.top)[1] == {"F1", "F2", "F6"} and p.plan("A", demo.top)[1] == {"F5", "F6"}
    # one digest per partition: the groups' order inside a shard does not matter, the shards' order does
    # (the first coordinates t0), and naming an agent onboard is another partition
    same = Partition.of_mission("A=G3,G1;B=G2;F6=@onboard", demo)
    assert same.digest == p.digest and same.canonical == p.canonical == SPEC
    assert Partition.of_mission("A=G1,G3;B=G2", demo).digest != p.digest
    assert Partition.of_mission("B=G2;A=G1,G3;F6=@onboard", demo).digest != p.digest
    two = Partition.of_mission("A=G1,G3;B=G2;F6=@onboard;F5=@onboard", demo)
    assert two.plan("B", demo.top)[1] == {"F1", "F2", "F6"} and two.onboard == {"F5", "F6"}
    assert two.plan("F5", demo.top)[1] == {"F4"} and two.plan("F6", demo.top)[1] == {"F5"}


@pytest.mark.parametrize("spec, words", [
    ("A=G1,G3;B=G2;F66=@onboard", "F66 is not a follower"),
    ("A=G1,G3;B=G2,@onboard", "@onboard stands alone"),
    ("F6=@onboard", "are in no shard"),
    ("A=G1,G3;B=G2;F6=@onboard;F6=@onboard", "named twice"),
])
def test_bad_onboard_partitions_are_one_line_input_errors(demo, spec, words):
    with pytest.raises(InputError) as e:
        Partition.of_mission(spec, demo)
    assert words in str(e.value) and "\n" not in str(e.value)


# ------------------------------------------------------------------------------ the options
def test_the_agent_has_the_options_of_fly_with_agent_for_shard(demo, tmp_path):
    fly_p = cli_fly.add_arguments(argparse.ArgumentParser())
    agent_p = cli_agent.add_arguments(argparse.ArgumentParser())
    flags = lambda p: {s for a in p._actions for s in a.option_strings}     # noqa: E731
    assert flags(agent_p) == (flags(fly_p) - {"--shard"}) | {"--agent"}
    a = _agent_args("--agent", "F6", "--shards", SPEC, "--share-connect", "tcp/127.0.0.1:7447",
                    "--connect", "udpin:127.0.0.1:14600", "--duration", "12", "--on-stale", "hold", "--no-entry",
                    "--barrier-timeout", "20", "--share-latency-ms", "30")
    opt = cli_fly.options_from_args(a, demo)
    so = opt.shard
    assert so.name == "F6" and so.spec == SPEC and so.connect == ("tcp/127.0.0.1:7447",) and so.listen == ()
    assert so.barrier_timeout_s == 20 and so.share_latency_s == pytest.approx(0.03)
    assert opt.duration_s == 12 and opt.on_stale.value == "hold" and opt.entry is False
    assert opt.urls["F6"] == "udpin:127.0.0.1:14600" and opt.out_dir.endswith("-F6")
    # the same options mean the same in fly: the flight options equal those of tvgf fly --shard F6 but for
    # the role (fly refuses an onboard agent's name, below)
    f = cli_fly.add_arguments(argparse.ArgumentParser()).parse_args(
        [DEMO, "--shard", "A", "--shards", SPEC, "--share-listen", "tcp/127.0.0.1:7447", "--duration", "12",
         "--on-stale", "hold", "--no-entry", "--barrier-timeout", "20", "--share-latency-ms", "30"])
    fo = cli_fly.options_from_args(f, demo)
    assert (fo.duration_s, fo.on_stale, fo.entry, fo.shard.barrier_timeout_s, fo.shard.share_latency_s) == \
        (opt.duration_s, opt.on_stale, opt.entry, so.barrier_timeout_s, so.share_latency_s)


@pytest.mark.parametrize("argv, words", [
    (["--agent", "F3", "--shards", SPEC, "--share-connect", "tcp/127.0.0.1:7447"],
     "--agent F3: --shards does not name it an onboard agent (add ;F3=@onboard"),
    (["--agent", "F6", "--shards", SPEC], "--agent: needs --share-listen or --share-connect"),
    (["--agent", "F6"], "--agent F6: needs --shards"),
    (["--agent", "F6", "--shards", SPEC, "--share-connect", "tcp/10.0.0.1:7447"], "loopback only"),
    (["--agent", "F6", "--shards", SPEC, "--share-connect", "tcp/127.0.0.1:7447", "--assignment", "auto"],
     "--assignment auto: not with --agent"),
])
def test_bad_agent_options_are_one_line_input_errors(demo, argv, words):
    with pytest.raises(InputError) as e:
        cli_fly.options_from_args(_agent_args(*argv), demo)
    assert words in str(e.value) and "\n" not in str(e.value)


def test_fly_refuses_an_onboard_agents_name(demo):
    a = cli_fly.add_arguments(argparse.ArgumentParser()).parse_args(
        [DEMO, "--shard", "F6", "--shards", SPEC, "--share-connect", "tcp/127.0.0.1:7447"])
    with pytest.raises(InputError) as e:
        cli_fly.options_from_args(a, demo)
    assert "run it with tvgf agent MISSION --agent F6" in str(e.value)


def test_agent_without_agent_is_a_usage_error():
    with pytest.raises(SystemExit) as e:
        cli_agent.add_arguments(argparse.ArgumentParser()).parse_args([DEMO, "--shards", SPEC])
    assert e.value.code == 2


@pytest.mark.e2e
def test_bad_agent_exits_2_with_one_line_and_no_traceback(tmp_path):
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "agent", DEMO, "--agent", "F3", "--shards",
                        "A=G1,G3;B=G2;F4=@onboard", "--share-connect", "tcp/127.0.0.1:7447", "--out",
                        str(tmp_path / "F3")], cwd=str(ROOT), env=_env(), capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert lines[0].startswith("tvgf agent: error: --agent F3: --shards does not name it an onboard agent"), lines


def test_an_agent_pinned_to_a_real_leader_follows_its_shared_state(demo, tmp_path):
    """F4 is pinned to the real leader vehicle L2, which shard B flies: the agent's formation tick
    takes L2 as a real leader with the state and stamp B shared on L2's leader key (and, with
    nothing received, as a real leader without a state: the leader stale rule holds the group)."""
    import numpy as np
    from gcs.bridge import share as sh
    from gcs.bridge.flight import Flight
    from gcs.core.design import design
    from gcs.bridge.formation_loop import FormationLoop
    opt = cli_fly.options_from_args(_agent_args("--agent", "F4", "--shards", "A=G1,G3;B=G2;F4=@onboard",
                                                "--share-listen", f"tcp/127.0.0.1:{_port()}", "--out",
                                                str(tmp_path / "F4"), "--velocity-gain", "1.8", "--quiet"), demo)
    f = Flight(demo, opt, transport=_NoVehicles())
    try:
        assert f.onboard and [v.name for v in f.vehicles] == ["F4"] and f.leaders == {}
        assert f.shard_record["pinned_real_leaders"] == ["L2"]
        assert f.real_leader_groups == [0, 1, 2] and f.remote_leaders == [0, 1, 2]
        des = design(demo.dyn.A, demo.dyn.B, demo.top, demo.Q, demo.R)
        f.formation_loop = FormationLoop(demo, des.K, demo.x0_leaders, rate_hz=20, duration_s=5, stale_after_s=1.0,
                                         altitude_m=3.0, setpoint="accel", max_velocity_m_s=5.0,
                                         max_acceleration_m_s2=4.0)
        f.t_form = f.now()
        M, N, n = demo.top.M, demo.top.N, demo.dyn.n
        XL = np.arange(N * n, dtype=float).reshape(N, n)
        seen = []

        class Stop(Exception):
            pass

        def step(t, Xf, stamp_f, real, Xl, stamp_l, *a, **kw):
            seen.append((real.copy(), Xl.copy(), stamp_l.copy()))
            raise Stop
        f.formation_loop.step = step
        nan3 = np.full((M, 3), np.nan)
        for heard in (True, False):
            LP, LV, Ls, LX = np.full((N, 3), np.nan), np.full((N, 3), np.nan), np.full(N, np.nan), np.full((N, n), np.nan)
            if heard:
                LP[1], LV[1], Ls[1], LX[1] = [0.0, 25.0, -3.0], [0.0, 0.0, 0.0], 0.95, XL[1]
            f.share.drain = lambda t, _r=sh.RemoteStates({}, nan3, nan3, np.full(M, np.nan), LP, LV, Ls, LX): _r
            K = len(f.vehicles)
            with pytest.raises(Stop):
                f.ticker._formation(1.0, f.now(), 0.05, np.zeros((K, 3)), np.zeros((K, 3)), np.zeros(K, dtype=bool),
                                    np.zeros((K, n)), 0)
        (real1, Xl1, st1), (real0, _, st0) = seen
        assert real1.tolist() == [False, True, False] and real0.tolist() == [False, True, False]
        np.testing.assert_array_equal(Xl1[1], XL[1])
        assert st1[1] == 0.95 and np.isnan(st0[1])
    finally:
        f.share.close()
        f.rec.close()
        f.tlog.close()


# ------------------------------------------------------------------------------ phase samples
def test_phase_samples_carry_the_partition_digest_and_the_held_groups(demo):
    p = Partition.of_mission(SPEC, demo)
    raw = encode_phase("B", 1, 2, "formation", ["A"], wall=1.7e9, part=p.digest, held={"G2"})
    got = decode(raw, demo.dyn.n)
    assert isinstance(got, PhaseSample) and got.part == p.digest and got.held == ("G2",)
    old = decode(encode_phase("B", 1, 3, "formation", ["A"]), demo.dyn.n)       # absent fields: None
    assert old.part is None and old.held is None
    plain = encode_phase("B", 1, 4, "formation", ["A"])
    for bad in (b'"part":"xyz"', b'"part":"9BBE934449C50809"', b'"held":[1]', b'"held":"G2"'):
        body = plain.replace(b'"phase"', bad + b',"phase"', 1)
        with pytest.raises(Exception) as e:
            decode(body, demo.dyn.n)
        assert getattr(e.value, "reason", None) == "garbage"


def _mesh(names) -> dict:
    """Zenoh endpoints of a full mesh: process k listens on its own port and connects to every
    earlier one (peers do not route for each other with scouting and gossip off)."""
    ports = [_port() for _ in names]
    return {n: ([f"tcp/127.0.0.1:{ports[k]}"], [f"tcp/127.0.0.1:{q}" for q in ports[:k]])
            for k, n in enumerate(names)}


def _sessions(demo, spec_a, spec_b):
    port = _port()
    names = demo.top.follower_names
    a = Share("demo-uav", "A", Partition.of_mission(spec_a, demo), names, demo.dyn.n, listen=[f"tcp/127.0.0.1:{port}"])
    b = Share("demo-uav", "B", Partition.of_mission(spec_b, demo), names, demo.dyn.n,
              connect=[f"tcp/127.0.0.1:{port}"])
    return a, b


def _both_at_connected(a, b):
    """Both sessions at the `connected` barrier (10 s); (A's result, B's result), exceptions returned;
    neither may wait long when the other is refused."""
    with a, b:
        async def both():
            return await asyncio.gather(a.barrier("connected", 10.0), b.barrier("connected", 10.0),
                                        return_exceptions=True)
        t = time.monotonic()
        ra, rb = asyncio.run(both())
        assert time.monotonic() - t < 8
    return ra, rb


def test_a_process_given_another_partition_is_refused_at_the_barrier(demo):
    a, b = _sessions(demo, "A=G1,G3;B=G2", SPEC)
    ra, rb = _both_at_connected(a, b)
    for r, who, theirs in ((ra, "shard A", "B"), (rb, "shard B", "A")):
        assert isinstance(r, FlightError), r
        msg = str(r)
        assert msg.startswith(f"{who}: {theirs} was given another --shards") and "same partition" in msg, msg
        assert "\n" not in msg
    assert a.dropped["partition mismatch"] > 0 and b.dropped["partition mismatch"] > 0


def test_a_process_with_other_settings_is_refused_at_the_barrier_naming_them(demo):
    """Same partition, another rate (and the same mission digest): both ends refuse at the first
    barrier, in one line naming the option with both values; a third value set matches and passes."""
    port = _port()
    names, part = demo.top.follower_names, Partition.of_mission("A=G1,G3;B=G2", demo)
    ours = {"mission": "0123456789abcdef", "rate_hz": 20.0, "loop": "reference", "batch": False}
    a = Share("demo-uav", "A", part, names, demo.dyn.n, listen=[f"tcp/127.0.0.1:{port}"], agree=ours)
    b = Share("demo-uav", "B", part, names, demo.dyn.n, connect=[f"tcp/127.0.0.1:{port}"],
              agree={**ours, "rate_hz": 50.0})
    ra, rb = _both_at_connected(a, b)
    for r, who, theirs, vals in ((ra, "shard A", "B", "rate_hz 50.0, ours 20.0"),
                                 (rb, "shard B", "A", "rate_hz 20.0, ours 50.0")):
        assert isinstance(r, FlightError), r
        msg = str(r)
        assert msg.startswith(f"{who}: {theirs} flies other settings ({vals})") and "same mission file" in msg, msg
        assert "\n" not in msg
    assert a.dropped["options mismatch"] > 0 and b.dropped["options mismatch"] > 0
    port = _port()
    a = Share("demo-uav", "A", part, names, demo.dyn.n, listen=[f"tcp/127.0.0.1:{port}"], agree=ours)
    b = Share("demo-uav", "B", part, names, demo.dyn.n, connect=[f"tcp/127.0.0.1:{port}"], agree=dict(ours))
    with a, b:
        async def both_ok():
            return await asyncio.gather(a.barrier("connected", 10.0), b.barrier("connected", 10.0))
        asyncio.run(both_ok())


def test_phase_options_are_validated_at_the_boundary(demo):
    ok = decode(encode_phase("B", 1, 4, "formation", ["A"], opts={"rate_hz": 20.0, "loop": "pva", "entry": True}),
                demo.dyn.n)
    assert ok.opts == {"entry": True, "loop": "pva", "rate_hz": 20.0}
    plain = encode_phase("B", 1, 4, "formation", ["A"])
    for bad in (b'"opts":[1]', b'"opts":{"rate":NaN}', b'"opts":{"a b":1}', b'"opts":{"x":[1]}',
                b'"opts":{"x":"' + b"y" * 65 + b'"}'):
        body = plain.replace(b'"phase"', bad + b',"phase"', 1)
        with pytest.raises(Exception) as e:
            decode(body, demo.dyn.n)
        assert getattr(e.value, "reason", None) == "garbage", bad


def test_a_group_hold_reaches_the_groups_onboard_member(demo):
    names = demo.top.follower_names
    part = Partition.of_mission(SPEC, demo)
    shards = {n: Share("demo-uav", n, part, names, demo.dyn.n, listen=lc[0], connect=lc[1])
              for n, lc in _mesh(("A", "B", "F6")).items()}
    try:
        async def all3():
            return await asyncio.gather(*(s.barrier("formation", 15.0) for s in shards.values()))
        asyncio.run(all3())
        assert shards["F6"].label == "agent F6" and shards["B"].label == "shard B"
        shards["B"].hold("G2")                 # published at once (not at the next 1-Hz keepalive)
        end = time.monotonic() + 5
        while time.monotonic() < end and not shards["F6"].holds():
            shards["F6"].drain(0.0)
            time.sleep(0.02)
        assert shards["F6"].holds() == {"B": ("G2",)}
        shards["A"].drain(0.0)
        assert shards["A"].holds() == {"B": ("G2",)}    # heard by all; only G2's members act on it
    finally:
        for s in shards.values():
            s.close()


def test_in_batch_mode_the_agent_publishes_on_its_agent_key_and_hears_the_shards_batches(demo):
    import numpy as np
    from gcs.core.protocol import Shared
    names = demo.top.follower_names
    part = Partition.of_mission(SPEC, demo)
    mesh = _mesh(("B", "F6"))
    b, f6 = (Share("demo-uav", n, part, names, demo.dyn.n, listen=lc[0], connect=lc[1], batch=True)
             for n, lc in mesh.items())
    with b, f6:
        assert f6._batch_pub is None and set(f6._pubs) == {5} and b._batch_pub is not None and not b._pubs
        P, V = np.zeros((demo.top.M, 3)), np.zeros((demo.top.M, 3))
        z = np.arange(demo.dyn.n, dtype=float)
        end = time.monotonic() + 8
        got_b = got_f = None
        while time.monotonic() < end and (got_b is None or got_f is None):
            b.publish({3: Shared(z, 0.0), 4: Shared(z + 1, 0.0)}, P, V)
            f6.publish({5: Shared(z + 2, 0.0)}, P, V)
            time.sleep(0.05)
            got_b = b.drain(0.0).shared.get(5) or got_b
            rf = f6.drain(0.0).shared
            got_f = rf.get(4) if 4 in rf else got_f
        assert got_b is not None and np.array_equal(got_b.z, z + 2)     # B heard F6 on tvgf/demo-uav/agent/F6
        assert got_f is not None and np.array_equal(got_f.z, z + 1)     # F6 heard F5 in B's batch
        assert b.dropped == {} and f6.dropped == {}


def test_an_agent_flight_flies_its_one_vehicle_and_sees_the_others_as_its_groups(demo, tmp_path):
    from gcs.bridge.flight import Flight
    from gcs.bridge.preflight import certified_loop
    opt = cli_fly.options_from_args(_agent_args("--agent", "F6", "--shards", SPEC, "--share-listen",
                                                f"tcp/127.0.0.1:{_port()}", "--barrier-timeout", "0.3",
                                                "--out", str(tmp_path / "F6"), "--quiet"), demo)
    f = Flight(demo, opt, transport=_NoVehicles())
    try:
        assert f.onboard and [v.name for v in f.vehicles] == ["F6"] and f.leaders == {}
        assert f.needs == {"F5"} and f.share.label == "agent F6"
        assert f.shard_record["agent"] is True and f.shard_record["onboard"] == ["F6"]
        assert f.shard_record["partition_canonical"] == SPEC
        cl = certified_loop(f)              # F6's edges are certified with the shared data's age
        assert cl["shard_of"] == ["A"] * 3 + ["B", "B", "F6"] + ["A"] * 4
        assert cl["certify_groups"] == [1]          # G2, its one vehicle's group (B certifies it too)
        # the distance monitor: the other 9 followers after F6, labelled with their groups (F4, F5: G2),
        # then the three real leader vehicles (the leader keys of shards A and B)
        mon = f.supervisor.monitor_all
        assert mon.names[0] == "F6" and sorted(mon.names[1:10]) == sorted(set(demo.top.follower_names) - {"F6"})
        assert mon.names[10:] == ["L1", "L2", "L3"]
        # the group's shard B gone silent in the formation: F6 is told --on-stale (land), its group holds
        f.phase = "formation"
        f.formation_started = True
        v = f.vehicles[0]
        from gcs.bridge.vehicle import SetpointKind
        v.setpoint_kind = SetpointKind.FORMATION
        sent = []
        f.supervisor.failsafe_mode = lambda v_, what: sent.append((v_.name, what))
        f.supervisor.peer_silent("A", 1.5)          # A flies no G2 member: nothing
        assert v.failsafe is None and f.supervisor.held_groups == {}
        f.supervisor.peer_silent("B", 1.5)
        assert sent == [("F6", "land")] and v.held and "shard B (members of group G2) silent" in v.failsafe
        assert 1 in f.supervisor.held_groups and f.share.held_groups == {"G2"}
        with pytest.raises(FlightError) as e:       # nobody else is up: the agent's barrier gives up
            asyncio.run(f._barrier("finish"))
        assert str(e.value) == "agent F6: phase finish not reached by A, B within 0.3 s"
    finally:
        f.share.close()
        f.rec.close()
        f.tlog.close()


def test_the_groups_shard_holds_the_group_when_its_onboard_member_goes_silent_or_holds(demo, tmp_path):
    """Shard B (G2 without F6): the agent F6 silent in the formation -> G2 holds (as for a member with
    stale telemetry), no --on-stale (B's vehicles are not the agent's); A silent -> nothing (no G2
    member); a group hold announced by F6 -> G2 holds, one of G1 -> nothing."""
    from gcs.bridge.flight import Flight
    from gcs.bridge.vehicle import SetpointKind
    args = cli_fly.add_arguments(argparse.ArgumentParser()).parse_args(
        [DEMO, "--shard", "B", "--shards", SPEC, "--share-listen", f"tcp/127.0.0.1:{_port()}", "--out",
         str(tmp_path / "B"), "--quiet"])
    for who, make in (("silent", lambda sup: (sup.peer_silent("A", 3.5), sup.peer_silent("F6", 3.5))),
                      ("announced", lambda sup: sup.remote_holds({"A": ("G1",), "F6": ("G2",)}))):
        f = Flight(demo, cli_fly.options_from_args(args, demo), transport=_NoVehicles())
        try:
            assert sorted(v.name for v in f.vehicles) == ["F4", "F5", "L2"] and not f.onboard
            assert f.supervisor.monitor_all.names[:3] == [v.name for v in f.vehicles]
            for v in f.vehicles:
                v.setpoint_kind = SetpointKind.FORMATION if v.role == "follower" else SetpointKind.LEADER
            sent = []
            f.supervisor.failsafe_mode = lambda v_, what: sent.append((v_.name, what))
            make(f.supervisor)
            assert list(f.supervisor.held_groups) == [1], (who, f.supervisor.held_groups)
            assert all(v.held and "group hold" in v.held for v in f.vehicles), who
            assert sent == [] and all(v.failsafe is None for v in f.vehicles), who
            assert ("agent F6 (members of group G2) silent for 3.5 s" in f.supervisor.held_groups[1]) == \
                (who == "silent")
        finally:
            f.share.close()
            f.rec.close()
            f.tlog.close()


# ------------------------------------------------------------------------------ flights against the fleet
#: F4 onboard instead of F6: F4 is G2's pinned follower, and G2's leader is the real vehicle L2 (shard B's)
SPEC_F4 = "A=G1,G3;B=G2;F4=@onboard"
OWN_F4 = {"A": OWN["A"], "B": {"F5", "F6", "L2"}, "F4": {"F4"}}


def _process(name: str, fleet, out: Path, endpoint: list[str], *extra, spec=SPEC, own=OWN) -> subprocess.Popen:
    """Shard A or B (tvgf fly --shard) or the onboard agent (tvgf agent --agent NAME, its one vehicle's URL)."""
    ms = load_mission(DEMO)
    urls = fleet.urls_by_name()
    if name in ("A", "B"):
        con = [a for v in ms.vehicles if v.agent in own[name] for a in ("--connect", f"{v.agent}={urls[v.agent]}")]
        head = ["fly", DEMO, *con, "--shard", name]
    else:
        head = ["agent", DEMO, "--agent", name, "--connect", urls[name]]
    cmd = [sys.executable, "-m", "gcs.cli", *head, "--shards", spec, *endpoint, "--altitude", "3", "--no-entry",
           "--out", str(out), *extra]
    return subprocess.Popen(cmd, cwd=str(ROOT), env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _start_three(fleet, tmp_path, *extra, agent="F6"):
    spec, own = (SPEC, OWN) if agent == "F6" else (SPEC_F4, OWN_F4)
    mesh = _mesh(("A", "B", agent))
    return {n: _process(n, fleet, tmp_path / n, [*(a for e in lis for a in ("--share-listen", e)),
                                                 *(a for e in con for a in ("--share-connect", e))], *extra,
                        spec=spec, own=own)
            for n, (lis, con) in mesh.items()}


@pytest.mark.e2e
def test_two_shards_and_an_onboard_agent_fly_demo_uav(tmp_path):
    t_start = time.monotonic()
    with _fleet() as fleet:
        ps = _start_three(fleet, tmp_path, "--duration", "12", "--barrier-timeout", "40")
        outs = {n: p.communicate(timeout=150) for n, p in ps.items()}
    wall = time.monotonic() - t_start
    for n, p in ps.items():
        assert p.returncode == 0, (n, outs[n][1][-3000:] + outs[n][0][-3000:])
    s = {n: _summary(tmp_path / n) for n in ps}
    ms = load_mission(DEMO)
    # every follower flown by exactly one process; the agent flew F6 alone, B did not fly it
    own = sorted(f for x in s.values() for f in x["shard"]["own_followers"])
    assert own == sorted(ms.top.follower_names)
    assert s["F6"]["shard"]["own_vehicles"] == ["F6"] and s["F6"]["shard"]["agent"] is True
    assert sorted(s["B"]["shard"]["own_vehicles"]) == ["F4", "F5", "L2"] and s["B"]["shard"]["agent"] is False
    assert s["F6"]["shard"]["needs"] == ["F5"] and s["B"]["shard"]["needs"] == ["F1", "F2", "F6"]
    assert s["A"]["shard"]["needs"] == ["F5", "F6"]
    errs = {k: e for x in s.values() for k, e in x["final_position_error"].items()}
    assert set(errs) == set(ms.top.follower_names)
    assert all(e is not None and e <= s["A"]["tolerance"] for e in errs.values()), errs
    # one t0 (the coordinator A's), every formation clock started within one tick of it, the agent's too
    period = 1.0 / s["A"]["rate"]
    t0 = s["A"]["shard"]["t0_wall"]
    assert s["A"]["shard"]["t0_source"] == "proposed"
    for n in ("B", "F6"):
        assert s[n]["shard"]["t0_wall"] == t0 and s[n]["shard"]["t0_source"] == "from shard A"
    for n in ps:
        x = s[n]
        assert abs(x["shard"]["formation_start_wall"] - t0) < period, (n, x["shard"]["formation_start_wall"] - t0)
        assert x["formation_reached"] and x["armed_at_end"] == [] and x["failsafes"] == []
        assert set(x["shard"]["barriers_s"]) == {"connected", "armed", "airborne", "entry", "formation", "finish"}
        assert x["shard"]["partition_digest"] == s["A"]["shard"]["partition_digest"]
        assert x["shard"]["stale_rule"] == {} and x["shard"]["silent_peers_t"] == {}
        assert x["shard"]["remote_age_s"]["never"] == 0 and x["shard"]["remote_age_s"]["p99"] < 1.0
        cnt = x["shard"]["counters"]
        assert cnt["published"] > 0 and cnt["accepted"] > 0 and cnt["dropped"] == {}, (n, cnt)
        assert x["preflight"]["hover"]["ok"] and x["link"]["setpoint_gaps_over_100ms"] == 0
    # the agent's published stamps are those of the shards' formation clock: B used F6's state at an age of
    # about one period (not seconds: the clocks agree), and the agent used F5's likewise
    assert s["B"]["shard"]["remote_age_s"]["p50"] < 0.2 and s["F6"]["shard"]["remote_age_s"]["p50"] < 0.2
    # the agent's distance monitor has G2's pairs: F6 with B's F4, F5 (their shared positions)
    assert s["F6"]["min_distance"]["groups"]["G2"]["value"] is not None
    # tvgf report merges the three run folders
    t_rep = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "report", str(tmp_path), "--no-ideal", "--json"],
                       cwd=str(ROOT), env=_env(), capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    rep = json.loads(r.stdout)
    assert {Path(k).name for k in rep["shards"]} == {"A", "B", "F6"}
    worst = max(x["final_position_error_max"] for x in s.values())
    assert abs(rep["flight"]["final_position_error_max"] - worst) < 0.1, (rep["flight"], worst)
    assert set(rep["flight"]["min_distance"]) == {"G1", "G2", "G3", "between_groups"}
    print(f"\nmixed flight: wall {wall:.1f} s (+ report {time.monotonic() - t_rep:.1f} s); starts vs t0 "
          + ", ".join(f"{n} {1e3 * (s[n]['shard']['formation_start_wall'] - t0):+.2f} ms" for n in ps)
          + "; age p99 " + ", ".join(f"{n} {s[n]['shard']['remote_age_s']['p99']:.4f} s" for n in ps)
          + "; F6 final error " + f"{s['F6']['final_position_error']['F6']:.3f} m; loop p99 "
          + ", ".join(f"{n} {s[n]['loop']['period_p99']:.4f} s" for n in ps))
    assert wall < 120


@pytest.mark.e2e
def test_a_killed_shard_leaves_the_agent_on_the_stale_rule_and_on_stale(tmp_path):
    """Shard B (G2's shard) SIGKILLed 3 s into the formation: its vehicles go to PX4's offboard-loss
    failsafe; the agent F6 (its in-neighbour F5 was B's) drops F5 after stale_after and, its group's
    shard gone, lands F6 (--on-stale land); A's F9 drops G2's zero-sum set. A and the agent end at the
    finish barrier (B silent > 3 s): exit 1 each, naming B, every vehicle of theirs landed."""
    t_start = time.monotonic()
    with _fleet() as fleet:
        ps = _start_three(fleet, tmp_path, "--duration", "12", "--barrier-timeout", "40", "--land-timeout", "20")
        try:
            assert _wait_event(tmp_path / "B", "formation started", 90), "B never started its formation"
            time.sleep(3.0)
            ps["B"].send_signal(signal.SIGKILL)
            t_kill = time.monotonic()
            ps["B"].wait(10)
            outs = {n: ps[n].communicate(timeout=90) for n in ("A", "F6")}
        finally:
            for p in ps.values():
                if p.poll() is None:
                    p.kill()
                    p.wait()
    wall = time.monotonic() - t_start
    for n in ("A", "F6"):
        err = outs[n][1]
        assert ps[n].returncode == 1, (n, err[-3000:])
        last = err.strip().splitlines()[-1]
        assert "phase finish not reached by B: B silent for" in last, (n, last)
    sf, sa = _summary(tmp_path / "F6"), _summary(tmp_path / "A")
    ev = (tmp_path / "F6" / "events.jsonl").read_text()
    assert "shard B: nothing received for" in ev
    assert "shard B (members of group G2) silent for" in ev and "commanding LAND" in ev
    assert sf["status"] == "aborted" and sf["armed_at_end"] == [] and all(sf["landed_at_end"].values())
    fs = [x for x in sf["failsafes"] if x["vehicle"] == "F6"]
    assert fs and "silent" in fs[0]["reason"] and 0 < fs[0]["t"] < sf["duration"]
    assert sf["shard"]["groups_held_announced"] == ["G2"]
    # A: F9 listens to F5 (B's) and F6 (the agent's, alive): the whole G2 set is dropped, not F5 alone
    assert sa["shard"]["stale_rule"].get("F9", {}).get("groups") == ["G2"], sa["shard"]["stale_rule"]
    assert sa["armed_at_end"] == [] and sa["final_error_group"]["G1"] <= sa["tolerance"]
    # B died without summary.json; its shard.json (written at t0) lets tvgf report merge what it recorded
    assert not (tmp_path / "B" / "summary.json").exists() and (tmp_path / "B" / "shard.json").exists()
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "report", str(tmp_path), "--no-ideal", "--json"],
                       cwd=str(ROOT), env=_env(), capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    rep = json.loads(r.stdout)
    assert {Path(k).name for k in rep["shards"]} == {"A", "B", "F6"}
    assert set(rep["died_shards"]) == {"B"} and 1.5 < rep["died_shards"]["B"]["record_ends_t"] < 6.0, rep["died_shards"]
    print(f"\nshard B killed in a mixed flight: wall {wall:.1f} s; F6 failsafe at t = {fs[0]['t']:.2f} s; "
          f"F9 dropped G2 at t = {sa['shard']['stale_rule']['F9']['first_t']:.2f} s; A and F6 exited "
          f"{time.monotonic() - t_kill:.1f} s after the kill")
    assert wall < 120


@pytest.mark.e2e
def test_an_onboard_agent_pinned_to_a_real_leader_flies_on_its_leader_key(tmp_path):
    """F4 onboard (SPEC_F4): G2's pinned follower, whose leader is the real vehicle L2 that shard B
    flies. The agent has no L2 of its own: its protocol (6) takes L2's measured state from B's leader
    key (tvgf/demo-uav/leader/L2). Without it the leader stale rule would hold G2 (a failsafe, exit 1):
    the flight reaching its formation with no hold anywhere is the evidence that it was used."""
    with _fleet() as fleet:
        ps = _start_three(fleet, tmp_path, "--duration", "12", "--barrier-timeout", "40", agent="F4")
        outs = {n: p.communicate(timeout=150) for n, p in ps.items()}
    for n, p in ps.items():
        assert p.returncode == 0, (n, outs[n][1][-3000:] + outs[n][0][-3000:])
    s = {n: _summary(tmp_path / n) for n in ps}
    assert s["F4"]["shard"]["own_vehicles"] == ["F4"] and s["F4"]["shard"]["pinned_real_leaders"] == ["L2"]
    assert sorted(s["B"]["shard"]["own_vehicles"]) == ["F5", "F6", "L2"]
    for n, x in s.items():
        assert x["formation_reached"] and x["failsafes"] == [] and x["held_groups"] == {}, (n, x["failsafes"])
        assert x["shard"]["counters"]["dropped"] == {}, (n, x["shard"]["counters"])
    e4 = s["F4"]["final_position_error"]["F4"]
    assert e4 is not None and e4 <= s["F4"]["tolerance"]
    # F4 tracked the slot h_F4 around the real L2: its distance monitor saw L2 (the leader key's position)
    assert s["F4"]["min_distance"]["groups"]["G2"]["value"] is not None
    print(f"\nagent F4 pinned to the real L2: final error {e4:.3f} m, age p99 "
          + ", ".join(f"{n} {s[n]['shard']['remote_age_s']['p99']:.4f} s" for n in ps))
