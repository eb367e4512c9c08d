"""Fleet benchmark: CPU share and achieved message rates of the simulated fleet.

For each fleet size (default 10, 50, 250 vehicles) it starts
``tvgf fleet`` (50 Hz LOCAL_POSITION_NED, no GCS link, per-vehicle
ports chosen by the OS) and a load generator in ANOTHER
process that talks to every vehicle's port and streams 50 Hz
SET_POSITION_TARGET_LOCAL_NED to every vehicle (after arming them and
switching them to OFFBOARD, so the physics and offboard paths are live).

Printed per size: fleet CPU (% of one core, psutil), telemetry frames/s
received by the load generator (LOCAL_POSITION_NED per vehicle and all
frames), setpoints/s sent and handled by the fleet, and ratios against two
baselines measured in the same run:

* raw pymavlink cost: encode one LOCAL_POSITION_NED + decode one
  SET_POSITION_TARGET_LOCAL_NED on this machine (us per message pair);
* the 10-vehicle run's per-vehicle CPU cost.

``--quiet-unused both`` runs every size twice: as PX4 streams by default, and with the streams the
bridge turns off at first contact (gcs.bridge.streams.UNUSED: ATTITUDE, ATTITUDE_QUATERNION, VFR_HUD,
POSITION_TARGET_LOCAL_NED; SET_MESSAGE_INTERVAL -1 from the load generator), with the CPU ratio.

Usage: python benchmarks/bench_fleet.py [--sizes 10,50,250] [--seconds 8] [--shared] [--quiet-unused no|yes|both]
Network: 127.0.0.1 only.  Loops are bounded in time.
"""

from __future__ import annotations

import argparse
import json
import os
import selectors
import signal
import socket
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

from pymavlink.dialects.v20 import common as M  # noqa: E402

from gcs.mavlink import framing, px4  # noqa: E402

POSITION_RATE = 50.0  # Hz telemetry per vehicle
SETPOINT_RATE = 50.0  # Hz setpoints per vehicle
SYSID_OFFSET = 5      # byte of the sender's system id in a MAVLink 2 header
POSITION_ONLY = (M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE |
                 M.POSITION_TARGET_TYPEMASK_VZ_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE |
                 M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE |
                 M.POSITION_TARGET_TYPEMASK_YAW_IGNORE | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)


def raw_pymavlink_us(n: int = 20000) -> float:
    """us for one LOCAL_POSITION_NED encode + one SET_POSITION_TARGET_LOCAL_NED decode."""
    tx = M.MAVLink(None, srcSystem=1, srcComponent=1)
    rx = M.MAVLink(None)
    rx.robust_parsing = True
    sp = M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, POSITION_ONLY, 1.0, 2.0, -3.0, 0, 0, 0, 0, 0, 0, 0, 0).pack(tx)
    t = time.perf_counter()
    for i in range(n):
        M.MAVLink_local_position_ned_message(i, 1.0, 2.0, 3.0, 0.1, 0.2, 0.3).pack(tx)
        rx.parse_buffer(sp)
    return (time.perf_counter() - t) / n * 1e6


