"""Fly a mission over MAVLink: preflight, arm, takeoff, offboard, protocol (6) per follower, land.

``tvgf fly MISSION`` connects to every vehicle of the mission (default: PX4 SITL ports, the
vehicle with system id s on ``udpin:127.0.0.1:(14540 + s - 1)``), runs the preflight on the
measured states, flies the formation and writes a run folder (see gcs/bridge/records.py).
Exit status: 0 formation reached (final tracking error <= tolerance, no distance below r_min),
1 preflight failed / flight aborted / formation not reached, 2 bad input, 130 interrupted.

Sharded (issue 12, docs/sharding.md): ``tvgf fly MISSION --shard A --shards "A=G1,G3;B=G2"
--share-listen tcp/127.0.0.1:7447`` (and ``--share-connect`` in the other shard) flies only shard
A's groups and exchanges the agents' shared states and the phases with the other shards over Zenoh.
A shard that misses a phase barrier for ``--barrier-timeout`` s ends this one: exit 1, its vehicles
landed, the reason naming the missing shard. A mission with a ``flight.shards`` section names the
partition and the endpoints itself: ``tvgf fly MISSION --shard A`` then needs nothing else (each
shard listens on its own ``listen`` endpoints and connects to those of the shards listed before it).
"""
from __future__ import annotations

import argparse
import asyncio
import datetime as _dt
import json
import os
import re
import sys

from gcs.bridge.flight import Flight
from gcs.bridge.link import LinkError, check_url
from gcs.bridge.options import FlyOptions, ShardOptions
from gcs.cli import interrupts
from gcs.errors import InputError
from gcs.mavlink.signing import parse_key
from gcs.mission.loader import load_mission

DEFAULT_PORT_BASE = 14540



def _lead(text: str):
    """--setpoint-lead: "auto" or seconds in [0, 1] (finite)."""
    if text == "auto":
        return "auto"
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds in [0, 1] or auto, got {text!r}") from None
    if not (0.0 <= x <= 1.0):
        raise argparse.ArgumentTypeError(f"expected seconds in [0, 1] or auto, got {text!r}")
    return x

