"""The ``tvgf`` console script: check, simulate, fleet, fly, demo, report.

Exit status: 0 success, 1 a check (or the flight's success criterion) failed,
2 unusable input (one line on stderr naming the file/field/vehicle, no traceback),
130 interrupted.
"""
from __future__ import annotations

import argparse
import importlib
import json
import sys

import numpy as np

from .mission import MissionError
from .runlog import json_default

EXIT_OK, EXIT_FAIL, EXIT_INPUT = 0, 1, 2


class InputError(Exception):
    """Bad user input outside a mission file (an option, a URL, a run folder): exit 2."""


# ----------------------------------------------------------------------------- check
def _fmt_matrix(a: np.ndarray) -> str:
    a = np.atleast_2d(a)
    return "\n".join("    [" + "  ".join(f"{v:9.4f}" for v in row) + "]" for row in a)


def format_report(rep) -> str:
    """The human-readable `tvgf check` report."""
    ms = rep.mission
    lines = [f"mission {ms.name} ({ms.path}): {ms.top.M} followers in {ms.top.N} groups, "
             f"n={ms.dyn.n}, m={ms.dyn.m}, preset {ms.dyn.preset}, r_min={ms.r_min:g} m, "
             f"horizon {(ms.horizon if getattr(rep, 'horizon', None) is None else rep.horizon):g} s",
             "", f"{'check':<20} {'result':<6} detail", f"{'-' * 20} {'-' * 6} {'-' * 50}"]
    for c in rep.checks:
        lines.append(f"{c.id:<20} {'ok' if c.ok else 'FAIL':<6} {c.detail}")
    d = rep.design
    if d is not None:
        lines += ["", "design (Algorithm 1):", "  P (Riccati (9)) =", _fmt_matrix(d.P),
                  "  K = -gamma B^T P =", _fmt_matrix(d.K),
                  f"  gamma = {d.gamma:.6g}   D = diag({', '.join(f'{v:.4g}' for v in d.D[:12])}{', ...' if len(d.D) > 12 else ''})"]
    lines += ["", f"{'group':<10} {'gamma_k':>9} {'||e_k(0)||':>11} {'bound(10)':>10} {'margin':>9} "
              f"{'guar.min':>9} {'pred.min':>9}"]
    for g in rep.groups:
        def f(v):
            return "-" if v is None else ("inf" if not np.isfinite(v) else f"{v:.4g}")
        lines.append(f"{g['name']:<10} {f(g['gamma_k']):>9} {f(g['e0_norm']):>11} {f(g.get('bound_paper')):>10} "
                     f"{f(g.get('margin_paper')):>9} {f(g.get('guaranteed_min_distance')):>9} {f(g.get('min_distance_predicted')):>9}")
    lines += ["", "  bound(10), margin: the paper's Theorem 1 (a published claim, not a proof);",
              "  guar.min: smallest distance guaranteed by the Lyapunov function (14);",
              "  pred.min: smallest distance of the exact nominal trajectories (a prediction)."]
    if rep.notes:
        lines += ["", "notes:"] + [f"  - {n}" for n in rep.notes]
    lines += ["", "PREFLIGHT PASSED" if rep.ok else "PREFLIGHT FAILED: " + ", ".join(c.id for c in rep.checks if not c.ok)]
    return "\n".join(lines)


def _cmd_check(args) -> int:
    from .check import run_check
    from .mission import load_mission
    if args.horizon is not None and not args.horizon > 0:
        raise InputError("--horizon: expected a positive number of seconds")
    ms = load_mission(args.mission)
    rep = run_check(ms, horizon=args.horizon)
    if args.json:
        print(json.dumps(rep.to_json(), indent=2, default=json_default))
    else:
        print(format_report(rep))
    return EXIT_OK if rep.ok else EXIT_FAIL


# ----------------------------------------------------------------------------- parser
# Sub-commands implemented in other modules expose add_arguments(parser) and run(args) -> int.
_DELEGATED = {
    "simulate": ("gcs.simulate", "offline closed loop with plots (protocol (6) per agent)"),
    "fleet": ("sim.fleet", "the built-in simulated MAVLink vehicle fleet (stands in for PX4 SITL)"),
    "fly": ("gcs.fly", "fly a mission over MAVLink (the bridge)"),
    "demo": ("gcs.demo", "start the built-in fleet and fly a shipped mission on it"),
    "report": ("gcs.report", "draw figures of a recorded flight against the ideal simulation"),
}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tvgf", description="Time-varying group formation ground station "
                                "(distributed TVGF tracking with collision-avoidance feasibility conditions)")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    c = sub.add_parser("check", help="preflight feasibility: Assumptions 1-6, Algorithm 1, Theorem 1")
    c.add_argument("mission", help="mission YAML file")
    c.add_argument("--json", action="store_true", help="print one JSON object instead of the report")
    c.add_argument("--horizon", type=float, default=None, help="seconds for the time-dependent checks (default: mission's)")
    c.set_defaults(func=_cmd_check)
    for name, (modname, help_) in _DELEGATED.items():
        try:
            mod = importlib.import_module(modname)
        except ImportError as exc:
            if exc.name and exc.name.split(".")[0] in ("gcs", "sim") and exc.name == modname:
                continue   # not built yet
            raise
        sp = sub.add_parser(name, help=help_, description=(mod.__doc__ or help_).strip().splitlines()[0])
        mod.add_arguments(sp)
        sp.set_defaults(func=mod.run)
    return p




def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except MissionError as exc:
        print(f"tvgf {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except InputError as exc:
        print(f"tvgf {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print(f"tvgf {args.command}: interrupted", file=sys.stderr)
        return 130
    finally:
        sys.stdout.flush()
        sys.stderr.flush()


if __name__ == "__main__":
    # `python3 -m gcs.cli` runs this file as __main__: use the package module's main so that
    # gcs.cli.InputError raised by sub-commands is the class main() catches (exit 2, one line).
    from gcs.cli import main as _main
    sys.exit(_main())
