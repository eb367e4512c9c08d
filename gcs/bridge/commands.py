"""MAVLink commands with resends until acknowledged, and nothing left behind.

Modelled on skybrush-server's ``send_packet_with_retries`` and ``expect_packet()``:
:func:`expect_ack` registers the wait for a COMMAND_ACK *before* the command is sent (an ACK that
arrives at once is not missed) and always removes it afterwards (a timed-out wait does not stay
in the vehicle's table). :func:`send_command` sends COMMAND_LONG up to ``attempts`` times,
``interval_s`` apart, with the ``confirmation`` field counting the resends (MAVLink's command
protocol), and returns the MAV_RESULT or None when nothing answered.

Parameters the caller does not give are filled per autopilot (:meth:`gcs.mavlink.modes.Autopilot.
command_params`: NaN for PX4, 0 for ArduPilot, whose SITL aborts on a NaN it computes with).
"""
from __future__ import annotations

import asyncio
import contextlib

from pymavlink.dialects.v20 import common as mavlink

__all__ = ["expect_ack", "send_command"]


@contextlib.contextmanager
def expect_ack(v, command: int):
    """A future that receives the MAV_RESULT of the next COMMAND_ACK for ``command`` from v."""
    fut = asyncio.get_running_loop().create_future()
    waiting = v.acks.setdefault(command, [])
    waiting.append(fut)
    try:
        yield fut
    finally:
        if fut in waiting:
            waiting.remove(fut)
        if not waiting:
            v.acks.pop(command, None)
        if not fut.done():
            fut.cancel()


async def send_command(send, v, command: int, params=(), attempts: int = 4, interval_s: float = 0.5) -> int | None:
    """COMMAND_LONG ``command`` to vehicle v through ``send(v, msg)``; resent until a COMMAND_ACK
    arrives. Returns its MAV_RESULT, or None after ``attempts`` unanswered sends."""
    p = v.autopilot.command_params(params) if v.autopilot is not None else \
        [float(x) for x in params] + [float("nan")] * (7 - len(params))
    for attempt in range(attempts):
        with expect_ack(v, command) as fut:
            send(v, mavlink.MAVLink_command_long_message(v.sysid, v.compid, command, min(attempt, 255), *p))
            try:
                return await asyncio.wait_for(asyncio.shield(fut), interval_s)
            except asyncio.TimeoutError:
                continue
    return None
