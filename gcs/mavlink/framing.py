"""MAVLink 2 framing, written once for the bridge and the simulated fleet: CRC, frame walking, and
the decode/encode of the few hot messages without pymavlink message objects.

At 100-250 vehicles x 30-50 Hz the ground station receives 3 000-12 500 LOCAL_POSITION_NED per
second and the fleet as many SET_POSITION_TARGET_LOCAL_NED; pymavlink's generic parser costs
~80 us a message. This module walks unsigned MAVLink 2 datagrams itself and decodes only those
messages, with pymavlink's own wire formats, CRC_EXTRA values and CRC function (fastcrc's C
implementation when installed): what it accepts is exactly what pymavlink would, and what
:func:`pack_local_position` sends is byte for byte what pymavlink's ``pack`` produces.
Everything else (other messages, signed frames, MAVLink 1, anything odd) goes to pymavlink.

Who uses what:

* the bridge (:mod:`gcs.bridge.link`): :func:`split` and :class:`FastLocalPosition`;
* the fleet (:mod:`sim.link`, :mod:`sim.fleet`): :func:`split_setpoints`, :class:`FastSetpoint`
  and :func:`pack_local_position`.
"""
from __future__ import annotations

import struct
from typing import List, Optional, Tuple

from pymavlink.dialects.v20 import common as mavlink

__all__ = ["crc16", "frames", "Codec", "FastLocalPosition", "FastSetpoint", "split", "split_setpoints",
           "pack_local_position", "STX_V2", "IFLAG_SIGNED", "HEADER_LEN", "CRC_LEN", "SIGNATURE_LEN"]

try:  # pymavlink binds fastcrc's C implementation when it is installed
    _mcrf4xx = mavlink.mcrf4xx

    def crc16(data) -> int:
        """X.25 CRC-16 of ``data`` (MAVLink's checksum, seed 0xFFFF)."""
        return _mcrf4xx(data, 0xFFFF)
except AttributeError:  # pragma: no cover - pure Python fallback
    def crc16(data) -> int:
        """X.25 CRC-16 of ``data`` (MAVLink's checksum, seed 0xFFFF)."""
        return mavlink.x25crc(bytes(data)).crc

STX_V2 = mavlink.PROTOCOL_MARKER_V2
IFLAG_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
HEADER_LEN = 10                      # bytes of a MAVLink 2 header, STX included
CRC_LEN = 2
SIGNATURE_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN

_HEADER = struct.Struct("<BBBBBBBHB")   # stx, len, incompat, compat, seq, sysid, compid, msgid low 16, high 8
_CRC = struct.Struct("<H")

#: one frame of a datagram: (start, length, msgid, incompat_flags, payload_len)
Frame = Tuple[int, int, int, int, int]


def frames(data: bytes) -> Optional[List[Frame]]:
    """Where the MAVLink 2 frames of a datagram are: a list of (start, length, msgid,
    incompat_flags, payload_len), or None when ``data`` is not a clean sequence of whole MAVLink 2
    frames (a MAVLink 1 or garbage byte, a truncated frame: the caller then uses pymavlink).
    The CRC is not checked here (see :meth:`Codec.decode`)."""
    n = len(data)
    k = 0
    out: List[Frame] = []
    while k < n:
        if data[k] != STX_V2 or k + HEADER_LEN + CRC_LEN > n:
            return None
        plen, inc = data[k + 1], data[k + 2]
        flen = HEADER_LEN + plen + CRC_LEN + (SIGNATURE_LEN if inc & IFLAG_SIGNED else 0)
        if k + flen > n:
            return None
        out.append((k, flen, data[k + 7] | (data[k + 8] << 8) | (data[k + 9] << 16), inc, plen))
        k += flen
    return out


class Codec:
    """The wire format of one message type (pymavlink class ``cls``): id, payload size, CRC_EXTRA,
    struct (un)packer in wire order."""

    __slots__ = ("msgid", "size", "extra", "unpack", "pack")

    def __init__(self, cls):
        self.msgid = cls.id
        self.size = cls.unpacker.size
        self.extra = bytes([cls.crc_extra])
        self.unpack = cls.unpacker.unpack
        self.pack = cls.unpacker.pack

    def fits(self, msgid: int, inc: int, plen: int) -> bool:
        """True if a frame with this header is an unsigned frame of this message."""
        return msgid == self.msgid and inc == 0 and 0 < plen <= self.size

    def decode(self, data: bytes, start: int, plen: int) -> Optional[tuple]:
        """The payload fields (wire order) of the frame at ``start``, or None if its CRC is wrong.
        MAVLink 2 trailing-zero truncation is undone."""
        end = start + HEADER_LEN + plen
        if crc16(data[start + 1:end] + self.extra) != _CRC.unpack_from(data, end)[0]:
            return None
        payload = data[start + HEADER_LEN:end]
        if plen < self.size:
            payload = payload + bytes(self.size - plen)
        return self.unpack(payload)

    def encode(self, mav, *values) -> bytes:
        """One unsigned frame from encoder ``mav`` (a pymavlink ``MAVLink``: its srcSystem,
        srcComponent and sequence number are used, the sequence advanced); ``values`` in wire
        order."""
        payload = self.pack(*values)
        plen = len(payload)
        while plen > 1 and payload[plen - 1] == 0:  # MAVLink 2 payload truncation
            plen -= 1
        seq = mav.seq
        mav.seq = (seq + 1) % 256
        body = _HEADER.pack(STX_V2, plen, 0, 0, seq, mav.srcSystem, mav.srcComponent,
                            self.msgid & 0xFFFF, self.msgid >> 16) + payload[:plen]
        return body + _CRC.pack(crc16(body[1:] + self.extra))


LOCAL_POSITION_NED = Codec(mavlink.MAVLink_local_position_ned_message)
SET_POSITION_TARGET_LOCAL_NED = Codec(mavlink.MAVLink_set_position_target_local_ned_message)


class FastLocalPosition:
    """A decoded LOCAL_POSITION_NED (time_boot_ms ms; x, y, z m and vx, vy, vz m/s NED) with the
    pymavlink accessors the bridge uses."""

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


_SP_FIELDS = tuple(mavlink.MAVLink_set_position_target_local_ned_message.ordered_fieldnames)  # wire order


class FastSetpoint:
    """A decoded SET_POSITION_TARGET_LOCAL_NED with pymavlink's attribute names (x, y, z m,
    vx, vy, vz m/s, afx, afy, afz m/s^2, yaw rad, yaw_rate rad/s in ``coordinate_frame``), so a
    persona's handler takes it and pymavlink's message alike."""

    __slots__ = _SP_FIELDS + ("_src_system", "_src_component")

    def __init__(self, fields: tuple, src_system: int, src_component: int):
        (self.time_boot_ms, self.x, self.y, self.z, self.vx, self.vy, self.vz, self.afx, self.afy,
         self.afz, self.yaw, self.yaw_rate, self.type_mask, self.target_system, self.target_component,
         self.coordinate_frame) = fields
        self._src_system = src_system
        self._src_component = src_component

    def get_type(self) -> str:
        return "SET_POSITION_TARGET_LOCAL_NED"

    def get_msgId(self) -> int:
        return SET_POSITION_TARGET_LOCAL_NED.msgid

    def get_srcSystem(self) -> int:
        return self._src_system

    def get_srcComponent(self) -> int:
        return self._src_component


assert _SP_FIELDS == ("time_boot_ms", "x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate",
                      "type_mask", "target_system", "target_component", "coordinate_frame"), \
    "FastSetpoint unpacks SET_POSITION_TARGET_LOCAL_NED in this wire order"


def split(data: bytes, decode=None):
    """The bridge's receive path: (fast LOCAL_POSITION_NED list, other frames joined as bytes, bad
    count, (src, comp, seq) of every frame in wire order, raw frames not to decode), or None when
    the datagram is not a clean sequence of MAVLink 2 frames (the caller then uses pymavlink).
    ``decode``: message ids the caller wants decoded (None: all); the others come back as raw
    frames."""
    walk = frames(data)
    if walk is None:
        return None
    lpn = LOCAL_POSITION_NED
    fast, other, bad, seqs, raw = [], [], 0, [], []
    for k, flen, msgid, inc, plen in walk:
        seqs.append((data[k + 5], data[k + 6], data[k + 4]))
        if lpn.fits(msgid, inc, plen):
            fields = lpn.decode(data, k, plen)
            if fields is None:
                bad += 1
            else:
                fast.append(FastLocalPosition(fields, data[k + 5], data[k + 6], data[k + 4], data[k:k + flen]))
        elif decode is not None and msgid not in decode:
            raw.append(data[k:k + flen])
        else:
            other.append(data[k:k + flen])
    return fast, b"".join(other), bad, seqs, raw


def split_setpoints(data: bytes) -> Optional[Tuple[List[FastSetpoint], List[bytes], int]]:
    """The fleet's receive path: (SET_POSITION_TARGET_LOCAL_NED decoded here, the other frames as
    bytes for pymavlink, number of bad frames), or None if the datagram is not a clean sequence of
    MAVLink 2 frames (the caller then gives the whole datagram to pymavlink)."""
    walk = frames(data)
    if walk is None:
        return None
    sp = SET_POSITION_TARGET_LOCAL_NED
    fast: List[FastSetpoint] = []
    other: List[bytes] = []
    bad = 0
    for k, flen, msgid, inc, plen in walk:
        if sp.fits(msgid, inc, plen):
            fields = sp.decode(data, k, plen)
            if fields is None:
                bad += 1
            else:
                fast.append(FastSetpoint(fields, data[k + 5], data[k + 6]))
        else:
            other.append(data[k:k + flen])
    return fast, other, bad


def pack_local_position(mav, time_boot_ms: int, x: float, y: float, z: float,
                        vx: float, vy: float, vz: float) -> bytes:
    """An unsigned LOCAL_POSITION_NED frame (time_boot_ms ms; x, y, z m and vx, vy, vz m/s NED)
    from encoder ``mav`` (its srcSystem, srcComponent and sequence are used and advanced)."""
    return LOCAL_POSITION_NED.encode(mav, time_boot_ms, x, y, z, vx, vy, vz)
