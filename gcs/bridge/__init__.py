"""The MAVLink bridge behind ``tvgf fly``: links, vehicles, frames, setpoints, safety, records.

Modules (each small, one concern):

* :mod:`.modes`     flight-mode requests per autopilot (PX4 custom modes, ArduCopter modes);
* :mod:`.geodesy`   the mission NED frame and each vehicle's own local NED frame (pymap3d);
* :mod:`.signing`   MAVLink 2 signing keys (hex or @file; never printed);
* :mod:`.link`      one MAVLink connection (pymavlink URL), shared by several vehicles, with the .tlog;
* :mod:`.vehicle`   what the bridge knows about one vehicle (telemetry, acks, status texts);
* :mod:`.setpoints` SET_POSITION_TARGET_LOCAL_NED construction and limit clipping;
* :mod:`.safety`    distance monitor (per group and between groups) and geofence;
* :mod:`.records`   the run folder (ticks.csv, events.jsonl, telemetry.tlog, summary.json);
* :mod:`.session`   the asyncio flight session: connect, preflight, arm, takeoff, offboard,
  formation loop, hold/land; the single concurrency model of the ground station.
"""
