"""Start N real PX4 or ArduCopter SITL instances of a user's own build on 127.0.0.1, and stop them.

Used by ``tvgf demo --px4 DIR`` / ``--ardupilot DIR`` and by the tests (tests/sitl.py). Instance i
(0-based) is the vehicle with MAVLink system id i+1, booted at its own home (lat deg, lon deg,
alt m AMSL; :func:`homes_from_mission` takes each vehicle's ground slot from a mission).

PX4 (``PX4-Autopilot/build/px4_sitl_default``: ``bin/px4`` and ``etc/``), SIH quadrotor, no Gazebo.
Each instance runs ``bin/px4 -i i -d etc`` in its own working folder ``RUN/instance_<i>`` (console
``out.log``, ``err.log``) with ``PX4_SIM_MODEL=sihsim_quadx``, ``PX4_HOME_LAT/LON/ALT``,
``PX4_PARAM_<NAME>=<value>`` for every parameter and ``bin/`` first on ``PATH``. PX4's own port
rules: the API (offboard) link sends from udp 14580+i to 127.0.0.1:14540+i (instances above 9 all
send to 14549, :func:`px4_api_port`), the GCS link from 18570+i to 14550. A build whose ``bin/px4-*``
command links were flattened by a copy into small text files naming ``px4`` (rcS then fails and
no MAVLink comes up) is repaired in a temporary shadow ``bin/`` of real symlinks
(:func:`repair_px4_bin`); the build itself is never written to.

ArduCopter (``ardupilot/build/sitl``: ``bin/arducopter``), its built-in quad physics: each instance
runs ``bin/arducopter --model quad --speedup 1 --sim-address=127.0.0.1 --serial0 tcp:0 --defaults
copter.parm,extra.parm -I i --home lat,lon,alt,0`` in ``RUN/i<i>`` (``sitl.log``), SYSID_THISMAV
i+1 and the parameters in ``extra.parm``, MAVLink 2 on TCP 127.0.0.1:5760+10i. ArduPilot SITL exits
when its parent process dies, so each instance runs under a waiting shell of its own. Its EKF uses
GPS only ~41 s after boot: LOCAL_POSITION_NED starts then, and arming in GUIDED from ~42 s.

Readiness: :meth:`Sitl.start` returns when every instance's first HEARTBEAT has arrived (PX4:
listening, without sending, on its API port; ArduPilot: a TCP connection), or raises a one-line
:class:`SitlError` naming the instance and its log. Stop: SIGTERM to each instance's process group,
SIGKILL after ``stop_grace_s``, always (context manager, ``atexit``, and the children get SIGTERM
when this process dies), so no simulator is left running. Parameters start fresh on every start.
Start from a thread that outlives the instances (the main thread): Linux sends that SIGTERM when
the thread that started a child ends.
"""
from __future__ import annotations

import atexit
import math
import os
import re
import selectors
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Mapping, Sequence, Tuple

from pymavlink.dialects.v20 import common as mavlink

from gcs.cli.fleet_process import _die_with_parent
from gcs.errors import InputError, TvgfError

__all__ = ["SitlError", "Instance", "Sitl", "Px4Sitl", "ArduPilotSitl", "launcher", "homes_from_mission",
           "px4_api_port", "px4_url", "ardupilot_port", "ardupilot_url", "repair_px4_bin", "flattened_links",
           "parse_params", "ports", "busy_ports", "find_px4_build", "find_ardupilot_build", "find_copter_defaults",
           "wait_ready", "AUTOPILOTS"]

HOST = "127.0.0.1"
PX4_API_PORT = 14540            # + i: where instance i's API link sends (14549 for every i > 9)
PX4_API_LISTEN_PORT = 14580     # + i: where it listens
PX4_GCS_PORT = 14550            # every instance's GCS link sends here
PX4_GCS_LISTEN_PORT = 18570     # + i
ARDUPILOT_PORT = 5760           # + 10 i: SERIAL0, MAVLink 2 over TCP
ARDUPILOT_PORT_STEP = 10
AUTOPILOTS = ("px4", "ardupilot")

