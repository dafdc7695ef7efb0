"""Safe when late (issue 13): real-time swarms on a machine made busy on purpose, and over slow, lossy links.

Each test runs whole real-time episodes through real processes — `swarm up`, its
router, coordinator, world and robots — for teams of 5 and 10 at once (two
swarms side by side, each making the other's machine busier), then 20, beside four CPU
hogs of the test's own on this 2-core machine, or with delayed, jittered and
lost messages. The teams are *driven at each other*: their policy runs the static
formation at θ = 0.05 m, a third of the safety distance, so only collision
avoidance keeps robots apart (in lockstep it holds them at the safety distance
exactly). The tests assert what the issue asks: no pair of robots ever inside the
safety distance, no contact, no pose outside the arena, while the run says how
late it was.
"""

from __future__ import annotations

import contextlib
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import Children, last_json, leftovers, namespace, swarm_up
from swarm import config, policy_file
from swarm.model import Model
from swarm.policies import ParameterStore, TrainedPolicy
from swarm.policy_file import PolicyFile

pytestmark = pytest.mark.load

HOGS = 4  # processes spinning on 2 cores: each core shared three ways before the swarm asks for any
EPISODE = 8.0  # s of simulated time per episode (243 ticks): long enough for the formation to press together
GROUPS = ((5, 10), (20,))  # teams run at once, then the next group (35 robots beside the hogs starve every one)
SQUEEZE = {"mission": {"duration": EPISODE}, "library": {"parameter_sets": "paper"}}  # Θ = [0.05, 1.1] m


def squeeze_policy(robots: int, where: Path) -> Path:
    """A box policy that runs the static formation at Θ's low end (0.05 m, inside the 0.17 m safety distance) in
    every state: the robots press together until avoidance holds them apart."""
    model = Model.from_config(config.merge(config.load("box", robots=robots), SQUEEZE, "test"))
    lib = model.library
    q = np.zeros((model.mission.n_states, len(lib.behaviors)))
    q[:, lib.names.index("static_formation")] = 1.0
    store = ParameterStore(lib.theta_lo.copy(), np.zeros(len(lib.behaviors), dtype=complex))
    path = where / f"squeeze{robots}.json"
    policy_file.save(path, PolicyFile("box", model.table, TrainedPolicy(q, store, model.library), 0, 0), model)
    return path


def run_teams(where: Path, *args: str, hogs: int = 0) -> dict[int, tuple[dict, list[dict]]]:
    """One real-time episode (seed 7) of every team of :data:`GROUPS`, each group's teams at once; each one's
    summary and ticks. ``hogs``: CPU hogs spinning beside each group from its first tick to its end (a swarm's own
    start beside them took most of the test's minute, and is not what it is about)."""
    out = {}
    for group in GROUPS:
        out.update(_run_at_once(group, where, hogs, *args))
    return out


