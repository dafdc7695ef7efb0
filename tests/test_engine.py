"""The batched engine: deterministic, batch-independent, and its bookkeeping adds up."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import make_model
from swarm.engine import CONVERGED, DWELL, ENDED, EVAL_STREAM, Engine, Job, episode_seed
from swarm.evaluation import evaluate
from swarm.policies import RandomPolicy, SinglePolicy
from swarm.training import train


def _signature(results):
    return [
        (r.index, r.ret, r.steps, r.reached, [(i.behavior, i.start, i.end, i.reason) for i in r.intervals])
        for r in sorted(results, key=lambda r: r.index)
    ]


@pytest.mark.parametrize("mission", ["convoy", "box"])
def test_episode_results_do_not_depend_on_the_batch(mission):
    model = make_model(mission, mission__duration=30.0)  # 30 s episodes: the slots' bookkeeping, not the mission
    policies = [RandomPolicy(model.library), SinglePolicy(model.library, 2, tune=True)]
    # batch 3 runs the 4 episodes in slots that finish at different times; one slot takes the fourth
    by_batch = [evaluate(model, policies, episodes=4, seed=3, batch=b) for b in (1, 3)]
    for other in by_batch[1:]:
        for name in by_batch[0]:
            assert _signature(other[name]) == _signature(by_batch[0][name])


def test_same_seed_same_run_and_other_seed_other_run():
    model = make_model("box", mission__duration=20.0)  # 20 s episodes: long enough for seeds to part
    policy = RandomPolicy(model.library)

    def run(seed):
        return _signature(
            Engine(model, 3).run([Job(episode_seed(seed, EVAL_STREAM, i), policy.episode, i) for i in range(3)])
        )

    assert run(4) == run(4)
    assert run(4) != run(5)


def test_training_is_deterministic_for_a_seed_and_actor_count():
    model = make_model("box", mission__duration=20.0)
    first, _ = train(model, episodes=20, seed=9, actors=10)  # two rounds of ten actors into one table
    again, _ = train(model, episodes=20, seed=9, actors=10)
    other, _ = train(model, episodes=20, seed=10, actors=10)
    assert np.array_equal(first.q, again.q) and np.array_equal(first.store.phi, again.store.phi)
    assert not np.array_equal(first.q, other.q)


def test_learners_trained_together_learn_each_what_it_learns_alone():
    """One engine run for three learners (two central, one decentralized; seeds apart) gives each the table, the
    tuned parameters and the episodes' results it gets trained alone, to the last bit."""
    from swarm.engine import learner_generator
    from swarm.policies import Learner
    from swarm.training import decentralized_learner, learn_together, train_decentralized

    model = make_model("box", mission__duration=20.0)
    central = [Learner(model.library, model.mission, model.learning, learner_generator(s)) for s in (9, 10)]
    voted = decentralized_learner(model, 11)
    together = learn_together(model, [(central[0], 9), (central[1], 10), (voted, 11)], episodes=20, actors=10)
    alone = [train(model, episodes=20, seed=s, actors=10) for s in (9, 10)]
    alone.append(train_decentralized(model, episodes=20, seed=11, actors=10))
    for learner, results, (policy, expected) in zip([*central, voted], together, alone):
        trained = learner.trained()
        assert trained.q.tobytes() == policy.q.tobytes()
        assert trained.store.theta.tobytes() == policy.store.theta.tobytes()
        assert trained.store.phi.tobytes() == policy.store.phi.tobytes()
        assert [(r.index, r.ret, r.steps) for r in results] == [(r.index, r.ret, r.steps) for r in expected]
    assert not np.array_equal(central[0].trained().q, central[1].trained().q)


@pytest.mark.parametrize("mission", ["convoy", "box"])
def test_intervals_tile_the_episode_and_rewards_add_up(mission):
    model = make_model(mission)
    lib = model.library
    policy = RandomPolicy(lib)
    results = Engine(model, 8).run([Job(episode_seed(1, EVAL_STREAM, i), policy.episode, i) for i in range(8)])
    for r in results:
        assert r.intervals[0].start == 0 and r.intervals[-1].end == r.steps
        for before, after in zip(r.intervals, r.intervals[1:]):
            assert before.end == after.start
            assert before.end - before.start >= lib.min_dwell_steps or before.reason != CONVERGED
        for interval in r.intervals[:-1]:
            assert interval.reason in (CONVERGED, DWELL)
            if interval.reason == DWELL:
                assert interval.end - interval.start == lib.dwell_steps[interval.behavior]
        assert r.intervals[-1].reason == ENDED
        assert sum(i.reward for i in r.intervals) == pytest.approx(r.ret, rel=1e-12)
        if r.reached:
            assert r.steps < model.mission.steps and r.time_to_goal == pytest.approx(r.steps * model.dt)
        else:
            assert r.steps == model.mission.steps and r.time_to_goal is None


def test_box_episode_ends_at_the_goal():
    model = make_model("box")
    policy = SinglePolicy(model.library, model.library.index("cyclic_pursuit"), tune=True)
    results = Engine(model, 10).run([Job(episode_seed(2, EVAL_STREAM, i), policy.episode, i) for i in range(10)])
    reached = [r for r in results if r.reached]
    assert len(reached) >= 8
    # Return = -(κ + distance) per second: at least κ per second of the episode.
    for r in reached:
        assert r.ret <= -model.table["mission"]["kappa"] * r.steps * model.dt


def test_no_jobs_is_no_results():
    model = make_model("box")
    assert Engine(model, 3).run([]) == []


def test_recorded_poses_follow_the_episode_tick_by_tick():
    """Recording (for holding the emulator to the engine) yields one pose per tick, start included."""
    model = make_model("box")
    policy = RandomPolicy(model.library)
    engine = Engine(model, 2, record=True)
    results = engine.run([Job(episode_seed(3, EVAL_STREAM, i), policy.episode, i) for i in range(3)])
    for r in results:
        poses = np.array(engine.traces[r.index].poses)
        assert poses.shape == (r.steps + 1, model.n, 3)
        centres = poses[:, :, 0] + 1j * poses[:, :, 1]
        gaps = np.abs(centres[:, :, None] - centres[:, None, :]) + np.eye(model.n) * 9.0
        assert gaps.min() == pytest.approx(r.min_separation)
        step = np.abs(np.diff(centres, axis=0))
        assert step.max() <= model.robot.max_linear_speed * model.dt * (1 + 1e-9)  # never faster than the wheels allow
