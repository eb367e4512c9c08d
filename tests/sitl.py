"""Real PX4 / ArduCopter SITL for the tests: where it is, and running instances as context managers.

The SITL is found through two environment variables, each the path of either a launcher script
with the ``start N --homes FILE --run DIR [--param NAME=VALUE]`` / ``stop --run DIR`` /
``status --run DIR`` interface (``../shared/px4-sitl/px4-sitl``, ``../shared/ardupilot-sitl/
ardupilot-sitl``; .ci/run points them there) or a build folder (PX4-Autopilot/build/px4_sitl_default,
ardupilot/build/sitl), which our own launcher (gcs/cli/sitl.py) runs:

    TVGF_PX4_SITL          PX4 (SIH quadrotor); instance i: sysid i+1, API link udp 127.0.0.1:14540+i
    TVGF_ARDUPILOT_SITL    ArduCopter; instance i: sysid i+1, TCP 127.0.0.1:5760+10i

Unset: in CI (``CI=true``) the test FAILS (the real-SITL tests must run there, never skip);
elsewhere it is skipped with a reason that says how to point it at a build. Set but wrong: FAIL.

``px4_sitl(n, homes, params, run_dir=tmp_path)`` / ``ardupilot_sitl(...)`` start n instances
(homes: (lat deg, lon deg, alt m) per instance), return once every instance's first HEARTBEAT
arrived, and stop them however the block ends. A PX4 tree whose ``bin/px4-*`` command links were
flattened into text files is run from a shadow folder of real symlinks (gcs.cli.sitl.repair_px4_bin),
for the script as for our launcher. Instances of one autopilot are serialised between test
processes on this machine by a lock file, and a start waits for the fixed SITL ports to be free.
"""
from __future__ import annotations

import contextlib
import fcntl
import os
import signal
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, List, Sequence

import pytest

from gcs.cli import sitl as launcher_mod
from gcs.cli.sitl import Instance, ardupilot_url, busy_ports, px4_url, wait_ready

ENV = {"px4": "TVGF_PX4_SITL", "ardupilot": "TVGF_ARDUPILOT_SITL"}
NAME = {"px4": "PX4", "ardupilot": "ArduPilot"}
HOW = {"px4": "set TVGF_PX4_SITL=/path/to/PX4-Autopilot/build/px4_sitl_default or to a px4-sitl launcher script",
       "ardupilot": "set TVGF_ARDUPILOT_SITL=/path/to/ardupilot/build/sitl or to an ardupilot-sitl launcher "
                    "script"}
DEFAULT_HOME = (47.397742, 8.545594, 488.0)        # the SITL default home (lat deg, lon deg, alt m)
PORT_WAIT_S = 300.0                                 # how long a start waits for busy SITL ports


def in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in ("true", "1", "yes")


@dataclass(frozen=True)
class Source:
    """Where a SITL is: ``path`` as given; ``script`` the launcher script (or None for a build
    folder); ``build`` the folder our own launcher runs (a shared-style script's folder holds bin/
    and etc/; None if the script's folder is no build)."""

    autopilot: str
    path: Path
    script: Path | None
    build: Path | None


def _find(autopilot: str):
    return launcher_mod.find_px4_build if autopilot == "px4" else launcher_mod.find_ardupilot_build


