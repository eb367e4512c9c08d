"""The shard data plane (gcs.bridge.share): the codec, every rejection, the phase barrier, and two
real processes on 127.0.0.1 flying demo-uav's followers split by groups over Zenoh.

The two-process test (``e2e``) runs this file as a worker script (``python3 tests/test_bridge_share.py
worker CONFIG``): each worker runs a FormationLoop for its own groups, publishes its agents' shared
states and steps on the other's, in lockstep per tick; their u_i must equal one FormationLoop for
all followers. Then one worker is killed and the other's agents must apply the stale rule.
"""
from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "missions" / "demo-uav.yaml"
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from gcs.bridge import share as sh  # noqa: E402
from gcs.bridge.share import Partition, Rejected, Share, decode, encode_agent, encode_batch, encode_phase  # noqa: E402
from gcs.errors import FlightError, InputError  # noqa: E402

NAMES = [f"F{i + 1}" for i in range(10)]
GROUPS = ["G1", "G2", "G3"]
FOLLOWERS = [NAMES[0:3], NAMES[3:6], NAMES[6:10]]
PART = Partition.parse("A=G1,G3;B=G2", GROUPS, FOLLOWERS)
SPLIT = "A=G1,G3;B=G2"          # both directions cross: G1 -> G2 (F1, F2 -> F4), G2 -> G3 (F5, F6 -> F9)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def recv():
    """Shard B with no endpoints at all: samples are given to it with feed()."""
    s = Share("demo-uav", "B", PART, NAMES, 4)
    yield s
    s.close()


def _key(agent):
    return sh.key_agent("demo-uav", agent)


def _good(sender="A", seq=5, stamp=1.0, z=(0.1, -0.2, 0.3, 0.0), p=(1.0, 2.0, -10.0), v=(0.5, 0.0, 0.0), epoch=7):
    return encode_agent(sender, epoch, seq, stamp, np.array(z), np.array(p), np.array(v))


# ------------------------------------------------------------------------------------------ codec
finite = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)
names = st.from_regex(r"\A[A-Za-z0-9_.-]{1,64}\Z")


@settings(deadline=None)          # a shared, loaded machine: no per-example time limit
@given(sender=names, epoch=st.integers(0, 2**64 - 1), seq=st.integers(0, 2**64 - 1),
       stamp=st.floats(-1e6, 1e6, allow_nan=False), n=st.integers(1, 12), data=st.data())
def test_agent_payload_round_trips(sender, epoch, seq, stamp, n, data):
    z = np.array(data.draw(st.lists(finite, min_size=n, max_size=n)))
    p = np.array(data.draw(st.lists(finite, min_size=3, max_size=3)))
    v = np.array(data.draw(st.lists(st.floats(-199, 199), min_size=3, max_size=3)))
    got = decode(encode_agent(sender, epoch, seq, stamp, z, p, v), n)
    assert isinstance(got, sh.AgentSample)
    assert (got.sender, got.epoch, got.seq, got.stamp) == (sender, epoch, seq, stamp)
    np.testing.assert_array_equal(got.z, z)
    np.testing.assert_array_equal(got.p, p)
    np.testing.assert_array_equal(got.v, v)
    with pytest.raises(Rejected) as e:            # another state size is refused
        decode(encode_agent(sender, epoch, seq, stamp, z, p, v), n + 1)
    assert e.value.reason == "size"


@settings(deadline=None)
@given(phase=st.sampled_from(sh.PHASES), seen=st.lists(names, max_size=5, unique=True))
def test_phase_payload_round_trips(phase, seen):
    got = decode(encode_phase("A", 3, 9, phase, seen), 4)
    assert isinstance(got, sh.PhaseSample)
    assert (got.sender, got.epoch, got.seq, got.phase, set(got.seen)) == ("A", 3, 9, phase, set(seen))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(blob=st.binary(max_size=200))
def test_garbage_is_rejected_never_raised(recv, blob):
    """Random bytes: decode raises only Rejected; feed() never raises and never accepts them."""
    try:
        decode(blob, 4)
    except Rejected:
        pass
    before = recv.accepted
    recv.feed(_key("F1"), blob, 1.0)
    assert recv.accepted == before or decode(blob, 4)     # accepted only if it really is a valid sample


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(pos=st.integers(0, 10_000), byte=st.integers(0, 255), cut=st.integers(0, 200))
def test_mutated_payloads_are_rejected_or_valid(recv, pos, byte, cut):
    """A valid payload with one byte changed or truncated: either a Rejected or a sample whose values
    are all finite and in range (nothing else gets into the loop)."""
    raw = bytearray(_good())
    raw[pos % len(raw)] = byte
    raw = bytes(raw[:len(raw) - cut % 8]) if cut % 3 == 0 else bytes(raw)
    try:
        got = decode(raw, 4)
    except Rejected:
        return
    if isinstance(got, sh.AgentSample):
        assert math.isfinite(got.stamp) and np.isfinite(np.r_[got.z, got.p, got.v]).all()
        assert np.abs(got.p).max() <= sh.BOUND_POSITION_M and np.abs(got.v).max() <= sh.BOUND_SPEED_M_S


record = st.tuples(names, st.floats(-1e6, 1e6, allow_nan=False), st.lists(finite, min_size=4, max_size=4),
                   st.lists(finite, min_size=3, max_size=3), st.lists(st.floats(-199, 199), min_size=3, max_size=3))


