# Section 4.1 of the paper, exactly as printed (13 agents: 3 leaders, groups of 3, 3 and 4 followers).
# `tvgf check missions/paper-3d.yaml` reports honestly what the printed data give:
#   - the printed h_i do NOT satisfy the feasibility condition (7) for the printed A, B;
#   - all three leaders start within 0.5 of the origin, so the three groups' circles of
#     radius 15 overlap and Assumption 1 fails.
# missions/paper-3d-corrected.yaml fixes both (see the README, "Notes on the paper").
name: paper-3d
description: >
  Section 4.1, general linear MAS. A, B as printed; h_i as printed (group 2 and 3 vectors
  restored with their factor 15 and the signs legible in the OCR copy); Fig. 2's topology is
  not in the text: ours is documented in the README (rings inside each group, one
  zero-row-sum inter-group link G1 -> G2 and G2 -> G3).
dynamics:
  preset: paper-3d          # x' = A x + B u, A = [[0,1,-0.15],[0,0,1.5],[0,0,0]], B = [0,0,1]^T
r_min: 1.5                  # minimum distance between followers of a group (state units)
distance: full_state        # paper-3d: the three states are drawn as a 3-D point
horizon: 30                 # s, for the time-dependent checks
initial:
  random:                   # Section 4.1: x_i(0) = [5w, w, 5w], x_0k(0) = [w, w, w], w ~ U(-0.5, 0.5)
    seed: 1
    follower_scale: [5, 1, 5]
    leader_scale: [1, 1, 1]
groups:
  - name: G1
    leader: {name: L1, x0: [0, 0, 0]}
    followers:
      - {name: F1, h: ["15*sin(t)",            "15*cos(t)",            "-15*sin(t)"]}
      - {name: F2, h: ["15*sin(t + 2*pi/3)",   "15*cos(t + 2*pi/3)",   "-15*sin(t + 2*pi/3)"]}
      - {name: F3, h: ["15*sin(t + 4*pi/3)",   "15*cos(t + 4*pi/3)",   "-15*sin(t + 4*pi/3)"]}
  - name: G2
    leader: {name: L2, x0: [0, 0, 0]}
    followers:
      - {name: F4, h: ["-15*sin(t)",           "15*cos(t)",            "-15*sin(t)"]}
      - {name: F5, h: ["-15*sin(t + 2*pi/3)",  "15*cos(t + 2*pi/3)",   "-15*sin(t + 2*pi/3)"]}
      - {name: F6, h: ["-15*sin(t + 4*pi/3)",  "15*cos(t + 4*pi/3)",   "-15*sin(t + 4*pi/3)"]}
  - name: G3
    leader: {name: L3, x0: [0, 0, 0]}
    followers:
      - {name: F7,  h: ["-15*sin(t)",          "15*cos(t)",            "-15*sin(t)"]}
      - {name: F8,  h: ["-15*sin(t + pi/2)",   "15*cos(t + pi/2)",     "-15*sin(t + pi/2)"]}
      - {name: F9,  h: ["-15*sin(t + pi)",     "15*cos(t + pi)",       "-15*sin(t + pi)"]}
      - {name: F10, h: ["-15*sin(t + 3*pi/2)", "15*cos(t + 3*pi/2)",   "-15*sin(t + 3*pi/2)"]}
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
