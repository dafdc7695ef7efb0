"""Where a robot-tick's CPU goes: per process kind and team size, CPU per robot-tick, split by what it is spent on.

    python benchmarks/robot_tick.py [--robots 5 20] [--per-process 1] [--seconds 15] [--clock lockstep]
        [--flame docs/]

For each N it starts `swarm up` (box, a briefly trained policy) and, after a
warm-up, measures for ``--seconds`` every process of the swarm: its CPU time
(all threads, psutil) divided by the robot-ticks of the window, split by thread
(the Python threads, and zenoh's own runtime threads) and, for one process of
each kind, by what the Python code was doing (py-spy samples at 250 Hz, without
pausing it): the control law, decoding and checking payloads, encoding, zenoh's
put, the node's other logic, the delivery of a message to the node (zenoh's
callback into Python, the mailbox), and the rest. The CPU no sample of Python
accounts for is zenoh's Rust runtime (its network threads, and the GIL's
hand-offs). It prints one JSON line per N and kind, and with ``--flame DIR``
writes one flame graph per kind (``DIR/flame-<kind>.svg``) and its collapsed
stacks (``DIR/stacks-<kind>.txt``), of the last N measured.

Also the memory of each robot process: RSS, USS (its own pages) and what its RSS
is made of (shared libraries by name, the heap and anonymous memory).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter, defaultdict
from pathlib import Path

import psutil

from swarm.net.session import Keys, ZenohOptions, free_tcp_port

SWARM = [sys.executable, "-P", "-m", "swarm"]
RATE = 250  # py-spy samples a second
# What a Python stack is doing, by the first of these found in it (from the leaf up): (category, marker).
CATEGORIES = (
    ("control law", "robots_control"),  # (the robots of a process together)
    ("control law", "robots_speeds"),
    ("control law", "robot_control"),  # (the layout before: one robot at a time)
    ("control law", "robot_speeds"),
    ("decode and checks", "wire.py"),
    ("zenoh put", "put (swarm/net/session.py"),
    ("node logic", "swarm/nodes/"),
    ("node logic", "world/__init__"),
    ("node logic", "coordinator/__init__"),
    ("node logic", "agents/__init__"),
    ("delivery to Python", "swarm/net/session.py"),
    ("delivery to Python", "swarm/net/process.py"),
)


def kind_of(proc: psutil.Process) -> str | None:
    """The swarm role a child process plays, from its command line."""
    argv = proc.cmdline()
    for role in ("agent", "world", "coordinator"):
        if role in argv[3:5]:
            return "robot" if role == "agent" else role
    return None


def thread_cpu(proc: psutil.Process) -> dict[str, float]:
    """CPU seconds so far of each thread of ``proc``, summed by thread name (digits dropped: rx-0, rx-1 → rx-)."""
    out: dict[str, float] = defaultdict(float)
    for t in proc.threads():
        try:
            name = Path(f"/proc/{proc.pid}/task/{t.id}/comm").read_text().strip()
        except OSError:
            continue
        out[name.rstrip("0123456789")] += t.user_time + t.system_time
    return out


def memory(proc: psutil.Process) -> dict:
    """RSS and USS (MB) and the RSS of each kind of mapping (MB), largest first."""
    groups: Counter[str] = Counter()
    current = ""
    for line in Path(f"/proc/{proc.pid}/smaps").read_text().splitlines():
        fields = line.split()
        if not fields[0].endswith(":"):  # a mapping's header: address perms offset dev inode [path]
            path = fields[5] if len(fields) > 5 else "[anonymous]"
            current = group_of(path)
        elif fields[0] == "Rss:":
            groups[current] += int(fields[1]) / 1024
    info = proc.memory_full_info()
    return {
        "rss_mb": info.rss / 2**20,
        "uss_mb": info.uss / 2**20,
        "rss_by_mapping_mb": {k: round(v, 1) for k, v in groups.most_common(8)},
    }


def group_of(path: str) -> str:
    name = Path(path).name
    for marker, group in (
        ("zenoh", "zenoh (Rust library)"),
        ("numpy", "numpy and its BLAS"),
        ("openblas", "numpy and its BLAS"),
        ("libpython", "python"),
        ("python3", "python"),
        ("msgpack", "msgpack"),
    ):
        if marker in path:
            return group
    if path in ("[heap]", "[anonymous]") or path.startswith("[anon"):
        return "heap and anonymous"
    if path.startswith("["):
        return path
    return name if name.endswith(".so") or ".so." in name else "other files"


def categorise(raw: Path) -> tuple[Counter[str], int]:
    """py-spy's raw (collapsed) stacks as samples per category; and the samples in all."""
    counts: Counter[str] = Counter()
    total = 0
    for line in raw.read_text().splitlines():
        stack, _, n = line.rpartition(" ")
        frames = stack.split(";")[::-1]  # leaf first
        total += int(n)
        for category, marker in CATEGORIES:
            if any(marker in f for f in frames):
                counts[category] += int(n)
                break
        else:
            counts["other Python"] += int(n)
    return counts, total


