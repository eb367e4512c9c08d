"""PX4 custom flight modes as carried in HEARTBEAT.custom_mode.

PX4's main and sub mode numbers are not part of MAVLink's common dialect, so
they are defined here once.  Values are those of PX4-Autopilot
``src/modules/commander/px4_custom_mode.h`` (enum PX4_CUSTOM_MAIN_MODE and
PX4_CUSTOM_SUB_MODE_AUTO)::

    union px4_custom_mode { struct { uint16_t reserved; uint8_t main_mode;
                                     uint8_t sub_mode; }; uint32_t data; };

so on the wire ``custom_mode = (main_mode << 16) | (sub_mode << 24)``.
"""

from __future__ import annotations

from typing import NamedTuple

# enum PX4_CUSTOM_MAIN_MODE (px4_custom_mode.h)
MAIN_MANUAL = 1
MAIN_ALTCTL = 2
MAIN_POSCTL = 3
MAIN_AUTO = 4
MAIN_ACRO = 5
MAIN_OFFBOARD = 6
MAIN_STABILIZED = 7
MAIN_RATTITUDE = 8

# enum PX4_CUSTOM_SUB_MODE_AUTO (px4_custom_mode.h)
SUB_AUTO_READY = 1
SUB_AUTO_TAKEOFF = 2
SUB_AUTO_LOITER = 3
SUB_AUTO_MISSION = 4
SUB_AUTO_RTL = 5
SUB_AUTO_LAND = 6

_MAIN_SHIFT = 16
_SUB_SHIFT = 24


class Px4Mode(NamedTuple):
    """A PX4 flight mode: main mode and (for AUTO) sub mode; sub is 0 otherwise."""

    main: int
    sub: int = 0

    @property
    def custom_mode(self) -> int:
        """The 32-bit HEARTBEAT.custom_mode value."""
        return encode_custom_mode(self.main, self.sub)

    @property
    def name(self) -> str:
        return mode_name(self.main, self.sub)


def encode_custom_mode(main: int, sub: int = 0) -> int:
    """Pack PX4 main/sub mode into HEARTBEAT.custom_mode (uint32)."""
    return ((int(main) & 0xFF) << _MAIN_SHIFT) | ((int(sub) & 0xFF) << _SUB_SHIFT)


def decode_custom_mode(custom_mode: int) -> Px4Mode:
    """Unpack HEARTBEAT.custom_mode into (main, sub)."""
    custom_mode = int(custom_mode)
    return Px4Mode((custom_mode >> _MAIN_SHIFT) & 0xFF, (custom_mode >> _SUB_SHIFT) & 0xFF)


# Modes the simulator flies.
HOLD = Px4Mode(MAIN_AUTO, SUB_AUTO_LOITER)
TAKEOFF = Px4Mode(MAIN_AUTO, SUB_AUTO_TAKEOFF)
LAND = Px4Mode(MAIN_AUTO, SUB_AUTO_LAND)
RTL = Px4Mode(MAIN_AUTO, SUB_AUTO_RTL)
MISSION = Px4Mode(MAIN_AUTO, SUB_AUTO_MISSION)
POSCTL = Px4Mode(MAIN_POSCTL)
OFFBOARD = Px4Mode(MAIN_OFFBOARD)

_MAIN_NAMES = {
    MAIN_MANUAL: "MANUAL", MAIN_ALTCTL: "ALTCTL", MAIN_POSCTL: "POSCTL",
    MAIN_AUTO: "AUTO", MAIN_ACRO: "ACRO", MAIN_OFFBOARD: "OFFBOARD",
    MAIN_STABILIZED: "STABILIZED", MAIN_RATTITUDE: "RATTITUDE",
}
_SUB_NAMES = {
    SUB_AUTO_READY: "READY", SUB_AUTO_TAKEOFF: "TAKEOFF", SUB_AUTO_LOITER: "LOITER",
    SUB_AUTO_MISSION: "MISSION", SUB_AUTO_RTL: "RTL", SUB_AUTO_LAND: "LAND",
}


def mode_name(main: int, sub: int = 0) -> str:
    """Human name, e.g. 'AUTO.LOITER', 'OFFBOARD'."""
    m = _MAIN_NAMES.get(main, f"MAIN{main}")
    if main == MAIN_AUTO:
        return f"{m}.{_SUB_NAMES.get(sub, f'SUB{sub}')}"
    return m
