"""The mission file's schema: strict pydantic models of the YAML (unknown fields are errors).

Only the shape, the types and the simple ranges of the fields live here; everything that needs the
dynamics (lengths of state vectors, names of agents, formulas) is checked by
:mod:`gcs.mission.loader`, which turns a validated :class:`MissionModel` into a
:class:`gcs.mission.model.Mission`. Units: metres, seconds, radians, Hz (see the README's
annotated example).

Numbers are strict: a YAML int or float, finite (``.nan`` and ``.inf`` are refused), with
|x| <= MAX_ABS unless the field says otherwise; ``true`` is not a number, ``"1.5"`` is not one either.
Integers (seeds, system ids, indices) are YAML ints, never booleans. Names are up to MAX_NAME_CHARS
letters, digits and ``_ . + -`` (they appear in one-line messages, file names and CSV columns).
The limits are in :mod:`gcs.mission.limits` (docs/limits.md).
"""
from __future__ import annotations

import math
from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, StrictInt

from gcs.mission.limits import MAX_ABS, MAX_HORIZON_S, MAX_MATRIX_ENTRY, MAX_NAME_CHARS

__all__ = ["MissionModel", "DynamicsModel", "GroupModel", "FollowerModel", "LeaderModel", "ShapeModel",
           "VehicleModel", "EdgeModel", "PinModel", "TopologyModel", "RandomInitModel", "InitialModel",
           "DesignModel", "OriginModel", "ShardModel", "FlightModel", "as_number", "NAME_PATTERN"]

NAME_PATTERN = rf"^[A-Za-z0-9_][A-Za-z0-9_.+-]{{0,{MAX_NAME_CHARS - 1}}}$"


