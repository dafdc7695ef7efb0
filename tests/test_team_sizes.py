"""Every team size (issue 15): the shipped configuration for N robots, trained as `swarm eval` trains, judged on
unseen seeds — convoy ρ ≥ 0.9, box success ≥ 95 %, no collision.

The convoy is trained briefly (300 episodes); the box with the default schedule (1000): 300 episodes bring the
box home in 88 % of episodes at 7 robots (docs/benchmarks.md, every team size).
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import make_model
from swarm.evaluation import evaluate, normalised_score, summarise
from swarm.policies import AdhocPolicy, RandomPolicy
from swarm.training import train

pytestmark = pytest.mark.claims

BRIEF = 300  # training episodes, for the convoy (its schedule decays over them)


@pytest.mark.parametrize("robots", [3, 7, 10])
def test_the_box_is_brought_to_the_goal_by_teams_of_every_size(robots):
    model = make_model("box", robots=robots)
    trained, _ = train(model, seed=0)
    results = evaluate(model, [trained], episodes=50, seed=0)["trained"]
    summary = summarise(model, results)
    print(f"box, {robots} robots: success {summary.success_rate:.2f}, J {summary.mean_return:.1f}")
    assert summary.success_rate is not None and summary.success_rate >= 0.95
    assert summary.collisions == 0


@pytest.mark.parametrize("robots", [3, 7, 10])
def test_the_convoy_is_surrounded_by_teams_of_every_size(robots):
    model = make_model("convoy", robots=robots)
    trained, _ = train(model, episodes=BRIEF, seed=0)
    policies = [trained, RandomPolicy(model.library), AdhocPolicy(model.library, model.mission)]
    by_policy = evaluate(model, policies, episodes=50, seed=0)
    summaries = {name: summarise(model, results) for name, results in by_policy.items()}
    rho = normalised_score(summaries)
    print(f"convoy, {robots} robots: ρ = {rho:.3f}")
    assert rho is not None and rho >= 0.9
    assert all(s.collisions == 0 for s in summaries.values())
    assert np.isfinite(summaries["trained"].mean_return)
