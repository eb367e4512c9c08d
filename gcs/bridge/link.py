"""One MAVLink connection (a pymavlink URL) shared by any number of vehicles.

URL forms (pymavlink's): ``udpin:HOST:PORT`` (listen; replies go to the address each system
was last heard from, so several PX4 instances may share one port), ``udpout:HOST:PORT``,
``tcp:HOST:PORT``, ``/dev/ttyUSB0:57600`` (serial device and baud).

TCP (ArduPilot SITL's SERIAL0) is our own :class:`TcpStream`, never pymavlink's ``mavtcp``: with
``autoreconnect`` mavtcp sleeps 2 s in every ``recv`` and ``send`` while the peer is gone (measured
on ArduCopter SITL), which stalls the ground station's event loop; without it, it prints "EOF on
TCP socket" on every call and never comes back. TcpStream never blocks and never prints: a closed
connection is counted (``Link.disconnects``) and reconnected in the background, one non-blocking
attempt at most every ``RECONNECT_S``; the vehicle's silence is what the flight's watchdog sees.

The link owns its MAVLink encoder (one sequence counter per link), signs everything it sends
when given a key, and can ignore unsigned telemetry. On a UDP server link a vehicle's address is
learned once, when it is first heard; frames claiming its system id from another address are
dropped and counted (``spoofed``) unless the flight's ``allow_rebind`` policy accepts the move (a
valid signature, or before arming), so an unsigned stranger cannot take a vehicle's commands. Without a
valid signature the policy is asked only once the bound address has been silent for ``REBIND_QUIET_S``
(a vehicle that rebooted onto a new port): while the vehicle is heard, a stranger's frames are dropped
even on the ground, so one cannot steal the binding just before the arm. On a ``udpout`` link (not a
broadcast) the vehicle can only answer from the address we send to: that address is bound from the start,
and frames claiming an autopilot from anywhere else are spoofed, even before the vehicle is first heard. Every message received or sent is appended
to the run's telemetry log (``.tlog``: 8-byte big-endian microseconds since the epoch, then the
raw MAVLink frame; readable by pymavlink's mavlogdump.py and ground stations).
"""
from __future__ import annotations

import os
import re
import socket
import struct
import time

os.environ.setdefault("MAVLINK20", "1")     # pymavlink: MAVLink 2 dialect (signing needs it)
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from gcs.errors import InputError  # noqa: E402
from gcs.mavlink import framing as fastpath  # noqa: E402

__all__ = ["Link", "LinkError", "TlogWriter", "check_url"]

GCS_COMPONENT = mavlink.MAV_COMP_ID_MISSIONPLANNER
REBIND_QUIET_S = 1.0        # s of silence from a vehicle's bound address before an unsigned move is considered


class LinkError(InputError):
    """A URL that cannot be opened; the text says which and what was expected."""


_UDP = re.compile(r"^(udpin|udpout|udp|tcp|tcpin):([^:]+):(\d+)$")
_SERIAL = re.compile(r"^(/dev/[^:]+|COM\d+)(?::(\d+))?$")


def check_url(url: str) -> str:
    """Validate a pymavlink URL's syntax; returns it or raises LinkError (one line)."""
    m = _UDP.match(url)
    if m:
        port = int(m.group(3))
        if not 1 <= port <= 65535:
            raise LinkError(f"URL '{url}': expected PORT in 1..65535")
        return url
    if _SERIAL.match(url):
        return url
    raise LinkError(f"URL '{url}': expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or /dev/DEVICE:BAUD")


class TlogWriter:
    """Append-only .tlog (timestamped raw MAVLink frames); flushed at least once a second."""

    def __init__(self, path: str):
        self.fh = open(path, "wb", buffering=1 << 16)
        self.count = 0
        self._last_flush = time.monotonic()

    def write(self, frame: bytes, t_wall: float | None = None) -> None:
        us = int((time.time() if t_wall is None else t_wall) * 1e6)
        self.fh.write(struct.pack(">Q", us) + bytes(frame))
        self.count += 1

    def maybe_flush(self) -> None:
        now = time.monotonic()
        if now - self._last_flush > 1.0:
            self.fh.flush()
            self._last_flush = now

    def close(self) -> None:
        if not self.fh.closed:
            self.fh.flush()
            self.fh.close()


