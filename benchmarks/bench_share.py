"""Benchmark of the shard data plane (gcs/bridge/share.py, issue 12): Zenoh between two processes.

Two shards A and B, each owning N agents (N = 25, 125, 250), each publishing every agent's shared
state (schema 1, n = 4: 113-byte payloads, or 92 bytes per record in a batch) at 20 Hz and
receiving the other's, on tcp/127.0.0.1 with multicast scouting off; once with one key and put per
agent (``tvgf/<mission>/agent/<name>``), once with one batch per shard and tick
(``Share(batch=True)``). Per N, one pair of processes runs two phases on one schedule (ticks at the
same instants in both):

* latency: between ticks the receiver polls ``Share.drain`` every 0.5 ms; a sample's latency is the
  poll time at which it is first seen minus its stamp, ``time.monotonic`` at the start of the
  sender's tick (the clock is system-wide, so the processes share it): the burst of N puts and the
  receiver's N callbacks and decodes are inside it, as they are in the age of the data a controller
  uses. The polling adds up to 0.5 ms (plus scheduling).
* CPU: ``drain`` once per tick, as the bridge's tick will; CPU of the whole process (every thread,
  Zenoh's runtime included: ``time.process_time``) over the phase's wall time, and the age of the
  newest remote state at each tick's drain (what the controller would use: up to one period
  + latency).

Baseline in the same run: a plain UDP socket pair (127.0.0.1, the same codec, the same N datagrams
per tick at 20 Hz). Latency: A sends its N as a burst stamped at the burst's start, B (blocking
``recvfrom``) takes the same one-way figure and echoes each datagram at once, A reads the echoes
(the round trip, from the burst's start, is printed too). CPU: both sides send N per tick and read
what came once per tick (non-blocking).

    python3 benchmarks/bench_share.py [--sizes 25,125,250] [--latency-s 4] [--cpu-s 6] [--repeat 2] [--express]

Prints two lines per N and round, then the medians and the ratios (Zenoh / UDP); the figures are in
docs/sharding.md. ``--express``: Zenoh publishers that skip batching (measured: no better here).
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gcs.bridge.share import Partition, Share, decode, encode_agent  # noqa: E402
from gcs.core.protocol import Shared  # noqa: E402

RATE = 20.0
DT = 1.0 / RATE
N_STATE = 4


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pct(a, q):
    return float(np.percentile(a, q)) * 1e3 if len(a) else float("nan")


def _sleep_until(t_abs: float) -> None:
    d = t_abs - time.monotonic()
    if d > 0:
        time.sleep(d)


# ------------------------------------------------------------------------------------------ zenoh shard
def zenoh_worker(cfg: dict) -> dict:
    N, role = cfg["n"], cfg["role"]
    names = [f"a{i}" for i in range(2 * N)]
    owner = {a: ("A" if i < N else "B") for i, a in enumerate(names)}
    part = Partition(("A", "B"), owner)
    mine = range(0, N) if role == "A" else range(N, 2 * N)
    other = np.array(list(range(N, 2 * N) if role == "A" else range(0, N)))
    rng = np.random.default_rng(1)
    P, V = rng.normal(0, 10, (2 * N, 3)), rng.normal(0, 1, (2 * N, 3))
    Z = rng.normal(0, 1, (2 * N, N_STATE))
    import asyncio
    with Share("bench", role, part, names, N_STATE, listen=cfg["listen"], connect=cfg["connect"],
               express=cfg.get("express", False), batch=cfg.get("batch", False)) as share:
        asyncio.run(share.barrier("connected", 30.0))
        start = cfg["start"]
        k_lat, k_cpu = int(cfg["latency_s"] * RATE), int(cfg["cpu_s"] * RATE)
        lat, age, overruns = [], [], 0
        last = np.full(2 * N, np.nan)
        cpu0 = wall0 = None
        for k in range(k_lat + k_cpu):
            t_tick = start + k * DT
            if time.monotonic() > t_tick + DT:
                overruns += 1
                continue
            _sleep_until(t_tick)
            if k >= k_lat and cpu0 is None:     # the first tick of the CPU phase that runs
                cpu0, wall0 = time.process_time(), time.monotonic()
            now = time.monotonic()
            shared = {i: Shared(Z[i], now) for i in mine}
            if k >= k_lat:                      # CPU phase: one drain per tick, as the bridge's tick
                rs = share.drain(time.monotonic())
                st = rs.stamp[other]
                ok = ~np.isnan(st)
                age.extend((now - st[ok]).tolist())
            share.publish(shared, P, V)
            if k < k_lat:                       # latency phase: poll until the next tick
                while time.monotonic() < t_tick + DT - 0.001:
                    rs = share.drain(time.monotonic())
                    t_seen = time.monotonic()
                    st = rs.stamp[other]
                    new = ~np.isnan(st) & (st != last[other])
                    if new.any():
                        lat.extend((t_seen - st[new]).tolist())
                        last[other[new]] = st[new]
                    time.sleep(0.0005)
        cpu = time.process_time() - cpu0
        wall = time.monotonic() - wall0
        c = share.counters()
    warm = int(2 * N)                           # the first tick's samples (connection warm-up) left out
    return {"lat_p50_ms": _pct(lat[warm:], 50), "lat_p99_ms": _pct(lat[warm:], 99), "lat_n": len(lat) - warm,
            "age_p50_ms": _pct(age, 50), "age_p99_ms": _pct(age, 99), "cpu_core": cpu / wall,
            "overruns": overruns, "counters": c}


# ------------------------------------------------------------------------------------------ udp baseline
def udp_worker(cfg: dict) -> dict:
    N, role = cfg["n"], cfg["role"]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    sock.bind(("127.0.0.1", cfg["port"]))
    peer = ("127.0.0.1", cfg["peer"])
    rng = np.random.default_rng(1)
    Z, P, V = rng.normal(0, 1, (N, N_STATE)), rng.normal(0, 10, (N, 3)), rng.normal(0, 1, (N, 3))
    start = cfg["start"]
    k_lat, k_cpu = int(cfg["latency_s"] * RATE), int(cfg["cpu_s"] * RATE)
    rtt, oneway, seq = [], [], 0
    cpu0 = wall0 = None
    for k in range(k_lat + k_cpu):
        t_tick = start + k * DT
        if k == k_lat:
            sock.setblocking(False)
            cpu0, wall0 = time.process_time(), time.monotonic()
        if k < k_lat:
            if role == "A":                      # send N (a burst, as a shard's tick), read the N echoes
                _sleep_until(t_tick)
                sock.settimeout(1.0)
                t_send = time.monotonic()        # one stamp for the tick's burst, as the Zenoh shard's
                for i in range(N):
                    seq += 1
                    sock.sendto(encode_agent("A", 1, seq, t_send, Z[i], P[i], V[i]), peer)
                for i in range(N):
                    try:
                        data = sock.recv(2048)
                    except socket.timeout:
                        break
                    rtt.append(time.monotonic() - decode(data, N_STATE).stamp)
            else:                                # echo everything until the latency phase is over
                sock.settimeout(0.01)
                while time.monotonic() < start + k_lat * DT:
                    try:
                        data, addr = sock.recvfrom(2048)
                    except socket.timeout:
                        continue
                    oneway.append(time.monotonic() - decode(data, N_STATE).stamp)
                    sock.sendto(data, addr)
                _sleep_until(start + k_lat * DT)
                continue
            continue
        _sleep_until(t_tick)
        while True:                              # CPU phase: read what came, once per tick
            try:
                data = sock.recv(2048)
            except BlockingIOError:
                break
            decode(data, N_STATE)
        for i in range(N):
            seq += 1
            sock.sendto(encode_agent(role, 1, seq, time.monotonic(), Z[i], P[i], V[i]), peer)
    cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
    sock.close()
    return {"rtt_p50_ms": _pct(rtt, 50), "rtt_p99_ms": _pct(rtt, 99), "rtt_n": len(rtt), "cpu_core": cpu / wall,
            "oneway_p50_ms": _pct(oneway, 50), "oneway_p99_ms": _pct(oneway, 99), "oneway_n": len(oneway)}


# ------------------------------------------------------------------------------------------ the driver
def _pair(kind: str, cfgs: list[dict]) -> list[dict]:
    procs = [subprocess.Popen([sys.executable, __file__, "--worker", kind, json.dumps(c)], stdout=subprocess.PIPE,
                              text=True, cwd=str(ROOT), env={**os.environ, "OMP_NUM_THREADS": "1"}) for c in cfgs]
    outs = []
    for p in procs:
        out, _ = p.communicate(timeout=120)
        if p.returncode != 0:
            raise SystemExit(f"{kind} worker failed ({p.returncode})")
        outs.append(json.loads(out.strip().splitlines()[-1]))
    return outs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="25,125,250")
    ap.add_argument("--latency-s", type=float, default=4.0)
    ap.add_argument("--cpu-s", type=float, default=6.0)
    ap.add_argument("--repeat", type=int, default=2, help="rounds over the sizes (the summary takes medians)")
    ap.add_argument("--express", action="store_true", help="Zenoh express publishers (no batching)")
    ap.add_argument("--worker", nargs=2, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.worker:
        kind, cfg = a.worker[0], json.loads(a.worker[1])
        print(json.dumps((zenoh_worker if kind == "zenoh" else udp_worker)(cfg)), flush=True)
        return
    print(f"bench_share: 2 shards at {RATE:g} Hz, n = {N_STATE}, express {a.express}; load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    rows: dict[int, list] = {}
    for rep in range(a.repeat):              # Zenoh and UDP interleaved, each size once per round
        for N in [int(x) for x in a.sizes.split(",")]:
            rows.setdefault(N, []).append(_one(N, a, rep))
    print(f"summary, median of {a.repeat} rounds; latency one-way p50/p99 ms, CPU core per shard (process), "
          "us per vehicle-update; ratios against UDP:")
    for N, rs in rows.items():
        m = np.median(np.array(rs), axis=0)
        u50, u99, ucpu = m[6], m[7], m[8]
        print(f"  N={N:4d}  UDP {u50:6.2f}/{u99:6.2f} ms {ucpu:.3f} core ({ucpu / (N * RATE) * 1e6:5.1f} us)")
        for label, (p50, p99, cpu) in (("per-agent", m[0:3]), ("batch", m[3:6])):
            us = cpu / (N * RATE) * 1e6
            print(f"          zenoh {label:9s} {p50:6.2f}/{p99:6.2f} ms {cpu:.3f} core ({us:5.1f} us)"
                  f"  ratio {p50 / u50:.1f} x / {p99 / u99:.1f} x, CPU {cpu / ucpu:.1f} x")
    print(f"load average at the end {os.getloadavg()[0]:.1f}")


def _one(N: int, a, rep: int) -> tuple:
    common = {"n": N, "latency_s": a.latency_s, "cpu_s": a.cpu_s, "express": a.express}
    z = {}
    for batch in (False, True):             # per-agent keys, then one batch per shard and tick
        port = _port()
        common["start"] = time.monotonic() + 8.0     # imports, session, barrier
        z[batch] = _pair("zenoh", [{**common, "batch": batch, "role": "A", "listen": [f"tcp/127.0.0.1:{port}"],
                                    "connect": []},
                                   {**common, "batch": batch, "role": "B", "listen": [],
                                    "connect": [f"tcp/127.0.0.1:{port}"]}])
    pa, pb = _port(), _port()
    common["start"] = time.monotonic() + 2.0
    ua, ub = _pair("udp", [{**common, "role": "A", "port": pa, "peer": pb},
                           {**common, "role": "B", "port": pb, "peer": pa}])
    u_cpu = (ua["cpu_core"] + ub["cpu_core"]) / 2
    u50, u99 = ub["oneway_p50_ms"], ub["oneway_p99_ms"]
    out = []
    for batch, (za, zb) in z.items():
        z_p50 = (za["lat_p50_ms"] + zb["lat_p50_ms"]) / 2
        z_p99 = max(za["lat_p99_ms"], zb["lat_p99_ms"])
        z_cpu = (za["cpu_core"] + zb["cpu_core"]) / 2
        lost = za["counters"]["lost"] + zb["counters"]["lost"]
        dropped = {k: za["counters"]["dropped"].get(k, 0) + zb["counters"]["dropped"].get(k, 0)
                   for k in set(za["counters"]["dropped"]) | set(zb["counters"]["dropped"])}
        print(f"[{rep}] N={N:4d}/shard  zenoh {'batch    ' if batch else 'per-agent'} one-way p50 {z_p50:6.2f} ms "
              f"p99 {z_p99:6.2f} ms (n={za['lat_n'] + zb['lat_n']}) | age at the tick p50 {za['age_p50_ms']:.1f} p99 "
              f"{max(za['age_p99_ms'], zb['age_p99_ms']):.1f} ms | CPU {z_cpu:.3f} core/shard "
              f"({z_cpu / (N * RATE) * 1e6:.1f} us per vehicle-update) | lost {lost} dropped {dropped} "
              f"overruns {za['overruns'] + zb['overruns']}")
        out += [z_p50, z_p99, z_cpu]
    print(f"                  UDP one-way             p50 {u50:6.2f} ms p99 {u99:6.2f} ms (n={ub['oneway_n']}; "
          f"round trip p50 {ua['rtt_p50_ms']:.2f} p99 {ua['rtt_p99_ms']:.2f}) | CPU {u_cpu:.3f} core/process "
          f"({u_cpu / (N * RATE) * 1e6:.1f} us per vehicle-update); load average {os.getloadavg()[0]:.1f}")
    return tuple(out) + (u50, u99, u_cpu)


if __name__ == "__main__":
    main()