def add_arguments(p: argparse.ArgumentParser, agent: bool = False) -> argparse.ArgumentParser:
    """The options of ``tvgf fly``; ``agent``: those of ``tvgf agent`` (gcs.cli.agent), the same options with
    ``--agent NAME`` (required) instead of ``--shard NAME``."""
    p.add_argument("mission", help="mission YAML file")
    g = p.add_argument_group("connection")
    g.add_argument("--connect", action="append", default=[], metavar="[AGENT|SYSID=]URL",
                   help="pymavlink URL for one vehicle (AGENT=URL or SYSID=URL) or, without '=', for all "
                        "vehicles not given otherwise (one shared link); repeatable. Default: the mission's "
                        "url, else udpin:127.0.0.1:(PORT_BASE + sysid - 1)")
    g.add_argument("--port-base", type=int, default=DEFAULT_PORT_BASE,
                   help="default UDP port of sysid 1 (PX4 SITL instance 0), default 14540")
    g.add_argument("--backend", choices=("pymavlink", "mavsdk"), default="pymavlink",
                   help="MAVLink transport (default pymavlink; mavsdk drives the loop through MAVSDK's offboard plugin)")
    g.add_argument("--signing-key", metavar="HEX|@FILE",
                   help="MAVLink 2 signing key (overrides flight.signing_key; never printed)")
    g.add_argument("--require-signed", action="store_true", help="with a key: ignore unsigned telemetry")
    g.add_argument("--forward", action="append", default=[], metavar="URL",
                   help="relay every vehicle's traffic to a ground station such as QGroundControl (udpout:HOST:PORT, "
                        "e.g. udpout:127.0.0.1:14550; repeatable), as MAVProxy's --out")
    g.add_argument("--connect-timeout", type=float, default=60.0, metavar="S",
                   help="s to wait for every vehicle (ArduCopter's EKF needs ~40 s after boot; default 60)")
    g.add_argument("--arm-timeout", type=float, default=30.0, metavar="S")
    g.add_argument("--takeoff-timeout", type=float, default=60.0, metavar="S")
    g.add_argument("--land-timeout", type=float, default=90.0, metavar="S")
    f = p.add_argument_group("flight (defaults from the mission's flight section)")
    f.add_argument("--rate", type=float, metavar="HZ", help="formation loop rate, <= 50 (mission default 20)")
    f.add_argument("--duration", type=float, metavar="S", help="seconds of formation flight")
    f.add_argument("--altitude", type=float, metavar="M", help="formation plane, m above the origin")
    f.add_argument("--setpoint", choices=("accel", "velocity", "pva"))
    f.add_argument("--max-velocity", type=float, metavar="M/S")
    f.add_argument("--max-acceleration", type=float, metavar="M/S2")
    f.add_argument("--velocity-gain", type=float, default=None, metavar="1/S",
                   help="velocity mode: the vehicle's horizontal velocity-loop gain k_v (default: the autopilot's "
                        "default, PX4 MPC_XY_VEL_P_ACC 1.8, ArduCopter PSC_VELXY_P 2.0)")
    f.add_argument("--loop", choices=("measured", "reference"),
                   help="protocol (6) on the measured states (the paper's loop) or on the agents' reference states "
                        "tracked by each autopilot (default: the mission's flight.loop)")
    f.add_argument("--entry", action=argparse.BooleanOptionalAction, default=None,
                   help="after takeoff fly every vehicle to its slot for t = 0 on altitude layers (default: the "
                        "mission's flight.entry, on)")
    f.add_argument("--assignment", choices=("named", "auto"),
                   help="auto: match vehicles to the agents' slots by distance (default: the mission's, named)")
    f.add_argument("--vehicle-drag", type=float, default=None, metavar="1/S",
                   help="accel mode: the vehicle's own linear drag d (v' = a_sp - d v), cancelled by the bridge "
                        "(default: measured per autopilot, PX4 SIH 1, ArduCopter 0)")
    f.add_argument("--setpoint-lead", type=_lead, default=None, metavar="S|auto",
                   help="reference loop: send the reference this far ahead. auto (the default with pva): start "
                        "from the autopilot's measured lead (PX4 0.3, ArduCopter 0.05) and estimate each vehicle's "
                        "lag in flight from the setpoints sent and the positions measured; S: a fixed lead "
                        "(the default of the accel and velocity setpoints: the autopilot's)")
    f.add_argument("--stale-after", type=float, metavar="S", help="telemetry/neighbour age limit")
    f.add_argument("--on-rmin", choices=("hold", "warn", "land"))
    f.add_argument("--on-stale", choices=("land", "hold"), default="land",
                   help="what a vehicle with stale telemetry is told to do (default land); its group holds")
    f.add_argument("--on-finish", choices=("land", "hold"))
    f.add_argument("--geofence-radius", type=float, metavar="M")
    f.add_argument("--tolerance", type=float, metavar="M", help="final tracking error for 'formation reached'")
    f.add_argument("--force", action="store_true",
                   help="fly even if the preflight fails (recorded in the run folder; voids every guarantee)")
    add_filter_arguments(f)
    f.add_argument("--realtime", action="store_true",
                   help="run at real-time priority (SCHED_RR 10) so other processes cannot delay a tick; needs "
                        "root, CAP_SYS_NICE or an rtprio limit (refused: normal priority, logged)")
    sh = p.add_argument_group("shards (issue 12: one mission flown by several tvgf fly processes over Zenoh)")
    if agent:
        sh.add_argument("--agent", dest="shard", metavar="FOLLOWER", required=True,
                        help="the follower this process flies (named FOLLOWER=@onboard in --shards)")
        p.set_defaults(onboard=True)
    else:
        sh.add_argument("--shard", metavar="NAME", help="fly only this shard's groups (the mission's flight.shards, "
                        "or --shards and an endpoint)")
    sh.add_argument("--shards", metavar="A=G1,G2;B=G3",
                    help="the partition by groups: every group of the mission in exactly one shard; the first "
                         "shard named coordinates the common formation start t0; FOLLOWER=@onboard: that follower "
                         "flies in its own process (tvgf agent). The same in every process. Default: the "
                         "mission's flight.shards (with their endpoints); given, it replaces them")
    sh.add_argument("--share-listen", action="append", default=[], metavar="tcp/127.0.0.1:PORT",
                    help="Zenoh endpoint this shard listens on (repeatable; loopback only unless --share-key)")
    sh.add_argument("--share-connect", action="append", default=[], metavar="tcp/127.0.0.1:PORT",
                    help="Zenoh endpoint of another shard to connect to (repeatable; loopback only unless "
                         "--share-key)")
    sh.add_argument("--share-key", metavar="HEX|@FILE",
                    help="32-byte key every process of the flight shares: each shared sample is signed "
                         "(HMAC-SHA256) and every unsigned or wrongly signed one dropped; allows endpoints "
                         "other than 127.0.0.1 (never printed)")
    sh.add_argument("--barrier-timeout", type=float, default=None, metavar="S",
                    help="s a phase barrier waits for the other shards before this shard lands its vehicles and "
                         "exits 1 (default 60)")
    sh.add_argument("--share-latency-ms", type=float, default=None, metavar="MS",
                    help="worst-case latency of shared states the preflight certifies the loop with (cross-shard "
                         "z_j up to this + one period old; default the mission's flight.share_latency_ms, 50, "
                         "as tvgf check)")
    sh.add_argument("--share-batch", action="store_true",
                    help="one Zenoh sample per shard and tick with all its agents (every shard must say the same)")
    o = p.add_argument_group("output")
    o.add_argument("--out", metavar="DIR", help="run folder (default runs/MISSION-UTCSTAMP)")
    o.add_argument("--json", action="store_true", help="print summary.json on stdout (progress on stderr)")
    o.add_argument("--quiet", action="store_true", help="print only the summary")
    return p


