"""Evaluation judges a mission by what it can do (a goal, an ad-hoc solution), never by its name (issue 12)."""

from __future__ import annotations

import copy
from dataclasses import replace

from conftest import make_model
from swarm.engine import EpisodeResult
from swarm.evaluation import policies_to_compare, summarise
from swarm.training import train


def _renamed(mission: str, name: str):
    model = make_model(mission)
    other = copy.copy(model.mission)
    other.name = name  # a new mission with the same capabilities
    return replace(model, mission=other)


def test_a_mission_with_a_goal_has_a_success_rate_whatever_its_name():
    model = _renamed("box", "pushing")
    results = [EpisodeResult(0, -3.0, 10, True, 0.33, 0, 0.3, 0), EpisodeResult(1, -5.0, 20, False, None, 0, 0.3, 0)]
    summary = summarise(model, results)
    assert summary.success_rate == 0.5 and summary.mean_time_to_goal == 0.33


def test_a_mission_with_an_ad_hoc_solution_is_compared_with_it_whatever_its_name():
    model = _renamed("convoy", "escort")
    trained, _ = train(model, episodes=2, seed=0, actors=2)
    names = [p.name for p in policies_to_compare(model, trained)]
    assert "adhoc" in names and "random" in names
    assert "adhoc" not in [p.name for p in policies_to_compare(make_model("box"), trained)]
