"""The personas (sim/) against the real autopilots: one probe, run on both, compared.

The probe is a small pymavlink script (:func:`probe_px4`, :func:`probe_ardupilot`) that measures,
through MAVLink only, what matters of the real SITL builds (PX4 SIH, main after v1.17; ArduCopter
4.5.7): the boot timeline (in the vehicle's own boot clock, from time_boot_ms and TIMESYNC), the
default streams and SET_MESSAGE_INTERVAL, a takeoff, a position hold, a velocity step, an
acceleration pulse, the bridge's two loops (:func:`fly_loops`) and non-finite setpoints (ArduCopter:
NaN in a velocity, then the abort on a NaN position). It returns one flat dict of figures (seconds,
metres, m/s, Hz; None when not seen).

* ``test_*_matches_the_recorded_*`` (e2e): the probe flies the persona (``tvgf fleet``, one
  vehicle, the persona's own timing, i.e. no --boot-delay/--ekf-delay) and its figures are compared
  with a recording of the real SITL (tests/fixtures/{px4,ardupilot}_sitl_probe.json) to the
  tolerances in :data:`PX4_CHECKS` and :data:`ARDUPILOT_CHECKS` (each says why).
* ``test_*_matches_live_*`` (e2e, sitl): with TVGF_PX4_SITL / TVGF_ARDUPILOT_SITL (tests/sitl.py;
  in CI they must be set) the same probe flies the real SITL at the same time as the persona, and
  the persona is compared with that live run. ``TVGF_RECORD_PERSONA_FIXTURES=1`` makes the live run
  rewrite the fixture (tools/record_persona_fixtures.sh): after a SITL upgrade or a change of the
  probe; review the diff.

Both personas pass every check, against the recording and against a live run (docs/fleet.md). The
random figures (the position hold, the two loops: PX4 SIH's estimator errors change from boot to
boot) are held to the real spread seen over several runs, each check says it. The PX4 acceleration pulse is four
pulses (+ - - +, :func:`accel_pulses`) whose mean response has each vehicle's own thrust-direction
drift differenced out; one pulse's single sample mostly measured that drift.

Wall time per autopilot (persona and SITL together): PX4 ~111 s (97 s before the four pulses), ArduCopter ~115 s (the real
ArduCopter's EKF uses GPS only ~41 s after boot; the calibrated persona's too).

Ports: PX4 SITL instance 0 uses the fixed 127.0.0.1:14540 (API) and 14550 (GCS link); the probe binds
14550 before starting it (to see the boot) and 14540 once tests/sitl.py's readiness wait let go of it.
The persona gets ports chosen by the OS. Everything is 127.0.0.1.
"""
from __future__ import annotations

import contextlib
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
from typing import Callable, Dict, List, Optional, Tuple

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from gcs.mavlink import ardupilot as am
from gcs.mavlink import px4 as pm
from gcs.mavlink.modes import ARDUCOPTER_SITL, PX4_SIH

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = Path(__file__).resolve().parent / "fixtures"
RECORD_ENV = "TVGF_RECORD_PERSONA_FIXTURES"
GCS_SYSID, GCS_COMPID, GCS_LINK_COMPID = 255, 190, 191
VEHICLE = 1
HOST = "127.0.0.1"
NAN = math.nan

POS_MASK = 0x0DF8          # position only (yaw ignored)
VEL_MASK = 0x0DC7          # velocity only
ACC_MASK = 0x0C3F          # acceleration only
PVA_MASK = 0x0C00          # position + velocity + acceleration
SP_HZ = 20.0

ACM_GUIDED, ACM_STABILIZE = am.GUIDED, am.STABILIZE     # ArduCopter's mode numbers (mavutil's table)


# ==================================================================================== the link
class Mav:
    """One MAVLink link of the probe: a UDP socket bound on 127.0.0.1 (answering whoever sends as
    the vehicle) or a TCP connection; a reader thread stamps every message with time.monotonic()."""

    def __init__(self, sock: socket.socket, tcp: bool, compid: int = GCS_COMPID):
        self.sock = sock
        self.tcp = tcp
        self.peer = None
        self.parser = M.MAVLink(None)
        self.parser.robust_parsing = True
        self.enc = M.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=compid)
        self.rx: List[Tuple[float, object]] = []
        self.cond = threading.Condition()
        self.send_lock = threading.Lock()
        self.closed = False
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    @classmethod
    def udp(cls, port: int = 0, compid: int = GCS_COMPID) -> "Mav":
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        s.bind((HOST, port))
        s.settimeout(0.2)
        return cls(s, False, compid)

    @classmethod
    def tcp_connect(cls, port: int, timeout_s: float = 30.0) -> "Mav":
        end = time.monotonic() + timeout_s
        while True:
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            try:
                s.settimeout(1.0)
                s.connect((HOST, port))
                s.settimeout(0.2)
                return cls(s, True)
            except OSError:
                s.close()
                if time.monotonic() > end:
                    raise
                time.sleep(0.2)

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def _read(self) -> None:
        while not self.closed:
            try:
                if self.tcp:
                    data, addr = self.sock.recv(65536), None
                    if not data:
                        return
                else:
                    data, addr = self.sock.recvfrom(65536)
            except socket.timeout:
                continue
            except OSError:
                return
            t = time.monotonic()
            try:
                msgs = self.parser.parse_buffer(data) or []
            except Exception:
                msgs = []
            if not self.tcp:                 # a datagram holds whole frames
                self.parser.buf = bytearray()
                self.parser.buf_index = 0
            good = [m for m in msgs if m.get_type() not in ("BAD_DATA", "UNKNOWN")]
            if not good:
                continue
            with self.cond:
                for m in good:
                    if addr is not None and m.get_srcSystem() == VEHICLE and m.get_srcComponent() == 1:
                        self.peer = addr
                    self.rx.append((t, m))
                self.cond.notify_all()

    def send(self, msg) -> bool:
        with self.send_lock:
            buf = msg.pack(self.enc)
            self.enc.seq = (self.enc.seq + 1) % 256
            try:
                if self.tcp:
                    self.sock.sendall(buf)
                elif self.peer is not None:
                    self.sock.sendto(buf, self.peer)
                else:
                    return False
            except OSError:
                return False
            return True

    def close(self) -> None:
        self.closed = True
        try:
            self.sock.close()
        except OSError:
            pass

    # ---- reading what came
    def msgs(self, types=None, since: float = -math.inf, until: float = math.inf, src: Optional[int] = VEHICLE):
        with self.cond:
            rows = list(self.rx)
        return [(t, m) for t, m in rows if since <= t <= until and (types is None or m.get_type() in types)
                and (src is None or m.get_srcSystem() == src)]

    def wait(self, pred: Callable, timeout: float, types=None, since: Optional[float] = None, src: Optional[int] = VEHICLE):
        """First (t, msg) after ``since`` (default: now) with ``pred(msg)``, waiting up to ``timeout``."""
        since = time.monotonic() if since is None else since
        end = time.monotonic() + timeout
        seen = 0
        while True:
            with self.cond:
                rows = self.rx[seen:] if seen else list(self.rx)
                base = seen
                seen = len(self.rx)
            for t, m in rows:
                if t >= since and (types is None or m.get_type() in types) and \
                        (src is None or m.get_srcSystem() == src) and pred(m):
                    return t, m
            left = end - time.monotonic()
            if left <= 0:
                return None
            with self.cond:
                if len(self.rx) == seen:
                    self.cond.wait(min(left, 0.05))
            del base

    def last(self, mtype: str):
        with self.cond:
            for t, m in reversed(self.rx):
                if m.get_type() == mtype and m.get_srcSystem() == VEHICLE:
                    return t, m
        return None

    # ---- commands
    def command(self, cmd: int, *params: float, timeout: float = 1.5, pad: float = NAN):
        """COMMAND_LONG; (result, every ACK for it within timeout) ; result None when none came."""
        p = list(params) + [pad] * (7 - len(params))
        t0 = time.monotonic()
        self.send(M.MAVLink_command_long_message(VEHICLE, 1, cmd, 0, *p))
        got = self.wait(lambda m: m.command == cmd, timeout, ("COMMAND_ACK",), since=t0)
        if got is None:
            return None, []
        time.sleep(0.05)
        acks = [m for t, m in self.msgs(("COMMAND_ACK",), since=t0) if m.command == cmd]
        return got[1].result, acks


class Heartbeats:
    """A 1 Hz GCS HEARTBEAT on some links (pausable), as a ground station sends."""

    def __init__(self, links: List[Mav]):
        self.links = links
        self.on = True
        self.stop = False
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop:
            if self.on:
                for ln in self.links:
                    ln.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                                        M.MAV_STATE_UNINIT, 3))   # 3: mavlink_version
            time.sleep(1.0)