def add_filter_arguments(g) -> None:
    """The runtime safety filter's options (the names of ``tvgf simulate``'s; on by default here)."""
    g.add_argument("--filter", action=argparse.BooleanOptionalAction, default=True,
                   help="the runtime CBF safety filter between u_i and the setpoint on every tick (default on; "
                   "--no-filter turns it off, recorded in events.jsonl and summary.json as an unsafe choice)")
    g.add_argument("--filter-latency", type=float, default=None, metavar="S",
                   help="latency margin of the filter in s (default: the delay the preflight certifies for the "
                   "flown loop, at least the autopilot's acceleration response delay, PX4 0.2 s)")
    g.add_argument("--filter-amax", type=float, default=None, metavar="M/S2",
                   help="acceleration limit of the filter in m/s^2 (default the flight's max acceleration)")


def _filter_options(args) -> dict:
    lat, amax = getattr(args, "filter_latency", None), getattr(args, "filter_amax", None)
    if lat is not None and not (lat >= 0 and lat < 10):
        raise InputError(f"--filter-latency: expected a number of s in [0, 10), got {lat}")
    _positive("--filter-amax", amax)
    return {"safety_filter": bool(getattr(args, "filter", True)), "filter_latency_s": lat, "filter_amax_m_s2": amax}


def _positive(name: str, v, hi=None):
    if v is None:
        return
    if not (v > 0) or v != v or (hi is not None and v > hi):
        raise InputError(f"{name}: expected a number > 0{f' and <= {hi:g}' if hi else ''}, got {v}")


