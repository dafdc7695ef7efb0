"""Benchmark: the CPU a robot process spends before it can join a swarm (issue 29, item 4: ≤ 0.5 s).

    python benchmarks/robot_start.py [--runs 3]

A Zenoh router on a free loopback port in this process, no swarm behind it; then,
one after another, robot processes that connect to it and ask for the run: the
``swarm agent --id 0`` a user types, the child ``swarm up`` starts (``python -P -m
swarm.launcher.child agent``, where this tree has one), and a bare program that
imports numpy and zenoh, opens a peer session and asks once. The router's session
holds a queryable on the run's key that answers nothing: when it hears a process's
first query, the process's CPU (user + system, every thread, psutil) is read — what
it spent to import, open its session and ask for the run (it waits for the answer
then, spending nothing). Building its robot from the run adds about 5 ms
(interpreted laws, a team of up to ``emulator.interpreted_laws``). Prints a JSON
line per entry point and run, with its RSS then. Run it with each tree's Python from
outside both trees for a side-by-side figure.

(Until 2026-12-24 the figure was read once the process's CPU had not moved by 5 ms
for a second; a process that asks again every 0.05 s spends more than that on a
slow machine's zenoh and never settled.)
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import subprocess
import sys
import threading
import time

import psutil
import zenoh

from swarm.net.session import free_tcp_port

# What any robot process must do before it can ask for the run, with nothing of swarm: the floor of the figure.
BARE = """
import json, sys, time
import numpy, zenoh
config = zenoh.Config()
config.insert_json5("mode", '"peer"')
config.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
config.insert_json5("scouting/multicast/enabled", "false")
session = zenoh.open(config)
list(session.get("startbench/coord/run", timeout=1.0))
time.sleep(600)
"""
KEY = "startbench/coord/run"  # swarm.net.session.Keys("startbench").run: where every entry asks


def cpu_when_asked(argv: list[str], asked: threading.Event, limit: float = 60.0) -> tuple[float, float]:
    """Start ``argv``; its CPU (s) and RSS (MB) when its first query for the run is heard; then stop it."""
    asked.clear()
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    watched = psutil.Process(proc.pid)
    try:
        deadline = time.monotonic() + limit
        while not asked.wait(timeout=0.05):
            if proc.poll() is not None:
                raise SystemExit(f"{argv} exited: {proc.stderr.read().decode() if proc.stderr else ''}")
            if time.monotonic() > deadline:
                raise SystemExit(f"{argv} did not ask for the run within {limit} s")
        times = watched.cpu_times()
        return times.user + times.system, watched.memory_info().rss / 2**20
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    args = parser.parse_args()
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    config = zenoh.Config()
    config.insert_json5("mode", '"router"')
    config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    common = ["--connect", endpoint, "--namespace", "startbench", "--wait", "60"]
    entries = {"swarm agent": [sys.executable, "-P", "-m", "swarm", "agent", "--id", "0", *common]}
    entries["bare: numpy + zenoh, a peer session and a query"] = [sys.executable, "-P", "-c", BARE, endpoint]
    if importlib.util.find_spec("swarm.launcher.child") is not None:
        child = [sys.executable, "-P", "-m", "swarm.launcher.child", "agent", "--mode", "peer", "--ids", "0"]
        entries["swarm up's child"] = [*child, *common]
    asked = threading.Event()
    with zenoh.open(config) as session:
        # Heard, never answered: the asker keeps waiting (and asking), spending nothing this reads.
        session.declare_queryable(KEY, lambda query: asked.set())
        for name, argv in entries.items():
            for run in range(args.runs):
                cpu, rss = cpu_when_asked(argv, asked)
                print(json.dumps({"entry": name, "run": run, "cpu_s": round(cpu, 3), "rss_mb": round(rss, 1)}))


if __name__ == "__main__":
    main()
