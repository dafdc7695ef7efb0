"""The live view says when the run is paused or degraded, and whom it misses; and who overrides a robot."""

from __future__ import annotations

import numpy as np
import pytest
from rich.console import Console

from conftest import make_model
from swarm.launcher.view import Reporter


def _status(**changes) -> dict:
    status = dict(
        tick=4,
        episode=0,
        behavior="cyclic_pursuit",
        epoch=2,
        theta=0.4,
        phi=[0.0, 0.1],
        energy=0.01,
        threshold=0.001,
        shares=[0.0] * 5,
        q=[],
        episodes=[],
        switches=[],
        rejected={"total": 0},
        done=False,
        alive={"world": True, "robots": [0, 1, 2, 3, 4]},
        lost=[],
        waiting=[],
        team=[0, 1, 2, 3, 4],
        overrides=[],
        known={},
    )
    status.update(changes)
    return status


def _shown(status: dict) -> str:
    reporter = Reporter(make_model("box"), live=False, quiet=True)
    console = Console(width=160, record=True)
    console.print(reporter.render(status, None))
    return console.export_text()


def test_the_view_says_whom_a_paused_or_degraded_run_misses():
    assert "PAUSED" not in _shown(_status()) and "DEGRADED" not in _shown(_status())
    assert "PAUSED: waiting for robot 3" in _shown(_status(waiting=["robot 3"]))
    assert "DEGRADED: carrying on without robot(s) 1, 3" in _shown(_status(team=[0, 2, 4]))


def test_the_view_names_who_overrides_a_robot():
    assert "OVERRIDE" not in _shown(_status())
    held = {"robot": 2, "override": "hold (disarmed)", "session": "3055d94c", "bridge": "bridge/gcs"}
    assert "OVERRIDE: robot 2 hold (disarmed), by session 3055d94c (bridge/gcs)" in _shown(_status(overrides=[held]))


def _env(tick: int, late: int, collisions: int = 0, contacts: int = 0) -> dict:
    return {
        "tick": tick,
        "late": late,
        "ages": [0.01, 0.02, 0.2],
        "min_separation": 0.2,
        "collisions": collisions,
        "contacts": contacts,
    }


def test_the_health_line_turns_red_within_a_second_of_real_time_not_held():
    """Issue 13: every tick late for the last second — the line says so, with the figure, in red; a run that
    keeps up is green; a breach or a contact turns it red too."""
    from swarm.launcher.view import Health

    health = Health()
    for k in range(10):  # keeping up: 1 late tick in 10, over a second
        health.update(_env(k, 1 if k > 5 else 0), 0.1 * k)
    assert health.late_share() < 0.5 and health.line().style == "green"
    for k in range(10, 40):  # then every tick late, for a second
        health.update(_env(k, 1 + (k - 9)), 1.0 + 0.033 * (k - 10))
    line = health.line()
    assert line.style == "bold red" and "not holding real time" in line.plain and "late 100 %" in line.plain
    assert "p50 20 ms" in line.plain and "p99 196 ms" in line.plain
    health.update(_env(41, 31, contacts=1), 2.0)
    assert health.unsafe()


def _team_env(n: int, tick: int, spread: float) -> dict:
    angles = 2 * np.pi * np.arange(n) / n
    poses = [[spread * np.cos(a), spread * np.sin(a), float(a)] for a in angles]
    return dict(
        tick=tick, episode=0, step=tick, mission="box", point=[0.5, 0.5], poses=poses, ages=[0.01] * n,
        late=0, min_separation=0.3, collisions=0, contacts=0,
    )  # fmt: skip


@pytest.mark.parametrize("robots,rows", [(5, 5), (20, 20), (50, 10), (100, 10)])
def test_the_robots_table_stays_readable_for_large_teams(robots, rows):
    """A row per robot up to 20; past it ten rows, one per group, covering every robot once; the arena still
    drawn; nothing wider than the terminal."""
    reporter = Reporter(make_model("box", robots=robots), live=False, quiet=True)
    team = list(range(robots))
    status = _status(shares=[1e-3] * robots, alive={"world": True, "robots": team}, team=team)
    console = Console(width=160, record=True)
    reporter.render(status, _team_env(robots, 10, 1.0), {i: True for i in range(robots)})
    console.print(reporter.render(status, _team_env(robots, 12, 1.01), {i: i != 3 for i in range(robots)}))
    shown = console.export_text()
    assert all(len(line) <= 160 for line in shown.splitlines())
    assert "box  episode 0" in shown  # the arena's panel
    table = reporter._robots(_team_env(robots, 14, 1.02), status, {i: i != 3 for i in range(robots)})
    assert table.row_count == rows
    first = table.columns[0]._cells
    if robots <= 20:
        assert first == [str(i) for i in range(robots)]
    else:
        size = robots // rows
        assert first == [f"{a}–{a + size - 1}" for a in range(0, robots, size)]
        assert table.columns[-1]._cells[0] == f"[red]{size - 1}/{size}[/red]"  # robot 3 is down
        assert table.columns[6]._cells[0] == f"{size * 1e-3:.2e}"  # the group's summed share


def test_the_search_view_says_whether_the_box_is_found_and_shows_the_sensing_radius():
    """Until a robot has sensed it the box is drawn as "?" (the world's, which the team does not know) and the
    behavior panel says it is searched for; once found, where."""
    reporter = Reporter(make_model("search"), live=False, quiet=True)
    env = dict(_team_env(5, 10, 1.0), mission="search", point=[1.0, 0.5])

    def shown(status: dict) -> str:
        console = Console(width=160, record=True)
        console.print(reporter.render(status, env, {i: True for i in range(5)}))
        return console.export_text()

    searching = shown(_status(known={"found": False, "box": [0.0, 0.0]}))
    assert "box not found: searching" in searching and "sensing 0.30 m" in searching
    assert "?" in searching and "■" not in searching
    found = shown(_status(known={"found": True, "box": [1.0, 0.5]}))
    assert "box found at (+1.00, +0.50)" in found and "■" in found and "?" not in found