class Setpoints:
    """SET_POSITION_TARGET_LOCAL_NED at 20 Hz from a function of time (None: send nothing)."""

    def __init__(self, link: Mav):
        self.link = link
        self.fn: Optional[Callable[[float], Optional[tuple]]] = None
        self.t_fn = time.monotonic()
        self.last_sent = -math.inf
        self.last_valid = -math.inf
        self.gap_max = 0.0               # s, the longest pause inside a stream (the probe starved?)
        self.stop = False
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def set(self, fn) -> None:
        self.t_fn = time.monotonic()
        self.fn = fn

    def _run(self) -> None:
        nxt = time.monotonic()
        streaming = False
        while not self.stop:
            fn = self.fn
            sp = None if fn is None else fn(time.monotonic() - self.t_fn)
            if sp is None:
                streaming = False
            else:
                if streaming:
                    self.gap_max = max(self.gap_max, time.monotonic() - self.last_sent)
                streaming = True
                mask, p, v, a = sp
                self.link.send(M.MAVLink_set_position_target_local_ned_message(
                    0, VEHICLE, 1, M.MAV_FRAME_LOCAL_NED, mask, p[0], p[1], p[2], v[0], v[1], v[2],
                    a[0], a[1], a[2], 0.0, 0.0))
                self.last_sent = time.monotonic()
                if all(math.isfinite(x) for x in (*p, *v, *a)):
                    self.last_valid = self.last_sent
            nxt += 1.0 / SP_HZ
            time.sleep(max(0.0, nxt - time.monotonic()))


def hold(p):
    return lambda t: (POS_MASK, p, (0, 0, 0), (0, 0, 0))


# ==================================================================================== helpers
class Clock:
    """The vehicle's boot clock: boot time (s) = monotonic arrival - offset, the offset being the
    smallest (arrival - time_boot) seen (TIMESYNC replies and messages with time_boot_ms)."""

    def __init__(self):
        self.offset = math.inf

    def feed(self, link: Mav) -> None:
        for t, m in link.msgs(("LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT")):
            self.offset = min(self.offset, t - m.time_boot_ms / 1000.0)
        for t, m in link.msgs(("TIMESYNC",)):
            if m.tc1 != 0:                      # a reply to ours: tc1 is the vehicle's clock
                self.offset = min(self.offset, t - m.tc1 / 1e9)

    def boot(self, t: Optional[float]) -> Optional[float]:
        return None if t is None or not math.isfinite(self.offset) else round(t - self.offset, 3)


def sync(link: Mav, clock: Clock, n: int = 5) -> None:
    for _ in range(n):
        link.send(M.MAVLink_timesync_message(0, time.monotonic_ns()))
        time.sleep(0.05)
    time.sleep(0.2)
    clock.feed(link)


def first_t(link: Mav, types, pred=lambda m: True, since=-math.inf) -> Optional[float]:
    for t, m in link.msgs(types, since=since):
        if pred(m):
            return t
    return None


def series(link: Mav, since: float, until: float = math.inf):
    """LOCAL_POSITION_NED from ``since``: t (rel), pos (n, 3), vel (n, 3)."""
    rows = link.msgs(("LOCAL_POSITION_NED",), since=since, until=until)
    if not rows:
        return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3))
    t = np.array([r[0] - since for r in rows])
    p = np.array([[m.x, m.y, m.z] for _, m in rows])
    v = np.array([[m.vx, m.vy, m.vz] for _, m in rows])
    return t, p, v


def step_series(link: Mav, t_s: float, sign: float):
    """(t from the step, sign * (vx - its mean over the 0.5 s before the step))."""
    t, p, v = series(link, t_s - 0.5)
    t = t - 0.5
    base = v[t < 0.0, 0].mean() if (t < 0.0).any() else 0.0
    keep = t >= 0.0
    return t[keep], sign * (v[keep, 0] - base)


def crossing(t, y, level) -> Optional[float]:
    k = np.flatnonzero(y >= level)
    return float(t[k[0]]) if len(k) else None


def r3(x):
    return None if x is None else round(float(x), 3)


def landed_states(link: Mav, since: float, until: float = math.inf) -> List[int]:
    seq = []
    for _, m in link.msgs(("EXTENDED_SYS_STATE",), since=since, until=until):
        if not seq or seq[-1] != m.landed_state:
            seq.append(int(m.landed_state))
    return seq


def state_time(link: Mav, state: int, since: float) -> Optional[float]:
    return first_t(link, ("EXTENDED_SYS_STATE",), lambda m: m.landed_state == state, since)


def texts(link: Mav, since: float = -math.inf) -> List[Tuple[float, object]]:
    return link.msgs(("STATUSTEXT",), since=since)


def text_str(m) -> str:
    return m.text if isinstance(m.text, str) else m.text.decode("ascii", "replace")


def joined_texts(link: Mav, since: float = -math.inf) -> List[Tuple[float, str, int]]:
    """(arrival of the last chunk, joined text, number of chunks) of every STATUSTEXT after since."""
    out, parts = [], {}
    for t, m in texts(link, since):
        tid, seq, tx = int(getattr(m, "id", 0) or 0), int(getattr(m, "chunk_seq", 0) or 0), text_str(m)
        last = len(tx) < 50
        if seq == 0 and last and tid not in parts:      # one chunk (PX4 numbers even its first text 0)
            out.append((t, tx, 1))
            continue
        parts.setdefault(tid, {})[seq] = tx
        if last:
            ch = parts.pop(tid)
            out.append((t, "".join(ch[k] for k in sorted(ch)), len(ch)))
    return out


def rates(link: Mav, since: float, until: float, names) -> Dict[str, float]:
    span = until - since
    out = {}
    for n in names:
        out[n] = round(len(link.msgs((n,), since=since, until=until)) / span, 2)
    return out


def heartbeat_mode(link: Mav):
    got = link.last("HEARTBEAT")
    return None if got is None else (got[1].custom_mode, bool(got[1].base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED))


def wait_mode(link: Mav, custom_mode: int, timeout: float, armed: Optional[bool] = None):
    def ok(m):
        return m.custom_mode == custom_mode and (armed is None or bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED) == armed)
    got = link.wait(ok, timeout, ("HEARTBEAT",), since=time.monotonic() - 1.5)
    return None if got is None else got[0]


def hold_stats(t, p, target) -> dict:
    if len(t) == 0:
        return {"err_mean_m": None, "err_max_m": None}
    e = np.hypot(p[:, 0] - target[0], p[:, 1] - target[1])
    return {"err_mean_m": r3(e.mean()), "err_max_m": r3(e.max()), "z_err_mean_m": r3(np.abs(p[:, 2] - target[2]).mean())}


# ==================================================================================== the bridge's loops
#: The probe's stand-in for the bridge's formation loop (gcs.bridge.formation_loop): one agent of model
#: (21) (a double integrator) pinned to a fixed leader LOOP_STEP_M north of where it starts, with the
#: paper's gentle gains (slowest consensus mode ~0.17 rad/s): u = -k1 (p - p*) - k2 v, k1 = wn^2,
#: k2 = 2 zeta wn. Its ideal closed loop is the critically damped r(t); each loop's error is the
#: horizontal distance from r(t), its mean over the last LOOP_TAIL_S of LOOP_S.
LOOP_WN = 0.2            # rad/s
LOOP_ZETA = 1.0
LOOP_STEP_M = 3.0        # m north (alternating sign from loop to loop)
LOOP_S = 14.0            # s per loop
LOOP_TAIL_S = 5.0        # s
HOLD_S = 10.0            # s of PX4's own position hold (the bias wanders at ~0.08 Hz: ~1 period)
Z_KP, Z_KV = 1.0, 2.0    # 1/s^2, 1/s: the bridge's own altitude hold (a PD on a_z; a P on v_z)


def ref_state(t: float, step: float):
    """r(t) (north offset m, m/s, m/s^2) of the critically damped loop from rest at 0 to ``step``."""
    w = LOOP_WN
    e = math.exp(-w * t)
    return step * (1.0 - (1.0 + w * t) * e), step * w * w * t * e, step * w * w * (1.0 - w * t) * e


def vel_bias(api: Mav, since: float, until: float):
    """The reported horizontal velocity minus the derivative of the reported position (by the
    vehicle's time_boot_ms), averaged over [since, until]: (north, east) m/s. A measured loop that
    damps with the reported velocity is pushed by it (the autopilot's own loops are not)."""
    rows = api.msgs(("LOCAL_POSITION_NED",), since=since, until=until)
    if len(rows) < 10:
        return None
    tb = np.array([m.time_boot_ms for _, m in rows]) / 1000.0
    keep = np.concatenate(([True], np.diff(tb) > 0))
    tb = tb[keep]
    p = np.array([[m.x, m.y] for _, m in rows])[keep]
    v = np.array([[m.vx, m.vy] for _, m in rows])[keep]
    dp = (p[-1] - p[0]) / (tb[-1] - tb[0])
    return [r3(x) for x in v.mean(axis=0) - dp]


