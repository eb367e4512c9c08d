"""How the bridge talks to its vehicles: one interface, injected into the flight.

The flight's phases (:mod:`gcs.bridge.flight`) and its tick (:mod:`gcs.bridge.ticker`) only call
the methods below; :class:`gcs.bridge.pymavlink_transport.PymavlinkTransport` implements them with
raw MAVLink (our links, signing, the .tlog), :class:`gcs.bridge.mavsdk_transport.MavsdkTransport`
through MAVSDK-Python's plugins. Actions return a MAV_RESULT (MAVSDK results are mapped onto it)
or None when nothing answered; the retry and confirmation loops around them are written once, in
the phases.

Setpoints reach a transport as :class:`LocalSetpoint`: a kind and whole vectors in the vehicle's
OWN local NED frame (m, m/s, m/s^2), already converted from the mission frame.
"""
from __future__ import annotations

import abc
import enum
from dataclasses import dataclass, field

import numpy as np

__all__ = ["SetpointType", "LocalSetpoint", "Transport"]


class SetpointType(str, enum.Enum):
    """The whole-vector inputs PX4 documents for multicopters and ArduCopter accepts in GUIDED."""

    POSITION = "position"
    VELOCITY = "velocity"
    ACCEL = "accel"
    PVA = "pva"                # position + velocity + acceleration


@dataclass(frozen=True)
class LocalSetpoint:
    """One setpoint in the vehicle's local NED frame; unused vectors are zeros."""

    type: SetpointType
    p_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    v_m_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    a_m_s2: np.ndarray = field(default_factory=lambda: np.zeros(3))


class Transport(abc.ABC):
    """The bridge's side of the links to every vehicle of a mission."""

    name = "abstract"
    on_event = None        # callback(kind, text, vehicle): set by the flight

    @abc.abstractmethod
    def open(self, vehicles) -> None:
        """Open what the vehicles need (their ``url``); set each ``v.link``. Raises InputError."""

    @abc.abstractmethod
    def close(self) -> None:
        """Close every link (idempotent)."""

    def attach(self, loop) -> None:
        """Read telemetry in the background between ticks (event-loop readers)."""

    def detach(self, loop) -> None:
        """Stop background reading: the tick drains the links itself with :meth:`poll`."""

    @abc.abstractmethod
    def poll(self, now: float) -> None:
        """Hand every message that has arrived to its Vehicle (never blocks)."""

    def heartbeat(self) -> None:
        """One GCS HEARTBEAT to every vehicle (called at 1 Hz for the whole flight)."""

    def request_interval(self, v, msg_id: int, rate_hz: float) -> None:
        """Ask v to send message ``msg_id`` at ``rate_hz`` (MAV_CMD_SET_MESSAGE_INTERVAL; fire and forget);
        ``rate_hz`` 0: stop sending it (interval -1)."""

    def request_origin(self, v) -> None:
        """Ask v once for its local-frame origin (GPS_GLOBAL_ORIGIN; fire and forget)."""

    @abc.abstractmethod
    def send_setpoint(self, v, sp: LocalSetpoint, time_boot_ms: int) -> None:
        """Send one setpoint to v (never blocks)."""

    @abc.abstractmethod
    async def request_mode(self, v, what: str) -> int | None:
        """Ask for mode ``what`` (offboard | hold | land | rtl); MAV_RESULT or None."""

    @abc.abstractmethod
    async def arm(self, v) -> int | None: ...

    @abc.abstractmethod
    async def disarm(self, v) -> int | None: ...

    @abc.abstractmethod
    async def takeoff(self, v, altitude_m: float) -> int | None:
        """Take off to ``altitude_m`` as the autopilot reads MAV_CMD_NAV_TAKEOFF param 7 (PX4: AMSL,
        ArduCopter: above home)."""

    @abc.abstractmethod
    async def land(self, v) -> int | None: ...

    def flush(self) -> None:
        """Flush logs (.tlog) at least once a second."""

    def stats(self, vehicles) -> dict:
        """Link counters for summary.json ``link`` (received, lost, bad frames, unsigned rejected)."""
        return {}
