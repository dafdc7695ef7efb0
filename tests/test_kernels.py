"""The compiled laws and the same laws interpreted (``SWARM_LAWS=interpreted``, what a robot process of one robot
runs): the very same bits, on teams crowded and spread, near the walls and in the middle, every behavior."""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from swarm import config, kernels
from swarm.behaviors import start_graph
from swarm.learning import tuning_step
from swarm.missions import TuningTarget
from swarm.model import Model, robot_command, team_control, team_graphs
from swarm.physics import World


def outputs() -> list[np.ndarray]:
    """Every law's outputs on a fixed set of random inputs."""
    out: list[np.ndarray] = []
    for mission, n in [("box", 5), ("convoy", 8), ("search", 5), ("box", 20)]:
        model = Model.from_config(config.load(mission, robots=n))
        lib = model.library
        rng = np.random.default_rng(n)
        for _ in range(60):
            spread = rng.uniform(0.15, 1.6)  # crowded (barriers bind, bodies touch) to spread (walls near)
            x = rng.uniform(-spread, spread, (1, n)) + 1j * rng.uniform(-0.6 * spread, 0.6 * spread, (1, n))
            m = int(rng.integers(len(lib.behaviors)))
            theta = float(rng.uniform(lib.theta_lo[m], lib.theta_hi[m]))
            phi = complex(rng.uniform(-1, 1), rng.uniform(-0.6, 0.6))
            graph = team_graphs(start_graph(lib, m, x[0], theta, phi), bool(lib.cyclic[m]))
            u, share = team_control(lib, x, graph, np.array([theta]), np.array([phi]))
            head = np.exp(1j * rng.uniform(-np.pi, np.pi, (1, n)))
            v, omega, closest2 = robot_command(model, u * rng.uniform(0.5, 5.0), x, head)
            world = World(model, 1)
            world.centre, world.psi = x.copy(), np.angle(head)
            # The world moves them as commanded at random, so that bodies meet and walls stop them.
            rim = model.robot.rim_speed
            v_any, omega_any = rng.uniform(-rim, rim, (1, n)), rng.uniform(-5.0, 5.0, (1, n))
            head_next, x_next = world.advance(v_any, omega_any, head, x, closest2, np.ones(1, dtype=bool), True)
            target = TuningTarget(np.array([phi + 0.3]), np.array([0.1j]), np.array([0.4]), 1.0, 0.5, 0.2)
            leader = np.array([int(np.argmax(graph.leader_gain[0]))])
            tuned = tuning_step(lib, np.array([m]), np.array([theta]), np.array([phi]), x, leader, target, 0.01)
            out += [u, share, v, omega, closest2, world.centre, world.psi, head_next, x_next, *tuned]
            out += [world.pair_contacts.copy(), world.wall_contacts.copy()]
            out += [world.min_sep2.copy(), world.collisions.copy(), world.breaches.copy()]
            # The coordinator's laws on four teams at once, some not running.
            teams = 4
            risen = rng.random(teams) < 0.5
            energy, ended, live = rng.uniform(0.0, 2.0, teams), rng.random(teams) < 0.2, rng.random(teams) < 0.7
            step, start, limit = rng.integers(0, 50, teams), rng.integers(0, 10, teams), np.full(teams, 40)
            out += [*kernels.intervals_due(energy, step, ended, start, np.ones(teams), limit, 5, risen), risen]
            interval_reward, ret = rng.normal(size=teams), rng.normal(size=teams)
            kernels.accrue_rewards(rng.normal(size=teams), model.dt, live, interval_reward, ret)
            out += [interval_reward, ret]
            # Which robot takes which slot (the Hungarian method), on the team's squared distances to the slots of
            # another shape: some nearly tied.
            slots = x[0] * np.exp(1j * rng.uniform(-np.pi, np.pi)) + rng.normal(scale=0.01, size=n)
            out.append(kernels.least_assignment(np.ascontiguousarray(np.abs(x[0][:, None] - slots[None, :]) ** 2)))
    return out


SIGNATURES = """
import json
import numpy as np
from swarm import config, kernels
from swarm.engine import Engine, Job, episode_seed
from swarm.model import Model
from swarm.policies import RandomPolicy
kernels.warm("all")
for mission in ("convoy", "box", "search"):
    table = config.load(mission, robots=4)
    table["mission"]["duration"] = 3.0
    model = Model.from_config(table)
    policy = RandomPolicy(model.library)
    # Three slots for four jobs: the last episode runs beside slots that stand idle (the masked path).
    Engine(model, 3).run([Job(episode_seed(0, 1, i), policy.episode, i) for i in range(4)])
print(json.dumps({name: len(getattr(kernels, name).signatures) for name in kernels._role_laws("all")}))
"""


