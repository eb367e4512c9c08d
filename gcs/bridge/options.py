"""Everything ``tvgf fly`` decides before the flight: :class:`FlyOptions` and its choices.

Units are in the names (s, m, m/s, m/s^2, Hz); frames are the mission's NED frame about
``flight.origin``. The CLI (:mod:`gcs.cli.fly`) builds one from the mission's ``flight:`` section and
the command line; the bridge never reads argv.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass, field

__all__ = ["SetpointMode", "LoopKind", "RminAction", "StaleAction", "FinishAction", "Backend", "ShardOptions",
           "FlyOptions"]


class SetpointMode(str, enum.Enum):
    """What a follower's setpoint carries (SET_POSITION_TARGET_LOCAL_NED, whole vectors)."""

    ACCEL = "accel"          # the acceleration model (21) asks for
    VELOCITY = "velocity"    # v_sp = v + a / k_v, for the vehicle's velocity loop to produce a
    PVA = "pva"              # the agent's reference state (6) as position + velocity + acceleration


class LoopKind(str, enum.Enum):
    """Which states protocol (6) runs on (gcs.bridge.formation_loop)."""

    MEASURED = "measured"      # the vehicles' measured states (the paper's loop)
    REFERENCE = "reference"    # the agents' reference states; each autopilot tracks its own


class RminAction(str, enum.Enum):
    """What happens when two vehicles come closer than r_min."""

    HOLD = "hold"
    WARN = "warn"
    LAND = "land"


class StaleAction(str, enum.Enum):
    """What a vehicle whose telemetry went stale is told to do (its group holds)."""

    LAND = "land"
    HOLD = "hold"


class FinishAction(str, enum.Enum):
    """How a completed flight ends."""

    LAND = "land"
    HOLD = "hold"


class Backend(str, enum.Enum):
    PYMAVLINK = "pymavlink"
    MAVSDK = "mavsdk"


@dataclass(frozen=True)
class ShardOptions:
    """This process flies one shard of the mission (issue 12, docs/sharding.md).

    ``name``: this shard; ``spec``: the partition by groups, ``"A=G1,G3;B=G2"`` (every group in
    exactly one shard; :meth:`gcs.bridge.share.Partition.parse`); ``listen``, ``connect``: Zenoh
    endpoints ``tcp/127.0.0.1:PORT``; ``barrier_timeout_s``: how long a phase barrier waits for the
    other shards (s) before this shard aborts (its vehicles land, exit 1); ``t0_lead_s``: how far
    ahead of the formation barrier the coordinator (the first shard of ``spec``) puts the common
    formation start t0 (s of wall clock); ``share_latency_s``: the worst-case transport latency of
    shared states the preflight certifies the loop with (cross-shard z_j up to that + one period
    old; docs/check.md)."""

    name: str
    spec: str
    listen: tuple = ()
    connect: tuple = ()
    barrier_timeout_s: float = 60.0
    t0_lead_s: float = 0.5
    batch: bool = False
    share_latency_s: float = 0.05
    key: bytes | None = field(default=None, repr=False)   # --share-key: every shared sample signed (HMAC-SHA256)
    source: str = "--shards"        # where the partition came from: "--shards" or "flight.shards" (the mission)


@dataclass
class FlyOptions:
    """One flight's settings. ``urls``: agent name -> pymavlink URL."""

    urls: dict
    out_dir: str
    rate_hz: float = 20.0
    duration_s: float = 60.0
    altitude_m: float = 10.0                  # formation plane, m above the mission origin
    setpoint: SetpointMode = SetpointMode.ACCEL
    max_velocity_m_s: float = 5.0
    max_acceleration_m_s2: float = 4.0
    geofence_radius_m: float = 200.0
    warn_margin_m: float = 0.5
    stale_after_s: float = 1.0
    on_rmin: RminAction = RminAction.HOLD
    on_finish: FinishAction = FinishAction.LAND
    on_stale: StaleAction = StaleAction.LAND
    tolerance_m: float = 1.0
    force: bool = False
    key: bytes | None = None
    require_signed: bool = False
    connect_timeout_s: float = 60.0            # ArduCopter's EKF needs ~40 s after boot
    arm_timeout_s: float = 30.0
    takeoff_timeout_s: float = 60.0
    land_timeout_s: float = 90.0
    stream_lead_s: float = 1.5               # setpoints before the offboard request (PX4: > 1 s of > 2 Hz)
    velocity_gain_per_s: float | None = None  # the vehicle's horizontal velocity-loop P gain; None: the
                                             # autopilot's default (PX4 MPC_XY_VEL_P_ACC, ArduCopter PSC_VELXY_P)
    loop: LoopKind = LoopKind.MEASURED
    entry: bool = True                       # fly every vehicle to its slot for t = 0 after takeoff
    assignment: str = "named"                # named: the mission's vehicle per agent; auto: nearest slot
    vehicle_drag_per_s: float | None = None  # override the autopilot's measured drag (accel mode, cancelled)
    setpoint_lead_s: float | None = None     # override how far ahead the reference is sent (reference loop)
    adaptive_lead: bool = False              # pva: each follower's lead estimated in flight (gcs.bridge.lag),
                                             # starting from setpoint_lead_s or the autopilot's lead_s
    forward: tuple = ()                      # URLs every vehicle's traffic is relayed to (QGroundControl)
    source_system: int = 255                 # our MAVLink system id (ArduPilot's default SYSID_MYGCS)
    realtime: bool = False                   # ask for SCHED_RR (gcs.bridge.realtime.realtime_priority)
    backend: Backend = Backend.PYMAVLINK
    safety_filter: bool = True               # the runtime CBF filter between u_i and the setpoint (ticker.py);
                                             # off only with --no-filter (recorded as an unsafe choice)
    filter_latency_s: float | None = None    # its latency margin (s); None: what the flown loop is certified
                                             # with, at least the autopilot's acceleration response delay
    filter_amax_m_s2: float | None = None    # its acceleration limit (m/s^2); None: max_acceleration_m_s2
    shard: ShardOptions | None = None         # None: this process flies the whole mission (no Zenoh)
    quiet: bool = False
    json_out: bool = False
    extra_summary: dict = field(default_factory=dict)

    def __post_init__(self):
        self.setpoint = SetpointMode(self.setpoint)
        self.loop = LoopKind(self.loop)
        self.on_rmin = RminAction(self.on_rmin)
        self.on_finish = FinishAction(self.on_finish)
        self.on_stale = StaleAction(self.on_stale)
        self.backend = Backend(self.backend)

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz
