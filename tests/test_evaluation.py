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


def test_the_comparison_plot_shows_standard_errors_success_rates_and_what_is_subtracted():
    """Issue 32: the bars' error bars were standard deviations while the claim is in standard errors, the bar
    panel had no title and no success rates, the difference panel did not say what is subtracted from what."""
    from swarm.evaluation import comparison_figure

    returns = {"trained": [-40.0, -44.0, -36.0, -40.0], "random": [-250.0, -260.0, -240.0, -250.0],
               "single:cyclic_pursuit:tuned": [-41.0, -43.0, -38.0, -42.0]}  # fmt: skip
    policies = {
        name: {
            "returns": r,
            "mean_return": float(np.mean(r)),
            "std_return": float(np.std(r, ddof=1)),
            "success_rate": {"trained": 1.0, "random": 0.25}.get(name, 0.75),
            "mean_time_to_goal": 20.0,
            "collisions": 0,
        }  # fmt: skip
        for name, r in returns.items()
    }
    fig = comparison_figure({"mission": "box", "episodes": 4, "rho": None, "policies": policies})
    returns_ax, differences, means = fig.axes
    assert "± SE" in means.get_title() and "success" in means.get_title()
    assert means.get_xlabel() == "mean return ± standard error"
    texts = [t.get_text() for t in means.texts]
    assert texts == ["100 %", "25 %", "75 %"]
    (bars,) = [c for c in means.containers if type(c).__name__ == "BarContainer"]
    spans = [segment[1][0] - segment[0][0] for segment in bars.errorbar.lines[2][0].get_segments()]
    assert spans == pytest.approx([2 * policies[n]["std_return"] / 2.0 for n in returns])  # ± std/√4 each side
    assert (
        "J − J(best alone (cyclic pursuit" in differences.get_ylabel()
        and "episode by episode" in differences.get_ylabel()
    )


def test_the_trajectory_plot_says_what_its_marks_are_in_metres():
    """Issue 32: the trajectory plot had no axes, units or legend (the dotted and dashed circles, the tracks'
    colours). Its legend names each behavior's track colour, the box and its radius, the goal and its radius."""
    from swarm.evaluation import trajectory_legend

    model = make_model("search")
    ring, sweep = model.library.index("cyclic_pursuit"), model.library.index("sweep")
    labels = [h.get_label() for h in trajectory_legend(model, {sweep, ring})]
    assert labels[:2] == ["tracks under cyclic pursuit", "tracks under sweep"]
    assert "the box and its track" in labels and any(text.startswith("within 0.30 m of the box") for text in labels)
    assert "the goal" in labels and any("goal's" in text for text in labels)
