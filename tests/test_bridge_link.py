"""One MAVLink link (gcs.bridge.link) against a small pymavlink peer on loopback: routing per sysid, loss counts, signing, the .tlog."""
from __future__ import annotations

import time
from pathlib import Path

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from gcs.bridge.link import Link, TlogWriter

KEY_HEX = "ab" * 32


class Peer:
    """A fake autopilot: sends from its own socket to the bridge's udpin port."""

    def __init__(self, port: int, sysid: int, key: bytes | None = None):
        self.c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid, source_component=1,
                                            dialect="common")
        if key:
            self.c.setup_signing(key, sign_outgoing=True)

    def hb(self, custom_mode=0):
        self.c.mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                  custom_mode, M.MAV_STATE_STANDBY)


def _free_port():
    import socket
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def _read_until(link, pred, timeout=2.0):
    end = time.monotonic() + timeout
    got = []
    while time.monotonic() < end:
        got += link.read()
        if pred(got):
            return got
        time.sleep(0.01)
    return got


def _tlog_frames(data: bytes):
    """Split a .tlog into its records (8-byte timestamp + one MAVLink 2 frame)."""
    out, k = [], 0
    while k < len(data):
        plen = data[k + 8 + 1]
        n = 8 + 10 + plen + 2
        out.append(data[k:k + n])
        k += n
    return out



def test_link_routes_replies_per_sysid_counts_loss_and_writes_a_tlog(tmp_path):
    port = _free_port()
    tlog = TlogWriter(str(tmp_path / "t.tlog"))
    link = Link(f"udpin:127.0.0.1:{port}", tlog=tlog)
    a, b = Peer(port, 3), Peer(port, 4)
    for _ in range(3):
        a.hb()
        b.hb()
    a.c.mav.seq = (a.c.mav.seq + 5) % 256            # five messages "lost"
    a.hb()
    got = _read_until(link, lambda g: len(g) >= 7)
    assert {m.get_srcSystem() for m in got} == {3, 4}
    assert link.lost.get(3) == 5 and link.lost.get(4, 0) == 0
    # replies go to each system's own address (several autopilots on one udpin port)
    link.send(M.MAVLink_command_long_message(4, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0), 4)
    m = b.c.recv_match(type="COMMAND_LONG", blocking=True, timeout=2)
    assert m is not None and m.target_system == 4
    assert a.c.recv_match(type="COMMAND_LONG", blocking=True, timeout=0.3) is None
    tlog.close()
    link.close()
    log = mavutil.mavlink_connection(str(tmp_path / "t.tlog"))
    n = 0
    while log.recv_match() is not None:
        n += 1
    assert n == 8


def test_signing_signs_everything_and_can_ignore_unsigned():
    key = bytes.fromhex(KEY_HEX)
    port = _free_port()
    link = Link(f"udpin:127.0.0.1:{port}", key=key, require_signed=True)
    signed, unsigned = Peer(port, 5, key), Peer(port, 6)
    for _ in range(3):
        signed.hb()
        unsigned.hb()
    got = _read_until(link, lambda g: len(g) >= 3, 1.0)
    time.sleep(0.2)
    got += link.read()
    assert {m.get_srcSystem() for m in got} == {5}
    assert link.unsigned_rejected >= 3
    link.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3), 5)
    m = signed.c.recv_match(type="HEARTBEAT", blocking=True, timeout=2)
    assert m is not None and m.get_signed()
    link.close()
    # without require_signed unsigned telemetry is accepted (and still everything sent is signed)
    port = _free_port()
    link = Link(f"udpin:127.0.0.1:{port}", key=key)
    p = Peer(port, 6)
    p.hb()
    assert any(m.get_srcSystem() == 6 for m in _read_until(link, lambda g: len(g) >= 1))
    link.close()


