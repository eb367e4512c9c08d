"""Unit tests of the MAVLink bridge: keys, frames, setpoints, clipping, distances, URLs, links
(against a small pymavlink peer on loopback, with and without signing), vehicle telemetry,
the tabulated controller and the mode tables."""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pymap3d
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from gcs.bridge import setpoints as spt
from gcs.bridge.geodesy import MissionFrame
from gcs.bridge.link import Link, LinkError, TlogWriter, check_url
from gcs.mavlink.modes import Autopilot, autopilot_of
from gcs.bridge.safety import DistanceMonitor, outside_geofence
from gcs.mavlink.signing import SigningKeyError, parse_key
from gcs.bridge.vehicle import Vehicle
from gcs.errors import InputError
from gcs.mission.loader import load_mission

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "missions" / "demo-uav.yaml"
KEY_HEX = "ab" * 32
ORIGIN = (47.397742, 8.545594, 488.0)


# ----------------------------------------------------------------------------- keys
def test_signing_key_forms_and_errors_never_show_the_key(tmp_path):
    assert parse_key(KEY_HEX) == bytes.fromhex(KEY_HEX)
    assert parse_key("0x" + KEY_HEX.upper()) == bytes.fromhex(KEY_HEX)
    (tmp_path / "k.hex").write_text(KEY_HEX + "\n")
    assert parse_key("@" + str(tmp_path / "k.hex")) == bytes.fromhex(KEY_HEX)
    raw = bytes(range(200, 232))
    (tmp_path / "k.bin").write_bytes(raw)
    assert parse_key("@k.bin", base_dir=str(tmp_path)) == raw
    with pytest.raises(SigningKeyError) as e:
        parse_key(KEY_HEX[:-2])
    assert KEY_HEX[:-2] not in str(e.value) and "64 hex digits" in str(e.value)
    with pytest.raises(SigningKeyError, match="cannot read key file"):
        parse_key("@" + str(tmp_path / "missing"))


# ----------------------------------------------------------------------------- frames
def test_local_frames_with_different_origins_map_to_one_mission_frame():
    mf = MissionFrame(*ORIGIN)
    # two vehicles whose local origins (homes) are 30 m N / 50 m E and 100 m S of the origin
    homes = [pymap3d.ned2geodetic(30, 50, 0, *ORIGIN), pymap3d.ned2geodetic(-100, 0, 0.5, *ORIGIN)]
    for h in homes:
        lf = mf.local_frame(*h)
        p_local = np.array([5.0, -2.0, -10.0])
        # ground truth: the geodetic point of the local position, seen from the mission origin
        truth = mf.ned(*pymap3d.ned2geodetic(*p_local, *h))
        assert np.allclose(lf.to_mission(p_local), truth, atol=1e-6)
        assert np.allclose(lf.to_local(lf.to_mission(p_local)), p_local, atol=1e-9)
        v = np.array([1.0, 2.0, 0.0])
        assert np.allclose(lf.vec_to_local(lf.vec_to_mission(v)), v, atol=1e-12)
        assert np.linalg.norm(lf.vec_to_mission(v) - v) < 1e-4       # tangent planes nearly parallel


# ----------------------------------------------------------------------------- setpoints
def test_type_masks_name_what_is_ignored():
    # whole vectors only: PX4's documented multicopter inputs and ArduCopter's rule
    for mask, used in ((spt.MASK_ACCEL, ("AX", "AY", "AZ")), (spt.MASK_VELOCITY, ("VX", "VY", "VZ")),
                       (spt.MASK_POSITION, ("X", "Y", "Z")), (spt.MASK_PVA, ("X", "Y", "Z", "VX", "VY", "VZ", "AX", "AY", "AZ"))):
        for ax in ("X", "Y", "Z", "VX", "VY", "VZ", "AX", "AY", "AZ"):
            bit = getattr(M, f"POSITION_TARGET_TYPEMASK_{ax}_IGNORE")
            assert bool(mask & bit) == (ax not in used), (mask, ax)
        assert mask & M.POSITION_TARGET_TYPEMASK_YAW_IGNORE and mask & M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    assert (spt.MASK_ACCEL, spt.MASK_VELOCITY) == (0x0C3F, 0x0DC7)   # ArduCopter's "Use Acceleration/Velocity"
    msg = spt.message(7, 1, 1234, spt.MASK_ACCEL, p=(math.nan, 0, -10), a=(1.5, -0.5, math.nan))
    assert msg.coordinate_frame == M.MAV_FRAME_LOCAL_NED and msg.target_system == 7
    assert (msg.afx, msg.afy, msg.z, msg.x, msg.afz) == (1.5, -0.5, -10, 0.0, 0.0)
    msg.pack(M.MAVLink(None))          # valid on the wire


