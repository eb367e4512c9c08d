"""Vehicle actions (mode changes, arming, disarming, takeoff): the retry-and-confirm loops, written
once for every transport.

Each function asks through the flight's transport (:mod:`gcs.bridge.transport`: a MAV_RESULT or
None) and then waits for the vehicle's HEARTBEAT (or its position) to confirm; the autopilot's
refusal text (STATUSTEXT, chunks joined) is quoted in the error.
"""
from __future__ import annotations

import asyncio

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.bridge.vehicle import result_name
from gcs.errors import FlightError

__all__ = ["set_mode", "arm", "disarm", "takeoff", "takeoff_done", "takeoff_altitude_param"]

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED


async def _confirm(f, pred, seconds: float) -> bool:
    end = f.now() + seconds
    while f.now() < end:
        if pred():
            return True
        await asyncio.sleep(0.05)
    return pred()


async def set_mode(f, v, what: str, timeout_s: float = 5.0) -> bool:
    """Request mode ``what`` (offboard | hold | land | rtl) until the HEARTBEAT shows it."""
    end = f.now() + timeout_s
    is_it = lambda: v.autopilot.is_mode(v.custom_mode, what)   # noqa: E731
    while f.now() < end:
        if is_it():
            return True
        res = await f.transport.request_mode(v, what)
        if res == ACCEPTED:
            if await _confirm(f, is_it, 1.5):
                return True
        else:
            await asyncio.sleep(0.3)
    return is_it()


async def arm(f, v) -> None:
    """Arm v; TEMPORARILY_REJECTED (and the like) is retried every second up to the arm timeout."""
    opt = f.opt
    end = f.now() + opt.arm_timeout_s
    tries, last = 0, None
    if v.autopilot.kind == "px4" and v.in_offboard() and not v.armed:
        # after "Disarmed by landing" PX4 shows OFFBOARD again (measured on SITL), and arming there
        # without a setpoint stream is refused for 30 s ("Arming denied: Resolve system health
        # failures first"): leave it for the autopilot's hold first
        f.event("info", "PX4 shows OFFBOARD while disarmed (after a landing); switching to AUTO.LOITER "
                        "before arming", v)
        if not await set_mode(f, v, "hold"):
            raise FlightError(f"vehicle {v.label()}: cannot leave OFFBOARD before arming (mode {v.mode_name}, "
                              f"{v.last_text()!r})")
    if v.autopilot.offboard_before_arming and not await set_mode(f, v, "offboard"):
        raise FlightError(f"vehicle {v.label()}: {v.autopilot.offboard_name} refused before arming "
                          f"(mode {v.mode_name}, {v.last_text()!r})")
    while f.now() < end:
        if v.armed:
            return
        t_sent = f.now()
        res = await f.transport.arm(v)
        tries += 1
        if res == ACCEPTED:
            if await _confirm(f, lambda: v.armed, 2.0):
                return
        else:
            text = v.last_text(t_sent - 0.5)
            last = f"{result_name(res)}{(': ' + repr(text)) if text else ''}"
            await asyncio.sleep(1.0)
    raise FlightError(f"vehicle {v.label()}: arming refused after {tries} attempt(s) in "
                      f"{opt.arm_timeout_s:g} s (last answer {last})")


async def disarm(f, v, timeout_s: float = 5.0) -> None:
    """Disarm a vehicle on the ground; waits for its HEARTBEAT to confirm."""
    end = f.now() + timeout_s
    while v.armed and f.now() < end:
        res = await f.transport.disarm(v)
        if res == ACCEPTED:
            await _confirm(f, lambda: not v.armed, 1.5)
        else:
            await asyncio.sleep(0.3)


def takeoff_altitude_param(v, local_target: np.ndarray) -> float:
    """MAV_CMD_NAV_TAKEOFF param 7 for the local NED target (3,): PX4 takes the AMSL altitude,
    ArduCopter the altitude above home (its local origin)."""
    if v.autopilot.takeoff_alt_is_amsl:
        return float(v.origin[2] - local_target[2])
    return float(-local_target[2])


TAKEOFF_ALT_TOL_M = 1.0        # |altitude - target| counted as "there": the entry then flies every
                               # vehicle to its exact altitude (PX4 through MAVSDK climbs relative to
                               # its home, which can sit 0.4 m off its EKF origin: 10.4 m for 10 m)
TAKEOFF_VZ_TOL_M_S = 0.5
TAKEOFF_VH_TOL_M_S = 0.5       # PX4's hover velocity estimate wanders 0.2-0.6 m/s (SITL): not 0.1
TAKEOFF_SETTLE_S = 1.0         # within all of these for this long


def takeoff_done(v, local_target) -> bool:
    """The autopilot says the takeoff is over (PX4 leaves AUTO.TAKEOFF for AUTO.LOITER; both report
    landed state IN_AIR) and the vehicle is at the altitude, not climbing, not drifting."""
    if v.autopilot.kind == "px4" and v.autopilot.is_mode(v.custom_mode, "takeoff"):
        return False
    if v.landed_state not in (mavlink.MAV_LANDED_STATE_IN_AIR, mavlink.MAV_LANDED_STATE_UNDEFINED):
        return False
    vel = v.velocity_local_m_s
    return (abs(v.position_local_m[2] - local_target[2]) < TAKEOFF_ALT_TOL_M and abs(vel[2]) < TAKEOFF_VZ_TOL_M_S
            and float(np.hypot(vel[0], vel[1])) < TAKEOFF_VH_TOL_M_S)


async def takeoff(f, v) -> None:
    """Take off to the formation plane above where v stands; returns when it is there, settled."""
    opt = f.opt
    p, _ = v.mission_pos_vel()
    local = v.frame.to_local(np.array([p[0], p[1], -opt.altitude_m]))       # mission NED -> local
    alt = takeoff_altitude_param(v, local)
    if v.autopilot.kind == "ardupilot":
        await set_mode(f, v, "offboard")                                    # GUIDED before takeoff
    end = f.now() + opt.takeoff_timeout_s
    res = None
    while f.now() < end:
        res = await f.transport.takeoff(v, alt)
        if res == ACCEPTED:
            break
        await asyncio.sleep(0.5)
    if res != ACCEPTED:
        raise FlightError(f"vehicle {v.label()}: takeoff refused ({result_name(res)} {v.last_text()!r})")
    since = None
    while f.now() < end:
        if not v.armed:
            raise FlightError(f"vehicle {v.label()}: disarmed during takeoff ({v.last_text()!r})")
        if any(v.autopilot.is_mode(v.custom_mode, m) for m in ("land", "rtl")):
            # the autopilot gave up the takeoff (a failsafe of its own): say so now, with its reason
            raise FlightError(f"vehicle {v.label()}: the autopilot switched to {v.mode_name} during the takeoff "
                              f"(at {-v.position_local_m[2]:.1f} m local, velocity "
                              f"{np.round(v.velocity_local_m_s, 2).tolist()} m/s; last text {v.last_text()!r})")
        if takeoff_done(v, local):
            since = since if since is not None else f.now()
            if f.now() - since >= TAKEOFF_SETTLE_S:
                return
        else:
            since = None
        await asyncio.sleep(0.05)
    raise FlightError(f"vehicle {v.label()}: did not reach {opt.altitude_m:g} m and settle within "
                      f"{opt.takeoff_timeout_s:g} s (at {-v.position_local_m[2]:.1f} m local, mode {v.mode_name}, "
                      f"velocity {np.round(v.velocity_local_m_s, 2).tolist()} m/s)")
