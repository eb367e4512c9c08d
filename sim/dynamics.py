"""Vectorised point-mass multicopter dynamics for a whole fleet.

Every array has one row per vehicle (``n`` vehicles).  Frames and units:

* positions ``pos`` (n, 3): metres, local NED (North, East, Down) relative to
  each vehicle's OWN local origin (its home, on the ground: D = 0 is ground,
  D < 0 is above ground);
* velocities ``vel`` (n, 3): m/s NED;  accelerations ``acc`` (n, 3): m/s^2 NED,
  the *net* acceleration of the point mass (thrust minus gravity already
  summed: hovering is acc = 0);
* yaw (n,): rad, clockwise from North;  yaw rate (n,): rad/s.

Setpoints (``sp_pos``, ``sp_vel``, ``sp_acc`` (n, 3), ``sp_yaw``,
``sp_yawrate`` (n,)) use NaN for "not controlled", per axis, like PX4's
trajectory_setpoint.

Two models, chosen once for the fleet:

``px4``
    A PX4-like cascade (mc_pos_control PositionControl):
    ``v_cmd = K_p (p_sp - p) + v_ff`` (P, per axis gains MPC_XY_P / MPC_Z_P),
    velocity limits (horizontal norm <= MPC_XY_VEL_MAX, climb <=
    MPC_Z_VEL_MAX_UP, descent <= MPC_Z_VEL_MAX_DN), then a velocity PI
    ``a_cmd = K_v (v_cmd - v) + K_i int(v_cmd - v) dt + a_ff``
    (MPC_*_VEL_P_ACC / _I_ACC), vertical acceleration clamped to
    [-MPC_ACC_UP_MAX, MPC_ACC_DOWN_MAX], horizontal acceleration limited by the
    tilt MPC_TILTMAX_AIR: ``|a_h| <= (g - a_d) tan(tilt_max)``.  The achieved
    acceleration follows ``a_cmd`` with a first-order lag ``PX4_ACC_TAU``.
    If an axis has only an acceleration setpoint, ``a_cmd = a_sp``.

``ideal``
    The double integrator  p' = v, v' = a  followed exactly:
    an acceleration-only setpoint is applied instantly and unlimited
    (p += v dt + a dt^2/2, v += a dt, exact for piecewise-constant a);
    a velocity-only setpoint is tracked by the first-order law
    ``v' = (v_sp - v) / IDEAL_VEL_TAU`` integrated exactly (exponential);
    position (+ feed-forward) setpoints use
    ``a = a_ff + (v_ff + K_p (p_sp - p) - v) / IDEAL_VEL_TAU`` held constant
    over one step.  No velocity/acceleration/tilt limits, no lag.

Both models have ground contact (D is clamped to 0, vehicles on the ground do
not slide), disarmed vehicles get no thrust (they fall at g if in the air),
and an optional wind disturbance ``a_wind = WIND_DRAG (w - v)``.

Per-vehicle airframe and estimator (``px4`` model only; fields of :class:`Limits`, off by default,
turned on by the PX4 persona for its own vehicles from its parameters, see
:func:`sim.autopilots.px4_params.limits`):

* ``drag`` (1/s): linear airframe drag ``a -= drag (v - w)`` in NED, in the air (PX4 SIH's
  SIH_KDV / SIH_MASS: 1 N/(m/s) on 1 kg). It replaces WIND_DRAG for that vehicle.
* ``acc_tau`` / ``acc_tau2`` (s): the achieved acceleration follows the command through two
  first-order lags in series (PX4: the attitude loop, 1 / MC_PITCH_P, then SIH's motor time constant
  SIH_T_TAU); ``acc_tau2`` = 0 is one lag (``acc_tau`` = PX4_ACC_TAU for everybody else).
* ``wander_xy`` / ``wander_z`` (m/s), ``wander_tau`` (s): the estimator's velocity error (EKF2
  on SIH's simulated sensors): a first-order Gauss-Markov process b per axis (standard deviation
  wander_*, correlation time wander_tau), seeded per vehicle (:meth:`FleetDynamics.seed_vehicle`).
  In the air the estimate is ``vel_est = vel + b`` (the position estimate is the true position);
  the velocity loop damps with it and it is what the vehicle reports (LOCAL_POSITION_NED vx..vz),
  so a position hold sits ~|b| / MPC_XY_P off its target, as real PX4 SIH does. The horizontal std
  is ``wander_xy + wander_xy0 exp(-t_air / wander_settle)`` (larger just after lift-off, settling
  in flight; t_air = s since the last lift-off).
* ``tilt_bias`` / ``tilt_err`` (m/s^2), ``tilt_tau`` (s): the thrust direction's error (the
  attitude estimate's tilt error times g), a constant vector of magnitude tilt_bias (direction drawn
  per vehicle at seeding) plus a Gauss-Markov wander, added to the achieved horizontal
  acceleration in the air. The velocity PI's integrator (MPC_XY_VEL_I_ACC) takes it out of position
  and velocity control; an acceleration-only setpoint has no integrator behind it, so it drifts.
* ``int_sep`` (m/s): the velocity integrator integrates only errors below it (INT_SEPARATION; PX4's
  PositionControl has no separation: inf).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

GRAVITY = 9.80665  # m/s^2
PX4_ACC_TAU = 0.08  # s, first-order lag of achieved vs commanded acceleration (px4 model)
IDEAL_VEL_TAU = 0.1  # s, velocity tracking time constant of the ideal model
WIND_DRAG = 0.15  # 1/s, linear drag coefficient of air-relative velocity (a = k (w - v))
INT_LIMIT = 3.0  # m/s^2, clamp on the velocity integrator's contribution (anti-windup)
INT_SEPARATION = 0.5  # m/s, the velocity integrator only integrates errors smaller than this
GROUND_EPS = 1e-3  # m, "on ground" tolerance



class DynamicsModel(str, enum.Enum):
    """The dynamics model of the whole fleet (``--model``; see the module docstring)."""

    PX4 = "px4"
    IDEAL = "ideal"

    def __str__(self) -> str:
        return self.value

    def __format__(self, spec: str) -> str:
        return format(self.value, spec)


MODELS = tuple(m.value for m in DynamicsModel)


def wrap_pi(angle):
    """Wrap angle(s) in rad to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


