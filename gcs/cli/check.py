"""``tvgf check MISSION``: the preflight certificate of a mission (report or ``--json``); exit 0 when
every check passes, 1 when one fails, 2 for an unusable file."""
from __future__ import annotations

import argparse
import json

from gcs.errors import EXIT_FAIL, EXIT_OK, InputError
from gcs.jsonable import json_default
from gcs.mission.loader import load_mission
from gcs.preflight.check import run_check
from gcs.preflight.text import format_report


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("mission", help="mission YAML file")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the report")
    p.add_argument("--horizon", type=float, default=None, help="seconds for the time-dependent checks (default: mission's)")


def run(args) -> int:
    if args.horizon is not None and not args.horizon > 0:
        raise InputError("--horizon: expected a positive number of seconds")
    ms = load_mission(args.mission)
    rep = run_check(ms, horizon=args.horizon)
    if args.json:
        print(json.dumps(rep.to_json(), indent=2, default=json_default))
    else:
        print(format_report(rep))
    return EXIT_OK if rep.ok else EXIT_FAIL
