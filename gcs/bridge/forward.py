"""``tvgf fly --forward URL``: every vehicle's traffic relayed to another ground station, as
MAVProxy's ``--out`` does, so an operator watches the same vehicles live in QGroundControl.

Each accepted frame a vehicle sends (after the link's checks: a spoofed or garbled frame is not
relayed) goes out unchanged, signature included, to every forward URL (``udpout:HOST:PORT``, e.g.
QGroundControl's 14550, or ``udpin:HOST:PORT`` to wait for the ground station to call first).
What the ground station sends back is routed by its ``target_system`` to that vehicle's link (0:
to all), so its commands and parameter requests reach the vehicles; the flight does not look at it.
"""
from __future__ import annotations

import socket

from pymavlink.dialects.v20 import common as mavlink

from gcs.bridge.link import LinkError, check_url

__all__ = ["Forwarder"]


class _Out:
    def __init__(self, url: str):
        kind, host, port = check_url(url).split(":")
        if kind not in ("udpout", "udpin", "udp"):
            raise LinkError(f"--forward {url}: expected udpout:HOST:PORT or udpin:HOST:PORT")
        self.url = url
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        if kind == "udpout":
            self.peer = (host, int(port))
        else:
            try:
                self.sock.bind((host, int(port)))
            except OSError as exc:
                raise LinkError(f"--forward {url}: cannot listen ({exc.strerror or exc})") from None
            self.peer = None                                 # learned from the ground station's first datagram
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.sent = self.received = self.errors = 0


class Forwarder:
    """Relay between the vehicles' links and the forward URLs; ``route(sysid)`` -> (link, sysid)."""

    def __init__(self, urls, route):
        self.outs = [_Out(u) for u in urls]
        self.route = route

    def frame(self, buf: bytes) -> None:
        """One accepted frame from a vehicle: out to every forward URL."""
        for o in self.outs:
            if o.peer is None:
                continue
            try:
                o.sock.sendto(buf, o.peer)
                o.sent += 1
            except OSError:
                o.errors += 1

    def poll(self) -> None:
        """What the ground stations sent: to the vehicles it targets (never blocks)."""
        for o in self.outs:
            for _ in range(256):
                try:
                    data, addr = o.sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break
                if o.peer is None:
                    o.peer = addr
                try:
                    msgs = o.parser.parse_buffer(data) or []
                except Exception:                            # noqa: BLE001 - pymavlink raises many kinds
                    continue
                for m in msgs:
                    if m.get_type() in ("BAD_DATA", "UNKNOWN"):
                        continue
                    o.received += 1
                    target = getattr(m, "target_system", 0)
                    for link, sysid in self.route(target):
                        link.send_raw(m.get_msgbuf(), sysid)

    def close(self) -> None:
        for o in self.outs:
            o.sock.close()

    def stats(self) -> dict:
        return {o.url: {"sent": o.sent, "received": o.received, "errors": o.errors} for o in self.outs}