def test_link_logs_undecoded_frames_and_counts_them(tmp_path):
    """A link told to decode only what the bridge handles still logs and counts everything."""
    import socket
    from gcs.bridge.link import Link, TlogWriter
    tlog = TlogWriter(str(tmp_path / "t.tlog"))
    rx = Link("udpin:127.0.0.1:47611", tlog=tlog)
    rx.decode = {M.MAVLINK_MSG_ID_HEARTBEAT}
    enc = M.MAVLink(None, srcSystem=7, srcComponent=1)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    frames = []
    for m in (M.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3), M.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0, 0, 0)):
        frames.append(m.pack(enc))
        enc.seq += 1
        tx.sendto(frames[-1], ("127.0.0.1", 47611))
    import time
    got, t0 = [], time.monotonic()
    while len(got) < 1 and time.monotonic() - t0 < 2.0:
        got += rx.read()
        time.sleep(0.01)
    time.sleep(0.05)
    got += rx.read()
    tx.close()
    rx.close()
    tlog.close()
    assert [m.get_type() for m in got] == ["HEARTBEAT"]
    assert rx.received[7] == 2 and rx.lost.get(7, 0) == 0
    logged = [m.get_type() for m in M.MAVLink(None).parse_buffer(
        b"".join(fr[8:] for fr in _tlog_frames((tmp_path / "t.tlog").read_bytes())))]
    assert logged == ["HEARTBEAT", "ATTITUDE"]


def test_an_unsigned_stranger_cannot_take_a_bound_vehicle():
    """Frames claiming a vehicle's sysid from another UDP address are dropped and counted once the
    vehicle is bound (first heard); commands keep going to the first address; the policy may allow
    the move (before arming, or with a valid signature)."""
    port = _free_port()
    link = Link(f"udpin:127.0.0.1:{port}")
    try:
        real, spoofer = Peer(port, 2), Peer(port, 2)
        real.hb()
        assert _read_until(link, lambda got: any(m.get_type() == "HEARTBEAT" for m in got))
        bound = link.addr[2]
        link.rebind_quiet_s = 0.0          # the policy is asked only once the bound address is silent (below)
        decisions = []
        link.allow_rebind = lambda sysid, signed, old, new: decisions.append((sysid, signed)) or False
        for _ in range(5):
            spoofer.hb()
        got = _read_until(link, lambda got: False, timeout=0.3)
        assert got == [] and link.spoofed[2] == 5 and decisions and decisions[0] == (2, False)
        assert link.addr[2] == bound
        link.send(M.MAVLink_command_long_message(2, 1, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0), 2)
        real.c.port.settimeout(1.0)
        m = real.c.recv_match(type="COMMAND_LONG", blocking=True, timeout=1.0)
        assert m is not None and m.command == M.MAV_CMD_NAV_LAND
        assert spoofer.c.recv_match(type="COMMAND_LONG", blocking=True, timeout=0.3) is None
        link.allow_rebind = lambda *a: True                  # e.g. the vehicle is still on the ground
        spoofer.hb()
        assert _read_until(link, lambda got: any(m.get_type() == "HEARTBEAT" for m in got))
        assert link.addr[2] != bound
    finally:
        link.close()


def test_a_stranger_cannot_move_a_vehicle_that_is_still_heard_nor_claim_one_on_udpout():
    """Issue 11: before arming the policy would accept a move, so a spoofer could steal the binding just
    before the arm; while the vehicle is heard at its address (within REBIND_QUIET_S) unsigned frames from
    elsewhere are dropped without asking, and reported once. On udpout the destination is the only address
    a vehicle can answer from: a stranger claiming sysid 2 first is dropped, the vehicle then binds."""
    port = _free_port()
    link = Link(f"udpin:127.0.0.1:{port}")
    try:
        real, spoofer = Peer(port, 2), Peer(port, 2)
        real.hb()
        assert _read_until(link, lambda got: any(m.get_type() == "HEARTBEAT" for m in got))
        bound, asked, reported = link.addr[2], [], []
        link.allow_rebind = lambda *a: asked.append(a) or True          # on the ground: the policy says yes
        link.on_spoof = lambda *a: reported.append(a)
        for _ in range(3):
            spoofer.hb()
        assert _read_until(link, lambda got: False, timeout=0.2) == []
        assert link.addr[2] == bound and link.spoofed[2] == 3 and asked == [] and len(reported) == 1
        time.sleep(link.rebind_quiet_s)                                  # the vehicle went silent: a reboot
        spoofer.hb()
        assert _read_until(link, lambda got: any(m.get_type() == "HEARTBEAT" for m in got))
        assert asked and link.addr[2] != bound
    finally:
        link.close()
    import socket
    srv = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    srv.bind(("127.0.0.1", 0))
    out = Link(f"udpout:127.0.0.1:{srv.getsockname()[1]}")
    try:
        out.send(M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))          # the vehicle learns our address
        _, ours = srv.recvfrom(1000)
        stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        enc = M.MAVLink(None, srcSystem=2, srcComponent=1)
        stranger.sendto(M.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(enc), ours)
        assert _read_until(out, lambda got: False, timeout=0.2) == [] and out.spoofed[2] == 1 and 2 not in out.addr
        srv.sendto(M.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(enc), ours)
        assert _read_until(out, lambda got: any(m.get_type() == "HEARTBEAT" for m in got))
        assert out.addr[2] == srv.getsockname()
        stranger.close()
    finally:
        out.close()
        srv.close()


