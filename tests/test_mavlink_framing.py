"""MAVLink 2 framing (gcs.mavlink.framing): the fast decoder equals pymavlink."""
from __future__ import annotations

from pathlib import Path

from pymavlink.dialects.v20 import common as M




def test_fastpath_decodes_local_position_exactly_like_pymavlink():
    from gcs.mavlink import framing as fastpath
    enc = M.MAVLink(None, srcSystem=9, srcComponent=1)
    msgs = [M.MAVLink_local_position_ned_message(1234, 1.5, -2.25, -10.0, 0.1, 0.0, 0.0),   # truncated zeros
            M.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3),
            M.MAVLink_local_position_ned_message(99, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)]
    frames = []
    for m in msgs:
        frames.append(m.pack(enc))
        enc.seq = (enc.seq + 1) % 256
    fast, other, bad, seqs, raw = fastpath.split(b"".join(frames))
    assert bad == 0 and len(fast) == 2 and [q for _, _, q in seqs] == [0, 1, 2] and raw == []
    ref = [m for m in M.MAVLink(None).parse_buffer(b"".join(frames)) if m.get_type() == "LOCAL_POSITION_NED"]
    for f, r in zip(fast, ref):
        assert (f.time_boot_ms, f.x, f.y, f.z, f.vx, f.vy, f.vz) == (r.time_boot_ms, r.x, r.y, r.z, r.vx, r.vy, r.vz)
        assert f.get_srcSystem() == 9 and f.get_seq() == r.get_seq() and f.get_msgbuf() == bytes(r.get_msgbuf())
    assert [m.get_type() for m in M.MAVLink(None).parse_buffer(other)] == ["HEARTBEAT"]
    broken = bytearray(frames[0])
    broken[-1] ^= 0xFF
    assert fastpath.split(bytes(broken))[2] == 1
    assert fastpath.split(b"\x00garbage") is None
    # frames not in ``decode`` come back raw (for the log), are not decoded, still counted in seqs
    only = {M.MAVLINK_MSG_ID_LOCAL_POSITION_NED}
    fast, other, bad, seqs, raw = fastpath.split(b"".join(frames), only)
    assert len(fast) == 2 and other == b"" and raw == [frames[1]] and len(seqs) == 3
