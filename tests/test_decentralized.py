"""Decentralized Q-learning (issue 31, the paper's first future direction): every robot its own table, mixed with
its ring neighbours' as each interval ends (consensus) and moved by its own temporal-difference step (innovation);
the team runs the vote of the robots' proposals. The rules on their own, then the engine's learner."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import assert_refused, make_model, swarm_here
from swarm.evaluation import evaluate
from swarm.learning import (
    disagreement,
    learning_ring,
    mixing_weights,
    proposal,
    q_update,
    qd_update,
    vote,
    voted_choice,
)
from swarm.training import decentralized_learner, train, train_decentralized


def test_the_ring_closes_over_a_lost_robot_and_a_robot_alone_has_no_neighbours():
    assert learning_ring([0, 1, 2, 3, 4]) == {0: (1, 4), 1: (0, 2), 2: (1, 3), 3: (2, 4), 4: (0, 3)}
    assert learning_ring([0, 1, 3, 4]) == {0: (1, 4), 1: (0, 3), 3: (1, 4), 4: (0, 3)}  # robot 2 lost
    assert learning_ring([2, 5]) == {2: (5,), 5: (2,)}
    assert learning_ring([3]) == {3: ()}


@pytest.mark.parametrize("robots", [[0, 1], [0, 1, 2], list(range(7)), [0, 2, 3, 6]])
def test_the_mixing_weights_are_symmetric_and_each_robots_sum_to_one(robots):
    weights = {i: dict(w) for i, w in mixing_weights(learning_ring(robots)).items()}
    for i, w in weights.items():
        assert sum(w.values()) == pytest.approx(1.0, abs=1e-15) and all(v > 0 for v in w.values())
        for j, v in w.items():
            assert weights[j][i] == v


def test_a_mix_without_innovation_keeps_the_mean_table_and_shrinks_every_disagreement():
    rng = np.random.default_rng(1)
    tables = {i: rng.uniform(-10.0, 0.0, (4, 5)) for i in range(5)}
    weights = mixing_weights(learning_ring(list(tables)))
    mean = np.mean(list(tables.values()), axis=0)
    before = disagreement(np.stack(list(tables.values())))
    for _ in range(40):  # alpha 0: consensus alone
        tables = {i: qd_update(tables, weights[i], i, 0, 0, 0.0, 1, False, 0.0, 1.0) for i in tables}
    after = np.stack(list(tables.values()))
    assert np.allclose(after.mean(axis=0), mean, atol=1e-12)
    assert disagreement(after) < 1e-8 < before


def test_robots_that_hold_one_table_update_it_as_the_central_learner_does():
    rng = np.random.default_rng(2)
    q = rng.uniform(-5.0, 0.0, (4, 5))
    tables = {i: q.copy() for i in range(5)}
    weights = mixing_weights(learning_ring(list(tables)))
    central = q.copy()
    q_update(central, 1, 3, -2.5, 2, False, 0.1, 0.9)
    for i in tables:
        assert np.allclose(qd_update(tables, weights[i], i, 1, 3, -2.5, 2, False, 0.1, 0.9), central, atol=1e-12)


def test_the_vote_is_the_plurality_ties_to_the_lowest_column():
    assert vote([2, 2, 1, 0, 1]) == 1
    assert vote([4, 4, 3]) == 4
    assert vote([3, 1, 2]) == 1
    assert proposal(np.array([-1.0, 0.0, 0.0])) == 1  # ties to the lowest, alike for every robot
    q = np.zeros((3, 2, 4))
    q[0, 1, 2] = q[1, 1, 2] = q[2, 1, 0] = 1.0
    assert voted_choice(q, 1, 0.0, np.random.default_rng(0)) == 2


def test_the_engines_decentralized_learner_brings_the_tables_together_and_is_deterministic():
    model = make_model("convoy", robots=4, mission__duration=6.0)
    learner = decentralized_learner(model, seed=3)
    start = disagreement(learner.q)
    seen: list[float] = []
    policy, results = train_decentralized(
        model,
        episodes=12,
        seed=3,
        actors=1,
        learner=learner,
        on_episode=lambda r, e: seen.append(disagreement(learner.q)),
    )
    assert start > 0.05  # the robots' tables start apart (learning.table_spread)
    assert seen[-1] < 1e-3 * start and seen[-1] <= seen[0]
    again, _ = train_decentralized(model, episodes=12, seed=3, actors=1)
    assert again.q.tobytes() == policy.q.tobytes()
    assert policy.q.shape == (4, model.mission.n_states, len(model.library.behaviors))
    assert len(results) == 12


def test_swarm_train_decentralized_writes_each_robots_table_eval_reads_them_and_up_refuses_them(tmp_path):
    done = swarm_here(
        "train",
        "--mission",
        "convoy",
        "--robots",
        "4",
        "--episodes",
        "6",
        "--decentralized",
        "--out",
        "d.json",
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr
    data = json.loads((tmp_path / "d.json").read_text())
    tables, mean = np.array(data["tables"]), np.array(data["q"])
    assert tables.shape == (4, len(data["states"]), len(data["behaviors"])) and np.allclose(tables.mean(axis=0), mean)
    evaluated = swarm_here("eval", "--policy", "d.json", "--episodes", "2", "--json", cwd=tmp_path)
    assert evaluated.returncode == 0, evaluated.stderr
    assert "trained" in json.loads(evaluated.stdout)["policies"]
    assert_refused(swarm_here("up", "--policy", "d.json", cwd=tmp_path), "holds the robots' own tables")
    assert_refused(
        swarm_here("eval", "--policy", "d.json", "--decentralized", cwd=tmp_path), "--decentralized trains the policy"
    )
    data["tables"] = data["tables"][:3]
    (tmp_path / "three.json").write_text(json.dumps(data))
    assert_refused(swarm_here("eval", "--policy", "three.json", cwd=tmp_path), "'tables' holds 3 tables")


@pytest.mark.claims
def test_on_the_search_the_robots_own_tables_do_as_well_as_the_central_learner_over_five_seeds():
    """Issue 31's claim, training seeds 0–4, 50 unseen episodes each, paired with the central learner trained on the
    same seed: success ≥ 95 % on every seed, the robots' tables at the end within 1 % of the table's range, and the
    pooled difference of returns within one standard error."""
    model = make_model("search")
    differences = []
    for seed in range(5):
        central, _ = train(model, seed=seed)
        voted, _ = train_decentralized(model, seed=seed)
        central.name, voted.name = "central", "decentralized"
        results = evaluate(model, [central, voted], episodes=50, seed=seed)
        assert np.mean([r.reached for r in results["decentralized"]]) >= 0.95, f"seed {seed}"
        assert disagreement(voted.q) <= 0.01, f"seed {seed}"
        differences.append(np.array([r.ret for r in results["decentralized"]]) - [r.ret for r in results["central"]])
    pooled = np.concatenate(differences)
    assert abs(pooled.mean()) <= pooled.std(ddof=1) / np.sqrt(pooled.size)