def fly_loops(api: Mav, sps: Setpoints, response, kinds) -> dict:
    """Fly each loop of ``kinds`` for LOOP_S from where the vehicle is (response: the
    gcs.mavlink.modes.VehicleResponse the bridge uses for this autopilot):

    * ``reference``: the bridge's reference loop with pva setpoints, r(t + lead_s) (the autopilot's
      own position loop tracks it);
    * ``measured``: the paper's loop on the measured state with acceleration setpoints
      u + drag_per_s v (the bridge cancels the drag it was told of);
    * ``measured_velocity``: the same with velocity setpoints v + u / velocity_gain_per_s.
    """
    out = {}
    k1, k2 = LOOP_WN ** 2, 2.0 * LOOP_ZETA * LOOP_WN
    for n, kind in enumerate(kinds):
        lp = api.last("LOCAL_POSITION_NED")[1]
        x0, y0, z0 = lp.x, lp.y, lp.z
        step = LOOP_STEP_M if n % 2 == 0 else -LOOP_STEP_M
        if kind == "reference":
            def fn(tt, x0=x0, y0=y0, z0=z0, step=step):
                p, v, a = ref_state(tt + response.lead_s, step)
                return PVA_MASK, (x0 + p, y0, z0), (v, 0.0, 0.0), (a, 0.0, 0.0)
        else:
            def fn(tt, x0=x0, y0=y0, z0=z0, step=step, kind=kind):
                m = api.last("LOCAL_POSITION_NED")[1]
                u = (-k1 * (m.x - x0 - step) - k2 * m.vx, -k1 * (m.y - y0) - k2 * m.vy)
                if kind == "measured":
                    az = Z_KP * (z0 - m.z) - Z_KV * m.vz
                    d = response.drag_per_s
                    return ACC_MASK, (0, 0, 0), (0, 0, 0), (u[0] + d * m.vx, u[1] + d * m.vy, az)
                kv = response.velocity_gain_per_s
                return VEL_MASK, (0, 0, 0), (m.vx + u[0] / kv, m.vy + u[1] / kv, Z_KP * (z0 - m.z)), (0, 0, 0)
        sps.set(fn)
        t0 = sps.t_fn
        time.sleep(LOOP_S)
        t, p, v = series(api, t0 + LOOP_S - LOOP_TAIL_S, t0 + LOOP_S)
        t = t + LOOP_S - LOOP_TAIL_S
        r = np.array([ref_state(x, step)[0] for x in t])
        e = np.hypot(p[:, 0] - x0 - r, p[:, 1] - y0) if len(t) else np.zeros(0)
        out[kind] = {"err_mean_m": r3(e.mean()) if len(e) else None, "err_final_m": r3(e[-1]) if len(e) else None,
                     "vel_bias_m_s": vel_bias(api, t0, t0 + LOOP_S)}
    here = api.last("LOCAL_POSITION_NED")[1]
    sps.set(hold((here.x, here.y, here.z)))
    if "reference" in out and "measured" in out and None not in (out["reference"]["err_mean_m"], out["measured"]["err_mean_m"]):
        out["measured_worse_than_reference"] = out["measured"]["err_mean_m"] > 2.0 * out["reference"]["err_mean_m"]
    return out


# ==================================================================================== the acceleration pulses
#: The acceleration pulses (PX4): a_x = sign x PULSE_ACC_M_S2 (north, NED; a_y = a_z = 0) for PULSE_S,
#: then 0, each from a position hold. The signs alternate + - - +: a vehicle's constant
#: thrust-direction error (and a linear trend of it) drifts it the same way after every pulse and
#: cancels in the mean of sign x (v - v before), which is then the response to the pulse alone.
PULSE_SIGNS = (1.0, -1.0, -1.0, 1.0)
PULSE_ACC_M_S2 = 1.0
PULSE_S = 1.0
PULSE_FIRST_HOLD_S = 4.0     # s of position hold before the first pulse (after the velocity step)
PULSE_HOLD_S = 2.5           # ... before each of the others (PX4's hold settles within ~2 s)
PULSE_FIRST_WATCH_S = 5.0    # s watched after the first pulse starts (its velocity at 5 s)
PULSE_WATCH_S = 2.2          # ... after each of the others
PULSE_BASE_S = 0.3           # s before a pulse whose mean velocity is its baseline
PULSE_GRID_S = 0.1           # s between the samples of the recorded mean response


def accel_pulses(api: Mav, sps: Setpoints) -> dict:
    """Fly :data:`PULSE_SIGNS` and measure (m/s, s from the pulse's start; v = LOCAL_POSITION_NED vx):

    * the mean response R(t) = mean_k sign_k (v_k(t) - v_k(before)) over the pulses, the vehicle's
      own drift cancelled: ``response_1s_m_s`` / ``response_2s_m_s`` are R's mean over 0.9-1.1 s and
      1.9-2.1 s (the pulse's end; 1 s later, after the 1/s drag), ``response_pairs_1s_m_s`` the same
      for the pairs (pulses 1+2, 3+4), ``response_se_1s_m_s`` / ``response_se_2s_m_s`` |pair A -
      pair B| / 2, the standard error of R; ``response_m_s`` R on a PULSE_GRID_S grid from 0;
    * the drift D(t) = mean_k (v_k(t) - v_k(before)) that cancelled: ``drift_1s_m_s`` (mean over
      0.9-1.1 s; the vehicle's thrust-direction error, ~its size in m/s^2 times 1 - e^-1);
    * of the first (+) pulse alone, as before: ``v_at_1s_m_s`` (one sample: response + drift +
      wander), ``v_at_5s_m_s`` (4 s after the pulse), ``x_travel_5s_m``.
    """
    rs, ds, first = [], [], {}
    grid = np.arange(0.0, PULSE_WATCH_S + 1e-9, 0.01)
    for k, sign in enumerate(PULSE_SIGNS):
        here = api.last("LOCAL_POSITION_NED")[1]
        sps.set(hold((here.x, here.y, here.z)))
        time.sleep(PULSE_FIRST_HOLD_S if k == 0 else PULSE_HOLD_S)
        sps.set(lambda tt, s=sign: (ACC_MASK, (0, 0, 0), (0, 0, 0), (s * PULSE_ACC_M_S2 if tt < PULSE_S else 0.0, 0, 0)))
        t_p = sps.t_fn
        time.sleep(PULSE_FIRST_WATCH_S if k == 0 else PULSE_WATCH_S)
        t, p, v = series(api, t_p - PULSE_BASE_S)
        t = t - PULSE_BASE_S
        if len(t) < 10 or not (t < 0.0).any():
            raise AssertionError(f"acceleration pulse {k + 1}: too few LOCAL_POSITION_NED ({len(t)})")
        base = v[t < 0.0, 0].mean()
        dv = np.interp(grid, t, v[:, 0] - base)
        rs.append(sign * dv)
        ds.append(dv)
        if k == 0:
            after = t >= 0.0
            first = {"v_at_1s_m_s": r3(np.interp(1.0, t, v[:, 0])), "v_at_5s_m_s": r3(np.interp(4.9, t, v[:, 0])),
                     "x_travel_5s_m": r3(p[-1, 0] - p[after][0, 0])}
    rs, ds = np.array(rs), np.array(ds)

    def win(y, c):
        return float(y[(grid >= c - 0.1) & (grid <= c + 0.1)].mean())
    R, A, B = rs.mean(axis=0), rs[:2].mean(axis=0), rs[2:].mean(axis=0)
    step = int(round(PULSE_GRID_S / 0.01))
    return {**first,
            "response_1s_m_s": r3(win(R, 1.0)), "response_2s_m_s": r3(win(R, 2.0)),
            "response_pairs_1s_m_s": [r3(win(A, 1.0)), r3(win(B, 1.0))],
            "response_se_1s_m_s": r3(abs(win(A, 1.0) - win(B, 1.0)) / 2.0),
            "response_se_2s_m_s": r3(abs(win(A, 2.0) - win(B, 2.0)) / 2.0),
            "response_m_s": [r3(x) for x in R[::step]],
            "drift_1s_m_s": r3(win(ds.mean(axis=0), 1.0))}