def resolve_urls(mission, connect: list[str], port_base: int) -> dict[str, str]:
    """agent name -> URL from --connect, the mission, and the PX4 SITL default."""
    by_agent = {v.agent: v for v in mission.vehicles}
    by_sysid = {str(v.sysid): v for v in mission.vehicles}
    explicit, shared = {}, None
    for c in connect:
        m = re.match(r"^([A-Za-z0-9_.-]+)=(.+)$", c)
        if m and not c.startswith(("udp", "tcp", "/dev")):
            who, url = m.group(1), m.group(2)
            v = by_agent.get(who) or by_sysid.get(who)
            if who not in by_agent and sum(str(x.sysid) == who for x in mission.vehicles) > 1:
                raise InputError(f"--connect {c}: system id {who} is used on several networks (urls); "
                                 "give the agent's name")
            if v is None:
                raise InputError(f"--connect {c}: '{who}' is not an agent name or system id of the mission "
                                 f"(vehicles: {', '.join(f'{x.agent}={x.sysid}' for x in mission.vehicles)})")
            explicit[v.agent] = url
        else:
            if shared is not None:
                raise InputError(f"--connect {c}: only one URL without AGENT= may be given (shared link)")
            shared = c
    if not 1 <= port_base <= 65535:
        raise InputError(f"--port-base: expected a UDP port, got {port_base}")
    urls = {}
    for v in mission.vehicles:
        url = explicit.get(v.agent) or shared or v.url or f"udpin:127.0.0.1:{port_base + v.sysid - 1}"
        try:
            check_url(url)
        except LinkError as exc:
            raise InputError(f"vehicle {v.agent} (sysid {v.sysid}): {exc}") from None
        if url.startswith("udp") and int(url.rsplit(":", 1)[1]) > 65535:
            raise InputError(f"vehicle {v.agent} (sysid {v.sysid}): URL '{url}': expected PORT in 1..65535")
        urls[v.agent] = url
    return urls


def shard_options(args, mission) -> ShardOptions | None:
    """The --shard options checked against the mission (InputError, exit 2, naming the option)."""
    name = getattr(args, "shard", None)
    spec = getattr(args, "shards", None)
    listen = list(getattr(args, "share_listen", None) or [])
    connect = list(getattr(args, "share_connect", None) or [])
    timeout = getattr(args, "barrier_timeout", None)
    batch = bool(getattr(args, "share_batch", False))
    latency_ms = getattr(args, "share_latency_ms", None)
    key_text = getattr(args, "share_key", None)
    onboard = bool(getattr(args, "onboard", False))       # tvgf agent: --agent NAME
    opt = "--agent" if onboard else "--shard"
    if name is None:
        given = [o for o, v in (("--shards", spec), ("--share-listen", listen), ("--share-connect", connect),
                                ("--barrier-timeout", timeout), ("--share-batch", batch),
                                ("--share-latency-ms", latency_ms is not None), ("--share-key", key_text)) if v]
        if given:
            raise InputError(f"{given[0]}: only with --shard NAME")
        return None
    source, where = "--shards", None          # where: the endpoints came from the mission
    if not spec and mission.shards:          # the mission's flight.shards: the partition and the endpoints
        spec, source = mission.shards_spec, "flight.shards"
        me = mission.shard(name)
        if me is None:
            raise InputError(f"{opt} {name}: not one of the mission's shards (flight.shards: "
                             f"{', '.join(s.name for s in mission.shards)})")
        if not (listen or connect):          # given on the command line, they replace the mission's
            listen, connect = list(me.listen), list(me.connect)
            where = f"flight.shards: {name}'s"
    if not spec:
        raise InputError(f"{opt} {name}: needs --shards NAME=GROUP,GROUP;NAME=GROUP (the partition by groups) "
                         "or a flight.shards section in the mission")
    from gcs.bridge.share import ONBOARD, Partition, _check_name, _endpoints
    _check_name(opt, name)
    part = Partition.of_mission(spec, mission)
    if onboard and name not in part.onboard:
        add = ("give its shard onboard: true" if source == "flight.shards"
               else f"add ;{name}={ONBOARD}, the same in every process")
        raise InputError(f"--agent {name}: {source} does not name it an onboard agent ({add})")
    if not onboard and name in part.onboard:
        raise InputError(f"--shard {name}: an onboard agent in {source} ({name}={ONBOARD}): run it with "
                         f"tvgf agent MISSION --agent {name}")
    if name not in part.shards:
        raise InputError(f"--shard {name}: not one of the shards of {source} ({', '.join(part.shards)})")
    from gcs.mavlink.signing import parse_key
    key = None if key_text is None else parse_key(key_text, "--share-key")
    _endpoints(f"{where} listen" if where else "--share-listen", listen, signed=key is not None)
    _endpoints(f"{where} connect" if where else "--share-connect", connect, signed=key is not None)
    if len(part.shards) > 1 and not (listen or connect):
        raise InputError(f"{opt}: needs --share-listen or --share-connect tcp/127.0.0.1:PORT to reach the other "
                         "shards")
    _positive("--barrier-timeout", timeout, 3600)
    if latency_ms is not None and not (0 <= latency_ms <= 10000):
        raise InputError(f"--share-latency-ms: expected a number of ms in [0, 10000], got {latency_ms}")
    if (getattr(args, "assignment", None) or getattr(mission.flight, "assignment", "named")) == "auto":
        raise InputError(f"--assignment auto: not with {opt} (a shard flies the vehicles of its own groups)")
    return ShardOptions(name=name, spec=spec, listen=tuple(listen), connect=tuple(connect),
                        barrier_timeout_s=60.0 if timeout is None else float(timeout), batch=batch,
                        share_latency_s=(float(mission.flight.share_latency_ms) if latency_ms is None
                                         else float(latency_ms)) / 1000.0, key=key, source=source)