@dataclass
class Limits:
    """Per-vehicle limits and gains (arrays of shape (n,)), PX4 param names."""

    xy_vel_max: np.ndarray  # MPC_XY_VEL_MAX, m/s
    z_vel_up: np.ndarray  # MPC_Z_VEL_MAX_UP, m/s
    z_vel_dn: np.ndarray  # MPC_Z_VEL_MAX_DN, m/s
    acc_up: np.ndarray  # MPC_ACC_UP_MAX, m/s^2
    acc_dn: np.ndarray  # MPC_ACC_DOWN_MAX, m/s^2
    tilt_max: np.ndarray  # MPC_TILTMAX_AIR, rad
    xy_p: np.ndarray  # MPC_XY_P, 1/s
    z_p: np.ndarray  # MPC_Z_P, 1/s
    xy_vel_p: np.ndarray  # MPC_XY_VEL_P_ACC, 1/s
    xy_vel_i: np.ndarray  # MPC_XY_VEL_I_ACC, 1/s^2
    z_vel_p: np.ndarray  # MPC_Z_VEL_P_ACC, 1/s
    z_vel_i: np.ndarray  # MPC_Z_VEL_I_ACC, 1/s^2
    yaw_p: np.ndarray  # MC_YAW_P, 1/s
    yawrate_max: np.ndarray  # MPC_YAWRAUTO_MAX, rad/s
    # ---- airframe and estimator (px4 model; the neutral values of NEUTRAL leave a vehicle as before)
    drag: np.ndarray  # 1/s, linear airframe drag (SIH_KDV / SIH_MASS); 0: none (WIND_DRAG in wind)
    acc_tau: np.ndarray  # s, first lag of the achieved acceleration (1 / MC_PITCH_P); PX4_ACC_TAU
    acc_tau2: np.ndarray  # s, second lag in series (SIH_T_TAU); 0: none
    wander_xy: np.ndarray  # m/s, std of the velocity estimate's error, per horizontal axis; 0: none
    wander_z: np.ndarray  # m/s, the same, vertical
    wander_tau: np.ndarray  # s, its correlation time
    wander_xy0: np.ndarray  # m/s, extra horizontal std at lift-off, settling in flight; 0: none
    wander_settle: np.ndarray  # s, the time constant of that settling (time in the air)
    tilt_err: np.ndarray  # m/s^2, std of the thrust direction's error (the attitude estimate's tilt
    #                       error times g), per horizontal axis; 0: none
    tilt_tau: np.ndarray  # s, its correlation time
    tilt_bias: np.ndarray  # m/s^2, a constant part of it (direction drawn per vehicle at seeding); 0: none
    int_sep: np.ndarray  # m/s, the velocity integrator only integrates smaller errors (INT_SEPARATION;
    #                      PX4's PositionControl has none: inf)

    #: the airframe/estimator fields and their values for a vehicle without them (as before)
    NEUTRAL = {"drag": 0.0, "acc_tau": PX4_ACC_TAU, "acc_tau2": 0.0, "wander_xy": 0.0, "wander_z": 0.0,
               "wander_tau": 1.0, "wander_xy0": 0.0, "wander_settle": 1.0, "tilt_err": 0.0, "tilt_tau": 1.0, "tilt_bias": 0.0, "int_sep": INT_SEPARATION}

    changed: int = 0  # counts set_values calls (FleetDynamics caches what it derives from the limits)

    @classmethod
    def defaults(cls, n: int) -> "Limits":
        """``n`` vehicles with the PX4 persona's default gains and limits and no airframe drag,
        second lag or estimator error (:data:`NEUTRAL`; each persona sets its own at boot)."""
        from sim.autopilots import px4_params       # (the personas import this module's users)

        lim = cls(*[np.zeros(n) for _ in range(14 + len(cls.NEUTRAL))])
        for name, value in px4_params.limits({d.name: d.default for d in px4_params.PARAM_DEFS}).items():
            if name not in cls.NEUTRAL:
                getattr(lim, name)[:] = value
        for name, value in cls.NEUTRAL.items():
            getattr(lim, name)[:] = value
        return lim

    def set_values(self, i: int, **values: float) -> None:
        """Set vehicle ``i``'s limits by field name (SI units: m/s, m/s^2, rad, 1/s), as a persona
        computes them from its parameters (:func:`sim.autopilots.px4_params.limits`,
        :func:`sim.autopilots.arducopter_params.limits`)."""
        for name, value in values.items():
            getattr(self, name)[i] = value
        self.changed += 1



