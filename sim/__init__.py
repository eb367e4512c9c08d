"""Built-in simulated MAVLink vehicle fleet that stands in for PX4 SITL.

Modules, one concept each:

* :mod:`gcs.mavlink.px4` - PX4 custom main/sub modes and HEARTBEAT.custom_mode encoding
* :mod:`sim.params` - the PX4 parameters a vehicle exposes (parameter protocol)
* :mod:`sim.dynamics` - vectorised point-mass dynamics (``px4`` cascade / ``ideal``)
* :mod:`sim.vehicle` - MAVLink state machine of one vehicle (commands, modes, failsafes, telemetry)
* :mod:`sim.link` - UDP endpoints on 127.0.0.1 and per-vehicle fault gates
* :mod:`sim.fastpath` - hot-path MAVLink framing (setpoints in, LOCAL_POSITION_NED out)
* :mod:`sim.faults` - fault specs and the YAML fault file
* :mod:`sim.fleet` - the fleet: one selectors event loop, the Python API and the CLI
* :mod:`tests/mavclient.py` - helpers for tests/benchmarks (fleet subprocess, pymavlink client)
"""
