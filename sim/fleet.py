"""A fleet of simulated PX4 (or ArduCopter) multicopters in one process and one event loop.

Each vehicle speaks as one MAVLink persona (``FleetOptions.autopilot`` / ``VehicleSpec.autopilot``,
``--autopilot``): ``px4`` (:class:`sim.vehicle.Vehicle`) or ``ardupilot``
(:class:`sim.ardupilot.ArduCopterVehicle`); both share the links and the dynamics below.

One ``selectors`` loop (no thread per vehicle) serves every UDP socket, steps
the vectorised physics (:mod:`sim.dynamics`) at a fixed rate, runs each
vehicle's commander at ``commander_rate`` and sends telemetry streams from a
time-ordered heap.  Ports follow PX4 SITL multi-vehicle conventions:

============  ===========================  =========================
link          vehicle sends to             vehicle listens on
============  ===========================  =========================
API           127.0.0.1:(api_port_base+i)  127.0.0.1:(listen_port_base+i)
GCS (option)  127.0.0.1:gcs_port (14550)   127.0.0.1:(gcs_listen_base+i)
============  ===========================  =========================

With ``shared_link`` all vehicles use ONE socket per link (listen_port_base,
sending to api_port_base), distinct sysids, incoming messages routed by
``target_system`` (0 = all), like a radio network.

Python API::

    from sim.fleet import Fleet, FleetOptions, grid_specs
    fleet = Fleet(grid_specs(3), FleetOptions(api_port_base=24540, ...))
    fleet.run(duration=10.0)        # or fleet.run() until fleet.stop()

CLI: ``python -m sim.fleet --count 3`` (see :func:`add_arguments`).
"""

from __future__ import annotations

import argparse
import heapq
import itertools
import json
import math
import random
import selectors
import signal
import sys
import time
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
import pymap3d

from pymavlink.dialects.v20 import common as M

from . import fastpath
from .dynamics import MODELS, FleetDynamics
from .errors import FleetInputError
from .faults import FaultSpec, load_fault_file
from .link import Endpoint, FaultGate, VehicleLink, make_encoder
from .ardupilot import ArduCopterVehicle
from .vehicle import Vehicle, default_streams

#: MAVLink personas: --autopilot NAME -> vehicle class
PERSONAS = {"px4": Vehicle, "ardupilot": ArduCopterVehicle}
AUTOPILOTS = tuple(PERSONAS)

DEFAULT_ORIGIN = (47.397742, 8.545594, 488.0)  # PX4 default SITL home (lat deg, lon deg, alt m AMSL)
GRID_SPACING = 5.0  # m between vehicles in the default placement
GOLDEN = 0.6180339887498949  # fractional phase step between message ids' schedules
INPUT_BUDGET_S = 0.008  # s of message handling per loop iteration before physics/telemetry run
HEARTBEAT_ID = M.MAVLINK_MSG_ID_HEARTBEAT
LPN_ID = M.MAVLINK_MSG_ID_LOCAL_POSITION_NED
PX4_SITL_API_PORT = 14540
PX4_SITL_LISTEN_PORT = 14580
PX4_SITL_GCS_PORT = 14550
PX4_SITL_GCS_LISTEN_PORT = 18570


@dataclass
class VehicleSpec:
    """Where one vehicle starts.

    name, sysid; home = (lat_deg, lon_deg, alt_m AMSL) of its start point on
    the ground (= its local NED origin); start_ned = (3,) start point in
    metres NED relative to the mission/fleet origin (for display only)."""

    name: str
    sysid: int
    home: Tuple[float, float, float]
    start_ned: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    params: Dict[str, float] = field(default_factory=dict)
    autopilot: Optional[str] = None  # persona of this vehicle (None: FleetOptions.autopilot)


@dataclass
class FleetOptions:
    """Fleet configuration.  Rates in Hz, times in s, ports are UDP ports on 127.0.0.1."""

    api_port_base: int = PX4_SITL_API_PORT
    listen_port_base: int = PX4_SITL_LISTEN_PORT
    gcs_link: bool = True
    gcs_port: int = PX4_SITL_GCS_PORT
    gcs_listen_base: int = PX4_SITL_GCS_LISTEN_PORT
    shared_link: bool = False
    position_rate: float = 30.0
    model: str = "px4"
    wind: Optional[Tuple[float, float, float]] = None  # m/s NED
    gust: float = 0.0  # m/s std
    noise: float = 0.0  # m std, white noise on reported positions
    gps_offset: float = 0.0  # m std of a constant horizontal GNSS bias per vehicle (home and global positions)
    signing_key: Optional[bytes] = None
    boot_delay: float = 1.5
    arm_delay: float = 3.0
    reboot_duration: float = 3.0
    physics_rate: float = 100.0
    commander_rate: float = 20.0
    seed: int = 0
    faults: Optional[List[FaultSpec]] = None  # one per vehicle
    default_fault: FaultSpec = field(default_factory=FaultSpec)
    autopilot: str = "px4"  # MAVLink persona of every vehicle (see PERSONAS; VehicleSpec.autopilot overrides)
    params: Dict[str, float] = field(default_factory=dict)  # parameter overrides for every vehicle


