"""gcs.cli.interrupts: the three stretches of a run (start-up exits at once; the command raises
KeyboardInterrupt and remembers the signal; a background job's ignored SIGINT stays ignored)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from gcs.cli import interrupts

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def handlers():
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for s, h in saved.items():
        signal.signal(s, h)


def _kill_self(sig):
    os.kill(os.getpid(), sig)
    for _ in range(100000):            # the Python-level handler runs at a bytecode boundary
        pass


def test_in_process_sigterm_raises_and_is_remembered_once(handlers):
    command = interrupts.start("tvgf fly", console=False)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler     # left alone in-process
    command()
    with pytest.raises(KeyboardInterrupt):
        _kill_self(signal.SIGTERM)
    assert interrupts.received() == signal.SIGTERM
    assert interrupts.received() is None                                    # asking clears it
    interrupts.start("tvgf fly", console=False)                             # and each command starts clean
    assert interrupts.received() is None


def test_swallowed_interrupt_is_still_received(handlers):
    interrupts.start("tvgf fly", console=False)()
    try:
        _kill_self(signal.SIGTERM)
    except BaseException:              # noqa: BLE001 - code on the way swallowed it
        pass
    assert interrupts.received() == signal.SIGTERM


def _run(code: str, **kw) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return subprocess.run([sys.executable, "-c", code], cwd=str(ROOT), env=env, capture_output=True, text=True,
                          timeout=60, **kw)


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_console_start_up_exits_130_at_once_even_if_swallowed(sig):
    p = _run(f"""
import os, signal
from gcs.cli import interrupts
interrupts.start("tvgf check", console=True)
try:
    os.kill(os.getpid(), signal.{sig})
    for _ in range(100000):
        pass
except BaseException:
    pass
print("went on")
""")
    assert (p.returncode, p.stdout, p.stderr) == (130, "", "tvgf check: interrupted\n")


def test_console_command_sigint_raises_and_an_ignored_sigint_stays_ignored():
    p = _run("""
import os, signal
from gcs.cli import interrupts
command = interrupts.start("tvgf fly", console=True)
command()
try:
    os.kill(os.getpid(), signal.SIGINT)
    for _ in range(100000):
        pass
except KeyboardInterrupt:
    print("raised", interrupts.received() == signal.SIGINT)
signal.signal(signal.SIGINT, signal.SIG_IGN)          # a background job
command = interrupts.start("tvgf fly", console=True)
print("start-up", signal.getsignal(signal.SIGINT) == signal.SIG_IGN)
command()
print("command", signal.getsignal(signal.SIGINT) == signal.SIG_IGN)
""")
    assert p.returncode == 0, p.stderr
    assert p.stdout.split("\n")[:3] == ["raised True", "start-up True", "command True"]
