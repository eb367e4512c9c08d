"""The fleet's hot paths of gcs.mavlink.framing against pymavlink itself (the reference): setpoints in,
LOCAL_POSITION_NED out, byte for byte."""
from hypothesis import given, strategies as st
from pymavlink.dialects.v20 import common as M

from gcs.mavlink import framing

f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)


def _frames(msgs, sysid=7):
    enc = M.MAVLink(None, srcSystem=sysid, srcComponent=1)
    out = []
    for m in msgs:
        out.append(m.pack(enc))
        enc.seq = (enc.seq + 1) % 256
    return out


@given(st.lists(f32, min_size=11, max_size=11), st.integers(0, 0xFFFF), st.integers(0, 255),
       st.sampled_from([M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED, M.MAV_FRAME_LOCAL_OFFSET_NED]))
def test_setpoints_decode_exactly_like_pymavlink(values, mask, target, frame):
    sp = M.MAVLink_set_position_target_local_ned_message(123, target, 1, frame, mask, *values)
    frames = _frames([sp, M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), sp])
    fast, other, bad = framing.split_setpoints(b"".join(frames))
    ref = [m for m in M.MAVLink(None).parse_buffer(b"".join(frames)) if m.get_type() == sp.get_type()]
    assert bad == 0 and len(fast) == 2 and other == [frames[1]]
    for f, r in zip(fast, ref):
        for name in framing.FastSetpoint.__slots__[:-2]:
            assert getattr(f, name) == getattr(r, name), name
        assert f.get_srcSystem() == 7 and f.get_type() == r.get_type() and f.get_msgId() == r.get_msgId()


def test_setpoint_frames_bad_crc_signed_and_garbage():
    sp = M.MAVLink_set_position_target_local_ned_message(1, 1, 1, M.MAV_FRAME_LOCAL_NED, 0, 1, 2, 3, 0, 0, 0, 0, 0, 0,
                                                        0, 0)
    good = _frames([sp])[0]
    broken = bytearray(good)
    broken[-1] ^= 0xFF
    assert framing.split_setpoints(bytes(broken)) == ([], [], 1)
    assert framing.split_setpoints(good[:-1]) is None               # truncated: pymavlink's business
    assert framing.split_setpoints(b"\xfe" + good[1:]) is None      # MAVLink 1 marker
    signed = M.MAVLink(None, srcSystem=1, srcComponent=1)
    signed.signing.secret_key = bytes(32)
    signed.signing.sign_outgoing = True
    frame = sp.pack(signed)
    assert framing.split_setpoints(frame) == ([], [frame], 0)       # signed frames go to pymavlink


@given(st.integers(0, 2**32 - 1), st.lists(st.one_of(f32, st.just(0.0)), min_size=6, max_size=6))
def test_local_position_is_packed_like_pymavlink(t_ms, values):
    ours, ref = M.MAVLink(None, srcSystem=3, srcComponent=1), M.MAVLink(None, srcSystem=3, srcComponent=1)
    for _ in range(2):
        mine = framing.pack_local_position(ours, t_ms, *values)
        theirs = M.MAVLink_local_position_ned_message(t_ms, *values).pack(ref)
        ref.seq = (ref.seq + 1) % 256
        assert mine == theirs
    assert ours.seq == ref.seq == 2
    (m,) = M.MAVLink(None).parse_buffer(mine)
    assert (m.time_boot_ms, m.x, m.y, m.z, m.vx, m.vy, m.vz) == (t_ms, *values)    # float32 values: exact

def test_frames_walks_whole_frames_only():
    frames = _frames([M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3),
                      M.MAVLink_local_position_ned_message(5, 0, 0, 0, 0, 0, 0)])
    walk = framing.frames(b"".join(frames))
    assert [(k, n, msgid) for k, n, msgid, _, _ in walk] == [
        (0, len(frames[0]), M.MAVLINK_MSG_ID_HEARTBEAT),
        (len(frames[0]), len(frames[1]), M.MAVLINK_MSG_ID_LOCAL_POSITION_NED)]
    assert framing.frames(b"") == [] and framing.frames(b"\x00") is None and framing.frames(frames[0][:5]) is None
