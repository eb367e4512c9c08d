"""gcs.bridge.streams: what the bridge asks each vehicle for, and what it turns off."""
from __future__ import annotations

from types import SimpleNamespace

from pymavlink.dialects.v20 import common as M

from gcs.bridge.streams import GRACE_S, MAX_ASKS, MSG_ID, RELIED_ON, UNUSED, StreamRequests


def _vehicle():
    return SimpleNamespace(last_seen={}, origin_source=None)


def test_unused_streams_are_turned_off_once_unless_forwarding():
    v = _vehicle()
    q = StreamRequests(30.0, quiet_unused=True)
    first = q.due(v, 0.0)
    off = [it for it in first if it[0] == "interval" and it[2] == 0.0]
    assert [it[1] for it in off] == list(UNUSED) == ["ATTITUDE", "ATTITUDE_QUATERNION", "VFR_HUD",
                                                     "POSITION_TARGET_LOCAL_NED"]
    assert not any(it[2] == 0.0 for it in q.due(v, 10.0) if it[0] == "interval")      # once
    assert q.summary()["turned_off"] == list(UNUSED)
    keep = StreamRequests(30.0)                          # --forward: the operator's GCS wants them
    assert not any(it[2] == 0.0 for it in keep.due(v, 0.0) if it[0] == "interval")
    assert keep.summary()["turned_off"] == []
    assert not set(UNUSED) & set(RELIED_ON)
    assert MSG_ID["ATTITUDE"] == M.MAVLINK_MSG_ID_ATTITUDE


def test_relied_on_streams_are_asked_again_after_the_grace_then_reported_unavailable():
    v = _vehicle()
    q = StreamRequests(40.0)
    first = {it[1]: it[2] for it in q.due(v, 0.0) if it[0] == "interval"}
    assert set(first) == set(RELIED_ON) and first["LOCAL_POSITION_NED"] == 40.0 and first["GPS_RAW_INT"] == 1.0
    v.last_seen = {name: 0.5 for name in RELIED_ON if name != "BATTERY_STATUS"}
    t = 0.0
    for _ in range(MAX_ASKS - 1):
        t += GRACE_S + 0.1
        again = [it[1] for it in q.due(v, t) if it[0] == "interval"]
        assert again == ["BATTERY_STATUS"]
    t += GRACE_S + 0.1
    assert not [it for it in q.due(v, t) if it[0] == "interval"]
    assert q.summary()["unavailable"] == ["BATTERY_STATUS"]


def test_the_origin_is_asked_for_with_a_growing_interval():
    v = _vehicle()
    q = StreamRequests(30.0)
    asks = [t / 10 for t in range(0, 300) if ("origin",) in q.due(v, t / 10)]
    assert asks[:5] == [0.0, 1.0, 3.0, 7.0, 15.0] and asks[5] == 23.0
    v.origin_source = "GPS_GLOBAL_ORIGIN"
    assert ("origin",) not in q.due(v, 100.0)
