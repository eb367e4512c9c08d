# Theorem 1 is false: condition (10) holds in every group, yet two followers of G2 come within
# r_min. Refused by `tvgf check` (collision_certified and collision_predicted; collision_paper,
# the paper's (10), is reported as holding and does not gate).
#
# G1's followers F1, F2 sit on a very wide static 2-gon (gamma_G1 = 40 km, so (10) allows them
# ||e_1(0)|| < (gamma_1 - r_min) / (k_e sqrt(2)) = 4.27 with our design's D) and start 2.717 m
# outside their slots, in opposite directions: ||e_1(0)|| = 3.84 < 4.27. G2's followers F3, F4
# start exactly on their slots, 3 m apart (gamma_G2 = 3 > r_min = 1.5): ||e_2(0)|| = 0, and (10)
# holds for G2 too (0 < 1.6e-4). But F3 listens to G1 through the zero-row-sum inter-group pair
# (+20 from F1, -20 from F2, Assumption 6): its delta_3 contains 20 (e_2 - e_1) = 20 * 5.43 m,
# so G1's errors push F3 towards F4 although G2's own errors are zero. The exact nominal
# trajectories bring F3 and F4 to 0.74 m at t = 0.48 s (certified), below r_min.
# The flaw: (10) bounds each group by its own ||e_k(0)||, while group k's errors are driven by
# its upstream groups' errors (L1 is block lower triangular); the proof's (19)-(20) uses
# ||e_k(t)|| <= k_e ||e_k(0)||, which does not follow from (18) for a downstream group.
name: theorem1-counterexample
description: (10) holds in every group, yet two followers of G2 come 0.74 m apart (r_min 1.5).
dynamics:
  preset: uav
  beta1: 0.0
  beta2: 0.0
  axes: [north, east]
r_min: 1.5
horizon: 20
groups:
  - name: G1
    leader: {name: L1, x0: [0, 0, 0, 0]}
    followers:
      - {name: F1, position: ["0", "20000"], x0: [0, 20002.717, 0, 0]}
      - {name: F2, position: ["0", "-20000"], x0: [0, -20002.717, 0, 0]}
  - name: G2
    leader: {name: L2, x0: [200, 0, 0, 0]}
    followers:
      - {name: F3, position: ["0", "-1.5"], x0: [200, -1.5, 0, 0]}
      - {name: F4, position: ["0", "1.5"], x0: [200, 1.5, 0, 0]}
topology:
  edges:
    - {from: F1, to: F2}
    - {from: F2, to: F1}
    - {from: F3, to: F4}
    - {from: F4, to: F3}
    - {from: F1, to: F3, weight: 20.0}     # G1 -> G2, zero row sum (Assumption 6)
    - {from: F2, to: F3, weight: -20.0}
  pins:
    - {leader: L1, follower: F1}
    - {leader: L2, follower: F3}
