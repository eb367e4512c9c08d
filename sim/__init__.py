"""Built-in simulated MAVLink vehicle fleet that stands in for PX4 SITL (and ArduCopter).

Modules, one concept each:

* :mod:`sim.spec` - what the fleet is given: VehicleSpec, FleetOptions, AutopilotKind, grid placement
* :mod:`sim.fleet` - the fleet: one selectors event loop, physics ticks, telemetry schedule, routing
* :mod:`sim.link` - UDP endpoints on 127.0.0.1, the signing-aware parser, per-vehicle fault gates
* :mod:`sim.dynamics` - vectorised point-mass dynamics (DynamicsModel ``px4`` cascade / ``ideal``)
* :mod:`sim.faults` - fault specs and the YAML fault file
* :mod:`sim.autopilots` - the personas: :mod:`.base` (the shared protocol), :mod:`.px4`,
  :mod:`.arducopter`, :mod:`.messages` (message builders, stream table), :mod:`.params`
  (parameter store), :mod:`.px4_params`, :mod:`.arducopter_params`

Shared with the bridge, below this package: :mod:`gcs.mavlink.framing` (MAVLink 2 frames, the
hot-path decode of setpoints and encode of LOCAL_POSITION_NED), :mod:`gcs.mavlink.px4` and
:mod:`gcs.mavlink.ardupilot` (mode numbers). The CLI is :mod:`gcs.cli.fleet` (``tvgf fleet``); tests
drive the fleet with ``tests/mavclient.py``.
"""