def _run_at_once(teams: tuple[int, ...], where: Path, hogs: int, *args: str) -> dict[int, tuple[dict, list[dict]]]:
    from conftest import SwarmWatch, until
    from swarm.net.session import Keys, ZenohOptions, free_tcp_port

    runs = {}
    with Children() as children:
        for robots in teams:
            ns, record, endpoint = namespace(), where / f"ticks{robots}.jsonl", f"tcp/127.0.0.1:{free_tcp_port()}"
            argv = swarm_up(
                "--namespace",
                ns,
                "--policy",
                str(squeeze_policy(robots, where)),
                "--episodes",
                "1",
                "--seed",
                "7",
                "--json",
                "--record",
                str(record),
                "--robots-per-process",
                str(max(robots // 4, 1)),
                "--listen",
                endpoint,
                *args,
            )
            runs[robots] = (ns, record, children.start(argv), endpoint)
        begun = {}
        if hogs:  # from the first tick of the group's first team (the others start beside the hogs)
            with contextlib.ExitStack() as stack:
                sessions = [
                    (ns, stack.enter_context(ZenohOptions("client", (endpoint,)).open(wait=120)))
                    for ns, _, _, endpoint in runs.values()
                ]
                watches = dict(zip(runs, (SwarmWatch(session, Keys(ns)) for ns, session in sessions)))
                until(lambda: any(w.envs for w in watches.values()), 180, "a team's first tick")
                spinning = [children.start([sys.executable, "-c", "while True: pass"]) for _ in range(hogs)]
                for robots, watch in watches.items():
                    begun[robots] = watch.envs[-1][1]["step"] + 1 if watch.envs else 0  # ticks gone before
                    watch.close()
        done = {robots: proc.communicate(timeout=600) for robots, (_, _, proc, _) in runs.items()}
        if hogs:
            assert all(h.poll() is None for h in spinning)  # the machine was busy to the end
    out = {}
    for robots, (ns, record, proc, _) in runs.items():
        stdout, stderr = done[robots]
        assert proc.returncode == 0, stderr
        assert leftovers(ns) == []
        out[robots] = last_json(stdout), [json.loads(line) for line in record.read_text().splitlines()]
        if hogs:  # busy for all of the episode but its first ticks
            assert begun[robots] <= 0.1 * len(out[robots][1]), (robots, begun[robots])
    return out


def assert_safe(robots: int, summary: dict, ticks: list[dict]) -> None:
    model = Model.from_config(config.merge(config.load("box", robots=robots), SQUEEZE, "test"))
    arena, safety = model.arena, model.barrier.safety_distance
    poses = np.array([t["poses"] for t in ticks])
    last = ticks[-1]
    print(
        f"\n{robots} robots: {len(ticks)} ticks, {100 * last['late'] / len(ticks):.0f} % late, "
        f"closest {last['min_separation']:.3f} m, breaches {last['collisions']}, contacts {last['contacts']}, "
        f"command age p50 {1e3 * summary['command_age_p50'][0]:.0f} ms p99 {1e3 * summary['command_age_p99'][0]:.0f} ms"
    )
    assert last["ended"] and [t["step"] for t in ticks] == list(range(len(ticks)))  # a whole episode
    assert summary["collisions"] == 0 and last["collisions"] == 0, last["min_separation"]
    assert summary["contacts"] == 0 and last["min_separation"] >= safety
    assert (np.abs(poses[..., 0]) <= arena.x_max).all() and (np.abs(poses[..., 1]) <= arena.y_max).all()
    assert summary["late"] == [pytest.approx(last["late"] / last["step"])]  # the episode's row says how late


def pressed(ticks: list[dict], robots: int) -> float:
    """How much closer than at the start the nearest pair came (m): the team was driven together."""
    first = np.array(ticks[0]["poses"])[:, :2]
    gaps = np.linalg.norm(first[:, None] - first[None], axis=-1) + np.eye(robots) * 1e9
    return float(gaps.min() - ticks[-1]["min_separation"])


def assert_driven_together(runs: dict[int, tuple[dict, list[dict]]]) -> None:
    """The small teams came closer than they started: avoidance, not standing still, kept them apart. (A team
    whose news is always too old stands still, which is safe too: 20 robots on a machine busy with a test suite
    beside the hogs or the delay sometimes do, for the whole episode.)"""
    for robots in (5, 10):
        assert pressed(runs[robots][1], robots) > 0.0, robots


def test_a_busy_machine_makes_ticks_late_but_never_robots_unsafe(tmp_path):
    """Teams of 5, 10 and 20 pressed together, all at once beside four CPU hogs: late ticks, and no breach."""
    runs = run_teams(tmp_path, hogs=HOGS)
    for robots, (summary, ticks) in runs.items():
        assert_safe(robots, summary, ticks)
    assert_driven_together(runs)


def test_slow_lossy_links_make_robots_careful_not_unsafe(tmp_path):
    """`--delay 100 --jitter 50 --drop 0.2`, teams of 5, 10 and 20 pressed together: every tick late, nobody
    inside the safety distance."""
    runs = run_teams(tmp_path, "--delay", "100", "--jitter", "50", "--drop", "0.2")
    for robots, (summary, ticks) in runs.items():
        assert ticks[-1]["late"] > 0.5 * len(ticks)
        assert_safe(robots, summary, ticks)
    assert_driven_together(runs)