Home = Tuple[float, float, float]    # lat deg, lon deg, alt m (AMSL)


class SitlError(TvgfError):
    """A SITL instance that did not start or did not answer (exit 1); the text names the instance
    and its log file."""


def px4_api_port(i: int) -> int:
    """UDP port on 127.0.0.1 that PX4 SITL instance i sends its API link to (PX4's px4-rc.mavlink:
    14540 + i, and 14549 for every instance above 9, so those share one port)."""
    return PX4_API_PORT + i if i <= 9 else PX4_API_PORT + 9


def px4_url(i: int) -> str:
    """pymavlink URL of PX4 instance i's API link (a listening socket; shared by instances >= 9)."""
    return f"udpin:{HOST}:{px4_api_port(i)}"


def ardupilot_port(i: int) -> int:
    """TCP port of ArduPilot SITL instance i's SERIAL0 (5760 + 10 i)."""
    return ARDUPILOT_PORT + ARDUPILOT_PORT_STEP * i


def ardupilot_url(i: int) -> str:
    return f"tcp:{HOST}:{ardupilot_port(i)}"


# ---------------------------------------------------------------------------------- homes, params
def homes_from_mission(mission, where: str = "mission") -> Tuple[List[str], List[Home]]:
    """(vehicle names, homes) of a mission in instance order: instance i is the vehicle with sysid
    i+1, home on its ground slot (lat deg, lon deg, alt m AMSL). InputError unless the sysids are
    exactly 1..N."""
    from gcs.cli.fleet import specs_from_mission
    specs = sorted(specs_from_mission(mission, where), key=lambda s: s.sysid)
    sysids = [s.sysid for s in specs]
    if sysids != list(range(1, len(specs) + 1)):
        raise InputError(f"{where}: SITL instance i is the vehicle with sysid i+1, so the sysids must be "
                         f"1..{len(specs)}; got {', '.join(f'{s.name}={s.sysid}' for s in specs)}")
    return [s.name for s in specs], [tuple(float(x) for x in s.home) for s in specs]


_PARAM_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,15}$")


def parse_params(items: Sequence[str] | Mapping[str, object]) -> Dict[str, str]:
    """'NAME=VALUE' strings (or a mapping) -> {NAME: value text}; the value must be a finite number.
    InputError (one line) otherwise. No check against the autopilot's own parameter list."""
    pairs = list(items.items()) if isinstance(items, Mapping) else [str(s).partition("=")[::2] for s in items]
    out: Dict[str, str] = {}
    for name, value in pairs:
        name, text = str(name).strip(), str(value).strip()
        try:
            ok = math.isfinite(float(text))
        except ValueError:
            ok = False
        if not _PARAM_NAME.match(name) or not ok:
            raise InputError(f"SITL parameter {name}={text}: expected NAME=VALUE, NAME of up to 16 letters, "
                             "digits or _ and VALUE a finite number")
        out[name.upper()] = text
    return out


def _check_homes(homes: Sequence[Home]) -> List[Home]:
    out = []
    for i, h in enumerate(homes):
        try:
            lat, lon, alt = (float(x) for x in h)
        except (TypeError, ValueError):
            raise InputError(f"SITL home of instance {i}: expected (lat_deg, lon_deg, alt_m)") from None
        if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
            raise InputError(f"SITL home of instance {i}: ({lat}, {lon}, {alt}) is not a lat/lon in degrees "
                             "and an altitude in m")
        out.append((lat, lon, alt))
    if not 1 <= len(out) <= 255:
        raise InputError(f"SITL: {len(out)} instances: expected 1..255 (one home each; sysid = index + 1)")
    return out