def grid_specs(count: int, base_sysid: int = 1,
               origin: Tuple[float, float, float] = DEFAULT_ORIGIN,
               spacing: float = GRID_SPACING) -> List[VehicleSpec]:
    """``count`` vehicles on a square grid ``spacing`` m apart, centred on ``origin``."""
    cols = max(1, math.ceil(math.sqrt(count)))
    rows = max(1, math.ceil(count / cols))
    specs = []
    for k in range(count):
        n = (k // cols - (rows - 1) / 2.0) * spacing
        e = (k % cols - (cols - 1) / 2.0) * spacing
        lat, lon, alt = pymap3d.ned2geodetic(n, e, 0.0, *origin)
        specs.append(VehicleSpec(f"uav{base_sysid + k}", base_sysid + k,
                                 (float(lat), float(lon), float(alt)), (n, e, 0.0)))
    return specs


def mission_specs(path: str) -> List[VehicleSpec]:
    """Vehicles where the mission's initial states put them (gcs.mission)."""
    try:
        from gcs.mission import load_mission  # lazy: sim works without gcs.mission
    except ImportError as exc:
        raise FleetInputError(f"{path}: cannot load missions: gcs.mission unavailable ({exc})") from None
    try:
        mission = load_mission(path)
    except FleetInputError:
        raise
    except OSError as exc:
        raise FleetInputError(f"{path}: cannot read mission: {exc.strerror or exc}") from None
    except Exception as exc:  # the mission loader's own validation errors (one line, names file+field)
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise FleetInputError(text if text.startswith(str(path)) else f"{path}: invalid mission: {text}") from None
    return specs_from_mission(mission, path)


def specs_from_mission(mission, where: str = "mission") -> List[VehicleSpec]:
    """Build specs from an object with ``origin`` (lat, lon, alt) and
    ``vehicle_placements()`` -> objects with ``name``, ``sysid``, ``ned`` (3,)."""
    try:
        lat0, lon0, alt0 = (float(x) for x in mission.origin)
    except Exception:
        raise FleetInputError(f"{where}: origin: expected (lat_deg, lon_deg, alt_m)") from None
    specs = []
    seen = set()
    for k, pl in enumerate(mission.vehicle_placements()):
        ned = np.asarray(pl.ned, dtype=float).reshape(3)
        sysid = int(pl.sysid)
        if not 1 <= sysid <= 255 or sysid in seen:
            raise FleetInputError(f"{where}: vehicle {pl.name!r}: sysid {sysid} invalid or duplicate (expected unique 1..255)")
        seen.add(sysid)
        lat, lon, alt = pymap3d.ned2geodetic(ned[0], ned[1], 0.0, lat0, lon0, alt0)  # home on the ground
        specs.append(VehicleSpec(str(pl.name), sysid, (float(lat), float(lon), float(alt)),
                                 (float(ned[0]), float(ned[1]), float(ned[2]))))
    if not specs:
        raise FleetInputError(f"{where}: no vehicles in mission")
    return specs


class Fleet:
    """N simulated vehicles, their sockets and physics, on one selectors loop."""

    def __init__(self, specs: Sequence[VehicleSpec], options: Optional[FleetOptions] = None):
        self.opt = opt = options or FleetOptions()
        if opt.model not in MODELS:
            raise FleetInputError(f"model: expected one of {', '.join(MODELS)}, got {opt.model!r}")
        for s in [None, *specs]:
            ap = opt.autopilot if s is None or s.autopilot is None else s.autopilot
            if ap not in PERSONAS:
                where = "autopilot" if s is None else f"vehicle {s.name!r}: autopilot"
                raise FleetInputError(f"{where}: expected one of {', '.join(AUTOPILOTS)}, got {ap!r}")
        n = len(specs)
        if n == 0:
            raise FleetInputError("count: expected at least one vehicle")
        self.specs = list(specs)
        self.rng = np.random.default_rng(opt.seed)
        self.dyn = FleetDynamics(n, opt.model, wind=opt.wind, gust=opt.gust, rng=self.rng)
        self.noise_sigma = opt.noise
        self.reboot_duration = opt.reboot_duration
        self.t0 = time.monotonic()
        self._now = self.t0
        self._delayed: List = []  # heap (due, seq, callback)
        self._streams: List = []  # heap (due, seq, group key (link k, msgid, interval s))
        self._seq = itertools.count()
        self._groups: Dict[Tuple[int, int, float], set] = {}  # group key -> vehicle indices
        self._member: Dict[Tuple[int, int, int], Tuple[int, int, float]] = {}  # (i, k, msgid) -> key
        self._scheduled: set = set()  # group keys with a live heap entry
        self._geo_tick = -1
        self._att_tick = -1
        self.tick = 0
        self._rr = 0  # round-robin start among ready sockets
        self._running = False
        self.sel = selectors.DefaultSelector()
        self.endpoints: List[Endpoint] = []
        self._dirty: set = set()  # endpoints with bytes queued this iteration
        self.errors = 0
        self.rx_msgs = 0  # messages delivered to vehicles
        self.physics_dropped = 0  # physics steps skipped because the loop fell behind
        self.slots_skipped = 0  # telemetry messages not sent because the loop woke too late
        self.stats_requested = False  # set by SIGUSR1 with --stats: print counters once
        # GPS-like offset: each vehicle's GNSS is biased by a constant horizontal
        # error (N, E m).  As on a real vehicle, the bias is in everything global it
        # reports and uses (home set at boot, GPS_GLOBAL_ORIGIN, GLOBAL_POSITION_INT,
        # GPS_RAW_INT, global setpoints) while the local NED position is exact.
        self.true_homes = np.array([s.home for s in specs], dtype=float)
        off = self.rng.normal(0.0, opt.gps_offset, (n, 2)) if opt.gps_offset > 0 else np.zeros((n, 2))
        self.gps_offset_ne = off
        homes = self.true_homes.copy()
        if opt.gps_offset > 0:
            lat, lon, alt = pymap3d.ned2geodetic(off[:, 0], off[:, 1], 0.0, homes[:, 0], homes[:, 1], homes[:, 2])
            homes = np.column_stack([lat, lon, alt])
        self.home_lat, self.home_lon, self.home_alt = homes[:, 0], homes[:, 1], homes[:, 2]
        faults = opt.faults or [opt.default_fault] * n
        pyrng = random.Random(opt.seed)
        self.vehicles: List[Vehicle] = []
        self.by_sysid: Dict[int, Vehicle] = {}
        for i, s in enumerate(specs):
            cls = PERSONAS[s.autopilot or opt.autopilot]
            v = cls(self, i, s.sysid, s.name, tuple(homes[i]), faults[i], opt.boot_delay, opt.arm_delay,
                    opt.position_rate, {**opt.params, **s.params})
            self.vehicles.append(v)
            self.by_sysid[s.sysid] = v
        try:
            self._make_links(pyrng)
        except OSError as exc:
            self.close()
            raise FleetInputError(f"ports: cannot bind UDP port on 127.0.0.1: {exc.strerror or exc} "
                                  "(choose other --listen-port-base/--gcs-listen-base)") from None

    # ------------------------------------------------------------------ links
    def _endpoint(self, bind_port: int, remote_port: int, owner: Optional[Vehicle], link_k: int) -> Endpoint:
        ep = Endpoint(bind_port, remote_port, self.opt.signing_key)
        ep.owner = owner
        ep.link_k = link_k
        ep.dirty = self._dirty
        self.endpoints.append(ep)
        self.sel.register(ep.sock, selectors.EVENT_READ, ep)
        return ep

    def _make_links(self, pyrng: random.Random) -> None:
        opt = self.opt
        key = opt.signing_key
        channels = [("api", opt.listen_port_base, opt.api_port_base, True)]
        if opt.gcs_link:
            channels.append(("gcs", opt.gcs_listen_base, opt.gcs_port, False))
        shared_eps = {}
        if opt.shared_link:
            for k, (name, listen, remote, per_i) in enumerate(channels):
                shared_eps[k] = self._endpoint(listen, remote, None, k)
        for i, v in enumerate(self.vehicles):
            v.in_gates = []
            for k, (name, listen, remote, per_i) in enumerate(channels):
                if opt.shared_link:
                    ep = shared_eps[k]
                else:
                    ep = self._endpoint(listen + i, remote + i if per_i else remote, v, k)
                out_gate = FaultGate(v.faults, self.elapsed, random.Random(pyrng.random()))
                v.in_gates.append(FaultGate(v.faults, self.elapsed, random.Random(pyrng.random())))
                enc = make_encoder(v.sysid, v.compid, key, link_id=k)
                v.links.append(VehicleLink(name, ep, enc, out_gate, self.schedule, self.now))
                v.stream_hz.append(default_streams(opt.position_rate, name == "gcs"))

    # ------------------------------------------------------------------ clock
    def now(self) -> float:
        """Monotonic time (s) of the current loop iteration."""
        return self._now

    def elapsed(self) -> float:
        """Seconds since the fleet started."""
        return self._now - self.t0

    def schedule(self, due: float, callback: Callable[[], None]) -> None:
        heapq.heappush(self._delayed, (due, next(self._seq), callback))

    # ------------------------------------------------------------- geometry
    def geodetic(self, i: int) -> Tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m AMSL) of vehicle i now; vectorised over the
        fleet once per physics tick."""
        if self._geo_tick != self.tick:
            p = self.dyn.pos
            n = p[:, 0]
            e = p[:, 1]
            if self.noise_sigma > 0:
                n = n + self.rng.normal(0.0, self.noise_sigma, n.shape)
                e = e + self.rng.normal(0.0, self.noise_sigma, e.shape)
            lat, lon, alt = pymap3d.ned2geodetic(n, e, p[:, 2], self.home_lat, self.home_lon, self.home_alt)
            self._geo = (np.asarray(lat), np.asarray(lon), np.asarray(alt))
            self._geo_tick = self.tick
        g = self._geo
        return float(g[0][i]), float(g[1][i]), float(g[2][i])

    def ned_of(self, i: int, lat: float, lon: float, alt: float) -> Tuple[float, float, float]:
        """Geodetic (deg, deg, m AMSL) -> vehicle i's local NED (m)."""
        n, e, d = pymap3d.geodetic2ned(lat, lon, alt, self.home_lat[i], self.home_lon[i], self.home_alt[i])
        return float(n), float(e), float(d)

    def attitude(self, i: int) -> Tuple[float, float]:
        if self._att_tick != self.tick:
            self._att = self.dyn.attitude()
            self._att_tick = self.tick
        return float(self._att[0][i]), float(self._att[1][i])

    # ------------------------------------------------------------ streams
    # Telemetry is scheduled per *group*: all vehicles sending message ``msgid``
    # on link ``k`` at the same interval share one heap entry, on a fleet-wide
    # time grid, so a tick emits e.g. every vehicle's LOCAL_POSITION_NED in one
    # batch (positions read from the numpy arrays once, frames packed by
    # sim.fastpath).  SET_MESSAGE_INTERVAL moves one vehicle to another group.
    def start_streams(self, v: Vehicle, now: float) -> None:
        for k, rates in enumerate(v.stream_hz):
            for msgid in rates:
                self.reschedule(v, k, msgid)
        v.emit_to_all(HEARTBEAT_ID)  # first heartbeat right at boot

    def stop_streams(self, v: Vehicle) -> None:
        for k, rates in enumerate(v.stream_hz):
            for msgid in rates:
                self._leave_group(v.i, k, msgid)

    def _leave_group(self, i: int, k: int, msgid: int) -> None:
        key = self._member.pop((i, k, msgid), None)
        if key is not None:
            self._groups[key].discard(i)

    def reschedule(self, v: Vehicle, k: int, msgid: int) -> None:
        """(Re)place vehicle v's stream ``msgid`` on link k per v.stream_hz."""
        self._leave_group(v.i, k, msgid)
        hz = v.stream_hz[k].get(msgid, 0.0)
        if hz <= 0.0:
            return
        interval = round(1.0 / hz, 9)
        key = (k, msgid, interval)
        members = self._groups.setdefault(key, set())
        members.add(v.i)
        self._member[(v.i, k, msgid)] = key
        if key not in self._scheduled:
            self._scheduled.add(key)
            # Each message id gets its own phase on the grid (golden-ratio spread) so the
            # 1 Hz/2 Hz/10 Hz streams of all vehicles do not pile up on the same tick.
            phase = 0.0 if msgid == LPN_ID else ((msgid * GOLDEN) % 1.0) * interval
            t0 = self.t0 + phase
            due = t0 + math.ceil((self._now - t0) / interval + 1e-9) * interval
            heapq.heappush(self._streams, (due, next(self._seq), key))

    def _run_streams(self, now: float) -> None:
        h = self._streams
        while h and h[0][0] <= now:
            due, _, key = heapq.heappop(h)
            members = self._groups.get(key)
            if not members:
                self._scheduled.discard(key)
                continue
            k, msgid, interval = key
            try:
                if msgid == LPN_ID:
                    self._emit_local_positions(k, members)
                else:
                    vehicles = self.vehicles
                    for i in tuple(members):
                        vehicles[i].emit(k, msgid)
            except Exception as exc:  # never let one bad message stop the fleet
                self._report(exc)
            due += interval
            if due < now:  # fell behind: skip missed slots, stay on the grid
                missed = math.ceil((now - due) / interval)
                self.slots_skipped += missed * len(members)
                due += missed * interval
            heapq.heappush(h, (due, next(self._seq), key))

    def _emit_local_positions(self, k: int, members) -> None:
        """LOCAL_POSITION_NED of every vehicle in ``members`` on link k (batched)."""
        pos = self.dyn.pos
        if self.noise_sigma > 0.0:
            pos = pos + self.rng.normal(0.0, self.noise_sigma, pos.shape)
        P = pos.tolist()
        V = self.dyn.vel.tolist()
        now = self._now
        vehicles = self.vehicles
        pack = fastpath.pack_local_position
        for i in tuple(members):
            v = vehicles[i]
            if not v.booted:
                continue
            link = v.links[k]
            t_ms = int((now - v.boot_time) * 1000.0) & 0xFFFFFFFF
            p, vel = P[i], V[i]
            if link.fast:
                link.send_bytes(pack(link.mav, t_ms, p[0], p[1], p[2], vel[0], vel[1], vel[2]))
            else:
                link.send(M.MAVLink_local_position_ned_message(t_ms, p[0], p[1], p[2], vel[0], vel[1], vel[2]))

    # ------------------------------------------------------------- input
    def _on_datagram(self, ep: Endpoint, data: bytes, addr) -> None:
        msgs = ep.parse(data)
        if not msgs:
            return
        ep.learn(addr)
        k = ep.link_k
        for m in msgs:
            if ep.owner is not None:
                targets = (ep.owner,)
            else:
                ts = getattr(m, "target_system", 0)
                if ts:
                    v = self.by_sysid.get(ts)
                    if v is None:
                        continue
                    targets = (v,)
                else:
                    targets = self.vehicles
            for v in targets:
                gate = v.in_gates[k]
                if not gate.passes():
                    continue
                link = v.links[k]
                if gate.spec.latency_ms > 0.0:
                    self.schedule(self._now + gate.delay_s, (lambda v=v, m=m, link=link: self._deliver(v, m, link)))
                else:
                    self._deliver(v, m, link)

    def _deliver(self, v: Vehicle, m, link) -> None:
        self.rx_msgs += 1
        try:
            v.handle(m, link)
        except Exception as exc:
            self._report(exc)

    def _report(self, exc: Exception) -> None:
        self.errors += 1
        if self.errors <= 5:
            print(f"sim.fleet: internal error handled ({type(exc).__name__}: {exc})", file=sys.stderr)

    # -------------------------------------------------------------- loop
    def stop(self) -> None:
        self._running = False

    def run(self, duration: Optional[float] = None) -> None:
        """Run the loop until :meth:`stop` (or a signal) or ``duration`` s."""
        dt = 1.0 / self.opt.physics_rate
        cmd_div = max(1, int(round(self.opt.physics_rate / self.opt.commander_rate)))
        self._running = True
        self._now = time.monotonic()
        end = self._now + duration if duration is not None else math.inf
        next_phys = self._now
        for v in self.vehicles:
            v.update(self._now)
        eps = self.endpoints
        while self._running:
            now = time.monotonic()
            wake = min(next_phys, end)
            if self._delayed:
                wake = min(wake, self._delayed[0][0])
            if self._streams:
                wake = min(wake, self._streams[0][0])
            timeout = max(0.0, wake - now)
            events = self.sel.select(timeout)
            if events:
                # Bounded input phase so physics and telemetry keep their rate when
                # overloaded (what is left stays queued: select is level-triggered);
                # rotate the start so no socket is starved.
                budget_end = time.monotonic() + INPUT_BUDGET_S
                rot = self._rr % len(events)
                self._rr += 1
                for key, _ in events[rot:] + events[:rot]:
                    ep = key.data
                    for data, addr in ep.recv_batch():
                        self._now = time.monotonic()
                        self._on_datagram(ep, data, addr)
                    if self._now > budget_end:
                        break
            now = self._now = time.monotonic()
            if now >= end:
                break
            while self._delayed and self._delayed[0][0] <= now:
                _, _, cb = heapq.heappop(self._delayed)
                try:
                    cb()
                except Exception as exc:
                    self._report(exc)
            steps = 0
            while next_phys <= now:
                self.dyn.step(dt)
                self.tick += 1
                next_phys += dt
                steps += 1
                if self.tick % cmd_div == 0:
                    for v in self.vehicles:
                        try:
                            v.update(now)
                        except Exception as exc:
                            self._report(exc)
                if steps >= 20:  # overloaded: drop physics time rather than spiral
                    self.physics_dropped += int((now - next_phys) / dt) + 1
                    next_phys = now + dt
                    break
            self._run_streams(now)
            dirty = self._dirty
            while dirty:  # one bundled datagram per endpoint (and remote) per iteration
                dirty.pop().flush()
            if self.stats_requested:
                self.stats_requested = False
                print("stats " + json.dumps(self.stats()), flush=True)
        for ep in eps:
            try:
                ep.flush()
            except OSError:
                pass

    def stats(self) -> dict:
        """Counters since start (for benchmarks and --stats)."""
        return {
            "vehicles": len(self.vehicles),
            "elapsed_s": round(self.elapsed(), 3),
            "rx_datagrams": sum(ep.recv_datagrams for ep in self.endpoints),
            "rx_msgs": self.rx_msgs,
            "rx_bad": sum(ep.rx_bad for ep in self.endpoints),
            "tx_frames": sum(l.tx for v in self.vehicles for l in v.links),
            "tx_datagrams": sum(ep.sent_datagrams for ep in self.endpoints),
            "send_errors": sum(ep.send_errors for ep in self.endpoints),
            "physics_ticks": self.tick,
            "physics_dropped": self.physics_dropped,
            "telemetry_slots_skipped": self.slots_skipped,
            "internal_errors": self.errors,
        }

    def close(self) -> None:
        for ep in self.endpoints:
            try:
                self.sel.unregister(ep.sock)
            except (KeyError, ValueError):
                pass
            ep.close()
        self.endpoints = []
        self.sel.close()

    # ------------------------------------------------------------- table
    def table(self) -> str:
        opt = self.opt
        rows = [f"{'sysid':>5} {'name':<12} {'api send->listen':<19} {'gcs send->listen':<19} "
                f"{'home lat':>12} {'home lon':>12} {'alt m':>8}  start NED m"]
        for i, v in enumerate(self.vehicles):
            if opt.shared_link:
                api = f"{opt.api_port_base}<-{opt.listen_port_base}*"
                gcs = f"{opt.gcs_port}<-{opt.gcs_listen_base}*" if opt.gcs_link else "-"
            else:
                api = f"{opt.api_port_base + i}<-{opt.listen_port_base + i}"
                gcs = f"{opt.gcs_port}<-{opt.gcs_listen_base + i}" if opt.gcs_link else "-"
            s = self.specs[i]
            ned = ", ".join(f"{x:.1f}" for x in s.start_ned)
            rows.append(f"{v.sysid:>5} {v.name:<12} {api:<19} {gcs:<19} {v.home[0]:12.7f} "
                        f"{v.home[1]:12.7f} {v.home[2]:8.2f}  ({ned})")
        if opt.shared_link:
            rows.append("* shared link: one socket for all vehicles, routed by target_system")
        return "\n".join(rows)


