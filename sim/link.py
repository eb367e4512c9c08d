"""UDP endpoints on 127.0.0.1 and the per-vehicle fault gate.

An :class:`Endpoint` is one non-blocking UDP socket bound to
``127.0.0.1:bind_port`` that sends to ``127.0.0.1:remote_port`` plus every
address it has heard from (like PX4, which answers whoever talks to it).
Outgoing MAVLink frames are *bundled*: queued bytes are sent as one datagram
per remote at the end of a fleet tick (or earlier when the MTU is reached),
as PX4's UDP link does.  Receivers (MAVSDK, pymavlink) parse several
messages per datagram.

In per-vehicle mode each vehicle owns its endpoints; in shared-link mode all
vehicles use one endpoint (one port, distinct sysids) and incoming messages
are routed by ``target_system``.

Sending to a port nobody listens on gives ECONNREFUSED on Linux: it is
counted and ignored.
"""

from __future__ import annotations

import errno
import hashlib
import random
import socket
import time
from typing import Callable, List, Optional, Tuple

from pymavlink.dialects.v20 import common as mavlink

from gcs.mavlink import framing
from sim.faults import FaultSpec

LOOPBACK = "127.0.0.1"
MTU = 1400  # bytes per bundled datagram
RECV_BATCH = 64  # max datagrams read per readiness event

Addr = Tuple[str, int]


SIGN_NEW_STREAM_MAX_BEHIND = 6000 * 1000  # 10 us units (60 s), as pymavlink and the signing spec
SIGNING_EPOCH_UNIX_S = 1420070400         # 2015-01-01 00:00 UTC: signing timestamps count 10 us from it


class SigningParser(mavlink.MAVLink):
    """pymavlink parser whose signature check verifies the HMAC *before*
    touching the replay window.  pymavlink 2.4.50 stores a frame's timestamp
    for its (link_id, sysid, compid) stream before comparing the signature,
    so one forged frame with a far-future timestamp would lock out the real
    sender of that stream."""

    def check_signature(self, msgbuf, srcSystem: int, srcComponent: int) -> bool:
        sig = self.signing
        h = hashlib.sha256()
        h.update(sig.secret_key)
        h.update(msgbuf[:-6])
        if h.digest()[:6] != bytes(msgbuf[-6:]):
            return False
        tlow, thigh = self.mav_sign_unpacker.unpack(msgbuf[-12:-6])
        timestamp = tlow + (thigh << 32)
        stream_key = (msgbuf[-13], srcSystem, srcComponent)
        last = sig.stream_timestamps.get(stream_key)
        if last is not None:
            if timestamp <= last:
                return False  # replayed or old
        elif timestamp + SIGN_NEW_STREAM_MAX_BEHIND < sig.timestamp:
            return False  # new stream too far in the past
        sig.stream_timestamps[stream_key] = timestamp
        sig.timestamp = max(sig.timestamp, timestamp)
        return True


def make_parser(signing_key: Optional[bytes]) -> mavlink.MAVLink:
    """A robust MAVLink 2 parser; with a key it rejects unsigned/badly signed
    messages (they come out as MAVLink_bad_data)."""
    p = SigningParser(None) if signing_key is not None else mavlink.MAVLink(None)
    p.robust_parsing = True
    if signing_key is not None:
        p.signing.secret_key = signing_key
        p.signing.sign_outgoing = False
        p.signing.allow_unsigned_callback = None
    return p


def make_encoder(sysid: int, compid: int, signing_key: Optional[bytes], link_id: int = 0) -> mavlink.MAVLink:
    """A MAVLink 2 encoder with this vehicle's ids; signs when given a key."""
    e = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if signing_key is not None:
        e.signing.secret_key = signing_key
        e.signing.sign_outgoing = True
        e.signing.link_id = link_id
        # 10 us units since 2015-01-01, as the MAVLink signing spec says
        e.signing.timestamp = int((time.time() - SIGNING_EPOCH_UNIX_S) * 100_000)
    return e


