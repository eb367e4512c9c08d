"""``tvgf check MISSION``: the preflight certificate of a mission (report or ``--json``); exit 0 when
every gating check passes, 1 when one fails, 2 for an unusable file. ``--rate``, ``--delay-ticks`` and
``--latency`` describe the loop that flies (default: flight.rate, the bridge's one-tick delay). The
report starts with the verdict; ``--verbose`` adds the design block and the column legend. A
``--horizon`` beyond the mission's is validated like the mission's own (:mod:`gcs.mission.horizon`)."""
from __future__ import annotations

import argparse
import json

from gcs.errors import EXIT_FAIL, EXIT_OK, InputError
from gcs.jsonable import json_default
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
    p.add_argument("--delay-ticks", type=float, default=1.0,
                   help="periods between a measurement and the application of its input (default 1, the bridge's)")
    p.add_argument("--latency", type=float, default=0.0, help="extra transport latency in s (default 0)")
    p.add_argument("--verbose", "-v", action="store_true",
                   help="also print the design (P, K, gamma, D of Algorithm 1) and the group columns' legend")


def run(args) -> int:
    if args.horizon is not None and not args.horizon > 0:
        raise InputError("--horizon: expected a positive number of seconds")
    if args.horizon is not None and not args.horizon <= MAX_HORIZON_S:
        raise InputError(f"--horizon: {args.horizon:g} s is above the limit of {MAX_HORIZON_S:g} s")
    if args.rate is not None and not 0 < args.rate <= 1000:
        raise InputError("--rate: expected a rate in Hz in (0, 1000]")
    if not (args.delay_ticks >= 0 and args.latency >= 0):
        raise InputError("--delay-ticks, --latency: expected non-negative numbers")
    ms = load_mission(args.mission)
    if args.horizon is not None and args.horizon != ms.horizon:
        check_horizon(ms, args.horizon, "--horizon")
    rep = run_check(ms, horizon=args.horizon, rate_hz=args.rate, delay_ticks=args.delay_ticks, latency_s=args.latency)
    if args.json:
        print(json.dumps(rep.to_json(), indent=2, default=json_default))
    else:
        print(format_report(rep, verbose=args.verbose))
    return EXIT_OK if rep.ok else EXIT_FAIL
