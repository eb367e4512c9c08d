"""A fleet of simulated PX4 (or ArduCopter) multicopters in one process and one event loop.

Each vehicle speaks as one MAVLink persona (``FleetOptions.autopilot`` / ``VehicleSpec.autopilot``,
``--autopilot``): ``px4`` (:class:`sim.autopilots.px4.Px4Persona`) or ``ardupilot``
(:class:`sim.autopilots.arducopter.ArduCopterPersona`); both share the links and the dynamics below.

One ``selectors`` loop (no thread per vehicle) serves every UDP socket, steps
the vectorised physics (:mod:`sim.dynamics`) at a fixed rate, runs each
vehicle's commander at ``commander_rate_hz`` and sends telemetry streams from a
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

    from sim.fleet import Fleet
    from sim.spec import FleetOptions, grid_specs
    fleet = Fleet(grid_specs(3), FleetOptions(api_port_base=24540, ...))
    fleet.run(duration=10.0)        # or fleet.run() until fleet.stop()

CLI: ``tvgf fleet --count 3`` (:mod:`gcs.cli.fleet`).
"""

from __future__ import annotations

import heapq
import itertools
import json
import math
import random
import selectors
import sys
import time
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
import pymap3d

from pymavlink.dialects.v20 import common as mavlink

from gcs.errors import InputError
from gcs.mavlink import framing
from sim.autopilots import Persona, messages, persona_class
from sim.dynamics import MODELS, FleetDynamics
from sim.link import Endpoint, FaultGate, VehicleLink, make_encoder
from sim.spec import FleetOptions, VehicleSpec

__all__ = ["Fleet"]

GOLDEN = 0.6180339887498949  # fractional phase step between message ids' schedules
INPUT_BUDGET_S = 0.008  # s of message handling per loop iteration before physics/telemetry run
MAX_PHYSICS_CATCH_UP = 20  # physics steps per loop iteration before dropping physics time
HEARTBEAT_ID = mavlink.MAVLINK_MSG_ID_HEARTBEAT
LPN_ID = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED


class Fleet:
    """N simulated vehicles, their sockets and physics, on one selectors loop."""

    def __init__(self, specs: Sequence[VehicleSpec], options: Optional[FleetOptions] = None):
        self.opt = opt = options or FleetOptions()
        if opt.model not in MODELS:
            raise InputError(f"model: expected one of {', '.join(MODELS)}, got {opt.model!r}")
        classes = [persona_class(opt.autopilot if s.autopilot is None else s.autopilot,
                                 f"vehicle {s.name!r}: autopilot") for s in specs]
        persona_class(opt.autopilot)
        n = len(specs)
        if n == 0:
            raise InputError("count: expected at least one vehicle")
        self.specs = list(specs)
        self.rng = np.random.default_rng(opt.seed)
        self.dyn = FleetDynamics(n, opt.model, wind=opt.wind_ned_m_s, gust=opt.gust_m_s, rng=self.rng)
        self.noise_m = opt.noise_m
        self.reboot_duration_s = opt.reboot_duration_s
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
        self._stop_requested = False
        self.sel = selectors.DefaultSelector()
        self.endpoints: List[Endpoint] = []
        self._dirty: set = set()  # endpoints with bytes queued this iteration
        self.errors = 0
        self.refused_inputs = 0  # messages refused for their values (non-finite, out of range)
        self._refusals_logged: set = set()  # (sysid, kind) already told on stderr
        self.rx_msgs = 0  # messages delivered to vehicles
        self.physics_dropped = 0  # physics steps skipped because the loop fell behind
        self.slots_skipped = 0  # telemetry messages not sent because the loop woke too late
        self.stats_requested = False  # set by SIGUSR1 with --stats: print counters once
        # GPS-like offset: each vehicle's GNSS is biased by a constant horizontal
        # error (N, E m).  As on a real vehicle, the bias is in everything global it
        # reports and uses (home set at boot, GPS_GLOBAL_ORIGIN, GLOBAL_POSITION_INT,
        # GPS_RAW_INT, global setpoints) while the local NED position is exact.
        self.true_homes = np.array([s.home for s in specs], dtype=float)
        off = self.rng.normal(0.0, opt.gps_offset_m, (n, 2)) if opt.gps_offset_m > 0 else np.zeros((n, 2))
        self.gps_offset_ne = off
        homes = self.true_homes.copy()
        if opt.gps_offset_m > 0:
            lat, lon, alt = pymap3d.ned2geodetic(off[:, 0], off[:, 1], 0.0, homes[:, 0], homes[:, 1], homes[:, 2])
            homes = np.column_stack([lat, lon, alt])
        self.home_lat, self.home_lon, self.home_alt = homes[:, 0], homes[:, 1], homes[:, 2]
        faults = opt.faults or [opt.default_fault] * n
        pyrng = random.Random(opt.seed)
        self.vehicles: List[Persona] = []
        self.by_sysid: Dict[int, Persona] = {}
        for i, (s, cls) in enumerate(zip(specs, classes)):
            v = cls(self, i, s.sysid, s.name, tuple(homes[i]), faults[i], opt.boot_delay_s, opt.arm_delay_s,
                    opt.position_rate_hz, {**opt.params, **s.params})
            self.vehicles.append(v)
            self.by_sysid[s.sysid] = v
        try:
            self._make_links(pyrng)
        except OSError as exc:
            self.close()
            raise InputError(f"ports: cannot bind UDP port on 127.0.0.1: {exc.strerror or exc} "
                                  "(choose other --listen-port-base/--gcs-listen-base)") from None

    # ------------------------------------------------------------------ links
    def _endpoint(self, bind_port: int, remote_port: int, owner: Optional[Persona], link_k: int) -> Endpoint:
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
                    ep = self._endpoint(listen + i if listen else 0,
                                        (remote + i if per_i else remote) if remote else 0, v, k)
                out_gate = FaultGate(v.faults, self.elapsed, random.Random(pyrng.random()))
                v.in_gates.append(FaultGate(v.faults, self.elapsed, random.Random(pyrng.random())))
                enc = make_encoder(v.sysid, v.compid, key, link_id=k)
                v.links.append(VehicleLink(name, ep, enc, out_gate, self.schedule, self.now))
                v.stream_hz.append(v.stream_rates(name == "gcs"))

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
            if self.noise_m > 0:
                n = n + self.rng.normal(0.0, self.noise_m, n.shape)
                e = e + self.rng.normal(0.0, self.noise_m, e.shape)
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
        """(roll, pitch) rad of vehicle i now; vectorised over the fleet once per physics tick."""
        if self._att_tick != self.tick:
            self._att = self.dyn.attitude()
            self._att_tick = self.tick
        return float(self._att[0][i]), float(self._att[1][i])

    # ------------------------------------------------------------ streams
    # Telemetry is scheduled per *group*: all vehicles sending message ``msgid``
    # on link ``k`` at the same interval share one heap entry, on a fleet-wide
    # time grid, so a tick emits e.g. every vehicle's LOCAL_POSITION_NED in one
    # batch (positions read from the numpy arrays once, frames packed by
    # gcs.mavlink.framing).  SET_MESSAGE_INTERVAL moves one vehicle to another group.
    def start_streams(self, v: Persona, now: float) -> None:
        for k, rates in enumerate(v.stream_hz):
            for msgid in rates:
                self.reschedule(v, k, msgid)
        v.emit_to_all(HEARTBEAT_ID)  # first heartbeat right at boot

    def stop_streams(self, v: Persona) -> None:
        for k, rates in enumerate(v.stream_hz):
            for msgid in rates:
                self._leave_group(v.i, k, msgid)

    def _leave_group(self, i: int, k: int, msgid: int) -> None:
        key = self._member.pop((i, k, msgid), None)
        if key is not None:
            self._groups[key].discard(i)

    def reschedule(self, v: Persona, k: int, msgid: int) -> None:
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
        if self.noise_m > 0.0:
            pos = pos + self.rng.normal(0.0, self.noise_m, pos.shape)
        P = pos.tolist()
        V = self.dyn.vel_est.tolist()       # the estimate, as the autopilot reports it
        now = self._now
        vehicles = self.vehicles
        pack = framing.pack_local_position
        for i in tuple(members):
            v = vehicles[i]
            if not v.streaming:
                continue
            link = v.links[k]
            t_ms = int((now - v.boot_time) * 1000.0) & 0xFFFFFFFF
            p, vel = P[i], V[i]
            if link.fast:
                link.send_bytes(pack(link.mav, t_ms, p[0], p[1], p[2], vel[0], vel[1], vel[2]))
            else:
                link.send(messages.local_position_ned(t_ms, p, vel))

    # ------------------------------------------------------------- input
    def _on_datagram(self, ep: Endpoint, data: bytes, addr) -> None:
        # like PX4's UDP receiver, a sender is learned from its datagram before any parsing or
        # signature check (PX4 keeps the first one; the fleet keeps up to Endpoint.max_peers)
        ep.learn(addr)
        msgs = ep.parse(data)
        if not msgs:
            return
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

    def _deliver(self, v: Persona, m, link) -> None:
        self.rx_msgs += 1
        try:
            v.handle(m, link)
        except Exception as exc:
            self._report(exc)

    def _report(self, exc: Exception) -> None:
        self.errors += 1
        if self.errors <= 5:
            print(f"sim.fleet: internal error handled ({type(exc).__name__}: {exc})", file=sys.stderr)

    def refused(self, v: Persona, kind: str, text: str) -> None:
        """Vehicle ``v`` refused an input for its values (``kind``: 'setpoint', 'param', 'command
        param'): counted; the first of each kind and vehicle is told on stderr."""
        self.refused_inputs += 1
        if (v.sysid, kind) not in self._refusals_logged:
            self._refusals_logged.add((v.sysid, kind))
            print(f"sim.fleet: vehicle {v.name} (sysid {v.sysid}) refused a {kind}: {text}", file=sys.stderr,
                  flush=True)

    # -------------------------------------------------------------- loop
    def stop(self) -> None:
        """End :meth:`run` (from a signal handler or another thread); also before it started."""
        self._stop_requested = True
        self._running = False

    def run(self, duration: Optional[float] = None) -> None:
        """Run the loop until :meth:`stop` (or a signal) or ``duration`` s."""
        dt = 1.0 / self.opt.physics_rate_hz
        cmd_div = max(1, int(round(self.opt.physics_rate_hz / self.opt.commander_rate_hz)))
        self._running = not self._stop_requested   # a stop() before run() (a signal at start-up) counts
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
                if steps >= MAX_PHYSICS_CATCH_UP:  # overloaded: drop physics time rather than spiral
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
            "refused_inputs": self.refused_inputs,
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
    def ports(self) -> List[Dict]:
        """Per vehicle: name, sysid and, per link, the UDP port it listens on and the port it sends
        to by default (None: it only answers the peers it heard from), as bound (the OS chose
        them where the options gave 0)."""
        out = []
        for v in self.vehicles:
            row = {"name": v.name, "sysid": v.sysid}
            for ln in v.links:
                dr = ln.endpoint.default_remote
                row[ln.name] = {"listen_port": ln.endpoint.bind_port, "send_port": dr[1] if dr else None}
            out.append(row)
        return out

    def table(self) -> str:
        opt = self.opt
        rows = [f"{'sysid':>5} {'name':<12} {'api send->listen':<19} {'gcs send->listen':<19} "
                f"{'home lat':>12} {'home lon':>12} {'alt m':>8}  start NED m"]
        mark = "*" if opt.shared_link else ""
        for i, (v, pr) in enumerate(zip(self.vehicles, self.ports())):
            api = f"{pr['api']['send_port'] or '-'}<-{pr['api']['listen_port']}{mark}"
            gcs = f"{pr['gcs']['send_port'] or '-'}<-{pr['gcs']['listen_port']}{mark}" if "gcs" in pr else "-"
            s = self.specs[i]
            ned = ", ".join(f"{x:.1f}" for x in s.start_ned)
            rows.append(f"{v.sysid:>5} {v.name:<12} {api:<19} {gcs:<19} {v.home[0]:12.7f} "
                        f"{v.home[1]:12.7f} {v.home[2]:8.2f}  ({ned})")
        if opt.shared_link:
            rows.append("* shared link: one socket for all vehicles, routed by target_system")
        return "\n".join(rows)


