"""What agents share between processes: their stamped z_j = x_j - h_j over Zenoh (issue 12).

Protocol (6) is per agent: follower i needs only its in-neighbours' shared z_j = x_j - h_j
(:class:`gcs.core.protocol.Shared`, stamped with the measurement time) and its pinned leader's
state. A *shard* is one process that flies some of a mission's followers (a partition by groups,
:class:`Partition`); :class:`Share` carries its agents' shared states to the other shards and
theirs to it. The transport is Zenoh (``eclipse-zenoh``) in peer mode.

Session. Peer mode, explicit endpoints only: ``listen`` and ``connect`` are ``tcp/127.0.0.1:PORT``
locators given by the caller; multicast scouting (``scouting/multicast/enabled``) and gossip
(``scouting/gossip/enabled``) are off, so a session talks to the endpoints it is given and nothing
else. Only loopback endpoints are accepted: there is no authentication or signing on this data yet
(issue 12 asks for it before a link leaves the machine; docs/sharding.md). A ``connect`` endpoint
that is not up yet is retried by Zenoh in the background.

Key expressions: ``tvgf/<mission>/agent/<name>`` (one per follower, published by its owner shard),
``tvgf/<mission>/shard/<name>/agents`` (``batch``: all of a shard's agents of one tick in one sample;
about a third of the CPU of a put per agent at 125-250 agents, docs/sharding.md) and
``tvgf/<mission>/shard/<name>/phase`` (a shard's phase, :meth:`Share.barrier`). Subscriptions are to
the agents a shard needs (its agents' in-neighbours in other shards, :meth:`Partition.plan`;
``tvgf/<mission>/agent/*`` if not told) or, in batch mode, to the batch keys of the shards that own
them, and to ``tvgf/<mission>/shard/*/phase``; from remote sessions only.

Payload of an agent sample (little-endian, :func:`encode_agent`): magic ``b"TVGF"``, schema version
(u8, :data:`SCHEMA`), kind (u8: 1 agent, 2 phase), n (u8, the model's state size), length of the
sender's name (u8), epoch (u64: the sender's start, ns since the Unix epoch, so that a restarted
shard's sequence numbers are newer), sequence number (u64, per sender, increasing), measurement
time (f64, formation time, s), then z (n f64, mission units: m, m/s), the vehicle's measured
position p (3 f64, mission NED, m) and velocity v (3 f64, mission NED, m/s), then the sender's name
(UTF-8). A phase sample has n = 0, no floats after the time, and a small JSON object
(``{"phase": name, "seen": [shards]}``, optionally ``"wall"`` the sender's wall clock and ``"t0"``
a proposed formation start, both UNIX s, and ``"off"`` the one-way offsets it measured, shard ->
s; :class:`PhaseSample`) after the sender's name. A batch (kind 3, time NaN) has the
sender's name, a u16 count, then per record the agent's name (u8 length + UTF-8), its measurement
time, z, p and v (:func:`encode_batch`).

Decoding is a validation boundary (as :mod:`gcs.mavlink.validate` is for MAVLink): garbage, a wrong
magic, schema, kind or size, non-finite or out-of-range values, an unknown agent, a sender that
does not own the agent (or a sample about one of our own agents), an old (epoch, sequence) or a
measurement time more than ``max_future_s`` ahead of our formation clock are dropped and counted
by reason in :attr:`Share.dropped`, never raised into the loop. In a batch each record is checked
alone (one bad record does not cost the others); a batch whose structure is wrong (truncated,
trailing bytes, a bad name, on another shard's key) is dropped whole. Gaps in an agent's sequence numbers
are counted in :attr:`Share.lost` (a sample lost on the way, or a tick its owner had no measurement
for it). The accepted states go to :meth:`gcs.bridge.formation_loop.FormationLoop.step` as
``remote=`` unchanged, and the stale rule of :mod:`gcs.core.protocol` ages them from their own
stamps (no receive-time re-stamping).

Concurrency. The bridge runs on one asyncio loop; Zenoh calls subscriber callbacks on its own
threads. The callback is ``collections.deque.append`` of a bounded deque itself (append and popleft
are thread-safe without a lock of ours: atomic under the GIL, internally locked in the
free-threaded build), so nothing runs on Zenoh's threads beyond that one enqueue: no decoding, no
touching the loop's state. (Each call still takes the GIL for the append; that cost is inside
bench_share's CPU figures.) :meth:`Share.drain` (called in the tick, on the loop's
thread) pops what has arrived, decodes, validates and keeps the newest state per agent. If the
deque is full the oldest samples are discarded by the deque itself; they show up as sequence gaps
(:attr:`Share.lost`). Publishing (:meth:`Share.publish`) is a non-blocking ``put`` per agent
(congestion control DROP: a full Zenoh queue loses a sample instead of stalling the tick); phase
samples use BLOCK (a few a second, and the barrier counts on them arriving).

Onboard agents (``tvgf agent``, docs/agent.md): a partition part ``F6=@onboard`` makes follower F6
a process of its own (a "shard" named F6 that owns F6 alone and no group); it publishes on its agent
key ``tvgf/<mission>/agent/F6`` in both modes (in batch mode the others subscribe to the onboard
agents' keys as well as to the shards' batches). Every phase sample carries the digest of the
sender's partition (:attr:`Partition.digest`; a process given another one is refused at the next
barrier, :meth:`Share.check_partition`), the settings every process must share (``agree``: the
mission file's digest and the options the loop and its certificate rest on; a process given others
is refused there too, naming them) and the groups it holds (:meth:`Share.hold`), so a group
hold reaches the group's members in other processes.

Flights (``tvgf fly --shard``, :mod:`gcs.bridge.flight`): the phase barriers, the common formation
start (:meth:`Share.propose_t0` by the coordinator, :meth:`Share.wait_t0` by the others) and the
clock offsets (:meth:`Share.clock`: phase samples are stamped with our wall clock on arrival, by
the phase subscription's callback, one tuple per sample; the agent samples are not).
"""
from __future__ import annotations

import asyncio
import collections
import json
import math
import re
import struct
import time
from dataclasses import dataclass, field
from typing import Iterable, NamedTuple, Sequence

import numpy as np

from gcs.core.protocol import Shared
from gcs.errors import FlightError, InputError
from gcs.mavlink.validate import LIMITS
from gcs.mission.model import ONBOARD        # NAME=@onboard in a partition: follower NAME flies its own process

__all__ = ["SCHEMA", "PHASES", "Partition", "AgentSample", "PhaseSample", "BatchSample", "Rejected", "encode_agent",
           "encode_phase", "encode_batch", "decode", "key_agent", "key_phase", "key_batch", "zenoh_config", "Share",
           "RemoteStates"]

SCHEMA = 1
MAGIC = b"TVGF"
KIND_AGENT, KIND_PHASE, KIND_BATCH = 1, 2, 3
#: the phases every shard passes, in order (issue 12); a shard further on has also reached the earlier ones
PHASES = ("connected", "armed", "airborne", "entry", "formation", "finish")
_HEAD = struct.Struct("<4sBBBBQQd")          # magic, schema, kind, n, sender length, epoch, seq, stamp
_COUNT = struct.Struct("<H")                 # records in a batch
_MAX_RECORDS = 4096                          # per batch (a shard of a few hundred vehicles)
_MAX_N = 32                                  # state sizes a mission can have (limits.md keeps them far smaller)
_MAX_PHASE_JSON = 131072     # bytes: a phase sample's JSON body (measured states of up to ~1,000 followers)
_MAX_PHASE_STATES = 2048     # followers in one phase sample's ``states``
#: s of phase samples (1-Hz keepalives) over which the formation clocks' offsets are taken: the skew
#: drift during the formation is followed at this resolution (:meth:`Share.formation_clock`)
DRIFT_WINDOW_S = 10.0
_MAX_STATE_VALUE = 1.0e7     # |x| of a shared measured state (m, m/s)
_NAME = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
_DIGEST = re.compile(r"^[0-9a-f]{16}$")
_ENDPOINT = re.compile(r"^tcp/127\.0\.0\.1:(\d{1,5})$")
#: any TCP endpoint (an IPv4 address or a host name): only with a --share-key, the data then signed
_ENDPOINT_ANY = re.compile(r"^tcp/([A-Za-z0-9](?:[A-Za-z0-9.-]{0,252})):(\d{1,5})$")
#: the kind byte's flag of a signed payload: it ends with TAG_LEN bytes of HMAC-SHA256 over the key
#: expression and the payload (flag set), :func:`seal` / :func:`unseal`
SIGNED = 0x80
TAG_LEN = 16
_KIND_AT = 5                                  # offset of the kind byte in the header
#: generous physical bounds, the same as the MAVLink boundary's (gcs.mavlink.validate.LIMITS)
BOUND_POSITION_M = LIMITS["local_m"]
BOUND_SPEED_M_S = LIMITS["speed_m_s"]
BOUND_Z = 1e6                                # |z| components (m, m/s): far beyond any mission


