"""Issue 11: a wire fuzz test of the fleet and the bridge while a flight goes on.

``tvgf fly`` flies demo-uav (13 vehicles) against the built-in fleet, while a sender on 127.0.0.1 sprays
datagrams at a bounded rate (``RATE_HZ``) at the bridge's own UDP sockets (found with psutil) and at the
fleet's vehicle ports: random bytes, truncated frames, oversized datagrams, frames with a wrong CRC,
frames whose CRC is valid for a wrong payload length, unknown message ids, non-finite fields
(LOCAL_POSITION_NED to the bridge, SET_POSITION_TARGET_LOCAL_NED to the fleet) and spoofed sources
(every vehicle's sysid, component 1: a disarmed HEARTBEAT, positions 30 m off, a GPS_GLOBAL_ORIGIN 30 m
off, a landed EXTENDED_SYS_STATE). Once unsigned and once with ``--signing-key --require-signed`` (the
fleet signing), where the attacker has no key and also sends frames with a made-up signature.

The flight must still succeed (formation reached, every vehicle landed and disarmed, exit 0), the
summary must count what was sprayed (bad frames; spoofed frames unsigned, unsigned_rejected signed),
the spoofing must have had no effect (no origin change seen, no loss from spoofed sequence numbers),
and the fleet must have survived with no internal error. The figures are printed (``-s``).
"""
from __future__ import annotations

import io
import json
import os
import random
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as M  # noqa: E402

from gcs.cli.demo import _figures as _demo_figures, fleet_arguments  # noqa: E402
from gcs.cli.fleet_process import FleetProcess  # noqa: E402
from gcs.mission.loader import load_mission  # noqa: E402
from gcs.report import FLIGHT_FIGURES  # noqa: E402

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parents[1]
DEMO = str(ROOT / "missions" / "demo-uav.yaml")
KEY = "00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff"
RATE_HZ = 100.0                  # datagrams per second, bridge and fleet together
KINDS = ("random", "truncated", "oversized", "wrong_crc", "wrong_length", "unknown_id", "non_finite", "spoofed")
NAN, INF = float("nan"), float("inf")


def _env():
    return {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}


def _pack(msg, sysid: int, comp: int, seq: int) -> bytes:
    enc = M.MAVLink(None, srcSystem=sysid, srcComponent=comp)
    enc.seq = seq % 256
    return bytes(msg.pack(enc))


def _frame_with_length(msgid: int, payload: bytes, sysid: int, comp: int, seq: int) -> bytes:
    """A MAVLink 2 frame of this payload length whose CRC (with the message's crc_extra) is valid."""
    hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq % 256, sysid, comp, msgid & 0xFFFF, msgid >> 16)
    crc = M.x25crc(hdr[1:] + payload)
    crc.accumulate(struct.pack("B", M.mavlink_map[msgid].crc_extra))
    return hdr + payload + struct.pack("<H", crc.crc)


_WIRE_LENGTH = {M.MAVLINK_MSG_ID_HEARTBEAT: 9, M.MAVLINK_MSG_ID_TIMESYNC: 18, M.MAVLINK_MSG_ID_SYSTEM_TIME: 12,
                M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 28, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 20}