def locate(autopilot: str) -> Source:
    """The SITL named by TVGF_PX4_SITL / TVGF_ARDUPILOT_SITL; fails in CI, skips elsewhere when unset."""
    var = ENV[autopilot]
    value = os.environ.get(var, "").strip()
    if not value:
        if in_ci():
            pytest.fail(f"{var} is not set: in CI the real {NAME[autopilot]} SITL tests must run ({HOW[autopilot]})",
                        pytrace=False)
        pytest.skip(f"no real {NAME[autopilot]} SITL: {HOW[autopilot]}")
    p = Path(value).expanduser()
    if p.is_file():
        if not os.access(p, os.X_OK):
            pytest.fail(f"{var}={value}: the launcher script is not executable", pytrace=False)
        here = p.resolve().parent
        try:                                   # the folder of a shared-style script is a build too
            build = _find(autopilot)(here)
        except launcher_mod.InputError:
            build = None
        return Source(autopilot, p, p.resolve(), build)
    if p.is_dir():
        try:
            return Source(autopilot, p, None, _find(autopilot)(p))
        except launcher_mod.InputError as exc:
            pytest.fail(f"{var}={value}: {exc}", pytrace=False)
    pytest.fail(f"{var}={value}: no such file or folder ({HOW[autopilot]})", pytrace=False)


def build_dir(autopilot: str) -> Path:
    """The build folder our launcher (and ``tvgf demo --px4/--ardupilot``) runs, from the environment."""
    src = locate(autopilot)
    if src.build is None:
        pytest.fail(f"{ENV[autopilot]}={src.path}: the script's folder holds no {NAME[autopilot]} build, which our "
                    f"launcher needs ({HOW[autopilot]})", pytrace=False)
    return src.build


@dataclass
class Running:
    """Instances that are up: ``how`` is "script" or "launcher"; ``instances`` in index order
    (sysid = index + 1, ``url`` the pymavlink URL, ``log`` the console log, ``pid``)."""

    autopilot: str
    how: str
    run_dir: Path
    instances: List[Instance]
    ready_s: dict

    @property
    def urls(self) -> List[str]:
        return [i.url for i in self.instances]

    @property
    def pids(self) -> List[int]:
        return [i.pid for i in self.instances if i.pid is not None]


def alive(pid: int) -> bool:
    """Is ``pid`` a running (not zombie) process?"""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except (OSError, IndexError):
        return False


@contextlib.contextmanager
def exclusive(autopilot: str, n: int, timeout_s: float = PORT_WAIT_S) -> Iterator[None]:
    """One test process at a time per autopilot on this machine, and the fixed ports free."""
    path = Path(tempfile.gettempdir()) / f"tvgf-sitl-{autopilot}.lock"
    end = time.monotonic() + timeout_s
    with open(path, "a+") as fh:
        while True:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > end:
                    pytest.fail(f"{NAME[autopilot]} SITL: another test process held {path} for {timeout_s:g} s",
                                pytrace=False)
                time.sleep(0.5)
        try:
            while True:
                busy = busy_ports(autopilot, n)
                if not busy:
                    break
                if time.monotonic() > end:
                    pytest.fail(f"{NAME[autopilot]} SITL: ports still in use after {timeout_s:g} s: "
                                f"{', '.join(busy[:4])} (another SITL or ground station on this machine)",
                                pytrace=False)
                time.sleep(1.0)
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _homes(n: int, homes) -> list:
    homes = [DEFAULT_HOME] * n if homes is None else [tuple(h) for h in homes]
    assert len(homes) == n, f"{n} instances but {len(homes)} homes"
    return homes


@contextlib.contextmanager
def _via_launcher(autopilot: str, build: Path, homes, params, run_dir: Path, timeout_s: float,
                  defaults=None) -> Iterator[Running]:
    kw = {"defaults": defaults} if autopilot == "ardupilot" else {}
    with launcher_mod.launcher(autopilot, build, homes, run_dir, params, ready_timeout_s=timeout_s, **kw) as s:
        yield Running(autopilot, "launcher", Path(run_dir), list(s.instances), dict(s.ready_s))


def _px4_shadow(script: Path, into: Path) -> Path:
    """The script to call: itself if its bin/ is intact, else a shadow folder next to ``into``
    (symlinks to the unchanged script and etc/, a repaired bin/)."""
    here = script.parent
    if not launcher_mod.flattened_links(here / "bin"):
        return script
    into.mkdir(parents=True, exist_ok=True)
    for name, target in ((script.name, script), ("etc", here / "etc")):
        if not (into / name).is_symlink():
            os.symlink(target, into / name)
    launcher_mod.repair_px4_bin(here / "bin", into / "bin")
    return into / script.name