@settings(deadline=None)
@given(records=st.lists(record, max_size=30), seq=st.integers(0, 2**64 - 1))
def test_batch_payload_round_trips(records, seq):
    got = decode(encode_batch("B", 2, seq, 4, records), 4)
    assert isinstance(got, sh.BatchSample) and (got.sender, got.epoch, got.seq) == ("B", 2, seq)
    assert [a for a, _ in got.records] == [r[0] for r in records]
    for (a, stamp, z, p, v), (_, rec) in zip(records, got.records):
        assert rec.stamp == stamp and rec.z.tolist() == z and rec.p.tolist() == p and rec.v.tolist() == v


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(pos=st.integers(0, 10_000), byte=st.integers(0, 255), cut=st.integers(0, 60))
def test_mutated_batches_are_rejected_or_valid_record_by_record(recv, pos, byte, cut):
    raw = bytearray(encode_batch("A", 1, 3, 4, [("F1", 1.0, [0, 1, 2, 3], [1, 2, 3], [0, 0, 1]),
                                                ("F2", 1.0, [0, 0, 0, 0], [4, 5, 6], [1, 0, 0])]))
    raw[pos % len(raw)] = byte
    raw = bytes(raw[:len(raw) - cut]) if cut < 20 else bytes(raw)
    try:
        got = decode(raw, 4)
    except Rejected:
        return
    for _, rec in getattr(got, "records", []):
        assert isinstance(rec, Rejected) or (np.isfinite(np.r_[rec.z, rec.p, rec.v]).all() and math.isfinite(rec.stamp))
    recv.feed(sh.key_batch("demo-uav", "A"), raw, 1.0)         # never raises


def test_a_batch_is_checked_record_by_record(recv):
    """A batch from A: F1 accepted, F2's NaN dropped alone, F4 (B's, i.e. ours) refused; a batch on
    another shard's key, or broken in its structure, is dropped whole."""
    recs = [("F1", 1.0, [0.1, 0, 0, 0], [1, 2, 3], [0, 0, 0]), ("F2", 1.0, [math.nan, 0, 0, 0], [1, 2, 3], [0, 0, 0]),
            ("F4", 1.0, [0, 0, 0, 0], [1, 2, 3], [0, 0, 0]), ("F99", 1.0, [0, 0, 0, 0], [1, 2, 3], [0, 0, 0])]
    good = encode_batch("A", 1, 4, 4, recs)
    recv.feed(sh.key_batch("demo-uav", "A"), good, 1.0)
    assert recv.accepted == 1 and dict(recv.dropped) == {"non-finite": 1, "not owner": 1, "unknown agent": 1}
    assert set(recv.drain(1.0).shared) == {0}
    recv.dropped.clear()
    assert _reason(recv, sh.key_batch("demo-uav", "B"), encode_batch("A", 1, 5, 4, recs[:1])) == "not owner"
    assert _reason(recv, sh.key_batch("demo-uav", "A"), good[:-1]) == "size"                  # truncated
    assert _reason(recv, sh.key_batch("demo-uav", "A"), good + b"\0") == "size"              # trailing bytes
    assert _reason(recv, sh.key_batch("demo-uav", "A"), encode_batch("A", 1, 6, 3, [])) == "size"   # n = 3
    bad_name = encode_batch("A", 1, 7, 4, [("F\u00e9", 1.0, [0] * 4, [0] * 3, [0] * 3)])
    assert _reason(recv, sh.key_batch("demo-uav", "A"), bad_name) == "garbage"
    huge = good[:sh._HEAD.size + 1] + sh._COUNT.pack(60000) + good[sh._HEAD.size + 1 + 2:]
    assert _reason(recv, sh.key_batch("demo-uav", "A"), huge) == "size"
    kept = decode(good, 4, keep={"F1"}).records                 # only the records we use are decoded
    assert [type(r).__name__ for _, r in kept] == ["AgentSample", "Rejected", "Rejected", "Rejected"]
    assert {r.reason for _, r in kept[1:]} == {"not needed"}
    recv.dropped.clear()
    recv.feed(sh.key_batch("demo-uav", "A"), good, 1.0)                      # the same batch again
    assert recv.accepted == 1 and recv.dropped["old sequence"] == 1           # F1 at seq 4 once only


def _reason(recv, key, payload, t=1.0):
    before = dict(recv.dropped)
    acc = recv.accepted
    recv.feed(key, payload, t)
    diff = {k: v - before.get(k, 0) for k, v in recv.dropped.items() if v != before.get(k, 0)}
    assert recv.accepted == acc, "a bad sample was accepted"
    assert sum(diff.values()) == 1, diff
    return next(iter(diff))


