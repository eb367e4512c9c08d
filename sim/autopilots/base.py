"""The base of every autopilot persona: what a simulated vehicle does the same whatever autopilot it
speaks as (after skybrush-server's ``autopilots/base.py``: one base class, one subclass an
autopilot, the differences as class data and small hooks).

Shared here: boot and reboot, health, the parameter protocol, HEARTBEAT and the telemetry
streams (rates per link, SET/GET_MESSAGE_INTERVAL, REQUEST_MESSAGE), COMMAND_LONG / COMMAND_INT
with their ACKs, TIMESYNC, the intake of SET_POSITION_TARGET_* (frames, ignore bits, validation),
arming and disarming, the braking point and RTL. Message dispatch is by table: ``MESSAGE_HANDLERS``
(message type -> method name) and ``COMMAND_HANDLERS`` (MAV_CMD -> method name), merged by each
subclass.

A persona owns no socket and no physics: its state lives in row ``i`` of the fleet's
:class:`sim.dynamics.FleetDynamics`, and it talks through the :class:`sim.link.VehicleLink` objects
in ``links``. The fleet calls :meth:`Persona.handle` for every incoming message addressed to it,
:meth:`Persona.update` at the commander rate and :meth:`Persona.emit` when a stream is due.

Frames and units: local NED metres relative to the vehicle's own home (= its local origin, on the
ground: D = 0 is the ground, D < 0 above it), m/s, m/s^2, rad; global positions WGS-84 degrees and
metres AMSL; times in seconds of the fleet's monotonic clock.
"""
from __future__ import annotations

import enum
import math
from typing import Callable, ClassVar, Dict, List, Optional, Sequence, Tuple

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.mavlink import framing
from sim.autopilots import messages, targets
from sim.autopilots.params import ParamDef, ParamStore, RangePolicy
from sim.autopilots.targets import Target, TargetRules
from sim.faults import FaultSpec
from sim.spec import AutopilotKind

__all__ = ["Persona", "RtlPhase"]

INT32_MAX = 2**31 - 1
DEG_E7 = targets.DEG_E7         # COMMAND_INT carries degrees * 1e7
FORCE_DISARM_MAGIC = 21196      # MAV_CMD_COMPONENT_ARM_DISARM param2 to force a disarm (MAVLink spec)
RTL_CLIMB_TOL_M = 0.5           # RTL climb complete this close to the return altitude
RTL_ARRIVE_TOL_M = 1.0          # horizontal distance to home at which RTL stops returning
MIN_DECEL_M_S2 = 0.1            # floor of the braking decelerations (a parameter of 0 would divide by 0)
MESSAGE_RATE_MAX_HZ = 200.0     # SET_MESSAGE_INTERVAL faster than this is capped
LPN_ID = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
HEARTBEAT_ID = mavlink.MAVLINK_MSG_ID_HEARTBEAT

AMSL_FRAMES, RELATIVE_ALT_FRAMES = targets.AMSL_FRAMES, targets.RELATIVE_ALT_FRAMES


class RtlPhase(enum.Enum):
    """Where a return to launch is: climb to the return altitude, return, loiter above home, land."""

    NONE = "none"
    CLIMB = "climb"
    RETURN = "return"
    LOITER = "loiter"
    LAND = "land"