# ====================================================================== CLI
def parse_signing_key(text: str) -> bytes:
    """'HEX' (64 hex digits) or '@FILE' (file with 64 hex digits, or 32 raw bytes)."""
    where = "--signing-key"
    raw = text
    if text.startswith("@"):
        path = text[1:]
        where = path
        try:
            with open(path, "rb") as fh:
                data = fh.read()
        except OSError as exc:
            raise FleetInputError(f"{path}: cannot read signing key file: {exc.strerror or exc}") from None
        if len(data) == 32:
            try:
                data.decode("ascii").strip()
                if not all(c in "0123456789abcdefABCDEF" for c in data.decode("ascii").strip()):
                    return data
            except UnicodeDecodeError:
                return data
        try:
            raw = data.decode("ascii").strip()
        except UnicodeDecodeError:
            raise FleetInputError(f"{path}: signing key: expected 64 hex digits or 32 raw bytes") from None
    raw = raw.strip()
    if raw.lower().startswith("0x"):
        raw = raw[2:]
    try:
        key = bytes.fromhex(raw)
    except ValueError:
        key = b""
    if len(key) != 32:
        raise FleetInputError(f"{where}: signing key: expected 64 hex digits (32 bytes), got {len(raw)} characters")
    return key


def _port(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a UDP port number 1..65535, got {text!r}")
    if not 1 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"expected a UDP port number 1..65535, got {v}")
    return v