def test_every_rejection_is_dropped_and_counted(recv):
    head = sh._HEAD
    good = _good()
    assert _reason(recv, _key("F1"), b"") == "garbage"
    assert _reason(recv, _key("F1"), b"XXXX" + good[4:]) == "garbage"                   # magic
    assert _reason(recv, _key("F1"), good[:4] + bytes([2]) + good[5:]) == "schema"      # schema 2
    assert _reason(recv, _key("F1"), good[:-1]) == "size"                               # truncated
    assert _reason(recv, _key("F1"), good + b"\0") in ("size", "garbage")               # longer
    assert _reason(recv, _key("F1"), _good(z=(0.0, 0.0, 0.0))) == "size"                # n = 3, not 4
    assert _reason(recv, _key("F1"), good[:5] + bytes([9]) + good[6:]) == "garbage"     # kind 9
    for bad in (dict(z=(math.nan, 0, 0, 0)), dict(p=(0, math.inf, 0)), dict(v=(0, 0, -math.inf)),
                dict(stamp=math.nan)):
        assert _reason(recv, _key("F1"), _good(**bad)) == "non-finite"
    for bad in (dict(p=(2e5, 0, 0)), dict(v=(0, 250.0, 0)), dict(z=(0, 0, 0, 1e7))):
        assert _reason(recv, _key("F1"), _good(**bad)) == "range"
    assert _reason(recv, _key("F11"), good) == "unknown agent"
    assert _reason(recv, _key("F4"), _good(sender="A")) == "not owner"      # F4 is B's: A cannot speak for it
    assert _reason(recv, _key("F1"), _good(sender="C")) == "not owner"      # no such shard
    assert _reason(recv, _key("F4"), _good(sender="B")) == "own agent"      # our own agent, from outside
    assert _reason(recv, _key("F1"), _good(stamp=1.6), t=1.0) == "future stamp"   # would never go stale
    assert _reason(recv, "tvgf/other/agent/F1", good) == "garbage"          # not this mission's key
    # sequence numbers: accepted once, then the same or older is dropped; gaps counted as lost
    recv.feed(_key("F1"), _good(seq=10), 1.0)
    assert recv.accepted == 1 and recv.lost == 0
    assert _reason(recv, _key("F1"), _good(seq=10)) == "old sequence"
    assert _reason(recv, _key("F1"), _good(seq=3)) == "old sequence"
    recv.feed(_key("F1"), _good(seq=13, stamp=1.1), 1.2)
    assert recv.accepted == 2 and recv.lost == 2
    recv.feed(_key("F1"), _good(seq=0, epoch=8, stamp=1.15), 1.2)          # a restarted sender: new epoch
    assert recv.accepted == 3
    # phases: a shard speaks only for itself, on its own key
    assert _reason(recv, sh.key_phase("demo-uav", "A"), encode_phase("B", 1, 1, "armed", [])) == "not owner"
    assert _reason(recv, sh.key_phase("demo-uav", "A"), encode_phase("A", 1, 1, "armed", [])[:-3]) == "garbage"
    bad_phase = head.pack(sh.MAGIC, sh.SCHEMA, sh.KIND_PHASE, 0, 1, 1, 2, math.nan) + b"A" + b'{"phase":"x","seen":[]}'
    assert _reason(recv, sh.key_phase("demo-uav", "A"), bad_phase) == "garbage"
    recv.feed(sh.key_phase("demo-uav", "A"), encode_phase("A", 1, 1, "armed", ["B"]), 0.0)
    assert recv.phases() == {"A": "armed"}
    # what drain returns: the newest accepted F1 state, stamped with its own measurement time
    rs = recv.drain(1.2)
    assert set(rs.shared) == {0} and rs.shared[0].stamp == 1.15
    np.testing.assert_array_equal(rs.P[0], [1.0, 2.0, -10.0])
    assert np.isnan(rs.P[1:]).all() and np.isnan(rs.stamp[1:]).all()
    c = recv.counters()
    assert c["accepted"] == 4 and c["dropped"]["not owner"] == 3 and c["received"] == sum(c["dropped"].values()) + 4


def test_a_shard_needs_only_its_agents_cross_shard_in_neighbours():
    from gcs.mission.loader import load_mission
    ms = load_mission(DEMO)
    part = Partition.of_mission(SPLIT, ms)
    own_a, needs_a = part.plan("A", ms.top)
    own_b, needs_b = part.plan("B", ms.top)
    assert own_a.tolist() == [True] * 3 + [False] * 3 + [True] * 4 and (own_a ^ own_b).all()
    assert needs_a == {"F5", "F6"} and needs_b == {"F1", "F2"}        # the two zero-sum inter-group pairs
    assert Partition.of_mission("A=G1;B=G2;C=G3", ms).plan("C", ms.top)[1] == {"F5", "F6"}


def test_not_needed_agents_are_ignored():
    with Share("demo-uav", "A", PART, NAMES, 4, needs={"F5", "F6"}) as s:
        s.feed(_key("F4"), _good(sender="B"), 1.0)
        s.feed(_key("F5"), _good(sender="B"), 1.0)
        assert s.accepted == 1 and s.dropped["not needed"] == 1


def test_partitions_and_endpoints_are_checked():
    assert PART.agents_of("B") == ["F4", "F5", "F6"]
    for bad in ("A=G1;B=G2", "A=G1,G2;B=G2,G3", "A=G1,G2,G3,G4", "A=G1;A=G2,G3", "G1,G2,G3", "A b=G1,G2,G3"):
        with pytest.raises(InputError):
            Partition.parse(bad, GROUPS, FOLLOWERS)
    for ep in ("tcp/0.0.0.0:7447", "udp/127.0.0.1:7447", "tcp/192.168.1.2:7447", "tcp/127.0.0.1:0", "tcp/localhost:1"):
        with pytest.raises(InputError):
            sh.zenoh_config(listen=[ep])
    with pytest.raises(InputError):
        Share("demo-uav", "C", PART, NAMES, 4)