# ----------------------------------------------------------------- load generator
def loadgen(count: int, ports: list[int], seconds: float, warmup: float, shared: bool, quiet: bool = False) -> None:
    """Runs in its own process; sends to the vehicles' listen ``ports`` from ports the OS chooses (the
    vehicles answer there); prints one JSON line with its counts."""
    enc = M.MAVLink(None, srcSystem=245, srcComponent=M.MAV_COMP_ID_ONBOARD_COMPUTER)
    sel = selectors.DefaultSelector()
    socks = []
    nsock = 1 if shared else count
    for i in range(nsock):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
        sel.register(s, selectors.EVENT_READ)
        socks.append(s)
    dest = [("127.0.0.1", ports[0] if shared else ports[i]) for i in range(count)]
    sock_of = [socks[0] if shared else socks[i] for i in range(count)]
    sp = [M.MAVLink_set_position_target_local_ned_message(
        0, i + 1, 1, M.MAV_FRAME_LOCAL_NED, POSITION_ONLY, 0.0, 0.0, -2.0, 0, 0, 0, 0, 0, 0, 0, 0).pack(enc)
        for i in range(count)]
    arm = [M.MAVLink_command_long_message(i + 1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(enc)
           for i in range(count)]
    offb = [M.MAVLink_command_long_message(i + 1, 1, M.MAV_CMD_DO_SET_MODE, 0,
                                           M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4.OFFBOARD.main,
                                           px4.OFFBOARD.sub, 0, 0, 0, 0).pack(enc)
            for i in range(count)]
    from gcs.bridge.streams import MSG_ID, UNUSED
    off = [[M.MAVLink_command_long_message(i + 1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, MSG_ID[nm], -1,
                                           0, 0, 0, 0, 0).pack(enc) for nm in UNUSED] for i in range(count)] \
        if quiet else [[] for _ in range(count)]
    lp_id = M.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    counts = {"frames": 0, "lpn": 0, "sent_sp": 0}
    lpn_by = [0] * 256
    t0 = time.monotonic()
    period = 1.0 / SETPOINT_RATE
    nxt = t0
    measuring = False
    t_meas = None
    end = t0 + warmup + seconds
    cmds_done = False
    while True:
        now = time.monotonic()
        if now >= end:
            break
        if not measuring and now >= t0 + warmup:
            measuring = True
            t_meas = now
            counts = {"frames": 0, "lpn": 0, "sent_sp": 0}
            lpn_by = [0] * 256
        if now >= nxt:
            for i in range(count):
                try:
                    sock_of[i].sendto(sp[i], dest[i])
                    counts["sent_sp"] += 1
                except OSError:
                    pass
            nxt += period
            if nxt < now:
                nxt = now + period
            if not cmds_done and now - t0 > 1.0:  # stream for 1 s, then arm + offboard
                for i in range(count):
                    for pkt in (offb[i], arm[i], *off[i]):
                        try:
                            sock_of[i].sendto(pkt, dest[i])
                        except OSError:
                            pass
                cmds_done = True
        for key, _ in sel.select(max(0.0, nxt - time.monotonic())):
            s = key.fileobj
            while True:
                try:
                    data = s.recv(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break
                for k, _, msgid, _, _ in framing.frames(data) or ():   # the MAVLink 2 frames of the bundle
                    counts["frames"] += 1
                    if msgid == lp_id:
                        counts["lpn"] += 1
                        lpn_by[data[k + SYSID_OFFSET]] += 1
    dur = time.monotonic() - t_meas
    got = [c for c in lpn_by if c]
    print(json.dumps({"seconds": dur, **counts, "vehicles_seen": len(got),
                      "min_lpn_vehicle_hz": (min(got) / dur) if got else 0.0}), flush=True)


# ------------------------------------------------------------------------ driver
def run_size(count: int, seconds: float, shared: bool, quiet: bool = False) -> dict:
    import psutil
    from gcs.cli.fleet_process import FleetProcess

    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    fp = FleetProcess(["--count", str(count), "--position-rate", str(POSITION_RATE), "--quiet", "--stats"],
                      arm_delay=0.0, shared=shared, own_session=False).start(60.0)
    fleet = fp.proc
    ports = ",".join(str(fp.port(i)) for i in range(1 if shared else count))
    warmup = 3.0
    try:
        gen = subprocess.Popen([sys.executable, os.path.abspath(__file__), "--loadgen", str(count), ports,
                                str(seconds), str(warmup)] + (["--shared"] if shared else [])
                               + (["--quiet-unused", "yes"] if quiet else []),
                               cwd=ROOT, env=env, stdout=subprocess.PIPE, text=True)
        pf = psutil.Process(fleet.pid)
        pg = psutil.Process(gen.pid)
        time.sleep(warmup + 0.05)
        c0, g0, t0 = pf.cpu_times(), pg.cpu_times(), time.monotonic()
        fleet.send_signal(signal.SIGUSR1)  # counters at the window's start...
        time.sleep(seconds - 0.3)
        c1, g1, t1 = pf.cpu_times(), pg.cpu_times(), time.monotonic()
        fleet.send_signal(signal.SIGUSR1)  # ...and end
        out, _ = gen.communicate(timeout=30)
        lg = json.loads(out.strip().splitlines()[-1])
    finally:
        fp.stop(30.0)
        fout, ferr = fp.stdout, fp.stderr
    snaps = [json.loads(line[6:]) for line in fout.splitlines() if line.startswith("stats ")]
    stats = dict(snaps[-1]) if snaps else {}
    if len(snaps) >= 3:  # window start, window end, exit
        a, b = snaps[0], snaps[1]
        span = max(b["elapsed_s"] - a["elapsed_s"], 1e-9)
        stats["window_rx_msgs_per_s"] = (b["rx_msgs"] - a["rx_msgs"]) / span
        stats["window_tx_frames_per_s"] = (b["tx_frames"] - a["tx_frames"]) / span
        stats["window_physics_hz"] = (b["physics_ticks"] - a["physics_ticks"]) / span
        stats["window_skipped_per_s"] = (b.get("telemetry_slots_skipped", 0) - a.get("telemetry_slots_skipped", 0)) / span
    dt = t1 - t0
    cpu = ((c1.user + c1.system) - (c0.user + c0.system)) / dt
    gcpu = ((g1.user + g1.system) - (g0.user + g0.system)) / dt
    return {"count": count, "fleet_cpu": cpu, "loadgen_cpu": gcpu, "lg": lg, "stats": stats, "stderr": ferr[-500:]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="10,50,250")
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--shared", action="store_true", help="fleet in shared-link mode (one socket)")
    ap.add_argument("--verbose", action="store_true", help="also print raw counters")
    ap.add_argument("--loadgen", nargs=4, metavar=("COUNT", "PORTS", "SECONDS", "WARMUP"))
    ap.add_argument("--quiet-unused", choices=("no", "yes", "both"), default="no",
                    help="turn off the streams the bridge never reads (yes), or measure both ways (both)")
    a = ap.parse_args()
    if a.loadgen:
        c, ports, sec, wu = a.loadgen
        loadgen(int(c), [int(p) for p in ports.split(",")], float(sec), float(wu), a.shared, a.quiet_unused == "yes")
        return 0
    import platform
    base_us = raw_pymavlink_us()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}")
    print(f"baseline: raw pymavlink encode LOCAL_POSITION_NED + decode SET_POSITION_TARGET_LOCAL_NED = {base_us:.1f} us "
          f"(-> one core could do {1e6 / base_us:,.0f} such pairs/s)")
    print(f"fleet: {POSITION_RATE:g} Hz position telemetry and {SETPOINT_RATE:g} Hz setpoints per vehicle, "
          f"{'shared link' if a.shared else 'per-vehicle ports'}, measuring {a.seconds:g} s\n")
    hdr = (f"{'N':>4} {'fleet CPU':>9} {'LPN Hz/veh':>10} {'min veh Hz':>10} {'frames/s':>9} {'sp sent/s':>9} "
           f"{'sp handled/s':>12} {'us CPU/msg':>10} {'x raw':>6} {'CPU/veh vs N=10':>15} {'late slots/s':>12} {'loadgen CPU':>11}")
    print(hdr)
    first_per_vehicle = None
    modes = {"no": [False], "yes": [True], "both": [False, True]}[a.quiet_unused]
    default_cpu = {}
    for n, quiet in [(int(x), q) for x in a.sizes.split(",") for q in modes]:
        r = run_size(n, a.seconds, a.shared, quiet)
        lg, st = r["lg"], r["stats"]
        sec = lg["seconds"]
        lpn_hz = lg["lpn"] / sec / n
        frames = lg["frames"] / sec
        sp_sent = lg["sent_sp"] / sec
        handled = st.get("window_rx_msgs_per_s", float("nan"))
        msgs = frames + sp_sent
        us_per_msg = r["fleet_cpu"] / msgs * 1e6 if msgs else float("nan")
        per_vehicle = r["fleet_cpu"] / n
        if first_per_vehicle is None:
            first_per_vehicle = per_vehicle
        print(f"{n:>4} {r['fleet_cpu'] * 100:>8.1f}% {lpn_hz:>10.1f} {lg['min_lpn_vehicle_hz']:>10.1f} {frames:>9.0f} "
              f"{sp_sent:>9.0f} {handled:>12.0f} {us_per_msg:>10.1f} {us_per_msg / (base_us / 2):>6.2f} "
              f"{per_vehicle / first_per_vehicle:>15.2f} {st.get('window_skipped_per_s', float('nan')):>12.0f} {r['loadgen_cpu'] * 100:>10.1f}%"
              + (" (unused streams off" + (f"; CPU x{r['fleet_cpu'] / default_cpu[n]:.2f} of the default streams)"
                                           if n in default_cpu else ")") if quiet else ""),
              flush=True)
        if not quiet:
            default_cpu[n] = r["fleet_cpu"]
        if a.verbose:
            print("  stats:", st, "loadgen:", lg)
        if st.get("internal_errors"):
            print("  fleet internal errors:", st["internal_errors"], r["stderr"])
    print("\nLPN = LOCAL_POSITION_NED received by the load generator; frames/s = all telemetry frames received;\n"
          "sp handled/s = messages the fleet delivered to vehicles in the window (its own counters);\n"
          "us CPU/msg = fleet CPU time per (telemetry frame sent + setpoint received); "
          "x raw = that / (raw pymavlink us per message = pair/2);\n"
          "late slots/s = telemetry messages skipped because the fleet's loop woke after their slot had passed\n"
          "(its process was busy or not scheduled; with fleet CPU well below 100 %, mostly the latter on a shared machine);\n"
          "load average now: "
          + " ".join(f"{x:.2f}" for x in os.getloadavg()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
