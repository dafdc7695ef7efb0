"""Safe when late (issue 13): real-time swarms on a machine made busy on purpose, and over slow, lossy links.

Each test runs whole real-time episodes through real processes — `swarm up`, its
router, coordinator, world and robots — beside four CPU hogs of its own on this
2-core machine, or with delayed, jittered and dropped messages, and asserts what
the issue asks: no pair of robots ever inside the safety distance, no contact, and
no pose outside the arena, while the run says how late it was.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import Children, last_json, leftovers, namespace, swarm_up
from swarm import config, policy_file
from swarm.model import Model
from swarm.policy_file import PolicyFile
from swarm.training import train

HOGS = 4  # processes spinning on 2 cores: each core shared three ways before the swarm asks for any
EPISODE = 8.0  # s of simulated time per episode (243 ticks): long enough for the team to meet and mill


def policy_for(robots: int, where) -> str:
    """A briefly trained box policy for ``robots`` robots, with episodes of :data:`EPISODE` s (its quality is not
    what is tested: its safety is)."""
    table = config.merge(config.load("box", robots=robots), {"mission": {"duration": EPISODE}}, "test")
    model = Model.from_config(table)
    policy, _ = train(model, episodes=20, seed=3)
    path = where / f"box{robots}.json"
    policy_file.save(path, PolicyFile("box", model.table, policy, 3, 20), model)
    return str(path)


def run_real_time(policy: str, record, *args: str) -> tuple[dict, list[dict]]:
    ns = namespace()
    done = subprocess.run(
        swarm_up(
            "--namespace",
            ns,
            "--policy",
            policy,
            "--episodes",
            "1",
            "--seed",
            "7",
            "--json",
            "--record",
            str(record),
            *args,
        ),
        capture_output=True,
        text=True,
        timeout=240,
        stdin=subprocess.DEVNULL,
    )
    assert done.returncode == 0, done.stderr
    assert leftovers(ns) == []
    return last_json(done.stdout), [json.loads(line) for line in record.read_text().splitlines()]


def assert_safe(model_robots: int, summary: dict, ticks: list[dict]) -> None:
    arena = Model.from_config(config.load("box", robots=model_robots)).arena
    poses = np.array([t["poses"] for t in ticks])
    last = ticks[-1]
    print(
        f"\n{model_robots} robots: {len(ticks)} ticks, {100 * last['late'] / len(ticks):.0f} % late, "
        f"closest {last['min_separation']:.3f} m, breaches {last['collisions']}, contacts {last['contacts']}, "
        f"command age p50 {np.median([t['ages'] for t in ticks]) * 1e3:.0f} ms"
    )
    assert last["ended"] and [t["step"] for t in ticks] == list(range(len(ticks)))  # a whole episode
    assert summary["collisions"] == 0 and last["collisions"] == 0, last["min_separation"]
    assert summary["contacts"] == 0
    assert (np.abs(poses[..., 0]) <= arena.x_max).all() and (np.abs(poses[..., 1]) <= arena.y_max).all()


@pytest.fixture
def crowded(tmp_path):
    """A policy for twenty robots, trained before any hog spins."""
    return policy_for(20, tmp_path)


@pytest.fixture
def hogs():
    """:data:`HOGS` processes spinning for the test's whole duration."""
    with Children() as children:
        procs = [children.start([sys.executable, "-c", "while True: pass"]) for _ in range(HOGS)]
        yield procs


@pytest.mark.timeout(300)
def test_a_busy_machine_makes_ticks_late_but_never_robots_unsafe(crowded, hogs, tmp_path):
    """Twenty robots in the 3.2 × 2 m arena (they come within a few cm of the safety distance in the first
    seconds) beside four CPU hogs: late ticks, and no breach. (Five robots in 8 s keep 0.4 m apart: no test.)"""
    robots = 20
    summary, ticks = run_real_time(crowded, tmp_path / "ticks.jsonl", "--robots-per-process", str(max(robots // 4, 1)))
    assert all(h.poll() is None for h in hogs)  # the machine was busy the whole time
    assert_safe(robots, summary, ticks)


@pytest.mark.timeout(300)
def test_slow_lossy_links_make_robots_careful_not_unsafe(tmp_path):
    """`--delay 100 --jitter 50 --drop 0.2`, ten robots: every tick late, nobody inside the safety distance."""
    policy = policy_for(10, tmp_path)
    summary, ticks = run_real_time(
        policy,
        tmp_path / "ticks.jsonl",
        "--delay",
        "100",
        "--jitter",
        "50",
        "--drop",
        "0.2",
        "--robots-per-process",
        "5",
    )
    assert ticks[-1]["late"] > 0.5 * len(ticks)
    assert_safe(10, summary, ticks)