@pytest.mark.parametrize("loop_kind", ["reference", "measured"])
def test_own_shared_is_what_the_step_shares(demo_K, loop_kind):
    """FormationLoop.own_shared (what a shard publishes before its step) equals the z_i the step
    itself shares, for the followers with a measurement, in both loops, across a re-anchoring."""
    from gcs.bridge.formation_loop import FormationLoop
    ms, kpath = demo_K
    loop = FormationLoop(ms, np.load(kpath), ms.x0_leaders, rate_hz=RATE, duration_s=5, stale_after_s=STALE,
                         altitude_m=10.0, setpoint="pva" if loop_kind == "reference" else "accel",
                         max_velocity_m_s=5.0, max_acceleration_m_s2=4.0, loop=loop_kind)
    M, N, n = ms.top.M, ms.top.N, ms.dyn.n
    for k in range(25):
        t, X, P, V = _inputs(ms, loop, k)
        stamp = np.where(np.arange(M) % 3 == 0, np.nan, t - 0.01 * (k % 2))
        mine = loop.own_shared(t, X, stamp)
        loop.step(t, X, stamp, np.zeros(N, bool), np.full((N, n), np.nan), np.full(N, np.nan),
                  np.ones(M, bool), P, V, np.full(M, 1.8))
        assert set(mine) == set(loop.shared) == set(np.flatnonzero(~np.isnan(stamp)).tolist())
        for i, s in mine.items():
            assert s.stamp == loop.shared[i].stamp
            np.testing.assert_array_equal(s.z, loop.shared[i].z)
    if loop_kind == "reference":
        assert loop.anchored[[1, 4]].tolist() == [2, 2]      # counted once per tick, not twice


# ------------------------------------------------------------------------------------------ two sessions, one process
def test_real_leaders_are_shared_on_their_leader_keys_by_the_shard_that_flies_them():
    """A flies L1, L3 (G1, G3), B flies L2: B's published L2 reaches A's leader arrays, A's own
    leaders are never taken from the wire, and a leader sample from a shard that does not fly it,
    or for an unknown leader, is dropped and counted."""
    port = _free_port()
    leaders = [("L1", "G1"), ("L2", "G2"), ("L3", "G3")]
    a = Share("demo-uav", "A", PART, NAMES, 4, listen=[f"tcp/127.0.0.1:{port}"], leaders=leaders)
    b = Share("demo-uav", "B", PART, NAMES, 4, connect=[f"tcp/127.0.0.1:{port}"], leaders=leaders)
    try:
        assert a.own_leaders == [0, 2] and b.own_leaders == [1]
        async def both():
            return await asyncio.gather(a.barrier("connected", 20.0), b.barrier("connected", 20.0))
        asyncio.run(both())
        X = np.arange(12, dtype=float).reshape(3, 4)
        P = np.array([[0.0, 0.0, -3.0], [0.0, 25.0, -3.0], [0.0, 50.0, -3.0]])
        V = np.full((3, 3), 0.25)
        st = np.array([1.0, 1.0, 1.0])
        assert b.publish_leaders(st, X, P, V) == 1               # only L2
        assert a.publish_leaders(st, X, P, V) == 2               # L1, L3
        rs = None
        for _ in range(200):
            rs = a.drain(1.0)
            if np.isfinite(rs.leader_P[1]).all():
                break
            time.sleep(0.01)
        np.testing.assert_array_equal(rs.leader_P[1], P[1])
        np.testing.assert_array_equal(rs.leader_V[1], V[1])
        assert rs.leader_stamp[1] == 1.0 and np.isnan(rs.leader_P[[0, 2]]).all()
        rb = b.drain(1.0)
        for _ in range(200):
            if np.isfinite(rb.leader_P[[0, 2]]).all():
                break
            time.sleep(0.01)
            rb = b.drain(1.0)
        np.testing.assert_array_equal(rb.leader_P[[0, 2]], P[[0, 2]])
        before = dict(a.dropped)
        a.feed(sh.key_leader("demo-uav", "L1"), encode_agent("B", 1, 99, 1.0, X[0], P[0], V[0]), 1.0)   # B does not fly L1
        a.feed(sh.key_leader("demo-uav", "L9"), encode_agent("B", 1, 99, 1.0, X[0], P[0], V[0]), 1.0)
        assert a.dropped["not owner"] == before.get("not owner", 0) + 1
        assert a.dropped["unknown leader"] == before.get("unknown leader", 0) + 1
        bad = X.copy()
        bad[1, 0] = np.nan
        assert b.publish_leaders(st, bad, P, V) == 0 and b.unpublishable == 1
    finally:
        a.close()
        b.close()


def _until(a, want: set, t: float) -> dict:
    """A's shared states drained at formation time t until exactly ``want`` (follower indices) are
    there (2 s at most); what it has then."""
    got = {}
    for _ in range(200):
        got = a.drain(t).shared
        if set(got) == want:
            break
        time.sleep(0.01)
    return got