def _nonneg(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    if not v >= 0 or math.isinf(v):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return v


def _positive(text: str) -> float:
    v = _nonneg(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return v


def _wind(text: str) -> Tuple[float, float, float, float]:
    """'N,E[,D[,GUST]]' m/s."""
    try:
        parts = [float(x) for x in text.split(",")]
    except ValueError:
        parts = []
    if not 2 <= len(parts) <= 4 or not all(math.isfinite(x) for x in parts):
        raise argparse.ArgumentTypeError(f"expected N,E[,D[,GUST]] in m/s, got {text!r}")
    while len(parts) < 4:
        parts.append(0.0)
    return tuple(parts)  # type: ignore[return-value]


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the fleet's options to ``parser`` (used by ``tvgf fleet``)."""
    g = parser.add_argument_group("fleet")
    src = g.add_mutually_exclusive_group()
    src.add_argument("--count", type=int, default=None, metavar="N",
                     help="number of vehicles on a 5 m grid around the default origin (default 1)")
    src.add_argument("--mission", metavar="PATH", help="place vehicles at a mission's initial states")
    g.add_argument("--base-sysid", type=int, default=1, help="sysid of instance 0 (default 1)")
    g.add_argument("--api-port-base", type=_port, default=PX4_SITL_API_PORT,
                   help="instance i sends API traffic to 127.0.0.1:(this+i) (default 14540)")
    g.add_argument("--listen-port-base", type=_port, default=PX4_SITL_LISTEN_PORT,
                   help="instance i listens on 127.0.0.1:(this+i) (default 14580)")
    g.add_argument("--gcs-link", action=argparse.BooleanOptionalAction, default=True,
                   help="also send to the GCS port and listen on --gcs-listen-base+i (default on)")
    g.add_argument("--gcs-port", type=_port, default=PX4_SITL_GCS_PORT, help="GCS port (default 14550)")
    g.add_argument("--gcs-listen-base", type=_port, default=PX4_SITL_GCS_LISTEN_PORT,
                   help="GCS-link listen port base (default 18570)")
    g.add_argument("--shared-link", action="store_true",
                   help="all vehicles on one socket per link (listen-port-base -> api-port-base)")
    g.add_argument("--position-rate", type=_positive, default=30.0, metavar="HZ",
                   help="LOCAL_POSITION_NED rate on the API link (default 30)")
    g.add_argument("--physics-rate", type=_positive, default=100.0, metavar="HZ",
                   help="physics integration rate (default 100)")
    g.add_argument("--model", choices=MODELS, default="px4", help="dynamics model (default px4)")
    g.add_argument("--autopilot", choices=AUTOPILOTS, default="px4",
                   help="MAVLink persona: px4 (PX4-like, default) or ardupilot (ArduCopter-like; see sim/ardupilot.py)")
    g.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="set a parameter of every vehicle at boot (repeatable; names of the chosen persona)")
    g.add_argument("--wind", type=_wind, default=None, metavar="N,E[,D[,GUST]]",
                   help="constant wind m/s NED and optional gust std m/s")
    g.add_argument("--noise", type=_nonneg, default=0.0, metavar="M",
                   help="std of white noise on reported positions, m")
    g.add_argument("--gps-offset", type=_nonneg, default=0.0, metavar="M",
                   help="std of a constant horizontal GNSS bias per vehicle, m (in home and all global positions; "
                        "local NED stays exact)")
    g.add_argument("--faults", metavar="FILE", help="YAML fault file (see sim/faults.py)")
    g.add_argument("--loss", type=_nonneg, default=0.0, metavar="PCT", help="packet loss %% on every vehicle")
    g.add_argument("--latency", type=_nonneg, default=0.0, metavar="MS", help="added one-way latency on every vehicle")
    g.add_argument("--signing-key", metavar="HEX|@FILE", help="MAVLink 2 signing key (32 bytes)")
    g.add_argument("--boot-delay", type=_nonneg, default=1.5, metavar="S", help="first heartbeat after (default 1.5)")
    g.add_argument("--arm-delay", type=_nonneg, default=3.0, metavar="S",
                   help="arming refused until this long after boot (default 3)")
    g.add_argument("--reboot-duration", type=_nonneg, default=3.0, metavar="S",
                   help="silence during an injected reboot (default 3)")
    g.add_argument("--duration", type=_positive, default=None, metavar="S", help="exit after S seconds")
    g.add_argument("--seed", type=int, default=0, help="random seed (noise, loss, gusts)")
    g.add_argument("--quiet", action="store_true", help="do not print the vehicle table")
    g.add_argument("--stats", action="store_true",
                   help="print counters as one JSON line on exit (and on SIGUSR1)")
    return parser


def options_from_args(args) -> Tuple[List[VehicleSpec], FleetOptions]:
    """Validate parsed CLI args into (specs, options); FleetInputError if bad."""
    if args.mission:
        specs = mission_specs(args.mission)
    else:
        count = 1 if args.count is None else args.count
        if not 1 <= count <= 255:
            raise FleetInputError(f"--count: expected 1..255 vehicles, got {count}")
        if not 1 <= args.base_sysid or args.base_sysid + count - 1 > 255:
            raise FleetInputError(f"--base-sysid: expected sysids within 1..255, got {args.base_sysid}..{args.base_sysid + count - 1}")
        specs = grid_specs(count, args.base_sysid)
    n = len(specs)
    if args.loss > 100:
        raise FleetInputError(f"--loss: expected a percentage 0..100, got {args.loss:g}")
    base = FaultSpec(loss_pct=args.loss, latency_ms=args.latency)
    faults = None
    if args.faults:
        faults = load_fault_file(args.faults, [s.sysid for s in specs], [s.name for s in specs], base)
    if not args.shared_link:
        top = max(args.listen_port_base, args.api_port_base) + n - 1
        if top > 65535 or (args.gcs_link and args.gcs_listen_base + n - 1 > 65535):
            raise FleetInputError("ports: port base + count exceeds 65535")
        a = set(range(args.api_port_base, args.api_port_base + n))
        lset = set(range(args.listen_port_base, args.listen_port_base + n))
        if a & lset:
            raise FleetInputError(f"ports: with {n} vehicles API ports {args.api_port_base}+i and listen ports "
                                  f"{args.listen_port_base}+i collide; use --shared-link or other port bases")
    if args.gcs_link and not args.shared_link and \
            args.api_port_base <= args.gcs_port < args.api_port_base + n:
        print(f"warning: API port of instance {args.gcs_port - args.api_port_base} is the GCS port "
              f"{args.gcs_port} (as in PX4 SITL with more than 10 instances)", file=sys.stderr)
    key = parse_signing_key(args.signing_key) if args.signing_key else None
    autopilot = getattr(args, "autopilot", "px4")
    params = parse_params(getattr(args, "param", []) or [], autopilot)
    wind, gust = None, 0.0
    if args.wind is not None:
        wind, gust = tuple(args.wind[:3]), float(args.wind[3])
    opt = FleetOptions(
        api_port_base=args.api_port_base, listen_port_base=args.listen_port_base,
        gcs_link=args.gcs_link, gcs_port=args.gcs_port, gcs_listen_base=args.gcs_listen_base,
        shared_link=args.shared_link, position_rate=args.position_rate, model=args.model,
        wind=wind, gust=gust, noise=args.noise, gps_offset=args.gps_offset, signing_key=key,
        boot_delay=args.boot_delay, arm_delay=args.arm_delay, reboot_duration=args.reboot_duration,
        physics_rate=args.physics_rate, seed=args.seed, faults=faults, default_fault=base,
        autopilot=autopilot, params=params)
    return specs, opt


def parse_params(items: Sequence[str], autopilot: str) -> Dict[str, float]:
    """'NAME=VALUE' strings -> {NAME: value}, names checked against the persona's parameters."""
    store = PERSONAS[autopilot]._new_params(_ParamProbe())
    out: Dict[str, float] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not sep or not math.isfinite(value):
            raise FleetInputError(f"--param {item}: expected NAME=VALUE with a finite number")
        if name not in store:
            raise FleetInputError(f"--param {item}: {name!r} is not a parameter of the {autopilot} persona")
        out[name] = value
    return out


class _ParamProbe:
    """Stand-in 'vehicle' for asking a persona class which parameters it has."""

    param_overrides: Dict[str, float] = {}


def run(args) -> int:
    """Run the fleet from parsed args; returns the exit code (0 ok, 2 bad input)."""
    try:
        specs, opt = options_from_args(args)
        fleet = Fleet(specs, opt)
    except FleetInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    stop_reason = []

    def on_signal(signum, frame):
        stop_reason.append(signum)
        fleet.stop()

    def on_usr1(signum, frame):  # --stats: print counters now, keep running
        fleet.stats_requested = True

    old = {}
    handlers = {signal.SIGINT: on_signal, signal.SIGTERM: on_signal}
    if getattr(args, "stats", False) and hasattr(signal, "SIGUSR1"):
        handlers[signal.SIGUSR1] = on_usr1
    for sig, h in handlers.items():
        try:
            old[sig] = signal.signal(sig, h)
        except ValueError:  # not the main thread
            pass
    try:
        if not getattr(args, "quiet", False):
            persona = "" if opt.autopilot == "px4" else f"autopilot {opt.autopilot}, "
            print(f"tvgf fleet: {len(specs)} vehicle(s), {persona}model {opt.model}, "
                  f"position {opt.position_rate:g} Hz, physics {opt.physics_rate:g} Hz"
                  f"{', signing on' if opt.signing_key else ''}")
            print(fleet.table(), flush=True)
        try:
            fleet.run(args.duration)
        except KeyboardInterrupt:
            pass
    finally:
        if getattr(args, "stats", False):
            print("stats " + json.dumps(fleet.stats()), flush=True)
        fleet.close()
        for sig, h in old.items():
            signal.signal(sig, h)
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim.fleet",
                                     description="Simulated PX4 (or ArduCopter) multicopter fleet over MAVLink/UDP on 127.0.0.1")
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
