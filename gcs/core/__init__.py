"""The math core (pure: numpy arrays in, arrays and dataclasses out; no I/O, no MAVLink).

* :mod:`.dynamics`       agents x' = A x + B u of (1)-(2), presets, leader propagation;
* :mod:`.topology`       L1, L2 of Section 3, Assumptions 4-6, pinning;
* :mod:`.formation`      h_i(t), condition (7), compensation (8), ``FormationTable``;
* :mod:`.design`         Algorithm 1: P of (9), D, gamma = lambda_max(D, S), K;
* :mod:`.protocol`       protocol (6) per agent (``AgentController``), the stale-neighbour rule;
* :mod:`.propagator`     exact solutions of x' = A x on a grid;
* :mod:`.separation`     sampled and certified minimum distances;
* :mod:`.certificate`    A1-A2, Theorem 1's (10), exact-norm and level-set certificates, the prediction;
* :mod:`.sampled`        the sampled-data loop (ZOH, delay, spectral radius, largest stable period);
* :mod:`.safety_filter`  the runtime CBF safety filter;
* :mod:`.entry`          formation entry: assignment, altitude layers, waypoints;
* :mod:`.apf`            the artificial-potential-field baseline;
* :mod:`.expr`           safe formulas in t (no eval), exact derivatives, interval enclosures;
* :mod:`.choices`        the enumerations missions and commands hold as words.
"""
