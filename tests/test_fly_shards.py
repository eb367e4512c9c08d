"""`tvgf fly --shard` (issue 12): one mission flown by several `tvgf fly` processes over Zenoh.

Fast tier: the shard options and their one-line errors (exit 2), the phase sample's clock fields,
two in-process sessions agreeing on t0 and measuring their clock offsets, and the barrier abort
path of a flight whose other shard never comes (exit 1, the missing shard named, nothing armed).
e2e: one `tvgf fleet` with demo-uav's 13 vehicles flown by two shards A = G1, G3 and B = G2 (F1,
F2 -> F4 and F5, F6 -> F9 cross between them) on 127.0.0.1; then the same with B killed (SIGKILL)
mid-formation. Assertions are about behaviour (reached within the mission's tolerance, exit codes,
agreement within one tick), not exact figures: the fleet's personas may become slower or noisier.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gcs.bridge import share as sh
from gcs.bridge.share import Partition, Share, decode, encode_phase
from gcs.cli import fly as cli_fly
from gcs.errors import FlightError, InputError
from gcs.mission.loader import load_mission

ROOT = Path(__file__).resolve().parents[1]
DEMO = str(ROOT / "missions" / "demo-uav.yaml")
SPEC = "A=G1,G3;B=G2"
OWN_A = {"F1", "F2", "F3", "F7", "F8", "F9", "F10", "L1", "L3"}


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _port() -> int:
    """A free TCP port on 127.0.0.1 for a Zenoh listener (the OS picks it; closed before use)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _args(*argv):
    p = cli_fly.add_arguments(argparse.ArgumentParser())
    return p.parse_args([DEMO, *argv])


@pytest.fixture(scope="module")
def demo():
    return load_mission(DEMO)


# ------------------------------------------------------------------------------ options
def test_shard_options_parse_into_the_flight_options(demo):
    opt = cli_fly.options_from_args(_args("--shard", "B", "--shards", SPEC, "--share-connect", "tcp/127.0.0.1:7447",
                                          "--share-connect", "tcp/127.0.0.1:7448", "--barrier-timeout", "12",
                                          "--out", "/tmp/x"), demo)
    so = opt.shard
    assert so.name == "B" and so.spec == SPEC and so.listen == ()
    assert so.connect == ("tcp/127.0.0.1:7447", "tcp/127.0.0.1:7448") and so.barrier_timeout_s == 12.0
    assert so.share_latency_s == 0.05
    assert cli_fly.options_from_args(_args("--out", "/tmp/x"), demo).shard is None     # unsharded: as before
    # the default run folder names the shard, so two shards started the same second do not share one
    a = _args("--shard", "A", "--shards", SPEC, "--share-listen", "tcp/127.0.0.1:7447")
    assert cli_fly.options_from_args(a, demo).out_dir.endswith("-A")
    # --share-key: 32 bytes, never in the options' repr; endpoints off the machine allowed then
    k = cli_fly.options_from_args(_args("--shard", "B", "--shards", SPEC, "--share-connect", "tcp/10.0.0.2:7447",
                                        "--share-key", "ab" * 32, "--out", "/tmp/x"), demo).shard
    assert k.key == bytes([0xAB]) * 32 and k.connect == ("tcp/10.0.0.2:7447",) and "ab" * 4 not in repr(k)


@pytest.mark.parametrize("argv, words", [
    (("--shards", SPEC), ["--shards", "only with --shard"]),
    (("--share-listen", "tcp/127.0.0.1:7447"), ["--share-listen", "only with --shard"]),
    (("--shard", "A"), ["--shard A", "needs --shards"]),
    (("--shard", "A", "--shards", SPEC), ["--share-listen or --share-connect"]),
    (("--shard", "C", "--shards", SPEC, "--share-listen", "tcp/127.0.0.1:7447"), ["--shard C", "A, B"]),
    (("--shard", "A", "--shards", "A=G1,G3;B=G2,G9", "--share-listen", "tcp/127.0.0.1:7447"), ["unknown group 'G9'"]),
    (("--shard", "A", "--shards", "A=G1,G3;B=G2,G3", "--share-listen", "tcp/127.0.0.1:7447"), ["G3 in both A and B"]),
    (("--shard", "A", "--shards", "A=G1;B=G2", "--share-listen", "tcp/127.0.0.1:7447"), ["G3 are in no shard"]),
    (("--shard", "A", "--shards", "A G1", "--share-listen", "tcp/127.0.0.1:7447"), ["expected NAME=GROUP"]),
    (("--shard", "A", "--shards", SPEC, "--share-listen", "tcp/10.0.0.2:7447"), ["--share-listen", "tcp/127.0.0.1:PORT"]),
    (("--shard", "A", "--shards", SPEC, "--share-connect", "udp/127.0.0.1:7447"), ["--share-connect", "loopback"]),
    (("--shard", "A", "--shards", SPEC, "--share-connect", "tcp/127.0.0.1:70000"), ["--share-connect"]),
    (("--shard", "A", "--shards", SPEC, "--share-listen", "tcp/127.0.0.1:7447", "--barrier-timeout", "0"),
     ["--barrier-timeout", "> 0"]),
    (("--shard", "A", "--shards", SPEC, "--share-listen", "tcp/127.0.0.1:7447", "--assignment", "auto"),
     ["--assignment auto", "--shard"]),
    (("--shard", "A/x", "--shards", SPEC, "--share-listen", "tcp/127.0.0.1:7447"), ["--shard", "letters"]),
    (("--shard", "A", "--shards", SPEC, "--share-listen", "tcp/127.0.0.1:7447", "--share-latency-ms", "-1"),
     ["--share-latency-ms", "[0, 10000]"]),
    (("--share-latency-ms", "20"), ["--share-latency-ms", "only with --shard"]),
    (("--share-key", "00" * 32), ["--share-key", "only with --shard"]),
    (("--shard", "A", "--shards", SPEC, "--share-listen", "tcp/127.0.0.1:7447", "--share-key", "xyz"),
     ["--share-key", "64 hex digits"]),
])
def test_bad_shard_options_are_one_line_input_errors(demo, argv, words):
    with pytest.raises(InputError) as e:
        cli_fly.options_from_args(_args(*argv, "--out", "/tmp/x"), demo)
    msg = str(e.value)
    assert "\n" not in msg and all(w in msg for w in words), msg