RECONNECT_S = 1.0          # s between reconnection attempts of a TCP link


class TcpStream(mavutil.mavfile):
    """A MAVLink stream over TCP that never blocks: non-blocking connect, recv and send, and a
    background reconnect after the peer closes. ``fd`` changes on reconnect (see ``on_fd_change``)."""

    def __init__(self, host: str, port: int, source_system: int, source_component: int):
        self.destination_addr = (host, int(port))
        self.port: socket.socket | None = None
        self.connected = False
        self.disconnects = 0
        self.on_fd_change = None                       # callback(old_fd, new_fd)
        self._next_try = 0.0
        self._connect()
        mavutil.mavfile.__init__(self, self.port.fileno(), f"tcp:{host}:{port}", source_system=source_system,
                                 source_component=source_component)

    def _connect(self) -> None:
        old = self.port.fileno() if self.port is not None else None
        if self.port is not None:
            self.port.close()
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setblocking(False)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        err = s.connect_ex(self.destination_addr)
        self.port = s
        self.connected = err == 0
        self._next_try = time.monotonic() + RECONNECT_S
        if old is not None:
            self.fd = s.fileno()
            if self.on_fd_change is not None:
                self.on_fd_change(old, self.fd)

    def _check_connected(self) -> bool:
        if self.connected:
            return True
        err = self.port.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
        if err == 0:
            try:
                self.port.getpeername()
                self.connected = True
                return True
            except OSError:
                pass
        if time.monotonic() >= self._next_try:
            self._connect()
        return self.connected

    def _lost(self) -> None:
        if self.connected:
            self.disconnects += 1
        self.connected = False
        self._connect()

    def recv(self, n=None) -> bytes:
        if not self._check_connected():
            return b""
        try:
            data = self.port.recv(65536 if n is None else n)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            self._lost()
            return b""
        if not data:                                    # EOF: the peer closed
            self._lost()
        return data

    def write(self, buf) -> None:
        if not self._check_connected():
            return
        try:
            self.port.send(buf)
        except (BlockingIOError, InterruptedError):
            pass                                        # a full send buffer drops this frame
        except OSError:
            self._lost()

    def close(self) -> None:
        if self.port is not None:
            self.port.close()