def test_clipping_limits_acceleration_and_speed():
    a, c = spt.clip_accel(np.array([3.0, 4.0]), np.array([0.0, 0.0]), 4.0, 5.0)
    assert c and np.isclose(np.hypot(*a), 4.0) and np.isclose(a[0] / a[1], 0.75)
    a, c = spt.clip_accel(np.array([1.0, 1.0]), np.array([0.0, 0.0]), 4.0, 5.0)
    assert not c and np.allclose(a, [1, 1])
    # at the speed limit the speeding-up component goes, the turning one stays
    a, c = spt.clip_accel(np.array([2.0, 1.0]), np.array([5.0, 0.0]), 4.0, 5.0)
    assert c and np.allclose(a, [0.0, 1.0])
    a, c = spt.clip_accel(np.array([-2.0, 1.0]), np.array([5.0, 0.0]), 4.0, 5.0)
    assert not c                        # braking is allowed
    v, c = spt.clip_velocity(np.array([6.0, 8.0]), 5.0)
    assert c and np.isclose(np.hypot(*v), 5.0)


def test_batched_clipping_and_altitude_hold_equal_one_vehicle_at_a_time():
    """The tick clips all followers at once: row j of the batch is the single-vehicle answer."""
    rng = np.random.default_rng(3)
    A, V = rng.normal(0, 4, (50, 2)), rng.normal(0, 4, (50, 2))
    V[:5] = [[5.0, 0.0], [0.0, 0.0], [3.0, 4.0], [0.0, -6.0], [1e-9, 0.0]]
    ab, cb = spt.clip_accel(A, V, 3.0, 5.0)
    vb, cvb = spt.clip_velocity(V, 5.0)
    assert cb.shape == (50,) and cvb.shape == (50,) and cb.any() and not cb.all()
    for j in range(50):
        a1, c1 = spt.clip_accel(A[j], V[j], 3.0, 5.0)
        v1, cv1 = spt.clip_velocity(V[j], 5.0)
        assert np.allclose(ab[j], a1) and cb[j] == c1 and np.allclose(vb[j], v1) and cvb[j] == cv1
    z, vz = rng.normal(-3, 2, 50), rng.normal(0, 1, 50)
    np.testing.assert_allclose(spt.altitude_accel(-3.0, z, vz), [spt.altitude_accel(-3.0, a, b) for a, b in zip(z, vz)])
    np.testing.assert_allclose(spt.altitude_velocity(-3.0, z), [spt.altitude_velocity(-3.0, a) for a in z])
    assert isinstance(spt.altitude_accel(-3.0, -2.0, 0.1), float)
    P = np.array([[150.0, 150.0, 0.0], [10.0, 0.0, -3.0]])
    assert outside_geofence(P, 200).tolist() == [True, False]


# ----------------------------------------------------------------------------- safety
def test_distance_monitor_groups_between_and_time_below():
    mon = DistanceMonitor(["a", "b", "c", "d"], [0, 0, 1, 1], ["G1", "G2"])
    P = np.array([[0, 0, 0], [1.0, 0, 0], [10, 0, 0], [10, 3, 0]], dtype=float)
    g, b, d = mon.update(0.0, P, 0.1, 1.5)
    assert np.allclose(g, [1.0, 3.0]) and np.isclose(b, 9.0)
    assert mon.min_group[0] == {"value": 1.0, "a": "a", "b": "b", "t": 0.0}
    assert np.isclose(mon.time_below[0], 0.1) and mon.time_below[1] == 0
    assert [(i, j) for i, j, _ in mon.pairs_below(d, 1.5)] == [(0, 1)]
    P[1, 0] = 5.0
    mon.update(0.1, P, 0.1, 1.5, valid=np.array([True, True, True, False]))
    assert mon.min_group[0]["value"] == 1.0 and np.isclose(mon.min_between["value"], 5.0)
    assert outside_geofence(np.array([150.0, 150.0]), 200) and not outside_geofence(np.array([10.0, 0.0]), 200)


