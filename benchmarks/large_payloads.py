"""How much memory a swarm keeps after a stranger puts large payloads on its keys (issue 28).

Starts `swarm up` (box, lockstep, until stopped) with a router on a free loopback port, measures the total
RSS of the launcher and its children, puts ``--count`` payloads of 1–10 MB (sizes cycled) on the swarm's keys
from a session of its own, waits until the run has gone on ``--settle`` ticks more, and measures again.

    python benchmarks/large_payloads.py [--count 81] [--robots 5]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
import uuid

import psutil
import zenoh

from swarm.net.session import Keys, ZenohOptions, free_tcp_port


def rss_by_process(pid: int) -> dict[str, int]:
    """The RSS of the launcher and of each of its children, by role."""
    proc = psutil.Process(pid)
    found = {}
    for p in [proc, *proc.children(recursive=True)]:
        argv = p.cmdline()
        role = next((a for a in argv if a in ("up", "coordinator", "world", "agent")), argv[-1])
        found[f"{role} {p.pid}"] = p.memory_info().rss
    return found


def wait_ticks(session: zenoh.Session, keys: Keys, more: int, timeout: float = 120.0) -> int:
    """Block until the swarm's env has advanced ``more`` ticks past the first one heard; the last tick."""
    import msgpack

    seen: list[int] = []
    sub = session.declare_subscriber(keys.env, lambda s: seen.append(msgpack.unpackb(s.payload.to_bytes())["tick"]))
    deadline = time.monotonic() + timeout
    try:
        while time.monotonic() < deadline:
            if seen and seen[-1] >= seen[0] + more:
                return seen[-1]
            time.sleep(0.05)  # poll interval
    finally:
        sub.undeclare()
    raise SystemExit(f"the swarm did not advance {more} ticks within {timeout:g} s")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--count", type=int, default=81)
    ap.add_argument("--robots", type=int, default=5)
    ap.add_argument("--settle", type=int, default=100)
    args = ap.parse_args()
    ns, endpoint = f"b{uuid.uuid4().hex[:8]}", f"tcp/127.0.0.1:{free_tcp_port()}"
    argv = [sys.executable, "-m", "swarm", "up", "--mission", "box", "--robots", str(args.robots), "--episodes", "0"]
    argv += ["--clock", "lockstep", "--namespace", ns, "--listen", endpoint, "--json"]
    up = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        keys = Keys(ns)
        with ZenohOptions("client", (endpoint,)).open(wait=300) as session:
            wait_ticks(session, keys, 100, timeout=300)
            before = rss_by_process(up.pid)
            targets = [keys.robot(i % args.robots, t) for i in range(args.robots) for t in ("state", "cmd", "odom")]
            targets += [keys.env, keys.behavior, keys.params, keys.status, keys.stop]
            sent = 0
            for k in range(args.count):
                size = (1 + k % 10) * 1_000_000
                session.put(targets[k % len(targets)], os.urandom(16) * (size // 16))
                sent += size
            wait_ticks(session, keys, args.settle)
            after = rss_by_process(up.pid)
        print(f"robots {args.robots}: sent {args.count} payloads, {sent / 1e6:.0f} MB in all")
        for name, rss in before.items():
            print(f"  {name:20s} {rss / 2**20:6.0f} → {after.get(name, 0) / 2**20:6.0f} MiB")
        b, a = sum(before.values()), sum(after.values())
        growth = 100 * (a - b) / b
        print(f"total RSS of the swarm: {b / 2**20:.0f} MiB before, {a / 2**20:.0f} MiB after ({growth:+.1f} %)")
    finally:
        up.terminate()
        try:
            up.wait(60)
        except subprocess.TimeoutExpired:
            up.kill()
            up.wait()


if __name__ == "__main__":
    main()
