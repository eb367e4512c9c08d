"""Commands with resends (gcs.bridge.commands): the wait for an ACK is registered before the send and
always removed, resends count in ``confirmation``, per-autopilot unset parameters."""
import asyncio
import math
from types import SimpleNamespace

from pymavlink.dialects.v20 import common as M

from gcs.bridge.commands import expect_ack, send_command
from gcs.mavlink.modes import Autopilot


def _vehicle(kind="px4"):
    return SimpleNamespace(sysid=3, compid=1, acks={}, autopilot=Autopilot(kind))


def test_unanswered_command_is_resent_and_leaves_no_future_behind():
    v = _vehicle()
    sent = []

    async def run():
        return await send_command(lambda v, m: sent.append(m), v, M.MAV_CMD_NAV_LAND, [], attempts=3, interval_s=0.02)
    assert asyncio.run(run()) is None
    assert [m.confirmation for m in sent] == [0, 1, 2]
    assert v.acks == {}                               # timed-out waits are removed


def test_ack_arriving_during_the_send_is_not_missed():
    v = _vehicle()

    def send(v_, m):                                  # the autopilot answers at once
        for fut in v.acks.get(m.command, []):
            fut.set_result(M.MAV_RESULT_ACCEPTED)

    async def run():
        return await send_command(send, v, M.MAV_CMD_COMPONENT_ARM_DISARM, [1.0])
    assert asyncio.run(run()) == M.MAV_RESULT_ACCEPTED and v.acks == {}


def test_expect_ack_cleans_up_on_cancel():
    v = _vehicle()

    async def run():
        with expect_ack(v, 400) as fut:
            assert v.acks[400] == [fut]
        return fut
    fut = asyncio.run(run())
    assert fut.cancelled() and v.acks == {}


def test_unset_parameters_are_nan_for_px4_and_zero_for_ardupilot():
    """ArduCopter SITL aborts on a NaN it computes with (NAV_TAKEOFF param 3: is_zero(param3))."""
    for kind, check in (("px4", math.isnan), ("ardupilot", lambda x: x == 0.0)):
        v = _vehicle(kind)
        sent = []

        async def run():
            return await send_command(lambda v_, m: sent.append(m), v, M.MAV_CMD_NAV_TAKEOFF,
                                      [float("nan")] * 6 + [10.0], attempts=1, interval_s=0.01)
        asyncio.run(run())
        m = sent[0]
        assert all(check(x) for x in (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6))
        assert m.param7 == 10.0
