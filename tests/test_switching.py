"""Learned switching times (issue 31, the paper's second future direction): a Q-table over behaviors × switching
rules, each rule a scale of the behavior's ε; ``[learning] switch_scales = [1.0]`` is the paper's fixed rule."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from conftest import make_model
from swarm import policy_file
from swarm.coordination import CONVERGED
from swarm.engine import EVAL_STREAM, TRAIN_STREAM, Engine, Job, episode_seed, learner_generator
from swarm.learning import action_of
from swarm.missions import Env
from swarm.nodes.bus import Bus
from swarm.nodes.coordinator import Learning
from swarm.policies import Decision, EpisodePolicy, Learner, Policy
from swarm.policy_file import PolicyFile
from swarm.run import RunSpec
from swarm.training import train

SCALES = [0.25, 1.0, 4.0]


@dataclass
class _Ring(EpisodePolicy):
    ring: int
    scale: float

    def decide(self, s: int, env: Env, rng: np.random.Generator) -> Decision:
        return Decision(self.ring, 0.4, 0.0j, tune=False, scale=self.scale)


@dataclass
class Ring(Policy):
    """Cyclic pursuit at a fixed place and shape, switched at ``scale`` × its ε."""

    ring: int
    scale: float
    name: str = "ring"

    def episode(self, rng: np.random.Generator) -> EpisodePolicy:
        return _Ring(self.ring, self.scale)


def test_an_interval_ends_when_its_energy_falls_below_its_rules_threshold():
    """The first interval of a ring switched at 4 ε ends, converged, when the energy falls below 4 ε — above ε, where
    the paper's rule would have run it on; at 0.25 ε it runs on below ε."""
    model = make_model("convoy")
    ring = model.library.index("cyclic_pursuit")
    eps = float(model.library.energy_threshold[ring])
    ends = {}
    for scale in (0.25, 1.0, 4.0):
        result = Engine(model, batch=1).run([Job(episode_seed(3, EVAL_STREAM, 0), Ring(ring, scale).episode, 0)])[0]
        first = result.intervals[0]
        assert first.reason == CONVERGED
        assert first.energy <= scale * eps
        ends[scale] = (first.end, first.energy)
    assert ends[4.0][1] > eps and ends[0.25][1] < eps
    assert ends[4.0][0] < ends[1.0][0] < ends[0.25][0]


def test_a_table_over_behaviors_and_switching_rules_is_learned_kept_and_played():
    """Training scores every behavior with every rule (behavior-major columns); the trained policy plays the greedy
    column's behavior at its rule's scale."""
    model = make_model("box", learning__switch_scales=SCALES)
    policy, _ = train(model, episodes=12, seed=4, actors=6)
    m = len(model.library.behaviors)
    assert policy.q.shape == (model.mission.n_states, m * len(SCALES)) and policy.scales == tuple(SCALES)
    assert np.any(policy.q != 0.0)  # learned into
    assert action_of(7, policy.scales) == (2, 1.0) and action_of(8, policy.scales) == (2, 4.0)
    decision = policy.episode(np.random.default_rng(0)).decide(0, None, np.random.default_rng(0))  # type: ignore[arg-type]
    best = int(np.argmax(policy.q[0]))
    assert (decision.behavior, decision.scale) == action_of(best, policy.scales)


def test_a_policy_file_keeps_the_switching_rules(tmp_path):
    model = make_model("box", learning__switch_scales=SCALES)
    policy, _ = train(model, episodes=6, seed=1, actors=6)
    path = tmp_path / "p.json"
    policy_file.save(path, PolicyFile("box", model.table, policy, 1, 6), model)
    loaded, again = policy_file.load(path)
    assert np.array_equal(loaded.policy.q, policy.q) and loaded.policy.scales == tuple(SCALES)
    assert again.learning.switch_scales == tuple(SCALES)


def test_learning_switching_times_online_is_the_engines_bit_for_bit():
    """`--learn` in lockstep with switching rules: the coordinator's table after two episodes is the engine's."""
    model = make_model("box", learning__switch_scales=SCALES)
    learner = Learner(model.library, model.mission, model.learning, learner_generator(5))
    bus = Bus(RunSpec(model.table, 5, TRAIN_STREAM, 2, "lockstep"), learning=Learning(learner, 2, lambda *_: None))
    bus.run(until=600.0)
    expected, results = train(model, episodes=2, seed=5, actors=1)
    assert [e.ret for e in bus.coordinator.finished] == [r.ret for r in results]
    assert np.array_equal(learner.q, expected.q) and learner.q.shape[1] == 3 * len(model.library.behaviors)


@pytest.mark.parametrize("scales", [[], [0.0], [1e3], [1.0, 1.0], [1.0] * 11])
def test_switching_rules_out_of_range_are_refused(scales):
    from swarm.errors import SwarmError

    with pytest.raises(SwarmError, match="switch_scales"):
        make_model("box", learning__switch_scales=scales)
