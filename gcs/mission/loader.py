"""Mission files (YAML): validation and conversion into the arrays of the math core.

A mission file is untrusted input, checked at one boundary in four layers, each refusing with
:class:`MissionError`, whose text is one line: ``FILE: FIELD.PATH: what was expected``:

1. the file (:mod:`gcs.mission.source`): a regular file of bounded size, strict YAML (safe
   constructors only, duplicate keys refused, bounded nodes and nesting);
2. the schema (:mod:`gcs.mission.schema`): types, finite numbers, ranges, names, unknown fields;
3. the semantics (this module, section by section, one small function each: dynamics, agents,
   formations (groups), topology, initial states, design weights, vehicles): lengths, names,
   duplicates, weights, the model's size, the formulas (no eval: :mod:`gcs.core.expr`) and the
   cost of their exact derivatives;
4. the horizon (:mod:`gcs.mission.horizon`): every formula and leader trajectory finite and bounded
   on [0, horizon], or the time where it is not.

The limits are in :mod:`gcs.mission.limits` (docs/limits.md). Nothing after this boundary needs to
check a mission's numbers again.

Units: metres, seconds, radians; positions in the mission's NED frame around
``flight.origin`` (north, east, down), or abstract components for ``paper-3d``.
The README documents every field with an annotated example.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from gcs.core.choices import DistanceNorm
from gcs.core.dynamics import Dynamics, paper_3d, uav
from gcs.core.expr import FormulaError, parse_formula
from gcs.core.formation import (AgentFormation, Formation, FormationError, from_flat_output, from_positions,
                                from_state, polygon_positions)
from gcs.core.topology import Topology
from gcs.errors import MissionError
from gcs.mission.horizon import check_horizon, formula_cost
from gcs.mission.limits import (MAX_DESIGN_ENTRY, MAX_FOLLOWERS, MAX_GROUP_SIZE, MAX_GROUPS, MAX_MISSION_DERIVATIVE_NODES,
                                MAX_NAME_CHARS, MAX_STATES, MAX_WEIGHT, MIN_DESIGN_EIG, MIN_WEIGHT)
from gcs.mission.model import Mission, Placement, ShardSpec, VehicleSpec
from gcs.mission.schema import (ENDPOINT_PATTERN, NAME_PATTERN, SHARD_NAME_PATTERN, DynamicsModel, EdgeModel,
                                FlightModel, FollowerModel, GroupModel, MissionModel, RandomInitModel, as_number)
from gcs.mission.source import parse_yaml, read_mission_text

__all__ = ["MissionError", "Mission", "VehicleSpec", "Placement", "FlightModel", "load_mission", "mission_from_dict",
           "check_horizon"]


_TYPE_TAG = re.compile(r"^(constrained-|function-|literal\[|list\[|tuple\[|dict\[|union\[|lax-|json-)|^(str|int|float|bool|"
                       r"EdgeModel|PinModel)$")


def _loc(loc: tuple) -> str:
    """A pydantic error location as the file's field path (``groups[0].followers[1].x0[2]``), without the
    names pydantic gives to the members of a union."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif not _TYPE_TAG.search(str(part)):
            out += ("." if out else "") + str(part)
    return out or "(top level)"


def load_mission(path: str | Path) -> Mission:
    """Read, validate and convert a mission file; raises MissionError (one line)."""
    p = str(path)
    return mission_from_dict(parse_yaml(read_mission_text(path), p), p)


def _matrix(p: str, fld: str, v, shape: tuple[int, int]) -> np.ndarray:
    """A weight matrix of (9): "identity", a diagonal list or a full matrix of the given shape."""
    n = shape[0]
    if v == "identity":
        return np.eye(n)
    what = f"expected identity, a list of {n} numbers (the diagonal) or a {n}x{n} matrix"
    if not isinstance(v, list) or not v:
        raise MissionError(p, fld, f"{what}, got {_kind(v)}")
    rows = v if all(isinstance(r, list) for r in v) else None
    if rows is None and any(isinstance(r, list) for r in v):
        raise MissionError(p, fld, f"{what}: a mix of numbers and rows")
    try:
        if rows is None:
            if len(v) != n:
                raise MissionError(p, fld, f"{what}, got {len(v)} numbers")
            arr = np.diag([as_number(x, MAX_DESIGN_ENTRY) for x in v])
        else:
            if len(rows) != n or any(len(r) != n for r in rows):
                raise MissionError(p, fld, f"{what}, got rows of lengths {[len(r) for r in rows][:8]}")
            arr = np.array([[as_number(x, MAX_DESIGN_ENTRY) for x in r] for r in rows])
    except MissionError:
        raise
    except ValueError as exc:
        raise MissionError(p, fld, str(exc)) from None
    return arr


