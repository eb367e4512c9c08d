"""ArduCopter flight modes as carried in HEARTBEAT.custom_mode.

ArduCopter puts its ``Mode::Number`` straight into HEARTBEAT.custom_mode
(``GCS_Copter::custom_mode()`` returns ``copter.control_mode``, ArduCopter/GCS_Mavlink.cpp).
The numbers are taken BY NAME from pymavlink's ``mavutil.mode_mapping_acm`` (number -> name),
never written here as literals. (Which modes the simulated ArduCopter flies, arms in and takes off
in is the persona's business: :mod:`sim.autopilots.arducopter`.)

base_mode is built as ``GCS_MAVLINK_Copter::base_mode()`` does: STABILIZE_ENABLED |
MANUAL_INPUT_ENABLED | CUSTOM_MODE_ENABLED always, GUIDED_ENABLED in AUTO, RTL, LOITER,
AVOID_ADSB, FOLLOW, GUIDED, CIRCLE, POSHOLD, BRAKE and SMART_RTL, SAFETY_ARMED when armed
(never AUTO_ENABLED).
"""
from __future__ import annotations

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

NUMBER = {name: num for num, name in mavutil.mode_mapping_acm.items()}   # 'GUIDED' -> 4

STABILIZE = NUMBER["STABILIZE"]
ALT_HOLD = NUMBER["ALT_HOLD"]
AUTO = NUMBER["AUTO"]
GUIDED = NUMBER["GUIDED"]
LOITER = NUMBER["LOITER"]
RTL = NUMBER["RTL"]
LAND = NUMBER["LAND"]
BRAKE = NUMBER["BRAKE"]

#: base_mode gets MAV_MODE_FLAG_GUIDED_ENABLED in these (GCS_MAVLINK_Copter::base_mode())
_GUIDED_FLAG_MODES = tuple(NUMBER[n] for n in ("AUTO", "RTL", "LOITER", "AVOID_ADSB", "FOLLOW", "GUIDED",
                                               "CIRCLE", "POSHOLD", "BRAKE", "SMART_RTL"))


def name(number: int) -> str:
    return mavutil.mode_mapping_acm.get(int(number), f"MODE{number}")


def base_mode(number: int, armed: bool) -> int:
    """HEARTBEAT.base_mode as ArduCopter reports it."""
    b = mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | \
        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if number in _GUIDED_FLAG_MODES:
        b |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    if armed:
        b |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    return b