def options_from_args(args, mission) -> FlyOptions:
    fl = mission.flight
    shard = shard_options(args, mission)
    _positive("--rate", args.rate, 50)
    for nm in ("duration", "altitude", "max_velocity", "max_acceleration", "stale_after", "geofence_radius",
               "tolerance", "velocity_gain", "connect_timeout", "arm_timeout", "takeoff_timeout", "land_timeout"):
        _positive("--" + nm.replace("_", "-"), getattr(args, nm))
    key = None
    src = args.signing_key or fl.signing_key
    if src:
        key = parse_key(src, "--signing-key" if args.signing_key else f"{mission.path}: flight.signing_key",
                        base_dir=os.path.dirname(os.path.abspath(mission.path)))
    if args.require_signed and key is None:
        raise InputError("--require-signed: needs a signing key (--signing-key or flight.signing_key)")
    loop = getattr(args, "loop", None) or getattr(fl, "loop", "measured")
    setpoint = args.setpoint or fl.setpoint
    if setpoint == "pva" and loop != "reference":
        raise InputError("--setpoint pva: tracks the agents' reference states; needs --loop reference "
                         "(or flight.loop: reference)")
    lead = getattr(args, "setpoint_lead", None)
    if lead == "auto" and setpoint != "pva":
        raise InputError(f"--setpoint-lead auto: estimates the lag of position setpoints; needs --setpoint pva "
                         f"(this flight: {setpoint})")
    urls = resolve_urls(mission, args.connect, args.port_base)
    out = args.out or os.path.join("runs", f"{mission.name}-{_dt.datetime.now(_dt.timezone.utc):%Y%m%dT%H%M%SZ}"
                                   + (f"-{shard.name}" if shard else ""))
    pick = lambda a, b: a if a is not None else b   # noqa: E731
    return FlyOptions(
        urls=urls, out_dir=out, rate_hz=pick(args.rate, fl.rate), duration_s=pick(args.duration, fl.duration),
        altitude_m=pick(args.altitude, fl.altitude), setpoint=pick(args.setpoint, fl.setpoint),
        max_velocity_m_s=pick(args.max_velocity, fl.max_velocity),
        max_acceleration_m_s2=pick(args.max_acceleration, fl.max_acceleration),
        geofence_radius_m=pick(args.geofence_radius, fl.geofence_radius), warn_margin_m=fl.warn_margin,
        stale_after_s=pick(args.stale_after, fl.stale_after), on_rmin=pick(args.on_rmin, fl.on_rmin),
        on_finish=pick(args.on_finish, fl.on_finish), on_stale=args.on_stale,
        tolerance_m=pick(args.tolerance, fl.tolerance), force=args.force, key=key,
        require_signed=args.require_signed, connect_timeout_s=args.connect_timeout,
        arm_timeout_s=args.arm_timeout, takeoff_timeout_s=args.takeoff_timeout, land_timeout_s=args.land_timeout,
        velocity_gain_per_s=args.velocity_gain, realtime=getattr(args, "realtime", False),
        loop=pick(getattr(args, "loop", None), getattr(fl, "loop", "measured")),
        entry=pick(getattr(args, "entry", None), getattr(fl, "entry", True)),
        assignment=pick(getattr(args, "assignment", None), getattr(fl, "assignment", "named")),
        vehicle_drag_per_s=getattr(args, "vehicle_drag", None),
        setpoint_lead_s=None if lead in (None, "auto") else lead,
        adaptive_lead=lead == "auto" or (lead is None and setpoint == "pva"),
        backend=getattr(args, "backend", "pymavlink"), forward=tuple(getattr(args, "forward", []) or ()),
        shard=shard, quiet=args.quiet, json_out=args.json, **_filter_options(args))