# ----------------------------------------------------------------------------- URLs
def test_url_syntax():
    for ok in ("udpin:0.0.0.0:14540", "udpout:127.0.0.1:14580", "tcp:127.0.0.1:5760", "/dev/ttyUSB0:57600"):
        assert check_url(ok) == ok
    for bad, why in (("udpin:127.0.0.1:70000", "1..65535"), ("localhost:14540", "expected udpin"),
                     ("udpin:14540", "expected udpin")):
        with pytest.raises(LinkError, match=why):
            check_url(bad)


def test_default_urls_follow_px4_sitl_ports_and_overrides():
    from gcs.cli.fly import resolve_urls
    ms = load_mission(DEMO)
    u = resolve_urls(ms, [], 14540)
    assert u["F1"] == "udpin:127.0.0.1:14540" and u["L3"] == "udpin:127.0.0.1:14552"   # sysid 13
    u = resolve_urls(ms, ["F2=udpin:127.0.0.1:30000", "12=tcp:127.0.0.1:5760", "udpin:127.0.0.1:14550"], 14540)
    assert u["F2"] == "udpin:127.0.0.1:30000" and u["L2"] == "tcp:127.0.0.1:5760" and u["F1"] == "udpin:127.0.0.1:14550"
    with pytest.raises(InputError, match="F9 .sysid 9.*expected udpin"):
        resolve_urls(ms, ["F9=nonsense"], 14540)


# ----------------------------------------------------------------------------- links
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


def test_vehicle_origin_from_gps_global_origin_or_estimated():
    mf = MissionFrame(*ORIGIN)
    spec = load_mission(DEMO).vehicles[0]
    v = Vehicle(spec, None, "udpin:x:1", mf)
    home = pymap3d.ned2geodetic(4.0, 0.0, 0.0, *ORIGIN)
    now = time.monotonic()
    # estimated first from GLOBAL_POSITION_INT - LOCAL_POSITION_NED
    lat, lon, alt = pymap3d.ned2geodetic(1.0, 2.0, -3.0, *home)
    v.handle(M.MAVLink_global_position_int_message(0, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                                   int(round(alt * 1000)), 3000, 0, 0, 0, 0), now)
    v.handle(M.MAVLink_local_position_ned_message(0, 1.0, 2.0, -3.0, 0.5, 0, 0), now)
    assert v.origin_source.startswith("GLOBAL_POSITION_INT")
    p, vel = v.mission_pos_vel()
    assert np.allclose(p, [5.0, 2.0, -3.0], atol=0.05) and np.allclose(vel, [0.5, 0, 0], atol=1e-4)
    # then exactly from GPS_GLOBAL_ORIGIN
    v.handle(M.MAVLink_gps_global_origin_message(int(round(home[0] * 1e7)), int(round(home[1] * 1e7)),
                                                 int(round(home[2] * 1000)), 0), now)
    assert v.origin_source == "GPS_GLOBAL_ORIGIN"
    assert np.allclose(v.mission_pos_vel()[0], [5.0, 2.0, -3.0], atol=0.02)
    v.handle(M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4,
                                         M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED,
                                         6 << 16, M.MAV_STATE_ACTIVE, 3), now)
    assert v.armed and v.in_offboard() and v.mode_name == "OFFBOARD"


