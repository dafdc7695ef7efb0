"""Benchmark (a script, not a test): what a bare zenoh router keeps after forwarding large payloads, nothing of swarm.

A router process (mmap threshold held at 128 kB, ``malloc_trim`` every second, as swarm's processes do), one
subscriber client that drops what it gets, and a client that puts 81 payloads of 1–10 MB; the router's RSS before
and after (issue 28's memory row).

    python benchmarks/bare_router_memory.py
"""

from __future__ import annotations

import ctypes
import os
import subprocess
import sys
import time

import psutil
import zenoh

ENDPOINT = "tcp/127.0.0.1:47999"


def config(mode: str, listen: bool = False) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", f'"{mode}"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints" if listen else "connect/endpoints", f'["{ENDPOINT}"]')
    return conf


def router() -> None:
    libc = ctypes.CDLL("libc.so.6")
    libc.mallopt(-3, 128 * 1024)  # M_MMAP_THRESHOLD held fixed
    session = zenoh.open(config("router", listen=True))
    while session is not None:
        time.sleep(1.0)  # the trim's period
        libc.malloc_trim(0)


def subscriber() -> None:
    session = zenoh.open(config("client"))
    session.declare_subscriber("k/**", lambda sample: None)
    time.sleep(60)  # killed by the parent long before


def main() -> None:
    started = [subprocess.Popen([sys.executable, __file__, role]) for role in ("router", "sub")]
    time.sleep(3.0)  # a benchmark's settle time: both up
    rss = lambda: psutil.Process(started[0].pid).memory_info().rss / 2**20  # noqa: E731
    before = rss()
    client = zenoh.open(config("client"))
    for k in range(81):
        client.put(f"k/{k % 19}", os.urandom(16) * ((1 + k % 10) * 1_000_000 // 16))
    time.sleep(4.0)  # two of the router's trims
    print(f"bare router RSS {before:.0f} -> {rss():.0f} MiB")
    for proc in started:
        proc.kill()
        proc.wait()


if __name__ == "__main__":
    {"router": router, "sub": subscriber}.get(sys.argv[1] if len(sys.argv) > 1 else "", main)()