class Endpoint:
    """One UDP socket on loopback.

    bind_port: local port we listen on (0: the OS chooses; ``bind_port`` then holds its choice);
    remote_port: default destination (0: none, the endpoint only answers the peers it heard from).
    """

    def __init__(self, bind_port: int, remote_port: int, signing_key: Optional[bytes] = None,
                 max_peers: int = 4):
        self.default_remote: Optional[Addr] = (LOOPBACK, remote_port) if remote_port else None
        self.remotes: List[Addr] = [self.default_remote] if self.default_remote else []
        self.max_peers = max_peers
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 21)
        except OSError:
            pass
        try:
            self.sock.bind((LOOPBACK, bind_port))
        except OSError:
            self.sock.close()
            raise
        self.bind_port = self.sock.getsockname()[1]      # the OS's choice when bind_port is 0
        self.sock.setblocking(False)
        self.parser = make_parser(signing_key)
        self.fast = signing_key is None  # unsigned traffic: hot messages bypass pymavlink
        self._out = bytearray()
        self.dirty: Optional[set] = None  # the fleet's set of endpoints with queued bytes
        self.sent_datagrams = 0
        self.send_errors = 0
        self.recv_datagrams = 0
        self.rx_bad = 0

    def fileno(self) -> int:
        return self.sock.fileno()

    def learn(self, addr: Addr) -> None:
        """Remember a sender so replies and telemetry reach it."""
        if addr not in self.remotes:
            first = 1 if self.default_remote else 0       # the default destination is never dropped
            if len(self.remotes) - first >= self.max_peers:
                del self.remotes[first]                   # drop the oldest learned peer
            self.remotes.append(addr)

    # ------------------------------------------------------------------ output
    def queue(self, data: bytes) -> None:
        """Queue one MAVLink frame for the next bundled datagram."""
        if len(self._out) + len(data) > MTU:
            self.flush()
        if not self._out and self.dirty is not None:
            self.dirty.add(self)
        self._out += data

    def flush(self) -> None:
        if not self._out:
            return
        data = bytes(self._out)
        self._out.clear()
        for addr in self.remotes:
            self.sendto(data, addr)

    def sendto(self, data: bytes, addr: Addr) -> None:
        try:
            self.sock.sendto(data, addr)
            self.sent_datagrams += 1
        except OSError as exc:  # ECONNREFUSED (nobody listening), ENOBUFS, EAGAIN...
            self.send_errors += 1
            if exc.errno not in (errno.ECONNREFUSED, errno.ENOBUFS, errno.EAGAIN,
                                 errno.EWOULDBLOCK, errno.EHOSTUNREACH, errno.ENETUNREACH):
                raise

    # ------------------------------------------------------------------- input
    def recv_batch(self) -> List[Tuple[bytes, Addr]]:
        out = []
        for _ in range(RECV_BATCH):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:  # ICMP from an earlier send
                continue
            except OSError:
                break
            out.append((data, addr))
        self.recv_datagrams += len(out)
        return out

    def parse(self, data: bytes) -> list:
        """Decode one datagram into MAVLink messages; never raises.
        Bad/unsigned/garbage frames are dropped (counted in rx_bad)."""
        if self.fast:
            split = framing.split_setpoints(data)
            if split is not None:
                fast, other, bad = split
                self.rx_bad += bad
                if not other:
                    return fast
                return fast + self._parse_pymavlink(b"".join(other))
        return self._parse_pymavlink(data)

    def _parse_pymavlink(self, data: bytes) -> list:
        p = self.parser
        try:
            msgs = p.parse_buffer(data) or []
        except Exception:  # malformed beyond what robust_parsing catches
            msgs = []
            self.rx_bad += 1
        # a datagram holds whole frames: never carry partial bytes over
        p.buf = bytearray()
        p.buf_index = 0
        p.expected_length = mavlink.HEADER_LEN_V1 + 2
        good = []
        for m in msgs:
            if m.get_type() in ("BAD_DATA", "UNKNOWN") or m.get_msgId() < 0:
                self.rx_bad += 1
                continue
            good.append(m)
        return good

    def close(self) -> None:
        try:
            self.flush()
        except OSError:
            pass
        self.sock.close()


class FaultGate:
    """Decides, for one vehicle, whether a datagram passes and how late.

    ``clock()`` returns seconds since fleet start.
    """

    def __init__(self, spec: FaultSpec, clock: Callable[[], float], rng: random.Random):
        self.spec = spec
        self.clock = clock
        self.rng = rng
        self.dropped = 0

    @property
    def delay_s(self) -> float:
        return self.spec.latency_ms / 1000.0

    def passes(self) -> bool:
        s = self.spec
        if s.link_cuts and s.link_cut_at(self.clock()):
            self.dropped += 1
            return False
        if s.loss_pct > 0.0 and self.rng.random() * 100.0 < s.loss_pct:
            self.dropped += 1
            return False
        return True


class VehicleLink:
    """One vehicle's channel ("api" or "gcs") over an endpoint: its own
    encoder (sysid, compid 1, sequence numbers, signing) and fault gates."""

    def __init__(self, name: str, endpoint: Endpoint, encoder: mavlink.MAVLink,
                 gate: FaultGate, schedule: Callable[[float, Callable[[], None]], None],
                 now: Callable[[], float]):
        self.name = name
        self.endpoint = endpoint
        self.mav = encoder
        self.gate = gate
        self._schedule = schedule
        self._now = now
        self.tx = 0
        self.heard: set = set()  # (sysid, compid) of every sender heard on this link (MAVLink routing)
        self.fast = not encoder.signing.sign_outgoing  # unsigned: hot messages packed by gcs.mavlink.framing

    def send(self, msg) -> None:
        """Encode and send one pymavlink message object (through the faults)."""
        mav = self.mav
        try:
            data = msg.pack(mav)
        except Exception:  # a value out of range for its field: skip, keep flying
            return
        mav.seq = (mav.seq + 1) % 256  # pymavlink advances seq in send(), not pack()
        self.send_bytes(data)

    def send_bytes(self, data: bytes) -> None:
        g = self.gate
        if not g.passes():
            return
        self.tx += 1
        d = g.spec.latency_ms
        if d > 0.0:
            ep = self.endpoint
            self._schedule(self._now() + d / 1000.0, lambda: ep.queue(data))
        else:
            self.endpoint.queue(data)
