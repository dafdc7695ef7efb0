"""What ``swarm up`` and ``swarm status`` show: a live view on a terminal, plain log lines elsewhere.

The live view (rich) draws the arena with the robots and the target or box and
goal, a row per robot (pose, v, ω, energy share, message age, alive; past 20
robots a row per group of them), the
running behavior with θ, φ and its energy against ε over time, the Q-table as a
heat map, the episodes' returns, and the switch log. Everything comes from the
coordinator's status and the world's environment messages.
"""

from __future__ import annotations

import math
import sys
import time
from collections import deque

import numpy as np
from rich.console import Console, Group, RenderableType
from rich.live import Live
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from swarm import health
from swarm.health import HEALTH_WINDOW
from swarm.model import Model

ARENA_COLUMNS, ARENA_ROWS = 48, 15
ROBOT_ROWS = 20  # robots listed a row each up to this many; past it, in groups
GROUP_ROWS = 10  # the groups a larger team is shown in (100 robots: 10 to a row)
SIDE_BY_SIDE = 150  # terminal columns from which the two halves of the view sit side by side
SPARK = "▁▂▃▄▅▆▇█"
HEAT = ["grey23", "blue", "cyan", "green", "yellow", "red"]


def sparkline(values: list[float], width: int = 40) -> str:
    """Values as a line of block characters, scaled to their own range."""
    values = [v for v in values[-width:] if math.isfinite(v)]
    if not values:
        return ""
    lo, hi = min(values), max(values)
    span = hi - lo or 1.0
    return "".join(SPARK[min(int((v - lo) / span * (len(SPARK) - 1) + 0.5), len(SPARK) - 1)] for v in values)


WARN_EVERY = 10.0  # s between two log lines saying real time is not held


class Health:
    """How healthy a run is, from the world's environment messages as they are seen: late ticks lately (share,
    over the last :data:`HEALTH_WINDOW` s), command ages (p50, p99 over the robots), the closest approach, the
    safety breaches and the contacts so far."""

    def __init__(self) -> None:
        self.seen: deque[tuple[float, int, int]] = deque()  # (when, tick, late so far)
        self.env: dict | None = None

    def update(self, env: dict, now: float) -> bool:
        """Take an environment message seen at ``now``; whether it was a new tick."""
        if self.env is not None and env["tick"] == self.env["tick"]:
            return False
        if self.env is not None and env["tick"] < self.env["tick"]:
            self.seen.clear()  # another run
        self.env = env
        self.seen.append((now, env["tick"], env["late"]))
        while len(self.seen) > 2 and now - self.seen[1][0] >= HEALTH_WINDOW:
            self.seen.popleft()
        return True

    def watched(self, now: float) -> float:
        """For how long (s) the ticks in the window have been watched."""
        return now - self.seen[0][0] if self.seen else 0.0

    def late_share(self) -> float:
        """The share of the ticks of about the last second that were late."""
        if len(self.seen) < 2:
            return 0.0
        (_, tick0, late0), (_, tick1, late1) = self.seen[0], self.seen[-1]
        return health.late_share(late1 - late0, tick1 - tick0)

    def unsafe(self) -> bool:
        return self.env is not None and (self.env["collisions"] > 0 or self.env["contacts"] > 0)

    def figures(self) -> dict[str, float | int]:
        """The health figures now (see :mod:`swarm.health`); a world must have been seen."""
        assert self.env is not None, "health needs an environment message"
        return health.figures(self.late_share(), self.env["ages"], self.env)

    def holding(self) -> bool:
        return health.holding(self.late_share())

    def line(self) -> Text:
        """One line, red when robots have been unsafe or real time is not held, with the figures."""
        if self.env is None:
            return Text("")
        f = self.figures()
        text = (
            f"health: late {100 * f['late']:.0f} % of the last second  command age p50 "
            f"{1e3 * f['command_age_p50']:.0f} ms p99 {1e3 * f['command_age_p99']:.0f} ms  closest "
            f"{f['closest']:.3f} m  breaches {f['breaches']}  contacts {f['contacts']}"
        )
        if not self.holding():
            text += "  — this machine is not holding real time at this --speed"
        return Text(text, style="bold red" if self.unsafe() or not self.holding() else "green")