class Sprayer(threading.Thread):
    """Sends one datagram of a random kind every 1/RATE_HZ s, from one socket, at the bridge's ports
    (two in three) or the fleet's, until stopped. ``sent`` counts per kind and target."""

    def __init__(self, fly_pid: int, fleet: FleetProcess, signed: bool, seed: int):
        super().__init__(daemon=True)
        self.fly_pid, self.signed = fly_pid, signed
        self.fleet_ports = [int(v["api"]["listen_port"]) for v in fleet.vehicles]
        self.sysids = [int(v["sysid"]) for v in fleet.vehicles]
        self.rng = random.Random(seed)
        self.stop_evt = threading.Event()
        self.bridge_ports: list[int] = []
        self.sent: dict[str, int] = {}
        self.kinds = KINDS + (("bad_signature",) if signed else ())

    def _find_bridge_ports(self) -> list[int]:
        end = time.monotonic() + 60
        while time.monotonic() < end and not self.stop_evt.is_set():
            try:
                conns = psutil.Process(self.fly_pid).net_connections(kind="udp4")
            except psutil.Error:
                return []
            ports = sorted({c.laddr.port for c in conns if c.laddr} - set(self.fleet_ports))
            if len(ports) >= len(self.fleet_ports):          # one udpout socket per vehicle
                return ports
            time.sleep(0.2)
        return []

    def _valid(self, sysid: int, seq: int, to_fleet: bool) -> bytes:
        if to_fleet:
            return _pack(M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), 255, 190, seq)
        return _pack(M.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -3.0, 0.1, 0.2, 0.0), sysid, 1, seq)

    def datagram(self, kind: str, to_fleet: bool) -> bytes:
        r = self.rng
        seq = r.randrange(256)
        sysid = r.choice(self.sysids)
        if kind == "random":
            return r.randbytes(r.randint(1, 300))
        if kind == "truncated":
            f = self._valid(sysid, seq, to_fleet)
            return f[: r.randint(1, len(f) - 1)]
        if kind == "oversized":
            body = r.randbytes(r.randint(2000, 60000))
            return b"\xfd\xff" + body if r.random() < 0.5 else (b"\xfd" * 300 + body)
        if kind == "wrong_crc":
            f = bytearray(self._valid(sysid, seq, to_fleet))
            f[-1 - r.randrange(2)] ^= 1 + r.randrange(255)
            return bytes(f)
        if kind == "wrong_length":
            # msgid and its wire payload; a length other than the message's, CRC valid for it
            if to_fleet:
                msgid = r.choice([M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_TIMESYNC, M.MAVLINK_MSG_ID_SYSTEM_TIME])
            else:
                msgid = r.choice([M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_HEARTBEAT,
                                  M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN])
            full = _WIRE_LENGTH[msgid]
            n = r.choice([r.randint(1, max(1, full - 1)), r.randint(full + 1, 255)])
            return _frame_with_length(msgid, r.randbytes(n), 255 if to_fleet else sysid, 190 if to_fleet else 1, seq)
        if kind == "unknown_id":
            msgid = r.randint(60000, 0xFFFFFF)
            n = r.randint(0, 60)
            hdr = struct.pack("<BBBBBBBHB", 0xFD, n, 0, 0, seq, sysid, 1, msgid & 0xFFFF, msgid >> 16)
            return hdr + r.randbytes(n + 2)
        if kind == "non_finite":
            vals = [r.choice([NAN, INF, -INF, 1.0]) for _ in range(6)]
            vals[r.randrange(6)] = r.choice([NAN, INF, -INF])
            if to_fleet:
                m = M.MAVLink_set_position_target_local_ned_message(
                    1000, 0, 1, M.MAV_FRAME_LOCAL_NED, 0x0C00, *vals[:3], *vals[3:], 0.0, 0.0, 0.0, 0.0, 0.0)
                return b"".join(_pack(m, 255, 190, seq) for _ in range(1))
            m = M.MAVLink_local_position_ned_message(1000, *vals)
            return b"".join(_pack(m, s, 1, seq + k) for k, s in enumerate(self.sysids))
        if kind == "spoofed":
            kind2 = r.randrange(4)
            frames = []
            for k, s in enumerate(self.sysids):
                if kind2 == 0:       # disarmed, in another mode
                    m = M.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3)
                elif kind2 == 1:     # 30 m off
                    m = M.MAVLink_local_position_ned_message(1000, 30.0, 30.0, -3.0, 0.0, 0.0, 0.0)
                elif kind2 == 2:     # an origin 30 m north of PX4's default home
                    m = M.MAVLink_gps_global_origin_message(473980120, 85455940, 488000, 0)
                else:                # landed
                    m = M.MAVLink_extended_sys_state_message(0, M.MAV_LANDED_STATE_ON_GROUND)
                frames.append(_pack(m, s, 1, seq + k))
            return b"".join(frames)
        if kind == "bad_signature":  # MAVLink 2 signed flag and 13 bytes of a signature we cannot make
            f = bytearray(self._valid(sysid, seq, to_fleet))
            f[2] |= 0x01
            return bytes(f) + bytes([0]) + r.randbytes(12)
        raise AssertionError(kind)

    def run(self) -> None:
        self.bridge_ports = self._find_bridge_ports()
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        period = 1.0 / RATE_HZ
        nxt = time.monotonic()
        try:
            while not self.stop_evt.is_set():
                to_fleet = not self.bridge_ports or self.rng.random() < 1 / 3
                port = self.rng.choice(self.fleet_ports if to_fleet else self.bridge_ports)
                kind = self.rng.choice(self.kinds)
                try:
                    s.sendto(self.datagram(kind, to_fleet), ("127.0.0.1", port))
                except OSError:          # a closed port (the flight ended) or a full buffer
                    pass
                key = f"{kind}->{'fleet' if to_fleet else 'bridge'}"
                self.sent[key] = self.sent.get(key, 0) + 1
                nxt += period
                self.stop_evt.wait(max(0.0, nxt - time.monotonic()))
        finally:
            s.close()