def test_a_truncated_datagram_does_not_swallow_the_next_one_on_a_signed_link():
    """Issue 11 (found by tests/test_fuzz_wire.py): pymavlink's parser kept a stranger's partial frame
    across datagrams, and the vehicle's next frame completed it (bad CRC, both lost): 3.5 % loss under a
    garbage flood on signed links. A UDP datagram never continues a frame."""
    import socket
    key = bytes(range(32))
    port = _free_port()
    link = Link(f"udpin:127.0.0.1:{port}", key=key, require_signed=True)
    try:
        enc = M.MAVLink(None, srcSystem=3, srcComponent=1)
        enc.signing.secret_key, enc.signing.sign_outgoing, enc.signing.link_id = key, True, 0
        enc.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        got = []
        for k in range(5):
            frame = M.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(enc)
            s.sendto(frame[:7], ("127.0.0.1", port))              # a truncated frame, then a whole one
            s.sendto(frame, ("127.0.0.1", port))
            got += _read_until(link, lambda got: False, timeout=0.05)
        s.close()
        assert sum(m.get_type() == "HEARTBEAT" for m in got) == 5 and link.bad >= 4
    finally:
        link.close()


def test_garbage_datagrams_are_counted_as_bad_frames():
    port = _free_port()
    link = Link(f"udpin:127.0.0.1:{port}")
    try:
        import socket
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        enc = M.MAVLink(None, srcSystem=3, srcComponent=1)
        good = M.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(enc)
        bad = bytearray(good)
        bad[-1] ^= 0xFF                                      # wrong CRC
        for data in (bytes(bad), b"\xfd" + bytes(30), bytes(range(200))):
            s.sendto(data, ("127.0.0.1", port))
        s.close()
        _read_until(link, lambda got: False, timeout=0.3)
        assert link.bad >= 3
    finally:
        link.close()


def test_forward_relays_vehicle_frames_out_and_ground_station_commands_back():
    """--forward: accepted frames of the vehicle go out unchanged to the ground station; what the
    ground station sends reaches the vehicle it targets."""
    import socket
    from gcs.bridge.forward import Forwarder
    port = _free_port()
    link = Link(f"udpin:127.0.0.1:{port}")
    qgc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    qgc.bind(("127.0.0.1", 0))
    qgc.settimeout(1.0)
    try:
        fw = Forwarder([f"udpout:127.0.0.1:{qgc.getsockname()[1]}"], lambda target: [(link, 2)])
        link.on_frame = fw.frame
        real = Peer(port, 2)
        real.hb(custom_mode=6 << 16)
        assert _read_until(link, lambda got: any(m.get_type() == "HEARTBEAT" for m in got))
        data, addr = qgc.recvfrom(4096)
        m = M.MAVLink(None).parse_char(data)
        assert m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 2 and m.custom_mode == 6 << 16
        enc = M.MAVLink(None, srcSystem=250, srcComponent=190)
        qgc.sendto(M.MAVLink_command_long_message(2, 1, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, 0, 0, 0, 0)
                   .pack(enc), addr)
        end = time.monotonic() + 1.0
        while time.monotonic() < end and fw.outs[0].received == 0:
            fw.poll()
            time.sleep(0.01)
        got = real.c.recv_match(type="COMMAND_LONG", blocking=True, timeout=1.0)
        assert got is not None and got.command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH and got.get_srcSystem() == 250
        fw.close()
    finally:
        qgc.close()
        link.close()