# ==================================================================================== PX4
def probe_px4(api: Mav, gcs: Mav, started: float) -> dict:
    """The PX4 probe (~95 s). ``gcs`` was bound before the vehicle started (its GCS link shows the
    boot), ``api`` is the offboard link; ``started`` is when the vehicle was started (monotonic s).
    Ends in AUTO.RTL (the all-NaN failsafe); the vehicle is then stopped."""
    out: dict = {"autopilot": "px4"}
    clock = Clock()
    hb = Heartbeats([gcs, api])
    sps = Setpoints(api)
    try:
        # ---------------------------------------------------------------- boot (GCS link)
        if gcs.wait(lambda m: True, 30.0, since=started) is None:
            raise AssertionError("PX4: nothing arrived on the GCS link within 30 s")
        denied_last = accepted_first = None
        armed_first = refused_last = None
        end = time.monotonic() + 12.0
        while time.monotonic() < end and (accepted_first is None or armed_first is None):
            if gcs.peer is None:
                time.sleep(0.05)
                continue
            t = time.monotonic()
            if accepted_first is None:
                res, _ = gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, timeout=0.3)
                if res == M.MAV_RESULT_ACCEPTED:
                    accepted_first = t
                elif res is not None:
                    denied_last = t
            if armed_first is None:
                res, _ = gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0, timeout=0.3)
                if res == M.MAV_RESULT_ACCEPTED:
                    armed_first = t
                    gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0)
                elif res is not None:
                    refused_last = t
            time.sleep(max(0.0, 0.25 - (time.monotonic() - t)))
        time.sleep(1.0)
        clock.feed(gcs)
        sync(gcs, clock)
        hb0 = first_t(gcs, ("HEARTBEAT",))
        origin_t = [t for t, _ in gcs.msgs(("GPS_GLOBAL_ORIGIN",))]
        unreq = [t for t in origin_t if accepted_first is None or t < accepted_first]
        out["boot"] = {
            "first_lpn_s": clock.boot(first_t(gcs, ("LOCAL_POSITION_NED",))),
            "first_heartbeat_s": clock.boot(hb0),
            "origin_unrequested_s": clock.boot(unreq[0]) if unreq else None,
            "origin_unrequested_count": len(unreq),
            "request_origin_denied_last_s": clock.boot(denied_last),
            "request_origin_accepted_first_s": clock.boot(accepted_first),
            "first_home_s": clock.boot(first_t(gcs, ("HOME_POSITION",))),
            "first_global_position_s": clock.boot(first_t(gcs, ("GLOBAL_POSITION_INT",))),
            "first_statustext_s": clock.boot(first_t(gcs, ("STATUSTEXT",))),
            "arm_refused_last_s": clock.boot(refused_last),
            "arm_accepted_first_s": clock.boot(armed_first),
        }
        refusals = [(t, s, n) for t, s, n in joined_texts(gcs) if s.startswith("Arming denied")]
        chunks = [(int(m.id), int(m.chunk_seq), text_str(m)) for _, m in texts(gcs) if text_str(m).startswith("Arming denied")
                  or text_str(m) == "t\t"]
        first_ids = [c for c in chunks if c[0] == chunks[0][0]] if chunks else []
        out["arm_refusal"] = {"text": refusals[0][1] if refusals else None, "chunks": refusals[0][2] if refusals else None,
                              "chunk_ids_equal": len(first_ids) >= 2, "ack_result": None}
        tab = [s for _, s, _ in joined_texts(gcs)]
        out["statustext_tab_fraction"] = r3(sum(s.endswith("\t") for s in tab) / len(tab)) if tab else None
        # ---------------------------------------------------------------- default streams (API link)
        if api.wait(lambda m: True, 10.0, since=started) is None:
            raise AssertionError("PX4: nothing arrived on the API link")
        t_a = time.monotonic()
        time.sleep(4.0)
        names = ("HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT", "SYS_STATUS",
                 "EXTENDED_SYS_STATE", "GPS_RAW_INT", "HOME_POSITION", "POSITION_TARGET_LOCAL_NED", "VFR_HUD",
                 "BATTERY_STATUS", "TIMESYNC", "ATTITUDE_QUATERNION")
        out["rates_api_hz"] = rates(api, t_a, time.monotonic(), names)
        res, _ = api.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HEARTBEAT, 100000, 0)
        out["heartbeat_interval_result"] = res
        res, _ = api.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20000, 0)
        t_r = time.monotonic() + 0.5
        api.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 100000, 0)
        time.sleep(2.5)
        out["lpn_50hz"] = {"result": res, "hz": rates(api, t_r, time.monotonic(), ("LOCAL_POSITION_NED",))["LOCAL_POSITION_NED"]}
        # forwarding: our API-link heartbeat (sysid 255, compid 190) comes back on the GCS link
        out["forwards_gcs_heartbeat"] = any(m.get_srcComponent() == GCS_COMPID
                                            for _, m in gcs.msgs(("HEARTBEAT",), src=GCS_SYSID))
        res, acks = api.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, pm.HOLD.main, pm.HOLD.sub)
        out["set_mode_acks"] = len(acks)
        t_ack = time.monotonic()
        time.sleep(0.3)
        out["ack_on_other_link"] = any(m.command == M.MAV_CMD_DO_SET_MODE for _, m in gcs.msgs(("COMMAND_ACK",), since=t_ack - 1.6))
        # ---------------------------------------------------------------- takeoff to 5 m
        home = api.last("HOME_POSITION") or gcs.last("HOME_POSITION")
        home_alt = home[1].altitude / 1000.0 if home else 488.0
        p0 = api.last("LOCAL_POSITION_NED")[1]
        z0 = p0.z
        res, _ = api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0)
        t_arm = time.monotonic()
        res_t, _ = api.command(M.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, home_alt + 5.0)
        det = api.wait(lambda m: text_str(m).startswith("Takeoff detected"), 8.0, ("STATUSTEXT",), since=t_arm)
        loiter = api.wait(lambda m: m.custom_mode == pm.HOLD.custom_mode, 25.0, ("HEARTBEAT",), since=t_arm + 2.5)
        if loiter is None:
            raise AssertionError("PX4: the takeoff did not end in AUTO.LOITER within 25 s")
        time.sleep(4.0)
        t, p, v = series(api, t_arm)
        alt = -(p[:, 2] - z0)
        out["takeoff_5m"] = {
            "arm_result": res, "takeoff_result": res_t,
            "detected_s": r3(det[0] - t_arm) if det else None,
            "landed_takeoff_s": r3(state_time(api, M.MAV_LANDED_STATE_TAKEOFF, t_arm) - t_arm)
            if state_time(api, M.MAV_LANDED_STATE_TAKEOFF, t_arm) else None,
            "in_air_s": r3(state_time(api, M.MAV_LANDED_STATE_IN_AIR, t_arm) - t_arm)
            if state_time(api, M.MAV_LANDED_STATE_IN_AIR, t_arm) else None,
            "t10_s": r3(crossing(t, alt, 0.5)), "t90_s": r3(crossing(t, alt, 4.5)),
            "loiter_s": r3(loiter[0] - t_arm), "climb_max_m_s": r3((-v[:, 2]).max()),
            "landed_states": landed_states(api, t_arm - 0.5),
        }
        # ---------------------------------------------------------------- offboard: position hold 20 s
        here = api.last("LOCAL_POSITION_NED")[1]
        target = (here.x, here.y, here.z)
        sps.set(hold(target))
        time.sleep(1.5)
        res, _ = api.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, pm.OFFBOARD.main, pm.OFFBOARD.sub)
        out["offboard_result"] = res
        time.sleep(3.0)
        t_h = time.monotonic()
        time.sleep(HOLD_S)
        t, p, v = series(api, t_h)
        out["hold"] = {**hold_stats(t, p, target), "vel_rms_m_s": [r3(x) for x in np.sqrt((v ** 2).mean(axis=0))]}
        # ---------------------------------------------------------------- velocity steps 1 m/s north
        # PX4's velocity loop drives the *reported* velocity (its estimate, which wanders ~0.15-0.4 m/s
        # off the true one) to the setpoint: the figures are the reported velocity over 3-4 s as it
        # is, and the times at which it covered 10 % / 50 % of its own rise from the 0.5 s before the
        # step (subtracting that start, as the ArduCopter probe does, would add the wander's value
        # at the step to every figure)
        t_s = time.monotonic()
        sps.set(lambda tt: (VEL_MASK, (0, 0, 0), (1.0 if tt < 4.0 else 0.0, 0, 0), (0, 0, 0)))
        time.sleep(6.5)
        t, p, v = series(api, t_s - 0.5)
        t = t - 0.5
        v0 = v[t < 0.0, 0].mean() if (t < 0.0).any() else 0.0
        tt = np.linspace(0.0, 4.0, 201)
        vx = np.interp(tt, t, v[:, 0])
        v34 = vx[(tt >= 3) & (tt <= 4)].mean()
        rise = (vx - v0) / (v34 - v0) if v34 - v0 > 0.1 else np.zeros_like(vx)
        out["velocity_step"] = {"t10_s": r3(crossing(tt, rise, 0.1)), "t50_s": r3(crossing(tt, rise, 0.5)),
                                "v_3_to_4_s": r3(v34), "v_before_m_s": r3(v0)}
        # ---------------------------------------------------------------- acceleration pulses +-1 m/s^2, 1 s
        out["accel_pulse"] = accel_pulses(api, sps)
        # ---------------------------------------------------------------- the bridge's two loops
        out["loops"] = fly_loops(api, sps, PX4_SIH, ("reference", "measured"))
        # ---------------------------------------------------------------- non-finite setpoints
        here = api.last("LOCAL_POSITION_NED")[1]
        target = (here.x, here.y, here.z)
        sps.set(hold(target))
        time.sleep(2.0)
        t_n = time.monotonic()
        sps.set(lambda tt: (POS_MASK, (NAN, target[1], target[2]), (0, 0, 0), (0, 0, 0)))
        time.sleep(2.0)
        invalid1 = [s for _, s, _ in joined_texts(api, t_n) if "invalid" in s]
        mode1 = heartbeat_mode(api)
        t, p, v = series(api, t_n)
        sps.set(hold(target))
        time.sleep(1.5)
        t_all = time.monotonic()
        last_valid = sps.last_valid
        sps.set(lambda tt: (POS_MASK, (NAN, NAN, NAN), (0, 0, 0), (0, 0, 0)))
        fs = api.wait(lambda m: text_str(m).startswith("Failsafe activated"), 4.0, ("STATUSTEXT",), since=t_all)
        rtl = wait_mode(api, pm.RTL.custom_mode, 3.0)
        t_invalid_end = time.monotonic()
        out["non_finite"] = {
            "one_field_invalid_texts": len(invalid1), "one_field_mode": mode1[0] if mode1 else None,
            "one_field_drift_m": r3(np.hypot(*(p[-1, :2] - p[0, :2]))) if len(p) else None,
            "all_nan_invalid_per_s": r3(len([s for _, s, _ in joined_texts(api, t_all) if "invalid" in s]) /
                                        max(t_invalid_end - t_all, 1e-3)),
            "all_nan_failsafe_s": r3(fs[0] - last_valid) if fs else None,
            "all_nan_mode": pm.RTL.custom_mode if rtl else (heartbeat_mode(api) or (None,))[0],
        }
        # ---------------------------------------------------------------- OFFBOARD after a pause in the stream
        # PX4's commander (offboardCheck.cpp): available while the last setpoint is younger than
        # COM_OF_LOSS_T (1 s). From Hold, with the stream stopped: 0.65 s after the last setpoint,
        # then 1.5 s after it (the stream resumes at once after each request: an accepted switch
        # without it would end in the offboard-loss failsafe). Last, so that it shifts none of the
        # figures above (the wander and the thrust direction's error are random processes in time);
        # from the RTL of the failsafe above, with a valid stream again, Hold first
        here = api.last("LOCAL_POSITION_NED")[1]
        target = (here.x, here.y, here.z)
        sps.set(hold(target))
        time.sleep(1.0)
        out["offboard_after_pause"] = {}
        for pause_s in (0.65, 1.5):
            api.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, pm.HOLD.main, pm.HOLD.sub)
            time.sleep(0.5)
            sps.set(None)
            time.sleep(0.1)
            time.sleep(max(0.0, sps.last_sent + pause_s - time.monotonic()))
            age = time.monotonic() - sps.last_sent
            res_p, acks_p = api.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                        pm.OFFBOARD.main, pm.OFFBOARD.sub)
            sps.set(hold(target))
            t_req = time.monotonic()
            time.sleep(1.5)
            # the mode the heartbeats showed after the request (PX4 acks DO_SET_MODE twice: every result kept)
            modes = sorted({m.custom_mode for _, m in api.msgs(("HEARTBEAT",), since=t_req + 0.2)})
            out["offboard_after_pause"][f"pause_{round(pause_s * 1000)}ms"] = {
                "result": res_p, "results": [a.result for a in acks_p], "age_s": r3(age),
                "offboard_after": pm.OFFBOARD.custom_mode in modes, "modes_after": modes}
        res, _ = api.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, pm.OFFBOARD.main, pm.OFFBOARD.sub)
        out["offboard_after_pause"]["back_result"] = res
        time.sleep(1.0)
        out["setpoint_gap_max_s"] = r3(sps.gap_max)
        return out
    finally:
        hb.stop = True
        sps.stop = True