def _sharded_mission(path: Path, shards: list, **flight) -> str:
    """demo-uav with a ``flight.shards`` section (and other flight fields): the file's path."""
    import yaml
    d = yaml.safe_load(Path(DEMO).read_text())
    d["flight"].update(shards=shards, **flight)
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    return str(path)


def _mission_args(mission: str, *argv):
    return cli_fly.add_arguments(argparse.ArgumentParser()).parse_args([mission, *argv])


def test_the_mission_names_the_partition_and_each_shards_endpoints(tmp_path):
    path = _sharded_mission(tmp_path / "m.yaml", [
        {"name": "A", "groups": ["G1", "G3"], "listen": ["tcp/127.0.0.1:7447"]},
        {"name": "B", "groups": ["G2"]}], share_latency_ms=30)
    ms = load_mission(path)
    a = cli_fly.options_from_args(_mission_args(path, "--shard", "A", "--out", "/tmp/x"), ms).shard
    b = cli_fly.options_from_args(_mission_args(path, "--shard", "B", "--out", "/tmp/x"), ms).shard
    assert a.spec == b.spec == "A=G1,G3;B=G2" and a.source == b.source == "flight.shards"
    assert (a.listen, a.connect) == (("tcp/127.0.0.1:7447",), ())
    assert (b.listen, b.connect) == ((), ("tcp/127.0.0.1:7447",))       # B dials the shard listed before it
    assert a.share_latency_s == pytest.approx(0.03)                      # flight.share_latency_ms
    # the command line replaces the mission's endpoints, the partition, the latency
    o = cli_fly.options_from_args(_mission_args(path, "--shard", "B", "--share-connect", "tcp/127.0.0.1:9000",
                                                "--share-latency-ms", "10", "--out", "/tmp/x"), ms).shard
    assert o.connect == ("tcp/127.0.0.1:9000",) and o.listen == () and o.share_latency_s == pytest.approx(0.01)
    c = cli_fly.options_from_args(_mission_args(path, "--shard", "C", "--shards", "C=G1,G2,G3", "--out", "/tmp/x"),
                                  ms).shard
    assert c.spec == "C=G1,G2,G3" and c.source == "--shards"
    # without --shard the process flies the whole mission, as before
    assert cli_fly.options_from_args(_mission_args(path, "--out", "/tmp/x"), ms).shard is None


@pytest.mark.parametrize("shards, argv, words", [
    ([{"name": "A", "groups": ["G1", "G3"], "listen": ["tcp/127.0.0.1:7447"]}, {"name": "B", "groups": ["G2"]}],
     ("--shard", "C"), ["--shard C: not one of the mission's shards (flight.shards: A, B)"]),
    ([{"name": "A", "groups": ["G1", "G3"], "listen": ["tcp/10.0.0.2:7447"]}, {"name": "B", "groups": ["G2"]}],
     ("--shard", "B"), ["flight.shards: B's connect", "loopback only unless --share-key"]),
    ([{"name": "A", "groups": ["G1", "G2", "G3"], "listen": ["tcp/127.0.0.1:7447"]}, {"name": "F6", "onboard": True}],
     ("--shard", "F6"), ["an onboard agent in flight.shards", "tvgf agent MISSION --agent F6"]),
])
def test_bad_shard_of_the_mission_is_one_line(tmp_path, shards, argv, words):
    path = _sharded_mission(tmp_path / "m.yaml", shards)
    with pytest.raises(InputError) as e:
        cli_fly.options_from_args(_mission_args(path, *argv, "--out", "/tmp/x"), load_mission(path))
    msg = str(e.value)
    assert "\n" not in msg and all(w in msg for w in words), msg


@pytest.mark.e2e
def test_bad_endpoint_exits_2_with_one_line_and_no_traceback(tmp_path):
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "fly", DEMO, "--shard", "A", "--shards", SPEC,
                        "--share-listen", "tcp/0.0.0.0:7447", "--out", str(tmp_path / "r")], cwd=str(ROOT),
                       env=_env(), capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    err = r.stderr.strip()
    assert err.count("\n") == 0 and "--share-listen" in err and "tcp/127.0.0.1:PORT" in err, err
    assert "Traceback" not in err and not (tmp_path / "r").exists()


# ------------------------------------------------------------------------------ phase samples and clocks
def test_phase_sample_carries_wall_clock_t0_and_offsets():
    raw = encode_phase("A", 3, 9, "formation", ["B"], wall=1.8e9, t0=1.8e9 + 0.5, off={"B": 0.0012})
    got = decode(raw, 4)
    assert got.phase == "formation" and got.seen == ("B",)
    assert got.wall == 1.8e9 and got.t0 == 1.8e9 + 0.5 and got.off == {"B": 0.0012}
    old = decode(encode_phase("A", 3, 9, "armed", []), 4)          # the fields are optional
    assert old.wall is None and old.t0 is None and old.off is None
    for body in (b'{"phase":"armed","seen":[],"wall":NaN}', b'{"phase":"armed","seen":[],"t0":5}',
                 b'{"phase":"armed","seen":[],"t0":"soon"}', b'{"phase":"armed","seen":[],"off":{"B":1e9}}',
                 b'{"phase":"armed","seen":[],"off":{"B/x":0.1}}', b'{"phase":"armed","seen":[],"off":[1]}',
                 b'{"phase":"armed","seen":[],"wall":true}'):
        head = encode_phase("A", 3, 9, "armed", [])
        raw = head[:len(head) - len(b'{"phase":"armed","seen":[]}')] + body
        with pytest.raises(sh.Rejected) as e:
            decode(raw, 4)
        assert e.value.reason == "garbage", body


