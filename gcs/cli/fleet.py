"""``tvgf fleet``: run the built-in simulated MAVLink fleet (PX4 or ArduCopter personas) on 127.0.0.1.

Vehicles come from ``--count`` (a grid around the PX4 SITL home) or from ``--mission`` (each
vehicle's home is its start point on the ground). The mission is read here, in the CLI, and
turned into plain :class:`sim.spec.VehicleSpec`; the fleet itself never reads missions.
Stops cleanly on Ctrl-C/SIGTERM (exit 0); bad input exits 2 with one line.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
from typing import Dict, List, Sequence, Tuple

import numpy as np
import pymap3d

from gcs.errors import InputError
from gcs.mavlink.signing import parse_key
from gcs.mission.loader import load_mission
from sim.autopilots import persona_class
from sim.faults import FaultSpec, load_fault_file
from sim.fleet import Fleet
from sim.spec import (PX4_SITL_API_PORT, PX4_SITL_GCS_LISTEN_PORT, PX4_SITL_GCS_PORT, PX4_SITL_LISTEN_PORT,
                      AutopilotKind, DynamicsModel, FleetOptions, VehicleSpec, grid_specs)

AUTOPILOTS = tuple(k.value for k in AutopilotKind)
MODELS = tuple(m.value for m in DynamicsModel)


def mission_specs(path: str) -> List[VehicleSpec]:
    """Vehicles where the mission's initial states put them (homes on the ground)."""
    return specs_from_mission(load_mission(path), path)


def specs_from_mission(mission, where: str = "mission") -> List[VehicleSpec]:
    """Build specs from an object with ``origin`` (lat, lon, alt) and
    ``vehicle_placements()`` -> objects with ``name``, ``sysid``, ``ned`` (3,)."""
    try:
        lat0, lon0, alt0 = (float(x) for x in mission.origin)
    except Exception:
        raise InputError(f"{where}: origin: expected (lat_deg, lon_deg, alt_m)") from None
    specs = []
    seen = set()
    for k, pl in enumerate(mission.vehicle_placements()):
        ned = np.asarray(pl.ned, dtype=float).reshape(3)
        sysid = int(pl.sysid)
        if not 1 <= sysid <= 255 or sysid in seen:
            raise InputError(f"{where}: vehicle {pl.name!r}: sysid {sysid} invalid or duplicate "
                             "(expected unique 1..255)")
        seen.add(sysid)
        lat, lon, alt = pymap3d.ned2geodetic(ned[0], ned[1], 0.0, lat0, lon0, alt0)  # home on the ground
        specs.append(VehicleSpec(str(pl.name), sysid, (float(lat), float(lon), float(alt)),
                                 (float(ned[0]), float(ned[1]), float(ned[2]))))
    if not specs:
        raise InputError(f"{where}: no vehicles in mission")
    return specs


def _port_or_zero(text: str) -> int:
    """A UDP port, or 0: let the OS choose (listening) / no fixed destination (sending)."""
    return 0 if text.strip() == "0" else _port(text)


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
    g.add_argument("--api-port-base", type=_port_or_zero, default=PX4_SITL_API_PORT,
                   help="instance i sends API traffic to 127.0.0.1:(this+i) (default 14540; 0: only to the "
                        "addresses it hears from)")
    g.add_argument("--listen-port-base", type=_port_or_zero, default=PX4_SITL_LISTEN_PORT,
                   help="instance i listens on 127.0.0.1:(this+i) (default 14580; 0: ports chosen by the OS, "
                        "see --ready-fd)")
    g.add_argument("--gcs-link", action=argparse.BooleanOptionalAction, default=True,
                   help="also send to the GCS port and listen on --gcs-listen-base+i (default on)")
    g.add_argument("--gcs-port", type=_port, default=PX4_SITL_GCS_PORT, help="GCS port (default 14550)")
    g.add_argument("--gcs-listen-base", type=_port_or_zero, default=PX4_SITL_GCS_LISTEN_PORT,
                   help="GCS-link listen port base (default 18570; 0: chosen by the OS)")
    g.add_argument("--shared-link", action="store_true",
                   help="all vehicles on one socket per link (listen-port-base -> api-port-base)")
    g.add_argument("--position-rate", type=_positive, default=30.0, metavar="HZ",
                   help="LOCAL_POSITION_NED rate on the API link (default 30)")
    g.add_argument("--physics-rate", type=_positive, default=100.0, metavar="HZ",
                   help="physics integration rate (default 100)")
    g.add_argument("--model", choices=MODELS, default="px4", help="dynamics model (default px4)")
    g.add_argument("--autopilot", choices=AUTOPILOTS, default="px4",
                   help="MAVLink persona: px4 (PX4-like, default) or ardupilot (ArduCopter-like; see "
                        "sim/autopilots/arducopter.py)")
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
    g.add_argument("--arm-delay", type=_nonneg, default=None, metavar="S",
                   help="arming refused until this long after boot (default: the autopilot's, PX4 2.5 s after "
                        "its first heartbeat as measured on SIH, ArduCopter 3 s)")
    g.add_argument("--ekf-delay", type=_nonneg, default=None, metavar="S",
                   help="ardupilot: the EKF uses GPS (LOCAL_POSITION_NED, GUIDED arming) S s after boot, its "
                        "origin and 'ArduPilot Ready' at the same fractions of S as on SITL (default: the real "
                        "timeline, 41.3 s; origin 19.9 s, ready 2.3 s). Tests pass a short one")
    g.add_argument("--reboot-duration", type=_nonneg, default=3.0, metavar="S",
                   help="silence during an injected reboot (default 3)")
    g.add_argument("--duration", type=_positive, default=None, metavar="S", help="exit after S seconds")
    g.add_argument("--seed", type=int, default=0, help="random seed (noise, loss, gusts)")
    g.add_argument("--quiet", action="store_true", help="do not print the vehicle table")
    g.add_argument("--ready-fd", type=int, default=None, metavar="FD",
                   help="when every socket is bound, write one JSON line (pid, and per vehicle its name, sysid "
                        "and the ports it listens on and sends to) to this file descriptor and close it")
    g.add_argument("--stats", action="store_true",
                   help="print counters as one JSON line on exit (and on SIGUSR1)")
    return parser