# ==================================================================================== ArduCopter
def probe_ardupilot(api: Mav, started: float) -> dict:
    """The ArduCopter probe on one link (SERIAL0 / the persona's API link), ~115 s (41 s of them the
    EKF). Ends with the vehicle dead (a NaN position: real SITL aborts)."""
    out: dict = {"autopilot": "ardupilot"}
    clock = Clock()
    hb = Heartbeats([api])
    sps = Setpoints(api)
    pad = 0.0                                    # ArduPilot computes with "unused" params: never NaN

    def cmd(c, *p, **kw):
        return api.command(c, *p, pad=pad, **kw)
    try:
        if api.wait(lambda m: m.get_type() == "HEARTBEAT", 30.0, since=started - 5) is None:
            raise AssertionError("ArduCopter: no HEARTBEAT within 30 s")
        t_c = time.monotonic()
        # a mode set during init (before "ArduPilot Ready") reverts to STABILIZE
        res, _ = cmd(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ACM_GUIDED)
        sync(api, clock)
        t_mode = t_c
        out["early_mode"] = {"result": res, "at_boot_s": clock.boot(t_mode)}
        time.sleep(3.5)
        reverted = [t for t, m in api.msgs(("HEARTBEAT",), since=t_c) if m.custom_mode == ACM_STABILIZE]
        guided = [t for t, m in api.msgs(("HEARTBEAT",), since=t_c) if m.custom_mode == ACM_GUIDED]
        out["early_mode"]["reverted_at_s"] = clock.boot(reverted[0]) if guided and reverted else None
        out["unrequested_types"] = sorted({m.get_type() for _, m in api.msgs(since=t_c)} - {"COMMAND_ACK"})
        # streams we rely on
        for mid, us in ((M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20000), (M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 100000),
                        (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 200000)):
            res, _ = cmd(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, us, 0)
            out.setdefault("interval_results", []).append(res)
        cmd(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ACM_GUIDED)
        # until the EKF: origin requests, GUIDED arm attempts
        req = []                                   # (t, result, answered)
        arm = []                                   # (t, result)
        t_end = time.monotonic() + 90.0
        armed_t = None
        while time.monotonic() < t_end and armed_t is None:
            t = time.monotonic()
            origin_known = bool(api.msgs(("GPS_GLOBAL_ORIGIN",)))
            if not origin_known:
                res, _ = cmd(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, timeout=0.5)
                time.sleep(0.3)
                req.append((t, res, bool(api.msgs(("GPS_GLOBAL_ORIGIN",), since=t))))
            if t - t_c > 4.0:
                res, _ = cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0, timeout=0.5)
                arm.append((t, res))
                if res == M.MAV_RESULT_ACCEPTED:
                    armed_t = t
                    break
            time.sleep(max(0.0, 1.0 - (time.monotonic() - t)))
        if armed_t is None:
            raise AssertionError("ArduCopter: GUIDED arming never accepted within 90 s")
        clock.feed(api)
        sync(api, clock)
        origin = api.msgs(("GPS_GLOBAL_ORIGIN",))
        home_msgs = api.msgs(("HOME_POSITION",))
        refusal = [s for _, s, _ in joined_texts(api, t_c) if s.startswith("Arm: ")]
        before = [r for r in req if not origin or r[0] < origin[0][0] - 0.5]
        out["boot"] = {
            "origin_s": clock.boot(origin[0][0]) if origin else None,
            "home_with_origin": bool(home_msgs) and bool(origin) and abs(home_msgs[0][0] - origin[0][0]) < 0.5,
            "home_q_nan": bool(home_msgs) and all(math.isnan(q) for q in home_msgs[0][1].q),
            "request_origin_before_results": sorted({r[1] for r in before}),
            "request_origin_before_answered": any(r[2] for r in before),
            "first_lpn_s": clock.boot(first_t(api, ("LOCAL_POSITION_NED",))),
            "guided_arm_refusal": refusal[-1] if refusal else None,
            "guided_arm_accepted_s": clock.boot(armed_t),
            "guided_arm_refused_last_s": clock.boot(max([t for t, r in arm if r != M.MAV_RESULT_ACCEPTED], default=None))
            if any(r != M.MAV_RESULT_ACCEPTED for _, r in arm) else None,
        }
        # ---------------------------------------------------------------- takeoff to 5 m
        p0 = api.last("LOCAL_POSITION_NED")[1]
        z0 = p0.z
        t_k = time.monotonic()
        res, _ = cmd(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0)
        in_air = api.wait(lambda m: m.landed_state == M.MAV_LANDED_STATE_IN_AIR, 25.0, ("EXTENDED_SYS_STATE",), since=t_k)
        time.sleep(2.0)
        t, p, v = series(api, t_k)
        alt = -(p[:, 2] - z0)
        tko = state_time(api, M.MAV_LANDED_STATE_TAKEOFF, t_k)
        out["takeoff_5m"] = {"result": res, "landed_takeoff_s": r3(tko - t_k) if tko else None,
                             "liftoff_s": r3(crossing(t, alt, 0.2)), "t90_s": r3(crossing(t, alt, 4.5)),
                             "in_air_s": r3(in_air[0] - t_k) if in_air else None, "climb_max_m_s": r3((-v[:, 2]).max()),
                             "landed_states": landed_states(api, t_k - 0.3)}
        # ---------------------------------------------------------------- hover without a target: noise
        t_h = time.monotonic()
        time.sleep(4.0)
        t, p, v = series(api, t_h)
        out["hover_std_m"] = [r3(x) for x in p.std(axis=0)]
        # ---------------------------------------------------------------- velocity steps
        steps = []
        for sign in (1.0,):
            t_s = time.monotonic()
            sps.set(lambda tt, s=sign: (VEL_MASK, (0, 0, 0), (s if tt < 4.0 else 0.0, 0, 0), (0, 0, 0)))
            time.sleep(6.0)
            steps.append(step_series(api, t_s, sign))
        tt = np.linspace(0.0, 4.0, 401)
        vx = np.mean([np.interp(tt, a, b) for a, b in steps], axis=0)
        out["velocity_step"] = {"t10_s": r3(crossing(tt, vx, 0.1)), "t50_s": r3(crossing(tt, vx, 0.5)),
                                "t90_s": r3(crossing(tt, vx, 0.9)), "v_3_to_4_s": r3(vx[(tt >= 3) & (tt <= 4)].mean())}
        # ---------------------------------------------------------------- acceleration pulse: keeps its velocity
        t_p = time.monotonic()
        sps.set(lambda tt: (ACC_MASK, (0, 0, 0), (0, 0, 0), (1.0 if tt < 1.0 else 0.0, 0, 0)) if tt < 4.0 else None)
        time.sleep(9.5)
        t_last = sps.last_sent
        t, p, v = series(api, t_p)
        stop = np.flatnonzero((t > t_last - t_p) & (np.abs(v[:, 0]) < 0.1))
        out["accel_pulse"] = {"v_at_1s_m_s": r3(np.interp(1.0, t, v[:, 0])),
                              "v_2_to_4_s_m_s": r3(v[(t > 2.0) & (t < 4.0), 0].mean()),
                              "stopped_after_last_s": r3(t[stop[0]] - (t_last - t_p)) if len(stop) else None}
        # ---------------------------------------------------------------- the bridge's measured loop
        here = api.last("LOCAL_POSITION_NED")[1]
        sps.set(hold((here.x, here.y, here.z)))
        time.sleep(2.0)
        out["loops"] = fly_loops(api, sps, ARDUCOPTER_SITL, ("measured", "measured_velocity"))
        # ---------------------------------------------------------------- NaN in a velocity: taken as 0
        here = api.last("LOCAL_POSITION_NED")[1]
        sps.set(hold((here.x, here.y, here.z)))
        time.sleep(2.0)
        t_n = time.monotonic()
        sps.set(lambda tt: (VEL_MASK, (0, 0, 0), (NAN, 0.0, 0.0), (0, 0, 0)) if tt < 2.0 else None)
        time.sleep(3.0)
        t, p, v = series(api, t_n)
        out["nan_velocity"] = {"alive": api.wait(lambda m: True, 2.0, ("HEARTBEAT",)) is not None,
                               "moved_m": r3(np.linalg.norm(p[-1] - p[0])) if len(p) else None}
        # ---------------------------------------------------------------- a NaN position aborts it
        t_x = time.monotonic()
        sps.set(lambda tt: (POS_MASK, (NAN, 0.0, -3.0), (0, 0, 0), (0, 0, 0)) if tt < 2.0 else None)
        time.sleep(3.0)
        after = api.msgs(("HEARTBEAT",), since=t_x + 0.5)
        out["nan_position"] = {"silent_after": len(after) == 0}
        out["setpoint_gap_max_s"] = r3(sps.gap_max)
        return out
    finally:
        hb.stop = True
        sps.stop = True


