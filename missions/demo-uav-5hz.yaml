# demo-uav flown at 5 Hz: refused by `tvgf check` (check id sampled_loop).
# The same mission as missions/demo-uav.yaml except flight.rate: 5. The continuous loop is
# fine and the 5 Hz sampled loop without delay is stable (spectral radius 0.967 with the
# gains of the matrix-inequality gamma), but the bridge applies each input one tick after the
# measurement it was computed from: with the zero-order hold and that one-tick delay the
# tracking-error dynamics have spectral radius 1.011 > 1 (unstable). `check` names the largest
# stable period, 0.193 s (5.2 Hz): the rate must be above ~5.2 Hz with margin (20 Hz is flown).
# Before the gentler gains (gamma 7.49 instead of 2.77) the 5 Hz loop was unstable even
# without the delay (spectral radius 1.375) and `check` passed it.
name: demo-uav-5hz
description: "demo-uav flown at 5 Hz (refused, the sampled loop with the one-tick delay is unstable)."
dynamics:
  preset: uav
  beta1: 0.0
  beta2: 0.0
  axes: [north, east]          # x = [p_north, p_east, v_north, v_east] in the mission NED frame
r_min: 1.5                     # m
design:
  # u weight of Algorithm 1's Riccati equation. With R = I the fastest consensus mode of
  # I (x) A + L1 (x) B K is at -30 rad/s (lambda_max(L1) = 2.38 times |K_v| = 13 1/s): beyond a
  # multicopter's acceleration bandwidth (~0.1 s lag), `tvgf fly` on the built-in px4 model then
  # limit-cycles on the acceleration limit. R = 25 I puts it at -11.5 rad/s (slowest mode -0.45).
  R: [25, 25]
horizon: 60                    # s
flight:
  origin: {lat: 47.397742, lon: 8.545594, alt: 488.0}   # PX4 SITL's default home
  altitude: 10.0               # m above the origin for the formation plane
  rate: 5                      # Hz: too slow for these gains with the one-tick delay
  setpoint: accel
  max_velocity: 5.0
  max_acceleration: 4.0
  duration: 40                 # s of formation flight
  tolerance: 1.0               # m: final tracking error that counts as "formation reached"
groups:
  - name: G1
    leader: {name: L1, x0: [0, 0, 0.0, 0.0], vehicle: {sysid: 11}}
    formation: {shape: polygon, radius: 4.0, rate: 0.4, phase: 0.0, spin_up: 4.0}
    followers:
      - {name: F1, x0: [4.000, 0.000, 0.000, 0.000]}
      - {name: F2, x0: [-2.000, 3.464, 0.000, 0.000]}
      - {name: F3, x0: [-2.000, -3.464, 0.000, 0.000]}
  - name: G2
    leader: {name: L2, x0: [0, 25, 0.0, 0.0], vehicle: {sysid: 12}}
    formation: {shape: polygon, radius: 4.0, rate: 0.4, phase: 0.0, spin_up: 4.0}
    followers:
      - {name: F4, x0: [4.000, 25.000, 0.000, 0.000]}
      - {name: F5, x0: [-2.000, 28.464, 0.000, 0.000]}
      - {name: F6, x0: [-2.000, 21.536, 0.000, 0.000]}
  - name: G3
    leader: {name: L3, x0: [0, 50, 0.0, 0.0], vehicle: {sysid: 13}}
    formation: {shape: polygon, radius: 5.0, rate: 0.4, phase: 0.0, spin_up: 4.0}
    followers:
      - {name: F7, x0: [5.000, 50.000, 0.000, 0.000]}
      - {name: F8, x0: [0.000, 55.000, 0.000, 0.000]}
      - {name: F9, x0: [-5.000, 50.000, 0.000, 0.000]}
      - {name: F10, x0: [0.000, 45.000, 0.000, 0.000]}
topology:
  # edges: `to` receives from `from` with weight w_(to,from) (> 0 inside a group).
  # Inter-group weights into one follower from one group sum to zero (Assumption 6).
  edges:
    - {from: F1, to: F2}
    - {from: F2, to: F3}
    - {from: F3, to: F1}
    - {from: F4, to: F5}
    - {from: F5, to: F6}
    - {from: F6, to: F4}
    - {from: F1, to: F4, weight: 1.0}     # G1 -> G2, zero row sum
    - {from: F2, to: F4, weight: -1.0}
    - {from: F7, to: F8}
    - {from: F8, to: F9}
    - {from: F9, to: F10}
    - {from: F10, to: F7}
    - {from: F5, to: F9, weight: 1.0}     # G2 -> G3, zero row sum
    - {from: F6, to: F9, weight: -1.0}
  pins:                                    # leader pinning gains w_i0k
    - {leader: L1, follower: F1}
    - {leader: L2, follower: F4}
    - {leader: L3, follower: F7}
