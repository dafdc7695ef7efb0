"""The search mission (issue 15): a box nobody knows the place of, found by sweeping, carried by a small ring.

The paper's motivating case: a sequence of behaviors solves what no single behavior
can. These tests hold its pieces: what the team knows of the box (only what robots
sensed), the sweep's lanes, the protocol's path for a sighting (robot → coordinator,
bit for bit the engine's in lockstep), and the claim itself on unseen seeds.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import SWARM, last_json, leftovers, make_model, namespace
from swarm import policy_file
from swarm.behaviors import along, sweep_path
from swarm.coordination import Coordinator
from swarm.engine import EVAL_STREAM, Engine, Job, episode_seed, learner_generator
from swarm.nodes.bus import Bus
from swarm.policies import ParameterStore, TrainedPolicy
from swarm.run import RunSpec


@pytest.fixture(scope="module")
def search():
    return make_model("search")


def sweep_then_ring(model) -> TrainedPolicy:
    """The sequence the paper means, by hand: sweep until the box is found, then a tuned ring."""
    lib = model.library
    q = np.zeros((model.mission.n_states, len(lib.behaviors)))
    q[0, lib.index("sweep")] = 1.0
    q[1:, lib.index("cyclic_pursuit")] = 1.0
    return TrainedPolicy(q, ParameterStore.uniform(lib, learner_generator(0)), lib, name="sweep, then ring")


def test_the_lanes_cover_phi_and_the_waypoint_runs_along_them_and_back():
    lanes = sweep_path(complex(-1.5, -0.9), complex(1.5, 0.9), 0.9)
    assert np.allclose(lanes, [-1.5 - 0.45j, 1.5 - 0.45j, 1.5 + 0.45j, -1.5 + 0.45j])
    length = 3.0 + 0.9 + 3.0
    s = np.array([0.0, 1.0, 3.45, length, length + 1.0, 2 * length, 2 * length + 0.5])
    assert np.allclose(along(lanes, s), [-1.5 - 0.45j, -0.5 - 0.45j, 1.5 + 0.0j, -1.5 + 0.45j, -0.5 + 0.45j,
                                         -1.5 - 0.45j, -1.0 - 0.45j])  # fmt: skip


def test_the_box_starts_out_of_sight_and_is_known_only_where_a_robot_sensed_it(search):
    mission = search.mission
    rng = np.random.default_rng(3)
    for _ in range(50):
        team = rng.uniform(-1.5, 1.5, search.n) + 1j * rng.uniform(-0.9, 0.9, search.n)
        env = mission.sample_env(rng, team)
        assert np.min(np.abs(team - env["box"])) > mission.sensing_radius and not env["found"]
    # The coordinator's picture: the world's point is the true box, and it is not used.
    blind = mission.observed_env(complex(0.9, 0.4), None, None)
    assert not blind["found"][0] and mission.observe(np.zeros((1, search.n), dtype=complex), blind)[0] == 0
    seen = mission.observed_env(complex(0.9, 0.4), complex(-1.0, 0.5), blind)
    assert seen["found"][0] and seen["known"][0] == complex(-1.0, 0.5)
    kept = mission.observed_env(complex(0.9, 0.4), None, seen)
    assert kept["found"][0] and kept["known"][0] == complex(-1.0, 0.5)
    # Before it is found the reward prices the box at its farthest, the tuning aims nowhere.
    x = np.full((1, search.n), 0.3 + 0.2j)
    assert mission.reward(x, blind)[0] == -(mission.mission["kappa"] + mission.unknown_distance)
    target = mission.tuning_target(x, blind)
    assert target.centroid_weight[0] == 0.0 and target.spread[0] == mission.search_spread


def test_a_sweeps_parameter_phi_runs_along_the_lanes_whatever_the_tuning(search):
    lib, dt = search.library, search.dt
    coordinator = Coordinator(search, 1)
    coordinator.behavior[:] = lib.index("sweep")
    coordinator.tuning[:] = True
    for step in (0, 40, 400):
        coordinator.sweep(np.array([step]))
        assert coordinator.phi[0] == lib.sweep_point(np.array([step]), dt)[0]
    assert abs(lib.sweep_point(np.array([100]), dt)[0] - lib.sweep_lanes[0]) == pytest.approx(
        lib.sweep_speed * 100 * dt
    )


def test_a_lockstep_search_on_the_bus_is_the_engines_bit_for_bit_and_learns_of_the_box_from_a_robot(search):
    """Over the protocol the coordinator knows the box only from the robots' sightings (the world's point is
    ignored), and the episode — sweep, sighting, ring, goal — is the engine's, pose for pose."""
    policy = sweep_then_ring(search)
    engine = Engine(search, batch=1, record=True)
    [expected] = engine.run([Job(episode_seed(1, EVAL_STREAM, 0), policy.episode, 0)])
    assert expected.reached and {i.state for i in expected.intervals} >= {0, 1}  # searched, found, carried
    ticks: list[dict] = []
    reports: list[int] = []

    def heard(delivery) -> bool:
        """Every delivery goes by here (the bus's loss hook, losing none): the sightings the coordinator hears."""
        msg = delivery.msg
        if delivery.to == "coordinator" and delivery.kind == "cmd" and isinstance(msg, dict) and msg["sights"]:
            reports.append(msg["tick"])
        return False

    bus = Bus(RunSpec(search.table, 1, EVAL_STREAM, 1, "lockstep"), policy, on_env=ticks.append, lose=heard)
    bus.run(until=600.0)
    poses = np.array([t["poses"] for t in ticks if t["episode"] == 0])
    assert np.array_equal(poses, np.array(engine.traces[0].poses))
    assert [e.ret for e in bus.coordinator.finished] == [expected.ret]
    first_found = next(i.start for i in expected.intervals if i.state > 0)
    assert reports and min(reports) <= first_found  # a robot told it, by the tick the engine's state knew


