"""Start the built-in simulated fleet on a shipped mission, fly it with `tvgf fly`, print the summary.

``tvgf demo`` = the built-in fleet (``tvgf fleet --mission M``, its own process on 127.0.0.1
with ports chosen by the OS, :mod:`gcs.cli.fleet_process`) + ``tvgf fly M`` against it + a run folder. Exit 0 only when the
formation was reached: every follower's final position tracking error ||p_i - h_i,p - p_0k|| at
the end of the formation flight is at most the mission's ``flight.tolerance`` (1.0 m for
missions/demo-uav.yaml), and no distance between followers went below r_min. Ctrl-C lands the
vehicles (the bridge), then stops the fleet.

``tvgf demo --px4 DIR`` / ``--ardupilot DIR`` fly real SITL instead: N instances of the user's own
build (PX4-Autopilot/build/px4_sitl_default, SIH; ardupilot/build/sitl, ArduCopter) are started by
:mod:`gcs.cli.sitl` on 127.0.0.1, instance i being the vehicle with sysid i+1 booted on its ground
slot (the mission's sysids must be 1..N), flown by the same code path (URLs udpin:127.0.0.1:14540+i
for PX4, where instances above 9 share 14549, and tcp:127.0.0.1:5760+10i for ArduPilot; ArduCopter
is waited for up to 90 s because its EKF uses GPS only ~41 s after boot), and stopped at the end
whatever happens. Their logs are in RUN/sitl/. A DIR that is not such a build: one line, exit 2.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys

from gcs.cli.fleet_process import FleetProcess
from gcs.errors import InputError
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
    p.add_argument("--model", choices=("px4", "ideal"), default=None, help="fleet dynamics model (default px4)")
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default=None,
                   help="fleet MAVLink persona: px4 (default) or ardupilot (ArduCopter-like, flown in GUIDED)")
    p.add_argument("--loss", type=float, default=0.0, metavar="PCT", help="fleet packet loss %% (default 0)")
    p.add_argument("--faults", metavar="FILE", help="fleet fault file (sim/faults.py format)")
    p.add_argument("--signing-key", metavar="HEX|@FILE", help="sign the fleet and the bridge with this key")
    p.add_argument("--backend", choices=("pymavlink", "mavsdk"), default="pymavlink")
    p.add_argument("--force", action="store_true", help="fly even if the preflight fails (recorded)")
    p.add_argument("--realtime", action="store_true", help="the bridge at real-time priority (as tvgf fly)")
    from gcs.cli.fly import add_filter_arguments
    add_filter_arguments(p)
    p.add_argument("--out", metavar="DIR", help="run folder (default runs/MISSION-UTCSTAMP)")
    p.add_argument("--json", action="store_true", help="print summary.json instead of the text summary")
    p.add_argument("--quiet", action="store_true", help="print only the summary")
    p.add_argument("--fleet-arg", action="append", default=[], metavar="ARG",
                   help="extra argument for the fleet (repeatable, e.g. --fleet-arg=--wind=1,0)")
    g = p.add_argument_group("real SITL instead of the built-in fleet (docs/sitl.md)")
    x = g.add_mutually_exclusive_group()
    x.add_argument("--px4", metavar="DIR",
                   help="start one PX4 SITL (SIH) instance per vehicle from your build DIR "
                        "(PX4-Autopilot/build/px4_sitl_default) at the mission's homes, fly them, stop them")
    x.add_argument("--ardupilot", metavar="DIR",
                   help="the same with ArduCopter SITL from your build DIR (ardupilot/build/sitl)")
    g.add_argument("--sitl-param", action="append", default=[], metavar="NAME=VALUE",
                   help="set an autopilot parameter on every SITL instance at boot (repeatable)")
    g.add_argument("--ardupilot-defaults", metavar="FILE",
                   help="copter.parm for --ardupilot (default: next to the build, else ArduPilot's "
                        "Tools/autotest/default_params/copter.parm)")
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


#: the first HEARTBEAT to the end of the connect phase: ArduCopter's EKF uses GPS (and sends
#: LOCAL_POSITION_NED) only ~41 s after boot; PX4 SIH within ~1.5 s
SITL_CONNECT_TIMEOUT_S = {"px4": 30.0, "ardupilot": 90.0}


def sitl_kind(args) -> str | None:
    """"px4" for --px4 DIR, "ardupilot" for --ardupilot DIR, None for the built-in fleet."""
    return "px4" if getattr(args, "px4", None) else "ardupilot" if getattr(args, "ardupilot", None) else None


def sitl_from_args(args, mission, path: str, run_dir: str):
    """The SITL launcher that ``--px4`` / ``--ardupilot`` ask for (not started), with the vehicle
    names in instance order; (None, None) for the built-in fleet. InputError (exit 2) on a bad DIR
    or an option that only the built-in fleet has."""
    from gcs.cli.sitl import homes_from_mission, launcher
    autopilot = sitl_kind(args)
    if autopilot is None:                        # the built-in fleet
        if args.sitl_param or args.ardupilot_defaults:
            raise InputError("--sitl-param / --ardupilot-defaults: only with --px4 DIR or --ardupilot DIR")
        return None, None
    flag = f"--{autopilot}"
    for given, opt_name in ((args.loss, "--loss"), (args.faults, "--faults"), (args.fleet_arg, "--fleet-arg"),
                            (args.signing_key, "--signing-key"), (args.model not in (None, "px4"), "--model"),
                            (args.autopilot not in (None, autopilot), "--autopilot")):
        if given:
            raise InputError(f"{opt_name}: an option of the built-in fleet, not of {flag} (real SITL)")
    if autopilot == "px4" and args.ardupilot_defaults:
        raise InputError("--ardupilot-defaults: only with --ardupilot DIR")
    names, homes = homes_from_mission(mission, path)
    kw = {"defaults": args.ardupilot_defaults} if autopilot == "ardupilot" else {}
    sitl = launcher(autopilot, args.px4 or args.ardupilot, homes, os.path.join(run_dir, "sitl"),
                    args.sitl_param, **kw)
    sitl.check()                                 # a bad DIR is reported now, before anything starts
    return sitl, names


def run(args) -> int:
    from gcs.cli.fly import fly, format_summary, options_from_args
    path = resolve_mission(args.mission)
    mission = load_mission(path)
    autopilot = sitl_kind(args)
    fa = argparse.Namespace(
        connect=[], port_base=14540, signing_key=args.signing_key, require_signed=bool(args.signing_key),
        connect_timeout=SITL_CONNECT_TIMEOUT_S[autopilot] if autopilot else 15.0, arm_timeout=20.0,
        takeoff_timeout=60.0, land_timeout=90.0,
        rate=args.rate, duration=args.duration, altitude=args.altitude, setpoint=args.setpoint,
        max_velocity=None, max_acceleration=None, velocity_gain=None, stale_after=None, on_rmin=None,
        on_stale="land", on_finish="land", geofence_radius=None, tolerance=None, force=args.force,
        realtime=getattr(args, "realtime", False), backend=args.backend,
        filter=args.filter, filter_latency=args.filter_latency, filter_amax=args.filter_amax,
        out=args.out, json=args.json, quiet=args.quiet)
    opt = options_from_args(fa, mission)
    model = args.model or "px4"
    sitl, names = sitl_from_args(args, mission, path, opt.out_dir)
    fleet = None if sitl else FleetProcess(fleet_arguments(path, model, args.loss, args.faults, args.signing_key,
                                                           args.fleet_arg, args.autopilot or "px4"))
    criterion = (f"final_error_max <= {opt.tolerance_m:g} m and no follower distance below "
                 f"r_min = {mission.r_min:g} m")
    if sitl:
        info = {"sitl": {"autopilot": autopilot, "build": str(sitl.build), "instances": sitl.n,
                         "run_folder": str(sitl.run_dir)}, "criterion": criterion}
    else:
        info = {"fleet_model": model, "fleet_loss_pct": args.loss, "fleet_autopilot": args.autopilot or "px4",
                "criterion": criterion}
    opt.extra_summary = {"demo": info}
    say = sys.stderr if args.json else sys.stdout
    old = signal.getsignal(signal.SIGINT)
    try:
        if sitl:
            sitl.start()
            opt.urls = sitl.urls_by_name(names)
            info["sitl"]["first_heartbeat_s"] = {names[i]: round(t, 2) for i, t in sorted(sitl.ready_s.items())}
            if not args.quiet:
                print(f"tvgf demo: {sitl.name} SITL {sitl.build} ({sitl.n} instances, sysid 1..{sitl.n}, logs in "
                      f"{sitl.run_dir}) on 127.0.0.1; flying {path}", file=say, flush=True)
        else:
            fleet.start()
            opt.urls = fleet.urls_by_name()
            if not args.quiet:
                print(f"tvgf demo: built-in fleet ({len(mission.vehicles)} vehicles, model {model}, pid "
                      f"{fleet.pid}) on 127.0.0.1; flying {path}", file=say, flush=True)
        code, summ = fly(mission, opt)
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)       # landing done: a late Ctrl-C must not leave the fleet
        (sitl or fleet).stop()
        signal.signal(signal.SIGINT, old)
    if args.json:
        print(json.dumps(summ, indent=2))
    else:
        print(format_summary(summ))
    _figures(summ, sys.stderr if args.json else sys.stdout, args.quiet)
    return code


def _figures(summ: dict, say, quiet: bool) -> list:
    """The flight's figures into RUN/report (what ``tvgf report RUN --no-ideal`` draws), paths printed.
    A flight that never reached its formation has none; a failure to draw never changes the exit status."""
    from gcs.report import flight_figures
    run = summ.get("run_folder")
    if not run:
        return []
    try:
        files = flight_figures(run)
    except InputError as exc:
        if not quiet:
            print(f"  figures: none ({str(exc).split(': ', 1)[-1]})", file=say)
        return []
    except Exception as exc:            # noqa: BLE001 - the flight is over; its figures are a bonus
        print(f"  figures: not drawn ({type(exc).__name__}: {exc}); try tvgf report {run}", file=say)
        return []
    if not quiet:
        print("  figures (tvgf report RUN adds the ideal simulation):", file=say)
        for f in files:
            print(f"    {f}", file=say)
    return files
