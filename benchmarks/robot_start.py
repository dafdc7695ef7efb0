"""Benchmark: the CPU a robot process spends before it can join a swarm (issue 29, item 4: ≤ 0.5 s).

    python benchmarks/robot_start.py [--runs 3]

A Zenoh router on a free loopback port in this process, no swarm behind it; then,
one after another, robot processes that connect to it and wait for the run (which
never comes): the ``swarm agent --id 0`` a user types, the child ``swarm up``
starts (``python -P -m swarm.launcher.child agent``, where this tree has one), and
a bare program that imports numpy and zenoh, opens a peer session and asks once. Each
one's CPU (user + system, every thread, psutil) is read every 0.05 s until it has
not moved by 5 ms for a second: what it spent to import, open its session and ask
for the run. Building its robot from the run adds about 5 ms (interpreted laws, a
team of up to ``emulator.interpreted_laws``). Prints a JSON line per entry point
and run, with its RSS then. Run it with each tree's Python from outside both trees
for a side-by-side figure.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import subprocess
import sys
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
STILL = 0.005  # s of CPU: a process that moved less than this in a second is waiting
QUIET = 1.0  # s


def settled_cpu(argv: list[str], limit: float = 60.0) -> tuple[float, float]:
    """Start ``argv``; its CPU (s) and RSS (MB) once it is waiting; then stop it."""
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    watched = psutil.Process(proc.pid)
    try:
        last, still_since, deadline = -1.0, time.monotonic(), time.monotonic() + limit
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                raise SystemExit(f"{argv} exited: {proc.stderr.read().decode() if proc.stderr else ''}")
            times = watched.cpu_times()
            cpu = times.user + times.system
            if cpu - last > STILL:
                last, still_since = cpu, time.monotonic()
            elif time.monotonic() - still_since > QUIET:
                return cpu, watched.memory_info().rss / 2**20
            time.sleep(0.05)
        raise SystemExit(f"{argv} never settled within {limit} s")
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
    with zenoh.open(config):
        for name, argv in entries.items():
            for run in range(args.runs):
                cpu, rss = settled_cpu(argv)
                print(json.dumps({"entry": name, "run": run, "cpu_s": round(cpu, 3), "rss_mb": round(rss, 1)}))


if __name__ == "__main__":
    main()
