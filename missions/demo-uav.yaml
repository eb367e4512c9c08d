# The flyable Section 4.2 mission: what `tvgf demo` flies on the built-in fleet, and what
# `tvgf fly` flies on PX4 SITL (13 SIH instances) or real vehicles.
# 13 vehicles: 3 leader vehicles flown along their reference x_0k(t) = expm(A t) x_0k(0),
# and 10 followers under protocol (6), in the paper's groups of 3, 3 and 4 with the same
# topology as missions/paper-uav.yaml. Changes from Section 4.2, and why:
#  - beta1 = beta2 = 0 (p'' = u: a multicopter's outer loop under acceleration setpoints);
#    with the paper's beta1 = -1 a leader away from the origin swings through it (A1 fails);
#  - rotating polygons of radius 4-5 m at 0.4 rad/s (2 m/s) instead of 15 m at 1 rad/s
#    (15 m/s), started from rest with a 4 s spin-up so the vehicles need not be moving at t = 0;
#  - leaders 25 m apart, at rest (x_0k(t) = x_0k(0)); followers start on their formation slots,
#    so the preflight (10) holds on the measured hover states after takeoff.
name: demo-uav
description: Section 4.2 groups flown on 13 multicopters (3 leader vehicles, 10 followers).
dynamics:
  preset: uav
  beta1: 0.0
  beta2: 0.0
  axes: [north, east]          # x = [p_north, p_east, v_north, v_east] in the mission NED frame
r_min: 1.5                     # m
design:
  # u weight of Algorithm 1's Riccati equation. With the matrix-inequality gamma (2.77) the closed
  # loop I (x) A + L1 (x) B K has its modes between -10.8 and -0.43 rad/s for R = I, and between
  # -4.04 and -0.166 rad/s for R = 25 I: well inside a multicopter's acceleration bandwidth (PX4
  # SIH answers acceleration setpoints with ~0.2 s of lead; docs/paper-notes.md note 7).
  R: [25, 25]
horizon: 60                    # s
flight:
  origin: {lat: 47.397742, lon: 8.545594, alt: 488.0}   # PX4 SITL's default home
  altitude: 10.0               # m above the origin for the formation plane
  rate: 20                     # Hz
  # protocol (6) on the agents' reference states, each vehicle tracking its own with position +
  # velocity + acceleration setpoints (what real PX4 needs: README, note on the two loops)
  loop: reference
  setpoint: pva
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