class Rejected(ValueError):
    """Why a received payload cannot be used (the reason is the counter's key)."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


class AgentSample(NamedTuple):
    """One decoded agent sample. z (n,) = x_j - h_j (mission units); p, v (3,) mission NED (m, m/s);
    stamp: measurement time (formation time, s)."""

    sender: str
    epoch: int
    seq: int
    stamp: float
    z: np.ndarray
    p: np.ndarray
    v: np.ndarray


class BatchSample(NamedTuple):
    """One decoded batch: ``records`` are (agent name, AgentSample | Rejected) in the sender's order
    (a record with bad values is rejected alone; a batch whose structure is wrong is rejected whole)."""

    sender: str
    epoch: int
    seq: int
    records: list


class PhaseSample(NamedTuple):
    """One decoded phase sample: the sender has reached ``phase`` and has seen ``seen`` there.

    Optional (None when absent): ``wall`` the sender's wall clock at sending (UNIX s), ``t0`` the
    formation start it proposes (UNIX s, the coordinator's, :meth:`Share.propose_t0`), ``off`` the
    one-way offsets it has measured from the other shards (shard -> s, the smallest receive wall
    minus send wall: one-way latency + clock skew), for the two-way skew estimate
    (:meth:`Share.clock`); ``part`` the digest of the sender's partition (:attr:`Partition.digest`:
    every process of a flight must be given the same one); ``held`` the groups the sender holds
    (a group hold, :meth:`Share.hold`, for the members of that group flown by other processes);
    ``opts`` the mission digest and flight options every process must share (:class:`Share`'s
    ``agree``: option name -> a string, a finite number or a bool); ``states`` the measured states x_i
    (mission states, n floats) of the sender's followers for the preflight of the other processes
    (:meth:`Share.offer_states`: ground states at ``connected``, hover states at ``entry``);
    ``ft`` the sender's formation time at sending (s, once its formation clock runs) and ``foff``
    the smallest one-way formation-clock offsets it measured over the last :data:`DRIFT_WINDOW_S`
    (shard -> s: our formation t at arrival minus the sender's at sending), for the skew drift
    during the formation (:meth:`Share.formation_clock`)."""

    sender: str
    epoch: int
    seq: int
    phase: str
    seen: tuple[str, ...]
    wall: float | None = None
    t0: float | None = None
    off: dict | None = None
    part: str | None = None
    held: tuple[str, ...] | None = None
    opts: dict | None = None
    states: dict | None = None
    ft: float | None = None
    foff: dict | None = None


# ---------------------------------------------------------------------------------------- keys
def _check_name(what: str, name: str) -> str:
    if not isinstance(name, str) or not _NAME.match(name):
        raise InputError(f"{what} {name!r}: expected 1-64 characters of letters, digits, '_', '.', '-'")
    return name


def key_agent(mission: str, agent: str) -> str:
    """``tvgf/<mission>/agent/<name>``: where an agent's shared state is published."""
    return f"tvgf/{mission}/agent/{agent}"


def key_leader(mission: str, leader: str) -> str:
    """``tvgf/<mission>/leader/<name>``: where the shard that flies a real leader vehicle publishes
    its measured state (x_0k, p, v; the agent codec), for the other processes' distance monitor and
    safety filter."""
    return f"tvgf/{mission}/leader/{leader}"


def key_batch(mission: str, shard: str) -> str:
    """``tvgf/<mission>/shard/<name>/agents``: all of a shard's agents of one tick in one sample."""
    return f"tvgf/{mission}/shard/{shard}/agents"


def key_phase(mission: str, shard: str) -> str:
    """``tvgf/<mission>/shard/<name>/phase``: where a shard publishes the phase it has reached."""
    return f"tvgf/{mission}/shard/{shard}/phase"


# ---------------------------------------------------------------------------------------- codec
def encode_agent(sender: str, epoch: int, seq: int, stamp: float, z, p, v) -> bytes:
    """The payload of one agent sample (layout in the module docstring); z (n,), p, v (3,)."""
    z = np.asarray(z, dtype=float).ravel()
    s = sender.encode()
    return (_HEAD.pack(MAGIC, SCHEMA, KIND_AGENT, len(z), len(s), epoch, seq, float(stamp))
            + _floats(len(z)).pack(*z.tolist(), *np.asarray(p, dtype=float).ravel()[:3].tolist(),
                                   *np.asarray(v, dtype=float).ravel()[:3].tolist()) + s)


def encode_batch(sender: str, epoch: int, seq: int, n: int, records: Iterable[tuple]) -> bytes:
    """The payload of one batch: the header (n, sender, epoch, seq; time NaN), the sender's name, a
    u16 count, then per record the agent's name (u8 length + UTF-8), its measurement time (f64,
    formation s), z (n f64), p, v (3 f64 each, mission NED m, m/s). ``records``: (agent, stamp, z, p, v)."""
    s = sender.encode()
    f = _floats(n + 1)
    parts = []
    for agent, stamp, z, p, v in records:
        a = agent.encode()
        parts.append(bytes((len(a),)) + a + f.pack(float(stamp), *np.asarray(z, dtype=float).tolist(),
                                                    *np.asarray(p, dtype=float).tolist(),
                                                    *np.asarray(v, dtype=float).tolist()))
    return (_HEAD.pack(MAGIC, SCHEMA, KIND_BATCH, n, len(s), epoch, seq, math.nan) + s
            + _COUNT.pack(len(parts)) + b"".join(parts))


def encode_phase(sender: str, epoch: int, seq: int, phase: str, seen: Iterable[str], *, wall: float | None = None,
                 t0: float | None = None, off: dict | None = None, part: str | None = None,
                 held: Iterable[str] | None = None, opts: dict | None = None,
                 states: dict | None = None, ft: float | None = None, foff: dict | None = None) -> bytes:
    """The payload of one phase sample: the sender has reached ``phase`` and heard ``seen`` there;
    optionally its wall clock (UNIX s), a proposed formation start t0 (UNIX s) and the one-way
    offsets it measured (shard -> s); see :class:`PhaseSample`."""
    s = sender.encode()
    obj = {"phase": phase, "seen": sorted(seen)}
    if wall is not None:
        obj["wall"] = float(wall)
    if t0 is not None:
        obj["t0"] = float(t0)
    if off:
        obj["off"] = {k: float(v) for k, v in sorted(off.items())}
    if part is not None:
        obj["part"] = str(part)
    if held:
        obj["held"] = sorted(held)
    if opts:
        obj["opts"] = dict(sorted(opts.items()))
    if states:
        obj["states"] = {k: [round(float(x), 6) for x in v] for k, v in sorted(states.items())}
    if ft is not None:
        obj["ft"] = float(ft)
    if foff:
        obj["foff"] = {k: float(v) for k, v in sorted(foff.items())}
    body = json.dumps(obj, separators=(",", ":")).encode()
    return _HEAD.pack(MAGIC, SCHEMA, KIND_PHASE, 0, len(s), epoch, seq, math.nan) + s + body


_FLOATS: dict[int, struct.Struct] = {}


def _floats(n: int) -> struct.Struct:
    """The n + 6 little-endian doubles of an agent sample (cached per n; a batch record: n + 1)."""
    f = _FLOATS.get(n)
    if f is None:
        f = _FLOATS[n] = struct.Struct(f"<{n + 6}d")
    return f


def _values(n: int, stamp: float, vals: tuple) -> tuple:
    """(z, p, v) arrays from the n + 6 doubles of one agent, or Rejected (non-finite, range)."""
    if not math.isfinite(stamp) or not all(map(math.isfinite, vals)):
        raise Rejected("non-finite")
    if max(map(abs, vals[:n]), default=0.0) > BOUND_Z or max(map(abs, vals[n:n + 3])) > BOUND_POSITION_M \
            or max(map(abs, vals[n + 3:])) > BOUND_SPEED_M_S or abs(stamp) > 1e7:
        raise Rejected("range")
    a = np.array(vals)
    return a[:n], a[n:n + 3], a[n + 3:]


def _name(raw: bytes) -> str:
    try:
        name = raw.decode()
    except UnicodeDecodeError:
        raise Rejected("garbage", "sender name is not UTF-8") from None
    if not _NAME.match(name):
        raise Rejected("garbage", f"sender name {name!r}")
    return name


def _decode_batch(payload: bytes, n: int, nz: int, ls: int, epoch: int, seq: int, keep) -> BatchSample:
    if nz != n:
        raise Rejected("size", f"state size {nz}, expected {n}")
    off = _HEAD.size
    if ls == 0 or len(payload) < off + ls + _COUNT.size:
        raise Rejected("size", f"batch of {len(payload)} bytes")
    sender = _name(payload[off:off + ls])
    off += ls
    (count,) = _COUNT.unpack_from(payload, off)
    off += _COUNT.size
    if count > _MAX_RECORDS:
        raise Rejected("size", f"{count} records")
    f = _floats(n + 1)
    records = []
    for _ in range(count):
        if off >= len(payload):
            raise Rejected("size", "batch truncated")
        la = payload[off]
        end = off + 1 + la + f.size
        if la == 0 or end > len(payload):
            raise Rejected("size", "batch truncated")
        try:
            agent = _name(payload[off + 1:off + 1 + la])
        except Rejected:
            raise Rejected("garbage", "agent name in a batch") from None
        if keep is not None and agent not in keep:      # not decoded at all: nobody here uses it
            records.append((agent, _NOT_NEEDED))
            off = end
            continue
        vals = f.unpack_from(payload, off + 1 + la)
        try:
            z, p, v = _values(n, vals[0], vals[1:])
            records.append((agent, AgentSample(sender, epoch, seq, float(vals[0]), z, p, v)))
        except Rejected as e:
            records.append((agent, e))
        off = end
    if off != len(payload):
        raise Rejected("size", f"{len(payload) - off} bytes after the last record")
    return BatchSample(sender, epoch, seq, records)


_NOT_NEEDED = Rejected("not needed")


def decode(payload: bytes, n: int, keep: set | None = None) -> AgentSample | PhaseSample | BatchSample:
    """One payload to a sample, or :class:`Rejected` (reasons: garbage, schema, size, non-finite,
    range). ``n``: the mission's state size; an agent sample or batch of another size is refused.
    ``keep``: the agents whose batch records are decoded (others become "not needed"; None: all)."""
    if len(payload) < _HEAD.size:
        raise Rejected("garbage", f"{len(payload)} bytes")
    magic, schema, kind, nz, ls, epoch, seq, stamp = _HEAD.unpack_from(payload)
    if magic != MAGIC:
        raise Rejected("garbage", "magic")
    if schema != SCHEMA:
        raise Rejected("schema", f"version {schema}, expected {SCHEMA}")
    rest = memoryview(payload)[_HEAD.size:]
    if kind == KIND_AGENT:
        if nz != n:
            raise Rejected("size", f"state size {nz}, expected {n}")
        nb = 8 * (n + 6)
        if len(rest) != nb + ls or ls == 0:
            raise Rejected("size", f"{len(payload)} bytes for n = {n} and a {ls}-byte name")
        vals = _floats(n).unpack_from(payload, _HEAD.size)
        sender = _name(bytes(rest[nb:]))
        z, p, v = _values(n, stamp, vals)
        return AgentSample(sender, epoch, seq, float(stamp), z, p, v)
    if kind == KIND_BATCH:
        return _decode_batch(payload, n, nz, ls, epoch, seq, keep)
    if kind == KIND_PHASE:
        if nz != 0 or ls == 0 or len(rest) < ls or len(rest) - ls > _MAX_PHASE_JSON:
            raise Rejected("size", f"phase sample of {len(payload)} bytes")
        sender = _name(bytes(rest[:ls]))
        try:
            obj = json.loads(bytes(rest[ls:]))
        except (ValueError, UnicodeDecodeError):
            raise Rejected("garbage", "phase body is not JSON") from None
        if not isinstance(obj, dict) or obj.get("phase") not in PHASES or not isinstance(obj.get("seen"), list) \
                or not all(isinstance(x, str) and _NAME.match(x) for x in obj["seen"]):
            raise Rejected("garbage", "phase body")
        wall, t0 = _clock_value(obj.get("wall")), _clock_value(obj.get("t0"))
        off, foff = _offsets(obj.get("off"), "phase offsets"), _offsets(obj.get("foff"), "phase formation offsets")
        ft = obj.get("ft")
        if ft is not None and not (_finite_number(ft) and abs(ft) < MAX_FORMATION_T_S):
            raise Rejected("garbage", "phase formation time")
        part, held = obj.get("part"), obj.get("held")
        if part is not None and not (isinstance(part, str) and _DIGEST.match(part)):
            raise Rejected("garbage", "phase partition digest")
        if held is not None:
            if not isinstance(held, list) or len(held) > 256 or not all(isinstance(x, str) and _NAME.match(x)
                                                                       for x in held):
                raise Rejected("garbage", "phase held groups")
            held = tuple(held)
        opts = obj.get("opts")
        if opts is not None and not (isinstance(opts, dict) and len(opts) <= 32 and all(
                isinstance(k, str) and _NAME.match(k) and _option_value(x) for k, x in opts.items())):
            raise Rejected("garbage", "phase options")
        states = obj.get("states")
        if states is not None:
            if not (isinstance(states, dict) and len(states) <= _MAX_PHASE_STATES and all(
                    isinstance(k, str) and _NAME.match(k) and isinstance(x, list) and len(x) == n
                    and all(_finite_number(q) and abs(q) < _MAX_STATE_VALUE for q in x) for k, x in states.items())):
                raise Rejected("garbage", "phase states")
            states = {k: tuple(float(q) for q in x) for k, x in states.items()}
        return PhaseSample(sender, epoch, seq, obj["phase"], tuple(obj["seen"]), wall, t0, off, part, held, opts,
                           states, None if ft is None else float(ft), foff)
    raise Rejected("garbage", f"kind {kind}")


_MAX_OFFSET_S = 3600.0        # a clock offset beyond an hour is a broken clock, not skew
MAX_FORMATION_T_S = 1.0e6     # |formation time| in a phase sample (s): longer than any flight
_WALL_RANGE = (1.0e9, 1.0e10)    # UNIX s: 2001 to 2286


def _offsets(off, what: str) -> dict | None:
    """A phase sample's offsets (shard -> s, at most 256, finite, below an hour), or Rejected."""
    if off is None:
        return None
    if not isinstance(off, dict) or len(off) > 256 or not all(
            isinstance(k, str) and _NAME.match(k) and _finite_number(x) and abs(x) < _MAX_OFFSET_S
            for k, x in off.items()):
        raise Rejected("garbage", what)
    return {k: float(x) for k, x in off.items()}


def _option_value(x) -> bool:
    """One value of a phase sample's ``opts``: a bool, a finite number or a string of <= 64 characters."""
    return isinstance(x, bool) or _finite_number(x) or (isinstance(x, str) and len(x) <= 64)


def _finite_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _clock_value(x):
    """A wall-clock field of a phase sample (UNIX s) or None; anything else is garbage."""
    if x is None:
        return None
    if not _finite_number(x) or not _WALL_RANGE[0] < x < _WALL_RANGE[1]:
        raise Rejected("garbage", "phase clock")
    return float(x)


# ---------------------------------------------------------------------------------------- partition
@dataclass(frozen=True)
class Partition:
    """Which process flies which followers: ``owner[name]`` is the shard of follower ``name``.

    ``onboard``: the shards that are one onboard agent each (``tvgf agent``; ``F6=@onboard`` in the
    spec: a process named after follower F6 that flies F6 alone, next to its autopilot); the shard
    that owns F6's group flies the group's other followers and its leader vehicle, and still counts
    F6 as a member of the group (distance monitor, safety filter, group hold). ``groups``: shard ->
    the names of the groups it owns (an onboard agent: none)."""

    shards: tuple[str, ...]
    owner: dict
    onboard: frozenset = frozenset()
    groups: dict = field(default_factory=dict)

    @classmethod
    def parse(cls, spec: str, group_names: Sequence[str], followers_of: Sequence[Sequence[str]]) -> "Partition":
        """``"A=G1,G2;B=G3"``: every group in exactly one shard; ``"A=G1;B=G2,G3;F6=@onboard"``: the same
        with follower F6 flown by its own onboard agent (a group's shard flies the group's other
        followers). ``group_names`` (K,) and ``followers_of`` (K lists of follower names) from the
        mission. Bad specs: :class:`InputError`."""
        index = {g: k for k, g in enumerate(group_names)}
        group_of = {f: g for g, fs in zip(group_names, followers_of) for f in fs}
        owner: dict[str, str] = {}
        taken: dict[str, str] = {}
        shards = []
        onboard = []
        owned: dict[str, tuple] = {}
        for part in [s for s in spec.split(";") if s.strip()]:
            if "=" not in part:
                raise InputError(f"--shards {spec!r}: expected NAME=GROUP,GROUP;NAME=GROUP (or FOLLOWER={ONBOARD})")
            name, groups = (x.strip() for x in part.split("=", 1))
            _check_name("shard", name)
            if name in shards:
                raise InputError(f"--shards: shard {name} named twice")
            shards.append(name)
            if groups == ONBOARD:
                if name not in group_of:
                    raise InputError(f"--shards: {name}={ONBOARD}: {name} is not a follower of the mission "
                                     f"(an onboard agent is named after the follower it flies)")
                onboard.append(name)
                owned[name] = ()
                continue
            if ONBOARD in groups:
                raise InputError(f"--shards: {name}={groups}: {ONBOARD} stands alone (one part per onboard agent, "
                                 f"e.g. F6={ONBOARD})")
            owned[name] = tuple(sorted({g.strip() for g in groups.split(",") if g.strip()}))
            for g in [g.strip() for g in groups.split(",") if g.strip()]:
                if g not in index:
                    raise InputError(f"--shards: unknown group {g!r} (groups: {', '.join(group_names)})")
                if g in taken:
                    raise InputError(f"--shards: group {g} in both {taken[g]} and {name}")
                taken[g] = name
                for f in followers_of[index[g]]:
                    owner[f] = name
        missing = [g for g in group_names if g not in taken]
        if missing:
            raise InputError(f"--shards: groups {', '.join(missing)} are in no shard")
        if onboard and len(onboard) == len(shards):
            raise InputError("--shards: only onboard agents; a shard must own the groups (their leaders)")
        for a in onboard:                   # its group stays with its shard; the follower flies alone
            owner[a] = a
        return cls(tuple(shards), owner, frozenset(onboard), owned)

    @property
    def canonical(self) -> str:
        """The partition as one spec string: shards in their order (the first coordinates t0), each
        shard's groups sorted."""
        return ";".join(f"{s}={ONBOARD if s in self.onboard else ','.join(self.groups.get(s, ()))}"
                        for s in self.shards)

    @property
    def digest(self) -> str:
        """16 hex digits of SHA-256 of :attr:`canonical`: carried in every phase sample, so that a
        process given another partition is found at the first barrier."""
        import hashlib
        return hashlib.sha256(self.canonical.encode()).hexdigest()[:16]

    def shard_of_group(self, group: str) -> str | None:
        """The shard that owns group ``group`` (its leader vehicle and its followers not onboard)."""
        return next((s for s, gs in self.groups.items() if group in gs), None)

    @classmethod
    def of_mission(cls, spec: str, mission) -> "Partition":
        """:meth:`parse` with the groups and followers of a loaded :class:`gcs.mission.model.Mission`."""
        top = mission.top
        groups = list(top.group_names)
        followers = [[top.follower_names[i] for i in range(top.M) if int(top.group_of[i]) == k]
                     for k in range(len(groups))]
        return cls.parse(spec, groups, followers)

    def agents_of(self, shard: str) -> list[str]:
        return [a for a, s in self.owner.items() if s == shard]

    def plan(self, shard: str, top) -> tuple[np.ndarray, set]:
        """What shard ``shard`` flies and needs, from the mission's :class:`gcs.core.topology.Topology`:
        (own (M,) bool by follower index, the names of the other shards' followers that are
        in-neighbours of its own: what it subscribes to)."""
        names = top.follower_names
        own = np.array([self.owner.get(a) == shard for a in names])
        needs = {names[j] for i in np.flatnonzero(own) for j in top.neighbours(int(i)) if not own[j]}
        return own, needs


@dataclass
class RemoteStates:
    """What the other shards' agents last shared, for one tick.

    ``shared``: follower index -> :class:`Shared` (z_j, stamp), ``FormationLoop.step(remote=...)``;
    P, V (M, 3) their vehicles' measured positions and velocities (mission NED, m, m/s) and
    stamp (M,) their measurement times (formation s); NaN rows where nothing was received;
    ``leader_P``, ``leader_V`` (NL, 3), ``leader_stamp`` (NL,) the same of the real leader vehicles
    other shards fly (:attr:`Share.leader_names` order; None: no leaders given)."""

    shared: dict
    P: np.ndarray
    V: np.ndarray
    stamp: np.ndarray
    leader_P: np.ndarray | None = None
    leader_V: np.ndarray | None = None
    leader_stamp: np.ndarray | None = None
    leader_X: np.ndarray | None = None        # (NL, n) their states x_0k, for an agent pinned to one


def _endpoints(what: str, eps: Iterable[str], signed: bool = False) -> list[str]:
    """The endpoints, checked: tcp/127.0.0.1:PORT; with ``signed`` (a --share-key) any
    tcp/HOST:PORT, since every sample is then signed and checked (:func:`seal`)."""
    out = []
    for e in eps:
        m = _ENDPOINT.match(e)
        port = int(m.group(1)) if m else None
        if m is None and signed:
            m2 = _ENDPOINT_ANY.match(e)
            port = int(m2.group(2)) if m2 else None
        if port is None or not 0 < port < 65536:
            raise InputError(f"{what} {e!r}: expected tcp/127.0.0.1:PORT" + (
                " or tcp/HOST:PORT" if signed else
                " (loopback only unless --share-key is given: the shared data is then signed)"))
        out.append(e)
    return out


def zenoh_config(listen: Iterable[str] = (), connect: Iterable[str] = (), signed: bool = False):
    """A Zenoh config: peer mode, exactly these endpoints, multicast scouting and gossip off."""
    import zenoh
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(_endpoints("listen endpoint", listen, signed)))
    c.insert_json5("connect/endpoints", json.dumps(_endpoints("connect endpoint", connect, signed)))
    return c