def _kind(v) -> str:
    if v is None:
        return "null"
    return {bool: "a boolean", str: "text", dict: "a mapping", list: "a list"}.get(type(v), type(v).__name__)


def _explicit_matrix(p: str, fld: str, rows) -> np.ndarray:
    if not rows or not rows[0]:
        raise MissionError(p, fld, "expected a non-empty matrix (a list of equal-length rows of numbers)")
    if any(len(r) != len(rows[0]) for r in rows):
        raise MissionError(p, fld, f"rows of different lengths {[len(r) for r in rows][:8]}: expected equal-length rows")
    return np.array(rows, dtype=float)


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
    A = _explicit_matrix(p, "dynamics.A", d.A)
    B = _explicit_matrix(p, "dynamics.B", d.B)
    if A.shape[0] != A.shape[1]:
        raise MissionError(p, "dynamics.A", f"expected a square matrix, got shape {A.shape}")
    n = A.shape[0]
    if n > MAX_STATES:
        raise MissionError(p, "dynamics.A", f"{n} states is above the limit of {MAX_STATES}")
    if B.shape[0] != n:
        raise MissionError(p, "dynamics.B", f"expected {n} rows (one per state), got shape {B.shape}")
    if np.linalg.matrix_rank(B) != B.shape[1]:
        raise MissionError(p, "dynamics.B", f"expected full column rank (rank B = m = {B.shape[1]}), got rank {np.linalg.matrix_rank(B)}")
    if B.shape[1] >= n:
        raise MissionError(p, "dynamics.B", f"expected fewer inputs than states (n > m), got m = {B.shape[1]}, n = {n}")
    names = tuple(d.state or [f"x{i + 1}" for i in range(n)])
    if len(names) != n:
        raise MissionError(p, "dynamics.state", f"expected {n} state names, got {len(names)}")
    if not d.positions:
        raise MissionError(p, "dynamics.positions", "preset explicit needs the list of position components (indices or state names)")
    pos = []
    for q, v in enumerate(d.positions):
        if isinstance(v, str):
            if v not in names:
                raise MissionError(p, f"dynamics.positions[{q}]", f"unknown state name '{v}' (states: {', '.join(names)})")
            v = names.index(v)
        if not 0 <= v < n:
            raise MissionError(p, f"dynamics.positions[{q}]", f"index must be in 0..{n - 1}")
        if v in pos:
            raise MissionError(p, f"dynamics.positions[{q}]", f"state {names[v]} is listed twice")
        pos.append(int(v))
    if len(set(names)) != len(names):
        raise MissionError(p, "dynamics.state", "state names must be distinct")
    axes = tuple(d.axes) if d.axes else tuple(names[i] for i in pos)
    if len(axes) != len(pos):
        raise MissionError(p, "dynamics.axes", f"expected one axis per position component ({len(pos)})")
    return Dynamics(A=A, B=B, state_names=names, position_index=tuple(pos), position_axes=axes)


def _pair_list(p, fld, items, keys):
    """[(a, b, weight)] from mappings or [a, b] / [a, b, weight] lists; weights finite numbers."""
    out = []
    for q, it in enumerate(items):
        if isinstance(it, list):
            if not all(isinstance(x, str) for x in it[:2]):
                raise MissionError(p, f"{fld}[{q}]", f"expected [{keys[0]}, {keys[1]}, weight] with two names and a number")
            w = 1.0
            if len(it) == 3:
                try:
                    w = as_number(it[2])
                except ValueError as exc:
                    raise MissionError(p, f"{fld}[{q}][2]", f"weight: {exc}") from None
            out.append((it[0], it[1], w))
        elif isinstance(it, EdgeModel):
            out.append((it.from_, it.to, it.weight))
        else:
            out.append((it.leader, it.follower, it.weight))
    return out


