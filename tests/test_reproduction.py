"""The paper's two experiments, reproduced on held-out seeds through the command line (SPEC §5).

``swarm eval`` trains first (1000 episodes, seed 0) and evaluates 50 episodes of
the evaluation stream, which training never draws from.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.claims


def run_eval(mission: str, tmp_path) -> dict:
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "swarm.cli",
            "eval",
            "--mission",
            mission,
            "--episodes",
            "50",
            "--seed",
            "0",
            "--json",
            "--plot",
            str(tmp_path / f"{mission}.png"),
        ],
        capture_output=True,
        text=True,
        timeout=800,
    )
    assert done.returncode == 0, done.stderr
    for figure in ("", "-timeline", "-trajectory"):  # the returns, the sequence over time, the arena at 3 moments
        assert (tmp_path / f"{mission}{figure}.png").stat().st_size > 10_000
    return json.loads(done.stdout)


def assert_never_worse_than_one_behavior(report: dict) -> None:
    """Issue 31's bar: the trained margin over the best behavior alone is at least −1 standard error of the paired
    difference (box seed 0 was −4.1 ± 3.8 while a trained policy started from the places its training left)."""
    margin = report["margin"]
    assert margin["difference"] >= -margin["se"], margin


def test_convoy_trained_policy_scores_near_the_ideal_solution(tmp_path):
    report = run_eval("convoy", tmp_path)
    policies = report["policies"]
    print("convoy ρ =", report["rho"], {k: round(v["mean_return"], 2) for k, v in policies.items()})
    assert report["rho"] >= 0.9
    assert_never_worse_than_one_behavior(report)
    for row in policies.values():
        assert row["collisions"] == 0


def test_box_trained_policy_succeeds_where_random_does_not(tmp_path):
    report = run_eval("box", tmp_path)
    trained, random = report["policies"]["trained"], report["policies"]["random"]
    print("box", {k: (round(v["mean_return"], 2), v["success_rate"]) for k, v in report["policies"].items()})
    assert trained["success_rate"] >= 0.95
    assert trained["mean_return"] > random["mean_return"] + random["std_return"]
    assert trained["mean_time_to_goal"] is not None and trained["mean_time_to_goal"] < 120.0
    assert_never_worse_than_one_behavior(report)
    for row in report["policies"].values():
        assert row["collisions"] == 0