def seal(payload: bytes, key: bytes, key_expr: str) -> bytes:
    """A signed payload: the kind byte's :data:`SIGNED` flag set and TAG_LEN bytes of HMAC-SHA256
    (the 32-byte shared key) over the key expression, a zero byte and the flagged payload appended.
    Binding the key expression keeps a sample from being replayed on another agent's key; replays
    on its own key are old by (epoch, sequence) and dropped as such."""
    import hmac
    b = bytearray(payload)
    b[_KIND_AT] |= SIGNED
    tag = hmac.new(key, key_expr.encode() + b"\0" + bytes(b), "sha256").digest()[:TAG_LEN]
    return bytes(b) + tag


def unseal(payload: bytes, key: bytes, key_expr: str) -> bytes | None:
    """The payload as it was before :func:`seal` (flag cleared, tag removed), or None when the tag does
    not match (another key, another key expression, a changed byte)."""
    import hmac
    if len(payload) <= _KIND_AT + TAG_LEN or not payload[_KIND_AT] & SIGNED:
        return None
    body, tag = payload[:-TAG_LEN], payload[-TAG_LEN:]
    want = hmac.new(key, key_expr.encode() + b"\0" + body, "sha256").digest()[:TAG_LEN]
    if not hmac.compare_digest(tag, want):
        return None
    b = bytearray(body)
    b[_KIND_AT] &= ~SIGNED & 0xFF
    return bytes(b)