def _kind(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "a boolean"
    return {str: "text", list: "a list", dict: "a mapping"}.get(type(v), type(v).__name__)


def as_number(v: Any, limit: float = MAX_ABS) -> float:
    """A YAML int or float as a finite float with |x| <= limit; anything else is a ValueError saying what it got."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"expected a number, got {_kind(v)}")
    try:
        x = float(v)
    except OverflowError:
        raise ValueError(f"number too large (the limit is {limit:g})") from None
    if not math.isfinite(x):
        raise ValueError(f"expected a finite number, got {x}")
    if abs(x) > limit:
        raise ValueError(f"{x:g} is beyond the limit |x| <= {limit:g}")
    return x


def _formula_text(v: Any):
    if isinstance(v, str):
        return v
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"expected a formula in t (text) or a number, got {_kind(v)}")
    return as_number(v)


Number = Annotated[float, BeforeValidator(as_number)]
Coefficient = Annotated[float, BeforeValidator(lambda v: as_number(v, MAX_MATRIX_ENTRY))]
FormulaText = Annotated[Union[str, float], BeforeValidator(_formula_text)]
Name = Annotated[str, Field(pattern=NAME_PATTERN)]
Horizon = Annotated[float, BeforeValidator(lambda v: as_number(v, MAX_HORIZON_S))]
Index = Annotated[StrictInt, Field(ge=0, le=10_000)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class VehicleModel(_Strict):
    sysid: StrictInt = Field(ge=1, le=255)
    url: str | None = Field(default=None, max_length=500, pattern=r"^[^\x00-\x1f\x7f]*$")   # pymavlink connection string; default: PX4 SITL ports
    compid: StrictInt = Field(default=1, ge=0, le=255)


class DynamicsModel(_Strict):
    preset: Literal["paper-3d", "uav", "explicit"]
    beta1: Coefficient | None = None
    beta2: Coefficient | None = None
    axes: list[Literal["north", "east", "down"]] | None = None
    A: list[list[Coefficient]] | None = None
    B: list[list[Coefficient]] | None = None
    state: list[Name] | None = None
    positions: list[Union[Index, Name]] | None = None


class ShapeModel(_Strict):
    shape: Literal["polygon"]
    radius: Number = Field(gt=0)
    rate: Number = 0.0                # rad/s
    phase: Number = 0.0               # rad
    plane: list[Index] = Field(default_factory=lambda: [0, 1], min_length=2, max_length=2)
    center: list[Number] | None = None
    spin_up: Number = Field(default=0.0, ge=0)  # s; > 0 starts the rotation from rest


class FollowerModel(_Strict):
    name: Name
    h: list[FormulaText] | None = None
    position: list[FormulaText] | None = None
    flat_output: list[FormulaText] | None = None
    x0: list[Number] | None = None
    vehicle: VehicleModel | None = None


class LeaderModel(_Strict):
    name: Name
    x0: list[Number]
    vehicle: VehicleModel | None = None


class GroupModel(_Strict):
    name: Name
    leader: LeaderModel
    followers: list[FollowerModel] = Field(min_length=1)
    formation: ShapeModel | None = None


class EdgeModel(_Strict):
    model_config = ConfigDict(extra="forbid", populate_by_name=True)
    from_: Name = Field(alias="from")
    to: Name
    weight: Number = 1.0


class PinModel(_Strict):
    leader: Name
    follower: Name
    weight: Number = 1.0


class TopologyModel(_Strict):
    edges: list[Union[EdgeModel, Annotated[list, Field(min_length=2, max_length=3)]]] = Field(default_factory=list)
    pins: list[Union[PinModel, Annotated[list, Field(min_length=2, max_length=3)]]] = Field(default_factory=list)


class RandomInitModel(_Strict):
    seed: StrictInt = Field(default=0, ge=0, le=2**63 - 1)
    follower_scale: list[Number]
    leader_scale: list[Number] | None = None


class InitialModel(_Strict):
    random: RandomInitModel | None = None


class DesignModel(_Strict):
    # "identity", a diagonal list or a full matrix: checked by the loader, which knows n and m
    Q: Any = "identity"
    R: Any = "identity"


class OriginModel(_Strict):
    lat: Number = Field(ge=-90, le=90)
    lon: Number = Field(ge=-180, le=180)
    alt: Number = Field(default=0.0, ge=-1000, le=100_000)   # metres AMSL


#: a shard's name: as the Zenoh key expressions and run folders take it (gcs.bridge.share), no '+'
SHARD_NAME_PATTERN = r"^[A-Za-z0-9_.-]{1,64}$"
#: a Zenoh TCP endpoint; ``tvgf fly`` accepts only 127.0.0.1 unless the flight is signed (--share-key)
ENDPOINT_PATTERN = r"^tcp/[A-Za-z0-9](?:[A-Za-z0-9.-]{0,252}):[0-9]{1,5}$"
MAX_SHARDS = 64


class ShardModel(_Strict):
    """One process of a sharded flight (issue 12, docs/sharding.md): the groups it flies, or
    ``onboard: true`` for a follower flown by its own ``tvgf agent`` (the shard is then named after
    the follower). ``listen``: the Zenoh endpoints it listens on; every shard connects to the
    ``listen`` endpoints of the shards listed before it (one link per pair)."""

    name: Annotated[str, Field(pattern=SHARD_NAME_PATTERN)]
    groups: list[Name] = Field(default_factory=list, max_length=200)
    onboard: bool = False
    listen: list[Annotated[str, Field(pattern=ENDPOINT_PATTERN, max_length=270)]] = Field(
        default_factory=list, max_length=8)


class FlightModel(_Strict):
    """How `tvgf fly` flies the mission (ignored by `check` and `simulate`)."""

    origin: OriginModel = Field(default_factory=lambda: OriginModel(lat=47.397742, lon=8.545594, alt=488.0))
    altitude: Number = Field(default=10.0, gt=0, le=10_000)   # m above origin for the XY plane
    rate: Number = Field(default=20.0, gt=0, le=50)   # Hz of the formation loop
    setpoint: Literal["accel", "velocity", "pva"] = "accel"
    # which states protocol (6) runs on: the vehicles' measured states (the paper's loop) or the agents'
    # reference states, each tracked by its autopilot (gcs.bridge.formation_loop)
    loop: Literal["measured", "reference"] = "measured"
    # after takeoff fly every vehicle to its slot for t = 0 (altitude layers); with assignment auto the
    # vehicles are matched to the agents' slots by distance instead of by the mission's vehicle ids
    entry: bool = True
    assignment: Literal["named", "auto"] = "named"
    max_velocity: Number = Field(default=5.0, gt=0, le=1000)      # m/s, horizontal
    max_acceleration: Number = Field(default=4.0, gt=0, le=1000)  # m/s^2, horizontal
    duration: Number = Field(default=60.0, gt=0, le=86_400)      # s of formation flight
    spacing: Number = Field(default=5.0, gt=0, le=10_000)        # m, default grid spacing of the built-in fleet
    geofence_radius: Number = Field(default=200.0, gt=0)          # m around origin
    warn_margin: Number = Field(default=0.5, ge=0)                # m above r_min that triggers a warning
    stale_after: Number = Field(default=1.0, gt=0, le=3600)       # s without telemetry -> vehicle stale
    on_rmin: Literal["hold", "warn", "land"] = "hold"
    on_finish: Literal["land", "hold"] = "land"
    tolerance: Number = Field(default=1.0, gt=0)      # m of final tracking error for "formation reached"
    signing_key: str | None = Field(default=None, max_length=4096)   # hex key or @file; never printed
    # the partition of a sharded flight (tvgf fly --shard NAME); the first shard coordinates t0
    shards: list[ShardModel] | None = Field(default=None, min_length=1, max_length=MAX_SHARDS)
    # worst-case latency of shared states between shards that tvgf fly --shard and tvgf check certify
    share_latency_ms: Number = Field(default=50.0, ge=0, le=10_000)


class MissionModel(_Strict):
    name: Name
    description: str = Field(default="", max_length=100_000)
    dynamics: DynamicsModel
    groups: list[GroupModel] = Field(min_length=1)
    topology: TopologyModel
    r_min: Number = Field(gt=0)
    horizon: Horizon = Field(default=30.0, gt=0)          # s, at most MAX_HORIZON_S
    distance: Literal["positions", "full_state"] = "positions"
    design: DesignModel = Field(default_factory=DesignModel)
    initial: InitialModel = Field(default_factory=InitialModel)
    flight: FlightModel = Field(default_factory=FlightModel)
