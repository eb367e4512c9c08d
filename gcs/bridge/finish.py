"""The finish phase (normal end, abort, Ctrl-C): hold, then land (or the autopilot's own hold).

Every vehicle that streams holds first; vehicles already on the ground are disarmed; the others
are told MAV_CMD_NAV_LAND (``on_finish: land``, or any end that is not a completed flight) or the
autopilot's hold mode (PX4 AUTO.LOITER, ArduCopter BRAKE) with ``on_finish: hold``. Landing waits
(``land_timeout_s``) until every live vehicle is disarmed; a vehicle that stays on the ground armed
for 3 s is disarmed by the bridge. What is not confirmed is an event.
"""
from __future__ import annotations

import asyncio

from pymavlink.dialects.v20 import common as mavlink

from gcs.bridge.actions import disarm, set_mode
from gcs.bridge.options import FinishAction

__all__ = ["finish"]

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND


async def _finish_one(f, v, what: str) -> None:
    end = f.now() + 10.0
    while f.now() < end:
        if what == "land":
            res = await f.transport.land(v)
            ok = lambda: v.autopilot.is_mode(v.custom_mode, "land") or not v.armed   # noqa: E731
        else:
            res = await f.transport.request_mode(v, "hold")
            ok = lambda: v.autopilot.is_mode(v.custom_mode, "hold")                  # noqa: E731
        t_ack = f.now()
        while res == ACCEPTED and f.now() - t_ack < 1.5 and not ok():
            await asyncio.sleep(0.05)
        if ok():
            v.setpoint_kind = None                     # out of offboard: the stream may stop
            return
        await asyncio.sleep(0.2)
    f.event("warn", f"{what} not confirmed (mode {v.mode_name})", v)


async def finish(f, reason: str) -> None:
    f.phase = "finish"
    for v in f.vehicles:
        if v.setpoint_kind is not None and v.held is None:
            f.supervisor.hold(v, f"finish ({reason})")
    if getattr(f, "arm_commanded", False) and any(not v.armed for v in f.vehicles):   # all armed: nothing pending
        # an ARM sent just before an interrupt may be carried out after it: the bridge's view is only as
        # new as the last HEARTBEAT (1 Hz), so wait for one sent after the command could act (issue 11:
        # a Ctrl-C 0.05 s into the arm phase left all six armed on the ground, the summary saying none)
        t0 = f.now() + 0.3
        while f.now() < t0 + 2.5 and any(v.heartbeat_time_s is not None and v.heartbeat_time_s < t0
                                         for v in f.vehicles):
            await asyncio.sleep(0.1)
    airborne = [v for v in f.vehicles if v.armed and v.failsafe is None]
    on_ground = [v for v in airborne if v.landed_state == ON_GROUND]
    flying = [v for v in airborne if v not in on_ground]
    if on_ground:
        await asyncio.gather(*(disarm(f, v) for v in on_ground))
        # a vehicle still armed was taking off (its landed state lags the climb; issue 11: an interrupt
        # 0.3 s into the takeoff left all six armed in AUTO.LOITER at 3 m): it is flying, land it
        flying += [v for v in on_ground if v.armed]
    what = "hold" if (f.opt.on_finish == FinishAction.HOLD and reason == "completed") else "land"
    if flying:
        f.log(f"{'landing' if what == 'land' else 'holding'} {len(flying)} vehicle(s) ({reason})")
    await asyncio.gather(*(_finish_one(f, v, what) for v in flying))
    failsafed = [v for v in f.vehicles if v.failsafe is not None and v.armed]
    if what == "land" and failsafed:
        await asyncio.gather(*(_finish_one(f, v, "land") for v in failsafed))
    if what != "land":
        return
    end = f.now() + f.opt.land_timeout_s
    ground_since: dict[int, float] = {}
    disarming: set[int] = set()
    tasks = []

    def alive(v):
        return v.heartbeat_time_s is not None and f.now() - v.heartbeat_time_s < 3.0
    try:
        while f.now() < end and any(v.armed for v in f.vehicles if alive(v)):
            for v in f.vehicles:
                if v.armed and v.landed_state == ON_GROUND:
                    t0 = ground_since.setdefault(id(v), f.now())
                    if f.now() - t0 > 3.0 and id(v) not in disarming:      # the autopilot did not auto-disarm
                        disarming.add(id(v))
                        tasks.append(asyncio.get_running_loop().create_task(disarm(f, v)))
            await asyncio.sleep(0.2)
    finally:
        for t in tasks:
            t.cancel()
        if tasks:
            await asyncio.gather(*tasks, return_exceptions=True)
    left = [v.name for v in f.vehicles if v.armed]
    if left:
        f.event("warn", f"still armed (not confirmed landed) after {f.opt.land_timeout_s:g} s: {', '.join(left)}")
    else:
        f.log("all vehicles landed and disarmed")
    # after "Disarmed by landing" PX4 goes back to OFFBOARD (disarmed); the next flight could not arm
    # there without a stream: leave it for AUTO.LOITER now
    back = [v for v in f.vehicles if v.autopilot is not None and v.autopilot.kind == "px4" and not v.armed
            and v.in_offboard() and alive(v)]
    if back:
        ok = await asyncio.gather(*(set_mode(f, v, "hold", timeout_s=3.0) for v in back))
        for v, good in zip(back, ok):
            if not good:
                f.event("warn", f"still shows OFFBOARD after landing (mode {v.mode_name})", v)