def _pair(demo, timeout_s=20.0):
    part = Partition.of_mission(SPEC, demo)
    port = _port()
    names = demo.top.follower_names
    a = Share("demo-uav", "A", part, names, demo.dyn.n, listen=[f"tcp/127.0.0.1:{port}"])
    b = Share("demo-uav", "B", part, names, demo.dyn.n, connect=[f"tcp/127.0.0.1:{port}"])
    return a, b


def test_two_sessions_agree_on_t0_and_measure_their_clock_offsets(demo):
    a, b = _pair(demo)
    with a, b:
        async def both():
            await asyncio.gather(a.barrier("connected", 20.0), b.barrier("connected", 20.0))
            await asyncio.gather(a.barrier("formation", 20.0), b.barrier("formation", 20.0))
            t0 = time.time() + 0.5
            a.propose_t0(t0)
            return t0, await b.wait_t0("A", 10.0)
        t0, got = asyncio.run(both())
        assert got == t0
        ca, cb = a.clock(), b.clock()
        assert ca["B"]["n"] > 0 and cb["A"]["n"] > 0
        # one machine, one clock: the one-way offsets are latencies (>= 0 up to rounding), the skew ~0
        for c in (ca["B"], cb["A"]):
            assert -0.005 < c["one_way_min"] < 0.5
        assert "skew" in ca["B"] or "skew" in cb["A"]          # the later one heard the other's report
        for c in (ca["B"], cb["A"]):
            if "skew" in c:
                assert abs(c["skew"]) < 0.05 and c["latency"] >= -0.005
        with pytest.raises(FlightError) as e:                    # nobody proposes: the wait ends, naming A
            asyncio.run(a.wait_t0("B", 0.3))
        assert "shard B" in str(e.value) and "t0" in str(e.value)


def test_phase_sample_carries_the_formation_clock_and_its_offsets():
    got = decode(encode_phase("A", 3, 9, "formation", ["B"], ft=12.5, foff={"B": 0.0021}), 4)
    assert got.ft == 12.5 and got.foff == {"B": 0.0021}
    assert decode(encode_phase("A", 3, 9, "formation", []), 4).ft is None          # optional
    for body in (b'{"phase":"armed","seen":[],"ft":NaN}', b'{"phase":"armed","seen":[],"ft":1e9}',
                 b'{"phase":"armed","seen":[],"ft":"now"}', b'{"phase":"armed","seen":[],"foff":{"B":1e9}}',
                 b'{"phase":"armed","seen":[],"foff":{"B/x":0.1}}', b'{"phase":"armed","seen":[],"ft":true}'):
        head = encode_phase("A", 3, 9, "armed", [])
        raw = head[:len(head) - len(b'{"phase":"armed","seen":[]}')] + body
        with pytest.raises(sh.Rejected) as e:
            decode(raw, 4)
        assert e.value.reason == "garbage", body


def test_two_sessions_follow_each_others_formation_clock(demo, monkeypatch):
    """B's formation clock runs 40 ms ahead of A's: from their keepalives each estimates the skew
    (A: ours - B's = -40 ms, B: +40 ms) within the half round trip; then B's clock jumps another
    30 ms and, once the old samples leave the window, the estimates follow (the drift)."""
    monkeypatch.setattr(sh, "DRIFT_WINDOW_S", 0.6)
    a, b = _pair(demo)
    with a, b:
        async def run():
            await asyncio.gather(a.barrier("connected", 20.0), b.barrier("connected", 20.0))
            now = time.monotonic()
            a.start_formation_clock(now)
            b.start_formation_clock(now - 0.040)               # B's t is 40 ms more than A's
            for k in range(30):
                if k == 15:
                    b.start_formation_clock(now - 0.070)
                a.keepalive(), b.keepalive()
                await asyncio.sleep(0.05)
                a.drain(0.0), b.drain(0.0)
                if k == 14:
                    mid = a.formation_clock(), b.formation_clock()
            return mid, (a.formation_clock(), b.formation_clock())
        (ma, mb), (ea, eb) = asyncio.run(run())
    for (ca, cb), want in (((ma, mb), 0.040), ((ea, eb), 0.070)):
        assert "skew" in ca["B"] and "skew" in cb["A"], (ca, cb)
        for c, sign in ((ca["B"], -1.0), (cb["A"], 1.0)):
            assert 0.0 <= c["uncertainty"] < 0.02 and c["n"] >= 3, c
            assert abs(c["skew"] - sign * want) <= c["uncertainty"] + 0.002, (c, want)
    from gcs.bridge.drift_monitor import DriftMonitor
    mon = DriftMonitor(0.05, demo.top.follower_names, Partition.of_mission(SPEC, demo).owner, "A")
    assert mon.update(1.0, ma) == []                                       # 40 ms + u < 50 ms
    warn = mon.update(2.0, ea)                                             # 70 ms > 50 ms: said once
    assert len(warn) == 1 and "B's formation clock is -7" in warn[0] and "50 ms" in warn[0], warn
    assert mon.update(3.0, ea) == []
    f4 = demo.top.follower_names.index("F4")                              # B's: stamps up to 70 + u ms old more
    assert mon.correction_s[f4] == pytest.approx(0.070 + ea["B"]["uncertainty"], abs=0.003)
    assert mon.correction_s[demo.top.follower_names.index("F1")] == 0.0   # ours
    s = mon.summary()
    assert s["over_bound_t"] == {"B": 2.0} and s["peers"]["B"]["drift_s"] == pytest.approx(-0.030, abs=0.004)


# ------------------------------------------------------------------------------ the flight's side, in process
class _NoVehicles:
    """A transport stand-in: a Flight is built, its phases are not flown (only its barrier is called)."""

    on_event = None

    def close(self):
        pass