def _weight(p: str, fld: str, w: float) -> None:
    if not MIN_WEIGHT <= abs(w) <= MAX_WEIGHT:
        raise MissionError(p, fld, f"expected a non-zero weight with {MIN_WEIGHT:g} <= |w| <= {MAX_WEIGHT:g} (the limits), got {w:g}")


@dataclass(frozen=True)
class _Agents:
    """Names and indices of the mission's agents, in file order (followers group by group)."""

    follower_names: list[str]
    group_of: list[int]
    followers: list[tuple[int, int, FollowerModel]]   # (group k, position q in the group, model)
    locations: list[str]                               # "groups[k].followers[q]" of each follower
    leader_names: list[str]

    @property
    def follower_index(self) -> dict[str, int]:
        return {nm: i for i, nm in enumerate(self.follower_names)}

    @property
    def leader_index(self) -> dict[str, int]:
        return {nm: k for k, nm in enumerate(self.leader_names)}


def mission_from_dict(data: Any, path: str = "<mission>") -> Mission:
    """Validate a mission given as a plain dict (the parsed YAML) and build the :class:`Mission`."""
    p = path
    mm = _validate(p, data)
    agents = _agents(p, mm)
    dyn = _dynamics(p, mm.dynamics)
    notes: list[str] = []
    x0L = _leader_states(p, mm, dyn)
    top = _topology(p, mm, agents)
    xi, x0L = _initial_states(p, mm, dyn, agents, x0L, notes)
    Q, R = _design_weights(p, mm, dyn)
    vehicles = _vehicles(p, mm, agents)
    formation = _formations(p, mm, dyn, agents, notes)
    ms = Mission(path=p, name=mm.name, description=mm.description, dyn=dyn, top=top,
                 formation=formation, leader_names=tuple(agents.leader_names), x0_leaders=x0L, x_init=xi,
                 r_min=mm.r_min, horizon=mm.horizon, full_state_distance=(DistanceNorm(mm.distance) is DistanceNorm.FULL_STATE),
                 Q=Q, R=R, vehicles=vehicles, flight=mm.flight, notes=notes, flight_given="flight" in data,
                 formation_fields=tuple(_formula_field(f, k, loc) for (k, q, f), loc in zip(agents.followers, agents.locations)),
                 shards=_shards(p, mm, agents))
    check_horizon(ms, ms.horizon, "horizon")
    return ms


def _validate(p: str, data: Any) -> MissionModel:
    """The schema (:mod:`gcs.mission.schema`): the first pydantic error as one MissionError line."""
    if not isinstance(data, dict):
        raise MissionError(p, "", "expected a mapping of mission fields at the top level")
    try:
        return MissionModel.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown field (check its spelling; see docs/missions.md)"
        elif err["type"] == "missing":
            msg = "required field is missing"
        elif err["type"] == "value_error":
            msg = msg.removeprefix("Value error, ")
        elif err["type"] == "string_pattern_mismatch" and (err.get("ctx") or {}).get("pattern") == ENDPOINT_PATTERN:
            msg = f"expected a Zenoh endpoint tcp/HOST:PORT (e.g. tcp/127.0.0.1:7447), got {err.get('input')!r:.80}"
        elif err["type"] == "string_pattern_mismatch" and (err.get("ctx") or {}).get("pattern") == SHARD_NAME_PATTERN:
            msg = f"expected a shard name of 1 to 64 letters, digits and _ . -, got {err.get('input')!r:.80}"
        elif err["type"] == "string_pattern_mismatch":
            msg = (f"expected a name of 1 to {MAX_NAME_CHARS} letters, digits and _ . + - (not starting with . + -), "
                   f"got {err.get('input')!r:.80}")
        elif err["type"] in ("int_type", "int_from_float", "int_parsing"):
            msg = f"expected an integer, got {_kind(err.get('input'))}"
        elif err["type"] == "invalid_key":     # the loc's last part is the key itself (None became 'None')
            key = err.get("input")
            raise MissionError(p, _loc(err["loc"][:-1]), f"a key that is {_kind(key)} ({key!r:.40}), expected a "
                                                         f"field name (text)") from None
        raise MissionError(p, _loc(err["loc"]), " ".join(msg.split())) from None


