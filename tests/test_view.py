"""The live view says when the run is paused or degraded, and whom it misses; and who overrides a robot."""

from __future__ import annotations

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