def format_summary(s: dict) -> str:
    def f(x, unit=""):
        return "-" if x is None else (f"{x:.3g}{unit}" if isinstance(x, float) else f"{x}{unit}")
    if "final_position_error_max" not in s:     # interrupted before the flight's handlers (:func:`fly`)
        armed = s.get("armed_at_end") or []
        return (f"flight {s['mission']}: {s['status']} in the {s.get('phase', 'startup')} phase, before the "
                f"flight started; {'armed: ' + ', '.join(armed) if armed else 'nothing armed'}\n"
                f"  run folder: {s['run_folder']}")
    lines = [f"flight {s['mission']}: {s['status']}; formation {'REACHED' if s['formation_reached'] else 'NOT reached'} "
             f"(final position error max {f(s['final_position_error_max'], ' m')} vs tolerance {s['tolerance']:g} m; "
             f"r_min {s['r_min']:g} m)"]
    md = s["min_distance"]
    for g, m in md.get("groups", {}).items():
        pair = f"{m['a']}-{m['b']}" if m.get("a") else "-"
        lines.append(f"  group {g:<6} min distance {f(m['value'], ' m')} ({pair} at t={f(m['t'], ' s')}), "
                     f"below r_min {s['time_below_rmin'].get(g, 0):.2f} s, final error {f(s['final_error_group'].get(g), ' m')}")
    b = md.get("between_groups")
    if b and b.get("value") is not None:
        lines.append(f"  between groups min distance {f(b['value'], ' m')} ({b['a']}-{b['b']} at t={f(b['t'], ' s')})")
    lk, lp = s["link"], s["loop"]
    lines.append(f"  link: {lk['messages_received']} messages received, {lk['messages_lost']} lost "
                 f"({100 * lk['loss_fraction']:.1f} %), {lk['setpoints_sent']} setpoints, largest setpoint gap "
                 f"{1000 * lk['setpoint_gap_max']:.0f} ms{', signed' if lk['signed'] else ''}")
    lines.append(f"  loop: {lp['ticks']} ticks, period p50 {f(lp['period_p50'] and 1000 * lp['period_p50'], ' ms')} "
                 f"p99 {f(lp['period_p99'] and 1000 * lp['period_p99'], ' ms')} (nominal {1000 * lp['nominal']:.0f} ms)")
    clipped = sum(s["clipped_ticks"].values())
    if clipped:
        lines.append(f"  clipped setpoints: {clipped} tick(s) ({s['clipping_note']})")
    sf = s.get("safety_filter") or {}
    if sf.get("enabled") and sf.get("ticks"):
        ft = sf.get("filter_time_s") or {}
        lines.append(f"  safety filter: active on {sf['ticks_active']} of {sf['ticks']} ticks "
                     f"(largest correction {sf['max_correction_m_s2']:.3g} m/s^2, slack on {sf['ticks_with_slack']} "
                     f"ticks), {f(ft.get('p50') and 1000 * ft['p50'], ' ms')} per tick")
    elif sf.get("enabled") is False:
        lines.append("  safety filter OFF (--no-filter): no run-time separation guarantee")
    pre = [x for x in s["forced"] if x != "safety filter off"]
    if pre:
        lines.append(f"  PREFLIGHT OVERRIDDEN with --force: {', '.join(pre)}")
    for fs in s["failsafes"]:
        lines.append(f"  failsafe at t={f(fs['t'], ' s')}: {fs['vehicle'] or ''} {fs['reason']}")
    sd = s.get("shard")
    if sd:
        ck = "; ".join(f"{p} skew {f(c.get('skew'), ' s')} one-way min {f(c.get('one_way_min'), ' s')}"
                       for p, c in (sd.get("clock") or {}).items())
        age = sd.get("remote_age_s") or {}
        lines.append(f"  shard {sd['name']} of {', '.join(sd['shards'])}: t0 {sd.get('t0_wall') or 0:.3f} "
                     f"({sd.get('t0_source', '-')}); remote data age p50 {f(age.get('p50'), ' s')} "
                     f"p99 {f(age.get('p99'), ' s')} (certified {f(age.get('certified'), ' s')}, "
                     f"{age.get('over_certified', 0)} older); {ck or 'no clock samples'}")
        for nm, d in (sd.get("stale_rule") or {}).items():
            lines.append(f"  stale rule: {nm} dropped {', '.join(d['groups'])} from t={f(d['first_t'], ' s')} "
                         f"({d['ticks']} ticks)")
    if s.get("error"):
        lines.append(f"  error: {s['error']}")
    lines.append(f"  run folder: {s['run_folder']}")
    return "\n".join(lines)