def _agents(p: str, mm: MissionModel) -> _Agents:
    """Names in file order, each used once (agents and groups), and the model's size within the limits."""
    fnames, gof, fmods, flocs, lnames = [], [], [], [], []
    if len(mm.groups) > MAX_GROUPS:
        raise MissionError(p, "groups", f"{len(mm.groups)} groups is above the limit of {MAX_GROUPS}")
    where: dict[str, str] = {}
    gwhere: dict[str, str] = {}

    def once(nm: str, loc: str, seen: dict, what: str) -> None:
        if nm in seen:
            raise MissionError(p, loc, f"{what} name '{nm}' is used twice (also at {seen[nm]})")
        seen[nm] = loc

    for k, g in enumerate(mm.groups):
        once(g.name, f"groups[{k}].name", gwhere, "group")
        if len(g.followers) > MAX_GROUP_SIZE:
            raise MissionError(p, f"groups[{k}].followers",
                               f"{len(g.followers)} followers in one group is above the limit of {MAX_GROUP_SIZE}")
        lnames.append(g.leader.name)
        once(g.leader.name, f"groups[{k}].leader.name", where, "agent")
        for q, f in enumerate(g.followers):
            once(f.name, f"groups[{k}].followers[{q}].name", where, "agent")
            fnames.append(f.name)
            gof.append(k)
            fmods.append((k, q, f))
            flocs.append(f"groups[{k}].followers[{q}]")
    if len(fnames) > MAX_FOLLOWERS:
        raise MissionError(p, "groups", f"{len(fnames)} followers is above the limit of {MAX_FOLLOWERS}")
    return _Agents(fnames, gof, fmods, flocs, lnames)


def _leader_states(p: str, mm: MissionModel, dyn: Dynamics) -> np.ndarray:
    """x_0k(0) of eq. (2), (N, n)."""
    x0L = np.zeros((len(mm.groups), dyn.n))
    for k, g in enumerate(mm.groups):
        if len(g.leader.x0) != dyn.n:
            raise MissionError(p, f"groups[{k}].leader.x0", f"expected {dyn.n} numbers (state {', '.join(dyn.state_names)}), got {len(g.leader.x0)}")
        x0L[k] = g.leader.x0
    return x0L


_COMPLETED = (("positions", "from the given positions"), ("polygon", "from polygon positions"),
              ("flat", "from the given flat outputs y = C x"))


def _formations(p: str, mm: MissionModel, dyn: Dynamics, agents: _Agents, notes: list[str]) -> Formation:
    """h_i(t) of every follower (given as h, positions, flat outputs or a group shape)."""
    out: list[AgentFormation] = []
    completed: dict[str, list[str]] = {key: [] for key, _ in _COMPLETED}
    seen: set = set()
    cost = 0
    for (k, q, f), loc in zip(agents.followers, agents.locations):
        fld = _formula_field(f, k, loc)
        try:
            af, how = _follower_formation(p, dyn, mm.groups[k], k, q, f, loc)
            cost += formula_cost(af, seen)
        except (FormationError, FormulaError) as exc:
            raise MissionError(p, fld if isinstance(exc, FormulaError) else loc, str(exc)) from None
        if cost > MAX_MISSION_DERIVATIVE_NODES:
            raise MissionError(p, fld, f"the formulas' exact derivatives up to here have {cost:,} nodes, above the "
                                       f"mission's limit of {MAX_MISSION_DERIVATIVE_NODES:,}; use fewer distinct formula shapes")
        out.append(af)
        if how is not None:
            completed[how].append(f.name)
    for key, what in _COMPLETED:
        if completed[key]:
            notes.append(f"h completed {what} so that (7) holds ({dyn.n} components, exact derivatives): "
                         + ", ".join(completed[key]))
    return Formation(out)


def _formula_field(f: FollowerModel, k: int, loc: str) -> str:
    """The field that holds follower f's formation formulas."""
    for key in ("h", "position", "flat_output"):
        if getattr(f, key) is not None:
            return f"{loc}.{key}"
    return f"groups[{k}].formation"


