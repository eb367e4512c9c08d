"""The built-in fleet as a child process (``tvgf fleet ...``) on 127.0.0.1, for ``tvgf demo``,
the tests and the benchmarks.

Ports are chosen by the OS, never probed: the child binds every vehicle's listening socket to
port 0 and, once all are bound, writes one JSON line with the ports it got to a pipe it was
handed (``--ready-fd``); :meth:`FleetProcess.start` returns when that line arrives (or raises with
the child's last error line if it exits first). The vehicles send only to the addresses they
hear from (``--api-port-base 0``), so a client connects with ``udpout:127.0.0.1:PORT``
(:meth:`FleetProcess.url`) and is answered on its own ephemeral port.

The child runs in its own session (a terminal Ctrl-C reaches only the parent, which lands the
vehicles first) and, on Linux, gets SIGTERM when the parent dies however it dies
(PR_SET_PDEATHSIG), so no simulator is left running.
"""
from __future__ import annotations

import json
import os
import selectors
import signal
import subprocess
import sys
import tempfile
import time

from gcs.errors import InputError

__all__ = ["FleetProcess"]


def _die_with_parent() -> None:
    """In the child (Linux): SIGTERM when the parent dies. Elsewhere a no-op."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes
        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        pass


class FleetProcess:
    """``tvgf fleet ARGS`` in a child process with OS-chosen ports and a readiness line.

    ``args``: the fleet's options (``--count 3`` or ``--mission M.yaml``, ``--autopilot ...``);
    the port options are added here. ``gcs_link``: also open each vehicle's GCS link (port 0).
    After :meth:`start`: ``vehicles`` (list of dicts with ``name``, ``sysid``, ``api`` and maybe
    ``gcs`` ``{listen_port, send_port}``), ``pid``; after :meth:`stop`: ``stdout``, ``stderr``,
    ``returncode``.

    ``ekf_delay``: s after boot until an ArduCopter vehicle's EKF uses GPS (``--ekf-delay``), short by
    default like ``boot_delay`` and ``arm_delay`` (``tvgf demo`` connects within 15 s); None: the
    persona's own, real timeline (41.3 s), as ``tvgf fleet`` without the option.
    """

    def __init__(self, args=(), *, gcs_link: bool = False, boot_delay: float = 0.0, arm_delay: float = 0.5,
                 ekf_delay: float | None = 1.0, own_session: bool = True, shared: bool = False):
        self.cmd = [sys.executable, "-m", "gcs.cli", "fleet", "--api-port-base", "0", "--listen-port-base", "0",
                    "--boot-delay", f"{boot_delay:g}", "--arm-delay", f"{arm_delay:g}"]
        if ekf_delay is not None:
            self.cmd += ["--ekf-delay", f"{ekf_delay:g}"]
        self.cmd += ["--gcs-link", "--gcs-listen-base", "0"] if gcs_link else ["--no-gcs-link"]
        if shared:
            self.cmd.append("--shared-link")
        self.cmd += [str(a) for a in args]
        self.own_session = own_session
        self.proc: subprocess.Popen | None = None
        self.vehicles: list[dict] = []
        self.pid = None
        self.stdout = self.stderr = ""
        self.returncode = None

    # ------------------------------------------------------------------ life cycle
    def start(self, timeout_s: float = 30.0) -> "FleetProcess":
        rfd, wfd = os.pipe()
        self._out = tempfile.TemporaryFile(mode="w+")
        self._err = tempfile.TemporaryFile(mode="w+")
        try:
            self.proc = subprocess.Popen(self.cmd + ["--ready-fd", str(wfd)], stdout=self._out, stderr=self._err,
                                         text=True, pass_fds=(wfd,), start_new_session=self.own_session,
                                         preexec_fn=_die_with_parent)
        finally:
            os.close(wfd)
        line = b""
        with selectors.DefaultSelector() as sel, os.fdopen(rfd, "rb", buffering=0) as rf:
            sel.register(rf, selectors.EVENT_READ)
            end = time.monotonic() + timeout_s
            while not line.endswith(b"\n"):
                left = end - time.monotonic()
                if left <= 0 or not sel.select(left):
                    self.stop()
                    raise InputError(f"fleet did not report ready within {timeout_s:g} s")
                chunk = rf.read(65536)
                if not chunk:                         # the child closed the pipe without a line: it exited
                    self.stop()
                    err = [ln for ln in self.stderr.splitlines() if ln.strip()]
                    raise InputError(f"fleet did not start: {err[-1] if err else 'exit ' + str(self.returncode)}")
                line += chunk
        info = json.loads(line)
        self.vehicles, self.pid = info["vehicles"], info["pid"]
        return self

    def stop(self, timeout_s: float = 5.0) -> int | None:
        p = self.proc
        if p is None:
            return self.returncode
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        self.returncode = p.returncode
        for name in ("_out", "_err"):
            fh = getattr(self, name, None)
            if fh is not None and not fh.closed:
                fh.seek(0)
                setattr(self, "stdout" if name == "_out" else "stderr", fh.read())
                fh.close()
        self.proc = None
        return self.returncode

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def __enter__(self) -> "FleetProcess":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------------ addresses
    def port(self, i: int = 0, link: str = "api") -> int:
        """UDP port vehicle i (0-based, the fleet's order) listens on for ``link``."""
        return int(self.vehicles[i][link]["listen_port"])

    def url(self, i: int = 0, link: str = "api") -> str:
        """pymavlink URL of vehicle i's link (in shared mode every vehicle has the same one)."""
        return f"udpout:127.0.0.1:{self.port(i, link)}"

    def urls_by_name(self, link: str = "api") -> dict[str, str]:
        return {v["name"]: f"udpout:127.0.0.1:{v[link]['listen_port']}" for v in self.vehicles}