@contextlib.contextmanager
def _via_script(autopilot: str, script: Path, homes, params, run_dir: Path, timeout_s: float) -> Iterator[Running]:
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    sitl_run = run_dir / "sitl"
    if autopilot == "px4":
        script = _px4_shadow(script, run_dir / "px4-shadow")
    homes_file = run_dir / "homes.txt"
    homes_file.write_text("".join(f"{lat:.8f} {lon:.8f} {alt:.3f}\n" for lat, lon, alt in homes))
    cmd = [str(script), "start", str(len(homes)), "--homes", str(homes_file), "--run", str(sitl_run)]
    for name, value in launcher_mod.parse_params(params).items():
        cmd += ["--param", f"{name}={value}"]
    pids: List[int] = []
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
        if autopilot == "px4":
            files = [(i, sitl_run / f"px4_{i}.pid", sitl_run / f"instance_{i}" / "out.log", px4_url(i))
                     for i in range(len(homes))]
        else:
            files = [(i, sitl_run / f"i{i}.pid", sitl_run / f"i{i}" / "sitl.log", ardupilot_url(i))
                     for i in range(len(homes))]
        instances = []
        for i, pidf, log, url in files:
            if pidf.exists() and pidf.read_text().strip():
                pids.append(int(pidf.read_text()))
                instances.append(Instance(i, i + 1, homes[i], url, log.parent, log, pid=pids[-1]))
        if r.returncode != 0 or len(instances) != len(homes):
            pytest.fail(f"{' '.join(cmd)}: exit {r.returncode}: {(r.stderr or r.stdout).strip()[-300:]}",
                        pytrace=False)
        ready = wait_ready(autopilot, instances, timeout_s)
        yield Running(autopilot, "script", run_dir, instances, ready)
    finally:
        subprocess.run([str(script), "stop", "--run", str(sitl_run)], capture_output=True, timeout=60)
        for pid in pids:                     # the script's stop is SIGTERM then SIGKILL; make sure
            if alive(pid):
                os.kill(pid, signal.SIGKILL)


@contextlib.contextmanager
def sitl(autopilot: str, n: int, homes=None, params: Sequence[str] | dict = (), *, run_dir, use: str = "env",
         timeout_s: float = 90.0, defaults=None) -> Iterator[Running]:
    """n running instances of the SITL named by the environment (``use="env"``: its launcher
    script, or our launcher on its build folder) or of its build folder through our own launcher
    (``use="launcher"``). ``homes``: (lat deg, lon deg, alt m) per instance (default: the SITL
    default home for all); ``params``: NAME=VALUE for every instance; ``run_dir``: a folder under
    pytest's tmp_path; ``timeout_s``: for every instance's first HEARTBEAT."""
    src = locate(autopilot)
    build = build_dir(autopilot) if use == "launcher" or src.script is None else None
    homes = _homes(n, homes)
    with exclusive(autopilot, n):
        if use == "env" and src.script is not None:
            cm = _via_script(autopilot, src.script, homes, params, Path(run_dir), timeout_s)
        else:
            cm = _via_launcher(autopilot, build, homes, params, Path(run_dir), timeout_s, defaults)
        with cm as running:
            yield running


def px4_sitl(n: int, homes=None, params=(), **kw):
    """``sitl("px4", ...)``: PX4 SIH instances; instance i is sysid i+1 on udpin:127.0.0.1:14540+i."""
    return sitl("px4", n, homes, params, **kw)


def ardupilot_sitl(n: int, homes=None, params=(), **kw):
    """``sitl("ardupilot", ...)``: ArduCopter instances; instance i is sysid i+1 on tcp:127.0.0.1:5760+10i."""
    return sitl("ardupilot", n, homes, params, **kw)
