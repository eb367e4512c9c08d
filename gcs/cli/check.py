"""``tvgf check MISSION``: the preflight certificate of a mission (report or ``--json``); exit 0 when
every gating check passes, 1 when one fails, 2 for an unusable file. ``--rate``, ``--delay-ticks`` and
``--latency`` describe the loop that flies; ``--shards A=G1,G3;B=G2`` (the partition of ``tvgf fly
--shards``, parsed by :class:`gcs.bridge.share.Partition`; default the mission's ``flight.shards``) with
``--share-latency-ms`` (default the mission's ``flight.share_latency_ms``, 50) certifies it with the
neighbour terms across shards using shared data up to latency + one period old; by default it is the one `tvgf fly`'s preflight certifies
(:func:`gcs.mavlink.modes.loop_to_certify`: the mission's flight.loop and flight.rate with the
``--autopilot``'s measured response; a mission without a flight section: one tick of delay). The
report starts with the verdict; ``--verbose`` adds the design block and the column legend. A
``--horizon`` beyond the mission's is validated like the mission's own (:mod:`gcs.mission.horizon`)."""
from __future__ import annotations

import argparse
import json

from gcs.errors import EXIT_FAIL, EXIT_OK, InputError
from gcs.jsonable import json_default
from gcs.mavlink.modes import Autopilot, loop_to_certify
from gcs.mission.horizon import check_horizon
from gcs.mission.limits import MAX_HORIZON_S
from gcs.mission.loader import load_mission
from gcs.preflight.check import run_check
from gcs.preflight.text import format_report


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("mission", help="mission YAML file")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the report")
    p.add_argument("--horizon", type=float, default=None, help="seconds for the time-dependent checks (default: mission's)")
    p.add_argument("--rate", type=float, default=None,
                   help="Hz of the flown loop to certify (default: the mission's flight.rate; given, it gates)")
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4",
                   help="whose measured response to setpoints the certified loop assumes (default px4; "
                        "`tvgf fly` learns it from the vehicles' HEARTBEATs)")
    p.add_argument("--delay-ticks", type=float, default=None,
                   help="periods between a measurement and the application of its input (default: as "
                        "`tvgf fly` flies the mission's flight.loop: measured 1, reference 0)")
    p.add_argument("--latency", type=float, default=None,
                   help="extra latency in s (default: the autopilot's response delay for the measured loop)")
    p.add_argument("--shards", metavar="A=G1,G2;B=G3", default=None,
                   help="certify the loop of a sharded flight (`tvgf fly --shards`, the same partition by groups; "
                        "default the mission's flight.shards): the neighbour terms across shards use shared data "
                        "up to --share-latency-ms + one period old")
    p.add_argument("--share-latency-ms", metavar="MS", default=None,
                   help="worst-case transport latency of the shared states between shards, ms (default the "
                        "mission's flight.share_latency_ms, 50, as tvgf fly --shard); only with --shards or a "
                        "mission with flight.shards")
    p.add_argument("--verbose", "-v", action="store_true",
                   help="also print the design (P, K, gamma, D of Algorithm 1) and the group columns' legend")


def run(args) -> int:
    if args.horizon is not None and not args.horizon > 0:
        raise InputError("--horizon: expected a positive number of seconds")
    if args.horizon is not None and not args.horizon <= MAX_HORIZON_S:
        raise InputError(f"--horizon: {args.horizon:g} s is above the limit of {MAX_HORIZON_S:g} s")
    if args.rate is not None and not 0 < args.rate <= 1000:
        raise InputError("--rate: expected a rate in Hz in (0, 1000]")
    for name, v in (("--delay-ticks", args.delay_ticks), ("--latency", args.latency)):
        if v is not None and not 0 <= v <= 1000:
            raise InputError(f"{name}: expected a non-negative number (at most 1000)")
    ms = load_mission(args.mission)
    share_latency_s = _share_latency(args, ms)
    if args.horizon is not None and args.horizon != ms.horizon:
        check_horizon(ms, args.horizon, "--horizon")
    # the loop `tvgf fly` would certify for this mission (gcs.mavlink.modes.loop_to_certify)
    response = Autopilot(args.autopilot).response if ms.flight_given else None
    shard_of = None
    spec = args.shards if args.shards is not None else ms.shards_spec     # --shards, else flight.shards
    if spec is not None:             # the partition parser of `tvgf fly --shards` (gcs.bridge.share.Partition)
        from gcs.bridge.share import Partition
        part = Partition.of_mission(spec, ms)
        shard_of = [part.owner[a] for a in ms.top.follower_names]
    loop = loop_to_certify(ms.flight.loop, float(ms.flight.rate), response, ms.r_min, shard_of=shard_of,
                           share_latency_s=share_latency_s)
    if args.delay_ticks is not None or args.latency is not None:     # a loop given by hand: no margin
        loop = {k: v for k, v in loop.items() if k in ("shard_of", "share_latency_s")} | {
            "delay_ticks": 1.0 if args.delay_ticks is None else args.delay_ticks,
            "latency_s": 0.0 if args.latency is None else args.latency}
    loop.pop("rate_hz", None)
    rep = run_check(ms, horizon=args.horizon, rate_hz=args.rate, **loop)
    if args.json:
        print(json.dumps(rep.to_json(), indent=2, default=json_default))
    else:
        print(format_report(rep, verbose=args.verbose))
    return EXIT_OK if rep.ok else EXIT_FAIL


def _share_latency(args, ms) -> float:
    """--share-latency-ms as seconds; not given: the mission's flight.share_latency_ms (default 50 ms,
    what `tvgf fly --shard` certifies), 0 for a mission flown in one process. InputError naming the
    option."""
    raw = args.share_latency_ms
    sharded = args.shards is not None or bool(ms.shards)
    if raw is None:
        return float(ms.flight.share_latency_ms) / 1e3 if sharded else 0.0
    if not sharded:
        raise InputError("--share-latency-ms: only with --shards NAME=GROUP,GROUP;NAME=GROUP (or a mission "
                         "with flight.shards)")
    try:
        ms = float(raw)
    except ValueError:
        raise InputError(f"--share-latency-ms {raw!r}: expected a number of milliseconds") from None
    if not 0 <= ms <= 60_000:
        raise InputError(f"--share-latency-ms {raw!r}: expected a latency in ms in [0, 60000]")
    return ms / 1e3
