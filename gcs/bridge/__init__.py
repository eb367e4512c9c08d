"""The MAVLink bridge behind ``tvgf fly``: one flight of a mission, in phases over small parts.

* :mod:`.options`          FlyOptions: what the CLI decided (units in the names, choices as enums);
* :mod:`.flight`           the phases in order (connect, ground preflight, arm, takeoff, offboard, entry,
  hover preflight, formation, finish) on one asyncio loop; every task it starts ends with it;
* :mod:`.connect`          the connect phase and the live vehicle table;
* :mod:`.preflight`        ``tvgf check`` on the measured ground and hover states, in a worker process;
* :mod:`.entry`            the entry: every vehicle to its slot for t = 0 on altitude layers;
* :mod:`.actions`          mode change, arm, disarm, takeoff: retry-and-confirm loops, once for all transports;
* :mod:`.finish`           hold, land, disarm, confirmed;
* :mod:`.ticker`           the fixed-rate tick: drain, states, control, setpoints, safety, record, timing;
* :mod:`.formation_loop`   protocol (6) for every follower and the leaders' references: arrays in and out;
* :mod:`.lag`              each vehicle's lag behind its position setpoints, estimated in flight (adaptive lead);
* :mod:`.setpoints`        setpoint vectors and limits (whole vectors, clipping, the bridge's altitude hold);
* :mod:`.supervisor`       the safety policies (holds, group holds, stale telemetry, r_min, geofence);
* :mod:`.safety`           the distance monitor and the geofence test (pure);
* :mod:`.summary`          summary.json of a flight;
* :mod:`.records`          the run folder (ticks.csv, events.jsonl, telemetry.tlog, JSON files);
* :mod:`.transport`        the transport interface (injected into the flight) and local setpoints;
* :mod:`.pymavlink_transport`  raw MAVLink over our links: signing, the .tlog, commands with resends;
* :mod:`.mavsdk_transport` the same through MAVSDK-Python's plugins;
* :mod:`.commands`         COMMAND_LONG with resends until acknowledged (expect_ack, send_command);
* :mod:`.link`             one pymavlink connection shared by several vehicles, and the .tlog writer;
* :mod:`.streams`          which messages each vehicle is asked for, and when it is asked again;
* :mod:`.forward`          ``--forward URL``: every vehicle's traffic relayed to another ground station;
* :mod:`.vehicle`          what the bridge knows about one vehicle (telemetry dispatch by type);
* :mod:`.geodesy`          the mission NED frame and each vehicle's own local NED frame (pymap3d);
* :mod:`.realtime`         steady loop timing (one BLAS thread, a frozen heap, optional SCHED_RR).
"""
