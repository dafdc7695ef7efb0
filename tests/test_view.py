"""The live view: laid out for every terminal from 80×24 up, every panel on screen and no line wider than the
terminal; it says when the run is paused or degraded, whom it misses, who overrides a robot and each robot's
mode."""

from __future__ import annotations

import io
import re

import numpy as np
import pytest
from rich.console import Console

from conftest import make_model
from swarm.launcher.panels import ARROWS, PANELS, Sizes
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


def _shown(status: dict, env: dict | None = None, size: tuple[int, int] = (160, 50), mission: str = "box") -> str:
    reporter = Reporter(make_model(mission), live=False, quiet=True)
    console = Console(width=size[0], height=size[1], record=True, file=io.StringIO())
    console.print(reporter.render(status, env, {i: True for i in range(5)}, size))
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


@pytest.mark.parametrize("width", [80, 120, 200])
def test_the_first_ticks_of_a_run_are_not_judged_late_before_half_a_second_of_them(width):
    """Issue 32: the first frame of `swarm up` at 120 columns read "late 100 % … NOT REAL TIME" in red: one late tick
    of the run's first two (every process just started). The share is told once ticks span half a second."""
    from swarm.launcher.view import Health

    health = Health()
    health.update(_env(0, 0), 0.0)
    health.update(_env(1, 1), 0.04)  # the second tick late
    line = health.line(width)
    assert line.style == "green" and "NOT REAL TIME" not in line.plain and "100" not in line.plain, line.plain
    assert re.search(r"late +— ?%", line.plain), line.plain
    for k in range(2, 20):  # every tick late for 0.7 s
        health.update(_env(k, k), 0.04 * k)
    line = health.line(width)
    assert line.style == "bold red" and ("100 %" in line.plain or "100%" in line.plain), line.plain


def _team_env(n: int, tick: int, spread: float) -> dict:
    angles = 2 * np.pi * np.arange(n) / n
    poses = [[spread * np.cos(a), spread * np.sin(a), float(a)] for a in angles]
    return dict(
        tick=tick, episode=0, step=tick, mission="box", point=[0.5, 0.5], poses=poses, ages=[0.01] * n,
        late=0, min_separation=0.3, collisions=0, contacts=0,
    )  # fmt: skip


