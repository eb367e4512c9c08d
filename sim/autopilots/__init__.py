"""Autopilot personas of the simulated fleet: one base class, one subclass an autopilot.

* :mod:`.base` - :class:`Persona`: boot, health, parameters, the shared MAVLink protocol (heartbeat,
  parameters, message intervals, REQUEST_MESSAGE, command ACKs, TIMESYNC, setpoint intake),
  arming, braking point, RTL; dispatch tables ``MESSAGE_HANDLERS`` / ``COMMAND_HANDLERS``
* :mod:`.px4` - :class:`Px4Persona` (PX4 1.14-like)
* :mod:`.arducopter` - :class:`ArduCopterPersona` (ArduCopter 4.x-like)
* :mod:`.messages` - the message builders and the telemetry stream table
* :mod:`.params` - the parameter store (wire encoding, what a PARAM_SET may change)
* :mod:`.px4_params`, :mod:`.arducopter_params` - each persona's parameter table

:func:`persona_class` maps an :class:`sim.spec.AutopilotKind` to its class.
"""
from __future__ import annotations

from typing import Dict, Type

from gcs.errors import InputError
from sim.autopilots.arducopter import ArduCopterPersona
from sim.autopilots.base import Persona
from sim.autopilots.px4 import Px4Persona
from sim.spec import AutopilotKind

__all__ = ["Persona", "Px4Persona", "ArduCopterPersona", "PERSONAS", "persona_class"]

#: --autopilot NAME -> persona class
PERSONAS: Dict[AutopilotKind, Type[Persona]] = {AutopilotKind.PX4: Px4Persona,
                                                AutopilotKind.ARDUPILOT: ArduCopterPersona}


def persona_class(kind, where: str = "autopilot") -> Type[Persona]:
    """The persona class of ``kind`` (an AutopilotKind or its value); InputError naming ``where``
    if there is none."""
    try:
        return PERSONAS[AutopilotKind(kind)]
    except ValueError:
        raise InputError(f"{where}: expected one of {', '.join(k.value for k in AutopilotKind)}, "
                         f"got {kind!r}") from None
