"""The ``tvgf`` console script: one parser, one error handler, seven sub-commands.

Each sub-command lives in its own module of this package (``gcs.cli.check``, ``.simulate``,
``.fleet``, ``.fly``, ``.agent``, ``.demo``, ``.report``) exposing ``add_arguments(parser)`` and
``run(args) -> int``. :func:`main` catches one exception type, :class:`gcs.errors.TvgfError`,
prints its one line and exits with its ``exit_code`` (0 success, 1 failed check or flight,
2 unusable input, 130 interrupted); nothing below the CLI imports it.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys

from gcs.cli import interrupts
from gcs.errors import EXIT_INTERRUPTED, TvgfError

__all__ = ["main", "build_parser", "COMMANDS"]

#: sub-command -> (module, one-line help)
COMMANDS = {
    "check": ("gcs.cli.check", "preflight certificate: Assumptions 1-6, Algorithm 1, the sound collision bounds"),
    "simulate": ("gcs.cli.simulate", "offline closed loop with plots (protocol (6) per agent)"),
    "fleet": ("gcs.cli.fleet", "the built-in simulated MAVLink vehicle fleet (stands in for PX4/ArduPilot SITL)"),
    "fly": ("gcs.cli.fly", "fly a mission over MAVLink (the bridge)"),
    "agent": ("gcs.cli.agent", "fly one follower next to its autopilot: the onboard agent of a sharded flight"),
    "demo": ("gcs.cli.demo", "start the built-in fleet (or a SITL build) and fly a shipped mission on it"),
    "report": ("gcs.cli.report", "draw figures of a recorded flight against the ideal simulation"),
}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tvgf", description="Time-varying group formation ground station "
                                "(distributed TVGF tracking with collision-avoidance feasibility conditions)")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, (modname, help_) in COMMANDS.items():
        mod = importlib.import_module(modname)
        sp = sub.add_parser(name, help=help_, description=(mod.__doc__ or help_).strip().splitlines()[0])
        mod.add_arguments(sp)
        sp.set_defaults(func=mod.run)
    return p


def _command_name(argv: list[str]) -> str:
    return f"tvgf {argv[0]}" if argv and argv[0] in COMMANDS else "tvgf"


def main(argv: list[str] | None = None) -> int:
    name = _command_name(sys.argv[1:] if argv is None else argv)
    command_signals = interrupts.start(name, console=argv is None)   # SIGINT/SIGTERM: see .interrupts
    try:                           # (in-process) a signal while the sub-commands import: no traceback either
        parser = build_parser()
        args = parser.parse_args(argv)
    except KeyboardInterrupt:
        print(f"{name}: interrupted", file=sys.stderr)
        if argv is None:           # a half-imported interpreter exited -2 (SIGINT) here
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(EXIT_INTERRUPTED)
        return EXIT_INTERRUPTED
    command_signals()
    try:
        return int(args.func(args) or 0)
    except TvgfError as exc:
        print(f"tvgf {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"tvgf {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
