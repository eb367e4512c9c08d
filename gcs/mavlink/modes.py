"""Flight modes by autopilot: what to put in MAV_CMD_DO_SET_MODE and how to read HEARTBEAT.

PX4: HEARTBEAT.custom_mode = (main_mode << 16) | (sub_mode << 24) (PX4-Autopilot
``src/modules/commander/px4_custom_mode.h``); the numbers live in one module,
:mod:`gcs.mavlink.px4` (OFFBOARD main 6; AUTO main 4 with sub LOITER 3, TAKEOFF 2, LAND 6, RTL 5).
ArduCopter: custom_mode is the mode number of pymavlink's ``mavutil.mode_mapping_acm``
(GUIDED 4, LAND 9, BRAKE 17, RTL 6).

What differs for ArduCopter besides the numbers (https://ardupilot.org/dev/docs/copter-commands-in-guided-mode.html,
ArduCopter/GCS_Mavlink.cpp ``handle_message_set_position_target_local_ned``):

* SET_POSITION_TARGET_*: "When providing Pos, Vel and/or Accel all 3 axis must be provided";
  a mask ignoring only some axes of a vector is invalid and makes ArduCopter stop
  (``mode_guided.init(true)``). PX4's offboard page lists for multicopters exactly position only,
  velocity only, acceleration only (afx, afy, afz), position + velocity and position + velocity +
  acceleration (https://docs.px4.io/main/en/flight_modes/offboard), so a horizontal acceleration
  with a vertical position is not a documented PX4 input either: the bridge sends whole vectors
  to both families (:mod:`gcs.bridge.setpoints`).
* GUIDED is chosen before arming and taking off (the wiki's sequence: GUIDED, arm, takeoff);
  MAV_CMD_NAV_TAKEOFF is accepted only in GUIDED and param7 is the altitude above home.
* The horizontal velocity loop gain is PSC_VELXY_P (default 2.0) instead of PX4's
  MPC_XY_VEL_P_ACC (1.8): :attr:`Autopilot.velocity_gain`.
"""
from __future__ import annotations

from dataclasses import dataclass

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from gcs.mavlink import ardupilot, px4

__all__ = ["px4", "Autopilot", "autopilot_of", "ACM", "VehicleResponse", "PX4_SIH", "ARDUCOPTER_SITL", "loop_to_certify"]

ACM = ardupilot.NUMBER        # 'GUIDED' -> 4 (pymavlink's mode_mapping_acm, by name)