class FleetDynamics:
    """State and setpoints of ``n`` point-mass multicopters, stepped together.

    Parameters
    ----------
    n : number of vehicles
    model : DynamicsModel (or its value "px4" / "ideal"; see the module docstring)
    wind : (3,) m/s NED constant wind, or None
    gust : m/s, standard deviation of a random gust (first-order filtered, 2 s)
    rng : numpy Generator for gusts
    """

    def __init__(self, n: int, model: str = DynamicsModel.PX4, wind: Optional[np.ndarray] = None,
                 gust: float = 0.0, rng: Optional[np.random.Generator] = None):
        if model not in MODELS:
            raise ValueError(f"model must be one of {MODELS}, got {model!r}")
        self.n = n
        self.model = DynamicsModel(model)
        self.pos = np.zeros((n, 3))
        self.vel = np.zeros((n, 3))
        self.acc = np.zeros((n, 3))
        self.yaw = np.zeros(n)
        self.yawrate = np.zeros(n)
        self.vel_int = np.zeros((n, 3))  # velocity-error integral, m
        self.acc1 = np.zeros((n, 3))  # m/s^2, output of the first acceleration lag (acc_tau)
        self.bias = np.zeros((n, 3))  # m/s NED, the velocity estimate's error (Limits.wander_*)
        self.acc_err = np.zeros((n, 3))  # m/s^2 NED, the thrust direction's error (Limits.tilt_*)
        self.tilt_dir = np.zeros((n, 2))  # unit (N, E) direction of each vehicle's constant tilt error
        self._tilt_gm = np.zeros((n, 2))  # m/s^2, the wandering part of the thrust direction's error
        self.air_time = np.zeros(n)  # s since the last lift-off (0 on the ground)
        self.vel_est = np.zeros((n, 3))  # m/s NED, the estimated (reported) velocity
        self._rngs = [np.random.default_rng([0, i]) for i in range(n)]  # per vehicle (seed_vehicle)
        self._noise = np.zeros((0, n, 6))  # a block of standard normals per vehicle, drawn ahead
        self._noise_k = 0
        self.sp_pos = np.full((n, 3), np.nan)
        self.sp_vel = np.full((n, 3), np.nan)
        self.sp_acc = np.full((n, 3), np.nan)
        self.sp_yaw = np.full(n, np.nan)
        self.sp_yawrate = np.full(n, np.nan)
        self.armed = np.zeros(n, dtype=bool)
        self.on_ground = np.ones(n, dtype=bool)
        self.limits = Limits.defaults(n)
        self.wind = np.zeros(3) if wind is None else np.asarray(wind, dtype=float).reshape(3)
        self.gust_sigma = float(gust)
        self.gust = np.zeros((n, 3))
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.wind_enabled = wind is not None or gust > 0.0

    def seed_vehicle(self, i: int, seed) -> None:
        """Seed vehicle ``i``'s own random stream (its estimator error): the same seed gives the
        same error whatever the rest of the fleet is."""
        self._rngs[i] = np.random.default_rng(seed)
        th = self._rngs[i].uniform(0.0, 2.0 * math.pi)
        self.tilt_dir[i] = (math.cos(th), math.sin(th))
        self._noise = np.zeros((0, self.n, 6))       # redraw the block ahead
        self._noise_k = 0

    NOISE_BLOCK = 256  # physics steps of noise drawn ahead per vehicle

    def _derived(self, dt: float) -> dict:
        """Per-step constants derived from the limits and ``dt`` (cached until the limits change)."""
        L = self.limits
        key = (dt, L.changed, id(L))
        c = getattr(self, "_derived_cache", None)
        if c is not None and c["key"] == key:
            return c
        a_w = np.exp(-dt / np.maximum(L.wander_tau, 1e-3))
        a_t = np.exp(-dt / np.maximum(L.tilt_tau, 1e-3))
        c = {"key": key,
             "alpha1": (1.0 - np.exp(-dt / np.maximum(L.acc_tau, 1e-6)))[:, None],
             "alpha2": np.where(L.acc_tau2 > 0.0, 1.0 - np.exp(-dt / np.maximum(L.acc_tau2, 1e-6)), 1.0)[:, None],
             "wander_on": bool(((L.wander_xy > 0.0) | (L.wander_z > 0.0) | (L.tilt_err > 0.0) |
                                (L.tilt_bias > 0.0)).any()),
             "wander_rows": np.flatnonzero((L.wander_xy > 0.0) | (L.wander_z > 0.0) | (L.tilt_err > 0.0) |
                                           (L.tilt_bias > 0.0) | (L.wander_xy0 > 0.0)),
             "tilt_on": bool(((L.tilt_err > 0.0) | (L.tilt_bias > 0.0)).any()),
             "drag_on": bool((L.drag > 0.0).any()),
             "settle_on": bool((L.wander_xy0 > 0.0).any()),
             "a_w": a_w[:, None], "k_w": np.sqrt(1.0 - a_w * a_w)[:, None],
             "a_t": a_t[:, None], "k_t": (L.tilt_err * np.sqrt(1.0 - a_t * a_t))[:, None],
             "sig": np.stack([L.wander_xy, L.wander_xy, L.wander_z], axis=1)}
        self._derived_cache = c
        return c

    def _wander_step(self, dt: float) -> None:
        """Advance the estimator's errors, for the vehicles that have them: the velocity error b
        and the thrust direction's error (first-order Gauss-Markov per axis, x' = -x / tau + white
        noise, stationary std Limits.wander_* / tilt_err)."""
        L = self.limits
        c = self._derived(dt)
        if not c["wander_on"]:
            self.vel_est = self.vel
            return
        if self._noise_k >= len(self._noise):
            block = np.zeros((self.NOISE_BLOCK, self.n, 6))
            for i in c["wander_rows"]:
                block[:, i, :] = self._rngs[i].standard_normal((self.NOISE_BLOCK, 6))
            self._noise, self._noise_k = block, 0
        w = self._noise[self._noise_k]
        self._noise_k += 1
        sig = c["sig"]
        if c["settle_on"]:
            self.air_time = np.where(self.on_ground, 0.0, self.air_time + dt)
            sxy = L.wander_xy + L.wander_xy0 * np.exp(-self.air_time / np.maximum(L.wander_settle, 1e-3))
            sig = sig.copy()
            sig[:, 0] = sxy
            sig[:, 1] = sxy
        self.bias = c["a_w"] * self.bias + sig * c["k_w"] * w[:, :3]
        if c["tilt_on"]:
            self._tilt_gm = c["a_t"] * self._tilt_gm + c["k_t"] * w[:, 3:5]
            self.acc_err[:, :2] = L.tilt_bias[:, None] * self.tilt_dir + self._tilt_gm
        air = (~self.on_ground)[:, None]
        self.vel_est = self.vel + np.where(air, self.bias, 0.0)

    # ------------------------------------------------------------------ setpoints
    def clear_setpoint(self, i: int) -> None:
        """Vehicle ``i``: nothing controlled (hold velocity zero in px4 model)."""
        self.sp_pos[i] = np.nan
        self.sp_vel[i] = np.nan
        self.sp_acc[i] = np.nan
        self.sp_yaw[i] = np.nan
        self.sp_yawrate[i] = np.nan

    def set_setpoint(self, i: int, pos=None, vel=None, acc=None, yaw=None, yawrate=None) -> None:
        """Set vehicle ``i``'s setpoint; None or NaN components are not controlled."""
        nan3 = (np.nan, np.nan, np.nan)
        self.sp_pos[i] = nan3 if pos is None else pos
        self.sp_vel[i] = nan3 if vel is None else vel
        self.sp_acc[i] = nan3 if acc is None else acc
        self.sp_yaw[i] = np.nan if yaw is None else yaw
        self.sp_yawrate[i] = np.nan if yawrate is None else yawrate

    def reset_vehicle(self, i: int, pos=(0.0, 0.0, 0.0), yaw: float = 0.0) -> None:
        """Put vehicle ``i`` at rest at ``pos`` (NED m), disarmed, no setpoint."""
        self.pos[i] = pos
        self.vel[i] = 0.0
        self.acc[i] = 0.0
        self.vel_int[i] = 0.0
        self.acc1[i] = 0.0
        self.yaw[i] = yaw
        self.yawrate[i] = 0.0
        self.armed[i] = False
        self.on_ground[i] = pos[2] >= -GROUND_EPS
        self.clear_setpoint(i)

    # ---------------------------------------------------------------------- step
    def step(self, dt: float) -> None:
        """Advance all vehicles by ``dt`` seconds."""
        if self.model == "ideal":
            self._step_ideal(dt)
        else:
            self._step_px4(dt)
        self._yaw_step(dt)
        self._ground_contact()
        if self.model == "ideal":
            self.vel_est = self.vel
        else:
            self._wander_step(dt)

    def _disturbance(self, dt: float, drag=None) -> np.ndarray:
        """m/s^2 NED (n, 3): the air's drag ``k (w - v)`` in the air, k = the vehicle's airframe
        ``drag`` where it has one (always on), else WIND_DRAG (only with wind)."""
        has_drag = drag is not None
        if not self.wind_enabled and not has_drag:
            return 0.0
        if self.wind_enabled and self.gust_sigma > 0.0:
            tau = 2.0
            a = math.exp(-dt / tau)
            self.gust = a * self.gust + self.gust_sigma * math.sqrt(1.0 - a * a) * \
                self.rng.standard_normal(self.gust.shape)
        air = ((self.wind + self.gust) if self.wind_enabled else 0.0) - self.vel
        if has_drag:
            k = self._derived_cache.get("k_drag") if getattr(self, "_derived_cache", None) else None
            if k is None:
                k = np.where(drag > 0.0, drag, WIND_DRAG if self.wind_enabled else 0.0)[:, None]
                if getattr(self, "_derived_cache", None):
                    self._derived_cache["k_drag"] = k
        else:
            k = WIND_DRAG
        return k * air * (~self.on_ground)[:, None]

    def _velocity_command(self, kp_xy, kp_z):
        """v_cmd (n, 3) = K_p (p_sp - p) + v_ff where a position is set, else
        v_sp; NaN where neither is set."""
        pos_ok = ~np.isnan(self.sp_pos)
        vel_ok = ~np.isnan(self.sp_vel)
        kp = np.empty((self.n, 3))
        kp[:, 0] = kp_xy
        kp[:, 1] = kp_xy
        kp[:, 2] = kp_z
        v_ff = np.where(vel_ok, self.sp_vel, 0.0)
        v_cmd = np.where(pos_ok, kp * (np.where(pos_ok, self.sp_pos, 0.0) - self.pos) + v_ff,
                         np.where(vel_ok, self.sp_vel, np.nan))
        return v_cmd

    def _step_px4(self, dt: float) -> None:
        L = self.limits
        v_cmd = self._velocity_command(L.xy_p, L.z_p)
        vcmd_ok = ~np.isnan(v_cmd)
        acc_ok = ~np.isnan(self.sp_acc)
        # Axes with nothing set: damp velocity to zero (PX4 would not accept
        # such a setpoint; this only matters for partially filled setpoints).
        none_ok = ~vcmd_ok & ~acc_ok
        v_cmd = np.where(none_ok, 0.0, v_cmd)
        vcmd_ok = vcmd_ok | none_ok
        # velocity limits
        vh = np.hypot(v_cmd[:, 0], v_cmd[:, 1])
        scale = np.where(vh > L.xy_vel_max, L.xy_vel_max / np.maximum(vh, 1e-9), 1.0)
        v_cmd[:, 0] *= scale
        v_cmd[:, 1] *= scale
        v_cmd[:, 2] = np.clip(v_cmd[:, 2], -L.z_vel_up, L.z_vel_dn)
        # velocity PI + acceleration feed-forward
        kv = np.stack([L.xy_vel_p, L.xy_vel_p, L.z_vel_p], axis=1)
        ki = np.stack([L.xy_vel_i, L.xy_vel_i, L.z_vel_i], axis=1)
        err = np.where(vcmd_ok, v_cmd - self.vel_est, 0.0)   # the estimate is what PX4 damps with
        flying = (self.armed & ~self.on_ground)[:, None]
        # integral separation (anti-windup): integrate small errors only
        integrate = vcmd_ok & flying & (np.abs(err) < L.int_sep[:, None])
        self.vel_int = np.where(vcmd_ok & flying, self.vel_int + np.where(integrate, err * dt, 0.0), 0.0)
        i_term = np.clip(ki * self.vel_int, -INT_LIMIT, INT_LIMIT)
        self.vel_int = np.where(ki > 0, i_term / np.where(ki > 0, ki, 1.0), 0.0)
        a_ff = np.where(acc_ok, self.sp_acc, 0.0)
        a_cmd = np.where(vcmd_ok, kv * err + i_term + a_ff, a_ff)
        # acceleration / tilt limits
        a_cmd[:, 2] = np.clip(a_cmd[:, 2], -L.acc_up, L.acc_dn)
        ah = np.hypot(a_cmd[:, 0], a_cmd[:, 1])
        ah_max = (GRAVITY - a_cmd[:, 2]) * np.tan(L.tilt_max)
        s = np.where(ah > ah_max, ah_max / np.maximum(ah, 1e-9), 1.0)
        a_cmd[:, 0] *= s
        a_cmd[:, 1] *= s
        # no thrust when disarmed: free fall (the ground holds it)
        a_cmd = np.where(self.armed[:, None], a_cmd, np.array([0.0, 0.0, GRAVITY]))
        # the achieved acceleration: two first-order lags in series (acc_tau2 = 0: one)
        c = self._derived(dt)
        self.acc1 += (a_cmd - self.acc1) * c["alpha1"]
        self.acc += (self.acc1 - self.acc) * c["alpha2"]
        a = self.acc + self._disturbance(dt, L.drag if c["drag_on"] else None)
        if c["tilt_on"]:    # the thrust points off by the tilt error
            a = a + self.acc_err * (self.armed & ~self.on_ground)[:, None]
        self.pos += self.vel * dt + 0.5 * a * dt * dt
        self.vel += a * dt

    def _step_ideal(self, dt: float) -> None:
        L = self.limits
        pos_ok = ~np.isnan(self.sp_pos)
        vel_ok = ~np.isnan(self.sp_vel)
        acc_ok = ~np.isnan(self.sp_acc)
        v_cmd = self._velocity_command(L.xy_p, L.z_p)
        a_ff = np.where(acc_ok, self.sp_acc, 0.0)
        tau = IDEAL_VEL_TAU
        # generic law: a = a_ff + (v_cmd - v)/tau (a_ff only where no v_cmd)
        a = np.where(np.isnan(v_cmd), a_ff, a_ff + (np.nan_to_num(v_cmd) - self.vel) / tau)
        a = np.where(self.armed[:, None], a, np.array([0.0, 0.0, GRAVITY]))
        a = a + self._disturbance(dt)
        new_pos = self.pos + self.vel * dt + 0.5 * a * dt * dt
        new_vel = self.vel + a * dt
        # exact exponential solution for velocity-only axes (no disturbance)
        vonly = vel_ok & ~pos_ok & ~acc_ok & self.armed[:, None]
        if vonly.any() and not self.wind_enabled:
            e = math.exp(-dt / tau)
            vs = np.where(vonly, self.sp_vel, 0.0)
            exp_vel = vs + (self.vel - vs) * e
            exp_pos = self.pos + vs * dt + (self.vel - vs) * tau * (1.0 - e)
            new_vel = np.where(vonly, exp_vel, new_vel)
            new_pos = np.where(vonly, exp_pos, new_pos)
        self.acc = a
        self.pos = new_pos
        self.vel = new_vel

    def _yaw_step(self, dt: float) -> None:
        L = self.limits
        yaw_ok = ~np.isnan(self.sp_yaw)
        rate_ok = ~np.isnan(self.sp_yawrate)
        rate = np.where(yaw_ok, L.yaw_p * wrap_pi(np.nan_to_num(self.sp_yaw) - self.yaw),
                        np.where(rate_ok, self.sp_yawrate, 0.0))
        if self.model == "px4":
            rate = np.clip(rate, -L.yawrate_max, L.yawrate_max)
        rate = np.where(self.armed & ~self.on_ground, rate, 0.0)
        self.yawrate = rate
        self.yaw = wrap_pi(self.yaw + rate * dt)

    def _ground_contact(self) -> None:
        below = self.pos[:, 2] >= -GROUND_EPS
        pushing = self.acc[:, 2] >= 0.0  # not accelerating upwards
        contact = below & (pushing | (self.vel[:, 2] > 0.0))
        if contact.any():
            self.pos[contact, 2] = np.minimum(self.pos[contact, 2], 0.0)
            self.pos[contact, 2] = np.where(self.pos[contact, 2] > -GROUND_EPS, 0.0,
                                            self.pos[contact, 2])
            self.vel[contact] = 0.0
            self.acc[contact] = np.minimum(self.acc[contact], 0.0) * np.array([0.0, 0.0, 1.0])
            self.acc1[contact] = np.minimum(self.acc1[contact], 0.0) * np.array([0.0, 0.0, 1.0])
            self.vel_int[contact] = 0.0
        self.on_ground = below & ~(self.vel[:, 2] < -1e-6)

    # ------------------------------------------------------------------ outputs
    def attitude(self):
        """(roll, pitch) rad (n,) each, from the achieved acceleration and yaw
        (thrust vector along -z body: tilt = atan(a_h / (g - a_d)))."""
        a = self.acc
        cy, sy = np.cos(self.yaw), np.sin(self.yaw)
        a_fwd = cy * a[:, 0] + sy * a[:, 1]
        a_right = -sy * a[:, 0] + cy * a[:, 1]
        lift = np.maximum(GRAVITY - a[:, 2], 0.1)
        pitch = -np.arctan2(a_fwd, lift)
        roll = np.arctan2(a_right, lift)
        return roll, pitch
