# Two formation slots that cross at 4 m/s exactly between two samples: refused by `tvgf check`
# (check id A2, the certified formation separation).
# F1's slot moves east at 2 m/s, F2's west at 2 m/s, on one line: they pass through each other at
# t* = 500.25 s, half-way between the knots 500.0 and 500.5 s of the check's 1,000 s horizon
# (2,001 knots). At the knots the slots are never closer than 4 m/s * 0.25 s = 1.0 m > r_min = 0.5 m,
# so a minimum over samples passes the mission; the certified minimum (windows bounded with the
# exact velocities and a bound on the acceleration, bisected where the bound is below the best
# distance found) finds the crossing: gamma_G1 = 0, A2 fails. Before the certified minima
# `tvgf check` passed this kind of mission and `tvgf simulate` had the two vehicles collide.
name: crossing-slots
description: Two slots of one group cross at 4 m/s between two samples of the check's grid.
dynamics:
  preset: uav
  beta1: 0.0
  beta2: 0.0
  axes: [north, east]
r_min: 0.5
horizon: 1000
groups:
  - name: G1
    leader: {name: L1, x0: [0, 0, 0, 0]}
    followers:
      - {name: F1, position: ["0", "2*(t - 500.25)"], x0: [0, -1000.5, 0, 2]}
      - {name: F2, position: ["0", "-2*(t - 500.25)"], x0: [0, 1000.5, 0, -2]}
topology:
  edges:
    - {from: F1, to: F2}
    - {from: F2, to: F1}
  pins:
    - {leader: L1, follower: F1}
