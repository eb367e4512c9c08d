"""Hot-path MAVLink 2 framing without pymavlink message objects.

At 250 vehicles x 50 Hz the fleet receives ~12 500 setpoints/s and sends
~12 500 LOCAL_POSITION_NED/s; pymavlink's generic parse/pack costs dominate.
This module handles just those two messages (unsigned MAVLink 2 only),
with pymavlink's own wire formats, CRC_EXTRA values and CRC function, so the
bytes are identical to what pymavlink would produce/accept.  Everything else
(other messages, MAVLink 1, signed traffic, anything odd) goes through
pymavlink.
"""

from __future__ import annotations

import struct
from typing import List, Optional, Tuple

from pymavlink.dialects.v20 import common as M

try:  # pymavlink binds fastcrc's C implementation when it is installed
    _crc16 = M.mcrf4xx

    def crc16(data) -> int:
        return _crc16(data, 0xFFFF)
except AttributeError:  # pragma: no cover - pure Python fallback
    def crc16(data) -> int:
        return M.x25crc(bytes(data)).crc

STX_V2 = M.PROTOCOL_MARKER_V2
IFLAG_SIGNED = M.MAVLINK_IFLAG_SIGNED
HEADER_LEN = 10  # MAVLink 2 header incl. STX
CRC_LEN = 2
SIGNATURE_LEN = M.MAVLINK_SIGNATURE_BLOCK_LEN

_SP = M.MAVLink_set_position_target_local_ned_message
SP_ID = M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
SP_SIZE = _SP.unpacker.size
SP_EXTRA = bytes([_SP.crc_extra])
SP_UNPACK = _SP.unpacker.unpack
SP_FIELDS = tuple(_SP.ordered_fieldnames)  # wire order

_LPN = M.MAVLink_local_position_ned_message
LPN_ID = M.MAVLINK_MSG_ID_LOCAL_POSITION_NED
LPN_PACK = _LPN.unpacker.pack  # (time_boot_ms, x, y, z, vx, vy, vz)
LPN_EXTRA = bytes([_LPN.crc_extra])

_HDR = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


class FastSetpoint:
    """A decoded SET_POSITION_TARGET_LOCAL_NED with pymavlink-like attributes
    (the vehicle's handler accepts it and pymavlink's message alike)."""

    __slots__ = SP_FIELDS + ("_src_system", "_src_component")

    def __init__(self, fields: tuple, src_system: int, src_component: int):
        (self.time_boot_ms, self.x, self.y, self.z, self.vx, self.vy, self.vz, self.afx, self.afy,
         self.afz, self.yaw, self.yaw_rate, self.type_mask, self.target_system, self.target_component,
         self.coordinate_frame) = fields
        self._src_system = src_system
        self._src_component = src_component

    def get_type(self) -> str:
        return "SET_POSITION_TARGET_LOCAL_NED"

    def get_msgId(self) -> int:
        return SP_ID

    def get_srcSystem(self) -> int:
        return self._src_system

    def get_srcComponent(self) -> int:
        return self._src_component


def split_unsigned(data: bytes) -> Optional[Tuple[List[FastSetpoint], List[bytes], int]]:
    """Split a datagram of MAVLink 2 frames.

    Returns (fast setpoints decoded here, other frames as bytes for pymavlink,
    number of bad frames), or None if the datagram is not a clean sequence of
    MAVLink 2 frames (then the caller gives the whole datagram to pymavlink).
    """
    n = len(data)
    k = 0
    fast: List[FastSetpoint] = []
    other: List[bytes] = []
    bad = 0
    while k < n:
        if data[k] != STX_V2 or k + HEADER_LEN + CRC_LEN > n:
            return None
        plen = data[k + 1]
        inc = data[k + 2]
        flen = HEADER_LEN + plen + CRC_LEN + (SIGNATURE_LEN if inc & IFLAG_SIGNED else 0)
        if k + flen > n:
            return None
        msgid = data[k + 7] | (data[k + 8] << 8) | (data[k + 9] << 16)
        if msgid == SP_ID and inc == 0 and 0 < plen <= SP_SIZE:
            end = k + HEADER_LEN + plen
            if crc16(data[k + 1:end] + SP_EXTRA) == _CRC.unpack_from(data, end)[0]:
                payload = data[k + HEADER_LEN:end]
                if plen < SP_SIZE:  # MAVLink 2 trailing-zero truncation
                    payload = payload + bytes(SP_SIZE - plen)
                fast.append(FastSetpoint(SP_UNPACK(payload), data[k + 5], data[k + 6]))
            else:
                bad += 1
        else:
            other.append(data[k:k + flen])
        k += flen
    return fast, other, bad


def pack_local_position(mav, time_boot_ms: int, x: float, y: float, z: float,
                        vx: float, vy: float, vz: float) -> bytes:
    """LOCAL_POSITION_NED frame from encoder ``mav`` (pymavlink MAVLink object:
    its srcSystem, srcComponent and sequence are used and advanced), unsigned."""
    payload = LPN_PACK(time_boot_ms, x, y, z, vx, vy, vz)
    plen = len(payload)
    while plen > 1 and payload[plen - 1] == 0:  # MAVLink 2 payload truncation
        plen -= 1
    payload = payload[:plen]
    seq = mav.seq
    mav.seq = (seq + 1) % 256
    hdr = _HDR.pack(STX_V2, plen, 0, 0, seq, mav.srcSystem, mav.srcComponent, LPN_ID & 0xFFFF, LPN_ID >> 16)
    body = hdr + payload
    return body + _CRC.pack(crc16(body[1:] + LPN_EXTRA))
