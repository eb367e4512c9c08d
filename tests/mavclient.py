"""A small raw-pymavlink client with wait helpers, for the fleet's and the bridge's tests.

It talks to one UDP port on 127.0.0.1 from a port the OS chooses (``udpout`` semantics), sending
a GCS HEARTBEAT first so the peer learns where to answer. Use :func:`client_for` with a running
:class:`gcs.cli.fleet_process.FleetProcess`.
"""

from __future__ import annotations

import math
import os
import socket
import time
from typing import Callable, List, Optional, Sequence

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from gcs.mavlink import px4 as pm



def _big_receive_buffer(sock, size: int = 8 << 20) -> None:
    """Enlarge a UDP socket's receive buffer (SO_RCVBUFFORCE as root, else up to rmem_max)."""
    for opt in (getattr(socket, "SO_RCVBUFFORCE", None), socket.SO_RCVBUF):
        if opt is None:
            continue
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, size)
            return
        except OSError:
            continue


class Client:
    """A pymavlink GCS/offboard client on 127.0.0.1.

    Default: sends to ``target_port`` from a port the OS chooses (``udpout``) and says hello with a
    empty datagram so the peer learns where to answer. ``listen=True``: binds a port the OS chooses
    (``port``) and waits to be talked to (``udpin``), as a GCS that vehicles send to; use
    :meth:`talk_to` to say where its commands go.
    """

    def __init__(self, target_port: int, source_system: int = 245, signing_key: Optional[bytes] = None,
                 listen: bool = False, command_pad: float = math.nan):
        self.target = ("127.0.0.1", target_port)
        self.command_pad = command_pad     # unused COMMAND_LONG params: NaN (PX4: "default"), 0 for ArduPilot
        os.environ["MAVLINK20"] = "1"  # start in MAVLink 2 (else mavutil re-creates .mav on the first v2 frame)
        url = "udpin:127.0.0.1:0" if listen else f"udpout:127.0.0.1:{target_port}"
        self.conn = mavutil.mavlink_connection(url, source_system=source_system,
                                               source_component=mavlink.MAV_COMP_ID_MISSIONPLANNER,
                                               dialect="common")
        self.last = {}
        self.texts: List[tuple] = []  # every STATUSTEXT received: (sysid, text, monotonic time)
        _big_receive_buffer(self.conn.port)  # a client not read for seconds must not drop what comes next
        if signing_key is not None:
            self.conn.setup_signing(signing_key, sign_outgoing=True)
        if listen:
            if target_port:
                self.talk_to(target_port)
        else:   # the peer learns our address from our first datagram: an empty one says nothing else
            self.conn.port.sendto(b"", self.target)
        self.port = self.conn.port.getsockname()[1]

    def talk_to(self, port: int) -> None:
        """(listen mode) send to 127.0.0.1:port from now on."""
        target = ("127.0.0.1", port)
        self.conn.last_address = target
        if hasattr(self.conn, "clients"):
            self.conn.clients.add(target)
            self.conn.clients_last_alive[target] = time.time() + 1e9

    @property
    def mav(self):
        return self.conn.mav

    def close(self) -> None:
        self.conn.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ---- receive
    def recv(self, timeout: float = 0.1):
        m = self.conn.recv_match(blocking=True, timeout=timeout)
        if m is not None:
            self._note(m)
        return m

    def _note(self, m) -> None:
        self.last[(m.get_srcSystem(), m.get_type())] = m
        if m.get_type() == "STATUSTEXT":
            self.texts.append((m.get_srcSystem(), m.text, time.monotonic()))

    def flush(self) -> int:
        """Read (and record) everything already queued on the socket, without waiting."""
        n = 0
        while True:
            m = self.conn.recv_msg()
            if m is None:
                return n
            if m.get_type() != "BAD_DATA":
                self._note(m)
            n += 1

    def wait_text(self, pred: Callable[[str], bool], timeout: float, since: float = 0.0):
        """First STATUSTEXT (already received after ``since`` or arriving
        within ``timeout``) whose text satisfies ``pred``: (sysid, text, t) or None."""
        end = time.monotonic() + timeout
        while True:
            for item in self.texts:
                if item[2] >= since and pred(item[1]):
                    return item
            if time.monotonic() >= end:
                return None
            self.recv(0.05)

    def wait(self, pred: Callable, timeout: float, types: Optional[Sequence[str]] = None):
        """Receive until ``pred(msg)`` is true; returns that message or None."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self.recv(min(0.2, max(0.01, end - time.monotonic())))
            if m is None:
                continue
            if types is not None and m.get_type() not in types:
                continue
            if pred(m):
                return m
        return None

    def wait_type(self, t: str, timeout: float = 5.0, sysid: Optional[int] = None):
        return self.wait(lambda m: sysid is None or m.get_srcSystem() == sysid, timeout, (t,))

    def drain(self, seconds: float) -> List:
        out = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            m = self.recv(0.05)
            if m is not None:
                out.append(m)
        return out

    # ---- send
    def send(self, msg) -> None:
        self.conn.mav.send(msg)

    def command(self, sysid: int, cmd: int, *params: float, compid: int = 1, timeout: float = 2.0,
                resend: int = 1):
        """COMMAND_LONG (params padded with ``command_pad``); returns the COMMAND_ACK or None."""
        p = list(params) + [self.command_pad] * (7 - len(params))
        ack = None
        for _ in range(resend):
            self.mav.command_long_send(sysid, compid, cmd, 0, *p)
            ack = self.wait(lambda m: m.command == cmd and m.get_srcSystem() == sysid, timeout,
                            ("COMMAND_ACK",))
            if ack is not None:
                break
        return ack

    def set_mode(self, sysid: int, mode: pm.Px4Mode, **kw):
        return self.command(sysid, mavlink.MAV_CMD_DO_SET_MODE,
                            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode.main, mode.sub, **kw)

    def set_acm_mode(self, sysid: int, name: str, **kw):
        """MAV_CMD_DO_SET_MODE to ArduCopter mode ``name`` (number from mavutil.mode_mapping_acm)."""
        number = {v: k for k, v in mavutil.mode_mapping_acm.items()}[name]
        return self.command(sysid, mavlink.MAV_CMD_DO_SET_MODE,
                            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number, **kw)

    def wait_acm_mode(self, sysid: int, name: str, timeout: float = 3.0):
        number = {v: k for k, v in mavutil.mode_mapping_acm.items()}[name]
        return self.wait(lambda m: m.get_srcSystem() == sysid and m.custom_mode == number,
                         timeout, ("HEARTBEAT",))

    def heartbeat(self, sysid: int, timeout: float = 3.0):
        return self.wait(lambda m: m.get_srcSystem() == sysid, timeout, ("HEARTBEAT",))

    def wait_mode(self, sysid: int, mode: pm.Px4Mode, timeout: float = 3.0):
        return self.wait(lambda m: m.get_srcSystem() == sysid and m.custom_mode == mode.custom_mode,
                         timeout, ("HEARTBEAT",))

    def wait_armed(self, sysid: int, armed: bool, timeout: float = 5.0):
        flag = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        return self.wait(lambda m: m.get_srcSystem() == sysid and bool(m.base_mode & flag) == armed,
                         timeout, ("HEARTBEAT",))

    def velocity_setpoint(self, sysid: int, vn: float, ve: float, vd: float) -> None:
        tm = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE |
              mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE |
              mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE |
              mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
        self.mav.set_position_target_local_ned_send(0, sysid, 1, mavlink.MAV_FRAME_LOCAL_NED, tm,
                                                    0, 0, 0, vn, ve, vd, 0, 0, 0, 0, 0)

    def position_setpoint(self, sysid: int, n: float, e: float, d: float,
                          frame: int = mavlink.MAV_FRAME_LOCAL_NED) -> None:
        tm = (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE |
              mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE |
              mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE |
              mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
        self.mav.set_position_target_local_ned_send(0, sysid, 1, frame, tm, n, e, d,
                                                    0, 0, 0, 0, 0, 0, 0, 0)

    def stream_for(self, seconds: float, send: Callable[[], None], rate: float = 20.0,
                   on_msg: Optional[Callable] = None) -> None:
        """Call ``send`` at ``rate`` Hz for ``seconds`` while receiving."""
        end = time.monotonic() + seconds
        nxt = time.monotonic()
        while time.monotonic() < end:
            now = time.monotonic()
            if now >= nxt:
                send()
                nxt += 1.0 / rate
            m = self.recv(max(0.0, min(nxt, end) - time.monotonic()))
            if m is not None and on_msg is not None:
                on_msg(m)


def client_for(fleet, i: int = 0, link: str = "api", **kw) -> Client:
    """A Client for vehicle i of a started FleetProcess (in shared mode one client sees all)."""
    return Client(fleet.port(i, link), **kw)