# ------------------------------------------------------------------------------------ the builds
def find_px4_build(path: str | os.PathLike) -> Path:
    """A PX4 SITL build folder: DIR (or DIR/build/px4_sitl_default) holding bin/px4 and
    etc/init.d-posix/rcS. InputError naming what is missing otherwise."""
    p = Path(path).expanduser()
    for cand in (p, p / "build" / "px4_sitl_default"):
        if (cand / "bin" / "px4").is_file() and (cand / "etc" / "init.d-posix" / "rcS").is_file():
            if not os.access(cand / "bin" / "px4", os.X_OK):
                raise InputError(f"--px4 {path}: {cand / 'bin' / 'px4'} is not executable")
            return cand.resolve()
    raise InputError(f"--px4 {path}: expected a PX4 SITL build folder (PX4-Autopilot/build/px4_sitl_default, "
                     "with bin/px4 and etc/init.d-posix/rcS)")


def find_ardupilot_build(path: str | os.PathLike) -> Path:
    """An ArduPilot SITL build folder: DIR (or DIR/build/sitl) holding an executable bin/arducopter."""
    p = Path(path).expanduser()
    for cand in (p, p / "build" / "sitl"):
        exe = cand / "bin" / "arducopter"
        if exe.is_file():
            if not os.access(exe, os.X_OK):
                raise InputError(f"--ardupilot {path}: {exe} is not executable")
            return cand.resolve()
    raise InputError(f"--ardupilot {path}: expected an ArduPilot SITL build folder (ardupilot/build/sitl, "
                     "with bin/arducopter; build it with ./waf configure --board sitl && ./waf copter)")


def find_copter_defaults(build: Path, defaults: str | os.PathLike | None = None) -> Path:
    """copter.parm: ``defaults`` if given, else next to the build, else ArduPilot's
    Tools/autotest/default_params/copter.parm of the tree the build is in."""
    if defaults is not None:
        f = Path(defaults).expanduser()
        if not f.is_file():
            raise InputError(f"--ardupilot-defaults {defaults}: no such file")
        cands = [f]
    else:
        cands = [build / "copter.parm"] + [up / "Tools" / "autotest" / "default_params" / "copter.parm"
                                           for up in (build, *build.parents[:3])]
    for f in cands:
        if f.is_file():
            if "," in str(f.resolve()):
                raise InputError(f"{f}: ArduPilot's --defaults takes a comma-separated list, so the path may "
                                 "not contain ','")
            return f.resolve()
    raise InputError(f"--ardupilot {build}: no copter.parm next to the build nor in ArduPilot's "
                     "Tools/autotest/default_params/; give one with --ardupilot-defaults FILE")


def flattened_links(bin_dir: Path) -> List[str]:
    """Names of ``bin_dir/px4-*`` entries that are small regular files whose text is ``px4``: PX4's
    command symlinks flattened by a copy (PX4's rcS cannot run them)."""
    out = []
    for f in sorted(Path(bin_dir).glob("px4-*")):
        try:
            if not f.is_symlink() and f.is_file() and f.stat().st_size <= 16 and \
                    f.read_bytes().strip() == b"px4":
                out.append(f.name)
        except OSError:
            continue
    return out


def repair_px4_bin(bin_dir: Path, into: Path) -> Path:
    """A ``bin/`` PX4 can boot from: ``bin_dir`` itself when it is intact, else ``into`` (created)
    holding ``px4 -> bin_dir/px4``, a relative symlink ``px4-X -> px4`` for every flattened command
    link and a symlink to every other entry. ``bin_dir`` is not touched."""
    bin_dir = Path(bin_dir).resolve()
    flat = set(flattened_links(bin_dir))
    if not flat:
        return bin_dir
    into = Path(into)
    into.mkdir(parents=True, exist_ok=True)
    for f in sorted(bin_dir.iterdir()):
        dst = into / f.name
        if dst.is_symlink() or dst.exists():
            dst.unlink()
        os.symlink("px4" if f.name in flat else str(f), dst)
    return into


