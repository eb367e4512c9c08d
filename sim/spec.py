"""What the simulated fleet is given: plain vehicle specs and fleet options (no mission files).

The fleet never reads a mission: ``tvgf fleet --mission`` (the CLI) turns a mission into a list
of :class:`VehicleSpec` (name, sysid, home on the ground) and hands it over. Units are in the
names: degrees and metres AMSL for homes, metres NED for start points, ``_hz``, ``_s``, ``_m``,
``_m_s``; ports are UDP ports on 127.0.0.1.

Ports follow PX4 SITL's multi-vehicle convention (instance i sends its API link to 14540 + i and
listens on 14580 + i; its GCS link sends to 14550 and listens on 18570 + i).
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import pymap3d

from sim.dynamics import DynamicsModel
from sim.faults import FaultSpec

__all__ = ["AutopilotKind", "DynamicsModel", "VehicleSpec", "FleetOptions", "grid_specs", "DEFAULT_ORIGIN",
           "GRID_SPACING_M", "PX4_SITL_API_PORT", "PX4_SITL_LISTEN_PORT", "PX4_SITL_GCS_PORT",
           "PX4_SITL_GCS_LISTEN_PORT"]


class AutopilotKind(str, enum.Enum):
    """The MAVLink persona a vehicle speaks as (``--autopilot``)."""

    PX4 = "px4"
    ARDUPILOT = "ardupilot"

    def __str__(self) -> str:
        return self.value

    def __format__(self, spec: str) -> str:
        return format(self.value, spec)


DEFAULT_ORIGIN = (47.397742, 8.545594, 488.0)  # PX4 default SITL home (lat deg, lon deg, alt m AMSL)
GRID_SPACING_M = 5.0  # between vehicles in the default placement
PX4_SITL_API_PORT = 14540
PX4_SITL_LISTEN_PORT = 14580
PX4_SITL_GCS_PORT = 14550
PX4_SITL_GCS_LISTEN_PORT = 18570


@dataclass
class VehicleSpec:
    """Where one vehicle starts.

    name, sysid; home = (lat_deg, lon_deg, alt_m AMSL) of its start point on the ground (= its
    local NED origin); start_ned = (3,) start point in metres NED relative to the mission/fleet
    origin (for display only); params: parameter overrides at boot; autopilot: its persona
    (None: FleetOptions.autopilot)."""

    name: str
    sysid: int
    home: Tuple[float, float, float]
    start_ned: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    params: Dict[str, float] = field(default_factory=dict)
    autopilot: Optional[AutopilotKind] = None


@dataclass
class FleetOptions:
    """Fleet configuration (ports are UDP ports on 127.0.0.1; 0: chosen by the OS / no default
    destination)."""

    api_port_base: int = PX4_SITL_API_PORT
    listen_port_base: int = PX4_SITL_LISTEN_PORT
    gcs_link: bool = True
    gcs_port: int = PX4_SITL_GCS_PORT
    gcs_listen_base: int = PX4_SITL_GCS_LISTEN_PORT
    shared_link: bool = False
    position_rate_hz: float = 30.0            # LOCAL_POSITION_NED on the API link
    physics_rate_hz: float = 100.0
    commander_rate_hz: float = 20.0
    model: DynamicsModel = DynamicsModel.PX4
    autopilot: AutopilotKind = AutopilotKind.PX4   # persona of every vehicle (VehicleSpec.autopilot overrides)
    wind_ned_m_s: Optional[Tuple[float, float, float]] = None
    gust_m_s: float = 0.0                     # std of the random gust
    noise_m: float = 0.0                      # std of white noise on reported positions
    gps_offset_m: float = 0.0                 # std of a constant horizontal GNSS bias per vehicle
    signing_key: Optional[bytes] = None
    boot_delay_s: float = 1.5                 # first heartbeat after
    arm_delay_s: Optional[float] = None       # arming refused until this long after boot (None: the persona's own)
    #: s of boot clock until the estimator has a position (ArduCopter: its EKF uses GPS; the origin,
    #: home and "ArduPilot Ready" come at the same fractions of it as on SITL); None: the
    #: autopilot's own timeline (ArduCopter 4.5.7 SITL: 41.3 s). The PX4 persona does not read it.
    ekf_delay_s: Optional[float] = None
    reboot_duration_s: float = 3.0            # silence of an injected or commanded reboot
    seed: int = 0
    faults: Optional[List[FaultSpec]] = None  # one per vehicle
    default_fault: FaultSpec = field(default_factory=FaultSpec)
    params: Dict[str, float] = field(default_factory=dict)  # parameter overrides for every vehicle


def grid_specs(count: int, base_sysid: int = 1,
               origin: Tuple[float, float, float] = DEFAULT_ORIGIN,
               spacing_m: float = GRID_SPACING_M) -> List[VehicleSpec]:
    """``count`` vehicles on a square grid ``spacing_m`` apart, centred on ``origin``."""
    cols = max(1, math.ceil(math.sqrt(count)))
    rows = max(1, math.ceil(count / cols))
    specs = []
    for k in range(count):
        n = (k // cols - (rows - 1) / 2.0) * spacing_m
        e = (k % cols - (cols - 1) / 2.0) * spacing_m
        lat, lon, alt = pymap3d.ned2geodetic(n, e, 0.0, *origin)
        specs.append(VehicleSpec(f"uav{base_sysid + k}", base_sysid + k,
                                 (float(lat), float(lon), float(alt)), (n, e, 0.0)))
    return specs
