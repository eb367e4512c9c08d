"""What the simulated fleet is given: plain vehicle specs and fleet options (no mission files).

The fleet never reads a mission: ``tvgf fleet --mission`` (the CLI) turns a mission into a list
of :class:`VehicleSpec` (name, sysid, home on the ground) and hands it over. Units: degrees and
metres AMSL for homes, metres NED for start points, Hz, seconds, UDP ports on 127.0.0.1.

Ports follow PX4 SITL's multi-vehicle convention (instance i sends its API link to 14540 + i and
listens on 14580 + i; its GCS link sends to 14550 and listens on 18570 + i).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import pymap3d

from sim.faults import FaultSpec

__all__ = ["VehicleSpec", "FleetOptions", "grid_specs", "AUTOPILOTS", "DEFAULT_ORIGIN",
           "PX4_SITL_API_PORT", "PX4_SITL_LISTEN_PORT", "PX4_SITL_GCS_PORT", "PX4_SITL_GCS_LISTEN_PORT"]

#: MAVLink personas the fleet can speak (``--autopilot``)
AUTOPILOTS = ("px4", "ardupilot")
DEFAULT_ORIGIN = (47.397742, 8.545594, 488.0)  # PX4 default SITL home (lat deg, lon deg, alt m AMSL)
GRID_SPACING = 5.0  # m between vehicles in the default placement
PX4_SITL_API_PORT = 14540
PX4_SITL_LISTEN_PORT = 14580
PX4_SITL_GCS_PORT = 14550
PX4_SITL_GCS_LISTEN_PORT = 18570


@dataclass
class VehicleSpec:
    """Where one vehicle starts.

    name, sysid; home = (lat_deg, lon_deg, alt_m AMSL) of its start point on
    the ground (= its local NED origin); start_ned = (3,) start point in
    metres NED relative to the mission/fleet origin (for display only)."""

    name: str
    sysid: int
    home: Tuple[float, float, float]
    start_ned: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    params: Dict[str, float] = field(default_factory=dict)
    autopilot: Optional[str] = None  # persona of this vehicle (None: FleetOptions.autopilot)


@dataclass
class FleetOptions:
    """Fleet configuration.  Rates in Hz, times in s, ports are UDP ports on 127.0.0.1."""

    api_port_base: int = PX4_SITL_API_PORT
    listen_port_base: int = PX4_SITL_LISTEN_PORT
    gcs_link: bool = True
    gcs_port: int = PX4_SITL_GCS_PORT
    gcs_listen_base: int = PX4_SITL_GCS_LISTEN_PORT
    shared_link: bool = False
    position_rate: float = 30.0
    model: str = "px4"
    wind: Optional[Tuple[float, float, float]] = None  # m/s NED
    gust: float = 0.0  # m/s std
    noise: float = 0.0  # m std, white noise on reported positions
    gps_offset: float = 0.0  # m std of a constant horizontal GNSS bias per vehicle (home and global positions)
    signing_key: Optional[bytes] = None
    boot_delay: float = 1.5
    arm_delay: float = 3.0
    reboot_duration: float = 3.0
    physics_rate: float = 100.0
    commander_rate: float = 20.0
    seed: int = 0
    faults: Optional[List[FaultSpec]] = None  # one per vehicle
    default_fault: FaultSpec = field(default_factory=FaultSpec)
    autopilot: str = "px4"  # MAVLink persona of every vehicle (see PERSONAS; VehicleSpec.autopilot overrides)
    params: Dict[str, float] = field(default_factory=dict)  # parameter overrides for every vehicle


def grid_specs(count: int, base_sysid: int = 1,
               origin: Tuple[float, float, float] = DEFAULT_ORIGIN,
               spacing: float = GRID_SPACING) -> List[VehicleSpec]:
    """``count`` vehicles on a square grid ``spacing`` m apart, centred on ``origin``."""
    cols = max(1, math.ceil(math.sqrt(count)))
    rows = max(1, math.ceil(count / cols))
    specs = []
    for k in range(count):
        n = (k // cols - (rows - 1) / 2.0) * spacing
        e = (k % cols - (cols - 1) / 2.0) * spacing
        lat, lon, alt = pymap3d.ned2geodetic(n, e, 0.0, *origin)
        specs.append(VehicleSpec(f"uav{base_sysid + k}", base_sysid + k,
                                 (float(lat), float(lon), float(alt)), (n, e, 0.0)))
    return specs