@dataclass(frozen=True)
class Autopilot:
    """How to command one autopilot family. ``kind`` is 'px4' or 'ardupilot'."""

    kind: str

    @property
    def offboard_name(self) -> str:
        return "OFFBOARD" if self.kind == "px4" else "GUIDED"

    def mode_params(self, what: str) -> tuple[float, float, float]:
        """DO_SET_MODE params 1-3 for 'offboard', 'hold', 'land', 'rtl'."""
        base = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        if self.kind == "px4":
            m = {"offboard": px4.OFFBOARD, "hold": px4.HOLD, "land": px4.LAND, "rtl": px4.RTL,
                 "takeoff": px4.TAKEOFF}[what]
            return base, float(m.main), float(m.sub)
        m = {"offboard": "GUIDED", "hold": "BRAKE", "land": "LAND", "rtl": "RTL", "takeoff": "GUIDED"}[what]
        return base, float(ACM[m]), 0.0

    def is_mode(self, custom_mode: int, what: str) -> bool:
        p = self.mode_params(what)
        if self.kind == "px4":
            dm = px4.decode_custom_mode(custom_mode)
            return dm.main == int(p[1]) and (dm.main != px4.MAIN_AUTO or dm.sub == int(p[2]))
        return int(custom_mode) == int(p[1])

    def mode_name(self, custom_mode: int) -> str:
        if self.kind == "px4":
            dm = px4.decode_custom_mode(custom_mode)
            return px4.mode_name(dm.main, dm.sub)
        return mavutil.mode_mapping_acm.get(int(custom_mode), f"MODE{custom_mode}")

    @property
    def offboard_before_arming(self) -> bool:
        """ArduCopter: switch to GUIDED before arming (takeoff is refused in other modes)."""
        return self.kind == "ardupilot"

    @property
    def response(self) -> "VehicleResponse":
        """How this autopilot answers setpoints, as measured on its SITL (see VehicleResponse)."""
        return PX4_SIH if self.kind == "px4" else ARDUCOPTER_SITL

    @property
    def velocity_gain(self) -> float:
        """Default horizontal velocity-loop P gain (1/s): PX4 MPC_XY_VEL_P_ACC, ArduCopter PSC_VELXY_P."""
        return 1.8 if self.kind == "px4" else 2.0

    @property
    def unset_param(self) -> float:
        """What an unused COMMAND_LONG parameter is sent as. MAVLink lets a sender mark "use the
        default" with NaN and PX4 reads it so (MAV_CMD_NAV_TAKEOFF all NaN: defaults); ArduPilot
        computes with most parameters it does not use (e.g. ``is_zero(packet.param3)`` in its
        NAV_TAKEOFF handler) and its SITL traps floating-point exceptions, so a NaN there aborts it:
        ArduPilot gets 0."""
        return float("nan") if self.kind == "px4" else 0.0

    def command_params(self, params) -> list[float]:
        """The 7 COMMAND_LONG parameters from the given leading ones; the rest :attr:`unset_param`.
        A given NaN is replaced too for ArduPilot."""
        fill = self.unset_param
        p = [float(x) for x in params] + [fill] * (7 - len(params))
        if self.kind != "px4":
            p = [fill if x != x else x for x in p]
        return p[:7]

    @property
    def takeoff_alt_is_amsl(self) -> bool:
        """MAV_CMD_NAV_TAKEOFF param 7: PX4 takes AMSL, ArduCopter the altitude above home."""
        return self.kind == "px4"


@dataclass(frozen=True)
class VehicleResponse:
    """How a vehicle under an autopilot answers the bridge's setpoints (mission NED, per axis).

    * ``drag_per_s``: in acceleration-only offboard the vehicle realises v' = a_sp - d v (PX4 adds no
      velocity damping, the airframe's drag remains); the bridge adds d v to cancel it.
    * ``lead_s``: a position+velocity+acceleration (or velocity) setpoint is followed about this late;
      the bridge sends the reference this far ahead; ``accel_lead_s`` the same for acceleration
      setpoints (their response is faster: PX4 SIH 0.18 s); ``pva_lead_s`` the same for pva setpoints
      whose acceleration feed-forward carries the drag (a^ + d v^, used while ``drag_per_s`` > 0):
      the drag was most of PX4 SIH's 0.3 s lag, its best tracking shift is then 0.0 s.
    * ``track_kp_per_s2``, ``track_kv_per_s`` (accel mode) and ``track_kp_per_s`` (velocity mode): the
      bridge's own tracking gains around an agent's reference state, where the autopilot gets no
      position (PX4's own MPC_XY_P 0.95 and MPC_XY_VEL_P_ACC 1.8 as a guide); ``velocity_gain_per_s``
      the autopilot's own horizontal velocity-loop P gain (PX4 MPC_XY_VEL_P_ACC, ArduCopter PSC_VELXY_P).
    * ``tracking_error_m``: how far the vehicle stays from a reference it tracks (largest seen on
      SITL over 60 s); a margin for the certificates of the reference loop.
    """

    drag_per_s: float
    lead_s: float
    accel_lead_s: float | None = None     # the lead for acceleration setpoints (None: lead_s)
    pva_lead_s: float | None = None       # the lead of pva setpoints whose feed-forward cancels the drag (None: lead_s)
    track_kp_per_s2: float = 1.0
    track_kv_per_s: float = 1.8
    track_kp_per_s: float = 1.0
    velocity_gain_per_s: float = 1.8
    tracking_error_m: float = 1.5


