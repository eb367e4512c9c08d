"""The parameter protocol's store: one vehicle's parameter values, their wire encoding and what a
PARAM_SET may change (PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET -> PARAM_VALUE).

A persona brings its definition table (:mod:`sim.autopilots.px4_params`,
:mod:`sim.autopilots.arducopter_params`) and two choices, as data:

* how integer values travel in PARAM_VALUE.param_value: PX4 copies the bytes
  (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, :func:`int_to_wire` / :func:`wire_to_int`),
  ArduPilot casts to float (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST);
* what a value the parameter cannot take does (:class:`RangePolicy`): REJECT keeps the old value
  (the PX4 persona), CLAMP limits integers to their type as ``AP_Param::set_float`` does (the
  ArduCopter persona). A non-finite value is never stored.
"""
from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass
from typing import Dict, Iterator, List, Optional, Tuple

from pymavlink.dialects.v20 import common as mavlink

from gcs.errors import InputError

__all__ = ["ParamDef", "ParamStore", "RangePolicy", "int_to_wire", "wire_to_int", "INT_TYPES"]

#: range of each integer MAV_PARAM_TYPE
INT_TYPES: Dict[int, Tuple[int, int]] = {
    mavlink.MAV_PARAM_TYPE_INT8: (-2**7, 2**7 - 1), mavlink.MAV_PARAM_TYPE_UINT8: (0, 2**8 - 1),
    mavlink.MAV_PARAM_TYPE_INT16: (-2**15, 2**15 - 1), mavlink.MAV_PARAM_TYPE_UINT16: (0, 2**16 - 1),
    mavlink.MAV_PARAM_TYPE_INT32: (-2**31, 2**31 - 1), mavlink.MAV_PARAM_TYPE_UINT32: (0, 2**32 - 1),
}


@dataclass(frozen=True)
class ParamDef:
    """One parameter: name (<= 16 characters), default, MAV_PARAM_TYPE_*, unit and meaning, and the
    range its autopilot documents (``min_value``/``max_value``; None: none documented)."""

    name: str
    default: float
    ptype: int
    doc: str
    min_value: Optional[float] = None
    max_value: Optional[float] = None


class RangePolicy(enum.Enum):
    """What a PARAM_SET outside the parameter's range does."""

    REJECT = "reject"   # refused, the old value stays (and is sent back)
    CLAMP = "clamp"     # integers limited to their type's range (ArduPilot AP_Param::set_float)


def int_to_wire(value: int) -> float:
    """INT32 value -> float with the same bytes (PX4 bytewise encoding).

    Exact for every value whose bit pattern is not a float32 signalling NaN
    (e.g. all of -2**22 .. 0x7F800000); CPython quiets signalling NaNs in
    float32 -> float conversion.  No parameter here comes near those values."""
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


def wire_to_int(value: float) -> int:
    """Inverse of :func:`int_to_wire`."""
    return struct.unpack("<i", struct.pack("<f", float(value)))[0]


def _name(raw) -> str:
    if isinstance(raw, (bytes, bytearray)):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


_INDEXES: Dict[int, Dict[str, int]] = {}   # name -> index, per definition table


class ParamStore:
    """Parameter values of one vehicle (floats for REAL32, ints for the integer types).

    ``defs``: the persona's definition table; ``bytewise``: integer wire encoding (see the module
    docstring); ``policy``: :class:`RangePolicy`; ``overrides``: {name: value} applied at boot
    (InputError naming the parameter if one is unknown or out of range)."""

    def __init__(self, defs: Tuple[ParamDef, ...], overrides: Optional[Dict[str, float]] = None,
                 bytewise: bool = True, policy: RangePolicy = RangePolicy.REJECT):
        self.defs = defs
        self.bytewise = bytewise
        self.policy = policy
        by_name = _INDEXES.get(id(defs))
        if by_name is None:
            by_name = _INDEXES[id(defs)] = {p.name: i for i, p in enumerate(defs)}
        self._by_name = by_name
        self._values: List[float] = [p.default for p in defs]
        for name, value in (overrides or {}).items():
            why = self.check(name, value)
            if why is not None:
                raise InputError(f"parameter {name}={value!r}: {why}")
            self.set(name, value)

    def __len__(self) -> int:
        return len(self.defs)

    def __getitem__(self, name: str) -> float:
        return self._values[self._by_name[name]]

    def __contains__(self, name: str) -> bool:
        return _name(name) in self._by_name

    def index(self, name: str) -> Optional[int]:
        return self._by_name.get(_name(name))

    def check(self, name: str, value: float) -> Optional[str]:
        """Why ``value`` is not a value of parameter ``name`` (None: it is): unknown name, not
        finite, outside the integer type or outside the documented range."""
        i = self.index(name)
        if i is None:
            return "unknown parameter"
        d = self.defs[i]
        value = float(value)
        if not math.isfinite(value):
            return "not a finite number"
        lo, hi = INT_TYPES.get(d.ptype, (-math.inf, math.inf))
        if d.min_value is not None:
            lo = max(lo, d.min_value)
        if d.max_value is not None:
            hi = min(hi, d.max_value)
        if d.ptype in INT_TYPES:
            value = round(value)
        if not lo <= value <= hi:
            return f"out of range [{lo:g}, {hi:g}]"
        return None

    def set(self, name: str, value: float) -> Optional[str]:
        """Set by name as this store's policy says; integers are rounded. None when stored, else why
        not (the old value stays)."""
        i = self.index(name)
        if i is None:
            return "unknown parameter"
        d = self.defs[i]
        value = float(value)
        if not math.isfinite(value):
            return "not a finite number"
        if self.policy is RangePolicy.CLAMP:
            if d.ptype in INT_TYPES:      # AP_Param::set_float: + 0.01 away from zero, clamp, truncate
                lo, hi = INT_TYPES[d.ptype]
                value = int(max(lo, min(hi, value + math.copysign(0.01, value))))
            self._values[i] = value
            return None
        why = self.check(name, value)
        if why is not None:
            return why
        self._values[i] = int(round(value)) if d.ptype in INT_TYPES else value
        return None

    def set_from_wire(self, name, wire_value: float, wire_type: int) -> Tuple[Optional[int], Optional[str]]:
        """Apply a PARAM_SET: (index or None if the name is unknown, None when stored else why not)."""
        i = self.index(name)
        if i is None:
            return None, "unknown parameter"
        d = self.defs[i]
        value = wire_value
        if d.ptype in INT_TYPES and self.bytewise and wire_type in INT_TYPES:
            value = wire_to_int(wire_value)      # (a client sending an int param as a plain float: as is)
        return i, self.set(d.name, value)

    def wire(self, index: int) -> Tuple[str, float, int]:
        """(param_id, param_value as sent, param_type) for PARAM_VALUE."""
        d = self.defs[index]
        v = self._values[index]
        bytewise = self.bytewise and d.ptype in INT_TYPES
        return d.name, (int_to_wire(v) if bytewise else float(v)), d.ptype

    def items(self) -> Iterator[Tuple[str, float]]:
        for d, v in zip(self.defs, self._values):
            yield d.name, v