# ---------------------------------------------------------------------------------------- the session
class Share:
    """One shard's data plane: publish its agents' shared states, receive the others'.

    mission: the mission's name (key expressions); shard: this shard's name; partition: the owner
    of every follower; names (M,): follower names by index; n: the model's state size; listen,
    connect: ``tcp/127.0.0.1:PORT`` endpoints; needs: follower names this shard uses (None: every
    remote one); max_future_s: a measurement time more than this ahead of the receiver's formation
    clock is refused (it would never go stale); inbox: the bound of the hand-over deque (samples);
    express: Zenoh publishers that skip batching (benchmarks/bench_share.py measured no gain here);
    batch: publish one sample per tick with all our agents on ``tvgf/<mission>/shard/<name>/agents``
    and subscribe to the other shards' (every shard of a flight must use the same mode; the
    per-agent keys stay for agents that fly alone, e.g. onboard).
    """

    def __init__(self, mission: str, shard: str, partition: Partition, names: Sequence[str], n: int, *,
                 listen: Iterable[str] = (), connect: Iterable[str] = (), needs: Iterable[str] | None = None,
                 max_future_s: float = 0.5, inbox: int = 1 << 16, epoch: int | None = None,
                 express: bool = False, batch: bool = False, agree: dict | None = None,
                 leaders: Sequence[tuple[str, str]] = (), key: bytes | None = None):
        import zenoh
        self.mission, self.shard = _check_name("mission", mission), _check_name("shard", shard)
        if shard not in partition.shards:
            raise InputError(f"--shard {shard}: not one of the shards {', '.join(partition.shards)}")
        self.partition, self.names, self.n = partition, list(names), int(n)
        #: how this process is named in messages: an onboard agent (tvgf agent) or a shard
        self.label = f"{'agent' if shard in partition.onboard else 'shard'} {shard}"
        self.held_groups: set[str] = set()        # the groups we hold (announced in our phase samples)
        #: our followers' measured states offered to the others' preflights (name -> x (n,)), in every
        #: phase sample until withdrawn (:meth:`offer_states`); theirs, as received (name -> x (n,))
        self.offered_states: dict | None = None
        self.remote_states: dict[str, np.ndarray] = {}
        self.mismatched: dict[str, str] = {}      # process -> the partition digest it was given (not ours)
        #: what every process of the flight must share (the mission's digest, the options the loop and
        #: the certificate rest on), in every phase sample; a process that differs is refused
        self.agree = {k: v for k, v in (agree or {}).items()}
        bad = [k for k, v in self.agree.items() if not (_NAME.match(k) and _option_value(v))]
        if bad or len(self.agree) > 32:
            raise ValueError(f"agree: bad entries {bad}")
        self.disagreed: dict[str, dict] = {}      # process -> {option: (theirs, ours)}
        #: the mission's real leader vehicles (name, group): ours are published on their leader key,
        #: the others' received (measured p, v for the distance monitor and the safety filter)
        self.leader_names = [nm for nm, _ in leaders]
        self.leader_owner = {nm: partition.shard_of_group(g) for nm, g in leaders}
        self._lindex = {nm: k for k, nm in enumerate(self.leader_names)}
        self.own_leaders = [k for k, nm in enumerate(self.leader_names) if self.leader_owner[nm] == shard]
        NL = len(self.leader_names)
        self._LP, self._LV = np.full((NL, 3), np.nan), np.full((NL, 3), np.nan)
        self._Lstamp = np.full(NL, np.nan)
        self._LX = np.full((NL, int(n)), np.nan)
        self.index = {a: i for i, a in enumerate(self.names)}
        self.own = [i for i, a in enumerate(self.names) if partition.owner.get(a) == shard]
        self.needs = None if needs is None else set(needs)
        self.max_future_s = float(max_future_s)
        self.epoch = time.time_ns() if epoch is None else int(epoch)
        self.seq = 0                  # per tick (agent samples)
        self.phase_seq = 0            # per phase sample (a separate key, a separate sequence)
        M = len(self.names)
        self._last: dict[str, tuple[int, int]] = {}            # agent or shard -> newest (epoch, seq)
        self._shared: dict[int, Shared] = {}
        self._P, self._V = np.full((M, 3), np.nan), np.full((M, 3), np.nan)
        self._stamp = np.full(M, np.nan)
        self._phases: dict[str, PhaseSample] = {}
        self._offsets: dict[str, list] = {}       # shard -> receive wall - send wall of its phase samples (s)
        # shard -> (our monotonic s at arrival, our formation t at arrival - its ft at sending) of its
        # phase samples over the last DRIFT_WINDOW_S, once our formation clock runs
        self._foffsets: dict[str, collections.deque] = {}
        self.formation_origin: float | None = None   # monotonic s of our formation t = 0
        self._heard: dict[str, float] = {}        # shard -> monotonic s of its last accepted sample
        self.t0_proposed: float | None = None     # the formation start we propose (UNIX s), in our phase samples
        self.published = 0
        self.unpublishable = 0
        self.received = 0
        self.accepted = 0
        self.lost = 0
        self.dropped: collections.Counter = collections.Counter()
        self._inbox: collections.deque = collections.deque(maxlen=int(inbox))
        #: the 32-byte shared key (--share-key): every payload signed and every received one checked
        self.key = None if key is None else bytes(key)
        if self.key is not None and len(self.key) != 32:
            raise ValueError("key: expected 32 bytes")
        self.session = zenoh.open(zenoh_config(listen, connect, signed=self.key is not None))
        remote = zenoh.Locality.REMOTE
        # the callback is the deque's own append: the only thing that runs on Zenoh's threads.
        # With ``needs`` one subscription per needed agent, so Zenoh routes only those to us (a
        # wildcard would bring every agent of every shard: at 2,000 vehicles that is the whole load)
        if batch:       # the batch keys of the shards that own what we need (of all the others if not told);
            # onboard agents publish per agent in every mode (one agent each): their agent keys
            keys = [key_batch(mission, o) for o in partition.shards if o != shard and o not in partition.onboard
                    and (self.needs is None or any(partition.owner.get(a) == o for a in self.needs))]
            keys += [key_agent(mission, a) for a in sorted(partition.onboard) if a != shard
                     and (self.needs is None or a in self.needs)]
        else:
            keys = [f"tvgf/{mission}/agent/*"] if self.needs is None else \
                [key_agent(mission, a) for a in sorted(self.needs) if partition.owner.get(a) not in (None, shard)]
        self._subs = [self.session.declare_subscriber(k, self._inbox.append, allowed_origin=remote) for k in keys]
        # phase samples are stamped with our wall clock on arrival (a few a second: one tuple built on
        # Zenoh's thread), for the clock offsets (:meth:`clock`); the agent samples are not
        self._phase_inbox: collections.deque = collections.deque(maxlen=4096)
        put, wall, mono = self._phase_inbox.append, time.time, time.monotonic
        self._subs.append(self.session.declare_subscriber(f"tvgf/{mission}/shard/*/phase",
                                                          lambda smp: put((wall(), mono(), smp)),
                                                          allowed_origin=remote))
        drop, block = zenoh.CongestionControl.DROP, zenoh.CongestionControl.BLOCK
        self.batch = bool(batch)
        per_agent = not batch or shard in partition.onboard
        self._pubs = {} if not per_agent else {
            i: self.session.declare_publisher(key_agent(mission, self.names[i]), congestion_control=drop,
                                              express=express) for i in self.own}
        self._batch_pub = None if per_agent else self.session.declare_publisher(
            key_batch(mission, shard), congestion_control=drop, express=express)
        self._phase_pub = self.session.declare_publisher(key_phase(mission, shard), congestion_control=block)
        self._leader_pubs = {k: self.session.declare_publisher(key_leader(mission, self.leader_names[k]),
                                                               congestion_control=drop, express=express)
                             for k in self.own_leaders}
        if len(self.own_leaders) < len(self.leader_names):
            self._subs.append(self.session.declare_subscriber(key_leader(mission, "*"), self._inbox.append,
                                                              allowed_origin=remote))
        self._prefix = f"tvgf/{mission}/agent/"
        self._leader_prefix = f"tvgf/{mission}/leader/"
        self._last_phase: str | None = None
        self._closed = False

    # ------------------------------------------------------------------ publish
    def publish(self, shared: dict, P: np.ndarray, V: np.ndarray) -> int:
        """Publish this shard's agents' states of one tick: ``shared`` (follower index -> Shared,
        e.g. :meth:`FormationLoop.own_shared`; other shards' entries are skipped), P, V (M, 3) the
        vehicles' measured positions and velocities (mission NED, m, m/s). One sequence number for
        the tick; one put per agent, or one for all of them (``batch``). Agents with a non-finite
        value are not published (counted). Returns how many agents were."""
        self.seq += 1
        records = []
        sent = 0
        for i in self.own:
            s = shared.get(i)
            if s is None:
                continue
            p, v = P[i], V[i]
            if not (math.isfinite(s.stamp) and np.isfinite(s.z).all() and np.isfinite(p).all()
                    and np.isfinite(v).all()):
                self.unpublishable += 1
                continue
            if self._batch_pub is not None:
                records.append((self.names[i], s.stamp, s.z, p, v))
            else:
                self._pubs[i].put(self._seal(key_agent(self.mission, self.names[i]),
                                             encode_agent(self.shard, self.epoch, self.seq, s.stamp, s.z, p, v)))
            sent += 1
        if records:
            self._batch_pub.put(self._seal(key_batch(self.mission, self.shard),
                                           encode_batch(self.shard, self.epoch, self.seq, self.n, records)))
        self.published += sent
        return sent

    def publish_leaders(self, stamps: np.ndarray, X: np.ndarray, P: np.ndarray, V: np.ndarray) -> int:
        """Publish this shard's real leader vehicles' measured states of one tick (after
        :meth:`publish`, with its sequence number): per leader k of ``leader_names``, ``stamps`` (NL,)
        measurement time (formation s), X (NL, n) x_0k, P, V (NL, 3) mission NED m, m/s. A leader
        with a non-finite value is not published (counted). Returns how many were."""
        sent = 0
        for k in self.own_leaders:
            if not (math.isfinite(stamps[k]) and np.isfinite(X[k]).all() and np.isfinite(P[k]).all()
                    and np.isfinite(V[k]).all()):
                self.unpublishable += 1
                continue
            self._leader_pubs[k].put(self._seal(key_leader(self.mission, self.leader_names[k]), encode_agent(
                self.shard, self.epoch, self.seq, float(stamps[k]), X[k], P[k], V[k])))
            sent += 1
        self.published += sent
        return sent

    def publish_phase(self, phase: str, seen: Iterable[str] = ()) -> None:
        """Say that this shard has reached ``phase`` (one of :data:`PHASES`) and has heard ``seen`` there."""
        if phase not in PHASES:
            raise ValueError(f"unknown phase {phase!r}")
        self.phase_seq += 1
        off = {p: min(v) for p, v in self._offsets.items() if v}
        ft = None if self.formation_origin is None else time.monotonic() - self.formation_origin
        foff = {p: d["one_way_min"] for p, d in self._formation_offsets().items()}
        self._phase_pub.put(self._seal(key_phase(self.mission, self.shard), encode_phase(
                                self.shard, self.epoch, self.phase_seq, phase, seen, wall=time.time(),
                                         t0=self.t0_proposed, off=off, part=self.partition.digest,
                                         held=self.held_groups, opts=self.agree or None,
                                         states=self.offered_states, ft=ft, foff=foff)))

    def offer_states(self, states: dict | None) -> None:
        """Carry our followers' and real leaders' measured states (vehicle name -> mission state x (n,))
        in our phase samples from now on (None: withdraw them), so that the other processes' preflights
        certify with our vehicles' measured errors instead of slot states (the upstream errors e_U(0) of
        :mod:`gcs.core.certificate`, the leaders' x_0k(0)). Values must be finite."""
        if states is None:
            self.offered_states = None
            return
        out = {}
        for k, x in states.items():
            x = np.asarray(x, dtype=float)
            if x.shape != (self.n,) or not np.isfinite(x).all():
                raise ValueError(f"offer_states: {k}: expected {self.n} finite numbers")
            out[k] = x.tolist()
        self.offered_states = out

    def _seal(self, key_expr: str, payload: bytes) -> bytes:
        """``payload`` signed for ``key_expr`` when this session has a key (:func:`seal`), else as it is."""
        return payload if self.key is None else seal(payload, self.key, key_expr)

    # ------------------------------------------------------------------ receive
    def _newer(self, who: str, epoch: int, seq: int) -> bool:
        last = self._last.get(who)
        if last is not None and (epoch, seq) <= last:
            return False
        if last is not None and epoch == last[0] and seq > last[1] + 1:
            self.lost += seq - last[1] - 1     # samples lost on the way, or ticks the sender had none
        self._last[who] = (epoch, seq)
        return True

    def _take(self, key: str, payload: bytes, t: float, arrived: float | None = None,
              arrived_mono: float | None = None) -> None:
        signed = len(payload) > _KIND_AT and bool(payload[_KIND_AT] & SIGNED)
        if signed and self.key is None:
            self.dropped["signed (no --share-key here)"] += 1
            return
        if self.key is not None:
            if not signed:
                self.dropped["unsigned"] += 1
                return
            payload = unseal(payload, self.key, key)
            if payload is None:
                self.dropped["bad signature"] += 1
                return
        try:
            got = decode(payload, self.n, self.needs)
        except Rejected as e:
            self.dropped[e.reason] += 1
            return
        if isinstance(got, PhaseSample):
            want = key_phase(self.mission, got.sender)
            if key == want and got.sender != self.shard and got.part is not None \
                    and got.part != self.partition.digest:
                self.mismatched[got.sender] = got.part        # another partition: the next barrier aborts
                self.dropped["partition mismatch"] += 1
                return
            if key == want and got.sender != self.shard and got.opts is not None and self.agree:
                diff = {k: (got.opts.get(k), v) for k, v in self.agree.items() if got.opts.get(k) != v}
                if diff:                                       # other options: the next barrier aborts
                    self.disagreed[got.sender] = diff
                    self.dropped["options mismatch"] += 1
                    return
            if key != want or got.sender not in self.partition.shards or got.sender == self.shard:
                self.dropped["not owner"] += 1
            elif not self._newer("shard/" + got.sender, got.epoch, got.seq):
                self.dropped["old sequence"] += 1
            else:
                self._phases[got.sender] = got
                if got.states:
                    for name, x in got.states.items():
                        if (self.partition.owner.get(name) == got.sender and name in self.index) or \
                                (name in self._lindex and self.leader_owner[name] == got.sender):
                            self.remote_states[name] = np.array(x)
                        else:                                  # not a follower or leader that sender flies
                            self.dropped["not owner"] += 1
                self.accepted += 1
                self._heard[got.sender] = time.monotonic()
                if arrived is not None and got.wall is not None:
                    off = self._offsets.setdefault(got.sender, [])
                    if len(off) < 10000:
                        off.append(arrived - got.wall)
                if arrived_mono is not None and got.ft is not None and self.formation_origin is not None:
                    w = self._foffsets.setdefault(got.sender, collections.deque())
                    w.append((arrived_mono, arrived_mono - self.formation_origin - got.ft))
            return
        if isinstance(got, BatchSample):
            if key != key_batch(self.mission, got.sender) or got.sender not in self.partition.shards \
                    or got.sender == self.shard:
                self.dropped["not owner"] += 1
                return
            for agent, rec in got.records:
                if isinstance(rec, Rejected):
                    self.dropped[rec.reason] += 1
                else:
                    self._accept(agent, rec, t)
            return
        if key.startswith(self._leader_prefix):
            self._accept_leader(key[len(self._leader_prefix):], got, t)
            return
        if not key.startswith(self._prefix):
            self.dropped["garbage"] += 1
            return
        self._accept(key[len(self._prefix):], got, t)

    def _accept_leader(self, leader: str, got: AgentSample, t: float) -> None:
        """One real leader's measured state from the shard that flies it (the checks of :meth:`_accept`)."""
        k = self._lindex.get(leader)
        if k is None:
            self.dropped["unknown leader"] += 1
        elif self.leader_owner[leader] != got.sender:
            self.dropped["not owner"] += 1
        elif got.sender == self.shard:
            self.dropped["own agent"] += 1
        elif got.stamp > t + self.max_future_s:
            self.dropped["future stamp"] += 1
        elif not self._newer("leader/" + leader, got.epoch, got.seq):
            self.dropped["old sequence"] += 1
        else:
            self._LP[k], self._LV[k], self._Lstamp[k], self._LX[k] = got.p, got.v, got.stamp, got.z
            self.accepted += 1
            self._heard[got.sender] = time.monotonic()

    def _accept(self, agent: str, got: AgentSample, t: float) -> None:
        """One agent's state, if it may be used (the checks after decoding)."""
        i = self.index.get(agent)
        if i is None:
            self.dropped["unknown agent"] += 1
        elif self.partition.owner.get(agent) != got.sender:
            self.dropped["not owner"] += 1
        elif got.sender == self.shard:
            self.dropped["own agent"] += 1
        elif self.needs is not None and agent not in self.needs:
            self.dropped["not needed"] += 1
        elif got.stamp > t + self.max_future_s:
            self.dropped["future stamp"] += 1
        elif not self._newer(agent, got.epoch, got.seq):
            self.dropped["old sequence"] += 1
        else:
            self._shared[i] = Shared(got.z, got.stamp)
            self._P[i], self._V[i], self._stamp[i] = got.p, got.v, got.stamp
            self.accepted += 1
            self._heard[got.sender] = time.monotonic()

    def _arrived(self):
        """The samples that have arrived, oldest first, at most those there when called (a flood
        cannot keep the tick draining)."""
        q = self._inbox
        for _ in range(len(q)):
            try:
                yield q.popleft()
            except IndexError:
                return

    def _take_sample(self, sample, t: float, *arrived) -> None:
        """Count one Zenoh sample and hand its key and bytes to :meth:`_take`; a sample that cannot
        even be read is counted as garbage and never reaches the loop."""
        self.received += 1
        try:
            key, payload = str(sample.key_expr), sample.payload.to_bytes()
        except Exception:
            self.dropped["garbage"] += 1
            return
        self._take(key, payload, t, *arrived)

    def drain(self, t: float) -> RemoteStates:
        """Take every sample that has arrived (call in the tick, on the loop's thread); ``t`` is the
        receiver's formation time (s). Returns the newest accepted state of every remote agent (the
        stale rule is the controller's, from the stamps)."""
        q = self._phase_inbox
        for _ in range(len(q)):
            try:
                arrived, arrived_mono, sample = q.popleft()
            except IndexError:
                break
            self._take_sample(sample, t, arrived, arrived_mono)
        for sample in self._arrived():
            self._take_sample(sample, t)
        return RemoteStates(dict(self._shared), self._P.copy(), self._V.copy(), self._stamp.copy(),
                            self._LP.copy(), self._LV.copy(), self._Lstamp.copy(), self._LX.copy())

    def feed(self, key: str, payload: bytes, t: float) -> None:
        """Validate one (key, payload) as if it had arrived (tests, and replay of recorded samples)."""
        self.received += 1
        self._take(key, payload, t)

    # ------------------------------------------------------------------ phases
    def phases(self) -> dict[str, str]:
        """The newest phase heard from every other shard."""
        return {s: p.phase for s, p in self._phases.items()}

    def barrier_step(self, phase: str, t: float = 0.0) -> bool:
        """One round of the phase barrier (non-blocking): drain, publish our phase with the shards
        heard at it (or further on), and say whether every other shard is there and has heard us.

        Correct on Zenoh's reliable, ordered links: when shard s has heard us, our link to s is up,
        so the sample we publish on leaving (which names s) reaches s too."""
        self.drain(t)
        self._last_phase = phase
        k = PHASES.index(phase)
        others = [s for s in self.partition.shards if s != self.shard]
        there = {s for s in others if s in self._phases and PHASES.index(self._phases[s].phase) >= k}
        self.publish_phase(phase, there)
        return all(s in there and (self.shard in self._phases[s].seen or PHASES.index(self._phases[s].phase) > k)
                   for s in others)

    def keepalive(self) -> None:
        """Re-publish the phase this shard last reached (with the shards heard there): a sign of life
        between barriers (the flight calls it at 1 Hz), so that a barrier can tell a shard that is
        slow from one that is gone (:meth:`barrier` ``silent_s``). Nothing before the first barrier."""
        phase = self._last_phase
        if phase is None:
            return
        k = PHASES.index(phase)
        there = {s for s in self.partition.shards if s != self.shard and s in self._phases
                 and PHASES.index(self._phases[s].phase) >= k}
        self.publish_phase(phase, there)

    async def barrier(self, phase: str, timeout_s: float, poll_s: float = 0.05, t: float = 0.0,
                      silent_s: float | None = None) -> float:
        """Wait (on the asyncio loop) until every shard has reached ``phase``; returns the wait (s).
        After ``timeout_s`` raises :class:`FlightError` naming the shards missing: the caller aborts
        safely (its vehicles hold or land), nobody waits forever. ``silent_s``: give up at once when
        a shard that was heard before has sent nothing for that long (its process is gone; shards
        send :meth:`keepalive` samples between barriers)."""
        start = time.monotonic()
        while not self.barrier_step(phase, t) or self.mismatched or self.disagreed:
            self.check_partition()
            if silent_s is not None:
                gone = {s: q for s, q in self.silence().items() if q is not None and q > silent_s
                        and (s not in self._phases or PHASES.index(self._phases[s].phase) < PHASES.index(phase)
                             or self.shard not in self._phases[s].seen)}
                if gone:
                    raise FlightError(f"{self.label}: phase {phase} not reached by {', '.join(sorted(gone))}: "
                                      + ", ".join(f"{s} silent for {q:.1f} s" for s, q in sorted(gone.items()))
                                      + f" (> {silent_s:g} s; its process gone?)")
            if time.monotonic() - start > timeout_s:
                missing = [s for s in self.partition.shards if s != self.shard
                           and (s not in self._phases or PHASES.index(self._phases[s].phase) < PHASES.index(phase))]
                keys = {r: self.dropped[r] for r in ("unsigned", "bad signature", "signed (no --share-key here)")
                        if self.dropped.get(r)}
                hint = (" (dropped: " + ", ".join(f"{n} {r}" for r, n in keys.items())
                        + ": give every process the same --share-key)") if keys else ""
                raise FlightError(f"{self.label}: phase {phase} not reached by "
                                  f"{', '.join(missing) or 'all (they have not heard us)'} within {timeout_s:g} s{hint}")
            await asyncio.sleep(poll_s)
        return time.monotonic() - start

    # ------------------------------------------------------------------ formation start and clocks
    def propose_t0(self, t0_wall: float) -> None:
        """Propose the common formation start t0 (UNIX s): carried in every phase sample from now on
        (one is published at once, at the phase this shard last reached)."""
        self.t0_proposed = float(t0_wall)
        last = self._last_phase or PHASES[0]
        others = [s for s in self.partition.shards if s != self.shard]
        self.publish_phase(last, [s for s in others if s in self._phases])

    def check_partition(self) -> None:
        """FlightError (one line) when a process of this flight was given another partition (its phase
        samples carry another :attr:`Partition.digest`): every process must be given the same ``--shards``;
        or other settings (``agree``: the mission file's digest, the rate, the loop, ...), naming them."""
        if self.mismatched:
            s, theirs = sorted(self.mismatched.items())[0]
            raise FlightError(f"{self.label}: {s} was given another --shards (partition {theirs}, ours "
                              f"{self.partition.digest} = {self.partition.canonical!r}): every process of a flight "
                              "must be given the same partition")
        if self.disagreed:
            s, diff = sorted(self.disagreed.items())[0]
            what = "; ".join(f"{k} {theirs!r}, ours {ours!r}" for k, (theirs, ours) in sorted(diff.items()))
            raise FlightError(f"{self.label}: {s} flies other settings ({what}): every process of a flight must "
                              "be given the same mission file and the same options the loop and its certificate "
                              "rest on")

    # ------------------------------------------------------------------ group holds across processes
    def hold(self, group: str) -> None:
        """Announce that we hold ``group`` (a group hold): in this and every later phase sample, one
        published at once, so the group's members flown by other processes (an onboard agent, the
        shard of an onboard agent's group) hold too (:meth:`holds`)."""
        if group in self.held_groups:
            return
        self.held_groups.add(group)
        if self._last_phase is not None and not self._closed:
            self.keepalive()

    def holds(self) -> dict[str, tuple[str, ...]]:
        """The groups every other process announced it holds (process -> group names; from its newest
        phase sample)."""
        return {s: p.held for s, p in self._phases.items() if p.held}

    def t0_from(self, shard: str) -> float | None:
        """The formation start (UNIX s) ``shard`` proposes, if heard."""
        p = self._phases.get(shard)
        return None if p is None else p.t0

    async def wait_t0(self, coordinator: str, timeout_s: float, poll_s: float = 0.02, t: float = 0.0,
                      silent_s: float | None = None) -> float:
        """Wait (on the asyncio loop) for the coordinator's proposed t0 (UNIX s); FlightError naming it
        after ``timeout_s``, or once it has been silent for ``silent_s``."""
        start = time.monotonic()
        while True:
            self.drain(t)
            self.check_partition()
            t0 = self.t0_from(coordinator)
            if t0 is not None:
                return t0
            quiet = self.silence().get(coordinator)
            if silent_s is not None and quiet is not None and quiet > silent_s:
                raise FlightError(f"{self.label}: no formation start (t0) from shard {coordinator}: "
                                  f"{coordinator} silent for {quiet:.1f} s (> {silent_s:g} s; its process gone?)")
            if time.monotonic() - start > timeout_s:
                raise FlightError(f"{self.label}: no formation start (t0) from shard {coordinator} "
                                  f"within {timeout_s:g} s")
            await asyncio.sleep(poll_s)

    def clock(self) -> dict:
        """Clock offsets per other shard (s), from the phase samples' wall clocks: ``one_way_min`` /
        ``one_way_p50`` the receive wall minus the send wall here (one-way latency + their clock's
        lag behind ours), ``n`` samples, and when the peer reported its own direction, the two-way
        estimates ``skew`` = (ours - theirs) / 2 (our clock minus theirs, s) and ``latency`` =
        (ours + theirs) / 2 (NTP's rule on the smallest offsets: exact for a symmetric path)."""
        out = {}
        for peer, offs in self._offsets.items():
            if not offs:
                continue
            a = np.array(offs)
            d = {"n": int(a.size), "one_way_min": float(a.min()), "one_way_p50": float(np.median(a))}
            back = (self._phases.get(peer).off or {}).get(self.shard) if peer in self._phases else None
            if back is not None:
                d["skew"] = (d["one_way_min"] - back) / 2.0
                d["latency"] = (d["one_way_min"] + back) / 2.0
            out[peer] = d
        return out

    def start_formation_clock(self, origin_mono: float) -> None:
        """Our formation clock runs from now: t = time.monotonic() - ``origin_mono`` (s). Our phase
        samples carry it (``ft``) and the other shards' are compared with it, for the skew drift
        during the formation (:meth:`formation_clock`)."""
        self.formation_origin = float(origin_mono)

    def _formation_offsets(self) -> dict[str, dict]:
        """Per other shard over the last :data:`DRIFT_WINDOW_S`: ``one_way_min`` (s, our formation
        t at arrival minus its ft at sending: latency + our formation clock minus its) and ``n``."""
        out, old = {}, time.monotonic() - DRIFT_WINDOW_S
        for peer, w in self._foffsets.items():
            while w and w[0][0] < old:
                w.popleft()
            if w:
                out[peer] = {"one_way_min": min(v for _, v in w), "n": len(w)}
        return out

    def formation_clock(self) -> dict[str, dict]:
        """How far each other shard's formation clock has drifted from ours since t0 (issue 12):
        over the last :data:`DRIFT_WINDOW_S` of phase samples (the 1-Hz keepalives), ``one_way_min``
        and ``n`` (:meth:`_formation_offsets`) and, once the peer reports its own direction
        (``foff``), the two-way estimates ``skew`` = (ours - theirs) / 2 (our formation clock minus
        its, s; 0 at t0 up to the t0 check's uncertainty) and ``uncertainty`` = (ours + theirs) / 2,
        half the round trip: the bound on the estimate's error (NTP's rule, as :meth:`clock`). A
        stamp of that peer read on our clock is ``skew`` too old, give or take ``uncertainty``."""
        out = self._formation_offsets()
        for peer, d in out.items():
            back = (self._phases[peer].foff or {}).get(self.shard) if peer in self._phases else None
            if back is not None:
                d["skew"] = (d["one_way_min"] - back) / 2.0
                d["uncertainty"] = max(0.0, (d["one_way_min"] + back) / 2.0)
        return out

    def clock_check(self, bound_s: float) -> dict[str, dict]:
        """How well each other shard's clock is known, against ``bound_s`` (the certified latency of
        shared states, s): per peer ``uncertainty_s``, the bound on the error of the skew estimate
        (the two-way rule's error is at most half the round trip, i.e. its ``latency``; with no
        two-way estimate yet, the one-way offset itself, skew and latency together, |one_way_min|)
        and ``ok`` (uncertainty <= bound). A stamp from that peer is wrong by up to the uncertainty,
        so the ages the certificate assumes hold only when it fits the bound (:class:`Flight`
        refuses the formation otherwise)."""
        out = {}
        for peer, d in self.clock().items():
            u = d["latency"] if "latency" in d else abs(d["one_way_min"])
            out[peer] = {"uncertainty_s": float(u), "two_way": "latency" in d, "ok": bool(u <= bound_s)}
        return out

    def silence(self) -> dict[str, float | None]:
        """Per other shard: s since its last accepted sample (agent or phase; None: never heard)."""
        now = time.monotonic()
        return {s: (None if s not in self._heard else now - self._heard[s])
                for s in self.partition.shards if s != self.shard}

    # ------------------------------------------------------------------ the record
    def counters(self) -> dict:
        """Figures for the run folder: published, received, accepted, lost (sequence gaps), dropped by reason."""
        return {"published": self.published, "unpublishable": self.unpublishable, "received": self.received,
                "accepted": self.accepted, "lost": self.lost, "dropped": dict(self.dropped)}

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self.session.close()
        except Exception:       # closing twice or after Zenoh's own shutdown: nothing left to release
            pass

    def __enter__(self) -> "Share":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