def test_each_law_is_compiled_once_for_every_caller():
    """:func:`kernels.warm` compiles each law the processes call for the very argument types the engine's calls
    pass, all teams running or not: a process that warmed its laws compiles none at its first tick."""
    env = {key: value for key, value in os.environ.items() if key != kernels.INTERPRETED}
    done = subprocess.run([sys.executable, "-c", SIGNATURES], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    counts = json.loads(done.stdout.strip().splitlines()[-1])
    assert counts == dict.fromkeys(kernels._role_laws("all"), 1)


def test_the_interpreted_laws_are_the_compiled_ones_bit_for_bit():
    assert hasattr(kernels.team_law, "py_func"), "this process must run the compiled laws (SWARM_LAWS unset)"
    here = outputs()
    code = f"import pickle, sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); from test_kernels import outputs; "
    code += "sys.stdout.buffer.write(pickle.dumps(outputs()))"
    env = {**os.environ, kernels.INTERPRETED: "interpreted"}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, timeout=300)
    assert done.returncode == 0, done.stderr.decode()[-2000:]
    there = pickle.loads(done.stdout)
    assert len(there) == len(here)
    differ = [k for k, (a, b) in enumerate(zip(here, there)) if a.tobytes() != np.ascontiguousarray(b).tobytes()]
    assert not differ, f"{len(differ)} of {len(here)} outputs differ, the first at {differ[0]}"
    # The cases reach every branch: pairs within the binding distance, bodies stopped at contact and at a wall.
    # And intervals that converge and that end otherwise.
    per_case = 22
    assert any(a[0] < kernels_binding2() for a in here[4::per_case])
    assert any(a.sum() > 0 for a in here[11::per_case]) and any(a.sum() > 0 for a in here[12::per_case])
    assert any(a.any() for a in here[17::per_case]) and any(
        (d & ~c).any() for d, c in zip(here[16::per_case], here[17::per_case])
    )


@pytest.mark.parametrize("n", [1, 2, 3, 5, 7])
def test_the_least_assignment_is_the_least_of_every_assignment(n):
    """The Hungarian method against every one of the n! assignments, on random costs, ties and all."""
    from itertools import permutations

    rng = np.random.default_rng(n)
    every = np.array(list(permutations(range(n))))  # every[k][slot] = robot
    for case in range(40):
        cost = rng.uniform(0.0, 1.0, (n, n)) if case % 2 else rng.integers(0, 3, (n, n)).astype(float)  # ties
        order = kernels.least_assignment(cost)
        assert sorted(order.tolist()) == list(range(n))
        totals = cost[every, np.arange(n)].sum(axis=1)
        assert cost[order, np.arange(n)].sum() == pytest.approx(totals.min(), abs=1e-12)


def kernels_binding2() -> float:
    """The squared distance within which a pair's constraints may bind (box, 5 robots: the same for every team)."""
    return float(Model.from_config(config.load("box")).speed_parameters()[kernels.BINDING2])


def test_an_interpreted_process_does_not_import_numba():
    code = "import sys; from swarm import kernels, model; kernels.warm('robot'); print('numba' in sys.modules)"
    env = {**os.environ, kernels.INTERPRETED: "interpreted"}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "False"


@pytest.mark.parametrize(
    "role, robots, team, numba",
    [("world", 5, 5, False), ("robot", 1, 20, False), ("robot", 2, 20, True), ("coordinator", 6, 6, True)],
)
def test_a_process_started_by_hand_chooses_its_laws_as_the_launcher_would(role, robots, team, numba):
    """Without SWARM_LAWS (`swarm world` started by hand), a process learns the run and then prepares its laws by
    the launcher's own rule (robots × team ≤ emulator.interpreted_laws = 25): a team of five's world imports no numba
    (on a fresh install nothing is compiled), a world of six does."""
    code = (
        "import sys; from swarm import config, kernels; from swarm.model import Model; from swarm.run import RunSpec; "
        f"table = Model.from_config(config.load('box', robots={team})).table; "
        "spec = RunSpec.decode(RunSpec(table, 7, 0, 1, 'lockstep').encode()); n = spec.model().n; "
        f"kernels.prepare({role!r}, {robots}, n, int(spec.model().table['emulator']['interpreted_laws'])); "
        "print('numba' in sys.modules)"
    )
    env = {k: v for k, v in os.environ.items() if k != kernels.INTERPRETED}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == str(numba)
