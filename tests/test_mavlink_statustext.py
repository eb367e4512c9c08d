"""Long STATUSTEXTs (gcs.mavlink.statustext): MAVLink 2 chunks joined into one text."""
from pymavlink.dialects.v20 import common as M

from gcs.mavlink.statustext import TEXT_LEN, StatusTextAssembler


def _chunks(text: str, tid: int):
    parts = [text[i:i + TEXT_LEN] for i in range(0, len(text), TEXT_LEN)] or [""]
    if len(parts[-1]) == TEXT_LEN:          # a text of a multiple of 50 ends with an empty chunk
        parts.append("")
    return [M.MAVLink_statustext_message(M.MAV_SEVERITY_CRITICAL, p.encode(), tid, k) for k, p in enumerate(parts)]


def test_single_chunk_is_emitted_at_once():
    a = StatusTextAssembler()
    assert a.add(M.MAVLink_statustext_message(M.MAV_SEVERITY_INFO, b"Takeoff detected", 0, 0), 0.0) == \
        "Takeoff detected"


def test_px4_arming_refusal_in_two_chunks_is_joined():
    text = "Arming denied: Resolve system health failures first"      # 51 characters: two chunks
    a = StatusTextAssembler()
    msgs = _chunks(text, 7)
    assert len(msgs) == 2
    assert a.add(msgs[0], 0.0) is None
    assert a.add(msgs[1], 0.01) == text


def test_interleaved_ids_and_exact_multiple_of_50():
    a = StatusTextAssembler()
    t1, t2 = "x" * 100, "Preflight Fail: " + "y" * 60
    m1, m2 = _chunks(t1, 1), _chunks(t2, 2)
    out = [a.add(m, 0.0) for m in (m1[0], m2[0], m1[1], m2[1], m1[2])]
    assert out == [None, None, None, t2, t1]


def test_an_incomplete_text_is_given_up_after_the_timeout():
    a = StatusTextAssembler(timeout_s=1.0)
    first = _chunks("z" * 80, 3)[0]
    assert a.add(first, 0.0) is None
    late = _chunks("w" * 60, 4)[0]
    out = a.add(late, 2.0)
    assert out == "z" * 50 + " [incomplete]"
