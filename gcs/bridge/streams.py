"""What the bridge asks each vehicle to send, and how often it asks again.

Real autopilots differ: PX4's onboard link streams a dozen messages by default (LOCAL_POSITION_NED
at 30 Hz), ArduCopter sends nothing but HEARTBEAT, TIMESYNC, STATUSTEXT and PARAM_VALUE on a new
link (measured on SITL). So the bridge asks with MAV_CMD_SET_MESSAGE_INTERVAL for every message it
relies on (:data:`RELIED_ON`), once when the vehicle is first heard, and again only for a message
that has not arrived ``GRACE_S`` after the request (at most ``MAX_ASKS`` times; then it is reported
as unavailable). The local-frame origin is asked for with MAV_CMD_REQUEST_MESSAGE(GPS_GLOBAL_ORIGIN)
with a growing interval (1, 2, 4, 8 s, then every 8 s): before its EKF has an origin, ArduPilot
acknowledges the request as ACCEPTED and sends nothing, so asking every second only adds traffic.

PX4 also streams, unasked, what the bridge never reads (:data:`UNUSED`: ATTITUDE at 100 Hz,
ATTITUDE_QUATERNION at 50 Hz, VFR_HUD and POSITION_TARGET_LOCAL_NED at 10 Hz on SIH's onboard
link: 170 of its ~300 messages a second). Unless an operator's ground station listens through
``--forward`` (its attitude display needs them), they are turned off once, when the vehicle is
first heard: MAV_CMD_SET_MESSAGE_INTERVAL with interval -1, "disable" in MAVLink's common.xml.
"""
from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

__all__ = ["RELIED_ON", "UNUSED", "StreamRequests", "GRACE_S", "MAX_ASKS"]

GRACE_S = 3.0        # s after a request before asking again
MAX_ASKS = 3
ORIGIN_BACKOFF_S = (1.0, 2.0, 4.0, 8.0)

#: message -> rate (Hz); None: the loop's position rate
RELIED_ON = {
    "LOCAL_POSITION_NED": None,        # the state x_i of protocol (6)
    "GLOBAL_POSITION_INT": 2.0,        # origin estimate when GPS_GLOBAL_ORIGIN is missing; operator display
    "GPS_RAW_INT": 1.0,                # the GPS fix checked before arming
    "EXTENDED_SYS_STATE": 2.0,         # landed state (takeoff done, landing confirmed)
    "SYS_STATUS": 1.0,                 # battery and pre-arm health
    "BATTERY_STATUS": 0.5,
}

#: streamed unasked by PX4 and never read by the bridge: turned off unless --forward
UNUSED = ("ATTITUDE", "ATTITUDE_QUATERNION", "VFR_HUD", "POSITION_TARGET_LOCAL_NED")


class StreamRequests:
    """The request state of one vehicle. ``due(v, now)`` lists what to send now:
    ``("interval", msg_name, rate_hz)`` (rate 0: turn it off) and ``("origin",)`` items.
    ``quiet_unused``: turn :data:`UNUSED` off, once, when the vehicle is first heard."""

    def __init__(self, position_rate_hz: float, quiet_unused: bool = False):
        self.position_rate_hz = position_rate_hz
        self.quiet_unused = bool(quiet_unused)
        self.quieted = False
        self.asked: dict[str, tuple[float, int]] = {}   # msg -> (last request time, times asked)
        self.origin_asks = 0
        self.origin_next = 0.0
        self.unavailable: set[str] = set()

    def rate_hz(self, name: str) -> float:
        r = RELIED_ON[name]
        return self.position_rate_hz if r is None else r

    def due(self, v, now: float) -> list[tuple]:
        out = []
        if self.quiet_unused and not self.quieted:
            out += [("interval", name, 0.0) for name in UNUSED]
            self.quieted = True
        for name in RELIED_ON:
            if name in self.unavailable:
                continue
            seen = v.last_seen.get(name)
            t_ask, n = self.asked.get(name, (None, 0))
            if t_ask is None:
                out.append(("interval", name, self.rate_hz(name)))
                self.asked[name] = (now, 1)
            elif (seen is None or seen < t_ask) and now - t_ask > GRACE_S:
                if n >= MAX_ASKS:
                    self.unavailable.add(name)
                else:
                    out.append(("interval", name, self.rate_hz(name)))
                    self.asked[name] = (now, n + 1)
        if v.origin_source != "GPS_GLOBAL_ORIGIN" and now >= self.origin_next:
            out.append(("origin",))
            self.origin_next = now + ORIGIN_BACKOFF_S[min(self.origin_asks, len(ORIGIN_BACKOFF_S) - 1)]
            self.origin_asks += 1
        return out

    def summary(self) -> dict:
        return {"asked": {k: n for k, (_, n) in self.asked.items()}, "origin_requests": self.origin_asks,
                "unavailable": sorted(self.unavailable), "turned_off": list(UNUSED) if self.quieted else []}


MSG_ID = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in (*RELIED_ON, *UNUSED)}