def _follower_formation(p: str, dyn: Dynamics, group: GroupModel, k: int, q: int, f: FollowerModel,
                        loc: str) -> tuple[AgentFormation, str | None]:
    """One follower's h_i and how it was completed (None: given as all n components)."""
    n = dyn.n
    given = [(key, getattr(f, key)) for key in ("h", "position", "flat_output") if getattr(f, key) is not None]
    if len(given) > 1:
        raise MissionError(p, loc, "give only one of h, position, flat_output")
    if given:
        key, texts = given[0]
        if key == "h":
            if len(texts) != n:
                raise MissionError(p, f"{loc}.h", f"expected {n} formulas (one per state component {', '.join(dyn.state_names)}), got {len(texts)}")
            for c, s in enumerate(texts):
                _check_formula(p, f"{loc}.h[{c}]", s)
            return from_state(f.name, texts), None
        for c, s in enumerate(texts):
            _check_formula(p, f"{loc}.{key}[{c}]", s)
        if key == "position":
            return from_positions(f.name, dyn, texts), "positions"
        return from_flat_output(f.name, dyn, texts), "flat"
    shape = group.formation
    if shape is None:
        raise MissionError(p, loc, "no formation: give h, position or flat_output, or a group formation shape")
    npos = len(dyn.position_index)
    if any(not 0 <= a < npos for a in shape.plane) or shape.plane[0] == shape.plane[1]:
        raise MissionError(p, f"groups[{k}].formation.plane", f"expected two distinct position component indices in 0..{npos - 1}")
    if shape.center is not None and len(shape.center) != npos:
        raise MissionError(p, f"groups[{k}].formation.center", f"expected {npos} numbers (one per position component)")
    texts = polygon_positions(dyn, q, len(group.followers), shape.radius, shape.rate,
                              shape.phase, tuple(shape.plane), shape.center, shape.spin_up)
    return from_positions(f.name, dyn, texts), "polygon"


def _topology(p: str, mm: MissionModel, agents: _Agents) -> Topology:
    """W (M, M) and W0 (M, N) from topology.edges and topology.pins."""
    fidx, lidx = agents.follower_index, agents.leader_index
    M, N = len(fidx), len(lidx)
    W = np.zeros((M, M))
    W0 = np.zeros((M, N))
    for q, (a, b, w) in enumerate(_pair_list(p, "topology.edges", mm.topology.edges, ("from", "to"))):
        for role, nm in (("from", a), ("to", b)):
            if nm not in fidx:
                hint = " (leaders are linked with topology.pins)" if nm in lidx else ""
                raise MissionError(p, f"topology.edges[{q}].{role}", f"unknown follower {nm!r}{hint}")
        if a == b:
            raise MissionError(p, f"topology.edges[{q}]", "self-loop: 'from' and 'to' are the same follower")
        _weight(p, f"topology.edges[{q}].weight", w)
        if W[fidx[b], fidx[a]] != 0:
            raise MissionError(p, f"topology.edges[{q}]", f"duplicate edge {a} -> {b}")
        W[fidx[b], fidx[a]] = w
    for q, (ln, fn, w) in enumerate(_pair_list(p, "topology.pins", mm.topology.pins, ("leader", "follower"))):
        if ln not in lidx:
            raise MissionError(p, f"topology.pins[{q}].leader", f"unknown leader {ln!r}")
        if fn not in fidx:
            raise MissionError(p, f"topology.pins[{q}].follower", f"unknown follower {fn!r}")
        _weight(p, f"topology.pins[{q}].weight", w)
        if W0[fidx[fn], lidx[ln]] != 0:
            raise MissionError(p, f"topology.pins[{q}]", f"duplicate pin {ln} -> {fn}")
        W0[fidx[fn], lidx[ln]] = w
    return Topology(W=W, W0=W0, group_of=np.asarray(agents.group_of, dtype=int),
                    follower_names=tuple(agents.follower_names), group_names=tuple(g.name for g in mm.groups))


