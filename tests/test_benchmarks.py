"""The benchmark scripts of the engine's speed run and print their tables (their figures are for the docs, not
asserted: a benchmark measures, a test checks that it still can). Two of them broke unseen once, when an API they
call changed."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.process

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"


def run(script: str, *args: str, timeout: float = 240.0) -> str:
    done = subprocess.run(
        [sys.executable, str(BENCHMARKS / script), *args], capture_output=True, text=True, timeout=timeout
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout


def test_engine_speed_prints_a_row_per_team_and_batch():
    out = run("engine_speed.py", "--robots", "3", "--batch", "1", "2", "--seconds", "1", "--repeat", "1")
    assert "| 3 | 1 |" in out and "| 3 | 2 |" in out


def test_env_speed_prints_a_row_per_vector():
    out = run("env_speed.py", "--mission", "convoy", "--envs", "1", "2", "--seconds", "0.5")
    assert "| 1 |" in out and "| 2 |" in out


def test_train_time_times_each_run():
    out = run("train_time.py", "--mission", "convoy", "--episodes", "4", "--repeat", "2")
    assert out.count(" s, ") == 1 and "best" in out


def test_first_frame_waits_for_the_world_in_the_view():
    out = run("first_frame.py", "--missions", "convoy", "--repeat", "1")
    seconds = float(out.strip().splitlines()[-1].split("|")[3])
    assert seconds > 0.0
