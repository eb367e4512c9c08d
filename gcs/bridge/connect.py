"""The connect phase: every vehicle heard, with a position, a local-frame origin and a GPS fix.

Waits (``connect_timeout_s``) for each vehicle's HEARTBEAT, LOCAL_POSITION_NED, origin
(GPS_GLOBAL_ORIGIN, requested with MAV_CMD_REQUEST_MESSAGE) and GPS fix; asks for the telemetry
streams the bridge relies on; shows a live table on a terminal; names a missing vehicle with what
is missing.
"""
from __future__ import annotations

import asyncio
import sys

from pymavlink.dialects.v20 import common as mavlink

from gcs.errors import FlightError

__all__ = ["connect", "table", "missing"]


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
    if v.position_time_s is None:
        return "HEARTBEAT but no LOCAL_POSITION_NED (no position estimate yet?)"
    if v.frame is None:
        return "no local-frame origin (no GPS_GLOBAL_ORIGIN and no GLOBAL_POSITION_INT)"
    if v.gps_fix is not None and v.gps_fix < mavlink.GPS_FIX_TYPE_3D_FIX:
        return f"GPS fix type {v.gps_fix} < 3D fix"
    return None


async def connect(f) -> None:
    opt = f.opt
    f.log(f"connecting to {len(f.vehicles)} vehicle(s) ...")
    end = f.now() + opt.connect_timeout_s
    requested: dict[int, float] = {}
    last_table = 0.0
    tty = sys.stdout.isatty() and not opt.quiet and not opt.json_out
    hz = f.position_rate_hz
    while True:
        now = f.now()
        f.transport.poll(now)
        for v in f.vehicles:
            # streams are asked for once per vehicle in any case (the rates matter: without it a
            # PX4 onboard link keeps its defaults), then every second until the origin is known
            if v.heartbeat_time_s is not None and v.autopilot is not None and (id(v) not in requested or (
                    (v.origin_source != "GPS_GLOBAL_ORIGIN" or v.positions_received < 2)
                    and now - requested[id(v)] > 1.0)):
                requested[id(v)] = now
                f.transport.request_streams(v, hz)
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
