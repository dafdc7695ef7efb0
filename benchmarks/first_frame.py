"""Benchmark: `swarm up` from the command to the live view's first frame of the world (a script, not a test).

Starts ``swarm up --robots N --mission M --episodes 1`` on a pseudo-terminal (so that the live view draws, at
160 × 50) in a fresh folder, and times the command until the frame shows the world's health line (the first
frame with the robots in it); then stops the swarm with Ctrl-C. ``--cold`` first deletes the compiled laws'
cache (as on a fresh install: the first run compiles them, about 4 s of CPU).

    python benchmarks/first_frame.py [--missions box convoy search] [--robots 5] [--repeat 2] [--cold] [-- ARGS]

ARGS after ``--`` go to ``swarm up`` as they are (e.g. ``--policy FILE``, to time a tree without shipped policies).
"""

from __future__ import annotations

import argparse
import fcntl
import os
import pty
import select
import signal
import struct
import subprocess
import sys
import tempfile
import termios
import time
from pathlib import Path

import swarm

FRAME = b"breaches"  # in every form of the live view's health line with the world's figures (not in its wait)
TIMEOUT = 300.0  # s


def clear_compiled() -> int:
    """Delete numba's cache of swarm.kernels beside it; how many files."""
    cache = Path(swarm.__file__).parent / "__pycache__"
    files = list(cache.glob("kernels.*.nbi")) + list(cache.glob("kernels.*.nbc"))
    for f in files:
        f.unlink()
    return len(files)


def first_frame(mission: str, robots: int, extra: list[str]) -> float:
    """Seconds from starting the command to its first frame with the world in it."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 50, 160, 0, 0))
    argv = [
        sys.executable,
        "-m",
        "swarm",
        "up",
        "--robots",
        str(robots),
        "--mission",
        mission,
        "--episodes",
        "1",
        *extra,
    ]
    with tempfile.TemporaryDirectory() as where:
        start = time.monotonic()
        proc = subprocess.Popen(argv, stdin=slave, stdout=slave, stderr=slave, cwd=where, start_new_session=True)
        os.close(slave)
        seen, elapsed = b"", float("nan")
        try:
            while time.monotonic() - start < TIMEOUT:
                ready, _, _ = select.select([master], [], [], 1.0)
                if ready:
                    try:
                        seen += os.read(master, 65536)
                    except OSError:
                        break
                    if FRAME in seen:
                        elapsed = time.monotonic() - start
                        break
                if proc.poll() is not None:
                    break
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
            os.close(master)
    if elapsed != elapsed:
        tail = seen.decode("utf-8", "replace")[-400:]
        raise SystemExit(f"first_frame.py: {mission}: no frame with the world within {TIMEOUT:.0f} s:\n{tail}")
    return elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--missions", nargs="+", default=["box", "convoy", "search"])
    parser.add_argument("--robots", type=int, default=5)
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--cold", action="store_true", help="delete the compiled laws' cache before each run")
    parser.add_argument("extra", nargs="*", help="more arguments for swarm up (after --)")
    args = parser.parse_args()
    print(f"| mission | robots | {'cold cache' if args.cold else 'warm cache'}: command → first frame, s |")
    print("|---|---:|---|")
    for mission in args.missions:
        times = []
        for _ in range(args.repeat):
            if args.cold:
                clear_compiled()
            times.append(first_frame(mission, args.robots, args.extra))
        print(f"| {mission} | {args.robots} | {', '.join(f'{t:.1f}' for t in times)} |", flush=True)


if __name__ == "__main__":
    main()
