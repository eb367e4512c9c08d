"""The connect phase: every vehicle heard, with a position, a local-frame origin, a GPS fix and
a landed state.

Waits (``connect_timeout_s``) for each vehicle's HEARTBEAT, LOCAL_POSITION_NED, origin
(GPS_GLOBAL_ORIGIN), GPS_RAW_INT and EXTENDED_SYS_STATE, asking for each as
:mod:`gcs.bridge.streams` decides (what is not sent unrequested, as on ArduCopter, is asked for;
what never comes is named); shows a live table on a terminal; names a missing vehicle with what is
missing. ArduCopter's EKF uses GPS only about 40 s after boot: its LOCAL_POSITION_NED starts then.
"""
from __future__ import annotations

import asyncio
import sys

from pymavlink.dialects.v20 import common as mavlink

from gcs.bridge.streams import MSG_ID
from gcs.errors import FlightError

__all__ = ["connect", "table", "missing", "ask"]


def table(f) -> str:
    now = f.now()
    rows = [f"{'agent':<8} {'sysid':>5} {'autopilot':<10} {'mode':<12} {'armed':<5} {'link':>5} "
            f"{'fix':>4} {'batt':>5} {'origin':<8} url"]
    for v in f.vehicles:
        ap = "-" if v.autopilot_raw is None else (v.autopilot.kind if v.autopilot else f"#{v.autopilot_raw}")
        rx = v.link.received.get(v.sysid, 0) if v.link is not None else 0
        lost = v.link.lost.get(v.sysid, 0) if v.link is not None else 0
        q = "-" if rx == 0 else f"{100.0 * rx / (rx + lost):.0f}%"
        if v.heartbeat_time_s is None or now - v.heartbeat_time_s > 3:
            q = "LOST" if v.heartbeat_time_s is not None else "-"
        fix = "-" if v.gps_fix is None else str(v.gps_fix)
        bat = "-" if v.battery_pct is None else f"{v.battery_pct}%"
        org = "yes" if v.frame is not None else "-"
        rows.append(f"{v.name:<8} {v.sysid:>5} {ap:<10} {v.mode_name:<12} {'yes' if v.armed else 'no':<5} "
                    f"{q:>5} {fix:>4} {bat:>5} {org:<8} {v.url}")
    return "\n".join(rows)


def missing(v) -> str | None:
    """What v still lacks to be flown, or None."""
    if v.heartbeat_time_s is None:
        return "no HEARTBEAT (is it running, is the URL/port right, is signing configured alike?)"
    if v.autopilot is None:
        return f"autopilot {v.autopilot_raw} is not PX4 or ArduPilot"
    gone = sorted(v.requests.unavailable) if v.requests is not None else []
    if v.position_time_s is None:
        return ("HEARTBEAT but no LOCAL_POSITION_NED (no position estimate yet? ArduCopter's EKF uses GPS about "
                "40 s after boot)" + (f"; never sent although requested: {', '.join(gone)}" if gone else ""))
    if v.frame is None:
        return "no local-frame origin (no GPS_GLOBAL_ORIGIN and no GLOBAL_POSITION_INT)"
    if v.gps_fix is None:
        return "no GPS_RAW_INT although requested: the GPS fix cannot be checked"
    if v.gps_fix < mavlink.GPS_FIX_TYPE_3D_FIX:
        return f"GPS fix type {v.gps_fix} < 3D fix"
    if "EXTENDED_SYS_STATE" not in v.last_seen:
        return "no EXTENDED_SYS_STATE although requested: the landed state cannot be known"
    return None


def ask(f, v, now: float) -> None:
    """Send what the vehicle's request state says is due (intervals, the origin)."""
    if v.autopilot is None or v.requests is None:
        return
    for item in v.requests.due(v, now):
        if item[0] == "interval":
            f.transport.request_interval(v, MSG_ID[item[1]], item[2])
        else:
            f.transport.request_origin(v)


async def connect(f) -> None:
    opt = f.opt
    f.log(f"connecting to {len(f.vehicles)} vehicle(s) ...")
    end = f.now() + opt.connect_timeout_s
    last_table = 0.0
    tty = sys.stdout.isatty() and not opt.quiet and not opt.json_out
    while True:
        now = f.now()
        f.transport.poll(now)
        for v in f.vehicles:
            if v.heartbeat_time_s is not None:
                ask(f, v, now)
        lacking = [(v, missing(v)) for v in f.vehicles]
        lacking = [(v, why) for v, why in lacking if why]
        if not lacking:
            break
        if tty and now - last_table > 1.0:
            last_table = now
            print("\033[2J\033[H" + table(f), flush=True)
        if now > end:
            f.log(table(f))
            lines = [f"vehicle {v.label()}: {why}" for v, why in lacking]
            for ln in lines:
                f.event("error", ln)
            raise FlightError(f"{len(lacking)} of {len(f.vehicles)} vehicle(s) not ready after "
                              f"{opt.connect_timeout_s:g} s: " + "; ".join(lines))
        await asyncio.sleep(0.1)
    # a moment more for GPS_GLOBAL_ORIGIN where the origin was only estimated
    t_wait = f.now() + 2.0
    while f.now() < t_wait and any(v.origin_source != "GPS_GLOBAL_ORIGIN" for v in f.vehicles):
        await asyncio.sleep(0.1)
    f.log(table(f))
    for v in f.vehicles:
        if v.origin_source != "GPS_GLOBAL_ORIGIN":
            f.event("warn", f"origin estimated from {v.origin_source}", v)