@pytest.mark.parametrize("robots", [5, 20, 50, 100])
@pytest.mark.parametrize("size", [(80, 24), (160, 50)])
def test_the_robots_table_stays_readable_for_large_teams(robots, size):
    """A row per robot while the terminal has the rows, else a row per group of robots, covering every robot once;
    the arena still drawn; nothing wider or taller than the terminal."""
    width, height = size
    model = make_model("box", robots=robots)
    reporter = Reporter(model, live=False, quiet=True)
    team = list(range(robots))
    status = _status(shares=[1e-3] * robots, alive={"world": True, "robots": team}, team=team)
    console = Console(width=width, height=height, record=True, file=io.StringIO())
    reporter.render(status, _team_env(robots, 10, 1.0), {i: True for i in range(robots)}, size)
    console.print(reporter.render(status, _team_env(robots, 12, 1.01), {i: i != 3 for i in range(robots)}, size))
    shown = console.export_text().splitlines()
    assert len(shown) <= height and all(len(line) <= width for line in shown)
    assert any("arena" in line for line in shown) and any("robots" in line for line in shown)
    sizes = Sizes.of(model, width, height)
    panel = reporter.view._robots(_team_env(robots, 14, 1.02), status, {i: i != 3 for i in range(robots)}, sizes, 200)
    table = panel.renderable
    assert sizes.robot_rows == table.row_count <= height and sizes.group * table.row_count >= robots
    first = table.columns[0]._cells
    if sizes.group == 1:
        assert first == [str(i) for i in range(robots)]
    else:
        size_ = sizes.group
        assert first == [f"{a}–{min(a + size_, robots) - 1}" for a in range(0, robots, size_)]
        column = {c.header: c._cells for c in table.columns}
        assert str(column["mode"][3 // size_]) == f"{size_ - 1}/{size_} AUTO"  # robot 3 is down
        shares = column["share"]
        assert shares[0] == f"{size_ * 1e-3:.2e}"  # the group's summed share


def test_the_search_view_says_whether_the_box_is_found_and_shows_the_sensing_radius():
    """Until a robot has sensed it the box is drawn as "?" (the world's, which the team does not know) and the
    behavior panel says it is searched for; once found, where."""
    reporter = Reporter(make_model("search"), live=False, quiet=True)
    env = dict(_team_env(5, 10, 1.0), mission="search", point=[1.0, 0.5])

    def shown(status: dict) -> str:
        console = Console(width=160, height=50, record=True, file=io.StringIO())
        console.print(reporter.render(status, env, {i: True for i in range(5)}, (160, 50)))
        return console.export_text()

    searching = shown(_status(known={"found": False, "box": [0.0, 0.0]}))
    assert "box not found: searching" in searching and "sensing 0.30 m" in searching
    assert "?" in searching and "■" not in searching
    found = shown(_status(known={"found": True, "box": [1.0, 0.5]}))
    assert "box found at (+1.00, +0.50)" in found and "■" in found and "?" not in found


SIZES = [(80, 24), (100, 30), (160, 50), (220, 60)]


@pytest.mark.parametrize("mission", ["convoy", "box", "search"])
@pytest.mark.parametrize("size", SIZES)
def test_every_panel_is_on_screen_and_no_line_is_wider_than_the_terminal(mission, size):
    """Issue 17: at 80×24, 100×30, 160×50 and 220×60, with a Q-table, a switch log longer than fits, an override,
    the run paused: every panel's title on screen, nothing wider or taller than the terminal, the goal and every
    robot's id drawn."""
    width, height = size
    model = make_model(mission)
    names = model.library.names
    q = [[-7.3 * (s * len(names) + m) for m in range(len(names))] for s in range(model.mission.n_states)]
    switches = [dict(tick=30 * k, episode=0, behavior=names[k % len(names)], theta=0.3, state=1) for k in range(20)]
    held = {"robot": 2, "override": "hold", "mode": "HOLD", "session": "ab", "bridge": "bridge/gcs"}
    status = _status(
        q=q, switches=switches, episodes=[{"episode": k, "return": -10.0 - k} for k in range(9)], overrides=[held],
        waiting=["robot 4"], known={"found": True, "box": [0.5, 0.5]} if mission == "search" else {},
    )  # fmt: skip
    env = dict(_team_env(5, 12, 0.7), mission=mission)
    shown = _shown(status, env, size, mission)
    lines = shown.splitlines()
    assert len(lines) <= height and max(len(line) for line in lines) <= width, shown
    for title in PANELS:
        assert f"─ {title}" in shown, (title, shown)
    assert "health" in lines[0] or "late" in lines[0]
    assert "PAUSED" in shown and "OVERRIDE" in shown and "HOLD" in shown
    legend = ["robot 0", "robots on one spot", model.mission.observed or "object"]  # whole, however many lines
    legend += ["goal"] if model.mission.goal is not None else []
    assert all(entry in shown for entry in legend), shown  # (at 80×24 it was cut: "◆ robots on one sp")
    grid = shown[shown.index("─ arena") : shown.index(" robot 0 ")]  # the arena's cells, above its legend
    if model.mission.goal is not None:
        assert "G" in grid  # the goal drawn (no robot on it here)
    assert all(re.search(f"[{ARROWS}]{i}", grid) for i in range(5)), grid  # every robot, its id beside it


def test_full_behavior_names_where_the_terminal_has_room_initials_where_not():
    model = make_model("box")
    names = model.library.names
    status = _status(q=[[0.0] * len(names) for _ in model.mission.state_names])
    wide, narrow = _shown(status, None, (220, 60)), _shown(status, None, (80, 24))
    assert "static formation" in wide and "triangulation" in wide
    assert " SF " in narrow and " TC" in narrow and "static formation" not in narrow


@pytest.mark.parametrize("mission", ["convoy", "box", "search"])
@pytest.mark.parametrize("size", SIZES)
def test_every_state_and_behavior_of_the_q_table_is_named_whole(mission, size):
    """Issue 32: at 80×24 the search's states were cut ("contact, f…"). Where their names do not fit beside the
    values, the rows are numbered and the names written out below; no name is cut, and no "-0"."""
    model = make_model(mission)
    names = model.library.names
    q = [[-7.3 * (s * len(names) + m) for m in range(len(names))] for s in range(model.mission.n_states)]
    shown = _shown(_status(q=q), dict(_team_env(5, 12, 0.7), mission=mission), size, mission)
    panel = shown[shown.index("─ Q-table") : shown.index("─ returns")]
    assert "…" not in panel and " -0 " not in panel, panel
    assert all(state in panel for state in model.mission.state_names), panel


def test_a_robot_s_mode_is_what_holds_it():
    from swarm.launcher.panels import mode_of

    alive = {0: True, 1: True, 2: False, 3: True}
    held = {"robot": 1, "override": "guided at (0.10, 0.00) m/s", "mode": "GUIDED", "session": "s", "bridge": "b"}
    status = _status(overrides=[held], team=[0, 1, 2])
    assert [mode_of(i, status, alive) for i in range(4)] == ["AUTO", "GUIDED", "LOST", "STANDBY"]
    assert mode_of(0, _status(waiting=["robot 2"]), alive) == "STANDBY"  # a paused run: nobody drives
    assert mode_of(0, None, alive) == "STANDBY"


def test_the_view_does_not_move_as_figures_come_and_go():
    """Stable widths: the panels keep their places whether the speeds are known ("—") or not."""
    reporter = Reporter(make_model("box"), live=False, quiet=True)
    status = _status()
    alive = {i: True for i in range(5)}

    def corners(text: str) -> list[int]:
        return [[i for i, ch in enumerate(line) if ch in "╭╮"] for line in text.splitlines()]

    frames = []
    for tick in (10, 12):  # the first frame has no speeds yet, the second has
        console = Console(width=100, height=30, record=True, file=io.StringIO())
        console.print(reporter.render(status, _team_env(5, tick, 1.0 + 0.01 * tick), alive, (100, 30)))
        frames.append(console.export_text())
    assert "—" in frames[0] and corners(frames[0]) == corners(frames[1])


def test_a_robot_on_the_goal_does_not_hide_it():
    model = make_model("box")
    reporter = Reporter(model, live=False, quiet=True)
    env = _team_env(5, 10, 0.7)
    env["poses"][0] = [model.mission.goal.real, model.mission.goal.imag, 0.0]
    grid = reporter.view._arena(env, _status(), Sizes.of(model, 100, 30)).renderable
    on_goal = [span for span in grid.spans if "on dark_goldenrod" in str(span.style)]
    assert len(on_goal) == 1 and grid.plain[on_goal[0].start] == "→"  # robot 0, drawn on the goal's colour


def test_the_summary_keeps_the_episode_a_stop_cut_short_marked_partial():
    """Issue 32: after Ctrl-C the episode in progress vanished from the summary ("box: 0 episodes over Zenoh" over
    an empty table). It is a row of its own, marked, and the title counts it apart; one episode is "1 episode"."""
    from swarm.launcher.up import Outcome

    def row(episode: int, ret: float, reached: bool) -> dict:
        return dict(episode=episode, steps=300, reached=reached, time_to_goal=9.9 if reached else None,
                    switches=2, collisions=0, contacts=0, min_separation=0.3, late=0.0, command_age_p50=0.01,
                    command_age_p99=0.02, **{"return": ret})  # fmt: skip

    reporter = Reporter(make_model("box"), live=False, quiet=False)
    reporter.out = Console(file=io.StringIO(), width=120)
    reporter.summary(Outcome([row(0, -40.0, True)], 0, 0, 2, None, row(1, -12.5, False)))
    shown = reporter.out.file.getvalue()
    assert "box: 1 episode and one cut short over Zenoh" in shown
    (cut,) = [line for line in shown.splitlines() if "(partial)" in line]
    assert re.search(r"1 \(partial\)\W+-12\.50\W+no\b", cut) and "(interrupted)" in shown
    assert (
        Reporter(make_model("box"), live=False, quiet=True).summary_json(
            Outcome([], 0, 0, 2, None, row(0, -12.5, False))
        )["partial"]["return"]
        == -12.5
    )


@pytest.mark.parametrize("width", [80, 95, 120])
def test_the_evaluation_table_cuts_no_header_no_name_and_no_figure_at_any_width(width):
    """Issue 32: at 80 columns `swarm eval`'s table cut its headers (`succ…`, `coll…`) and figures (`-116…`). Below
    its natural width it has short headers and no side borders, as the end-of-run table; the longest policy name
    and the widest figures fit at 80."""
    from swarm.commands.offline import EVAL_COLUMNS, EVAL_COLUMNS_SHORT, EVAL_WIDE, _table

    widest = dict(success_rate=1.0, mean_time_to_goal=119.9, mean_return=-9999.99, std_return=9999.99, collisions=9999)
    names = ["trained", "random", "single:triangulation_coverage:tuned", "single:formation_with_leader:tuned"]
    out = Console(file=io.StringIO(), width=width)
    out.print(_table({"mission": "convoy", "episodes": 50, "policies": dict.fromkeys(names, widest)}, out.width))
    shown = out.file.getvalue()
    assert "…" not in shown and max(len(line) for line in shown.splitlines()) <= width, shown
    for header in EVAL_COLUMNS_SHORT if width < EVAL_WIDE else EVAL_COLUMNS:
        assert header in shown, (header, shown)
    assert all(name in shown for name in names) and "-9999.99" in shown and "100 %" in shown


@pytest.mark.parametrize("width", [80, 120, 200])
def test_the_end_of_run_table_cuts_no_header_and_no_figure_at_any_width(width):
    """Issue 32: at 80 columns every header of the end-of-run table was cut (`episo…`, `colli…`, `p50/p…`). Below
    its natural width it has short headers and no side borders; the widest figures fit at 80."""
    from swarm.launcher.up import Outcome
    from swarm.launcher.view import SUMMARY_COLUMNS, SUMMARY_COLUMNS_SHORT, SUMMARY_WIDE

    wide = dict(episode=999, steps=3600, reached=True, time_to_goal=119.9, switches=120, collisions=9999,
                contacts=99999, min_separation=0.123, late=1.0, command_age_p50=9.999, command_age_p99=99.99,
                **{"return": -9999.99})  # fmt: skip
    reporter = Reporter(make_model("box"), live=False, quiet=False)
    reporter.out = Console(file=io.StringIO(), width=width)
    reporter.summary(Outcome([wide, wide], 0, 0, None, None, dict(wide, reached=False, episode=1000)))
    shown = reporter.out.file.getvalue()
    assert "…" not in shown and max(len(line) for line in shown.splitlines()) <= width, shown
    for header in SUMMARY_COLUMNS_SHORT if width < SUMMARY_WIDE else SUMMARY_COLUMNS:
        assert header in shown, (header, shown)
    assert "-9999.99" in shown and "9999/99990" in shown and "1000" in shown


@pytest.mark.parametrize("width", [80, 120, 200])
@pytest.mark.parametrize("late_every", [1, 3])  # every tick late (not holding), or every third (strained)
def test_the_health_line_fits_says_whose_minimum_closest_is_and_warns_before_it_is_red(width, late_every):
    """Issue 32: at 120 columns the health line was cut (`breaches 0  cont`); at 42–48 % late it stayed green;
    "closest" did not say it is the episode's minimum. Each of the line's forms fits its terminal whole; about
    a third of the ticks late is yellow, every tick late red; the words say "episode"."""
    from swarm.launcher.view import Health

    health = Health()
    for k in range(40):
        env = _env(k, (k + 1) // late_every, collisions=0)
        env.update(ages=[9.9, 9.9, 99.9], min_separation=0.123)
        health.update(env, 0.033 * k)
    line = health.line(width)
    assert len(line.plain) <= width and line.plain.rstrip().endswith(("contacts 0", "--speed", "NOT REAL TIME"))
    assert "episode" in line.plain or width < 100
    assert line.style == ("bold red" if late_every == 1 else "yellow"), (health.late_share(), line.style)
    assert Health().line(width).plain.startswith("health: waiting")  # not an empty region before the first tick


def test_robots_on_one_spot_keep_their_ids_and_the_box_under_a_robot_stays_visible():
    """Issue 32: overlapping robots lost their ids (`↘ →14←5`), and the box under a robot was hidden though the
    goal was kept visible. Robots sharing a cell are drawn as one mark with all their ids beside it; the box under
    a robot is shown by its colour (a background), as the goal is."""
    env = _team_env(5, 10, 0.9)
    env["poses"][4] = list(env["poses"][1])  # robot 4 on robot 1
    env["poses"][2] = [0.5, 0.5, 0.0]  # robot 2 on the box
    console = Console(width=160, height=50, record=True, file=io.StringIO(), color_system="truecolor")
    console.print(Reporter(make_model("box"), live=False, quiet=True).render(_status(), env, {}, (160, 50)))
    text = console.export_text(clear=False)
    arena = [line for line in text.splitlines() if "◆" in line]
    assert len(arena) >= 1 and "1,4" in "".join(arena), arena
    assert "robots on one spot" in text
    styles = console.export_html(inline_styles=True)
    assert "background-color: #870000" in styles  # dark_red: the box's cell, under robot 2


@pytest.mark.parametrize("width", [80, 120])
def test_a_progress_bar_cuts_nothing_its_note_below_it_on_a_narrow_terminal(width, monkeypatch):
    """Issue 32: at 80 columns `swarm train`'s bar line was cut to `300…  105.6 ep/s … 0:0… 0:00:…`. Below
    METER_WIDE columns the note has a line of its own."""
    from swarm.commands import common

    terminal = Console(file=io.StringIO(), width=width, force_terminal=True, color_system=None)
    monkeypatch.setattr(common, "err", terminal)
    note = " 105.6 ep/s  mean return    -5.54  ε 0.020"
    with common.Meter("training convoy", 300, quiet=False) as meter:
        for _ in range(300):
            meter.step(note, False)
    shown = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", terminal.file.getvalue()).replace("\r", "\n")
    last = [line for line in shown.splitlines() if line.strip()][-2:]
    assert "…" not in "".join(last) and "300/300" in "".join(last) and note.strip() in "".join(last), last
    assert len(last[-1]) <= width
    assert (width < common.METER_WIDE) == (note.strip() in last[-1] and "300/300" not in last[-1]), last


def test_an_episode_line_counts_in_words_that_agree():
    """Issue 32 ("1 episodes"): the episode's line said "1 behaviors" too."""
    reporter = Reporter(make_model("box"), live=False, quiet=False)
    episode = dict(episode=0, reached=False, time_to_goal=None, switches=1, collisions=0, min_separation=0.4)
    line = reporter._episode_line({**episode, "return": -4.44})
    assert "1 behavior, 0 collisions" in line
    two = reporter._episode_line({**episode, "switches": 2, "collisions": 1, "return": 0.0})
    assert "2 behaviors, 1 collision," in two