# ==================================================================================== comparison
def get(d: dict, path: str):
    for k in path.split("."):
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


#: (figure, kind, tolerance, why). kind: "abs" |persona - real| <= tol; "rel" ratio within [1/tol, tol];
#: "eq" equal; "le" |persona| <= tol (a bound, not a comparison; each element of a list); "range" tol = (lo, hi) for the persona.
PX4_CHECKS = [
    ("boot.first_lpn_s", "abs", 0.35, "streams start ~0.9 s before the first heartbeat"),
    ("boot.first_heartbeat_s", "abs", 0.5, "first vehicle HEARTBEAT ~1.2 s of boot clock (1.42 s after start); "
     "real 1.17-1.23 s on a quiet machine, 1.60 s next to CI's other worker"),
    ("boot.origin_unrequested_count", "eq", None, "GPS_GLOBAL_ORIGIN once, unrequested"),
    ("boot.origin_unrequested_s", "abs", 0.5, "... with the first heartbeat (so the same spread)"),
    ("boot.request_origin_accepted_first_s", "abs", 0.5, "REQUEST_MESSAGE(origin) DENIED until the origin exists"),
    ("boot.first_home_s", "abs", 0.5, "HOME_POSITION from ~2.2 s"),
    ("boot.first_global_position_s", "abs", 0.6, "GLOBAL_POSITION_INT from ~2.8 s"),
    ("boot.first_statustext_s", "abs", 0.5, "STATUSTEXT held back until ~2.5 s"),
    ("boot.arm_accepted_first_s", "abs", 0.7, "arming accepted from ~4.3 s (0.25 s attempts)"),
    ("arm_refusal.text", "eq", None, "the exact refusal, tab included"),
    ("arm_refusal.chunks", "eq", None, "two MAVLink 2 chunks ..."),
    ("arm_refusal.chunk_ids_equal", "eq", None, "... sharing one id"),
    ("statustext_tab_fraction", "abs", 0.25, "nearly every PX4 text ends in a tab"),
    ("rates_api_hz.HEARTBEAT", "abs", 0.3, "1 Hz"),
    ("rates_api_hz.LOCAL_POSITION_NED", "rel", 1.2, "~30 Hz on the API link"),
    ("rates_api_hz.ATTITUDE", "rel", 1.3, "~99 Hz"),
    ("rates_api_hz.GLOBAL_POSITION_INT", "rel", 1.3, "~49 Hz"),
    ("rates_api_hz.EXTENDED_SYS_STATE", "rel", 1.4, "~5 Hz"),
    ("rates_api_hz.SYS_STATUS", "rel", 1.4, "~5 Hz"),
    ("rates_api_hz.GPS_RAW_INT", "rel", 1.4, "~8 Hz"),
    ("rates_api_hz.POSITION_TARGET_LOCAL_NED", "rel", 1.4, "~10 Hz"),
    ("rates_api_hz.TIMESYNC", "rel", 1.5, "~10 Hz"),
    ("heartbeat_interval_result", "eq", None, "the HEARTBEAT rate cannot be set: MAV_RESULT_FAILED"),
    ("lpn_50hz.result", "eq", None, "SET_MESSAGE_INTERVAL accepted"),
    ("lpn_50hz.hz", "rel", 1.15, "and LOCAL_POSITION_NED at ~49 Hz"),
    ("forwards_gcs_heartbeat", "eq", None, "our API-link heartbeat comes back on the GCS link"),
    ("ack_on_other_link", "eq", None, "ACKs only where their addressee was heard (our GCS link is compid 191)"),
    ("set_mode_acks", "eq", None, "DO_SET_MODE is ACKed twice"),
    ("takeoff_5m.detected_s", "abs", 0.4, "'Takeoff detected' ~1.9 s after arming"),
    ("takeoff_5m.landed_takeoff_s", "abs", 0.4, "landed_state TAKEOFF then, still on the ground"),
    ("takeoff_5m.t10_s", "abs", 1.2, "10 % of the climb (spool-up, PX4's ramp; SITL: 4.5 s here, 5.8 s of 10 m in the lab)"),
    ("takeoff_5m.t90_s", "abs", 1.2, "90 % of the climb"),
    ("takeoff_5m.loiter_s", "abs", 1.5, "AUTO.LOITER within NAV_MC_ALT_RAD (heartbeat: 1 s resolution)"),
    ("takeoff_5m.climb_max_m_s", "abs", 0.25, "MPC_TKO_SPEED 1.5 m/s"),
    ("takeoff_5m.landed_states", "eq", None, "ON_GROUND -> TAKEOFF -> IN_AIR"),
    ("hold.err_mean_m", "range", (0.15, 0.9), "position hold against the estimate: real 0.35-0.57 m mean (random)"),
    ("hold.err_max_m", "range", (0.3, 2.0), "... max 1.1-1.3 m"),
    ("offboard_after_pause.pause_650ms.result", "eq", None, "OFFBOARD accepted 0.65 s after the last setpoint "
     "(offboardCheck.cpp: younger than COM_OF_LOSS_T, 1 s; the persona refused it past 0.5 s until 2026-12-25)"),
    ("offboard_after_pause.pause_650ms.offboard_after", "eq", None, "... and flown"),
    ("offboard_after_pause.pause_1500ms.results", "eq", None, "1.5 s after it: what PX4 answers"),
    ("offboard_after_pause.pause_1500ms.offboard_after", "eq", None, "... and whether it flies OFFBOARD then"),
    ("offboard_after_pause.back_result", "eq", None, "... and accepted again once the stream is back"),
    ("velocity_step.t10_s", "abs", 0.2, "10 % of the reported velocity's own rise: dead time ~0.2-0.3 s"),
    ("velocity_step.t50_s", "abs", 0.25, "50 % of it"),
    ("velocity_step.v_3_to_4_s", "abs", 0.2, "only ~0.8-0.9 of the 1 m/s step reported after 3-4 s (the integrator "
     "against the drag)"),
    ("accel_pulse.response_1s_m_s", "abs", 0.15, "1 m/s^2 for 1 s against 1/s of drag, the vehicle's own drift "
     "differenced out (+ - - + pulses): at the pulse's end real 0.48 m/s (pairs 0.50 / 0.46), the 0.3 s of "
     "lag (1/MC_PITCH_P, SIH_T_TAU, 0.1 s of rate loop and pipeline) taken; the persona's spread over seeds "
     "0.05 m/s (mean 0.50), 3 x that against the recording, ~2 x against a live run with its own"),
    ("accel_pulse.response_2s_m_s", "abs", 0.2, "... 1 s after it, what the 1/s drag left: real 0.29 m/s, the "
     "persona 0.33 (spread 0.07: the wander over 2 s)"),
    ("accel_pulse.v_at_5s_m_s", "range", (-0.6, 0.6), "4 s after the pulse the 1/s drag has taken its velocity "
     "(e^-4): what is left is the estimate's wander (real -0.41, -0.27); a vehicle without the drag keeps ~0.6-1"),
    ("non_finite.one_field_invalid_texts", "eq", None, "one non-finite field: accepted silently"),
    ("non_finite.one_field_mode", "eq", None, "... still OFFBOARD"),
    ("non_finite.all_nan_failsafe_s", "abs", 0.35, "all positions NaN: rejected, failsafe ~1.1 s after the last valid"),
    ("non_finite.all_nan_mode", "eq", None, "... AUTO.RTL"),
    ("loops.reference.err_mean_m", "rel", 2.5, "the reference loop (pva, lead 0.3 s): PX4's own position loop "
     "with its estimator's wander, which changes from boot to boot (real 0.23 m in the recording, 0.44 m on "
     "2026-12-22 with a 0.35-m hold), hence x2.5; the persona's 0.19 m; a wander twice as large (0.42 m) made "
     "the 13-vehicle demo miss its 1 m tolerance"),
    ("loops.measured.err_mean_m", "rel", 2.5, "the measured loop (acceleration + drag cancelled) strays by "
     "k1^-1 times the thrust direction's constant error: real 5.8-6.9 m in four runs, 1.9 m in a fifth "
     "(random per boot), and 6.4-7.9 m in six live runs on 2026-12-25 (7.2 m failed x2 against the "
     "persona's 3.55 m in CI), hence x2.5 around the persona's 3.6 m"),
    ("loops.measured_worse_than_reference", "eq", None, "the ordering the bridge's choice of loop on PX4 rests on"),
    ("non_finite.all_nan_invalid_per_s", "range", (5.0, 25.0), "'SET_POSITION_TARGET_LOCAL_NED invalid' per setpoint"),
]