def _shard_flight(demo, tmp_path, name="A", timeout_s=0.3):
    from gcs.bridge.flight import Flight
    opt = cli_fly.options_from_args(_args("--shard", name, "--shards", SPEC, "--share-listen",
                                          f"tcp/127.0.0.1:{_port()}", "--barrier-timeout", f"{timeout_s:g}",
                                          "--out", str(tmp_path / name), "--quiet"), demo)
    return Flight(demo, opt, transport=_NoVehicles())


def test_a_shard_flight_holds_only_its_own_vehicles_and_its_barrier_gives_up(demo, tmp_path):
    f = _shard_flight(demo, tmp_path)
    try:
        from gcs.bridge.preflight import certified_loop
        cl = certified_loop(f)                 # the preflight certifies the loop with the shared data's age
        assert cl["shard_of"] == ["A"] * 3 + ["B"] * 3 + ["A"] * 4 and cl["share_latency_s"] == 0.05
        assert cl["certify_groups"] == [0, 2]           # G1, G3: the groups A flies (G2 is certified by B)
        assert sorted(v.name for v in f.vehicles) == sorted(OWN_A)
        assert sorted(f.followers) == [0, 1, 2, 6, 7, 8, 9] and sorted(f.leaders) == [0, 2]
        assert [demo.top.follower_names[i] for i in f.remote_followers] == ["F4", "F5", "F6"]
        assert f.needs == {"F5", "F6"}
        # the distance monitor holds the other shard's followers after our 9 vehicles
        assert f.supervisor.monitor_all.names[9:] == ["F4", "F5", "F6", "L2"]   # B's followers, then B's leader
        t = time.monotonic()
        with pytest.raises(FlightError) as e:          # B never comes: the flight's barrier raises, naming it
            asyncio.run(f._barrier("airborne"))
        assert time.monotonic() - t < 5
        assert "shard A: phase airborne not reached by B within 0.3 s" == str(e.value)
        assert "airborne" not in f.barriers
    finally:
        f.share.close()
        f.rec.close()
        f.tlog.close()


def _remote(demo, p4, v4=(0.0, 0.0, 0.0)):
    """RemoteStates with the other shard's F4 at p4 (mission NED, m) moving at v4 (m/s), now."""
    import numpy as np
    M = demo.top.M
    P, V, st = np.full((M, 3), np.nan), np.full((M, 3), np.nan), np.full(M, np.nan)
    P[3], V[3], st[3] = p4, v4, 0.0
    NL = len(demo.leader_names)                      # demo-uav: L1-L3, all real vehicles
    return sh.RemoteStates({}, P, V, st, np.full((NL, 3), np.nan), np.full((NL, 3), np.nan), np.full(NL, np.nan))


def test_the_other_shards_vehicles_are_seen_by_the_distance_monitor_and_the_safety_filter(demo, tmp_path):
    """Shard A's F1 flies north at 2 m/s towards B's F4 1.6 m ahead (r_min 1.5 m): with F4's shared
    position the safety filter corrects F1 and the supervisor's r_min policy holds F1 once they are
    closer than r_min; without it, neither sees anything."""
    import numpy as np
    from gcs.bridge.formation_loop import FormationLoop, TickResult
    from gcs.bridge.ticker import SafetyStage
    from gcs.bridge.vehicle import SetpointKind
    from gcs.core.design import design
    from gcs.core.safety_filter import SafetyFilter
    f = _shard_flight(demo, tmp_path)
    try:
        M = demo.top.M
        des = design(demo.dyn.A, demo.dyn.B, demo.top, demo.Q, demo.R)
        f.formation_loop = FormationLoop(demo, des.K, demo.x0_leaders, rate_hz=20, duration_s=5, stale_after_s=1.0,
                                         altitude_m=3.0, setpoint="accel", max_velocity_m_s=5.0,
                                         max_acceleration_m_s2=4.0)
        K = len(f.vehicles)
        P = np.array([[100.0 * (j + 1), 0.0, -3.0] for j in range(K)])
        V = np.zeros((K, 3))
        rows_f = np.full(M, -1)
        for i, v in f.followers.items():
            rows_f[i] = f.vehicles.index(v)
            v.setpoint_kind = SetpointKind.FORMATION
        j1 = rows_f[0]
        P[j1], V[j1] = [0.0, 0.0, -3.0], [2.0, 0.0, 0.0]
        has = np.ones(K, dtype=bool)

        def result(fast=0):
            acc = np.full((M, 3), np.nan)
            flown = np.zeros(M, dtype=bool)
            for i in f.followers:
                acc[i], flown[i] = [0.0, 0.0, 0.0], True
            acc[fast] = [2.0, 0.0, 0.0]               # F1 speeds up towards F4
            return TickResult(np.zeros((M, 2)), acc.copy(), acc[:, :2].copy(), np.zeros(M), np.zeros(M),
                              np.zeros(M, dtype=bool), flown, {}, f.formation_loop.leader_ref(0.0), None, acc,
                              np.zeros(M, dtype=bool))
        stage = SafetyStage(f, SafetyFilter(demo.r_min, 4.0, 0.05, 0.2), True)
        f.ticker.remote = None
        res = result()
        stage.tick(0.0, P, V, has, res, rows_f, np.ones(M))
        assert not res.filtered.any()                    # alone, F1 has nobody near it
        f.ticker.remote = _remote(demo, [1.6, 0.0, -3.0])
        res = result()
        stage.tick(0.05, P, V, has, res, rows_f, np.ones(M))
        assert res.filtered[0] and res.setpoint[0, 0] < 2.0, res.setpoint[0]   # braked for B's F4
        assert stage.largest and stage.largest[0][3] == "F4"
        # the distance monitor: F1 1.2 m from B's F4 is below r_min: our F1 holds, the event names both
        f.ticker.remote = _remote(demo, [1.2, 0.0, -3.0])
        Pr, _, _ = f.ticker.remote_rows()                  # B's followers, then B's leader L2 (not heard)
        fresh = np.isfinite(Pr).all(axis=1)
        f.supervisor.check_distances(0.1, P, has, 0.05, True, remote=(Pr, fresh))
        assert f.followers[0].held == "below r_min with F4"
        assert f.supervisor.monitor_all.min_between["value"] == pytest.approx(1.2)
        assert {f.supervisor.monitor_all.min_between["a"], f.supervisor.monitor_all.min_between["b"]} == {"F1", "F4"}
        assert any("F1-F4 (another shard's) 1.20 m < r_min" in e["text"] for e in f.rec.events)
        # B's real leader L2 (its leader key), 1.6 m ahead of A's F7 (G3): the filter brakes F7 for L2,
        # and the monitor names the pair when L2 is 1.3 m from it
        j7 = rows_f[6]
        P[j7], V[j7] = [0.0, 50.0, -3.0], [2.0, 0.0, 0.0]
        f.followers[6].held, f.followers[6].setpoint_kind = None, SetpointKind.FORMATION   # (the geofence held it above)
        rs = f.ticker.remote = _remote(demo, [1000.0, 0.0, -3.0])
        rs.leader_P[1], rs.leader_V[1], rs.leader_stamp[1] = [1.6, 50.0, -3.0], [0.0, 0.0, 0.0], 0.1
        res = result(fast=6)
        stage.tick(0.1, P, V, has, res, rows_f, np.ones(M))
        assert res.filtered[6] and res.setpoint[6, 0] < 2.0, res.setpoint[6]
        assert any(x[2] == "F7" and x[3] == "L2" for x in stage.largest), stage.largest
        rs.leader_P[1] = [1.3, 50.0, -3.0]
        Pr, _, _ = f.ticker.remote_rows()
        f.supervisor.check_distances(0.15, P, has, 0.05, True, remote=(Pr, np.isfinite(Pr).all(axis=1)))
        assert any("F7-L2 (another shard's) 1.30 m < r_min" in e["text"] for e in f.rec.events)
    finally:
        f.share.close()
        f.rec.close()
        f.tlog.close()


