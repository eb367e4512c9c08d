# Section 4.1 corrected so that the paper's own conditions can hold (see README, "Notes on the paper"):
#  1. h_i is built from the flat output y_i = x1 + 0.1 x2 of (A, B) with the printed sinusoids,
#     y_i = +-15 sin(t + phase): h_i = [y - 0.1 y', y', y''/1.5] satisfies (7) by construction
#     (for group 1: h = [15 sin - 1.5 cos, 15 cos, -10 sin], close to the printed 15 [sin, cos, -sin]);
#  2. the leaders start 60 apart along x1 (at rest: x2 = x3 = 0, so x_0k(t) = x_0k(0)), so the
#     groups' references never meet (Assumption 1);
#  3. the followers start within 0.05 per component of their formation slots, so that the paper's
#     condition (10) holds (Section 4.1.2 "reassigns" the initial states without giving them).
name: paper-3d-corrected
description: Section 4.1 with a feasible formation (7), separated leaders (A1) and initial states meeting (10).
dynamics:
  preset: paper-3d
r_min: 1.5
distance: full_state
horizon: 30
groups:
  - name: G1
    leader: {name: L1, x0: [-60, 0, 0]}
    followers:
      - {name: F1, flat_output: ["15*sin(t + 0*2*pi/3)"], x0: [-61.4875, 15.0397, 0.0276]}
      - {name: F2, flat_output: ["15*sin(t + 1*2*pi/3)"], x0: [-46.2871, -7.5200, -8.6229]}
      - {name: F3, flat_output: ["15*sin(t + 2*2*pi/3)"], x0: [-72.2899, -7.4679, 8.6900]}
  - name: G2
    leader: {name: L2, x0: [0, 0, 0]}
    followers:
      - {name: F4, flat_output: ["-15*sin(t + 0*2*pi/3)"], x0: [1.4968, -15.0197, -0.0222]}
      - {name: F5, flat_output: ["-15*sin(t + 1*2*pi/3)"], x0: [-13.7649, 7.4945, 8.6607]}
      - {name: F6, flat_output: ["-15*sin(t + 2*2*pi/3)"], x0: [12.2457, 7.5496, -8.6310]}
  - name: G3
    leader: {name: L3, x0: [60, 0, 0]}
    followers:
      - {name: F7, flat_output: ["-15*sin(t + 0*pi/2)"], x0: [61.5122, -14.9511, -0.0285]}
      - {name: F8, flat_output: ["-15*sin(t + 1*pi/2)"], x0: [44.9660, 0.0113, 9.9544]}
      - {name: F9, flat_output: ["-15*sin(t + 2*pi/2)"], x0: [58.4536, 15.0015, -0.0034]}
      - {name: F10, flat_output: ["-15*sin(t + 3*pi/2)"], x0: [75.0417, 0.0129, -9.9986]}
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
