# Section 4.2 of the paper: the multi-UAV outer loop (21)-(22) in the XY plane,
# beta1 = -1, beta2 = 0, the same groups, formation and (our) topology as Section 4.1.
# Positions are given; the velocity components h_v = dh_p/dt are completed by the tool so
# that (7) holds. With beta1 = -1 every leader obeys p'' = -p: it oscillates about the
# origin, so leaders cannot be kept apart and the three radius-15 circles overlap:
# Assumption 1 fails (the paper does not discuss it). A radius of 15 m at 1 rad/s also
# asks 15 m/s of a quadrotor. missions/demo-uav.yaml is the flyable variant.
name: paper-uav
description: Section 4.2, 13 UAVs in the XY plane (north, east), beta1 = -1, beta2 = 0.
dynamics:
  preset: uav
  beta1: -1.0
  beta2: 0.0
  axes: [north, east]          # state x = [p_north, p_east, v_north, v_east] (m, m/s)
r_min: 1.5                     # m
horizon: 30
initial:
  random:                      # Section 4.1's distributions, per state component
    seed: 1
    follower_scale: [5, 5, 1, 1]
    leader_scale: [1, 1, 1, 1]
groups:
  - name: G1
    leader: {name: L1, x0: [0, 0, 0, 0]}
    followers:
      - {name: F1, position: ["15*sin(t + 0*2*pi/3)", "15*cos(t + 0*2*pi/3)"]}
      - {name: F2, position: ["15*sin(t + 1*2*pi/3)", "15*cos(t + 1*2*pi/3)"]}
      - {name: F3, position: ["15*sin(t + 2*2*pi/3)", "15*cos(t + 2*2*pi/3)"]}
  - name: G2
    leader: {name: L2, x0: [0, 0, 0, 0]}
    followers:
      - {name: F4, position: ["-15*sin(t + 0*2*pi/3)", "15*cos(t + 0*2*pi/3)"]}
      - {name: F5, position: ["-15*sin(t + 1*2*pi/3)", "15*cos(t + 1*2*pi/3)"]}
      - {name: F6, position: ["-15*sin(t + 2*2*pi/3)", "15*cos(t + 2*2*pi/3)"]}
  - name: G3
    leader: {name: L3, x0: [0, 0, 0, 0]}
    followers:
      - {name: F7, position: ["-15*sin(t + 0*pi/2)", "15*cos(t + 0*pi/2)"]}
      - {name: F8, position: ["-15*sin(t + 1*pi/2)", "15*cos(t + 1*pi/2)"]}
      - {name: F9, position: ["-15*sin(t + 2*pi/2)", "15*cos(t + 2*pi/2)"]}
      - {name: F10, position: ["-15*sin(t + 3*pi/2)", "15*cos(t + 3*pi/2)"]}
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