def _pair(**kw):
    """Shards A (listening) and B (connecting) on a free 127.0.0.1 port, A needing F5, F6 and B
    F1, F2, both through the `connected` barrier; ``kw`` goes to both sessions."""
    port = _free_port()
    a = Share("demo-uav", "A", PART, NAMES, 4, listen=[f"tcp/127.0.0.1:{port}"], needs={"F5", "F6"}, **kw)
    b = Share("demo-uav", "B", PART, NAMES, 4, connect=[f"tcp/127.0.0.1:{port}"], needs={"F1", "F2"}, **kw)

    async def both():
        return await asyncio.gather(a.barrier("connected", 20.0), b.barrier("connected", 20.0))
    try:
        asyncio.run(both())
    except BaseException:
        a.close()
        b.close()
        raise
    return a, b


@pytest.mark.parametrize("batch", [False, True])
def test_two_sessions_exchange_states_and_pass_a_barrier(batch):
    """Over tcp/127.0.0.1: B's published states reach A (per agent: only A's needs are routed; in a
    batch, F4 comes too and is set aside), and the phase barrier lets both through; a barrier with a
    shard that never comes raises FlightError at its timeout."""
    a, b = _pair(batch=batch)
    try:
        assert a.phases() == {"B": "connected"} and b.phases() == {"A": "connected"}
        P = np.arange(30, dtype=float).reshape(10, 3)
        V = np.full((10, 3), 0.5)
        shared = {i: sh.Shared(np.full(4, float(i)), 2.0) for i in range(10)}
        assert b.publish(shared, P, V) == 3              # only its own agents
        assert a.publish(shared, P, V) == 7
        got = _until(a, {4, 5}, 2.0)
        assert set(got) == {4, 5} and got[4].stamp == 2.0
        np.testing.assert_array_equal(got[5].z, np.full(4, 5.0))
        assert a.lost == 0 and dict(a.dropped) == ({"not needed": 1} if batch else {})
        assert b.publish({i: sh.Shared(np.full(4, 9.0), 2.05) for i in range(10)}, P, V) == 3
        for _ in range(200):
            got = a.drain(2.1).shared
            if got[4].stamp == 2.05 and got[5].stamp == 2.05:
                break
            time.sleep(0.01)
        assert got[4].stamp == got[5].stamp == 2.05 and 3 not in got and a.lost == 0
        assert b.published == 6
    finally:
        a.close()
        b.close()
    lonely = Share("demo-uav", "A", PART, NAMES, 4, listen=[f"tcp/127.0.0.1:{_free_port()}"])
    try:
        with pytest.raises(FlightError, match="not reached by B"):
            asyncio.run(lonely.barrier("armed", 0.5))
    finally:
        lonely.close()


def test_a_full_hand_over_queue_keeps_the_newest_and_counts_the_rest_as_lost():
    """The deque between Zenoh's threads and the tick is bounded: when the tick does not drain, the
    oldest samples go, and the sequence gap says how many (Share.lost); the newest state is used."""
    port = _free_port()
    a = Share("demo-uav", "A", PART, NAMES, 4, listen=[f"tcp/127.0.0.1:{port}"], needs={"F5"}, inbox=4)
    b = Share("demo-uav", "B", PART, NAMES, 4, connect=[f"tcp/127.0.0.1:{port}"], needs={"F1"})
    try:
        async def both():
            return await asyncio.gather(a.barrier("connected", 20.0), b.barrier("connected", 20.0))
        asyncio.run(both())
        P, V = np.zeros((10, 3)), np.zeros((10, 3))
        b.publish({4: sh.Shared(np.zeros(4), 1.0)}, P, V)
        for _ in range(500):                       # the first one arrives and is taken
            if a.drain(1.0).shared:
                break
            time.sleep(0.01)
        assert a.accepted >= 1 and a.lost == 0
        for k in range(2, 12):                     # ten more while A does not drain
            b.publish({4: sh.Shared(np.full(4, float(k)), k * 0.05)}, P, V)
        for _ in range(500):
            if len(a._inbox) == 4 and decode(a._inbox[-1].payload.to_bytes(), 4).seq == b.seq:
                break
            time.sleep(0.01)
        rs = a.drain(1.0)
        assert rs.shared[4].stamp == 11 * 0.05 and rs.shared[4].z[0] == 11.0
        assert a.lost == 6                         # seq 2..7 were pushed out of the 4-sample deque
    finally:
        a.close()
        b.close()


# ------------------------------------------------------------------------------------------ two processes
RATE, STALE = 20.0, 1.0
DT = 1.0 / RATE
KILL_AFTER = 50          # ticks both shards fly together before B is killed (a lockstep wait gives up after
#                          wait_s = 15 s, once, after the kill; with 5 s the test failed once in ~15 runs on a
#                          loaded machine, assertion not caught: a shard stalled > 5 s is the likely cause)
TICKS = KILL_AFTER + 40  # A goes on alone for 2 s (the stale rule needs 1 s + a tick)


def _loop(ms, K):
    from gcs.bridge.formation_loop import FormationLoop
    f = ms.flight
    return FormationLoop(ms, K, ms.x0_leaders, rate_hz=RATE, duration_s=10, stale_after_s=STALE,
                         altitude_m=float(f.altitude), setpoint="pva", max_velocity_m_s=float(f.max_velocity),
                         max_acceleration_m_s2=float(f.max_acceleration), loop="reference")