# --------------------------------------------------------------------------------- the instances
@dataclass
class Instance:
    """One running SITL instance: index i (0-based), MAVLink sysid i+1, its home (lat deg, lon deg,
    alt m), the pymavlink URL the ground station uses, its working folder and console log; ``proc``
    is the process (the leader of its own process group) when we started it, else ``pid``.
    ``port``: where its first HEARTBEAT is awaited (PX4: the UDP port of its API link, ArduPilot:
    its TCP port; default from the URL)."""

    index: int
    sysid: int
    home: Home
    url: str
    workdir: Path
    log: Path
    proc: subprocess.Popen | None = None
    pid: int | None = None
    port: int | None = None

    def __post_init__(self):
        if self.port is None:
            self.port = int(self.url.rsplit(":", 1)[1])

    def exit_code(self) -> int | None:
        """None while running; the exit status (or -signal) once it has exited."""
        if self.proc is not None:
            return self.proc.poll()
        if self.pid is None:
            return None
        try:
            with open(f"/proc/{self.pid}/stat") as fh:
                state = fh.read().rsplit(")", 1)[1].split()[0]
            return -1 if state in ("Z", "X") else None
        except (OSError, IndexError):
            return -1


def ports(autopilot: str, i: int) -> List[Tuple[int, int]]:
    """(port, socket.SOCK_DGRAM | SOCK_STREAM) on 127.0.0.1 that instance i needs free. PX4: its
    API and GCS listening ports (14580+i, 18570+i) and the API port we listen on (14540+i, for
    i <= 9); ArduPilot: TCP 5760+10i and 5762+10i."""
    if autopilot == "px4":
        udp = socket.SOCK_DGRAM
        own = [(PX4_API_LISTEN_PORT + i, udp), (PX4_GCS_LISTEN_PORT + i, udp)]
        return own + ([(px4_api_port(i), udp)] if i <= 9 else [])
    return [(ardupilot_port(i), socket.SOCK_STREAM), (ardupilot_port(i) + 2, socket.SOCK_STREAM)]


def busy_ports(autopilot: str, n: int) -> List[str]:
    """What of :func:`ports` for instances 0..n-1 is in use, as 'udp 127.0.0.1:14580 (instance 0)'."""
    return [f"{'udp' if kind == socket.SOCK_DGRAM else 'tcp'} {HOST}:{port} (instance {i})"
            for i in range(n) for port, kind in ports(autopilot, i) if not _port_free(port, kind)]