def test_a_barrier_gives_up_early_on_a_shard_gone_silent(demo):
    """B was heard (it passed `connected` with A) and then says nothing (killed): A's next barrier ends
    after silent_s, long before its timeout, naming B; a live B that only keeps its keepalives going
    does not trip it."""
    a, b = _pair(demo)
    with a, b:
        async def connected():
            await asyncio.gather(a.barrier("connected", 20.0), b.barrier("connected", 20.0))
        asyncio.run(connected())

        async def slow_b():             # B alive but slow: keepalives at 10 Hz for 1 s, then it arrives
            for _ in range(10):
                b.keepalive()
                await asyncio.sleep(0.1)
            await b.barrier("armed", 10.0)

        async def both():
            return await asyncio.gather(a.barrier("armed", 10.0, silent_s=0.5), slow_b())
        waited, _ = asyncio.run(both())
        assert waited > 0.9                              # it waited for B: slow is not gone
        b.close()                                        # B gone
        t = time.monotonic()
        with pytest.raises(FlightError) as e:
            asyncio.run(a.barrier("airborne", 30.0, silent_s=0.5))
        assert time.monotonic() - t < 5
        msg = str(e.value)
        assert msg.startswith("shard A: phase airborne not reached by B: B silent for") and "gone" in msg, msg


def test_an_unsharded_flight_opens_no_session(demo, tmp_path):
    from gcs.bridge.flight import Flight
    opt = cli_fly.options_from_args(_args("--out", str(tmp_path / "r"), "--quiet"), demo)
    f = Flight(demo, opt, transport=_NoVehicles())
    try:
        assert f.share is None and len(f.vehicles) == 13 and len(f.remote_followers) == 0
        from gcs.bridge.preflight import certified_loop
        assert "shard_of" not in certified_loop(f)
        assert len(f.supervisor.monitor_all.names) == 13
        asyncio.run(f._barrier("connected"))            # a no-op
        assert asyncio.run(f._agree_t0()) is None       # t0 is "now", as before
    finally:
        f.rec.close()
        f.tlog.close()


# ------------------------------------------------------------------------------ flights
def _fleet():
    from gcs.cli.demo import fleet_arguments
    from gcs.cli.fleet_process import FleetProcess
    return FleetProcess(fleet_arguments(DEMO, "px4", 0.0, None, None, []))