def _inputs(ms, loop, k):
    """The measured states of tick k, the same in every process: slots + noise, and two followers
    (F2 of A, F5 of B) 3 m off at tick 20 so that the reference loop re-anchors them."""
    t = k * DT
    M, n = ms.top.M, ms.dyn.n
    X = loop.leader_ref(t)[ms.top.group_of] + ms.formation.h(t) + np.random.default_rng(k).normal(0, 0.3, (M, n))
    if k == 20:
        X[[1, 4], 0] += 3.0
    P = np.zeros((M, 3))
    P[:, :2] = X[:, list(ms.dyn.position_index)]
    P[:, 2] = -float(ms.flight.altitude)
    V = np.zeros((M, 3))
    V[:, :2] = X[:, list(ms.dyn.velocity_index)]
    return t, X, P, V


def _worker(cfg_path: str) -> None:
    cfg = json.loads(Path(cfg_path).read_text())
    from gcs.mission.loader import load_mission
    ms = load_mission(DEMO)
    K = np.load(cfg["K"])
    loop = _loop(ms, K)
    part = Partition.of_mission(cfg["split"], ms)
    shard = cfg["shard"]
    own, needs = part.plan(shard, ms.top)
    need_idx = [ms.top.follower_names.index(a) for a in needs]
    M, N, n = ms.top.M, ms.top.N, ms.dyn.n
    with Share(ms.name, shard, part, ms.top.follower_names, n, listen=cfg["listen"], connect=cfg["connect"],
               needs=needs, batch=cfg["batch"]) as share:
        asyncio.run(share.barrier("connected", 30.0))
        lockstep = True

        def wait_for(t):
            # the other shard's states of this very tick (lockstep), or, once it is gone, whatever is there
            nonlocal lockstep
            start = time.monotonic()
            while True:
                rs = share.drain(t)
                fresh = all(rs.stamp[j] >= t - 1e-9 for j in need_idx)
                if fresh or not lockstep:
                    return rs, fresh
                if time.monotonic() - start > cfg["wait_s"]:
                    lockstep = False          # the other shard is gone: fly on, the stale rule decides
                    return rs, fresh
                time.sleep(0.002)

        for k in range(cfg["ticks"]):
            t, X, P, V = _inputs(ms, loop, k)
            Xf = np.where(own[:, None], X, np.nan)
            stamp = np.where(own, t, np.nan)
            mine = loop.own_shared(t, Xf, stamp)
            # A publishes first and then waits for B's tick k; B waits for A's tick k and then
            # publishes: so neither can see the other's tick k + 1 before it has stepped tick k
            if not cfg["leads"]:
                rs, fresh = wait_for(t)
            share.publish(mine, P, V)
            if cfg["leads"]:
                rs, fresh = wait_for(t)
            if not lockstep:
                time.sleep(DT)
            res = loop.step(t, Xf, stamp, np.zeros(N, bool), np.full((N, n), np.nan), np.full(N, np.nan),
                            own, P, V, np.full(M, 1.8), remote=rs.shared)
            print(json.dumps({"k": k, "t": t, "fresh": bool(fresh),
                              "U": np.where(own[:, None], res.U, 0.0).tolist(), "flown": res.flown.tolist(),
                              "dropped": {str(i): list(g) for i, g in loop.dropped.items()},
                              "remote_stamp": [None if np.isnan(rs.stamp[j]) else float(rs.stamp[j])
                                               for j in range(M)]}), flush=True)
        print(json.dumps({"counters": share.counters()}), flush=True)


def _reader(proc, lines):
    for line in proc.stdout:
        lines.append(json.loads(line))


@pytest.fixture(scope="module")
def demo_K(tmp_path_factory):
    from gcs.mission.loader import load_mission
    from gcs.preflight.check import run_check
    ms = load_mission(DEMO)
    path = tmp_path_factory.mktemp("share") / "K.npy"
    np.save(path, run_check(ms).design.K)
    return ms, path