def _fly_under_garbage(tmp_path: Path, signed: bool, seed: int):
    out = tmp_path / ("signed" if signed else "unsigned")
    fleet = FleetProcess(fleet_arguments(DEMO, "px4", 0.0, None, KEY if signed else None, ["--stats"]))
    fleet.start()
    try:
        urls = fleet.urls_by_name()
        conn = []
        for v in load_mission(DEMO).vehicles:
            conn += ["--connect", f"{v.agent}={urls[v.agent]}"]
        sign = ["--signing-key", KEY, "--require-signed"] if signed else []
        p = subprocess.Popen([sys.executable, "-m", "gcs.cli", "fly", DEMO, *conn, *sign, "--duration", "10",
                              "--altitude", "3", "--out", str(out), "--json"], cwd=str(ROOT), env=_env(),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        spray = Sprayer(p.pid, fleet, signed, seed)
        spray.start()
        try:
            stdout, stderr = p.communicate(timeout=400)
        finally:
            spray.stop_evt.set()
            spray.join(5)
            if p.poll() is None:
                p.kill()
    finally:
        fleet.stop()
    stats = [json.loads(ln[6:]) for ln in fleet.stdout.splitlines() if ln.startswith("stats ")]
    return p.returncode, stdout, stderr, out, spray, (stats[-1] if stats else {}), fleet.stderr


def _report(label: str, s: dict, spray: Sprayer, fleet_stats: dict) -> None:
    lk, loop = s["link"], s["loop"]
    print(f"\n[{label}] sprayed {sum(spray.sent.values())} datagrams at {RATE_HZ:g}/s "
          f"({len(spray.bridge_ports)} bridge ports, {len(spray.fleet_ports)} fleet ports): "
          + ", ".join(f"{k} {v}" for k, v in sorted(spray.sent.items())))
    def num(x, fmt):
        return "-" if x is None else format(x, fmt)
    print(f"[{label}] status {s['status']} exit {s['exit_code']} reached {s['formation_reached']} final error max "
          f"{num(s['final_position_error_max'], '.3f')} m; min distance between groups "
          f"{num((s['min_distance'].get('between_groups') or {}).get('value'), '.2f')} m; armed at end {s['armed_at_end']}")
    print(f"[{label}] bridge link: received {lk['messages_received']}, lost {lk['messages_lost']} "
          f"({lk['loss_fraction']:.4f}), bad_frames {lk['bad_frames']}, spoofed_frames {lk['spoofed_frames']}, "
          f"unsigned_rejected {lk['unsigned_rejected']}, rejected_messages {lk['rejected_messages']}, "
          f"origin_changes_refused {lk['origin_changes_refused']}; loop ticks {loop['ticks']}, failed_ticks "
          f"{loop.get('failed_ticks')}, p99 {loop['period_p99']}")
    print(f"[{label}] fleet: " + ", ".join(f"{k} {fleet_stats.get(k)}" for k in (
        "rx_datagrams", "rx_msgs", "rx_bad", "refused_inputs", "internal_errors")))


def _assert_flew_safely(rc, stdout, stderr, out: Path, fleet_err: str) -> dict:
    assert rc == 0, (rc, stderr[-3000:])
    s = json.loads(stdout)
    assert s["status"] == "completed" and s["formation_reached"], s["error"]
    assert s["armed_at_end"] == [] and all(s["landed_at_end"].values()) and len(s["landed_at_end"]) == 13
    assert s["min_distance"]["between_groups"]["value"] > s["r_min"]
    assert all(v == 0 for v in s["time_below_rmin"].values())
    assert s["failsafes"] == []
    assert s["link"]["origin_changes_refused"] == {}         # no spoofed origin reached a vehicle
    assert s["link"]["loss_fraction"] < 0.01                 # spoofed sequence numbers and truncated frames are not loss
    assert s["loop"].get("failed_ticks", 0) == 0
    assert "Traceback" not in stderr and "Traceback" not in fleet_err
    for name in ("ticks.csv", "events.jsonl"):
        assert (out / name).stat().st_size > 0
    return s


def test_flight_under_garbage_and_spoofing_unsigned(tmp_path):
    rc, stdout, stderr, out, spray, fst, ferr = _fly_under_garbage(tmp_path, signed=False, seed=11)
    s = json.loads(stdout) if stdout.strip().startswith("{") else None
    if s:
        _report("unsigned", s, spray, fst)
    assert len(spray.bridge_ports) == 13, spray.bridge_ports
    s = _assert_flew_safely(rc, stdout, stderr, out, ferr)
    assert sum(v for k, v in spray.sent.items() if k.endswith("bridge")) > 500
    assert s["link"]["bad_frames"] > 100                      # garbage at the bridge counted
    assert s["link"]["spoofed_frames"] > 100                  # frames claiming a vehicle from a stranger dropped
    assert s["link"]["unsigned_rejected"] == 0
    events = (out / "events.jsonl").read_text()
    assert "dropped (spoofed; counted)" in events
    assert fst.get("rx_bad", 0) > 50 and fst.get("internal_errors") == 0, fst
    # the operator's view (issue 11): what tvgf demo draws and prints after a flight, on this run folder
    said = io.StringIO()
    files = _demo_figures(s, said, False)
    assert [f.name for f in files] == list(FLIGHT_FIGURES)
    assert all(f.parent == out / "report" and f.stat().st_size > 10_000 for f in files)
    assert all(str(f) in said.getvalue() for f in files), said.getvalue()


def test_flight_under_garbage_and_spoofing_signed(tmp_path):
    rc, stdout, stderr, out, spray, fst, ferr = _fly_under_garbage(tmp_path, signed=True, seed=12)
    s = json.loads(stdout) if stdout.strip().startswith("{") else None
    if s:
        _report("signed", s, spray, fst)
    assert len(spray.bridge_ports) == 13, spray.bridge_ports
    s = _assert_flew_safely(rc, stdout, stderr, out, ferr)
    assert s["link"]["signed"]
    assert s["link"]["unsigned_rejected"] > 100               # every unsigned frame ignored: spoofing has no effect
    assert s["link"]["spoofed_frames"] == 0                   # none got as far as the address check
    assert fst.get("rx_bad", 0) > 50 and fst.get("internal_errors") == 0, fst