def _shard(name: str, fleet, out: Path, endpoint: list[str], *extra, mission: str = DEMO) -> subprocess.Popen:
    """``tvgf fly MISSION --shard NAME`` of demo-uav's split A = G1, G3, B = G2: with ``--shards`` and
    ``endpoint``, or, for a ``mission`` that names its shards (flight.shards), with neither."""
    ms = load_mission(mission)
    urls = fleet.urls_by_name()
    own = OWN_A if name == "A" else set(urls) - OWN_A
    con = [a for v in ms.vehicles if v.agent in own for a in ("--connect", f"{v.agent}={urls[v.agent]}")]
    part = [] if ms.shards else ["--shards", SPEC]
    cmd = [sys.executable, "-m", "gcs.cli", "fly", mission, *con, "--shard", name, *part, *endpoint,
           "--altitude", "3", "--out", str(out), *extra]
    return subprocess.Popen(cmd, cwd=str(ROOT), env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _summary(folder: Path) -> dict:
    return json.loads((folder / "summary.json").read_text())


@pytest.mark.e2e
def test_barrier_timeout_aborts_the_shard_naming_the_missing_one(tmp_path):
    """Shard A alone (B never starts): the connected barrier gives up after --barrier-timeout, the
    flight ends through the finish (nothing armed), exit 1, the last stderr line names B."""
    t_start = time.monotonic()
    with _fleet() as fleet:
        p = _shard("A", fleet, tmp_path / "A", ["--share-listen", f"tcp/127.0.0.1:{_port()}"],
                   "--barrier-timeout", "2")
        out, err = p.communicate(timeout=90)
    assert p.returncode == 1, err[-2000:]
    last = err.strip().splitlines()[-1]
    assert "phase connected not reached by B within 2 s" in last, last
    s = _summary(tmp_path / "A")
    assert s["status"] == "aborted" and s["armed_at_end"] == [] and "not reached by B" in s["error"]
    assert s["shard"]["name"] == "A" and "connected" not in s["shard"]["barriers_s"]
    assert time.monotonic() - t_start < 60


def _wait_event(folder: Path, text: str, timeout: float) -> bool:
    ev = folder / "events.jsonl"
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if ev.exists() and text in ev.read_text():
            return True
        time.sleep(0.2)
    return False


@pytest.mark.e2e
def test_two_shards_fly_demo_uav_over_zenoh(tmp_path):
    t_start = time.monotonic()
    port = _port()
    key = tmp_path / "share.key"                    # signed shared data (--share-key @FILE; never printed)
    key.write_text("5a" * 32)
    with _fleet() as fleet:
        a = _shard("A", fleet, tmp_path / "A", ["--share-listen", f"tcp/127.0.0.1:{port}"], "--duration", "15",
                   "--barrier-timeout", "30", "--share-key", f"@{key}")
        b = _shard("B", fleet, tmp_path / "B", ["--share-connect", f"tcp/127.0.0.1:{port}"], "--duration", "15",
                   "--barrier-timeout", "30", "--share-key", f"@{key}")
        outs = {n: p.communicate(timeout=150) for n, p in (("A", a), ("B", b))}
    wall = time.monotonic() - t_start
    assert a.returncode == 0, outs["A"][1][-3000:] + outs["A"][0][-3000:]
    assert b.returncode == 0, outs["B"][1][-3000:] + outs["B"][0][-3000:]
    sa, sb = _summary(tmp_path / "A"), _summary(tmp_path / "B")
    ms = load_mission(DEMO)
    assert sa["shard"]["signed"] and sb["shard"]["signed"] and sa["shard"]["agreed"]["signed"]
    # the formation clocks followed through the formation (1-Hz keepalives): one machine, no drift
    for me, peer in (("A", "B"), ("B", "A")):
        fc = _summary(tmp_path / me)["shard"]["formation_clock"]
        assert fc["over_bound_t"] == {} and fc["peers"][peer]["n"] >= 5, fc
        assert fc["peers"][peer]["max_abs_skew_s"] < 0.005 and fc["peers"][peer]["max_uncertainty_s"] < 0.02, fc
    for n in ("A", "B"):                             # every sample checked, none failed; the key nowhere
        dropped = _summary(tmp_path / n)["shard"]["counters"]["dropped"]
        assert not dropped.get("bad signature") and not dropped.get("unsigned"), dropped
        assert "5a5a5a5a" not in (tmp_path / n / "summary.json").read_text() + outs[n][0] + outs[n][1]
    # every follower flown by exactly one shard, each within the mission's tolerance
    own = sa["shard"]["own_followers"] + sb["shard"]["own_followers"]
    assert sorted(own) == sorted(ms.top.follower_names)
    errs = {**sa["final_position_error"], **sb["final_position_error"]}
    assert set(errs) == set(ms.top.follower_names)
    assert all(e is not None and e <= sa["tolerance"] for e in errs.values()), errs
    assert sa["formation_reached"] and sb["formation_reached"]
    assert sa["shard"]["needs"] == ["F5", "F6"] and sb["shard"]["needs"] == ["F1", "F2"]
    # each hover preflight had the other shard's followers as measured (their hover states, offered at
    # the entry barrier), not as slot states, and certified its own groups (A: G1, G3; B: G2)
    for n, own_g, theirs in (("A", {"G1", "G3"}, {"F4", "F5", "F6", "L2"}),
                             ("B", {"G2"}, {"F1", "F2", "F3", "F7", "F8", "F9", "F10", "L1", "L3"})):
        hv = json.loads((tmp_path / n / "preflight-hover.json").read_text())
        assert set(hv["measured"]["remote_measured"]) == theirs and hv["measured"]["remote_at_slot"] == [], hv["measured"]
        xs = np.array(hv["measured"]["x_init"])
        idx = [ms.top.follower_names.index(a) for a in theirs if a.startswith("F")]
        slot = ms.x0_leaders[ms.top.group_of] + ms.formation.h(0.0)
        assert np.abs(xs[idx] - slot[idx]).max() > 1e-6          # measured, so not exactly on the slots
        done = {g["name"] for g in hv["groups"] if g["guarantee_method"] != "not certified here"}
        assert done == own_g, (n, done)
    # one t0 for both (the coordinator A's), both formation clocks started within one tick of it
    period = 1.0 / sa["rate"]
    assert sa["shard"]["t0_wall"] == sb["shard"]["t0_wall"]
    assert sa["shard"]["t0_source"] == "proposed" and sb["shard"]["t0_source"] == "from shard A"
    assert abs(sa["shard"]["formation_start_wall"] - sb["shard"]["formation_start_wall"]) < period
    assert abs(sa["shard"]["formation_start_wall"] - sa["shard"]["t0_wall"]) < period
    assert sa["shard"]["t0_skew_correction_s"] == 0.0 and abs(sb["shard"]["t0_skew_correction_s"]) < 0.05
    # the clock offsets are recorded (one machine: the skew is ~0)
    for s, peer in ((sa, "B"), (sb, "A")):
        c = s["shard"]["clock"][peer]
        assert c["n"] > 0 and c["one_way_min"] is not None
        if "skew" in c:
            assert abs(c["skew"]) < 0.05
        assert set(s["shard"]["barriers_s"]) == {"connected", "armed", "airborne", "entry", "formation", "finish"}
        assert s["link"]["setpoint_gaps_over_100ms"] == 0, s["link"]["setpoint_gap_max"]
        assert s["shard"]["stale_rule"] == {} and s["shard"]["silent_peers_t"] == {}
        assert s["shard"]["remote_age_s"]["never"] == 0 and s["shard"]["remote_age_s"]["p99"] < 1.0
        cnt = s["shard"]["counters"]
        assert cnt["published"] > 0 and cnt["accepted"] > 0 and cnt["dropped"] == {}
        assert s["armed_at_end"] == [] and s["failsafes"] == []
        assert s["preflight"]["hover"]["ok"] and s["shard"]["share_latency_certified_s"] == 0.05
    # the distance monitor saw the other shard's followers too (pairs across shards)
    assert sa["min_distance"]["groups"]["G2"]["value"] is not None
    # tvgf report: the two shards' run folders (here: the folder holding them) merged, figures over all vehicles
    t_rep = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "report", str(tmp_path), "--no-ideal", "--json"],
                       cwd=str(ROOT), env=_env(), capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    rep = json.loads(r.stdout)
    assert len(rep["shards"]) == 2 and all(Path(f).stat().st_size > 10_000 for f in rep["figures"])
    assert (tmp_path / "report" / "flight-trajectories.png").exists()
    worst = max(sa["final_position_error_max"], sb["final_position_error_max"])
    assert abs(rep["flight"]["final_position_error_max"] - worst) < 0.1, (rep["flight"], worst)
    assert set(rep["flight"]["min_distance"]) == {"G1", "G2", "G3", "between_groups"}
    one = subprocess.run([sys.executable, "-m", "gcs.cli", "report", str(tmp_path / "B"), "--no-ideal"],
                         cwd=str(ROOT), env=_env(), capture_output=True, text=True, timeout=120)
    assert one.returncode == 2 and "give every shard's run folder" in one.stderr
    rep_s = time.monotonic() - t_rep
    print(f"\ntwo shards: wall {wall:.1f} s (+ report {rep_s:.1f} s); start skew {1e3 * abs(sa['shard']['formation_start_wall'] - sb['shard']['formation_start_wall']):.2f} ms;"
          f" clock {sa['shard']['clock']['B']} / {sb['shard']['clock']['A']}; age p99 "
          f"{sa['shard']['remote_age_s']['p99']:.4f} / {sb['shard']['remote_age_s']['p99']:.4f} s; loop p99 "
          f"{sa['loop']['period_p99']:.4f} / {sb['loop']['period_p99']:.4f} s; setpoint gap max "
          f"{sa['link']['setpoint_gap_max']:.3f} / {sb['link']['setpoint_gap_max']:.3f} s")
    assert wall < 120