def _initial_states(p: str, mm: MissionModel, dyn: Dynamics, agents: _Agents, x0L: np.ndarray,
                    notes: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """x_i(0) (M, n) from the followers' x0, the rest drawn from initial.random; leaders (N, n)."""
    n = dyn.n
    fidx = agents.follower_index
    xi = np.full((len(fidx), n), np.nan)
    for (k, q, f), loc in zip(agents.followers, agents.locations):
        if f.x0 is not None:
            if len(f.x0) != n:
                raise MissionError(p, f"{loc}.x0", f"expected {n} numbers (state {', '.join(dyn.state_names)}), got {len(f.x0)}")
            xi[fidx[f.name]] = f.x0
    if mm.initial.random is not None:
        x0L = _draw_initial(p, mm.initial.random, n, xi, x0L, notes)
    if np.isnan(xi).any():
        i = int(np.flatnonzero(np.isnan(xi).any(axis=1))[0])
        raise MissionError(p, f"{agents.locations[i]}.x0", "initial state missing (give x0, or initial.random)")
    return xi, x0L


def _draw_initial(p: str, rnd: RandomInitModel, n: int, xi: np.ndarray, x0L: np.ndarray, notes: list[str]) -> np.ndarray:
    """Section 4.1's draw x = scale * U(-0.5, 0.5): fills the missing rows of xi in place; returns the leaders."""
    if len(rnd.follower_scale) != n:
        raise MissionError(p, "initial.random.follower_scale", f"expected {n} numbers, got {len(rnd.follower_scale)}")
    if rnd.leader_scale is not None and len(rnd.leader_scale) != n:
        raise MissionError(p, "initial.random.leader_scale", f"expected {n} numbers, got {len(rnd.leader_scale)}")
    rng = np.random.default_rng(rnd.seed)
    M, N = xi.shape[0], x0L.shape[0]
    draw = rng.uniform(-0.5, 0.5, size=(M, n)) * np.asarray(rnd.follower_scale)
    missing = np.isnan(xi).any(axis=1)
    xi[missing] = draw[missing]
    if rnd.leader_scale is not None:
        x0L = rng.uniform(-0.5, 0.5, size=(N, n)) * np.asarray(rnd.leader_scale)
        notes.append("leader initial states drawn from initial.random (leader x0 ignored)")
    notes.append(f"follower initial states not given explicitly were drawn with seed {rnd.seed}")
    return x0L


def _design_weights(p: str, mm: MissionModel, dyn: Dynamics) -> tuple[np.ndarray, np.ndarray]:
    """Q (n, n) and R (m, m) of the Riccati equation (9), symmetric positive definite."""
    Q = _matrix(p, "design.Q", mm.design.Q, (dyn.n, dyn.n))
    R = _matrix(p, "design.R", mm.design.R, (dyn.m, dyn.m))
    for fld, X in (("design.Q", Q), ("design.R", R)):
        if np.abs(X - X.T).max() > 1e-12 * max(1.0, np.abs(X).max()):
            raise MissionError(p, fld, "expected a symmetric positive definite matrix (it is not symmetric)")
        lo = float(np.linalg.eigvalsh(X).min())
        if lo <= 0:
            raise MissionError(p, fld, "expected a symmetric positive definite matrix")
        if lo < MIN_DESIGN_EIG:
            raise MissionError(p, fld, f"smallest eigenvalue {lo:.3g} is below the limit of {MIN_DESIGN_EIG:g} "
                                       "(Riccati equation (9) is ill-conditioned)")
    return Q, R


def _vehicles(p: str, mm: MissionModel, agents: _Agents) -> list[VehicleSpec]:
    """One VehicleSpec per follower (automatic system ids skip the explicit ones) and per real leader.

    A system id is unique per MAVLink network: it may repeat only between vehicles that each name
    their own, different ``url`` (e.g. 500 vehicles on two fleets of <= 255). Two vehicles with the
    same sysid and the same url, or without a url (the default URL is derived from the sysid), are
    refused naming the field."""
    fidx = agents.follower_index
    vehicles: list[VehicleSpec] = []
    used: dict[int, str] = {}                        # sysid -> the first vehicle with it
    on_url: dict[tuple[str | None, int], str] = {}    # (url or None, sysid) -> vehicle
    next_id = 1
    entries = [("follower", fidx[f.name], f.name, f.vehicle, loc) for (k, q, f), loc in zip(agents.followers, agents.locations)]
    entries += [("leader", k, g.leader.name, g.leader.vehicle, f"groups[{k}].leader") for k, g in enumerate(mm.groups)
                if g.leader.vehicle is not None]
    explicit = {vm.sysid for *_, vm, _ in entries if vm is not None}
    for role, idx, nm, vm, loc in entries:
        if vm is not None:
            sid, url, cid = vm.sysid, vm.url, vm.compid
        else:
            while next_id in used or next_id in explicit:
                next_id += 1
            sid, url, cid = next_id, None, 1
        other = used.get(sid) if url is None else (on_url.get((url, sid)) or on_url.get((None, sid)))
        if other is not None:
            raise MissionError(p, f"{loc}.vehicle.sysid", f"system id {sid} already used by {other}"
                               + (f" on the same url {url}" if (url, sid) in on_url and url is not None else ""))
        used.setdefault(sid, nm)
        on_url[(url, sid)] = nm
        vehicles.append(VehicleSpec(nm, role, idx, sid, cid, url))
    return vehicles


def _shards(p: str, mm: MissionModel, agents: _Agents) -> tuple[ShardSpec, ...]:
    """``flight.shards`` (issue 12) as :class:`ShardSpec` s, in file order: every group in exactly
    one shard; an onboard shard named after a follower of the mission and owning no group; at least
    one shard that is not onboard; no endpoint listened on twice; and every shard but the last with a
    ``listen`` endpoint, since each connects to the ones listed before it (peers do not forward)."""
    if mm.flight.shards is None:
        return ()
    gnames = [g.name for g in mm.groups]
    followers = set(agents.follower_names)
    seen: dict[str, str] = {}
    taken: dict[str, str] = {}
    listened: dict[str, str] = {}
    out: list[ShardSpec] = []
    for k, sm in enumerate(mm.flight.shards):
        loc = f"flight.shards[{k}]"
        if sm.name in seen:
            raise MissionError(p, f"{loc}.name", f"shard name '{sm.name}' is used twice (also at {seen[sm.name]})")
        seen[sm.name] = f"{loc}.name"
        if sm.onboard:
            if sm.name not in followers:
                raise MissionError(p, f"{loc}.name", f"an onboard shard is named after the follower it flies; "
                                                      f"'{sm.name}' is not a follower of the mission")
            if sm.groups:
                raise MissionError(p, f"{loc}.groups", "an onboard shard flies only its follower: no groups "
                                                        "(the follower's group stays with the shard that owns it)")
        elif not sm.groups:
            raise MissionError(p, f"{loc}.groups", "expected the names of the groups this shard flies "
                                                    "(or onboard: true for a follower's own process)")
        for q, g in enumerate(sm.groups):
            if g not in gnames:
                raise MissionError(p, f"{loc}.groups[{q}]", f"unknown group '{g}' (groups: {', '.join(gnames)})")
            if g in taken:
                raise MissionError(p, f"{loc}.groups[{q}]", f"group {g} is already flown by shard {taken[g]}")
            taken[g] = sm.name
        for q, e in enumerate(sm.listen):
            if not 0 < int(e.rsplit(":", 1)[1]) < 65536:
                raise MissionError(p, f"{loc}.listen[{q}]", f"expected a TCP port in 1..65535, got {e}")
            if e in listened:
                raise MissionError(p, f"{loc}.listen[{q}]", f"endpoint {e} is already listened on by shard "
                                                             f"{listened[e]}")
            listened[e] = sm.name
        if not sm.listen and k < len(mm.flight.shards) - 1:
            raise MissionError(p, f"{loc}.listen", "expected an endpoint (tcp/127.0.0.1:PORT): the shards "
                                                    "listed after this one connect to it (only the last may omit it)")
        connect = tuple(e for prev in out for e in prev.listen)
        out.append(ShardSpec(sm.name, tuple(sm.groups), sm.onboard, tuple(sm.listen), connect))
    missing = [g for g in gnames if g not in taken]
    if missing:
        raise MissionError(p, "flight.shards", f"groups {', '.join(missing)} are in no shard (every group in "
                                               "exactly one)")
    if all(s.onboard for s in out):
        raise MissionError(p, "flight.shards", "only onboard shards; a shard must fly the groups (their leaders)")
    return tuple(out)


def _check_formula(p: str, fld: str, text) -> None:
    try:
        parse_formula(text)
    except FormulaError as exc:
        raise MissionError(p, fld, str(exc)) from None