@pytest.mark.process
def test_swarm_up_runs_a_search_over_zenoh_as_the_engine_does(search, tmp_path):
    """Real processes: the robots report the box when they sense it, the coordinator learns of it from them, and
    the lockstep episode is the engine's, pose for pose."""
    seed, path, record = 2, tmp_path / "search.policy.json", tmp_path / "ticks.jsonl"
    policy = sweep_then_ring(search)
    policy_file.save(path, policy_file.PolicyFile("search", search.table, policy, 0, 0), search)
    ns = namespace()
    done = subprocess.run(
        [*SWARM, "up", "--namespace", ns, "--mission", "search", "--policy", str(path), "--episodes", "1",
         "--clock", "lockstep", "--seed", str(seed), "--record", str(record), "--json"],
        capture_output=True, text=True, timeout=800, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert leftovers(ns) == [], "swarm up left processes behind"
    assert done.returncode == 0, done.stderr
    emulated = np.array([json.loads(line)["poses"] for line in record.read_text().splitlines()])
    engine = Engine(search, batch=1, record=True)
    [expected] = engine.run([Job(episode_seed(seed, EVAL_STREAM, 0), policy.episode, 0)])
    assert expected.reached and np.array_equal(emulated, np.array(engine.traces[0].poses))
    summary = last_json(done.stdout)
    assert summary["successes"] == 1 and summary["returns"][0] == pytest.approx(expected.ret, abs=1e-9)
    assert summary["rejected_messages"] == 0


@pytest.mark.claims
def test_a_learned_sequence_finds_and_carries_the_box_where_no_single_behavior_does(tmp_path):
    """Issue 15's targets, through `swarm eval` (trained 1000 episodes, seed 0; 50 unseen episodes): trained
    success ≥ 95 %, every behavior alone — tuned or not — < 50 %, and the trained return above the best single
    behavior's by more than twice the standard error of the paired difference."""
    done = subprocess.run(
        [sys.executable, "-m", "swarm.cli", "eval", "--mission", "search", "--episodes", "50", "--seed", "0",
         "--json", "--plot", str(tmp_path / "search.png")],
        capture_output=True, text=True, timeout=800,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    for figure in ("", "-timeline", "-trajectory"):
        assert (tmp_path / f"search{figure}.png").stat().st_size > 10_000
    report = json.loads(done.stdout)
    policies = report["policies"]
    print("search", {k: (round(v["mean_return"], 1), v["success_rate"]) for k, v in policies.items()})
    assert policies["trained"]["success_rate"] >= 0.95
    singles = {name: row for name, row in policies.items() if name.startswith("single:")}
    assert len(singles) == 2 * 6
    assert all(row["success_rate"] < 0.5 for row in singles.values()), singles
    best = max(singles, key=lambda name: singles[name]["mean_return"])
    difference = np.array(policies["trained"]["returns"]) - np.array(singles[best]["returns"])
    se = difference.std(ddof=1) / np.sqrt(difference.size)
    assert difference.mean() > 2.0 * se
    assert report["margin"]["over"] == best and report["margin"]["difference"] == pytest.approx(difference.mean())
    assert all(row["collisions"] == 0 for row in policies.values())
