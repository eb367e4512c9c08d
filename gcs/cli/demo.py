"""Start the built-in simulated fleet on a shipped mission, fly it with `tvgf fly`, print the summary.

``tvgf demo`` = the built-in fleet (``tvgf fleet --mission M``, its own process on 127.0.0.1
with ports chosen by the OS, :mod:`gcs.cli.fleet_process`) + ``tvgf fly M`` against it + a run folder. Exit 0 only when the
formation was reached: every follower's final position tracking error ||p_i - h_i,p - p_0k|| at
the end of the formation flight is at most the mission's ``flight.tolerance`` (1.0 m for
missions/demo-uav.yaml), and no distance between followers went below r_min. Ctrl-C lands the
vehicles (the bridge), then stops the fleet.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys

from gcs.cli.fleet_process import FleetProcess
from gcs.mission.loader import load_mission

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
DEFAULT_MISSION = "missions/demo-uav.yaml"


def add_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("mission", nargs="?", default=DEFAULT_MISSION,
                   help=f"shipped mission to fly (default {DEFAULT_MISSION})")
    p.add_argument("--duration", type=float, metavar="S", help="seconds of formation flight (default: mission's)")
    p.add_argument("--rate", type=float, metavar="HZ", help="loop rate (default: mission's)")
    p.add_argument("--altitude", type=float, metavar="M", help="formation altitude (default: mission's)")
    p.add_argument("--setpoint", choices=("accel", "velocity"))
    p.add_argument("--model", choices=("px4", "ideal"), default="px4", help="fleet dynamics model (default px4)")
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4",
                   help="fleet MAVLink persona: px4 (default) or ardupilot (ArduCopter-like, flown in GUIDED)")
    p.add_argument("--loss", type=float, default=0.0, metavar="PCT", help="fleet packet loss %% (default 0)")
    p.add_argument("--faults", metavar="FILE", help="fleet fault file (sim/faults.py format)")
    p.add_argument("--signing-key", metavar="HEX|@FILE", help="sign the fleet and the bridge with this key")
    p.add_argument("--backend", choices=("pymavlink", "mavsdk"), default="pymavlink")
    p.add_argument("--force", action="store_true", help="fly even if the preflight fails (recorded)")
    p.add_argument("--realtime", action="store_true", help="the bridge at real-time priority (as tvgf fly)")
    p.add_argument("--out", metavar="DIR", help="run folder (default runs/MISSION-UTCSTAMP)")
    p.add_argument("--json", action="store_true", help="print summary.json instead of the text summary")
    p.add_argument("--quiet", action="store_true", help="print only the summary")
    p.add_argument("--fleet-arg", action="append", default=[], metavar="ARG",
                   help="extra argument for the fleet (repeatable, e.g. --fleet-arg=--wind=1,0)")
    return p


def resolve_mission(path: str) -> str:
    if os.path.exists(path):
        return path
    alt = os.path.join(REPO_ROOT, path)
    return alt if os.path.exists(alt) else path


def fleet_arguments(path: str, model: str, loss: float, faults: str | None, key: str | None, extra,
                    autopilot: str = "px4") -> list[str]:
    """``tvgf fleet`` options for a demo of mission ``path``."""
    args = ["--mission", path, "--model", model, "--quiet"]
    if autopilot != "px4":
        args += ["--autopilot", autopilot]
    if loss:
        args += ["--loss", f"{loss:g}"]
    if faults:
        args += ["--faults", faults]
    if key:
        args += ["--signing-key", key]
    return args + list(extra)


def run(args) -> int:
    from gcs.cli.fly import fly, format_summary, options_from_args
    path = resolve_mission(args.mission)
    mission = load_mission(path)
    fa = argparse.Namespace(
        connect=[], port_base=14540, signing_key=args.signing_key, require_signed=bool(args.signing_key),
        connect_timeout=15.0, arm_timeout=20.0, takeoff_timeout=60.0, land_timeout=90.0,
        rate=args.rate, duration=args.duration, altitude=args.altitude, setpoint=args.setpoint,
        max_velocity=None, max_acceleration=None, velocity_gain=None, stale_after=None, on_rmin=None,
        on_stale="land", on_finish="land", geofence_radius=None, tolerance=None, force=args.force,
        realtime=getattr(args, "realtime", False), backend=args.backend,
        out=args.out, json=args.json, quiet=args.quiet)
    opt = options_from_args(fa, mission)
    fleet = FleetProcess(fleet_arguments(path, args.model, args.loss, args.faults, args.signing_key,
                                         args.fleet_arg, getattr(args, "autopilot", "px4")))
    opt.extra_summary = {"demo": {"fleet_model": args.model, "fleet_loss_pct": args.loss,
                                  "fleet_autopilot": getattr(args, "autopilot", "px4"),
                                  "criterion": f"final_error_max <= {opt.tolerance_m:g} m and no follower "
                                               f"distance below r_min = {mission.r_min:g} m"}}
    old = signal.getsignal(signal.SIGINT)
    try:
        fleet.start()
        opt.urls = fleet.urls_by_name()
        if not args.quiet:
            print(f"tvgf demo: built-in fleet ({len(mission.vehicles)} vehicles, model {args.model}, pid "
                  f"{fleet.pid}) on 127.0.0.1; flying {path}", file=sys.stderr if args.json else sys.stdout,
                  flush=True)
        code, summ = fly(mission, opt)
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)       # landing done: a late Ctrl-C must not leave the fleet
        fleet.stop()
        signal.signal(signal.SIGINT, old)
    if args.json:
        print(json.dumps(summ, indent=2))
    else:
        print(format_summary(summ))
    return code
