"""Fly one follower next to its autopilot: ``tvgf agent``, the onboard agent of a sharded flight (issue 12).

``tvgf agent MISSION --agent F6 --shards "A=G1,G3;B=G2;F6=@onboard" --connect URL --share-connect
tcp/127.0.0.1:7447`` runs follower F6's protocol (6) (the same ``AgentController`` /
``FormationLoop`` as ``tvgf fly``) on a companion computer: it connects to that one vehicle, shares
F6's z = x - h on ``tvgf/<mission>/agent/F6`` and takes its in-neighbours' from the shards over
Zenoh, applies the same stale rule and runtime safety filter (the other vehicles' shared positions
and velocities as obstacles), passes the same phase barriers, starts at the common t0 and writes
its own run folder, which ``tvgf report`` merges with the shards' (docs/agent.md).

It is ``tvgf fly --shard F6`` with the options of ``tvgf fly`` (the same parser,
:func:`gcs.cli.fly.add_arguments` with ``agent=True``): the partition must name the agent
``F6=@onboard``, and every process of the flight must be given the same ``--shards`` (a mismatch
found in the phase samples aborts at the first barrier). Exit status as ``tvgf fly``: 0 formation
reached and the vehicle confirmed landed (or held), 1 preflight failed / aborted / not reached,
2 bad input, 130 interrupted.
"""
from __future__ import annotations

import argparse

from gcs.cli import fly as _fly


def add_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    return _fly.add_arguments(p, agent=True)


def run(args) -> int:
    return _fly.run(args)
