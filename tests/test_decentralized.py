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
from swarm.training import decentralized_learner, learn_together, train_decentralized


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


def robots_learning(model, episodes: int, seed: int = 5, **run):
    """A bus whose robots learn (``--learn --decentralized``, lockstep), not yet started; and its coordinator's
    learner."""
    from swarm.engine import TRAIN_STREAM, learner_generator
    from swarm.nodes.bus import Bus
    from swarm.nodes.coordinator import Learning
    from swarm.policies import RobotsLearner
    from swarm.run import RunSpec

    learner = RobotsLearner(model.library, model.mission, model.learning, learner_generator(seed))
    spec = RunSpec(model.table, seed, TRAIN_STREAM, episodes, "lockstep", decentralized=True, **run)
    return Bus(spec, learning=Learning(learner, episodes, lambda *_: None)), learner


def test_a_robot_lost_mid_training_takes_no_learning_from_the_others():
    """`--degrade`: robot 2 of 5 lost in the middle of the first of two (short) episodes. The others close their ring
    over it and go on learning (their rounds go on past the loss, their tables agree with one another) and the run
    finishes every episode; what they had learned stays theirs (the lost one's table is in no one's mix)."""
    model = make_model("box", robots=5, mission__duration=20.0)
    bus, learner = robots_learning(model, 2, degrade=True)
    bus.start()
    while bus.world.tick < 150:
        bus.step()
    bus.lose(2)
    at_loss = {i: bus.robots[i].table.done for i in (0, 1, 3, 4)}
    apart = disagreement(np.stack([bus.robots[i].table.q for i in (0, 1, 3, 4)]))
    while not bus.coordinator.done:
        assert bus.now <= 900.0, "the run never finished"
        bus.step()
    assert len(bus.coordinator.finished) == 2
    survivors = np.stack([bus.robots[i].table.q for i in (0, 1, 3, 4)])
    assert all(bus.robots[i].table.done > at_loss[i] for i in at_loss)  # they learned on
    assert disagreement(survivors) <= min(0.01, apart / 10)  # issue 31's bar: within 1 % of the table's range
    assert not np.allclose(bus.robots[2].table.q, survivors[0])  # the lost one stopped where it was


def test_hostile_learning_messages_are_dropped_and_counted_and_change_nothing():
    """Well-formed but wrong: a round far ahead, a state or column out of range, a rate past 1, a table of the wrong
    shape, a vote for a column that is not there, a second vote that differs. Each is dropped and counted by its
    receiver; the run's tables and returns are those of the run without them."""
    from swarm import wire

    model = make_model("box", robots=4, learning__epsilon_start=0.0)  # no exploring: every choice is the robots'
    clean, _ = robots_learning(model, 1)
    clean.run(until=600.0)
    bus, _ = robots_learning(model, 1)
    bus.start()
    while bus.coordinator.asked_round is None:
        assert bus.now < 60.0, "the robots were never asked"
        bus.step()
    r = bus.coordinator.asked_round
    learn = dict(tick=0, round=r, update=True, state=0, action=0, reward=-1.0, next_state=0, terminal=False)
    learn |= dict(alpha=0.1, ask=False, ask_state=0, learners=[0, 1, 2, 3])
    for bad in (
        dict(round=r + 1000),
        dict(round=r + 1, state=99),
        dict(round=r + 1, action=99),
        dict(round=r + 1, alpha=3.0),
    ):
        bus.inject("learn", None, wire.encode("learn", **(learn | bad)))
    bus.inject("table", 1, wire.encode("table", tick=0, round=r, robot=1, q=[[0.0] * 3] * 2))
    bus.inject("vote", 3, wire.encode("vote", tick=0, round=r, robot=3, action=99))
    bus.inject("vote", 0, wire.encode("vote", tick=0, round=r + 7, robot=0, action=1))
    bus.run(until=600.0)
    assert [e.ret for e in bus.coordinator.finished] == [e.ret for e in clean.coordinator.finished]
    assert np.stack([n.table.q for n in bus.robots]).tobytes() == np.stack([n.table.q for n in clean.robots]).tobytes()
    reasons = sum(
        (n.rejected.counts for n in (bus.coordinator, *bus.robots)), start=__import__("collections").Counter()
    )
    assert reasons["future round"] >= 4 and reasons["out of range"] >= 4 * 3 + 1 and reasons["wrong shape"] >= 3
    assert reasons["wrong round"] == 1


@pytest.mark.claims
def test_on_the_search_the_robots_own_tables_do_as_well_as_the_central_learner_over_five_seeds():
    """Issue 31's claim, training seeds 0–4, 50 unseen episodes each, paired with the central learner trained on the
    same seed: success ≥ 95 % on every seed, the robots' tables at the end within 1 % of the table's range, and the
    pooled difference of returns within one standard error."""
    from swarm.engine import learner_generator
    from swarm.policies import Learner

    model = make_model("search")
    seeds = range(5)
    learners = [
        (
            Learner(model.library, model.mission, model.learning, learner_generator(seed)),
            decentralized_learner(model, seed),
        )
        for seed in seeds
    ]
    # In one run of the engine: each learns what `train` and `train_decentralized` would (tests/test_engine.py).
    learn_together(model, [(learner, seed) for seed, pair in zip(seeds, learners) for learner in pair])
    differences = []
    for seed, pair in zip(seeds, learners):
        central, voted = (learner.trained() for learner in pair)
        central.name, voted.name = "central", "decentralized"
        results = evaluate(model, [central, voted], episodes=50, seed=seed)
        assert np.mean([r.reached for r in results["decentralized"]]) >= 0.95, f"seed {seed}"
        assert disagreement(voted.q) <= 0.01, f"seed {seed}"
        differences.append(np.array([r.ret for r in results["decentralized"]]) - [r.ret for r in results["central"]])
    pooled = np.concatenate(differences)
    assert abs(pooled.mean()) <= pooled.std(ddof=1) / np.sqrt(pooled.size)