def _main_mode(url: str, sysid: int, timeout: float) -> int | None:
    """PX4 main mode of vehicle ``sysid`` from its next HEARTBEAT, heard on a new link of ours."""
    from pymavlink import mavutil
    m = mavutil.mavlink_connection(url, source_system=250, source_component=190)
    try:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m.mav.heartbeat_send(6, 8, 0, 0, 0)        # GCS, invalid autopilot: so the vehicle answers us
            hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if hb is not None and hb.get_srcSystem() == sysid:
                return (hb.custom_mode >> 16) & 0xFF
        return None
    finally:
        m.close()


@pytest.mark.e2e
def test_a_killed_shard_leaves_the_other_on_the_stale_rule_and_its_vehicles_to_their_failsafe(tmp_path):
    """Flown from a mission that names its shards and their endpoints (flight.shards): each process
    is given only --shard NAME."""
    t_start = time.monotonic()
    port = _port()
    mission = _sharded_mission(tmp_path / "demo-uav-shards.yaml", [
        {"name": "A", "groups": ["G1", "G3"], "listen": [f"tcp/127.0.0.1:{port}"]}, {"name": "B", "groups": ["G2"]}])
    with _fleet() as fleet:
        a = _shard("A", fleet, tmp_path / "A", [], "--duration", "14", "--barrier-timeout", "40",
                   "--land-timeout", "20", mission=mission)
        b = _shard("B", fleet, tmp_path / "B", [], "--duration", "14", "--barrier-timeout", "40", mission=mission)
        try:
            assert _wait_event(tmp_path / "B", "formation started", 90), "B never started its formation"
            time.sleep(4.0)
            b.send_signal(signal.SIGKILL)
            t_kill = time.monotonic()
            b.wait(10)
            # B's vehicles: nobody streams their setpoints any more; after COM_OF_LOSS_T (1 s) PX4 leaves
            # OFFBOARD on its own (the offboard-loss failsafe): F4 seen outside OFFBOARD within 10 s
            v = next(x for x in fleet.vehicles if x["name"] == "F4")
            mode = None
            end = time.monotonic() + 10.0
            while time.monotonic() < end:
                mode = _main_mode(fleet.url(fleet.vehicles.index(v)), int(v["sysid"]), 2.0)
                if mode is not None and mode != 6:
                    break
                time.sleep(0.5)
            assert mode is not None and mode != 6, f"F4 still in OFFBOARD (main mode {mode})"
            out, err = a.communicate(timeout=90)
        finally:
            for p in (a, b):
                if p.poll() is None:
                    p.kill()
                    p.wait()
    wall = time.monotonic() - t_start
    assert a.returncode == 1, err[-3000:]
    last = err.strip().splitlines()[-1]
    # the finish barrier does not wait its 40 s: B has been silent since the kill (> 3 s), it is gone
    assert "phase finish not reached by B: B silent for" in last and "its process gone?" in last, last
    assert time.monotonic() - t_kill < 40
    s = _summary(tmp_path / "A")
    assert s["status"] == "aborted" and "not reached by B" in s["error"]
    assert s["shard"]["partition_from"] == "flight.shards" and s["shard"]["partition"] == SPEC
    assert s["shard"]["listen"] == [f"tcp/127.0.0.1:{port}"] and s["shard"]["connect"] == []
    # the stale rule: F9 (G3) listens to F5, F6 (G2, shard B): it dropped G2's zero-sum set whole
    rule = s["shard"]["stale_rule"]
    assert rule.get("F9", {}).get("groups") == ["G2"], rule
    assert set(rule) == {"F9"}                     # F4 (G2 <- G1) is B's: nobody else here listens to B
    assert 0 < rule["F9"]["first_t"] < s["duration"]
    assert s["final_position_error"]["F9"] is not None and s["final_error_group"]["G1"] <= s["tolerance"]
    assert s["armed_at_end"] == [] and all(s["landed_at_end"].values())
    ev = (tmp_path / "A" / "events.jsonl").read_text()
    assert "stale rule: drops the whole set of group(s) G2" in ev
    assert "shard B: nothing received for" in ev                      # the run folder says what happened
    assert 0 < s["shard"]["silent_peers_t"]["B"] < s["duration"] and s["shard"]["last_heard_s_ago"]["B"] > 4
    print(f"\nshard killed: wall {wall:.1f} s; F9 dropped G2 {rule['F9']['first_t']:.2f} s into the formation, "
          f"A exited {time.monotonic() - t_kill:.1f} s after the kill")
    assert wall < 120


