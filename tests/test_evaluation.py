"""Evaluation judges a mission by what it can do (a goal, an ad-hoc solution), never by its name (issue 12)."""

from __future__ import annotations

import copy
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from conftest import make_model
from swarm.engine import EpisodeResult, Interval
from swarm.evaluation import label, learning_curve, moments, policies_to_compare, sequence_plot_paths, summarise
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


def test_the_sequence_plots_name_behaviors_in_words_and_draw_the_first_change_of_behavior():
    assert label("single:cyclic_pursuit:tuned") == "cyclic pursuit (tuned)" and label("sweep") == "sweep"
    intervals = [Interval(4, 0, 300, "dwell", 0, -9.0), Interval(4, 300, 410, "dwell", 0, -3.0),
                 Interval(2, 410, 900, "ended", 1, -5.0)]  # fmt: skip
    assert moments(EpisodeResult(0, -17.0, 900, True, 29.7, 0, 0.3, 0, intervals=intervals)) == [0, 410, 900]
    assert sequence_plot_paths(Path("out/box.png")) == (Path("out/box-timeline.png"), Path("out/box-trajectory.png"))


def test_the_learning_curve_is_each_round_of_actors_mean_and_spread():
    """Episodes in rounds of the actors that ran side by side: each round's mean return, its 10th and 90th
    percentiles and its share at the goal; a last, shorter round counts what it holds."""
    returns = [-10.0 - k for k in range(10)] + [-1.0 - k for k in range(10)] + [-0.5, -1.5]
    results = [EpisodeResult(i, r, 10, i % 2 == 0, None, 0, 0.3, 0) for i, r in enumerate(returns)]
    curve = learning_curve(list(reversed(results)), actors=10)  # in any order: by episode
    assert curve["episode"].tolist() == [10, 20, 22]
    assert curve["mean"].tolist() == [-14.5, -5.5, -1.0]
    assert curve["low"][0] == np.percentile(returns[:10], 10) and curve["high"][1] == np.percentile(returns[10:20], 90)
    assert curve["success"].tolist() == [0.5, 0.5, 0.5]
    assert label("adhoc") == "ad-hoc" and label("single:sweep") == "sweep"


def test_seeds_are_read_as_ranges_and_lists_each_once_in_order():
    from swarm.commands.common import parse_seeds

    assert parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert parse_seeds("7") == [7]
    assert parse_seeds("3,0-2, 9,1") == [3, 0, 1, 2, 9]


def test_the_interval_over_seeds_is_students():
    """Three seeds' margins 1, 2, 3: mean 2, sd 1, the 95 % interval 2 ± t(0.975, 2)/√3 = 2 ± 2.484; a rate's
    interval stays within [0, 1]; one seed has no interval."""
    from swarm.evaluation import interval

    over = interval([1.0, 2.0, 3.0])
    assert over["mean"] == 2.0 and over["sd"] == 1.0 and over["seeds"] == 3
    assert over["low"] == pytest.approx(2 - 4.302653 / 3**0.5, abs=1e-6)
    assert over["high"] == pytest.approx(2 + 4.302653 / 3**0.5, abs=1e-6)
    rate = interval([0.9, 1.0, 1.0], bounds=(0.0, 1.0))
    assert rate["high"] == 1.0 and rate["low"] < rate["mean"]
    assert interval([5.0]) == {"mean": 5.0, "sd": None, "low": None, "high": None, "seeds": 1}
