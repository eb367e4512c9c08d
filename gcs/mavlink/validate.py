"""Received messages checked at the boundary: finite, in range, before anything uses them.

Every value from the wire is untrusted. :func:`problem` returns why a decoded message cannot be
used (a non-finite or out-of-range field, a value outside its MAVLink enum), or None. The bridge's
vehicles drop such a message, count it and log it once per sender and reason; they never pass it
on, so one bad packet cannot poison a state or stop a tick.

Ranges are generous physical limits, not tuning: positions within 100 km of a vehicle's origin
(local frames are metres about it), altitudes -1 km .. 20 km AMSL, speeds below 200 m/s.
"""
from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

__all__ = ["problem", "LIMITS"]

LIMITS = {
    "local_m": 1e5,                    # |x|, |y| of LOCAL_POSITION_NED
    "local_z_m": 2e4,
    "speed_m_s": 200.0,
    "alt_mm": (-1_000_000, 20_000_000),
}


def _finite(m, names) -> str | None:
    for n in names:
        v = getattr(m, n)
        if not math.isfinite(v):
            return f"{n} = {v}"
    return None


def _local_position(m) -> str | None:
    bad = _finite(m, ("x", "y", "z", "vx", "vy", "vz"))
    if bad:
        return f"non-finite {bad}"
    if max(abs(m.x), abs(m.y)) > LIMITS["local_m"] or abs(m.z) > LIMITS["local_z_m"]:
        return f"position ({m.x:.4g}, {m.y:.4g}, {m.z:.4g}) m out of range"
    if max(abs(m.vx), abs(m.vy), abs(m.vz)) > LIMITS["speed_m_s"]:
        return f"velocity ({m.vx:.4g}, {m.vy:.4g}, {m.vz:.4g}) m/s out of range"
    return None


def _latlon(lat_e7: int, lon_e7: int, alt_mm: int) -> str | None:
    if not -900_000_000 <= lat_e7 <= 900_000_000 or not -1_800_000_000 <= lon_e7 <= 1_800_000_000:
        return f"lat/lon ({lat_e7 * 1e-7:.7g}, {lon_e7 * 1e-7:.7g}) deg out of range"
    lo, hi = LIMITS["alt_mm"]
    if not lo <= alt_mm <= hi:
        return f"altitude {alt_mm / 1000:.6g} m out of range"
    return None


def _global_position(m) -> str | None:
    return _latlon(m.lat, m.lon, m.alt)


def _origin(m) -> str | None:
    return _latlon(m.latitude, m.longitude, m.altitude)


def _in_enum(name: str, field: str):
    values = set(mavlink.enums[name])

    def check(m):
        v = getattr(m, field)
        return None if v in values else f"{field} {v} is not a {name}"
    return check


def _percent(field: str):
    def check(m):
        v = getattr(m, field)
        return None if -1 <= v <= 100 else f"{field} {v} % out of range"
    return check


CHECKS = {
    "LOCAL_POSITION_NED": _local_position,
    "GLOBAL_POSITION_INT": _global_position,
    "GPS_GLOBAL_ORIGIN": _origin,
    "SYS_STATUS": _percent("battery_remaining"),
    "BATTERY_STATUS": _percent("battery_remaining"),
    "GPS_RAW_INT": _in_enum("GPS_FIX_TYPE", "fix_type"),
    "EXTENDED_SYS_STATE": _in_enum("MAV_LANDED_STATE", "landed_state"),
    "STATUSTEXT": _in_enum("MAV_SEVERITY", "severity"),
    "COMMAND_ACK": _in_enum("MAV_RESULT", "result"),
}


def problem(m) -> str | None:
    """Why message m cannot be used, or None."""
    check = CHECKS.get(m.get_type())
    return None if check is None else check(m)
