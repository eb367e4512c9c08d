"""Per-vehicle fault injection: packet loss, added latency, link cuts,
refusal to arm, and reboots.

Times are seconds since the fleet started (``Fleet.start``).  A fault file is
YAML::

    defaults:            # applied to every vehicle (optional)
      loss_pct: 2
    vehicles:            # list (or mapping sysid -> spec)
      - sysid: 2         # or  name: uav2   or  index: 1 (0-based)
        loss_pct: 20     # % of datagrams dropped, each direction
        latency_ms: 150  # added one-way delay, each direction
        link_cut: [5, 8] # no traffic either way from t=5 s to t=8 s;
                         # a list of [from, to] pairs is also accepted
        refuse_arm: true # every arm request -> TEMPORARILY_REJECTED
        reboot_at: 12    # vehicle reboots (silent for BOOT, then boots
                         # again on the ground); a list of times is accepted
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, List, Optional, Sequence, Tuple

from gcs.errors import InputError

FAULT_KEYS = ("loss_pct", "latency_ms", "link_cut", "refuse_arm", "reboot_at")


@dataclass
class FaultSpec:
    """Faults of one vehicle.

    loss_pct: percent [0, 100] of datagrams dropped, independently each direction
    latency_ms: one-way added delay in ms (>= 0), each direction
    link_cuts: list of (t_from, t_to) seconds since fleet start
    refuse_arm: arming always refused
    reboot_at: list of times (s since fleet start) at which the vehicle reboots
    """

    loss_pct: float = 0.0
    latency_ms: float = 0.0
    link_cuts: List[Tuple[float, float]] = field(default_factory=list)
    refuse_arm: bool = False
    reboot_at: List[float] = field(default_factory=list)

    def link_cut_at(self, t: float) -> bool:
        """True if the link is cut at time ``t`` (s since fleet start)."""
        for a, b in self.link_cuts:
            if a <= t < b:
                return True
        return False

    @property
    def any_link_fault(self) -> bool:
        return self.loss_pct > 0 or self.latency_ms > 0 or bool(self.link_cuts)


def _number(where: str, value: Any, lo: float = -math.inf, hi: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{where}: expected a number, got {value!r}")
    v = float(value)
    if not (lo <= v <= hi) or math.isnan(v):
        raise InputError(f"{where}: expected a number in [{lo:g}, {hi:g}], got {value!r}")
    return v


def _parse_cuts(where: str, value: Any) -> List[Tuple[float, float]]:
    if isinstance(value, dict):
        value = [value.get("from"), value.get("to")]
    if not isinstance(value, (list, tuple)):
        raise InputError(f"{where}: expected [from_s, to_s] or a list of such pairs, got {value!r}")
    pairs: Sequence = value
    if len(value) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value):
        pairs = [value]
    cuts = []
    for k, pair in enumerate(pairs):
        if isinstance(pair, dict):
            pair = [pair.get("from"), pair.get("to")]
        if not isinstance(pair, (list, tuple)) or len(pair) != 2:
            raise InputError(f"{where}[{k}]: expected [from_s, to_s], got {pair!r}")
        a = _number(f"{where}[{k}][0]", pair[0], 0.0)
        b = _number(f"{where}[{k}][1]", pair[1], 0.0)
        if b <= a:
            raise InputError(f"{where}[{k}]: expected from < to, got {pair!r}")
        cuts.append((a, b))
    return cuts


def parse_fault_mapping(where: str, data: Any, base: Optional[FaultSpec] = None) -> FaultSpec:
    """Build a FaultSpec from a mapping of fault keys (see module docstring)."""
    spec = replace(base) if base is not None else FaultSpec()
    spec.link_cuts = list(spec.link_cuts)
    spec.reboot_at = list(spec.reboot_at)
    if data is None:
        return spec
    if not isinstance(data, dict):
        raise InputError(f"{where}: expected a mapping of {', '.join(FAULT_KEYS)}, got {data!r}")
    for key, value in data.items():
        if key in ("sysid", "name", "index"):
            continue
        w = f"{where}.{key}"
        if key == "loss_pct":
            spec.loss_pct = _number(w, value, 0.0, 100.0)
        elif key == "latency_ms":
            spec.latency_ms = _number(w, value, 0.0, 60000.0)
        elif key == "link_cut":
            spec.link_cuts = _parse_cuts(w, value)
        elif key == "refuse_arm":
            if not isinstance(value, bool):
                raise InputError(f"{w}: expected true or false, got {value!r}")
            spec.refuse_arm = value
        elif key == "reboot_at":
            times = value if isinstance(value, (list, tuple)) else [value]
            spec.reboot_at = [_number(f"{w}[{k}]", t, 0.0) for k, t in enumerate(times)]
        else:
            raise InputError(f"{w}: unknown fault key; expected one of {', '.join(FAULT_KEYS)}")
    return spec


def load_fault_file(path: str, sysids: Sequence[int], names: Sequence[str],
                    base: Optional[FaultSpec] = None) -> List[FaultSpec]:
    """Read a YAML fault file; returns one FaultSpec per vehicle (same order
    as ``sysids``/``names``).  Raises InputError naming file and field."""
    import yaml

    try:
        with open(path, "r", encoding="utf-8") as fh:
            data = yaml.safe_load(fh)
    except OSError as exc:
        raise InputError(f"{path}: cannot read fault file: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" line {mark.line + 1}" if mark is not None else ""
        raise InputError(f"{path}:{at} invalid YAML: {getattr(exc, 'problem', exc)}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a mapping with 'defaults' and/or 'vehicles', got {type(data).__name__}")
    for key in data:
        if key not in ("defaults", "vehicles"):
            raise InputError(f"{path}: {key}: unknown top-level key; expected 'defaults' or 'vehicles'")
    default = parse_fault_mapping(f"{path}: defaults", data.get("defaults"), base)
    specs = [replace(default, link_cuts=list(default.link_cuts), reboot_at=list(default.reboot_at))
             for _ in sysids]
    vehicles = data.get("vehicles") or []
    if isinstance(vehicles, dict):
        items = []
        for k, v in vehicles.items():
            if not isinstance(v, dict):
                raise InputError(f"{path}: vehicles.{k}: expected a mapping of fault keys, got {v!r}")
            items.append(dict(v, sysid=k) if isinstance(k, int) else dict(v, name=k))
        vehicles = items
    if not isinstance(vehicles, list):
        raise InputError(f"{path}: vehicles: expected a list of mappings, got {vehicles!r}")
    for k, entry in enumerate(vehicles):
        where = f"{path}: vehicles[{k}]"
        if not isinstance(entry, dict):
            raise InputError(f"{where}: expected a mapping, got {entry!r}")
        if "sysid" in entry:
            if entry["sysid"] not in sysids:
                raise InputError(f"{where}.sysid: no vehicle with sysid {entry['sysid']!r} "
                                 f"(have {min(sysids)}..{max(sysids)})")
            idx = list(sysids).index(entry["sysid"])
        elif "name" in entry:
            if entry["name"] not in names:
                raise InputError(f"{where}.name: no vehicle named {entry['name']!r}")
            idx = list(names).index(entry["name"])
        elif "index" in entry:
            i = entry["index"]
            if not isinstance(i, int) or isinstance(i, bool) or not 0 <= i < len(sysids):
                raise InputError(f"{where}.index: expected an integer in [0, {len(sysids) - 1}], got {i!r}")
            idx = i
        else:
            raise InputError(f"{where}: expected a 'sysid', 'name' or 'index' key")
        specs[idx] = parse_fault_mapping(where, entry, specs[idx])
    return specs