# ----------------------------------------------------------------------------- modes
def test_modes_by_autopilot():
    px4 = autopilot_of(M.MAV_AUTOPILOT_PX4)
    assert px4.mode_params("offboard")[1:] == (6.0, 0.0)
    assert px4.mode_params("hold")[1:] == (4.0, 3.0) and px4.mode_params("land")[1:] == (4.0, 6.0)
    assert px4.mode_params("offboard")[0] == M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert px4.is_mode((3 << 24) | (4 << 16), "hold") and not px4.is_mode((6 << 24) | (4 << 16), "hold")
    apm = autopilot_of(M.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert mavutil.mode_mapping_acm[int(apm.mode_params("offboard")[1])] == "GUIDED" and apm.mode_name(4) == "GUIDED"
    assert not apm.takeoff_alt_is_amsl and Autopilot("px4").takeoff_alt_is_amsl
    assert autopilot_of(M.MAV_AUTOPILOT_GENERIC) is None


# ----------------------------------------------------------------------------- controller
def test_tabulated_controller_is_the_same_protocol():
    from gcs.preflight.check import run_check
    from gcs.core.protocol import Shared, controllers_for
    from gcs.bridge.session import TabulatedController
    ms = load_mission(DEMO)
    K = run_check(ms).design.K
    base = controllers_for(ms.dyn, ms.top, ms.formation, K, 1.0)
    dt = 0.02
    times = np.arange(-1.0, 20.0, dt)
    H, Hd = ms.formation.h(times), ms.formation.hdot(times)
    rng = np.random.default_rng(1)
    for c in base[:4]:
        tc = TabulatedController(c.index, c.name, ms.dyn, K, c.formation, c.weights, c.pins, c.names, 1.0)
        tc.set_table(times[0], dt, H[:, c.index].copy(), Hd[:, c.index].copy())
        for t in rng.uniform(0, 19, 20):
            h0, hd0 = c.h(t)
            h1, hd1 = tc.h(t)
            assert np.abs(h1 - h0).max() < 1e-6 and np.abs(hd1 - hd0).max() < 1e-4
            x = ms.x_init[c.index] + rng.normal(0, 0.3, 4)
            fol = {j: Shared(rng.normal(0, 1, 4), t - 0.05) for j in range(ms.top.M)}
            lead = {k: Shared(ms.x0_leaders[k], t) for k in range(ms.top.N)}
            u0, u1 = c.control(t, x, fol, lead).u, tc.control(t, x, fol, lead).u
            assert np.abs(u1 - u0).max() < 1e-4


def test_fastpath_decodes_local_position_exactly_like_pymavlink():
    from gcs.mavlink import framing as fastpath
    enc = M.MAVLink(None, srcSystem=9, srcComponent=1)
    msgs = [M.MAVLink_local_position_ned_message(1234, 1.5, -2.25, -10.0, 0.1, 0.0, 0.0),   # truncated zeros
            M.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3),
            M.MAVLink_local_position_ned_message(99, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)]
    frames = []
    for m in msgs:
        frames.append(m.pack(enc))
        enc.seq = (enc.seq + 1) % 256
    fast, other, bad, seqs, raw = fastpath.split(b"".join(frames))
    assert bad == 0 and len(fast) == 2 and [q for _, _, q in seqs] == [0, 1, 2] and raw == []
    ref = [m for m in M.MAVLink(None).parse_buffer(b"".join(frames)) if m.get_type() == "LOCAL_POSITION_NED"]
    for f, r in zip(fast, ref):
        assert (f.time_boot_ms, f.x, f.y, f.z, f.vx, f.vy, f.vz) == (r.time_boot_ms, r.x, r.y, r.z, r.vx, r.vy, r.vz)
        assert f.get_srcSystem() == 9 and f.get_seq() == r.get_seq() and f.get_msgbuf() == bytes(r.get_msgbuf())
    assert [m.get_type() for m in M.MAVLink(None).parse_buffer(other)] == ["HEARTBEAT"]
    broken = bytearray(frames[0])
    broken[-1] ^= 0xFF
    assert fastpath.split(bytes(broken))[2] == 1
    assert fastpath.split(b"\x00garbage") is None
    # frames not in ``decode`` come back raw (for the log), are not decoded, still counted in seqs
    only = {M.MAVLINK_MSG_ID_LOCAL_POSITION_NED}
    fast, other, bad, seqs, raw = fastpath.split(b"".join(frames), only)
    assert len(fast) == 2 and other == b"" and raw == [frames[1]] and len(seqs) == 3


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


def _tlog_frames(data: bytes):
    """Split a .tlog into its records (8-byte timestamp + one MAVLink 2 frame)."""
    out, k = [], 0
    while k < len(data):
        plen = data[k + 8 + 1]
        n = 8 + 10 + plen + 2
        out.append(data[k:k + n])
        k += n
    return out


def test_realtime_priority_reports_what_the_kernel_granted():
    """--realtime: SCHED_RR if permitted, else normal priority; the text says which (run in a child
    process so the test runner keeps its own scheduling)."""
    import subprocess
    import sys
    code = ("import os; from gcs.bridge.realtime import realtime_priority; r = realtime_priority(); "
            "print(r); print(os.sched_getscheduler(0) == os.SCHED_RR)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    said, is_rr = out.stdout.strip().splitlines()
    assert said in ("SCHED_RR priority 10",) or said.startswith("normal priority (SCHED_RR refused")
    assert (is_rr == "True") == said.startswith("SCHED_RR")