def options_from_args(args) -> Tuple[List[VehicleSpec], FleetOptions]:
    """Validate parsed CLI args into (specs, options); InputError if bad."""
    if args.mission:
        specs = mission_specs(args.mission)
    else:
        count = 1 if args.count is None else args.count
        if not 1 <= count <= 255:
            raise InputError(f"--count: expected 1..255 vehicles, got {count}")
        if not 1 <= args.base_sysid or args.base_sysid + count - 1 > 255:
            raise InputError(f"--base-sysid: expected sysids within 1..255, "
                             f"got {args.base_sysid}..{args.base_sysid + count - 1}")
        specs = grid_specs(count, args.base_sysid)
    n = len(specs)
    if args.loss > 100:
        raise InputError(f"--loss: expected a percentage 0..100, got {args.loss:g}")
    base = FaultSpec(loss_pct=args.loss, latency_ms=args.latency)
    faults = None
    if args.faults:
        faults = load_fault_file(args.faults, [s.sysid for s in specs], [s.name for s in specs], base)
    if not args.shared_link and args.listen_port_base and args.api_port_base:
        top = max(args.listen_port_base, args.api_port_base) + n - 1
        if top > 65535 or (args.gcs_link and args.gcs_listen_base + n - 1 > 65535):
            raise InputError("ports: port base + count exceeds 65535")
        a = set(range(args.api_port_base, args.api_port_base + n))
        lset = set(range(args.listen_port_base, args.listen_port_base + n))
        if a & lset:
            raise InputError(f"ports: with {n} vehicles API ports {args.api_port_base}+i and listen ports "
                                  f"{args.listen_port_base}+i collide; use --shared-link or other port bases")
    if args.gcs_link and not args.shared_link and \
            args.api_port_base <= args.gcs_port < args.api_port_base + n:
        print(f"warning: API port of instance {args.gcs_port - args.api_port_base} is the GCS port "
              f"{args.gcs_port} (as in PX4 SITL with more than 10 instances)", file=sys.stderr)
    key = parse_key(args.signing_key) if args.signing_key else None
    autopilot = AutopilotKind(getattr(args, "autopilot", AutopilotKind.PX4))
    params = parse_params(getattr(args, "param", []) or [], autopilot)
    wind, gust = None, 0.0
    if args.wind is not None:
        wind, gust = tuple(args.wind[:3]), float(args.wind[3])
    opt = FleetOptions(
        api_port_base=args.api_port_base, listen_port_base=args.listen_port_base,
        gcs_link=args.gcs_link, gcs_port=args.gcs_port, gcs_listen_base=args.gcs_listen_base,
        shared_link=args.shared_link, position_rate_hz=args.position_rate, model=DynamicsModel(args.model),
        wind_ned_m_s=wind, gust_m_s=gust, noise_m=args.noise, gps_offset_m=args.gps_offset, signing_key=key,
        boot_delay_s=args.boot_delay, arm_delay_s=args.arm_delay, reboot_duration_s=args.reboot_duration,
        ekf_delay_s=getattr(args, "ekf_delay", None),
        physics_rate_hz=args.physics_rate, seed=args.seed, faults=faults, default_fault=base,
        autopilot=autopilot, params=params)
    return specs, opt


def parse_params(items: Sequence[str], autopilot: AutopilotKind) -> Dict[str, float]:
    """'NAME=VALUE' strings -> {NAME: value}, names and values checked against the persona's
    parameters (their type and documented range)."""
    store = persona_class(autopilot).new_params()
    out: Dict[str, float] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not sep or not math.isfinite(value):
            raise InputError(f"--param {item}: expected NAME=VALUE with a finite number")
        if name not in store:
            raise InputError(f"--param {item}: {name!r} is not a parameter of the {autopilot} persona")
        why = store.check(name, value)
        if why is not None:
            raise InputError(f"--param {item}: {why}")
        out[name] = value
    return out


def run(args) -> int:
    """Run the fleet from parsed args; returns the exit code (0 ok, 2 bad input)."""
    specs, opt = options_from_args(args)
    fleet = Fleet(specs, opt)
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
    for sig, h in handlers.items():      # before the readiness line: a parent may signal right after it
        try:
            old[sig] = signal.signal(sig, h)
        except ValueError:  # not the main thread
            pass
    try:
        if args.ready_fd is not None:            # readiness for a parent process: every socket is bound
            try:
                with os.fdopen(args.ready_fd, "w") as fh:
                    fh.write(json.dumps({"ready": True, "pid": os.getpid(), "vehicles": fleet.ports()}) + "\n")
            except OSError as exc:
                raise InputError(f"--ready-fd {args.ready_fd}: cannot write ({exc.strerror or exc})") from None
        if not getattr(args, "quiet", False):
            persona = "" if opt.autopilot == AutopilotKind.PX4 else f"autopilot {opt.autopilot}, "
            print(f"tvgf fleet: {len(specs)} vehicle(s), {persona}model {opt.model}, "
                  f"position {opt.position_rate_hz:g} Hz, physics {opt.physics_rate_hz:g} Hz"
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
