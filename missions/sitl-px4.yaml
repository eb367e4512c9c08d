# G1 and G2 of missions/demo-uav.yaml on 6 real PX4 SITL instances (sysid 1-6 = F1-F6), virtual leaders:
# what the real-SITL tests fly (tests/test_sitl_flights.py). See demo-uav.yaml for the design notes.
# protocol (6) runs on the agents' reference states; each PX4 tracks its own with position + velocity +
# acceleration setpoints (README: "the two loops"). The vehicles need not boot on their slots: the entry
# flies them there after takeoff.
name: sitl-px4
description: G1 and G2 of demo-uav on 6 PX4 SITL instances (virtual leaders), for the real-SITL tests.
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
  rate: 20                     # Hz
  loop: reference
  setpoint: pva
  max_velocity: 5.0
  max_acceleration: 4.0
  duration: 25                 # s of formation flight
  tolerance: 1.0               # m: final tracking error that counts as "formation reached"
groups:
  - name: G1
    leader: {name: L1, x0: [0, 0, 0.0, 0.0]}
    formation: {shape: polygon, radius: 4.0, rate: 0.4, phase: 0.0, spin_up: 4.0}
    followers:
      - {name: F1, x0: [4.000, 0.000, 0.000, 0.000]}
      - {name: F2, x0: [-2.000, 3.464, 0.000, 0.000]}
      - {name: F3, x0: [-2.000, -3.464, 0.000, 0.000]}
  - name: G2
    leader: {name: L2, x0: [0, 25, 0.0, 0.0]}
    formation: {shape: polygon, radius: 4.0, rate: 0.4, phase: 0.0, spin_up: 4.0}
    followers:
      - {name: F4, x0: [4.000, 25.000, 0.000, 0.000]}
      - {name: F5, x0: [-2.000, 28.464, 0.000, 0.000]}
      - {name: F6, x0: [-2.000, 21.536, 0.000, 0.000]}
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
  pins:                                    # leader pinning gains w_i0k
    - {leader: L1, follower: F1}
    - {leader: L2, follower: F4}