#: PX4 main (v1.17+) SIH quadrotor, measured (lab, FINDINGS.md 6): linear drag SIH_KDV/SIH_MASS = 1/s;
#: P+V+A tracking of a 5 m circle best at a 0.28 s shift, acceleration response delay 0.18 s; hold
#: wander up to 1.3 m (estimate). Tracking gains chosen on 6 SIH instances flying sitl-px4 (reference
#: loop, 25 s; mean error over the last 10 s): accel kp/kv 1.0/1.8 -> 0.70 m, 1.5/2.5 -> 0.50 m,
#: 2.0/3.0 -> 0.40-0.50 m, 2.5/3.5 -> 0.40 m (lead 0.2 s; 0.3 s: 0.62 m); velocity kp 1.0 -> 0.69 m,
#: 1.5 -> 0.46 m, 2.0 -> 0.40 m (lead 0.3 s). PX4's own position hold on the same SITL: 0.50-0.57 m.
#: 2026-12-22, pva with the drag fed forward (a^ + d v^), adaptive lead, bench_sitl_accuracy: PX4's
#: tracking of the setpoints sent is best at a 0.00 s shift (0.50 s without the drag term).
PX4_SIH = VehicleResponse(drag_per_s=1.0, lead_s=0.3, accel_lead_s=0.2, pva_lead_s=0.0, track_kp_per_s2=2.0,
                          track_kv_per_s=3.0, track_kp_per_s=2.0, velocity_gain_per_s=1.8, tracking_error_m=1.5)
#: ArduCopter 4.5.7 SITL, measured: GUIDED integrates acceleration targets into its own position
#: controller (accel 0 does not stop it), so no drag to cancel; circle tracking lag 55 ms, error 0.14 m
ARDUCOPTER_SITL = VehicleResponse(drag_per_s=0.0, lead_s=0.05, velocity_gain_per_s=2.0, tracking_error_m=0.3)


def loop_to_certify(loop: str, rate_hz: float, response: VehicleResponse | None, r_min_m: float,
                    shard_of=None, share_latency_s: float = 0.0) -> dict:
    """The loop that flies, as ``run_check``'s keywords (``rate_hz``, ``delay_ticks``, ``latency_s``,
    ``margin_m``), for `tvgf check` and `tvgf fly`'s preflight alike.

    * ``measured`` (the paper's loop on measured states): one tick of computing delay plus the
      autopilot's response delay (PX4 SIH 0.2 s for acceleration setpoints), no margin.
    * ``reference`` (reference states integrated exactly at the rate, each vehicle tracking its own):
      no delay, and the predicted distances must clear r_min by twice the autopilot's tracking
      error plus 10 % of r_min (m).

    A sharded flight (issue 12): ``shard_of`` (M,) the shard of each follower, by follower index
    (e.g. ``[partition.owner[a] for a in mission.top.follower_names]``), ``share_latency_s`` the
    worst-case transport latency of shared states between shards (s). They are added as run_check's
    ``shard_of`` and ``share_latency_s``: the neighbour terms across shards then use z_j up to
    share_latency_s + one period old (docs/check.md). Without ``shard_of`` the dict is unchanged.
    """
    if loop == "reference":
        out = {"rate_hz": rate_hz, "delay_ticks": 0.0, "latency_s": 0.0,
               "margin_m": 2.0 * (response.tracking_error_m if response is not None else 0.0) + 0.1 * r_min_m}
    else:
        lead = 0.0 if response is None else (response.accel_lead_s if response.accel_lead_s is not None else response.lead_s)
        out = {"rate_hz": rate_hz, "delay_ticks": 1.0, "latency_s": float(lead)}
    if shard_of is not None:
        out |= {"shard_of": list(shard_of), "share_latency_s": float(share_latency_s)}
    return out


def autopilot_of(heartbeat_autopilot: int) -> Autopilot | None:
    """From HEARTBEAT.autopilot; None if the bridge cannot fly it."""
    if heartbeat_autopilot == mavlink.MAV_AUTOPILOT_PX4:
        return Autopilot("px4")
    if heartbeat_autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return Autopilot("ardupilot")
    return None