ARDUPILOT_CHECKS = [
    ("early_mode.reverted_at_s", "abs", 0.5, "a mode set before 'ArduPilot Ready' (~2.3 s) reverts to STABILIZE"),
    ("unrequested_types", "eq", None, "nothing unrequested but HEARTBEAT, TIMESYNC, STATUSTEXT, PARAM_VALUE"),
    ("interval_results", "eq", None, "SET_MESSAGE_INTERVAL accepted before the EKF is ready"),
    ("boot.origin_s", "abs", 1.0, "EKF origin at ~19.9 s"),
    ("boot.home_with_origin", "eq", None, "HOME_POSITION sent with it, once"),
    ("boot.home_q_nan", "eq", None, "... with q = NaN x 4"),
    ("boot.request_origin_before_results", "eq", None, "REQUEST_MESSAGE(origin) before it: ACK 0 ..."),
    ("boot.request_origin_before_answered", "eq", None, "... and nothing sent"),
    ("boot.first_lpn_s", "abs", 1.2, "LOCAL_POSITION_NED only once the EKF uses GPS (~41.3 s)"),
    ("boot.guided_arm_refusal", "eq", None, "'Arm: Need Position Estimate' in GUIDED before that"),
    ("boot.guided_arm_accepted_s", "abs", 1.6, "GUIDED arming from ~41.3 s (attempts every 1 s)"),
    ("takeoff_5m.landed_takeoff_s", "abs", 0.35, "2.8 s on the ground after NAV_TAKEOFF"),
    ("takeoff_5m.liftoff_s", "abs", 0.5, "lift-off ~4 s"),
    ("takeoff_5m.t90_s", "abs", 0.8, "climb to WPNAV_SPEED_UP"),
    ("takeoff_5m.in_air_s", "abs", 1.0, "IN_AIR once settled"),
    ("takeoff_5m.climb_max_m_s", "abs", 0.4, "up to 2.5 m/s (5 m: less)"),
    ("takeoff_5m.landed_states", "eq", None, "ON_GROUND -> TAKEOFF -> IN_AIR"),
    ("hover_std_m", "le", 0.03, "hover nearly noise free (5 mm)"),
    ("velocity_step.t10_s", "abs", 0.12, "FOPDT tau 0.25 s ..."),
    ("velocity_step.t50_s", "abs", 0.15, "... T 0.45 s"),
    ("velocity_step.t90_s", "abs", 0.4, "S-curve: jerk and acceleration limited; real 1.27 s (recording) and "
     "1.35 s (a live run under CI's two workers), the persona 1.05 s: fast by 0.2-0.3 s, not yet re-fitted"),
    ("velocity_step.v_3_to_4_s", "abs", 0.08, "steady state ~1.0"),
    ("accel_pulse.v_at_1s_m_s", "abs", 0.15, "0.83-0.89 after the 1 s pulse"),
    ("accel_pulse.v_2_to_4_s_m_s", "abs", 0.15, "acceleration 0 keeps the velocity (~1 m/s)"),
    ("accel_pulse.stopped_after_last_s", "abs", 0.7, "until GUID_TIMEOUT stops it: ~4.2 s after the last target"),
    ("loops.measured.err_mean_m", "abs", 0.1, "the measured loop with acceleration targets (GUIDED integrates "
     "them): pushed off by k2/k1 = 10 s times the constant ~0.026 m/s offset of the reported velocity "
     "(real 0.162 m in both runs, the persona 0.15-0.20; without the offset 0.03); the bridge's stiffer "
     "gains reached 0.07 m on ArduCopter SITL"),
    ("loops.measured_velocity.err_mean_m", "abs", 0.25, "... with velocity targets (v + u / PSC_VELXY_P): real "
     "0.53-0.54 m (the bridge: 0.33 m); within half of it"),
    ("loops.measured.vel_bias_m_s", "le", 0.05, "the reported velocity's offset from the position's "
     "derivative, per axis (real -0.018 / +0.020 m/s): no wander of PX4's size (0.3 m/s)"),
    ("nan_velocity.alive", "eq", None, "NaN in a velocity: survives ..."),
    ("nan_velocity.moved_m", "le", 0.3, "... and holds"),
    ("nan_position.silent_after", "eq", None, "a NaN position kills it: silent from then on ..."),
    ("nan_position.died_loudly", "eq", None, "... saying so (SITL's log: 'Floating point exception'; the fleet: stderr)"),
]


#: s: a longer pause in the probe's own 20 Hz setpoint stream means the probe (not the vehicle) was
#: starved of CPU; PX4 leaves OFFBOARD after COM_OF_LOSS_T (1 s), so the run says nothing then
PROBE_GAP_MAX_S = 0.5


def compare(persona: dict, real: dict, checks, what: str) -> List[str]:
    """The checks that fail, one line each (persona value vs real value); first, whether both runs
    of the probe were sound (:data:`PROBE_GAP_MAX_S`)."""
    bad = [f"{what}: the probe's setpoint stream paused {run.get('setpoint_gap_max_s')} s on the {name} "
           f"(> {PROBE_GAP_MAX_S} s: this machine was too busy for the probe; nothing else is compared)"
           for name, run in (("persona", persona), ("real SITL", real))
           if (run.get("setpoint_gap_max_s") or 0.0) > PROBE_GAP_MAX_S]
    if bad:
        return bad
    for path, kind, tol, why in checks:
        a, b = get(persona, path), get(real, path)
        if kind == "le":
            vals = a if isinstance(a, list) else [a]
            ok = a is not None and all(x is not None and abs(x) <= tol for x in vals)
        elif kind == "range":
            ok = a is not None and tol[0] <= a <= tol[1]
        elif b is None:
            continue                 # not observed on the real one (e.g. connected too late): nothing to hold it to
        elif kind == "eq":
            ok = a == b
        elif a is None:
            ok = False
        elif kind == "abs":
            ok = abs(a - b) <= tol
        else:  # rel
            ok = b > 0 and a > 0 and 1.0 / tol <= a / b <= tol
        if not ok:
            bad.append(f"{what}: {path} = {a!r}, real {b!r} ({kind} {tol}): {why}")
    return bad


# ==================================================================================== running it
@contextlib.contextmanager
def persona_process(autopilot: str, api_port: int, gcs_port: Optional[int]):
    """``tvgf fleet`` with one vehicle of the persona, its own timing, sending its API link to
    ``api_port`` (and its GCS link to ``gcs_port``) on 127.0.0.1."""
    cmd = [sys.executable, "-m", "gcs.cli", "fleet", "--count", "1", "--autopilot", autopilot, "--quiet",
           "--api-port-base", str(api_port), "--listen-port-base", "0", "--stats"]
    cmd += ["--gcs-link", "--gcs-port", str(gcs_port), "--gcs-listen-base", "0"] if gcs_port else ["--no-gcs-link"]
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.Popen(cmd, cwd=str(ROOT), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    try:
        yield p
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        p.stdout_text, p.stderr_text = p.communicate(timeout=10)


@contextlib.contextmanager
def no_gc_pauses():
    """The probe without the cyclic garbage collector's pauses: the heap so far frozen (never walked
    again), the collector off while the probe streams, on again after. A probe keeps every message
    it receives (tens of thousands from PX4), and a full collection over them and the test
    session's objects pauses every thread of the process; in CI the probe's 20-Hz stream paused
    0.59 s and 0.91 s at niceness -5 beside compute-only tests at +10 (2026-12-25), which CPU
    priority does not explain. The flight processes do the same (gcs.bridge.realtime.freeze_heap)."""
    import gc
    was = gc.isenabled()
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()
        gc.unfreeze()


def run_persona(autopilot: str) -> dict:
    with no_gc_pauses():
        return _run_persona(autopilot)


def _run_persona(autopilot: str) -> dict:
    api = Mav.udp(0)
    gcs = Mav.udp(0, GCS_LINK_COMPID) if autopilot == "px4" else None
    try:
        with persona_process(autopilot, api.port, gcs.port if gcs else None) as proc:
            started = time.monotonic()
            out = probe_px4(api, gcs, started) if autopilot == "px4" else probe_ardupilot(api, started)
        out["fleet_stderr_tail"] = proc.stderr_text.strip().splitlines()[-3:]
        if autopilot == "ardupilot":
            out["nan_position"]["died_loudly"] = "ABORTED" in proc.stderr_text
        return out
    finally:
        api.close()
        if gcs:
            gcs.close()


def run_sitl(autopilot: str, run_dir: Path) -> dict:
    with no_gc_pauses():
        return _run_sitl(autopilot, run_dir)


def _run_sitl(autopilot: str, run_dir: Path) -> dict:
    import sitl as S
    if autopilot == "px4":
        # S.px4_sitl, with our GCS-link socket bound once this process holds the PX4 lock (before it,
        # 14550 may carry another SITL's traffic, sysid 1 too) and before the instance starts
        src = S.locate("px4")
        homes = S._homes(1, None)
        with S.exclusive("px4", 1):
            gcs = Mav.udp(14550, GCS_LINK_COMPID)
            try:
                started = time.monotonic()
                if src.script is not None:
                    cm = S._via_script("px4", src.script, homes, (), Path(run_dir), 90.0)
                else:
                    cm = S._via_launcher("px4", src.build, homes, (), Path(run_dir), 90.0)
                with cm:
                    api = Mav.udp(14540)
                    try:
                        return probe_px4(api, gcs, started)
                    finally:
                        api.close()
            finally:
                gcs.close()
    with S.ardupilot_sitl(1, run_dir=run_dir) as r:
        started = time.monotonic()
        api = Mav.tcp_connect(int(r.instances[0].url.rsplit(":", 1)[1]))
        try:
            out = probe_ardupilot(api, started)
        finally:
            api.close()
        time.sleep(1.0)
        log = Path(r.instances[0].log)
        out["nan_position"]["died_loudly"] = log.exists() and "Floating point exception" in log.read_text(errors="replace")
        return out


def fixture(autopilot: str) -> dict:
    path = FIXTURES / f"{autopilot}_sitl_probe.json"
    assert path.exists(), f"{path} missing: record it with tools/record_persona_fixtures.sh (needs the real SITL)"
    return json.loads(path.read_text())


def recording() -> bool:
    return os.environ.get(RECORD_ENV, "").strip().lower() in ("1", "true", "yes")


def runs(autopilot: str, run_dir: Path, want_real: bool = True) -> dict:
    """The probe on the persona (in a process of its own) and, when tests/sitl.py finds the real SITL,
    on it too, at the same time (each is mostly waiting; ArduCopter's EKF alone takes ~40 s): {"persona": figures,
    "real": figures or None, "real_error": the exception that stopped the real run or None}. With
    TVGF_RECORD_PERSONA_FIXTURES=1 a real run rewrites tests/fixtures/<autopilot>_sitl_probe.json."""
    import multiprocessing
    import sitl as S
    from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
    real_error: Optional[BaseException] = None
    have_real = want_real
    try:
        if want_real:
            S.locate(autopilot)
    except (pytest.skip.Exception, pytest.fail.Exception) as exc:
        have_real, real_error = False, exc
    # the persona's probe in a process of its own: two probes' reader threads in one interpreter
    # starve each other's 20 Hz setpoints on a busy machine
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as procs, \
            ThreadPoolExecutor(1) as threads:
        fp = procs.submit(run_persona, autopilot)
        fr = threads.submit(run_sitl, autopilot, run_dir) if have_real else None
        persona = fp.result()
        real = None
        if fr is not None:
            try:
                real = fr.result()
            except BaseException as exc:           # re-raised by the live test, not by the fixture test
                real_error = exc
    if real is not None and recording():
        FIXTURES.mkdir(exist_ok=True)
        rec = {**real, "_recorded": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
               "_how": "tools/record_persona_fixtures.sh (TVGF_RECORD_PERSONA_FIXTURES=1, tests -m sitl)"}
        (FIXTURES / f"{autopilot}_sitl_probe.json").write_text(json.dumps(rec, indent=1, sort_keys=True) + "\n")
    return {"persona": persona, "real": real, "real_error": real_error}


def _live_selected(request, autopilot: str) -> bool:
    """Is this autopilot's live test among the tests of this session (e.g. not deselected by -m)?"""
    name = f"test_{autopilot}_persona_matches_live_"
    return any(item.name.startswith(name) for item in request.session.items)


@pytest.fixture(scope="module")
def px4_runs(request, tmp_path_factory) -> dict:
    return runs("px4", tmp_path_factory.mktemp("px4-sitl"), _live_selected(request, "px4"))


@pytest.fixture(scope="module")
def ardupilot_runs(request, tmp_path_factory) -> dict:
    return runs("ardupilot", tmp_path_factory.mktemp("ardupilot-sitl"), _live_selected(request, "ardupilot"))


def _report(name: str, result: dict) -> None:
    print(f"\n{name}: " + json.dumps(result, sort_keys=True))


@pytest.mark.e2e
def test_px4_persona_matches_the_recorded_px4_sitl(px4_runs):
    _report("px4 persona", px4_runs["persona"])
    bad = compare(px4_runs["persona"], fixture("px4"), PX4_CHECKS, "PX4 persona vs recorded SITL")
    assert not bad, "\n".join(bad)


@pytest.mark.e2e
def test_ardupilot_persona_matches_the_recorded_arducopter_sitl(ardupilot_runs):
    _report("ardupilot persona", ardupilot_runs["persona"])
    bad = compare(ardupilot_runs["persona"], fixture("ardupilot"), ARDUPILOT_CHECKS,
                  "ArduCopter persona vs recorded SITL")
    assert not bad, "\n".join(bad)


def _live(autopilot: str, got: dict, checks, run_dir: Path) -> None:
    """The persona against the live SITL; once more (both probes again) when the first comparison
    fails: the machine too busy for the probe's setpoint stream (:data:`PROBE_GAP_MAX_S`: nothing
    was compared), or one of real SITL's run-to-run figures (its boot under load, its hold's
    wander) outside a check. Both runs are printed; the second must pass."""
    for attempt in (1, 2):
        if got["real"] is None:
            if got["real_error"] is not None:
                raise got["real_error"]          # tests/sitl.py's skip (outside CI) or failure
            pytest.fail("no real run")
        _report(f"{autopilot} persona", got["persona"])
        _report(f"{autopilot} real SITL", got["real"])
        bad = compare(got["persona"], got["real"], checks, f"{autopilot} persona vs live SITL")
        if attempt == 1 and bad:
            print(f"\n{autopilot}: first comparison failed ({'; '.join(bad)}); probing both again")
            (run_dir / "again").mkdir(parents=True, exist_ok=True)
            got = runs(autopilot, run_dir / "again")
            continue
        break
    assert not bad, "\n".join(bad)


@pytest.mark.e2e
@pytest.mark.sitl
def test_px4_persona_matches_live_px4_sitl(px4_runs, tmp_path):
    _live("px4", px4_runs, PX4_CHECKS, tmp_path)


@pytest.mark.e2e
@pytest.mark.sitl
def test_ardupilot_persona_matches_live_arducopter_sitl(ardupilot_runs, tmp_path):
    _live("ardupilot", ardupilot_runs, ARDUPILOT_CHECKS, tmp_path)