@pytest.mark.e2e
@pytest.mark.parametrize("batch", [False, True], ids=["per-agent", "batch"])
def test_two_shards_over_zenoh_fly_as_one_loop_and_the_survivor_applies_the_stale_rule(demo_K, tmp_path, batch):
    ms, kpath = demo_K
    port = _free_port()
    procs, out = {}, {}
    for shard, listen, connect in (("A", [f"tcp/127.0.0.1:{port}"], []), ("B", [], [f"tcp/127.0.0.1:{port}"])):
        cfg = tmp_path / f"{shard}.json"
        cfg.write_text(json.dumps({"K": str(kpath), "split": SPLIT, "shard": shard, "listen": listen,
                                   "connect": connect, "ticks": TICKS, "wait_s": 15.0, "leads": shard == "A",
                                   "batch": batch}))
        procs[shard] = subprocess.Popen([sys.executable, __file__, "worker", str(cfg)], stdout=subprocess.PIPE,
                                        text=True, cwd=str(ROOT), env={**os.environ, "OMP_NUM_THREADS": "1"})
        out[shard] = []
        threading.Thread(target=_reader, args=(procs[shard], out[shard]), daemon=True).start()
    try:
        deadline = time.monotonic() + 60
        while len(out["B"]) < KILL_AFTER and procs["B"].poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert len(out["B"]) >= KILL_AFTER, f"shard B flew {len(out['B'])} ticks"
        procs["B"].send_signal(signal.SIGKILL)
        assert procs["A"].wait(timeout=60) == 0
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
            p.wait()
    A = [r for r in out["A"] if "k" in r]
    B = [r for r in out["B"] if "k" in r]
    assert len(A) == TICKS and out["A"][-1]["counters"]["accepted"] > 0
    dropped_reasons = out["A"][-1]["counters"]["dropped"]
    assert set(dropped_reasons) <= {"not needed"}, dropped_reasons        # nothing malformed on a clean link
    assert out["A"][-1]["counters"]["lost"] == 0

    # one FormationLoop for all ten followers on the same inputs: the same u_i, tick by tick
    ref_loop = _loop(ms, np.load(kpath))
    M, N, n = ms.top.M, ms.top.N, ms.dyn.n
    own_a = np.array([PART.owner[a] == "A" for a in ms.top.follower_names])
    last_b = max(r["k"] for r in A if r["fresh"])      # the last tick A had B's data of the same tick
    assert last_b >= KILL_AFTER - 1
    compared = 0
    for k in range(last_b + 1):
        t, X, P, V = _inputs(ms, ref_loop, k)
        res = ref_loop.step(t, X, np.full(M, t), np.zeros(N, bool), np.full((N, n), np.nan), np.full(N, np.nan),
                            np.ones(M, bool), P, V, np.full(M, 1.8))
        assert A[k]["fresh"], f"tick {k}: A stepped without B's data"
        np.testing.assert_allclose(np.array(A[k]["U"])[own_a], res.U[own_a], rtol=0, atol=1e-9)
        if k < len(B):
            assert B[k]["fresh"]
            np.testing.assert_allclose(np.array(B[k]["U"])[~own_a], res.U[~own_a], rtol=0, atol=1e-9)
            compared += 1
    assert compared >= KILL_AFTER
    # the tick-20 offsets were re-anchored, and back at tick 21 (3 m from the reference again)
    assert ref_loop.anchored[[1, 4]].tolist() == [2, 2] and ref_loop.anchored.sum() == 4

    # B is dead: F9 (A's, in-neighbours F5, F6 of B) keeps B's last data until it is stale_after old,
    # then drops the whole zero-sum set of G2 (Assumption 6) and is still flown; nobody waits
    f9, g2 = 8, 1
    s5, s6 = A[-1]["remote_stamp"][4], A[-1]["remote_stamp"][5]
    assert s5 is not None and s6 is not None
    if batch:                       # one sample carries both: they die together
        assert s5 == s6
    else:                           # two samples: the kill can fall between F5's and F6's of one tick
        assert abs(s5 - s6) <= DT + 1e-9, (s5, s6)
    t_last = min(s5, s6)            # the older one goes stale first, and drops G2's whole set
    after = [r for r in A if r["t"] > t_last + 1e-9]
    assert after, "A stopped when B died"
    for r in after:
        age = r["t"] - t_last
        dropped = g2 in r["dropped"].get(str(f9), [])
        assert dropped == (age > STALE + 1e-9), (r["t"], age, r["dropped"])
        assert r["flown"][f9] and all(r["flown"][i] for i in np.flatnonzero(own_a))
    first = min(r["t"] for r in after if str(f9) in r["dropped"])
    assert STALE < first - t_last <= STALE + DT + 1e-9
    assert all(not r["dropped"] for r in A if r["t"] <= t_last + STALE + 1e-9)


if __name__ == "__main__" and len(sys.argv) == 3 and sys.argv[1] == "worker":
    _worker(sys.argv[2])


# ------------------------------------------------------------------------------------------ signed shared data
KEY = bytes(range(32))


def test_seal_and_unseal_bind_the_key_and_the_key_expression():
    body = encode_agent("B", 1, 7, 2.0, np.ones(4), np.zeros(3), np.zeros(3))
    k = sh.key_agent("demo-uav", "F4")
    sealed = sh.seal(body, KEY, k)
    assert len(sealed) == len(body) + sh.TAG_LEN and sealed[5] & sh.SIGNED
    assert sh.unseal(sealed, KEY, k) == body
    assert sh.unseal(sealed, bytes(32), k) is None                       # another key
    assert sh.unseal(sealed, KEY, sh.key_agent("demo-uav", "F5")) is None  # moved to another agent's key
    bad = bytearray(sealed)
    bad[40] ^= 1
    assert sh.unseal(bytes(bad), KEY, k) is None                         # a changed byte
    assert sh.unseal(body, KEY, k) is None                               # never signed