class Persona:
    """One simulated vehicle speaking as one autopilot (subclasses: :mod:`sim.autopilots.px4`,
    :mod:`sim.autopilots.arducopter`).

    Parameters
    ----------
    fleet : the owning fleet (gives ``dyn``, ``now()`` monotonic s, ``elapsed()`` s since start,
        ``geodetic(i)`` -> (lat_deg, lon_deg, alt_m AMSL) of row i, ``ned_of(i, lat, lon, alt)``,
        ``attitude(i)``, ``reboot_duration_s``, ``noise_m``, ``rng``, ``start_streams``,
        ``stop_streams``, ``reschedule``, ``refused(vehicle, kind, text)``).
    index : row in fleet.dyn
    sysid : MAVLink system id (component id is always MAV_COMP_ID_AUTOPILOT1)
    name : human name
    home : (lat_deg, lon_deg, alt_m AMSL) of the start point on the ground
    faults : injected faults of this vehicle
    boot_delay_s, arm_delay_s : silence after power-on; arming refused this long after boot
    position_rate_hz : default LOCAL_POSITION_NED rate on the API link
    params : parameter overrides at boot (this persona's names)
    """

    # ------------------------------------------------------------------ persona data
    KIND: ClassVar[AutopilotKind]
    MAV_AUTOPILOT: ClassVar[int]                 # HEARTBEAT.autopilot
    CAPABILITIES: ClassVar[int]                  # AUTOPILOT_VERSION.capabilities
    FLIGHT_SW_VERSION: ClassVar[int]             # AUTOPILOT_VERSION.flight_sw_version
    SYSID_PARAM: ClassVar[str]                   # the parameter holding the system id
    PARAM_DEFS: ClassVar[Tuple[ParamDef, ...]]
    PARAM_BYTEWISE: ClassVar[bool]               # integer parameters bytewise (PX4) or float-cast (ArduPilot)
    PARAM_POLICY: ClassVar[RangePolicy]          # what an out-of-range PARAM_SET does
    PARAM_ANSWER_NON_FINITE: ClassVar[bool]      # answer a non-finite PARAM_SET with PARAM_VALUE (else drop it)
    SET_MODE_ACK_COMMAND: ClassVar[int]          # COMMAND_ACK.command answering a SET_MODE message
    #: MAV_CMD -> 1-based params the autopilot computes with: a non-finite one is refused (DENIED)
    COMMAND_PARAMS_READ: ClassVar[Dict[int, Tuple[int, ...]]] = {}
    #: a refused disarm (in the air, not forced): (MAV_RESULT, STATUSTEXT or None)
    DISARM_REFUSED: ClassVar[Tuple[int, Optional[str]]]
    #: how SET_POSITION_TARGET_* are read (type mask, frames)
    TARGET_RULES: ClassVar[TargetRules]
    #: the rules the persona reads its targets with (None: TARGET_RULES)
    TARGET_READ_RULES: ClassVar[Optional[TargetRules]] = None
    #: streams whose rate SET_MESSAGE_INTERVAL cannot change (answered MAV_RESULT_FAILED)
    FIXED_RATE_STREAMS: ClassVar[Tuple[int, ...]] = ()
    #: MAV_CMD -> how many COMMAND_ACKs one command gets (default 1)
    ACK_COPIES: ClassVar[Dict[int, int]] = {}

    MESSAGE_HANDLERS: ClassVar[Dict[str, str]] = {
        "COMMAND_LONG": "_on_command_long",
        "COMMAND_INT": "_on_command_int",
        "SET_MODE": "_on_set_mode",
        "PARAM_REQUEST_LIST": "_on_param_request_list",
        "PARAM_REQUEST_READ": "_on_param_request_read",
        "PARAM_SET": "_on_param_set",
        "SET_POSITION_TARGET_LOCAL_NED": "_on_set_position_target_local_ned",
        "SET_POSITION_TARGET_GLOBAL_INT": "_on_set_position_target_global_int",
        "TIMESYNC": "_on_timesync",
    }
    COMMAND_HANDLERS: ClassVar[Dict[int, str]] = {
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM: "_cmd_arm_disarm",
        mavlink.MAV_CMD_NAV_TAKEOFF: "_cmd_takeoff",
        mavlink.MAV_CMD_NAV_LAND: "_cmd_land",
        mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: "_cmd_rtl",
        mavlink.MAV_CMD_DO_SET_MODE: "_cmd_set_mode",
        mavlink.MAV_CMD_REQUEST_MESSAGE: "_cmd_request_message",
        mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: "_cmd_autopilot_capabilities",
        mavlink.MAV_CMD_GET_HOME_POSITION: "_cmd_get_home_position",
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: "_cmd_set_message_interval",
        mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: "_cmd_get_message_interval",
        mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: "_cmd_reboot",
    }
    compid = mavlink.MAV_COMP_ID_AUTOPILOT1
    ARM_DELAY_S = 3.0                  # s, arming refused this long after boot unless the fleet says

    def __init__(self, fleet, index: int, sysid: int, name: str, home: Tuple[float, float, float],
                 faults: FaultSpec, boot_delay_s: float, arm_delay_s: Optional[float], position_rate_hz: float,
                 params: Optional[Dict[str, float]] = None):
        self.fleet = fleet
        self.dyn = fleet.dyn
        self.i = index
        self.sysid = sysid
        self.name = name
        self.home = tuple(float(x) for x in home)
        self.faults = faults
        self.boot_delay_s = boot_delay_s
        self.arm_delay_s = self.ARM_DELAY_S if arm_delay_s is None else arm_delay_s
        self.position_rate_hz = position_rate_hz
        self.param_overrides = dict(params or {})
        self.links: List = []                            # VehicleLink, set by the fleet
        self.in_gates: List = []                         # FaultGate of incoming traffic per link, set by the fleet
        self.stream_hz: List[Dict[int, float]] = []      # per link: message id -> rate
        self.reboot_times = sorted(faults.reboot_at)
        self._handlers: Dict[str, Callable] = {t: getattr(self, m) for t, m in self.MESSAGE_HANDLERS.items()}
        self._commands: Dict[int, Callable] = {c: getattr(self, m) for c, m in self.COMMAND_HANDLERS.items()}
        self.boot(fleet.now())

    @classmethod
    def new_params(cls, overrides: Optional[Dict[str, float]] = None) -> ParamStore:
        """This persona's parameter store (defaults, then ``overrides``)."""
        return ParamStore(cls.PARAM_DEFS, overrides, bytewise=cls.PARAM_BYTEWISE, policy=cls.PARAM_POLICY)

    # ================================================================ lifecycle
    def boot(self, now: float) -> None:
        """(Re)start: disarmed, landed where it is, the boot mode, default parameters."""
        self.boot_time = now
        self.params = self.new_params(self.param_overrides)
        self.params.set(self.SYSID_PARAM, self.sysid)
        self._apply_limits()
        pos = self.dyn.pos[self.i].copy()
        pos[2] = 0.0
        self.dyn.reset_vehicle(self.i, pos, float(self.dyn.yaw[self.i]))
        self.mode = self.BOOT_MODE
        self.armed = False
        self.arm_time = -1.0
        self.failsafe = False
        self.takeoff_target: Optional[np.ndarray] = None
        self.rtl_phase = RtlPhase.NONE
        self.rtl_return_d = 0.0                  # m NED, the RTL return altitude
        self.rtl_loiter_until = math.inf
        self.last_sp_time = -math.inf            # s, last accepted position target
        self.warned: set = set()
        self.rebooting_until = -1.0
        self.booted = False                      # True from the first heartbeat on
        self.streaming = False                   # telemetry streams running (with the heartbeat here)
        self._hold_here()

    def _apply_limits(self) -> None:
        """Copy the parameters that shape the dynamics into the fleet's arrays."""
        self.dyn.limits.set_values(self.i, **self._limits())

    @property
    def alive(self) -> bool:
        """False while booting (silent) or rebooting."""
        return self.booted

    def t_boot_ms(self) -> int:
        return int((self.fleet.now() - self.boot_time) * 1000.0) & 0xFFFFFFFF

    def healthy(self, now: float) -> bool:
        """Preflight checks passed (arm_delay_s after boot)."""
        return now - self.boot_time >= self.arm_delay_s

    def armable(self) -> bool:
        """SYS_STATUS reports MAV_SYS_STATUS_PREARM_CHECK healthy."""
        return self.healthy(self.fleet.now()) and not self.faults.refuse_arm

    def _lifecycle(self, now: float) -> bool:
        """Boot delay, reboot silence and injected reboots; True when the commander may run."""
        if not self.booted:
            if self.rebooting_until >= 0.0 and now < self.rebooting_until:
                return False
            if now - self.boot_time >= self.boot_delay_s:
                self.booted = self.streaming = True
                self.rebooting_until = -1.0
                self.fleet.start_streams(self, now)
            return False
        if self.reboot_times and self.fleet.elapsed() >= self.reboot_times[0]:
            self.reboot_times.pop(0)
            self.start_reboot(now)
            return False
        return True

    def update(self, now: float) -> None:
        """Commander step (called at the fleet's commander rate)."""
        if self._lifecycle(now):
            self._commander_step(now)

    def start_reboot(self, now: float) -> None:
        """Go silent for fleet.reboot_duration_s, then boot again on the ground."""
        self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Rebooting")
        for link in self.links:
            link.endpoint.flush()
        self.boot(now)
        self.boot_delay_s = 0.0
        for k, link in enumerate(self.links):  # message intervals back to defaults, as after a real reboot
            self.stream_hz[k] = self.stream_rates(link.name == "gcs")
        self.rebooting_until = now + self.fleet.reboot_duration_s
        self.boot_time = self.rebooting_until
        self.fleet.stop_streams(self)

    def stream_rates(self, gcs: bool) -> Dict[int, float]:
        """This persona's default stream rates (message id -> Hz, 0 = off) on the API link or
        (``gcs``) the GCS link."""
        return messages.default_stream_rates(self.position_rate_hz, gcs)

    # ================================================================== output
    def send(self, msg) -> None:
        if not self.streaming:
            return
        for link in self.links:
            link.send(msg)

    def statustext(self, severity: int, text: str) -> None:
        self.send(messages.statustext(severity, text))

    def event_text(self, severity: int, text: str) -> None:
        """A STATUSTEXT of the autopilot's event reporting (arming checks, mode and flight events);
        PX4 marks these (:meth:`sim.autopilots.px4.Px4Persona.event_text`)."""
        self.statustext(severity, text)

    def ack(self, command: int, result: int, msg) -> None:
        self.send(messages.command_ack(command, result, msg.get_srcSystem(), msg.get_srcComponent()))

    def _warn_once(self, key, text: str, severity: int = mavlink.MAV_SEVERITY_WARNING) -> None:
        if key not in self.warned:
            self.warned.add(key)
            self.statustext(severity, text)

    def _refused(self, what: str, text: str, severity: int = mavlink.MAV_SEVERITY_WARNING,
                 once: bool = False, detail: str = "") -> None:
        """An input refused because of its values: counted by the fleet, logged on stderr once per
        kind and vehicle (``text`` and ``detail``), and told to the GCS by STATUSTEXT (``text``, at
        most 50 characters: every time, or once per kind with ``once``, for streams)."""
        self.fleet.refused(self, what, f"{text} ({detail})" if detail else text)
        if once:
            self._warn_once(("refused", what), text, severity)
        else:
            self.statustext(severity, text)

    # ================================================================ telemetry
    def emit_to_all(self, msgid: int) -> None:
        for k in range(len(self.links)):
            self.emit(k, msgid)

    def emit(self, k: int, msgid: int) -> None:
        """Send stream (or one-shot message) ``msgid`` once on link ``k``."""
        if not self.streaming:
            return
        link = self.links[k]
        if msgid == LPN_ID and link.fast:       # hot path: packed without a pymavlink object
            p, v = self.reported_local()
            link.send_bytes(framing.pack_local_position(link.mav, self.t_boot_ms(), p[0], p[1], p[2],
                                                        v[0], v[1], v[2]))
            return
        build = messages.STREAMS.get(msgid) or messages.ONESHOT.get(msgid)
        if build is not None:
            link.send(build(self))

    def reported_local(self):
        """Reported (pos (3,) m, vel (3,) m/s) NED: the estimate (the velocity with the estimator's
        error, :attr:`sim.dynamics.FleetDynamics.vel_est`), positions with the fleet's white noise."""
        p = self.dyn.pos[self.i]
        v = self.dyn.vel_est[self.i]
        if self.fleet.noise_m > 0.0:
            p = p + self.fleet.rng.normal(0.0, self.fleet.noise_m, 3)
        return p, v

    # ===================================================================== input
    def handle(self, msg, link) -> None:
        """Process one incoming message (already routed to this vehicle)."""
        if not self.booted:
            return
        link.heard.add((msg.get_srcSystem(), msg.get_srcComponent()))
        h = self._handlers.get(msg.get_type())
        if h is not None:
            h(msg, link)

    def _targets_me(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.sysid) and tc in (0, self.compid)

    # ----------------------------------------------------------------- commands
    def _on_command_long(self, msg, link) -> None:
        if not self._targets_me(msg):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(msg.command, p, msg)

    def _on_command_int(self, msg, link) -> None:
        if not self._targets_me(msg):
            return
        # COMMAND_INT carries lat/lon as degE7 in x/y; 0 or INT32_MAX = unset (NaN)
        glob = msg.frame in AMSL_FRAMES + RELATIVE_ALT_FRAMES
        unset = (0, INT32_MAX)
        if glob and msg.x in unset and msg.y in unset:
            x = y = math.nan
        elif glob:
            x, y = msg.x / DEG_E7, msg.y / DEG_E7
        else:
            x, y = float(msg.x), float(msg.y)
        z = msg.z
        if msg.frame in RELATIVE_ALT_FRAMES:
            z = z + self.home[2]
        p = (msg.param1, msg.param2, msg.param3, msg.param4, x, y, z)
        self._command(msg.command, p, msg)

    def _command(self, cmd: int, p: Sequence[float], msg) -> None:
        """Run one command: p = params 1-7 (COMMAND_INT: x, y as degrees, z m AMSL); ACK, then
        what the handler asked to do after the ACK."""
        handler = self._commands.get(cmd)
        if handler is None:
            self.ack(cmd, mavlink.MAV_RESULT_UNSUPPORTED, msg)
            return
        bad = [n for n in self.COMMAND_PARAMS_READ.get(cmd, ()) if not math.isfinite(p[n - 1])]
        if bad:
            name = mavlink.enums["MAV_CMD"][cmd].name if cmd in mavlink.enums["MAV_CMD"] else str(cmd)
            params = ", ".join(f"param{n}={p[n - 1]}" for n in bad)
            self._refused("command param", f"{name.removeprefix('MAV_CMD_')}: {params} refused",
                          mavlink.MAV_SEVERITY_CRITICAL, detail=f"{name}: {self.KIND} computes with it")
            self.ack(cmd, mavlink.MAV_RESULT_DENIED, msg)
            return
        try:
            result, after = handler(p, self.fleet.now())
        except (ValueError, ArithmeticError):   # a valid command whose execution failed
            result, after = mavlink.MAV_RESULT_FAILED, None
        for res in self._ack_results(cmd, result):
            self.ack(cmd, res, msg)
        if after is not None:
            after()

    def _ack_results(self, cmd: int, result: int) -> list:
        """The results of the COMMAND_ACKs one command gets, in order (:data:`ACK_COPIES` copies)."""
        return [result] * self.ACK_COPIES.get(cmd, 1)

    def _cmd_arm_disarm(self, p, now):
        if p[0] == 1.0:
            return self._try_arm(now), None
        if p[0] == 0.0:
            if not self.armed:
                return mavlink.MAV_RESULT_ACCEPTED, None
            force = math.isfinite(p[1]) and int(round(p[1])) == FORCE_DISARM_MAGIC
            if self._landed() or force:
                self._disarm("commanded")
                return mavlink.MAV_RESULT_ACCEPTED, None
            result, text = self.DISARM_REFUSED
            if text:
                self.statustext(mavlink.MAV_SEVERITY_CRITICAL, text)
            return result, None
        return mavlink.MAV_RESULT_DENIED, None

    def _try_arm(self, now: float) -> int:
        if self.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        refusal = self._arm_refusal(now)
        if refusal is not None:
            result, text = refusal
            self.event_text(mavlink.MAV_SEVERITY_CRITICAL, text)
            return result
        self.armed = True
        self.dyn.armed[self.i] = True
        self.arm_time = now
        self.failsafe = False
        self._on_armed(now)
        self._apply_mode_setpoint(now)
        return mavlink.MAV_RESULT_ACCEPTED

    def _disarm(self, why: str) -> None:
        self.armed = False
        self.dyn.armed[self.i] = False
        self.arm_time = -1.0
        self.event_text(mavlink.MAV_SEVERITY_INFO, f"Disarmed ({why})")
        self._on_disarmed()
        self._hold_here()
        self._apply_mode_setpoint(self.fleet.now())

    def _cmd_land(self, p, now):
        return self._request_mode(self.LAND_MODE, now), None

    def _cmd_rtl(self, p, now):
        return self._request_mode(self.RTL_MODE, now), None

    def _cmd_set_mode(self, p, now):
        base = int(p[0]) if math.isfinite(p[0]) else 0
        if not base & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mavlink.MAV_RESULT_DENIED, None
        return self._request_mode(self._mode_of_command(p), now), None

    def _on_set_mode(self, msg, link) -> None:
        if msg.target_system not in (0, self.sysid):
            return
        result = mavlink.MAV_RESULT_DENIED
        if msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = self._request_mode(self._mode_of_custom_mode(msg.custom_mode), self.fleet.now())
        self.ack(self.SET_MODE_ACK_COMMAND, result, msg)

    def _cmd_request_message(self, p, now):
        msgid = int(p[0]) if math.isfinite(p[0]) else -1
        if msgid in messages.STREAMS or msgid in messages.ONESHOT:
            return mavlink.MAV_RESULT_ACCEPTED, (lambda: self.emit_to_all(msgid))
        return mavlink.MAV_RESULT_UNSUPPORTED, None

    def _cmd_autopilot_capabilities(self, p, now):
        return mavlink.MAV_RESULT_ACCEPTED, (lambda: self.emit_to_all(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION))

    def _cmd_get_home_position(self, p, now):
        return mavlink.MAV_RESULT_ACCEPTED, (lambda: self.emit_to_all(mavlink.MAVLINK_MSG_ID_HOME_POSITION))

    def _cmd_set_message_interval(self, p, now):
        msgid = int(p[0]) if math.isfinite(p[0]) else -1
        if msgid not in messages.STREAMS:
            return mavlink.MAV_RESULT_UNSUPPORTED, None
        if msgid in self.FIXED_RATE_STREAMS:
            return mavlink.MAV_RESULT_FAILED, None
        interval_us = p[1]
        for k, link in enumerate(self.links):
            if interval_us == 0 or not math.isfinite(interval_us):    # 0: the default rate
                hz = self.stream_rates(link.name == "gcs").get(msgid, 0.0)
            elif interval_us < 0:                                     # -1: off
                hz = 0.0
            else:
                hz = min(1e6 / interval_us, MESSAGE_RATE_MAX_HZ)
            self.stream_hz[k][msgid] = hz
            self.fleet.reschedule(self, k, msgid)
        return mavlink.MAV_RESULT_ACCEPTED, None

    def _cmd_get_message_interval(self, p, now):
        msgid = int(p[0]) if math.isfinite(p[0]) else -1

        def reply():
            hz = self.stream_hz[0].get(msgid, 0.0) if self.stream_hz else 0.0
            self.send(messages.message_interval(msgid, int(1e6 / hz) if hz > 0 else -1))
        return mavlink.MAV_RESULT_ACCEPTED, reply

    def _cmd_reboot(self, p, now):
        if p[0] != 1.0:
            return mavlink.MAV_RESULT_UNSUPPORTED, None
        if self.armed:
            return mavlink.MAV_RESULT_DENIED, None
        return mavlink.MAV_RESULT_ACCEPTED, (lambda: self.start_reboot(self.fleet.now()))

    # --------------------------------------------------------------- parameters
    def _on_param_request_list(self, msg, link) -> None:
        if self._targets_me(msg):
            for k in range(len(self.params)):
                self._send_param(k)

    def _on_param_request_read(self, msg, link) -> None:
        if not self._targets_me(msg):
            return
        idx = msg.param_index if msg.param_index >= 0 else self.params.index(msg.param_id)
        if idx is not None and 0 <= idx < len(self.params):
            self._send_param(idx)

    def _on_param_set(self, msg, link) -> None:
        if not self._targets_me(msg):
            return
        idx, why = self.params.set_from_wire(msg.param_id, msg.param_value, msg.param_type)
        if idx is None:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Param set rejected: {str(msg.param_id)[:16]}")
            return
        if why is not None:
            name = self.params.defs[idx].name
            if not math.isfinite(msg.param_value) and not self.PARAM_ANSWER_NON_FINITE:
                self._refused("param", f"{name} set to {msg.param_value}: ignored")
                return
            self._refused("param", f"{name} refused: {why}", detail=f"PARAM_SET {name} = {msg.param_value!r}")
        else:
            self._apply_limits()
        self._send_param(idx)

    def _send_param(self, k: int) -> None:
        name, value, ptype = self.params.wire(k)
        self.send(messages.param_value(name, value, ptype, len(self.params), k))

    def _on_timesync(self, msg, link) -> None:
        """A request (tc1 == 0) is answered with tc1 = ns since boot and ts1 echoed, as PX4's
        Timesync and ArduPilot's handle_timesync do."""
        if msg.tc1 == 0:
            now_ns = int((self.fleet.now() - self.boot_time) * 1e9)
            self.send(messages.timesync(now_ns, msg.ts1, msg.get_srcSystem(), msg.get_srcComponent()))

    # ---------------------------------------------------------------- targets
    def _on_set_position_target_local_ned(self, msg, link) -> None:
        if not self._targets_me(msg) or not self._takes_targets():
            return
        target, problem = targets.local_target(msg, (self.TARGET_READ_RULES or self.TARGET_RULES), self._pose)
        if problem is None:
            self._accept_target(target, self.fleet.now(), False)
        else:
            self._refuse_target(problem, self.fleet.now())

    def _on_set_position_target_global_int(self, msg, link) -> None:
        if not self._targets_me(msg) or not self._takes_targets():
            return
        target, problem = targets.global_target(msg, (self.TARGET_READ_RULES or self.TARGET_RULES), self.home[2],
                                                lambda lat, lon, alt: self.fleet.ned_of(self.i, lat, lon, alt))
        if problem is None:
            self._accept_target(target, self.fleet.now(), True)
        else:
            self._refuse_target(problem, self.fleet.now())

    def _pose(self) -> Tuple[np.ndarray, float]:
        """(position (3,) m NED, yaw rad) now."""
        return self.dyn.pos[self.i], float(self.dyn.yaw[self.i])

    # ================================================================ commander helpers
    def _hold_here(self) -> None:
        """Hold at the braking point: where the vehicle stops from its current velocity v
        decelerating at the persona's rates (:meth:`_braking_decelerations`, m/s^2; horizontally
        along v_h): p + v |v| / (2 a), never below the ground."""
        p = self.dyn.pos[self.i]
        v = self.dyn.vel[self.i] if self.armed else np.zeros(3)
        a_h, a_down, a_up = self._braking_decelerations()
        a_h = max(a_h, MIN_DECEL_M_S2)
        a_z = max(a_up if v[2] > 0 else a_down, MIN_DECEL_M_S2)   # stopping a descent is an upward acceleration
        vh = math.hypot(v[0], v[1])
        self.hold_target = np.array([p[0] + v[0] * vh / (2.0 * a_h), p[1] + v[1] * vh / (2.0 * a_h),
                                     min(p[2] + v[2] * abs(v[2]) / (2.0 * a_z), 0.0)])

    def _start_rtl(self) -> None:
        """RTL: climb to the return altitude (or stay higher), return, loiter, land at home."""
        self.rtl_phase = RtlPhase.CLIMB
        self.rtl_loiter_until = math.inf
        self._hold_here()
        self.rtl_return_d = -max(self._rtl_return_alt_m(), -float(self.dyn.pos[self.i, 2]))

    def _rtl_progress(self, now: float) -> None:
        """Advance the RTL phase (climb -> return -> loiter -> land)."""
        cur = self.dyn.pos[self.i]
        phase = self.rtl_phase
        if phase == RtlPhase.CLIMB and abs(cur[2] - self.rtl_return_d) < RTL_CLIMB_TOL_M:
            self.rtl_phase = RtlPhase.RETURN
        elif phase == RtlPhase.RETURN and math.hypot(cur[0], cur[1]) < RTL_ARRIVE_TOL_M:
            loiter_s = self._rtl_loiter_s()
            self.rtl_phase = RtlPhase.LOITER if loiter_s > 0 else RtlPhase.LAND
            self.rtl_loiter_until = now + loiter_s
        elif phase == RtlPhase.LOITER and now >= self.rtl_loiter_until:
            self.rtl_phase = RtlPhase.LAND

    def _rtl_setpoint(self) -> None:
        d, i = self.dyn, self.i
        cur = d.pos[i]
        phase = self.rtl_phase
        if phase == RtlPhase.CLIMB:
            d.set_setpoint(i, pos=(self.hold_target[0], self.hold_target[1], self.rtl_return_d))
        elif phase == RtlPhase.RETURN:
            dist = math.hypot(cur[0], cur[1])
            if dist > 1e-6:
                speed = min(self._rtl_speed_m_s(), self._position_gain_xy() * dist)
                vel = (-cur[0] / dist * speed, -cur[1] / dist * speed, math.nan)
            else:
                vel = (0.0, 0.0, math.nan)
            d.set_setpoint(i, pos=(math.nan, math.nan, self.rtl_return_d), vel=vel)
        elif phase == RtlPhase.LOITER:
            d.set_setpoint(i, pos=(0.0, 0.0, self.rtl_return_d))
        else:  # land at home
            d.set_setpoint(i, pos=(0.0, 0.0, math.nan), vel=(0.0, 0.0, self._descent_rate_m_s()))

    def _climb_to(self, target) -> None:
        """Take-off setpoint: straight up to ``target`` (3,) NED m at the persona's climb rate."""
        d, i = self.dyn, self.i
        climb = self._takeoff_speed_m_s()
        vz = max(-climb, min(climb, self._position_gain_z() * (target[2] - d.pos[i, 2])))
        d.set_setpoint(i, pos=(target[0], target[1], math.nan), vel=(0.0, 0.0, vz))

    # ================================================================ hooks (each persona)
    BOOT_MODE: ClassVar[object]
    LAND_MODE: ClassVar[object]
    RTL_MODE: ClassVar[object]

    def _limits(self) -> Dict[str, float]:
        """Dynamics limits from the parameters (:meth:`sim.dynamics.Limits.set_values` fields)."""
        raise NotImplementedError

    def _commander_step(self, now: float) -> None:
        raise NotImplementedError

    def _arm_refusal(self, now: float) -> Optional[Tuple[int, str]]:
        """(MAV_RESULT, STATUSTEXT) when arming is refused now, else None."""
        raise NotImplementedError

    def _on_armed(self, now: float) -> None:
        """Persona state at arming."""

    def _on_disarmed(self) -> None:
        """Persona state at disarming (before the hold point is reset)."""

    def _landed(self) -> bool:
        """On the ground as far as a commanded disarm is concerned."""
        raise NotImplementedError

    def _request_mode(self, mode, now: float) -> int:
        """A mode change request (DO_SET_MODE, SET_MODE, NAV_LAND, NAV_RETURN_TO_LAUNCH): MAV_RESULT."""
        raise NotImplementedError

    def _mode_of_command(self, p):
        """The mode MAV_CMD_DO_SET_MODE params ``p`` ask for."""
        raise NotImplementedError

    def _mode_of_custom_mode(self, custom_mode: int):
        """The mode a SET_MODE message's custom_mode asks for."""
        raise NotImplementedError

    def _apply_mode_setpoint(self, now: float) -> None:
        """Write this mode's setpoint into the dynamics row."""
        raise NotImplementedError

    def _takes_targets(self) -> bool:
        """Whether SET_POSITION_TARGET_* are read in the current mode at all."""
        return True

    def _accept_target(self, target: Target, now: float, global_frame: bool) -> None:
        raise NotImplementedError

    def _refuse_target(self, problem, now: float) -> None:
        raise NotImplementedError

    def _braking_decelerations(self) -> Tuple[float, float, float]:
        """(horizontal, stopping a climb, stopping a descent) decelerations in m/s^2."""
        raise NotImplementedError

    def _rtl_return_alt_m(self) -> float:
        raise NotImplementedError

    def _rtl_speed_m_s(self) -> float:
        raise NotImplementedError

    def _rtl_loiter_s(self) -> float:
        return 0.0

    def _descent_rate_m_s(self) -> float:
        raise NotImplementedError

    def _takeoff_speed_m_s(self) -> float:
        raise NotImplementedError

    def _position_gain_xy(self) -> float:
        raise NotImplementedError

    def _position_gain_z(self) -> float:
        raise NotImplementedError

    def heartbeat_state(self) -> Tuple[int, int, int]:
        """(base_mode, custom_mode, system_status) of HEARTBEAT."""
        raise NotImplementedError

    def landed_state(self) -> int:
        """EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE_*)."""
        raise NotImplementedError

    def battery_cells(self) -> int:
        raise NotImplementedError
