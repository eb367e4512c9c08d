"""Mission files (YAML): validation and conversion into the arrays of the math core.

A mission file is untrusted input. It is read with ``yaml.safe_load``, validated
with pydantic models that forbid unknown fields, and every formula goes through
:mod:`gcs.core.expr` (no eval). Any problem raises :class:`MissionError`, whose text
is one line: ``FILE: FIELD.PATH: what was expected``.

Units: metres, seconds, radians; positions in the mission's NED frame around
``flight.origin`` (north, east, down), or abstract components for ``paper-3d``.
The README documents every field with an annotated example.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

# libyaml's C implementation of the safe loader when PyYAML was built with it (7x faster on
# large missions); both build only plain YAML types (no Python objects)
_SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)

from gcs.core.dynamics import Dynamics, paper_3d, uav
from gcs.core.expr import FormulaError, parse_formula
from gcs.core.formation import (AgentFormation, Formation, FormationError, from_flat_output, from_positions,
                        from_state, polygon_positions)
from gcs.core.topology import Topology
from gcs.errors import MissionError

__all__ = ["MissionError", "Mission", "VehicleSpec", "Placement", "load_mission", "mission_from_dict"]


# ----------------------------------------------------------------------------- schema
Number = Union[float, int]
FormulaText = Union[str, float, int]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class VehicleModel(_Strict):
    sysid: int = Field(ge=1, le=255)
    url: str | None = None            # pymavlink connection string; default: PX4 SITL ports
    compid: int = Field(default=1, ge=0, le=255)


class DynamicsModel(_Strict):
    preset: Literal["paper-3d", "uav", "explicit"]
    beta1: float | None = None
    beta2: float | None = None
    axes: list[Literal["north", "east", "down"]] | None = None
    A: list[list[float]] | None = None
    B: list[list[float]] | None = None
    state: list[str] | None = None
    positions: list[Union[int, str]] | None = None


class ShapeModel(_Strict):
    shape: Literal["polygon"]
    radius: float = Field(gt=0)
    rate: float = 0.0                 # rad/s
    phase: float = 0.0                # rad
    plane: list[int] = Field(default_factory=lambda: [0, 1], min_length=2, max_length=2)
    center: list[float] | None = None
    spin_up: float = Field(default=0.0, ge=0)   # s; > 0 starts the rotation from rest


class FollowerModel(_Strict):
    name: str = Field(min_length=1)
    h: list[FormulaText] | None = None
    position: list[FormulaText] | None = None
    flat_output: list[FormulaText] | None = None
    x0: list[float] | None = None
    vehicle: VehicleModel | None = None


class LeaderModel(_Strict):
    name: str = Field(min_length=1)
    x0: list[float]
    vehicle: VehicleModel | None = None


class GroupModel(_Strict):
    name: str = Field(min_length=1)
    leader: LeaderModel
    followers: list[FollowerModel] = Field(min_length=1)
    formation: ShapeModel | None = None


class EdgeModel(_Strict):
    model_config = ConfigDict(extra="forbid", populate_by_name=True)
    from_: str = Field(alias="from")
    to: str
    weight: float = 1.0


class PinModel(_Strict):
    leader: str
    follower: str
    weight: float = 1.0


class TopologyModel(_Strict):
    edges: list[Union[EdgeModel, Annotated[list, Field(min_length=2, max_length=3)]]] = Field(default_factory=list)
    pins: list[Union[PinModel, Annotated[list, Field(min_length=2, max_length=3)]]] = Field(default_factory=list)


class RandomInitModel(_Strict):
    seed: int = 0
    follower_scale: list[float]
    leader_scale: list[float] | None = None


class InitialModel(_Strict):
    random: RandomInitModel | None = None


class DesignModel(_Strict):
    Q: Union[Literal["identity"], list[float], list[list[float]]] = "identity"
    R: Union[Literal["identity"], list[float], list[list[float]]] = "identity"


class OriginModel(_Strict):
    lat: float = Field(ge=-90, le=90)
    lon: float = Field(ge=-180, le=180)
    alt: float = 0.0                  # metres AMSL


class FlightModel(_Strict):
    """How `tvgf fly` flies the mission (ignored by `check` and `simulate`)."""

    origin: OriginModel = Field(default_factory=lambda: OriginModel(lat=47.397742, lon=8.545594, alt=488.0))
    altitude: float = Field(default=10.0, gt=0)       # m above origin for the XY plane
    rate: float = Field(default=20.0, gt=0, le=50)    # Hz of the formation loop
    setpoint: Literal["accel", "velocity"] = "accel"
    max_velocity: float = Field(default=5.0, gt=0)    # m/s, horizontal
    max_acceleration: float = Field(default=4.0, gt=0)  # m/s^2, horizontal
    duration: float = Field(default=60.0, gt=0)       # s of formation flight
    spacing: float = Field(default=5.0, gt=0)         # m, default grid spacing of the built-in fleet
    geofence_radius: float = Field(default=200.0, gt=0)  # m around origin
    warn_margin: float = Field(default=0.5, ge=0)     # m above r_min that triggers a warning
    stale_after: float = Field(default=1.0, gt=0)     # s without telemetry -> vehicle stale
    on_rmin: Literal["hold", "warn", "land"] = "hold"
    on_finish: Literal["land", "hold"] = "land"
    tolerance: float = Field(default=1.0, gt=0)       # m of final tracking error for "formation reached"
    signing_key: str | None = None                    # hex key or @file; never printed


class MissionModel(_Strict):
    name: str = Field(min_length=1)
    description: str = ""
    dynamics: DynamicsModel
    groups: list[GroupModel] = Field(min_length=1)
    topology: TopologyModel
    r_min: float = Field(gt=0)
    horizon: float = Field(default=30.0, gt=0)
    distance: Literal["positions", "full_state"] = "positions"
    design: DesignModel = Field(default_factory=DesignModel)
    initial: InitialModel = Field(default_factory=InitialModel)
    flight: FlightModel = Field(default_factory=FlightModel)

    @field_validator("groups")
    @classmethod
    def _names_unique(cls, groups):
        seen = set()
        for g in groups:
            for nm in [g.leader.name] + [f.name for f in g.followers]:
                if nm in seen:
                    raise ValueError(f"agent name '{nm}' is used twice")
                seen.add(nm)
        return groups


# ----------------------------------------------------------------------------- result
@dataclass(frozen=True)
class VehicleSpec:
    """An agent flown by a real (or simulated) vehicle."""

    agent: str
    role: Literal["leader", "follower"]
    index: int          # follower index (0..M-1) or leader index (0..N-1)
    sysid: int
    compid: int
    url: str | None


@dataclass(frozen=True)
class Placement:
    """Where the built-in fleet puts a vehicle: NED metres from the mission origin."""

    name: str
    sysid: int
    ned: np.ndarray


@dataclass
class Mission:
    """A validated mission in the arrays of the math core.

    x0_leaders (N, n), x_init (M, n), formation: M follower formations, top: Topology.
    """

    path: str
    name: str
    description: str
    dyn: Dynamics
    top: Topology
    formation: Formation
    leader_names: tuple[str, ...]
    x0_leaders: np.ndarray
    x_init: np.ndarray
    r_min: float
    horizon: float
    full_state_distance: bool
    Q: np.ndarray
    R: np.ndarray
    vehicles: list[VehicleSpec]
    flight: FlightModel
    notes: list[str] = field(default_factory=list)

    @property
    def origin(self) -> tuple[float, float, float]:
        o = self.flight.origin
        return (o.lat, o.lon, o.alt)

    @property
    def dist_index(self) -> list[int]:
        """State components used for distances (positions, or all for the paper's norm)."""
        return list(range(self.dyn.n)) if self.full_state_distance else list(self.dyn.position_index)

    def ned_of(self, x: np.ndarray) -> np.ndarray:
        """NED position (3,) of state x (n,) in the mission frame; missing axes are 0.

        ``paper-3d`` maps its abstract components x1, x2, x3 onto north, east, down.
        """
        ned = np.zeros(3)
        axes = self.dyn.position_axes
        for c, idx in enumerate(self.dyn.position_index):
            ax = axes[c]
            k = {"north": 0, "east": 1, "down": 2, "x1": 0, "x2": 1, "x3": 2}.get(ax, c)
            ned[k] = x[idx]
        return ned

    def vehicle_placements(self) -> list[Placement]:
        """Start positions of the mission's vehicles (on the ground: down = 0 unless modelled)."""
        out = []
        for v in self.vehicles:
            x = self.x_init[v.index] if v.role == "follower" else self.x0_leaders[v.index]
            ned = self.ned_of(x)
            if "down" not in self.dyn.position_axes:
                ned[2] = 0.0
            out.append(Placement(v.agent, v.sysid, ned))
        return out


# ----------------------------------------------------------------------------- loading
def _loc(loc: tuple) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            if part in ("EdgeModel", "PinModel") or str(part).startswith(("list[", "function-")):
                continue
            out += ("." if out else "") + str(part)
    return out or "(top level)"


def load_mission(path: str | Path) -> Mission:
    """Read, validate and convert a mission file; raises MissionError (one line)."""
    p = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MissionError(p, "", "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionError(p, "", f"cannot read file ({exc.__class__.__name__}: {exc})") from None
    try:
        data = yaml.load(text, Loader=_SAFE_LOADER)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "?"
        raise MissionError(p, "", f"not valid YAML at {where}: {getattr(exc, 'problem', exc)}") from None
    return mission_from_dict(data, p)


def _matrix(p: str, fld: str, v, shape: tuple[int, int]) -> np.ndarray:
    if v == "identity":
        if shape[0] != shape[1]:
            raise MissionError(p, fld, "identity needs a square matrix")
        return np.eye(shape[0])
    arr = np.asarray(v, dtype=float)
    if arr.ndim == 1:
        arr = np.diag(arr)
    if arr.shape != shape:
        raise MissionError(p, fld, f"expected a {shape[0]}x{shape[1]} matrix (or a diagonal list), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise MissionError(p, fld, "entries must be finite numbers")
    return arr


def _dynamics(p: str, d: DynamicsModel) -> Dynamics:
    if d.preset == "paper-3d":
        for f in ("beta1", "beta2", "axes", "A", "B", "state", "positions"):
            if getattr(d, f) is not None:
                raise MissionError(p, f"dynamics.{f}", "not used by preset paper-3d (its A, B are fixed)")
        return paper_3d()
    if d.preset == "uav":
        if d.beta1 is None or d.beta2 is None:
            raise MissionError(p, "dynamics.beta1" if d.beta1 is None else "dynamics.beta2",
                               "preset uav needs beta1 and beta2 (eq. (21) damping constants)")
        axes = tuple(d.axes or ("north", "east"))
        if len(axes) not in (2, 3) or len(set(axes)) != len(axes):
            raise MissionError(p, "dynamics.axes", "expected 2 or 3 distinct axes of north, east, down")
        for f in ("A", "B", "state", "positions"):
            if getattr(d, f) is not None:
                raise MissionError(p, f"dynamics.{f}", "not used by preset uav (A, B come from beta1, beta2)")
        return uav(d.beta1, d.beta2, axes)
    if d.A is None or d.B is None:
        raise MissionError(p, "dynamics.A" if d.A is None else "dynamics.B", "preset explicit needs matrices A and B")
    try:
        A = np.asarray(d.A, dtype=float)
        B = np.asarray(d.B, dtype=float)
    except ValueError:
        raise MissionError(p, "dynamics.A", "rows of A and B must have equal lengths") from None
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise MissionError(p, "dynamics.A", f"expected a square matrix, got shape {A.shape}")
    n = A.shape[0]
    if B.ndim != 2 or B.shape[0] != n:
        raise MissionError(p, "dynamics.B", f"expected {n} rows (one per state), got shape {B.shape}")
    if np.linalg.matrix_rank(B) != B.shape[1]:
        raise MissionError(p, "dynamics.B", f"expected full column rank (rank B = m = {B.shape[1]}), got rank {np.linalg.matrix_rank(B)}")
    if B.shape[1] >= n:
        raise MissionError(p, "dynamics.B", f"expected fewer inputs than states (n > m), got m = {B.shape[1]}, n = {n}")
    names = tuple(d.state or [f"x{i + 1}" for i in range(n)])
    if len(names) != n:
        raise MissionError(p, "dynamics.state", f"expected {n} state names, got {len(names)}")
    if d.positions is None:
        raise MissionError(p, "dynamics.positions", "preset explicit needs the list of position components (indices or state names)")
    pos = []
    for q, v in enumerate(d.positions):
        if isinstance(v, str):
            if v not in names:
                raise MissionError(p, f"dynamics.positions[{q}]", f"unknown state name '{v}' (states: {', '.join(names)})")
            v = names.index(v)
        if not 0 <= v < n:
            raise MissionError(p, f"dynamics.positions[{q}]", f"index must be in 0..{n - 1}")
        pos.append(int(v))
    axes = tuple(d.axes) if d.axes else tuple(names[i] for i in pos)
    if len(axes) != len(pos):
        raise MissionError(p, "dynamics.axes", f"expected one axis per position component ({len(pos)})")
    return Dynamics(A=A, B=B, state_names=names, position_index=tuple(pos), position_axes=axes)


def _pair_list(p, fld, items, keys):
    out = []
    for q, it in enumerate(items):
        if isinstance(it, list):
            if not all(isinstance(x, str) for x in it[:2]) or (len(it) == 3 and isinstance(it[2], (str, bool))):
                raise MissionError(p, f"{fld}[{q}]", f"expected [{keys[0]}, {keys[1]}, weight] with names and a number")
            out.append((it[0], it[1], float(it[2]) if len(it) == 3 else 1.0))
        elif isinstance(it, EdgeModel):
            out.append((it.from_, it.to, it.weight))
        else:
            out.append((it.leader, it.follower, it.weight))
    return out


def mission_from_dict(data: Any, path: str = "<mission>") -> Mission:
    """Validate a mission given as a plain dict (the parsed YAML)."""
    p = path
    if not isinstance(data, dict):
        raise MissionError(p, "", "expected a mapping of mission fields at the top level")
    try:
        mm = MissionModel.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown field (check its spelling; see the README's mission format)"
        elif err["type"] == "missing":
            msg = "required field is missing"
        raise MissionError(p, _loc(err["loc"]), msg) from None

    dyn = _dynamics(p, mm.dynamics)
    n, m = dyn.n, dyn.m
    notes: list[str] = []

    # --- agents
    fnames, gof, fmods, flocs = [], [], [], []
    lnames = []
    for k, g in enumerate(mm.groups):
        lnames.append(g.leader.name)
        for q, f in enumerate(g.followers):
            fnames.append(f.name)
            gof.append(k)
            fmods.append((k, q, f))
            flocs.append(f"groups[{k}].followers[{q}]")
    M, N = len(fnames), len(lnames)
    fidx = {nm: i for i, nm in enumerate(fnames)}
    lidx = {nm: k for k, nm in enumerate(lnames)}

    x0L = np.zeros((N, n))
    for k, g in enumerate(mm.groups):
        if len(g.leader.x0) != n:
            raise MissionError(p, f"groups[{k}].leader.x0", f"expected {n} numbers (state {', '.join(dyn.state_names)}), got {len(g.leader.x0)}")
        x0L[k] = g.leader.x0

    # --- formation
    agents: list[AgentFormation] = []
    completed: dict[str, list[str]] = {"positions": [], "flat": [], "polygon": []}
    for (k, q, f), loc in zip(fmods, flocs):
        given = [(key, getattr(f, key)) for key in ("h", "position", "flat_output") if getattr(f, key) is not None]
        shape = mm.groups[k].formation
        if len(given) > 1:
            raise MissionError(p, loc, "give only one of h, position, flat_output")
        try:
            if given:
                key, texts = given[0]
                if key == "h":
                    if len(texts) != n:
                        raise MissionError(p, f"{loc}.h", f"expected {n} formulas (one per state component {', '.join(dyn.state_names)}), got {len(texts)}")
                    for c, s in enumerate(texts):
                        _check_formula(p, f"{loc}.h[{c}]", s)
                    agents.append(from_state(f.name, texts))
                elif key == "position":
                    for c, s in enumerate(texts):
                        _check_formula(p, f"{loc}.position[{c}]", s)
                    agents.append(from_positions(f.name, dyn, texts))
                    completed["positions"].append(f.name)
                else:
                    for c, s in enumerate(texts):
                        _check_formula(p, f"{loc}.flat_output[{c}]", s)
                    agents.append(from_flat_output(f.name, dyn, texts))
                    completed["flat"].append(f.name)
            elif shape is not None:
                npos = len(dyn.position_index)
                if any(not 0 <= a < npos for a in shape.plane) or shape.plane[0] == shape.plane[1]:
                    raise MissionError(p, f"groups[{k}].formation.plane", f"expected two distinct position component indices in 0..{npos - 1}")
                if shape.center is not None and len(shape.center) != npos:
                    raise MissionError(p, f"groups[{k}].formation.center", f"expected {npos} numbers (one per position component)")
                texts = polygon_positions(dyn, q, len(mm.groups[k].followers), shape.radius, shape.rate,
                                          shape.phase, tuple(shape.plane), shape.center, shape.spin_up)
                agents.append(from_positions(f.name, dyn, texts))
                completed["polygon"].append(f.name)
            else:
                raise MissionError(p, loc, "no formation: give h, position or flat_output, or a group formation shape")
        except FormationError as exc:
            raise MissionError(p, loc, str(exc)) from None

    for key, what in (("positions", "from the given positions"), ("polygon", "from polygon positions"),
                      ("flat", "from the given flat outputs y = C x")):
        if completed[key]:
            notes.append(f"h completed {what} so that (7) holds ({dyn.n} components, exact derivatives): "
                         + ", ".join(completed[key]))

    # --- topology
    W = np.zeros((M, M))
    W0 = np.zeros((M, N))
    for q, (a, b, w) in enumerate(_pair_list(p, "topology.edges", mm.topology.edges, ("from", "to"))):
        for role, nm in (("from", a), ("to", b)):
            if nm not in fidx:
                hint = " (leaders are linked with topology.pins)" if nm in lidx else ""
                raise MissionError(p, f"topology.edges[{q}].{role}", f"unknown follower '{nm}'{hint}")
        if a == b:
            raise MissionError(p, f"topology.edges[{q}]", "self-loop: 'from' and 'to' are the same follower")
        if not np.isfinite(w) or w == 0:
            raise MissionError(p, f"topology.edges[{q}].weight", "expected a finite non-zero number")
        if W[fidx[b], fidx[a]] != 0:
            raise MissionError(p, f"topology.edges[{q}]", f"duplicate edge {a} -> {b}")
        W[fidx[b], fidx[a]] = w
    for q, (ln, fn, w) in enumerate(_pair_list(p, "topology.pins", mm.topology.pins, ("leader", "follower"))):
        if ln not in lidx:
            raise MissionError(p, f"topology.pins[{q}].leader", f"unknown leader '{ln}'")
        if fn not in fidx:
            raise MissionError(p, f"topology.pins[{q}].follower", f"unknown follower '{fn}'")
        if not np.isfinite(w) or w == 0:
            raise MissionError(p, f"topology.pins[{q}].weight", "expected a finite non-zero number")
        W0[fidx[fn], lidx[ln]] = w
    top = Topology(W=W, W0=W0, group_of=np.asarray(gof, dtype=int), follower_names=tuple(fnames),
                   group_names=tuple(g.name for g in mm.groups))

    # --- initial states
    xi = np.full((M, n), np.nan)
    for (k, q, f), loc in zip(fmods, flocs):
        if f.x0 is not None:
            if len(f.x0) != n:
                raise MissionError(p, f"{loc}.x0", f"expected {n} numbers (state {', '.join(dyn.state_names)}), got {len(f.x0)}")
            xi[fidx[f.name]] = f.x0
    rnd = mm.initial.random
    if rnd is not None:
        if len(rnd.follower_scale) != n:
            raise MissionError(p, "initial.random.follower_scale", f"expected {n} numbers, got {len(rnd.follower_scale)}")
        if rnd.leader_scale is not None and len(rnd.leader_scale) != n:
            raise MissionError(p, "initial.random.leader_scale", f"expected {n} numbers, got {len(rnd.leader_scale)}")
        rng = np.random.default_rng(rnd.seed)
        draw = rng.uniform(-0.5, 0.5, size=(M, n)) * np.asarray(rnd.follower_scale)
        missing = np.isnan(xi).any(axis=1)
        xi[missing] = draw[missing]
        if rnd.leader_scale is not None:
            x0L = rng.uniform(-0.5, 0.5, size=(N, n)) * np.asarray(rnd.leader_scale)
            notes.append("leader initial states drawn from initial.random (leader x0 ignored)")
        notes.append(f"follower initial states not given explicitly were drawn with seed {rnd.seed}")
    if np.isnan(xi).any():
        i = int(np.flatnonzero(np.isnan(xi).any(axis=1))[0])
        raise MissionError(p, f"{flocs[i]}.x0", "initial state missing (give x0, or initial.random)")

    # --- design weights
    Q = _matrix(p, "design.Q", mm.design.Q, (n, n))
    R = _matrix(p, "design.R", mm.design.R, (m, m))
    if np.abs(Q - Q.T).max() > 1e-12 or np.linalg.eigvalsh(Q).min() <= 0:
        raise MissionError(p, "design.Q", "expected a symmetric positive definite matrix")
    if np.abs(R - R.T).max() > 1e-12 or np.linalg.eigvalsh(R).min() <= 0:
        raise MissionError(p, "design.R", "expected a symmetric positive definite matrix")

    # --- vehicles
    vehicles: list[VehicleSpec] = []
    used: dict[int, str] = {}
    next_id = 1
    entries = [("follower", fidx[f.name], f.name, f.vehicle, loc) for (k, q, f), loc in zip(fmods, flocs)]
    entries += [("leader", k, g.leader.name, g.leader.vehicle, f"groups[{k}].leader") for k, g in enumerate(mm.groups)
                if g.leader.vehicle is not None]
    explicit = {vm.sysid for *_, vm, _ in entries if vm is not None}   # automatic ids skip these
    for role, idx, nm, vm, loc in entries:
        if vm is not None:
            sid, url, cid = vm.sysid, vm.url, vm.compid
        else:
            while next_id in used or next_id in explicit:
                next_id += 1
            sid, url, cid = next_id, None, 1
        if sid in used:
            raise MissionError(p, f"{loc}.vehicle.sysid", f"system id {sid} already used by {used[sid]}")
        used[sid] = nm
        vehicles.append(VehicleSpec(nm, role, idx, sid, cid, url))

    return Mission(path=p, name=mm.name, description=mm.description, dyn=dyn, top=top,
                   formation=Formation(agents), leader_names=tuple(lnames), x0_leaders=x0L, x_init=xi,
                   r_min=mm.r_min, horizon=mm.horizon, full_state_distance=(mm.distance == "full_state"),
                   Q=Q, R=R, vehicles=vehicles, flight=mm.flight, notes=notes)


def _check_formula(p: str, fld: str, text) -> None:
    try:
        parse_formula(text)
    except FormulaError as exc:
        raise MissionError(p, fld, str(exc)) from None
