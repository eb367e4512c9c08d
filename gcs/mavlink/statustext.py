"""Long STATUSTEXTs: MAVLink 2 chunks joined into one text.

STATUSTEXT carries at most 50 characters. MAVLink 2 added ``id`` and ``chunk_seq``
(common.xml): "id: Unique (opaque) identifier for this statustext message. May be used to
reassemble a logical long-statustext message from a sequence of chunks. A value of zero indicates
this is the only chunk in the sequence and the message can be emitted immediately." and
"chunk_seq: This chunk's sequence number; indexing is from zero. Any null character in the text
field is taken to mean this was the last chunk." PX4 splits its long texts this way (an arming
refusal arrives as "Arming denied: Resolve system health failures first" in two chunks); quoting
only the last chunk gave "t".

:class:`StatusTextAssembler` keeps the chunks of each (id) until the last one (a text shorter than
50 characters) arrives, or until ``timeout_s`` passes, then returns the joined text.
"""
from __future__ import annotations

__all__ = ["StatusTextAssembler", "TEXT_LEN"]

TEXT_LEN = 50          # characters in one STATUSTEXT.text


def _text(t) -> str:
    if isinstance(t, (bytes, bytearray)):
        t = t.decode("ascii", "replace")
    return str(t)


class StatusTextAssembler:
    """Join the chunks of one sender's STATUSTEXTs (one assembler per vehicle)."""

    def __init__(self, timeout_s: float = 2.0, max_pending: int = 8):
        self.timeout_s = timeout_s
        self.max_pending = max_pending
        self._pending: dict[int, tuple[float, dict[int, str]]] = {}   # id -> (first time, {seq: text})

    def add(self, msg, now: float) -> str | None:
        """The complete text when ``msg`` finishes one (or is a single chunk), else None.
        Also returns, joined, the oldest incomplete text that timed out."""
        raw = _text(msg.text)
        last = "\x00" in raw or len(raw) < TEXT_LEN
        text = raw.split("\x00", 1)[0]
        tid = int(getattr(msg, "id", 0) or 0)
        if tid == 0:
            return text.strip()
        first, parts = self._pending.get(tid, (now, {}))
        parts[int(getattr(msg, "chunk_seq", 0) or 0)] = text
        if last:
            self._pending.pop(tid, None)
            return "".join(parts[k] for k in sorted(parts)).strip()
        self._pending[tid] = (first, parts)
        return self._expired(now)

    def _expired(self, now: float) -> str | None:
        old = [k for k, (t0, _) in self._pending.items() if now - t0 > self.timeout_s]
        if len(self._pending) > self.max_pending:
            old.append(min(self._pending, key=lambda k: self._pending[k][0]))
        if not old:
            return None
        _, parts = self._pending.pop(old[0])
        return "".join(parts[k] for k in sorted(parts)).strip() + " [incomplete]"