def train(robots: int, work: Path) -> Path:
    path = work / f"box{robots}.json"
    subprocess.run(
        [*SWARM, "train", "--mission", "box", "--robots", str(robots), "--episodes", "50", "--out", str(path)],
        check=True,
        capture_output=True,
    )
    return path


def measure(robots: int, per_process: int, seconds: float, clock: str, flame: Path | None, work: Path) -> list[dict]:
    policy = train(robots, work)
    port, ns = free_tcp_port(), f"tick{os.getpid()}{robots}"
    up = subprocess.Popen(
        [*SWARM, "up", "--policy", str(policy), "--clock", clock, "--namespace", ns]
        + ["--listen", f"tcp/127.0.0.1:{port}", "--robots-per-process", str(per_process), "--json"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
    )
    ticks = [0]
    lock = threading.Lock()

    def count(_sample) -> None:
        with lock:
            ticks[0] += 1

    try:
        with ZenohOptions("peer", (f"tcp/127.0.0.1:{port}",)).open(wait=30) as session:
            session.declare_subscriber(Keys(ns).env, count)
            deadline = time.monotonic() + 60
            while ticks[0] < 50:  # warm-up: the swarm is up and ticking
                if time.monotonic() > deadline or up.poll() is not None:
                    raise SystemExit(f"the swarm did not start: {up.stderr.read().decode() if up.stderr else ''}")
                time.sleep(0.1)
            time.sleep(2.0)
            procs = {p.pid: p for p in psutil.Process(up.pid).children(recursive=True) if kind_of(p)}
            kinds = {pid: kind_of(p) for pid, p in procs.items()}
            spies = []
            if flame is not None:
                for kind in ("robot", "world", "coordinator"):
                    pid = min(p for p, k in kinds.items() if k == kind)
                    outputs = (("raw", flame / f"stacks-{kind}.txt"), ("flamegraph", flame / f"flame-{kind}.svg"))
                    for fmt, out in outputs:
                        spies.append(
                            subprocess.Popen(
                                ["py-spy", "record", "--pid", str(pid), "--duration", str(int(seconds)), "--gil"]
                                + ["--rate", str(RATE), "--nonblocking", "--format", fmt, "--output", str(out)],
                                stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL,
                            )
                        )
            before = {pid: thread_cpu(p) for pid, p in procs.items()}
            with lock:
                t0 = ticks[0]
            start = time.monotonic()
            time.sleep(seconds)
            after = {pid: thread_cpu(p) for pid, p in procs.items()}
            with lock:
                t1 = ticks[0]
            elapsed = time.monotonic() - start
            mem = {pid: memory(p) for pid, p in procs.items() if kinds[pid] == "robot"}
            for spy in spies:
                spy.wait(timeout=seconds + 30)
    finally:
        up.send_signal(signal.SIGINT)
        try:
            up.wait(timeout=30)
        except subprocess.TimeoutExpired:
            up.kill()
            up.wait()
    robot_ticks = (t1 - t0) * robots
    rows = []
    for kind in ("robot", "world", "coordinator"):
        pids = [p for p, k in kinds.items() if k == kind]
        threads: Counter[str] = Counter()
        for pid in pids:
            for name, cpu in after[pid].items():
                threads[name] += cpu - before[pid].get(name, 0.0)
        cpu = sum(threads.values())
        row = {
            "robots": robots,
            "clock": clock,
            "kind": kind,
            "processes": len(pids),
            "ticks_per_s": (t1 - t0) / elapsed,
            "cpu_ms_per_robot_tick": 1e3 * cpu / robot_ticks,
            "threads_ms_per_robot_tick": {k: round(1e3 * v / robot_ticks, 4) for k, v in threads.most_common()},
        }
        raw = flame / f"stacks-{kind}.txt" if flame is not None else None
        if raw is not None and raw.exists():
            counts, total = categorise(raw)
            one = min(pids)  # the process py-spy sampled
            one_cpu = sum(after[one].values()) - sum(before[one].values())
            ticks_of_one = robot_ticks / len(pids)  # the robot-ticks one process of the kind stands for
            python_s = total / RATE
            row["one_process_ms_per_robot_tick"] = {
                **{k: round(1e3 * (n / RATE) / ticks_of_one, 4) for k, n in counts.most_common()},
                "zenoh runtime and hand-offs (CPU no Python sample accounts for)": round(
                    1e3 * max(one_cpu - python_s, 0.0) / ticks_of_one, 4
                ),
            }
        if kind == "robot":
            row["memory"] = mem[min(mem)]
            row["rss_mb_all_robot_processes"] = sum(m["rss_mb"] for m in mem.values())
        rows.append(row)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, nargs="+", default=[5, 20])
    parser.add_argument("--per-process", type=int, default=1, help="robots to a robot process")
    parser.add_argument("--seconds", type=float, default=15.0)
    parser.add_argument("--clock", default="lockstep", choices=("lockstep", "realtime"))
    parser.add_argument("--flame", type=Path, default=None, help="write flame graphs (SVG) here")
    args = parser.parse_args()
    if args.flame is not None:
        args.flame.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.robots:
            for row in measure(n, args.per_process, args.seconds, args.clock, args.flame, Path(tmp)):
                print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
