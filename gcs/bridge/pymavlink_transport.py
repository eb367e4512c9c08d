"""The raw-MAVLink transport: our :class:`gcs.bridge.link.Link` per URL (shared by the vehicles on
it), MAVLink 2 signing, the run's .tlog, COMMAND_LONG with resends (:mod:`gcs.bridge.commands`).

Between ticks the links are read by event-loop readers; while the formation tick runs it drains
them itself at the start of each tick (:meth:`PymavlinkTransport.poll`): one batch per tick instead
of an event-loop wake-up per datagram (5,000/s at 100 vehicles and 50 Hz).
"""
from __future__ import annotations

import math
import time

from pymavlink.dialects.v20 import common as mavlink

from gcs.bridge import setpoints as spt
from gcs.bridge.commands import send_command
from gcs.bridge.forward import Forwarder
from gcs.bridge.link import Link, LinkError
from gcs.bridge.transport import LocalSetpoint, SetpointType, Transport
from gcs.bridge.vehicle import HANDLED

__all__ = ["PymavlinkTransport"]

_MASK = {SetpointType.POSITION: spt.MASK_POSITION, SetpointType.VELOCITY: spt.MASK_VELOCITY,
         SetpointType.ACCEL: spt.MASK_ACCEL, SetpointType.PVA: spt.MASK_PVA}


