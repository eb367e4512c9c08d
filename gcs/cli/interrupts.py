"""SIGINT and SIGTERM of the ``tvgf`` process: exit status 130 on every path, and never a lost signal.

Three stretches of a run:

1. **start-up** (Python importing the sub-commands, 1-2 s, 3-5 s on a loaded machine): a signal
   prints ``tvgf CMD: interrupted`` and exits 130 at once (:func:`exit_at_once`). Nothing is open,
   and an exception raised from a handler at that moment is not sure to arrive: code being imported
   may swallow it. In Python 3.11 a KeyboardInterrupt inside a descriptor's ``__set_name__``
   becomes a RuntimeError, which matplotlib's ``except Exception`` around its 3-D axes import
   catches; one raised in a finalizer is only printed. The flight then went on as if nothing had
   been asked (CI, 2026-12-25).
2. **the command** (loading the mission, building the flight): both signals raise KeyboardInterrupt
   (each command turns it into 130, a flight into its run folder) *and* are remembered
   (:func:`received`), so that a flight whose interrupt was swallowed on the way still sees it.
3. **the flight**: its event loop's own handlers (:meth:`gcs.bridge.flight.Flight.fly`), which
   first ask :func:`received`: a remembered signal is handled as if it had just arrived.

Called in-process (tests calling :func:`gcs.cli.main.main` with argv), start-up raises too and
SIGINT is left alone.
"""
from __future__ import annotations

import os
import signal

from gcs.errors import EXIT_INTERRUPTED

__all__ = ["start", "received", "exit_at_once"]

_received: int | None = None      # the signal number raised as KeyboardInterrupt during the command


def exit_at_once(name: str):
    """The start-up handler: one line on stderr (``name: interrupted``) and exit 130, in the handler."""
    line = f"{name}: interrupted\n".encode()

    def handler(signum, frame):
        os.write(2, line)
        os._exit(EXIT_INTERRUPTED)
    return handler


def _raise(signum, frame):
    """The command's handler: remember the signal, raise KeyboardInterrupt (SIGTERM as SIGINT)."""
    global _received
    _received = signum
    raise KeyboardInterrupt


def received() -> int | None:
    """The signal raised as KeyboardInterrupt since the command started, or None; asking clears it."""
    global _received
    sig, _received = _received, None
    return sig


def start(name: str, console: bool):
    """Install the start-up handlers; returns the function that installs the command's.

    ``console``: the console script (``tvgf`` or ``python3 -m gcs.cli``): exit at once during
    start-up. Otherwise (in-process) SIGTERM raises KeyboardInterrupt from here on and SIGINT is left
    as it is. A process started with SIGINT ignored (a background job) keeps it ignored."""
    global _received
    _received = None
    try:
        old_int = signal.getsignal(signal.SIGINT)
        if console:
            early = exit_at_once(name)
            if old_int != signal.SIG_IGN:
                signal.signal(signal.SIGINT, early)
            signal.signal(signal.SIGTERM, early)
        else:
            signal.signal(signal.SIGTERM, _raise)
    except ValueError:             # not the main thread (tests calling main in a thread)
        return lambda: None

    def command():
        signal.signal(signal.SIGTERM, _raise)
        if console and old_int != signal.SIG_IGN:
            signal.signal(signal.SIGINT, _raise)
    return command
