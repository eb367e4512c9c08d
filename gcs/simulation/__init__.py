"""The offline closed loop behind ``tvgf simulate`` (the same controllers as ``tvgf fly``).

* :mod:`.loop`        the exact-ZOH loop with per-agent controllers (and the optional safety filter);
* :mod:`.summary`     summary.json of a run (pure);  :mod:`.timeseries`  npz / csv files;
* :mod:`.compare`     Section 4.1.3 / Fig. 8 (with (10) met, violated, APF);
* :mod:`.montecarlo`  Monte Carlo over initial conditions;
* :mod:`.plots`       the figures (matplotlib, Agg).
"""
