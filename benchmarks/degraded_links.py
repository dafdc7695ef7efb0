"""Safety, success and return against impaired links and a busy machine: `swarm up --drop P --delay MS` in real
time, beside CPU hogs.

For each team size, number of CPU hogs (processes spinning for the cell's whole
run), delay and drop rate, runs the box mission's episodes over Zenoh with a
briefly trained policy and prints the ticks inside the safety distance
(breaches), the contacts, the closest approach, the success rate, the mean
return, the odometry → command latency at the world (the episodes' medians,
averaged, and the worst episode's 99th percentile) and the share of late ticks;
writes a plot (success and return against drop rate, a line per delay).

    python benchmarks/degraded_links.py [--robots 5,10,20] [--hogs 0,2,4] [--delays 0,30,100,300]
        [--drops 0,0.2,0.5] [--episodes 2] [--speed 2] [--plot docs/degraded-links.png]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import uuid
from pathlib import Path

import numpy as np

SWARM = [sys.executable, "-P", "-m", "swarm"]


def run(policy: Path, drop: float, delay: float, episodes: int, speed: float, hogs: int) -> dict:
    spinning = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(hogs)]
    try:
        done = _up(policy, drop, delay, episodes, speed)
    finally:
        for hog in spinning:
            hog.kill()
            hog.wait()
    if done.returncode != 0:
        raise SystemExit(f"swarm up failed: {done.stderr.strip().splitlines()[-1]}")
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    return {
        "drop": drop,
        "delay": delay,
        "hogs": hogs,
        "breaches": summary["collisions"],
        "contacts": summary["contacts"],
        "closest": summary["min_separation"],
        "success": summary["successes"] / summary["episodes"],
        "return": float(np.mean(summary["returns"])),
        "age_ms": float(np.mean(summary["command_age_p50"]) * 1e3),  # the episodes' medians, averaged
        "age_p99_ms": float(np.max(summary["command_age_p99"]) * 1e3),  # the worst episode's
        "late": float(np.mean(summary["late"])),
    }


def _up(policy: Path, drop: float, delay: float, episodes: int, speed: float):
    return subprocess.run(
        [
            *SWARM,
            "up",
            "--mission",
            "box",
            "--policy",
            str(policy),
            "--episodes",
            str(episodes),
            "--speed",
            str(speed),
            "--drop",
            str(drop),
            "--delay",
            str(delay),
            "--jitter",
            str(delay / 4),
            "--seed",
            "11",
            "--robots-per-process",
            "5",
            "--json",
            "--namespace",
            f"bench{uuid.uuid4().hex[:8]}",
        ],
        capture_output=True,
        text=True,
        timeout=600,
        stdin=subprocess.DEVNULL,
    )


TRAIN_EPISODES = 300  # a brief policy per team size: its safety is measured, its quality only reported
HEADER = (
    f"{'N':>3} {'hogs':>4} {'drop':>5} {'delay ms':>8} {'breaches':>8} {'contacts':>8} {'closest':>7} "
    f"{'success':>8} {'return':>8} {'age p50/p99 ms':>14} {'late':>6}"
)


def train_policy(robots: int, work: Path) -> Path:
    """A box policy for ``robots`` robots, trained :data:`TRAIN_EPISODES` episodes in the engine."""
    policy = work / f"box{robots}.json"
    subprocess.run(
        [*SWARM, "train", "--mission", "box", "--robots", str(robots), "--episodes", str(TRAIN_EPISODES)]
        + ["--out", str(policy)],
        check=True,
        capture_output=True,
    )
    return policy


def row(robots: int, r: dict) -> str:
    """One cell's line under :data:`HEADER`."""
    return (
        f"{robots:3d} {r['hogs']:4d} {r['drop']:5.2f} {r['delay']:8.0f} {r['breaches']:8d} {r['contacts']:8d} "
        f"{r['closest']:7.3f} {r['success']:8.0%} {r['return']:8.2f} {r['age_ms']:7.0f}/{r['age_p99_ms']:<6.0f} "
        f"{r['late']:6.1%}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--speed", type=float, default=2.0)
    parser.add_argument("--drops", default="0,0.2,0.5")
    parser.add_argument("--delays", default="0,30,100,300", help="ms")
    parser.add_argument("--robots", default="5", help="team sizes, e.g. 5,10,20")
    parser.add_argument("--hogs", default="0", help="CPU hogs beside the swarm, e.g. 0,2,4")
    parser.add_argument("--plot", type=Path, default=None)
    args = parser.parse_args()
    drops = [float(d) for d in args.drops.split(",")]
    delays = [float(d) for d in args.delays.split(",")]
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        rows = []
        print(f"box, {args.episodes} episodes a cell, real time × {args.speed:g}, jitter = delay / 4")
        print(HEADER)
        for robots in [int(n) for n in args.robots.split(",")]:
            policy = train_policy(robots, work)
            for hogs in [int(h) for h in args.hogs.split(",")]:
                for delay in delays:
                    for drop in drops:
                        r = run(policy, drop, delay, args.episodes, args.speed, hogs)
                        rows.append(r)
                        print(row(robots, r), flush=True)
    if args.plot is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9, 3.5))
        for delay in delays:
            cells = [r for r in rows if r["delay"] == delay and r["hogs"] == rows[0]["hogs"]]
            ax1.plot([r["drop"] for r in cells], [r["success"] for r in cells], "o-", label=f"delay {delay:g} ms")
            ax2.plot([r["drop"] for r in cells], [r["return"] for r in cells], "o-", label=f"delay {delay:g} ms")
        ax1.set(xlabel="drop rate", ylabel="success", title="box at the goal", ylim=(-0.05, 1.05))
        ax2.set(xlabel="drop rate", ylabel="return J", title="mean return")
        ax2.legend()
        fig.tight_layout()
        fig.savefig(args.plot, dpi=110)
        print(f"plot: {args.plot}")


if __name__ == "__main__":
    main()