def fly(mission, opt: FlyOptions) -> tuple[int, dict]:
    """Fly ``mission`` with ``opt``; returns (exit code, summary dict). A signal before the flight's
    own handlers are in place still leaves a run folder with a summary (status interrupted, 130), and
    one that was swallowed on the way (:mod:`gcs.cli.interrupts`) is handled by the flight at once."""
    flight = None
    try:
        flight = Flight(mission, opt)
        code = asyncio.run(flight.fly(early_signal=interrupts.received))
        return code, flight.status
    except KeyboardInterrupt:
        os.makedirs(opt.out_dir, exist_ok=True)
        path = os.path.join(opt.out_dir, "summary.json")
        if not os.path.exists(path) or flight is None or flight.status is None:
            summ = {"mission": mission.name, "status": "interrupted", "exit_code": 130, "formation_reached": False,
                    "phase": getattr(flight, "phase", "startup"), "landing_confirmed": False,
                    "armed_at_end": [v.name for v in getattr(flight, "vehicles", []) if v.armed],
                    "run_folder": os.path.abspath(opt.out_dir)}
            with open(path, "w") as fh:
                json.dump(summ, fh, indent=2)
            return 130, summ
        return 130, flight.status


def run(args) -> int:
    mission = load_mission(args.mission)
    opt = options_from_args(args, mission)
    code, summ = fly(mission, opt)
    if args.json:
        print(json.dumps(summ, indent=2))
    else:
        print(format_summary(summ))
    if summ.get("error"):
        print(f"tvgf {getattr(args, 'command', None) or 'fly'}: {summ['error']}", file=sys.stderr)
    return code
