"""Hot paths of the bridge's MAVLink I/O without pymavlink message objects.

Receive: decoding of LOCAL_POSITION_NED (below); sending stays with pymavlink (its pack is
~4 us a message, not worth a second implementation).


At 100-250 vehicles x 30-50 Hz the ground station receives 3 000-12 500 LOCAL_POSITION_NED per
second; pymavlink's generic parser costs ~80 us each. This decodes only that message, unsigned
MAVLink 2 frames, with pymavlink's own wire format, CRC_EXTRA and CRC function (fastcrc's C
implementation when installed): what it accepts is exactly what pymavlink would. Everything else
(other messages, signed frames, MAVLink 1, anything odd) goes to pymavlink unchanged.
Frames whose message id is not in ``decode`` (what the caller handles) are not decoded at all:
they are returned raw, for the telemetry log and the loss count only.
"""
from __future__ import annotations

import struct

from pymavlink.dialects.v20 import common as M

try:
    _crc16 = M.mcrf4xx

    def crc16(data) -> int:
        return _crc16(data, 0xFFFF)
except AttributeError:  # pragma: no cover - pure Python fallback
    def crc16(data) -> int:
        return M.x25crc(bytes(data)).crc

STX_V2 = M.PROTOCOL_MARKER_V2
IFLAG_SIGNED = M.MAVLINK_IFLAG_SIGNED
HEADER_LEN, CRC_LEN, SIG_LEN = 10, 2, M.MAVLINK_SIGNATURE_BLOCK_LEN
_LPN = M.MAVLink_local_position_ned_message
LPN_ID = M.MAVLINK_MSG_ID_LOCAL_POSITION_NED
LPN_SIZE = _LPN.unpacker.size
LPN_EXTRA = bytes([_LPN.crc_extra])
LPN_UNPACK = _LPN.unpacker.unpack
_CRC = struct.Struct("<H")


class FastLocalPosition:
    """A decoded LOCAL_POSITION_NED with the pymavlink accessors the bridge uses."""

    __slots__ = ("time_boot_ms", "x", "y", "z", "vx", "vy", "vz", "_src", "_comp", "_seq", "_buf")

    def __init__(self, fields, src, comp, seq, buf):
        self.time_boot_ms, self.x, self.y, self.z, self.vx, self.vy, self.vz = fields
        self._src, self._comp, self._seq, self._buf = src, comp, seq, buf

    def get_type(self) -> str:
        return "LOCAL_POSITION_NED"

    def get_srcSystem(self) -> int:
        return self._src

    def get_srcComponent(self) -> int:
        return self._comp

    def get_seq(self) -> int:
        return self._seq

    def get_msgbuf(self) -> bytes:
        return self._buf


def split(data: bytes, decode=None):
    """(fast LOCAL_POSITION_NED list, other frames joined as bytes, bad count, (src, comp, seq) of
    every frame in wire order, raw frames not to decode), or None when the datagram is not a clean
    sequence of MAVLink 2 frames (the caller then uses pymavlink). ``decode``: message ids the
    caller wants decoded (None: all); the others come back as raw frames."""
    n = len(data)
    k = 0
    fast, other, bad, seqs, raw = [], [], 0, [], []
    while k < n:
        if data[k] != STX_V2 or k + HEADER_LEN + CRC_LEN > n:
            return None
        plen, inc = data[k + 1], data[k + 2]
        flen = HEADER_LEN + plen + CRC_LEN + (SIG_LEN if inc & IFLAG_SIGNED else 0)
        if k + flen > n:
            return None
        msgid = data[k + 7] | (data[k + 8] << 8) | (data[k + 9] << 16)
        seqs.append((data[k + 5], data[k + 6], data[k + 4]))
        if msgid == LPN_ID and inc == 0 and 0 < plen <= LPN_SIZE:
            end = k + HEADER_LEN + plen
            if crc16(data[k + 1:end] + LPN_EXTRA) == _CRC.unpack_from(data, end)[0]:
                payload = data[k + HEADER_LEN:end]
                if plen < LPN_SIZE:                         # MAVLink 2 trailing-zero truncation
                    payload = payload + bytes(LPN_SIZE - plen)
                fast.append(FastLocalPosition(LPN_UNPACK(payload), data[k + 5], data[k + 6], data[k + 4],
                                              data[k:k + flen]))
            else:
                bad += 1
        elif decode is not None and msgid not in decode:
            raw.append(data[k:k + flen])
        else:
            other.append(data[k:k + flen])
        k += flen
    return fast, b"".join(other), bad, seqs, raw

