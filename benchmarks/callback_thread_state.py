"""What a message costs delivered to a Python callback on zenoh's own thread, with and without its thread state kept.

    python benchmarks/callback_thread_state.py [--messages 20000]

A bare pair of zenoh sessions on loopback, nothing of swarm's: one puts small
payloads in bursts of four (a tick's messages), the other takes them with a
callback on zenoh's receiving thread (``Callback(cb, indirect=False)``, as every
swarm subscription does). zenoh-python takes the GIL for each call with
``PyGILState_Ensure``; on a thread Python did not start that makes a Python thread
state and deletes it again per message. "kept" calls ``PyGILState_Ensure`` once
more on each such thread, never released (what ``swarm.net.session.keep_thread_state``
does). Prints the CPU per message (both sessions: the put and the receive), each
way, alternated three times, each in a process of its own (zenoh's threads outlive
a session: once kept, a thread state stays kept).
"""

from __future__ import annotations

import argparse
import ctypes
import resource
import socket
import subprocess
import sys
import threading
import time

import zenoh


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def session(**endpoints: str) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    for name, endpoint in endpoints.items():
        conf.insert_json5(f"{name}/endpoints", f'["{endpoint}"]')
    return zenoh.open(conf)


def cpu_per_message(keep: bool, messages: int) -> float:
    """CPU µs per message, put and received, with the callback's thread state kept or not."""
    got: list[int] = []
    kept: set[int] = set()

    def callback(sample: zenoh.Sample) -> None:
        if keep and threading.get_ident() not in kept:
            kept.add(threading.get_ident())
            ctypes.pythonapi.PyGILState_Ensure()
        got.append(1)

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    a = session(listen=endpoint)
    b = session(connect=endpoint)
    sub = b.declare_subscriber("bench/x", zenoh.handlers.Callback(callback, indirect=False))
    pub = a.declare_publisher("bench/x")
    deadline = time.monotonic() + 10
    while not got and time.monotonic() < deadline:  # the subscription has reached the publisher
        pub.put(b"warm")
        time.sleep(0.01)
    got.clear()
    before, t0 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
    for k in range(messages):
        pub.put(b"x" * 60)
        if k % 4 == 3:
            time.sleep(0.0002)  # bursts of four
    while len(got) < messages and time.monotonic() - t0 < 60:
        time.sleep(0.01)
    after = resource.getrusage(resource.RUSAGE_SELF)
    cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    sub.undeclare()
    b.close()
    a.close()
    return cpu / max(len(got), 1) * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=20000)
    parser.add_argument("--keep", choices=("yes", "no"), default=None, help="(one measurement, in this process)")
    args = parser.parse_args()
    if args.keep is not None:
        print(f"{cpu_per_message(args.keep == 'yes', args.messages):.1f}")
        return
    for _ in range(3):
        for keep in ("no", "yes"):
            argv = [sys.executable, __file__, "--messages", str(args.messages), "--keep", keep]
            cpu = subprocess.run(argv, check=True, capture_output=True, text=True).stdout.strip()
            print(f"{'kept' if keep == 'yes' else 'made and deleted per message'}: {cpu} µs CPU a message")


if __name__ == "__main__":
    main()