def test_the_robots_learning_over_the_bus_is_the_engines_bit_for_bit():
    """`--learn --decentralized` in lockstep on the in-memory bus: each robot node holds its own table, the
    coordinator none; after two episodes every robot's table, the coordinator's store and the returns are the
    engine's decentralized learner's (one actor) to the last bit, and the coordinator's copies of the tables as last
    heard are the robots'."""
    from swarm.engine import TRAIN_STREAM, learner_generator
    from swarm.nodes.bus import Bus
    from swarm.nodes.coordinator import Learning
    from swarm.policies import RobotsLearner
    from swarm.run import RunSpec

    model = make_model("box", robots=4)
    learner = RobotsLearner(model.library, model.mission, model.learning, learner_generator(5))
    bus = Bus(
        RunSpec(model.table, 5, TRAIN_STREAM, 2, "lockstep", decentralized=True),
        learning=Learning(learner, 2, lambda *_: None),
    )
    bus.run(until=600.0)
    expected, results = train_decentralized(model, episodes=2, seed=5, actors=1)
    assert [e.ret for e in bus.coordinator.finished] == [r.ret for r in results]
    tables = np.stack([robot.table.q for robot in bus.robots])
    assert tables.tobytes() == expected.q.tobytes()
    assert bus.coordinator.round > 4  # rounds were learned from, not only asked
    assert np.array_equal(learner.store.theta, expected.store.theta)
    assert np.array_equal(learner.store.phi, expected.store.phi)
    assert all(node.rejected.total == 0 for node in (bus.world, bus.coordinator, *bus.robots))


@pytest.mark.process
def test_swarm_up_learn_decentralized_is_the_engines_through_real_processes(tmp_path):
    """`swarm up --learn --decentralized`, lockstep, 4 robots each its own process over Zenoh: the two episodes'
    returns and every robot's table in the checkpoint (the coordinator's copies, as the robots put them) are the
    engine's decentralized learner's, to the last bit."""
    from conftest import Children, last_json, leftovers, namespace, swarm_up
    from swarm import policy_file

    ns = namespace()
    checkpoint, short = tmp_path / "learned.json", tmp_path / "short.toml"
    short.write_text("[mission]\nduration = 20.0\n")  # three intervals an episode: two rounds learned from in each
    run = ["--namespace", ns, "--mission", "box", "--robots", "4", "--clock", "lockstep", "--seed", "5"]
    with Children() as children:
        up = children.start(
            swarm_up(*run, "--learn", "--decentralized", "--episodes", "2", "--checkpoint", str(checkpoint))
            + ["--config", str(short), "--json"]
        )
        out, err = up.communicate(timeout=300)
    assert up.returncode == 0, err
    assert leftovers(ns) == []
    model = make_model("box", robots=4, mission__duration=20.0)
    expected, results = train_decentralized(model, episodes=2, seed=5, actors=1)
    assert [len(r.intervals) for r in results] == [3, 3]
    assert last_json(out)["returns"] == [r.ret for r in results]
    kept, _ = policy_file.load(checkpoint, "box")
    assert kept.policy.q.tobytes() == expected.q.tobytes() and kept.episodes == 2


@pytest.mark.process
def test_a_robot_process_killed_mid_training_with_degrade_takes_no_learning_from_the_others(tmp_path):
    """`swarm up --learn --decentralized --degrade`: robot 2's process killed (SIGKILL) in the middle of the first of
    three episodes. The run finishes every episode; the four left go on learning, their tables (the checkpoint's
    copies, as they put them) agreeing, and none of them mixes in the lost one's again."""
    import os
    import signal
    import threading

    import msgpack

    from conftest import Children, last_json, leftovers, namespace, process_of, swarm_up
    from swarm import policy_file
    from swarm.net.session import Keys, ZenohOptions, free_tcp_port

    ns, port = namespace(), free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    checkpoint, short = tmp_path / "learned.json", tmp_path / "short.toml"
    short.write_text("[mission]\nduration = 30.0\n")  # (the second episode, 3458 steps at 120 s, cut to 909)
    run = ["--namespace", ns, "--mission", "box", "--clock", "lockstep", "--seed", "5", "--listen", endpoint]
    with Children() as children:
        up = children.start(
            swarm_up(
                *run, "--learn", "--decentralized", "--degrade", "--episodes", "3", "--checkpoint", str(checkpoint)
            )
            + ["--config", str(short), "--json"]
        )
        with ZenohOptions("client", (endpoint,)).open(wait=30) as session:
            mid = threading.Event()

            def watch(sample) -> None:
                msg = msgpack.unpackb(sample.payload.to_bytes())
                if msg["episode"] == 0 and msg["step"] >= 300:
                    mid.set()

            sub = session.declare_subscriber(Keys(ns).env, watch)
            assert mid.wait(180), "the swarm never got that far"
            os.kill(process_of(ns, "agent", "--ids", "2"), signal.SIGKILL)
            sub.undeclare()
        out, err = up.communicate(timeout=400)
    assert leftovers(ns) == []
    assert len(last_json(out)["returns"]) == 3, err
    kept, _ = policy_file.load(checkpoint, "box")
    survivors = kept.policy.q[[0, 1, 3, 4]]
    assert disagreement(survivors) < 1e-6
    assert not np.allclose(kept.policy.q[2], survivors[0])  # the lost one's copy stopped where it was
