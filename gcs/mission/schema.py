"""The mission file's schema: strict pydantic models of the YAML (unknown fields are errors).

Only the shape and the simple ranges of the fields live here; everything that needs the
dynamics (lengths of state vectors, names of agents, formulas) is checked by
:mod:`gcs.mission.loader`, which turns a validated :class:`MissionModel` into a
:class:`gcs.mission.model.Mission`. Units: metres, seconds, radians, Hz (see the README's
annotated example).
"""
from __future__ import annotations

from typing import Annotated, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, field_validator

__all__ = ["MissionModel", "DynamicsModel", "GroupModel", "FollowerModel", "LeaderModel", "ShapeModel",
           "VehicleModel", "EdgeModel", "PinModel", "TopologyModel", "RandomInitModel", "InitialModel",
           "DesignModel", "OriginModel", "FlightModel"]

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
    setpoint: Literal["accel", "velocity", "pva"] = "accel"
    # which states protocol (6) runs on: the vehicles' measured states (the paper's loop) or the agents'
    # reference states, each tracked by its autopilot (gcs.bridge.formation_loop)
    loop: Literal["measured", "reference"] = "measured"
    # after takeoff fly every vehicle to its slot for t = 0 (altitude layers); with assignment auto the
    # vehicles are matched to the agents' slots by distance instead of by the mission's vehicle ids
    entry: bool = True
    assignment: Literal["named", "auto"] = "named"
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