class Reporter:
    """Live view or log lines while the swarm runs; the summary after."""

    def __init__(self, model: Model, live: bool, quiet: bool = False):
        self.model, self.quiet = model, quiet
        self.err = Console(stderr=True)
        self.out = Console(width=None if sys.stdout.isatty() else 120)
        self.live = Live(console=self.out, auto_refresh=False, transient=False) if live and not quiet else None
        if self.live is not None:
            self.live.start()
        self.seen_episodes = 0
        self.seen_switch: tuple | None = None
        self.energy: deque[float] = deque(maxlen=60)
        self.last_status_tick = -1
        self.last_draw = 0.0
        self.prev_env: dict | None = None
        self.health = Health()
        self.warned_at = -math.inf

    def say(self, message: str) -> None:
        if not self.quiet:
            self.err.print(message, markup=False, highlight=False, soft_wrap=True)

    # --- while running --------------------------------------------------------------

    def tick(self, watch) -> None:
        """Take what the watch has seen; redraw the live view at most five times a second."""
        status, env = watch.status, watch.env
        now = time.monotonic()
        if env is not None and self.health.update(env, now):
            if self.live is None and not self.quiet and not self.health.holding() and now - self.warned_at > WARN_EVERY:
                self.warned_at = now
                self.err.print(f"not holding real time: {self.health.line().plain[8:]}", markup=False, highlight=False)
        if status is not None and status["tick"] != self.last_status_tick:
            self.last_status_tick = status["tick"]
            self.energy.append(status["energy"])
            self._log_new(status)
        if self.live is not None and time.monotonic() - self.last_draw > 0.2:
            self.last_draw = time.monotonic()
            self.live.update(self.render(status, env, watch.alive()), refresh=True)

    def _log_new(self, status: dict) -> None:
        episodes = status["episodes"]
        done = episodes[-1]["episode"] + 1 if episodes else 0
        if self.live is None and not self.quiet:
            for e in episodes[len(episodes) - (done - self.seen_episodes) :] if done > self.seen_episodes else []:
                self.err.print(self._episode_line(e), markup=False, highlight=False, soft_wrap=True)
        self.seen_episodes = max(self.seen_episodes, done)

    def _episode_line(self, e: dict) -> str:
        goal = ""
        if self.model.mission.has_goal:
            goal = f", goal in {e['time_to_goal']:.1f} s" if e["reached"] else ", goal not reached"
        paused = f", paused {e['paused']:.1f} s" if e.get("paused") else ""
        paused += f", {e['degraded']:.1f} s without some robots" if e.get("degraded") else ""
        return (
            f"episode {e['episode']}: return {e['return']:.2f}{goal}, {e['switches']} behaviors, "
            f"{e['collisions']} collisions, closest {e['min_separation']:.3f} m, {100 * e.get('late', 0.0):.0f} % "
            f"late, command age p50 {1e3 * e.get('command_age_p50', 0.0):.0f} ms "
            f"p99 {1e3 * e.get('command_age_p99', 0.0):.0f} ms{paused}"
        )

    # --- the live view ----------------------------------------------------------------

    def render(self, status: dict | None, env: dict | None, alive: dict[int, bool] | None = None):
        """The whole view: the arena and the robots on the left, the coordinator's side on the right."""
        left: list[RenderableType] = []
        right: list[RenderableType] = []
        if env is not None:
            left.append(self.health.line())
            mission = self.model.mission
            sensing = f"  sensing {mission.sensing_radius:.2f} m" if mission.senses else ""
            left.append(
                Panel(
                    self._arena(env, self._found(status)),
                    title=f"{env['mission']}  episode {env['episode']}  t = {env['step'] * self.model.dt:5.1f} s"
                    + sensing,
                    expand=False,
                )
            )
            left.append(self._robots(env, status, alive or {}))
        else:
            left.append(Text("waiting for the world…"))
        if status is not None:
            right.append(self._behavior(status))
            if status["q"]:
                right.append(self._q_table(status))
            right.append(self._episodes(status))
        else:
            right.append(Text("waiting for the coordinator…"))
        if self.out.width < SIDE_BY_SIDE:
            return Group(*left, *right)
        grid = Table.grid(padding=(0, 2))
        grid.add_column()
        grid.add_column()
        grid.add_row(Group(*left), Group(*right))
        return grid

    def _found(self, status: dict | None) -> bool:
        """Whether the team knows where the mission's object is (always, unless its robots must sense it)."""
        return not self.model.mission.senses or bool(status and status["known"].get("found"))

    def _arena(self, env: dict, found: bool = True) -> Text:
        arena = self.model.arena
        grid = [[" "] * ARENA_COLUMNS for _ in range(ARENA_ROWS)]

        def cell(x: float, y: float) -> tuple[int, int]:
            c = int((x - arena.x_min) / (arena.x_max - arena.x_min) * (ARENA_COLUMNS - 1) + 0.5)
            r = int((arena.y_max - y) / (arena.y_max - arena.y_min) * (ARENA_ROWS - 1) + 0.5)
            return min(max(r, 0), ARENA_ROWS - 1), min(max(c, 0), ARENA_COLUMNS - 1)

        mission = self.model.mission
        if mission.goal is not None:
            r, c = cell(mission.goal.real, mission.goal.imag)
            grid[r][c] = "G"
        r, c = cell(*env["point"])
        grid[r][c] = mission.marker if found else "?"  # the world's box, which the team has not found yet
        arrows = "→↗↑↖←↙↓↘"
        for pose in env["poses"]:
            r, c = cell(pose[0], pose[1])
            grid[r][c] = arrows[int(round(pose[2] / (math.pi / 4))) % 8]
        return Text("\n".join("".join(row) for row in grid))

    def _robots(self, env: dict, status: dict | None, alive: dict[int, bool]) -> Table:
        """A row per robot; past :data:`ROBOT_ROWS` robots a row per group of them (:data:`GROUP_ROWS` groups):
        the group's mean pose and speeds, its summed energy share, its oldest message and how many are alive."""
        n = self.model.n
        size = 1 if n <= ROBOT_ROWS else -(-n // GROUP_ROWS)
        table = Table(title="robots" if size == 1 else f"robots, {size} to a row", expand=False)
        for column in ("id" if size == 1 else "ids", "x", "y", "ψ", "v", "ω", "share", "age ms", "alive"):
            table.add_column(column, justify="right")
        poses = np.asarray(env["poses"], dtype=float)
        shares = np.asarray(status["shares"] if status is not None else [0.0] * n, dtype=float)
        ages = np.asarray(env["ages"], dtype=float)
        before = self.prev_env
        gap = env["tick"] - before["tick"] if before else 0
        v = w = np.full(n, np.nan)
        if before is not None and before["episode"] == env["episode"] and gap > 0:
            # Speeds from the poses drawn last time (the view samples ticks, it does not see each).
            old = np.asarray(before["poses"], dtype=float)
            v = np.hypot(*(poses[:, :2] - old[:, :2]).T) / (gap * self.model.dt)
            w = np.remainder(poses[:, 2] - old[:, 2] + np.pi, 2 * np.pi) - np.pi
            w = w / (gap * self.model.dt)
        for a in range(0, n, size):
            rows = slice(a, min(a + size, n))
            ids = range(a, rows.stop)
            up = [alive.get(i) for i in ids]
            if size == 1:
                shown = {True: "yes", False: "[red]no[/red]", None: "?"}[up[0]]
            else:
                count = sum(u is True for u in up)
                shown = f"{count}/{len(up)}" if count == len(up) else f"[red]{count}/{len(up)}[/red]"
            speed, turn = float(np.mean(v[rows])), float(np.mean(w[rows]))
            table.add_row(
                str(a) if size == 1 else f"{a}–{rows.stop - 1}",
                f"{np.mean(poses[rows, 0]):+.2f}",
                f"{np.mean(poses[rows, 1]):+.2f}",
                f"{poses[a, 2]:+.2f}" if size == 1 else "·",
                "—" if math.isnan(speed) else f"{speed:.3f}",
                "—" if math.isnan(turn) else f"{turn:+.2f}",
                f"{np.sum(shares[rows]):.2e}",
                f"{1e3 * np.max(ages[rows]):.1f}",
                shown,
            )
        self.prev_env = env
        return table

    def _behavior(self, status: dict) -> Panel:
        phi = status["phi"]
        text = Text()
        text.append(f"{status['behavior']}", style="bold")
        text.append(f"  epoch {status['epoch']}  θ = {status['theta']:.3f}  φ = ({phi[0]:+.2f}, {phi[1]:+.2f})\n")
        text.append(f"energy {status['energy']:.2e}  ε = {status['threshold']:.1e}  {sparkline(list(self.energy))}\n")
        known = status["known"]
        if known:
            box = known["box"]
            text.append(
                f"box found at ({box[0]:+.2f}, {box[1]:+.2f})\n" if known["found"] else "box not found: searching\n",
                style="bold green" if known["found"] else "bold yellow",
            )
        rejected = status["rejected"]
        text.append(f"rejected messages: {rejected.get('total', 0)}  {rejected.get('reasons', {})}\n")
        if status.get("waiting"):
            text.append(f"PAUSED: waiting for {', '.join(status['waiting'])}\n", style="bold red")
        team = status.get("team", [])
        if 0 < len(team) < self.model.n:
            left_out = sorted(set(range(self.model.n)) - set(team))
            text.append(
                f"DEGRADED: carrying on without robot(s) {', '.join(map(str, left_out))}\n", style="bold yellow"
            )
        for o in status["overrides"]:
            text.append(
                f"OVERRIDE: robot {o['robot']} {o['override']}, by session {o['session']} ({o['bridge']})\n",
                style="bold magenta",
            )
        for s in status["switches"][-5:]:
            text.append(f"  tick {s['tick']:>6}  episode {s['episode']}  → {s['behavior']} (θ {s['theta']:.2f})\n")
        return Panel(text, title="behavior", expand=False)

    def _q_table(self, status: dict) -> Table:
        q = np.asarray(status["q"], dtype=float)
        names = self.model.library.names
        table = Table(title="Q-table", expand=False)
        table.add_column("state", no_wrap=True)
        for name in names:
            table.add_column(name[:10], justify="right")
        lo, hi = float(q.min()), float(q.max())
        for s, row in enumerate(q):
            cells = []
            for value in row:
                level = 0 if hi == lo else int((value - lo) / (hi - lo) * (len(HEAT) - 1) + 0.5)
                cells.append(f"[{HEAT[level]}]{value:8.2f}[/]")
            table.add_row(self.model.mission.state_names[s], *cells)
        return table

    def _episodes(self, status: dict) -> Text:
        returns = [e["return"] for e in status["episodes"]]
        line = f"episodes {len(returns)}"
        if returns:
            line += f"  last return {returns[-1]:.2f}  mean {np.mean(returns):.2f}  {sparkline(returns)}"
        return Text(line)

    # --- after -----------------------------------------------------------------------------

    def close(self) -> None:
        if self.live is not None:
            self.live.stop()

    def summary(self, outcome) -> None:
        if self.quiet:
            return
        table = Table(title=f"{self.model.mission.name}: {len(outcome.episodes)} episodes over Zenoh")
        columns = ("episode", "return", "goal (s)", "behaviors", "collisions", "contacts", "closest (m)", "late")
        for column in (*columns, "age p50/p99 (ms)"):
            table.add_column(column, justify="right")
        for e in outcome.episodes:
            goal = "—" if not self.model.mission.has_goal else (f"{e['time_to_goal']:.1f}" if e["reached"] else "no")
            table.add_row(
                str(e["episode"]),
                f"{e['return']:.2f}",
                goal,
                str(e["switches"]),
                str(e["collisions"]),
                str(e.get("contacts", 0)),
                f"{e['min_separation']:.3f}",
                f"{100 * e.get('late', 0.0):.0f} %",
                f"{1e3 * e.get('command_age_p50', 0.0):.0f}/{1e3 * e.get('command_age_p99', 0.0):.0f}",
            )
        self.out.print(table)
        self.out.print(
            f"rejected messages: {outcome.rejected}  restarts: {outcome.restarts}"
            + ("  (interrupted)" if outcome.interrupted else "")
        )

    def summary_json(self, outcome) -> dict:
        has_goal = self.model.mission.has_goal
        return {
            "episodes": len(outcome.episodes),
            "returns": [e["return"] for e in outcome.episodes],
            "successes": sum(bool(e["reached"]) for e in outcome.episodes) if has_goal else None,
            "collisions": sum(e["collisions"] for e in outcome.episodes),
            "contacts": sum(e.get("contacts", 0) for e in outcome.episodes),
            "min_separation": min((e["min_separation"] for e in outcome.episodes), default=None),
            "rejected_messages": outcome.rejected,
            "restarts": outcome.restarts,
            "paused": [e.get("paused", 0.0) for e in outcome.episodes],
            "degraded": [e.get("degraded", 0.0) for e in outcome.episodes],
            **{k: [e.get(k, 0.0) for e in outcome.episodes] for k in ("late", "command_age_p50", "command_age_p99")},
        }