class Link:
    """A MAVLink connection. ``read()`` drains what has arrived; ``send(msg, sysid)`` encodes, signs,
    logs and sends one message to system ``sysid``."""

    def __init__(self, url: str, source_system: int = 255, key: bytes | None = None,
                 require_signed: bool = False, tlog: TlogWriter | None = None):
        self.url = check_url(url)
        self.tlog = tlog
        try:
            if url.startswith("tcp:"):
                _, host, port = url.split(":")
                self.conn = TcpStream(host, int(port), source_system, GCS_COMPONENT)
            else:
                self.conn = mavutil.mavlink_connection(url, source_system=source_system,
                                                       source_component=GCS_COMPONENT, dialect="common")
        except OSError as exc:
            raise LinkError(f"URL '{url}': cannot open ({exc.strerror or exc})") from None
        except Exception as exc:   # pymavlink raises ValueError / SerialException / etc.
            raise LinkError(f"URL '{url}': cannot open ({type(exc).__name__}: {exc})") from None
        self.mav = self.conn.mav
        self.mav.robust_parsing = True
        self.is_udp_server = isinstance(self.conn, mavutil.mavudp) and self.conn.udp_server
        self.sock = self.conn.port if isinstance(self.conn, mavutil.mavudp) else None
        if self.sock is not None:
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 21)
            except OSError:
                pass
        self.signed = key is not None
        self.unsigned_rejected = 0
        if key is not None:
            def allow_unsigned(mav, msgid):
                if require_signed:
                    self.unsigned_rejected += 1
                    return False
                return True
            self.conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=allow_unsigned)
        self.decode: set[int] | None = None       # message ids to decode (None: all); see fastpath.split
        self.addr: dict[int, tuple] = {}          # sysid -> UDP address it was first heard from (bound)
        self.spoofed: dict[int, int] = {}         # sysid -> frames dropped: from another address than the bound one
        self.allow_rebind = None                  # callback(sysid, signed, old, new) -> bool
        self.on_spoof = None                      # callback(sysid, bound, new): once per stranger address
        self._spoof_reported: set = set()
        self.rebind_quiet_s = REBIND_QUIET_S
        self.heard: dict[int, float] = {}         # sysid -> monotonic s of its last frame from the bound address
        self.expected_addr = None                 # udpout: the only address a vehicle can answer from
        if self.sock is not None and not self.is_udp_server and not getattr(self.conn, "broadcast", False):
            try:
                host, port = self.conn.destination_addr
                self.expected_addr = (socket.gethostbyname(host), int(port))
            except (OSError, TypeError, ValueError):
                self.expected_addr = None
        self.on_frame = None                      # callback(frame bytes) for every accepted frame (--forward)
        self.last_seq: dict[tuple[int, int], int] = {}
        self.received: dict[int, int] = {}        # sysid -> messages received
        self.lost: dict[int, int] = {}            # sysid -> messages lost (sequence gaps)
        self.bad = 0
        self.sent = 0
        self.send_errors = 0

    def fileno(self) -> int:
        return self.conn.fd

    @property
    def disconnects(self) -> int:
        """Times a TCP peer closed the connection (0 for UDP and serial)."""
        return getattr(self.conn, "disconnects", 0)

    # ------------------------------------------------------------------ receive
    def read(self) -> list:
        """All messages that have arrived (non-blocking); each with ``_addr`` (UDP) set."""
        out = []
        if self.sock is not None:
            for _ in range(4096):
                try:
                    data, addr = self.sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except ConnectionRefusedError:   # ICMP from an earlier send to a closed port
                    continue
                except OSError:
                    break
                self._parse(data, addr, out)
        else:
            try:
                data = self.conn.recv(65535)
            except OSError:                       # a serial port gone away
                data = b""
            if data:
                self._parse(bytes(data) if not isinstance(data, bytes) else data, None, out)
        return out

    def _parse(self, data, addr, out) -> None:
        msgs, seqs, raw = [], None, ()
        if self.sock is not None and not self.signed:      # whole frames per datagram: fast path
            res = fastpath.split(data, self.decode)
            if res is not None:
                msgs, data, nbad, seqs, raw = res
                self.bad += nbad
        if data:
            mav = self.mav
            if self.sock is not None and mav.buf_len():
                # UDP: a datagram holds whole frames and never continues one. A partial frame left by the
                # last datagram (a stranger's truncated frame) would swallow the start of this one: the
                # vehicle's next frames were lost (3.5 % under a garbage flood, signed links)
                self.bad += 1
                mav.buf, mav.buf_index = bytearray(), 0
                mav.expected_length, mav.have_prefix_error = mavlink.HEADER_LEN_V1 + 2, False
            try:
                parsed = self.mav.parse_buffer(data) or []
            except Exception:                                # noqa: BLE001 - pymavlink raises many kinds
                parsed, self.bad = [], self.bad + 1
            good = [m for m in parsed if m.get_type() not in ("BAD_DATA", "UNKNOWN")]
            self.bad += len(parsed) - len(good)
            msgs += good
        if seqs is None:                                     # wire order = parse order
            seqs = [(m.get_srcSystem(), m.get_srcComponent(), m.get_seq()) for m in msgs]
        blocked = self._blocked(addr, msgs, seqs) if addr is not None else set()
        if addr is not None:             # a stranger's frames as a bound sysid (any component): not loss, not relayed
            bound = self.addr
            blocked |= {src for src, _, _ in seqs if bound.get(src, addr) != addr}
        for src, comp, seq in seqs:                          # loss from sequence gaps, in wire order
            if src in blocked:
                continue
            key = (src, comp)
            last = self.last_seq.get(key)
            if last is not None:
                gap = (seq - last - 1) % 256
                if gap < 128:          # larger jumps: a reboot or a reordering, not counted as loss
                    self.lost[src] = self.lost.get(src, 0) + gap
            self.last_seq[key] = seq
        now = time.time()
        for frame in raw:                                    # not decoded: logged and counted only
            src = frame[5]
            if src in blocked:
                continue
            self.received[src] = self.received.get(src, 0) + 1
            if self.tlog is not None:
                self.tlog.write(frame, now)
            if self.on_frame is not None:
                self.on_frame(bytes(frame))
        for m in msgs:
            src = m.get_srcSystem()
            if src in blocked:
                continue
            self.received[src] = self.received.get(src, 0) + 1
            if self.tlog is not None:
                self.tlog.write(m.get_msgbuf(), now)
            if self.on_frame is not None:
                self.on_frame(bytes(m.get_msgbuf()))
            out.append(m)

    def _blocked(self, addr, msgs, seqs) -> set:
        """Senders whose frames in this datagram are dropped: a system id already bound to another
        UDP address, unless ``allow_rebind(sysid, signed)`` says yes (then it is re-bound)."""
        blocked = set()
        signed = {m.get_srcSystem() for m in msgs if getattr(m, "_signed", False)}
        now = time.monotonic()
        for src, comp, _ in seqs:
            if comp != mavlink.MAV_COMP_ID_AUTOPILOT1 or src in blocked:
                continue
            bound = self.addr.get(src)
            if bound is None:
                bound = self.expected_addr
                if bound is None or bound == addr:
                    self.addr[src] = bound = addr            # learned once, when the vehicle is first heard
            if bound == addr:
                self.heard[src] = now
                continue
            # udpout: a vehicle answers only from the address we send to, so an unsigned move is never one
            quiet = self.expected_addr is None and now - self.heard.get(src, -1e18) >= self.rebind_quiet_s
            if (src in signed or quiet) and self.allow_rebind is not None and \
                    self.allow_rebind(src, src in signed, bound, addr):
                self.addr[src] = addr
                self.heard[src] = now
            else:
                blocked.add(src)
                if not (src in signed or quiet) and src not in self._spoof_reported:
                    self._spoof_reported.add(src)            # reported once per sysid, counted always
                    if self.on_spoof is not None:
                        self.on_spoof(src, bound, addr)
        for src in blocked:
            self.spoofed[src] = self.spoofed.get(src, 0) + sum(1 for s_, _, _ in seqs if s_ == src)
        return blocked

    # --------------------------------------------------------------------- send
    def send(self, msg, sysid: int | None = None) -> None:
        """Encode (and sign) ``msg`` and send it towards system ``sysid``."""
        mav = self.mav
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(buf)
        self.send_raw(buf, sysid)

    def send_raw(self, buf: bytes, sysid: int | None = None) -> None:
        """Send an already framed message (ours, or one relayed from a forward ground station)."""
        if self.tlog is not None:
            self.tlog.write(buf)
        try:
            if self.is_udp_server:
                addr = self.addr.get(sysid) if sysid is not None else None
                addr = addr or self.conn.last_address
                if addr is None:
                    return
                self.sock.sendto(buf, addr)
            elif self.sock is not None:
                self.sock.sendto(buf, self.conn.destination_addr)
            else:
                self.conn.write(buf)
            self.sent += 1
        except OSError:
            self.send_errors += 1

    def close(self) -> None:
        try:
            self.conn.close()
        except Exception:
            pass
