"""Safety, success and return against impaired links and a busy machine: `swarm up --drop P --delay MS` in real
time, beside CPU hogs.

For each team size, number of CPU hogs (processes spinning for the cell's whole
run), delay and drop rate, runs the box mission's episodes over Zenoh with a
briefly trained policy and prints the ticks inside the safety distance
(breaches), the contacts, the closest approach, the success rate, the mean
return, the median odometry → command latency at the world and the share of late
ticks; writes a plot (success and return against drop rate, a line per delay).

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


def run(policy: Path, drop: float, delay: float, episodes: int, speed: float, work: Path, hogs: int) -> dict:
    record = work / f"ticks-{uuid.uuid4().hex[:6]}.jsonl"
    spinning = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(hogs)]
    try:
        done = _up(policy, drop, delay, episodes, speed, record)
    finally:
        for hog in spinning:
            hog.kill()
            hog.wait()
    if done.returncode != 0:
        raise SystemExit(f"swarm up failed: {done.stderr.strip().splitlines()[-1]}")
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    ticks = [json.loads(line) for line in record.read_text().splitlines()]
    ages = np.array([t["ages"] for t in ticks if t["step"] > 30])
    late = max(t["late"] for t in ticks)
    return {
        "drop": drop,
        "delay": delay,
        "hogs": hogs,
        "breaches": summary["collisions"],
        "contacts": summary["contacts"],
        "closest": summary["min_separation"],
        "success": summary["successes"] / summary["episodes"],
        "return": float(np.mean(summary["returns"])),
        "age_ms": float(np.median(ages) * 1e3),
        "late": late / len(ticks),
    }


def _up(policy: Path, drop: float, delay: float, episodes: int, speed: float, record: Path):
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
            "--record",
            str(record),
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
        print(
            f"{'N':>3} {'hogs':>4} {'drop':>5} {'delay ms':>8} {'breaches':>8} {'contacts':>8} {'closest':>7} "
            f"{'success':>8} {'return':>8} {'latency ms':>10} {'late':>6}"
        )
        for robots in [int(n) for n in args.robots.split(",")]:
            policy = work / f"box{robots}.json"
            subprocess.run(
                [
                    *SWARM,
                    "train",
                    "--mission",
                    "box",
                    "--robots",
                    str(robots),
                    "--episodes",
                    "300",
                    "--out",
                    str(policy),
                ],
                check=True,
                capture_output=True,
            )
            for hogs in [int(h) for h in args.hogs.split(",")]:
                for delay in delays:
                    for drop in drops:
                        r = run(policy, drop, delay, args.episodes, args.speed, work, hogs)
                        rows.append(r)
                        print(
                            f"{robots:3d} {hogs:4d} {drop:5.2f} {delay:8.0f} {r['breaches']:8d} {r['contacts']:8d} "
                            f"{r['closest']:7.3f} {r['success']:8.0%} {r['return']:8.2f} {r['age_ms']:10.1f} "
                            f"{r['late']:6.1%}",
                            flush=True,
                        )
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