class PymavlinkTransport(Transport):
    name = "pymavlink"

    def __init__(self, source_system: int = 255, key: bytes | None = None, require_signed: bool = False,
                 tlog=None, forward=()):
        self.source_system, self.key, self.require_signed, self.tlog = source_system, key, require_signed, tlog
        self.links: dict[str, Link] = {}
        self.by_link_sysid: dict[tuple[int, int], object] = {}
        self._hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                     mavlink.MAV_STATE_ACTIVE, 3)
        self._vehicles = []
        self._attached = False
        self._closed = False
        self._loop = None
        self._rebind_reported: set = set()
        self.forwarder = Forwarder(forward, self._route) if forward else None
        self.on_event = None               # callback(kind, text, vehicle) for what the flight should log

    # ------------------------------------------------------------------ links
    def open(self, vehicles) -> None:
        for v in vehicles:
            link = self.links.get(v.url)
            if link is None:
                try:
                    link = Link(v.url, self.source_system, self.key, self.require_signed, self.tlog)
                except LinkError as exc:
                    raise LinkError(f"vehicle {v.name} (sysid {v.sysid}): {exc}") from None
                link.decode = HANDLED
                if self.forwarder is not None:
                    link.on_frame = self.forwarder.frame
                link.allow_rebind = lambda sysid, signed, old, new, link=link: self._rebind(link, sysid, signed, old, new)
                link.on_spoof = lambda sysid, old, new, link=link: self._spoofed(link, sysid, old, new)
                if hasattr(link.conn, "on_fd_change"):          # TCP: a reconnect opens a new socket
                    link.conn.on_fd_change = lambda old, new, link=link: self._refd(link, old, new)
                self.links[v.url] = link
            key = (id(link), v.sysid)
            if key in self.by_link_sysid:
                raise LinkError(f"vehicle {v.name}: sysid {v.sysid} used twice on {v.url}")
            self.by_link_sysid[key] = v
            v.link = link
            self._vehicles.append(v)

    def close(self) -> None:
        self._closed = True
        for link in self.links.values():
            link.close()
        if self.forwarder is not None:
            self.forwarder.close()

    def attach(self, loop) -> None:
        if self._attached or self._closed:
            return
        self._loop = loop
        for link in self.links.values():
            loop.add_reader(link.fileno(), self._read, link, None)
        for o in (self.forwarder.outs if self.forwarder is not None else ()):
            loop.add_reader(o.sock.fileno(), self.forwarder.poll)
        self._attached = True

    def detach(self, loop) -> None:
        if not self._attached:
            return
        fds = [link.fileno() for link in self.links.values()]
        fds += [o.sock.fileno() for o in (self.forwarder.outs if self.forwarder is not None else ())]
        for fd in fds:
            try:
                loop.remove_reader(fd)
            except (ValueError, OSError):
                pass
        self._attached = False

    def _rebind(self, link: Link, sysid: int, signed: bool, old, new) -> bool:
        """A vehicle's frames from a new address: accepted with a valid signature, or before it is
        armed; refused (dropped, counted, reported once) otherwise."""
        v = self.by_link_sysid.get((id(link), sysid))
        ok = signed or v is None or not v.armed
        key = (id(link), sysid, ok)
        if key not in self._rebind_reported:
            self._rebind_reported.add(key)
            what = ("accepted (signed)" if signed else "accepted (not armed)") if ok else \
                "refused while armed (unsigned): frames dropped, commands still go to the first address"
            if self.on_event is not None:
                self.on_event("warn", f"frames as sysid {sysid} from {new[0]}:{new[1]}, not {old[0]}:{old[1]}: {what}", v)
        return ok

    def _spoofed(self, link: Link, sysid: int, old, new) -> None:
        """Unsigned frames as sysid from a stranger while the vehicle is still heard at its address."""
        v = self.by_link_sysid.get((id(link), sysid))
        if v is not None and self.on_event is not None:      # other sysids on this link are ignored anyway
            self.on_event("warn", f"frames as sysid {sysid} from {new[0]}:{new[1]} while it is heard at "
                                  f"{old[0]}:{old[1]}: dropped (spoofed; counted)", v)

    def _refd(self, link: Link, old: int, new: int) -> None:
        if self._attached and self._loop is not None:
            try:
                self._loop.remove_reader(old)
            except (ValueError, OSError):
                pass
            self._loop.add_reader(new, self._read, link, None)

    def _read(self, link: Link, now: float | None) -> None:
        now = time.monotonic() if now is None else now
        lid = id(link)
        for m in link.read():
            v = self.by_link_sysid.get((lid, m.get_srcSystem()))
            if v is not None:
                v.handle(m, now)

    def poll(self, now: float) -> None:
        for link in self.links.values():
            self._read(link, now)
        if self.forwarder is not None:
            self.forwarder.poll()

    def _route(self, target: int):
        """(link, sysid) pairs a forward ground station's message for ``target`` goes to (0: all)."""
        return [(v.link, v.sysid) for v in self._vehicles if target in (0, v.sysid)]

    def flush(self) -> None:
        if self.tlog is not None:
            self.tlog.maybe_flush()


    # ------------------------------------------------------------------ output
    def _send(self, v, msg) -> None:
        v.link.send(msg, v.sysid)

    def heartbeat(self) -> None:
        for v in self._vehicles:
            v.link.send(self._hb, v.sysid)

    def _fire(self, v, command: int, p1: float, p2: float = math.nan) -> None:
        p = v.autopilot.command_params([p1, p2])
        p[6] = 0.0                                   # param 7: response target (0 = the requester)
        v.link.send(mavlink.MAVLink_command_long_message(v.sysid, v.compid, command, 0, *p), v.sysid)

    def request_interval(self, v, msg_id: int, rate_hz: float) -> None:
        # interval in us; -1 disables the stream (MAV_CMD_SET_MESSAGE_INTERVAL, common.xml)
        self._fire(v, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), 1e6 / rate_hz if rate_hz > 0 else -1.0)

    def request_origin(self, v) -> None:
        self._fire(v, mavlink.MAV_CMD_REQUEST_MESSAGE, float(mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN))

    def send_setpoint(self, v, sp: LocalSetpoint, time_boot_ms: int) -> None:
        v.link.send(spt.message(v.sysid, v.compid, time_boot_ms, _MASK[sp.type], p=sp.p_m, v=sp.v_m_s,
                                a=sp.a_m_s2), v.sysid)

    # ------------------------------------------------------------------ actions
    async def command(self, v, command: int, params=(), attempts: int = 4, interval_s: float = 0.5):
        return await send_command(self._send, v, command, params, attempts, interval_s)

    async def request_mode(self, v, what: str) -> int | None:
        return await self.command(v, mavlink.MAV_CMD_DO_SET_MODE, v.autopilot.mode_params(what))

    async def arm(self, v) -> int | None:
        return await self.command(v, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0])

    async def disarm(self, v) -> int | None:
        return await self.command(v, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [0.0, 0.0])

    async def takeoff(self, v, altitude_m: float) -> int | None:
        nan = v.autopilot.unset_param
        return await self.command(v, mavlink.MAV_CMD_NAV_TAKEOFF, [nan, nan, nan, nan, nan, nan, altitude_m])

    async def land(self, v) -> int | None:
        return await self.command(v, mavlink.MAV_CMD_NAV_LAND, [])

    # ------------------------------------------------------------------ figures
    def stats(self, vehicles) -> dict:
        links = self.links.values()
        lost = sum(sum(ln.lost.values()) for ln in links)
        rx = sum(sum(ln.received.values()) for ln in links)
        return {
            "messages_received": rx,
            "messages_lost": lost,
            "loss_fraction": lost / (rx + lost) if rx + lost else 0.0,
            "unsigned_rejected": sum(ln.unsigned_rejected for ln in links),
            "bad_frames": sum(ln.bad for ln in links),
            "spoofed_frames": sum(sum(ln.spoofed.values()) for ln in links),
            "tcp_disconnects": sum(ln.disconnects for ln in links),
            "forward": self.forwarder.stats() if self.forwarder is not None else {},
            "per_vehicle": {v.name: {"sysid": v.sysid, "received": v.link.received.get(v.sysid, 0),
                                     "lost": v.link.lost.get(v.sysid, 0), "max_setpoint_gap": v.max_setpoint_gap_s}
                            for v in vehicles if v.link is not None},
        }
