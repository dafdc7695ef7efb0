"""Memory under a flood: waves of hostile payloads on every key of a running swarm, and its RSS after each.

Starts ``swarm up --mission box`` in real time (5 robots, a policy trained briefly
first), then puts ``--payloads`` bad payloads (random bytes, cut messages, oversized
ones — about 3 kB on average) on the robots' keys, the coordinator's and the world's,
as fast as a client session can, ``--waves`` times. After each wave (and a few seconds
to settle) it prints the resident memory of every process of the swarm and the total,
and how many payloads the swarm counted as rejected. Figures in docs/benchmarks.md.

    python benchmarks/flood_memory.py [--waves 4] [--payloads 100000]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np
import psutil
import zenoh

from swarm import wire
from swarm.net.session import Keys, ZenohOptions

SWARM = [sys.executable, "-P", "-m", "swarm"]
N = 5


def hostile(rng: np.random.Generator, keys: Keys, count: int) -> list[tuple[str, bytes]]:
    """``count`` payloads no process may accept, on the keys the swarm listens to."""
    targets = [keys.robot(i, part) for i in range(N) for part in ("odom", "state", "cmd", "override")]
    targets += [keys.behavior, keys.params, keys.env, keys.status]
    good = wire.encode(
        "cmd", tick=3, epoch=0, robot=0, linear=0.1, angular=0.0, share=0.5, rejected=0, horizon=0, sights=[]
    )
    out = []
    for _ in range(count):
        how = rng.random()
        if how < 0.04:
            payload = rng.bytes(wire.MAX_PAYLOAD + int(rng.integers(1, 4096)))  # oversized
        elif how < 0.5:
            payload = rng.bytes(int(rng.integers(1, 300)))
        else:
            payload = good[: int(rng.integers(1, len(good)))]  # cut short
        out.append((targets[int(rng.integers(len(targets)))], payload))
    return out


def rss(procs: list[psutil.Process]) -> dict[str, float]:
    """Resident memory (MB) of each process, by role."""
    out = {}
    for p in procs:
        try:
            argv = p.cmdline()
            role = " ".join(argv[4:7]) if argv[3:4] in (["swarm"], ["swarm.launcher.child"]) else "launcher"
            out[f"{p.pid} {role}"] = p.memory_info().rss / 1e6
        except psutil.NoSuchProcess:
            pass
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--waves", type=int, default=4)
    parser.add_argument("--payloads", type=int, default=100_000)
    parser.add_argument("--settle", type=float, default=5.0, help="seconds after each wave before measuring")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="flood-"))
    policy = work / "box.json"
    subprocess.run(
        [*SWARM, "train", "--mission", "box", "--episodes", "30", "--out", str(policy)], check=True, capture_output=True
    )
    ns = f"flood{uuid.uuid4().hex[:8]}"
    up = subprocess.Popen(
        [*SWARM, "up", "--namespace", ns, "--mission", "box", "--policy", str(policy), "--episodes", "0", "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        launcher = psutil.Process(up.pid)
        deadline = time.monotonic() + 60
        while len(launcher.children()) < 7 and time.monotonic() < deadline:
            time.sleep(0.2)
        procs = [launcher, *launcher.children()]
        port = next(c.laddr.port for c in launcher.net_connections("tcp") if c.status == psutil.CONN_LISTEN)
        keys = Keys(ns)
        rng = np.random.default_rng(11)
        with ZenohOptions("client", (f"tcp/127.0.0.1:{port}",), namespace=ns).open(wait=30) as session:
            status: dict = {}

            def on_status(sample: zenoh.Sample) -> None:
                try:  # our own flood passes by here too
                    status.update(wire.decode("status", sample.payload.to_bytes(), wire.Context(N)))
                except wire.Rejected:
                    pass

            sub = session.declare_subscriber(keys.status, on_status)
            time.sleep(args.settle)
            before = rss(procs)
            print(f"before: {sum(before.values()):8.1f} MB   " + "  ".join(f"{k}: {v:.0f}" for k, v in before.items()))
            for wave in range(args.waves):
                payloads = hostile(rng, keys, args.payloads)
                size = sum(len(p) for _, p in payloads) / 1e6
                start = time.perf_counter()
                for key, payload in payloads:
                    session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
                took = time.perf_counter() - start
                time.sleep(args.settle)
                now = rss(procs)
                total = sum(now.values())
                print(
                    f"wave {wave + 1}: {args.payloads} payloads, {size:.0f} MB in {took:.1f} s; "
                    f"RSS {total:8.1f} MB ({100 * (total / sum(before.values()) - 1):+.1f} %), "
                    f"rejected {status.get('rejected', {}).get('total', '?')}   "
                    + "  ".join(f"{k}: {v:.0f}" for k, v in now.items())
                )
            sub.undeclare()
    finally:
        up.terminate()
        out, err = up.communicate(timeout=60)
    print("swarm up:", out.strip().splitlines()[-1] if out.strip() else err.strip()[-300:])


if __name__ == "__main__":
    main()