def test_a_keyed_session_takes_only_samples_signed_with_its_key():
    """With --share-key: B's signed states reach A, an unsigned or wrongly signed sample is dropped
    and counted; a session without a key drops signed samples (naming why), and a barrier that
    times out on such drops says to give every process the same key."""
    a, b = _pair(key=KEY)
    try:
        P, V = np.zeros((10, 3)), np.zeros((10, 3))
        assert b.publish({i: sh.Shared(np.full(4, float(i)), 2.0) for i in range(10)}, P, V) == 3
        assert set(_until(a, {4, 5}, 2.0)) == {4, 5}
        k = sh.key_agent("demo-uav", "F5")
        plain = encode_agent("B", b.epoch, 99, 2.1, np.ones(4), np.zeros(3), np.zeros(3))
        a.feed(k, plain, 2.1)
        a.feed(k, sh.seal(plain, bytes(32), k), 2.1)
        assert a.dropped["unsigned"] == 1 and a.dropped["bad signature"] == 1
        assert a.drain(2.1).shared[4].stamp == 2.0                        # nothing of it reached the state
    finally:
        a.close()
        b.close()
    port = _free_port()
    keyless = Share("demo-uav", "A", PART, NAMES, 4, listen=[f"tcp/127.0.0.1:{port}"])
    keyed = Share("demo-uav", "B", PART, NAMES, 4, connect=[f"tcp/127.0.0.1:{port}"], key=KEY)
    try:
        async def both():
            return await asyncio.gather(keyless.barrier("connected", 2.0), keyed.barrier("connected", 2.0),
                                        return_exceptions=True)
        ra, rb = asyncio.run(both())
        assert isinstance(ra, FlightError) and "give every process the same --share-key" in str(ra), ra
        assert isinstance(rb, FlightError) and "unsigned: give every process the same --share-key" in str(rb), rb
        assert keyless.dropped["signed (no --share-key here)"] > 0 and keyed.dropped["unsigned"] > 0
    finally:
        keyless.close()
        keyed.close()


def test_endpoints_off_the_machine_need_a_key():
    with pytest.raises(InputError, match="loopback only unless --share-key"):
        sh._endpoints("--share-connect", ["tcp/10.0.0.2:7447"])
    assert sh._endpoints("--share-connect", ["tcp/10.0.0.2:7447", "tcp/gcs-b.local:7448"], signed=True) == \
        ["tcp/10.0.0.2:7447", "tcp/gcs-b.local:7448"]
    for bad in ("udp/10.0.0.2:7447", "tcp/10.0.0.2:0", "tcp/:7447", "tcp/10.0.0.2"):
        with pytest.raises(InputError):
            sh._endpoints("--share-connect", [bad], signed=True)


# ------------------------------------------------------------------ measured states for the preflights
state_value = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


@settings(deadline=None)
@given(states=st.dictionaries(names, st.lists(state_value, min_size=4, max_size=4), max_size=20))
def test_phase_states_round_trip(states):
    """Property: the followers' measured states in a phase sample come back as sent (to 1e-6)."""
    got = decode(encode_phase("A", 1, 2, "entry", ["B"], states=states), 4)
    assert set(got.states or {}) == set(states)
    for k, x in states.items():
        np.testing.assert_allclose(got.states[k], x, atol=1e-6)


@pytest.mark.parametrize("states, why", [
    ({"F1": [0.0, 1.0, 2.0]}, "3 numbers for n = 4"),
    ({"F1": [0.0, 1.0, 2.0, float("nan")]}, "NaN"),
    ({"F1": [0.0, 1.0, 2.0, float("inf")]}, "inf"),
    ({"F1": [0.0, 1.0, 2.0, 2e7]}, "beyond 1e7"),
    ({"F1": [0.0, 1.0, 2.0, "3"]}, "a string"),
    ({"F 1": [0.0, 1.0, 2.0, 3.0]}, "a bad name"),
    ({f"F{i}": [0.0] * 4 for i in range(2049)}, "too many"),
])
def test_bad_phase_states_make_the_sample_garbage(states, why):
    body = json.dumps({"phase": "entry", "seen": [], "states": states}).encode()
    head = sh._HEAD.pack(sh.MAGIC, sh.SCHEMA, sh.KIND_PHASE, 0, 1, 1, 1, math.nan) + b"A"
    with pytest.raises(Rejected) as e:
        decode(head + body, 4)
    assert e.value.reason in ("garbage", "size"), why


def test_offered_states_reach_the_other_shard_only_for_its_own_followers():
    """A offers its followers' and its real leader L1's measured states (and, wrongly, one of B's
    followers): after a barrier B holds A's, drops the other (not owner), and A never takes its own;
    B's offer of A's L1 is dropped too; withdrawn, the samples shrink."""
    a, b = _pair(leaders=[("L1", "G1"), ("L2", "G2"), ("L3", "G3")])
    try:
        x = {"F1": np.array([1.0, 2.0, 0.5, -0.5]), "F2": np.array([3.0, 4.0, 0.0, 0.0]),
             "L1": np.array([0.2, -0.1, 0.0, 0.0]), "F5": np.array([9.0, 9.0, 9.0, 9.0])}   # F5 is B's
        a.offer_states(x)
        b.offer_states({"F5": np.array([5.0, 5.0, 0.0, 0.0]), "L2": np.array([1.0, 0.0, 0.0, 0.0]),
                        "L1": np.array([7.0, 7.0, 0.0, 0.0])})           # L1 is A's

        async def both():
            return await asyncio.gather(a.barrier("armed", 20.0), b.barrier("armed", 20.0))
        asyncio.run(both())
        assert set(b.remote_states) == {"F1", "F2", "L1"}
        np.testing.assert_array_equal(b.remote_states["F1"], x["F1"])
        np.testing.assert_array_equal(b.remote_states["L1"], x["L1"])
        assert b.dropped["not owner"] >= 1 and a.dropped["not owner"] >= 1
        assert set(a.remote_states) == {"F5", "L2"} and a.remote_states["F5"][0] == 5.0
        with pytest.raises(ValueError, match="F1: expected 4 finite numbers"):
            a.offer_states({"F1": np.array([1.0, np.nan, 0.0, 0.0])})
        a.offer_states(None)
        assert a.offered_states is None
    finally:
        a.close()
        b.close()