# ------------------------------------------------------------------ the skew checked, the age measured against the certified
def test_clock_check_bounds_the_skew_estimate_by_half_the_round_trip(demo):
    """Two shards on loopback exchange phase samples: the two-way estimate's error bound (its
    latency, well under a millisecond here) fits a 50-ms certificate and not a zero one."""
    from gcs.bridge.share import Partition, Share
    port = _port()
    names, part = demo.top.follower_names, Partition.of_mission(SPEC, demo)
    a = Share("demo-uav", "A", part, names, demo.dyn.n, listen=[f"tcp/127.0.0.1:{port}"])
    b = Share("demo-uav", "B", part, names, demo.dyn.n, connect=[f"tcp/127.0.0.1:{port}"])
    with a, b:
        async def both():
            await asyncio.gather(a.barrier("connected", 10.0), b.barrier("connected", 10.0))
            await asyncio.gather(a.barrier("armed", 10.0), b.barrier("armed", 10.0))
        asyncio.run(both())
        ca, cb = a.clock_check(0.05)["B"], b.clock_check(0.05)["A"]
        assert ca["two_way"] and cb["two_way"] and ca["ok"] and cb["ok"]
        assert 0.0 < ca["uncertainty_s"] < 0.05
        assert a.clock_check(0.0)["B"]["ok"] is False


class _Stub:
    def __init__(self, **kw):
        self.__dict__.update(kw)


def test_a_clock_known_worse_than_the_certified_latency_refuses_the_formation():
    """Flight._agree_t0 after the formation barrier: a peer whose clock is known to +-80 ms only
    against a 50-ms certificate: FlightError in one line naming it, before any t0 is proposed."""
    from gcs.bridge.flight import Flight
    from gcs.bridge.options import ShardOptions
    from gcs.errors import FlightError
    proposed = []
    share = _Stub(label="shard A", propose_t0=proposed.append, offer_states=lambda states: None,
                  clock_check=lambda bound: {"B": {"uncertainty_s": 0.08, "two_way": True, "ok": 0.08 <= bound}})

    async def barrier(phase):
        return None
    f = _Stub(share=share, opt=_Stub(shard=ShardOptions("A", SPEC, share_latency_s=0.05)),
              partition=_Stub(shards=("A", "B")), shard_record={}, _barrier=barrier)
    with pytest.raises(FlightError) as e:
        asyncio.run(Flight._agree_t0(f))
    msg = str(e.value)
    assert msg.startswith("shard A: the clock of B is known to +-80.0 ms only (two-way estimate)"), msg
    assert "--share-latency-ms 50" in msg and "\n" not in msg
    assert proposed == [] and f.shard_record["clock_check"]["B"]["ok"] is False


def test_remote_data_older_than_certified_is_counted_and_said_once():
    """Ticker._share: the needed remote z_j aged 40, 120 and 130 ms against a certified 100 ms (50 ms
    + one 50-ms period = 2 ticks): two counted, one warning naming the oldest; the stale rule is not
    involved (stale_after 1 s)."""
    import numpy as np
    from gcs.bridge.options import ShardOptions
    from gcs.bridge.ticker import Ticker
    events = []
    stamps = iter([np.array([0.96, 0.88]), np.array([0.87, 0.96])])
    share = _Stub(publish=lambda *a: None, silence=lambda: {},
                  drain=lambda t: _Stub(stamp=next(stamps), shared={}))
    f = _Stub(share=share, formation_loop=_Stub(own_shared=lambda *a: {}), vehicles=[],
              opt=_Stub(rate_hz=20.0, period_s=0.05, stale_after_s=1.0, shard=ShardOptions("A", SPEC, share_latency_s=0.05)),
              ms=_Stub(top=_Stub(follower_names=("F1", "F2"))), needs={"F1", "F2"}, drift=None,
              event=lambda kind, text, *a: events.append((kind, text)))
    tk = Ticker(f)
    assert tk.remote_age_certified_s == pytest.approx(0.1)
    tk._share(1.0, None, None, None, None)
    tk._share(1.0, None, None, None, None)
    assert tk.remote_over_certified == 2
    warns = [t for k, t in events if k == "warn"]
    assert len(warns) == 1 and "120 ms old at t=1.00 s, older than the certified 100 ms" in warns[0], warns
    # a peer whose formation clock has drifted 30 ms behind ours (+-5 ms): its 90-ms-old stamps may be
    # 125 ms old; the count adds the drift monitor's age correction (gcs.bridge.drift_monitor)
    from gcs.bridge.drift_monitor import DriftMonitor
    f.drift = DriftMonitor(0.05, ("F1", "F2"), {"F1": "B", "F2": "A"}, "A")
    f.drift.update(2.0, {"B": {"skew": -0.030, "uncertainty": 0.005}})
    share.drain = lambda t: _Stub(stamp=np.array([0.91, 0.91]), shared={})
    tk._share(1.0, None, None, None, None)
    assert tk.remote_over_certified == 3                  # F1 (B's): 90 + 35 ms > 100; F2 (ours): 90 ms