def _port_free(port: int, kind: int) -> bool:
    s = socket.socket(socket.AF_INET, kind)
    try:
        if kind == socket.SOCK_STREAM:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((HOST, port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def _is_vehicle_heartbeat(m, sysid: int) -> bool:
    return (m.get_type() == "HEARTBEAT" and m.get_srcSystem() == sysid
            and m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1 and m.type != mavlink.MAV_TYPE_GCS)


def wait_ready(autopilot: str, instances: Sequence[Instance], timeout_s: float = 60.0) -> Dict[int, float]:
    """Wait until every instance's first HEARTBEAT arrived; returns {index: seconds waited}.

    PX4: listens (sends nothing) on each instance's API port ``Instance.port``, 127.0.0.1:14540+i
    (one socket for the instances sharing 14549). ArduPilot: connects to TCP 127.0.0.1:5760+10i
    (retrying while the port is not open yet) and reads. The sockets are closed on return. Raises SitlError naming the first
    instance that exited or stayed silent, and its log file."""
    name = "PX4" if autopilot == "px4" else "ArduPilot"
    t0 = time.monotonic()
    end = t0 + timeout_s
    ready: Dict[int, float] = {}
    by_port: Dict[int, List[Instance]] = {}
    for ins in instances:
        by_port.setdefault(int(ins.port), []).append(ins)
    socks: Dict[int, socket.socket] = {}
    parsers: Dict[int, mavlink.MAVLink] = {}
    sel = selectors.DefaultSelector()

    def parser() -> mavlink.MAVLink:
        p = mavlink.MAVLink(None)
        p.robust_parsing = True
        return p

    try:
        if autopilot == "px4":
            for port in by_port:
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                try:
                    s.bind((HOST, port))
                except OSError as exc:
                    s.close()
                    who = ", ".join(str(i.index) for i in by_port[port])
                    raise SitlError(f"PX4 instance {who}: cannot listen on udp {HOST}:{port} "
                                    f"({exc.strerror or exc}); is another ground station or fleet using it?") from None
                s.setblocking(False)
                socks[port], parsers[port] = s, parser()
                sel.register(s, selectors.EVENT_READ, port)
        while len(ready) < len(instances):
            now = time.monotonic()
            for ins in instances:
                if ins.index in ready:
                    continue
                code = ins.exit_code()
                if code is not None:
                    how = f"exited (status {code})" if ins.proc is not None else "exited"
                    raise SitlError(f"{name} instance {ins.index} (sysid {ins.sysid}) {how} before its first "
                                    f"HEARTBEAT; see {ins.log}")
                if now > end:
                    raise SitlError(f"{name} instance {ins.index} (sysid {ins.sysid}) sent no HEARTBEAT to "
                                    f"{ins.url} within {timeout_s:g} s; see {ins.log}")
            if autopilot == "ardupilot":                 # (re)connect what is not connected yet
                for port, group in by_port.items():
                    if port in socks or all(i.index in ready for i in group):
                        continue
                    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                    s.settimeout(0.5)
                    try:
                        s.connect((HOST, port))
                    except OSError:
                        s.close()
                        continue
                    s.setblocking(False)
                    socks[port], parsers[port] = s, parser()
                    sel.register(s, selectors.EVENT_READ, port)
            if not socks:
                time.sleep(0.1)
                continue
            for key, _ in sel.select(timeout=0.1):
                port = key.data
                try:
                    data = key.fileobj.recv(65535)
                except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                    continue
                except OSError:
                    data = b""
                if not data and autopilot == "ardupilot":    # closed by the vehicle: connect again
                    sel.unregister(key.fileobj)
                    key.fileobj.close()
                    del socks[port]
                    continue
                try:
                    msgs = parsers[port].parse_buffer(data) or []
                except Exception:
                    msgs = []
                for m in msgs:
                    for ins in by_port[port]:
                        if ins.index not in ready and _is_vehicle_heartbeat(m, ins.sysid):
                            ready[ins.index] = time.monotonic() - t0
        return ready
    finally:
        for s in socks.values():
            try:
                sel.unregister(s)
            except (KeyError, ValueError):
                pass
            s.close()
        sel.close()


_LIVE: "set[Sitl]" = set()


@atexit.register
def _stop_all() -> None:                         # whatever happens, no simulator outlives us
    for s in list(_LIVE):
        s.stop()


class Sitl:
    """N SITL instances of one build (a context manager). ``homes``: one (lat deg, lon deg, alt m)
    per instance; ``run_dir``: their working folders (recreated: parameters start fresh);
    ``params``: NAME -> value for every instance (PX4: PX4_PARAM_NAME; ArduPilot: extra.parm)."""

    autopilot = ""
    name = ""

    def __init__(self, build: str | os.PathLike, homes: Sequence[Home], run_dir: str | os.PathLike,
                 params: Sequence[str] | Mapping[str, object] = (), *, ready_timeout_s: float = 60.0,
                 stop_grace_s: float = 5.0):
        self.build = Path(build)
        self.homes = _check_homes(homes)
        self.run_dir = Path(run_dir).resolve()
        self.params = parse_params(params)
        self.ready_timeout_s = ready_timeout_s
        self.stop_grace_s = stop_grace_s
        self.instances: List[Instance] = []
        self.ready_s: Dict[int, float] = {}
        self._tmp: Path | None = None
        self._checked = False

    # ---------------------------------------------------------------- interface of a subclass
    def check(self) -> "Sitl":
        """Validate the build folder (InputError naming what is missing) and prepare what the
        instances share; done once, by :meth:`start` at the latest."""
        if not self._checked:
            self._prepare()
            self._checked = True
        return self

    def _prepare(self) -> None:
        """Checks and shared files before the first instance starts."""

    def _spawn(self, i: int, home: Home, wd: Path) -> Instance:
        raise NotImplementedError

    # -------------------------------------------------------------------------- life cycle
    @property
    def n(self) -> int:
        return len(self.homes)

    def urls(self) -> List[str]:
        return [ins.url for ins in self.instances]

    def urls_by_name(self, names: Sequence[str]) -> Dict[str, str]:
        """{vehicle name: URL} for names in instance order (sysid 1, 2, ...)."""
        return {nm: self.instances[i].url for i, nm in enumerate(names)}

    def start(self) -> "Sitl":
        """Start every instance and wait for each one's first HEARTBEAT (``ready_timeout_s``).
        On any failure everything started is stopped before the error propagates."""
        if self.instances:
            raise InputError(f"{self.name} SITL in {self.run_dir} is already started")
        _LIVE.add(self)
        try:
            self.check()
            busy = busy_ports(self.autopilot, self.n)
            if busy:
                raise SitlError(f"{self.name} SITL: port(s) in use: {', '.join(busy[:4])}"
                                f"{' ...' if len(busy) > 4 else ''}; is another SITL or ground station running? "
                                "Stop it first")
            self.run_dir.mkdir(parents=True, exist_ok=True)
            for i, home in enumerate(self.homes):
                wd = self.run_dir / self._workdir_name(i)
                if wd.exists():
                    shutil.rmtree(wd)
                wd.mkdir(parents=True)
                self.instances.append(self._spawn(i, home, wd))
            self.ready_s = wait_ready(self.autopilot, self.instances, self.ready_timeout_s)
        except BaseException:
            self.stop()                  # also removes the shadow bin/ of check()
            raise
        return self

    def _workdir_name(self, i: int) -> str:
        return f"instance_{i}"

    def _popen(self, cmd: List[str], wd: Path, env: dict | None = None, log: Path | None = None,
               err: Path | None = None) -> subprocess.Popen:
        out = open(log, "wb") if log else subprocess.DEVNULL
        er = open(err, "wb") if err else subprocess.STDOUT if log else subprocess.DEVNULL
        try:
            return subprocess.Popen(cmd, cwd=str(wd), env=env, stdin=subprocess.DEVNULL, stdout=out, stderr=er,
                                    start_new_session=True, preexec_fn=_die_with_parent)
        except OSError as exc:
            raise SitlError(f"{self.name} SITL: cannot run {cmd[0]} ({exc.strerror or exc})") from None
        finally:
            for fh in (out, er):
                if hasattr(fh, "close"):
                    fh.close()

    def stop(self) -> None:
        """SIGTERM to every instance's process group, SIGKILL after ``stop_grace_s``; idempotent."""
        procs = [ins.proc for ins in self.instances if ins.proc is not None]
        for p in procs:
            _signal_group(p.pid, signal.SIGTERM)
        end = time.monotonic() + self.stop_grace_s
        for p in procs:
            try:
                p.wait(max(0.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for p in procs:                  # the leader, and whatever is left in its group
            _signal_group(p.pid, signal.SIGKILL)
            try:
                p.wait(5.0)
            except subprocess.TimeoutExpired:
                pass
        self.instances = []
        _LIVE.discard(self)
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None
            self._checked = False

    def __enter__(self) -> "Sitl":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def _signal_group(pgid: int, sig: int) -> None:
    try:
        os.killpg(pgid, sig)
    except (ProcessLookupError, PermissionError):
        pass


class Px4Sitl(Sitl):
    """PX4 SITL (SIH quadrotor) instances of a ``build/px4_sitl_default`` folder."""

    autopilot = "px4"
    name = "PX4"

    def _prepare(self) -> None:
        self.build = find_px4_build(self.build)
        self.etc = self.build / "etc"
        self.bin = self.build / "bin"
        if flattened_links(self.bin):
            self._tmp = Path(tempfile.mkdtemp(prefix="tvgf-px4-bin-"))
            self.bin = repair_px4_bin(self.build / "bin", self._tmp / "bin")

    def _spawn(self, i: int, home: Home, wd: Path) -> Instance:
        env = dict(os.environ)
        env = {k: v for k, v in env.items() if not k.startswith("PX4_PARAM_")}
        env.update(PATH=f"{self.bin}{os.pathsep}{env.get('PATH', '')}", PX4_SIM_MODEL="sihsim_quadx",
                   PX4_HOME_LAT=f"{home[0]:.8f}", PX4_HOME_LON=f"{home[1]:.8f}", PX4_HOME_ALT=f"{home[2]:.3f}")
        env.update({f"PX4_PARAM_{k}": v for k, v in self.params.items()})
        proc = self._popen([str(self.bin / "px4"), "-i", str(i), "-d", str(self.etc)], wd, env,
                           wd / "out.log", wd / "err.log")
        (wd / "pid").write_text(f"{proc.pid}\n")
        return Instance(i, i + 1, home, px4_url(i), wd, wd / "out.log", proc, proc.pid)


# The waiting shell: ArduPilot SITL exits when its parent dies; the shell is the process group
# leader we signal, it forwards SIGTERM and dies with us (PR_SET_PDEATHSIG).
_AP_WRAPPER = ('trap \'kill -TERM "$c" 2>/dev/null\' TERM INT HUP; "$@" < /dev/null > sitl.log 2>&1 & c=$!; '
               'echo "$c" > pid; wait "$c"; s=$?; [ "$s" -gt 128 ] && wait "$c"; echo "exit $s" >> sitl.log')


class ArduPilotSitl(Sitl):
    """ArduCopter SITL (``--model quad``) instances of a ``build/sitl`` folder. ``defaults``: the
    copter.parm to load (default: found next to the build or in ArduPilot's Tools/autotest)."""

    autopilot = "ardupilot"
    name = "ArduPilot"

    def __init__(self, build, homes, run_dir, params=(), *, defaults: str | os.PathLike | None = None, **kw):
        super().__init__(build, homes, run_dir, params, **kw)
        self.defaults_arg = defaults

    def _prepare(self) -> None:
        self.build = find_ardupilot_build(self.build)
        self.defaults = find_copter_defaults(self.build, self.defaults_arg)

    def _workdir_name(self, i: int) -> str:
        return f"i{i}"

    def _spawn(self, i: int, home: Home, wd: Path) -> Instance:
        lines = [f"SYSID_THISMAV {i + 1}"] + [f"{k} {v}" for k, v in self.params.items() if k != "SYSID_THISMAV"]
        (wd / "extra.parm").write_text("\n".join(lines) + "\n")
        cmd = [str(self.build / "bin" / "arducopter"), "--model", "quad", "--speedup", "1",
               f"--sim-address={HOST}", "--serial0", "tcp:0", "--defaults", f"{self.defaults},{wd / 'extra.parm'}",
               f"-I{i}", "--home", f"{home[0]:.8f},{home[1]:.8f},{home[2]:.3f},0"]
        proc = self._popen(["bash", "-c", _AP_WRAPPER, "tvgf-ardupilot-sitl", *cmd], wd)
        return Instance(i, i + 1, home, ardupilot_url(i), wd, wd / "sitl.log", proc, proc.pid)


def launcher(autopilot: str, build, homes, run_dir, params=(), **kw) -> Sitl:
    """``Px4Sitl`` or ``ArduPilotSitl`` by name ("px4" | "ardupilot")."""
    if autopilot == "px4":
        kw.pop("defaults", None)
        return Px4Sitl(build, homes, run_dir, params, **kw)
    if autopilot == "ardupilot":
        return ArduPilotSitl(build, homes, run_dir, params, **kw)
    raise InputError(f"SITL autopilot {autopilot!r}: expected one of {', '.join(AUTOPILOTS)}")
