"""The live view laid out for the terminal it has (``swarm up``, ``swarm status``, ``swarm replay``).

Six panels and a health line, each in a region of fixed size (rich's ``Layout``), so that nothing is wider than
the terminal and nothing moves as the figures change:

- the **arena**, as large as the left half allows with the arena's aspect kept, the robots drawn as arrows
  with their ids beside them, the target or box, the goal (never hidden: a robot on it is drawn on its colour),
  a legend;
- the **robots**, a row each (or per group, when the team has more robots than there are rows), with as many
  columns as fit: id, x, y, ψ, v, ω, energy share, command age, mode (AUTO, GUIDED, HOLD, DISARMED, STANDBY,
  LOST);
- the **behavior** running with θ, φ and its energy against ε over time, and what the run waits for or
  carries on without, who overrides a robot;
- the **Q-table** as a heat map, the behaviors by name where their columns are wide enough, by initials else;
- the **returns** of the episodes so far; the **switches**, newest last.

Below :data:`FULL_WIDTH` columns or :data:`FULL_HEIGHT` rows the view is compact: fewer columns, initials,
a shorter health line. Everything comes from the coordinator's status and the world's environment messages.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from rich.console import Console, ConsoleOptions, Group, RenderableType, RenderResult
from rich.layout import Layout
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from swarm.evaluation import label
from swarm.model import Model

FULL_WIDTH, FULL_HEIGHT = 120, 36  # from these the view has room for every column, full names, a legend
CELL_ASPECT = 0.5  # a terminal cell's width over its height: a metre across takes half the rows it takes columns
MIN_ARENA_ROWS = 5  # the arena's grid never shrinks below this (a large team's rows are grouped first)
SPARK = "▁▂▃▄▅▆▇█"
HEAT = ["grey23", "blue", "cyan", "green", "yellow", "red"]
ARROWS = "→↗↑↖←↙↓↘"  # a robot's heading, in eighths of a turn from east
TOGETHER = "◆"  # two or more robots on one cell of the arena (their ids beside it)
FULL_NAME = 13  # columns a behavior's name needs to be written out in the Q-table (its longest word)
INSIDE = 4  # a panel's columns around its content: the borders and a space each side
PANELS = ("arena", "robots", "behavior", "Q-table", "returns", "switches")  # every panel's title starts so


def sparkline(values: list[float], width: int = 40) -> str:
    """The last ``width`` values as a line of block characters, scaled to their own range."""
    values = [v for v in values[-width:] if math.isfinite(v)] if width > 0 else []
    if not values:
        return ""
    lo, hi = min(values), max(values)
    span = hi - lo or 1.0
    return "".join(SPARK[min(int((v - lo) / span * (len(SPARK) - 1) + 0.5), len(SPARK) - 1)] for v in values)


def initials(name: str) -> str:
    """A behavior's short name in a narrow Q-table: ``static_formation`` → ``SF``, ``sweep`` → ``SW``."""
    words = name.split("_")
    return "".join(w[0] for w in words).upper() if len(words) > 1 else name[:2].upper()


def legend_lines(entries: list[list[tuple[str, str | None]]], width: int, gap: str = "  ") -> list[Text]:
    """A legend's ``entries`` (each its parts and their styles) packed into as many lines of ``width`` as they take,
    ``gap`` between two on a line: none cut between lines (an entry wider than the line is cropped on its own)."""
    lines = [Text(no_wrap=True, overflow="crop")]
    for entry in entries:
        size = sum(len(part) for part, _ in entry)
        if lines[-1].cell_len and lines[-1].cell_len + len(gap) + size > width:
            lines.append(Text(no_wrap=True, overflow="crop"))
        elif lines[-1].cell_len:
            lines[-1].append(gap)
        for part, style in entry:
            lines[-1].append(part, style=style)
    return lines


@dataclass(frozen=True)
class Sizes:
    """How the view uses a terminal of ``width`` × ``height``: the left half's width, the arena's grid, the
    robots' rows (each for ``group`` robots), whether compact."""

    width: int
    height: int
    compact: bool
    left: int
    arena_cols: int
    arena_rows: int
    robot_rows: int
    group: int

    @staticmethod
    def of(model: Model, width: int, height: int) -> Sizes:
        compact = width < FULL_WIDTH or height < FULL_HEIGHT
        left = width // 2 if width >= FULL_WIDTH else max(30, int(width * 0.43))
        body = height - 1  # under the health line
        n = model.n
        # The robots' rows: one each if the left half has room beside the smallest arena, else groups.
        room = max(1, body - 3 - (MIN_ARENA_ROWS + 3))  # their panel's border and header; the arena's and legend
        rows = min(n, room)
        group = -(-n // rows)
        rows = -(-n // group)
        arena = model.arena
        aspect = (arena.y_max - arena.y_min) / (arena.x_max - arena.x_min) * CELL_ASPECT
        cols = max(10, left - INSIDE)
        fit_rows = max(MIN_ARENA_ROWS, body - (rows + 3) - 3)
        grid_rows = max(3, min(int(round(cols * aspect)), fit_rows))
        if grid_rows < cols * aspect:  # the height binds: narrow the grid to keep the aspect
            cols = max(10, int(round(grid_rows / aspect)))
        return Sizes(width, height, compact, left, cols, grid_rows, rows, group)


def mode_of(i: int, status: dict | None, alive: dict[int, bool]) -> str:
    """Robot ``i``'s mode: LOST (its token down), an operator's override (HOLD, GUIDED, DISARMED), STANDBY (up but
    not driving: outside the degraded team, or the run paused), AUTO."""
    if alive.get(i) is False:
        return "LOST"
    if status is None:
        return "STANDBY"
    for o in status["overrides"]:
        if o["robot"] == i:
            return str(o.get("mode", "HOLD"))
    if status.get("waiting") or i not in status.get("team", [i]):
        return "STANDBY"
    return "AUTO"


ORDER = ("id", "ids", "x", "y", "ψ", "v", "ω", "share", "age ms", "mode")  # the robots' columns, left to right
MODE_STYLE = {"AUTO": "green", "LOST": "bold red", "STANDBY": "yellow"}  # an override: magenta


class Sized:
    """``renderable`` drawn at ``width`` × ``height`` whatever the console's size (a layout fills the height it is
    given: a snapshot piped to a file gets the view's own)."""

    def __init__(self, renderable: RenderableType, width: int, height: int):
        self.renderable, self.width, self.height = renderable, width, height

    def __rich_console__(self, console: Console, options: ConsoleOptions) -> RenderResult:
        yield from console.render(self.renderable, options.update(width=self.width, height=self.height))


class View:
    """The live view of one model; it keeps the energy's history and the last environment drawn (the robots'
    speeds are measured between two drawings: the view samples ticks, it does not see each)."""

    def __init__(self, model: Model):
        self.model = model
        self.energy: list[float] = []
        self.prev_env: dict | None = None

    def remember(self, energy: float) -> None:
        """The network's energy of a new status, for the sparkline."""
        self.energy.append(energy)
        del self.energy[:-400]

    def render(
        self, status: dict | None, env: dict | None, alive: dict[int, bool], health: Text, width: int, height: int
    ) -> RenderableType:
        """The whole view for a terminal of ``width`` × ``height`` (drawn at that size on any console)."""
        sizes = Sizes.of(self.model, width, height)
        right = width - sizes.left
        root = Layout()
        root.split_column(Layout(health, size=1, name="health"), Layout(name="body"))
        root["body"].split_row(Layout(name="left", size=sizes.left), Layout(name="right"))
        arena_height = sizes.arena_rows + 3
        root["left"].split_column(
            Layout(self._arena(env, status, sizes), size=arena_height),
            Layout(self._robots(env, status, alive, sizes, sizes.left - INSIDE)),
        )
        body = height - 1
        behavior, behavior_rows = self._behavior(status, right - INSIDE)
        q = self._q_table(status, right - INSIDE, sizes.compact)
        q_rows = 0 if q is None else q[1]
        # The returns' 3 rows and the switches' 2 at least (their title: on the smallest screens, with a long Q-table
        # and every warning of the behavior panel, the warnings come first).
        behavior_rows = min(behavior_rows, body - q_rows - 3 - 2)
        parts = [Layout(behavior, size=max(3, behavior_rows))]
        if q is not None:
            parts.append(Layout(q[0], size=q_rows))
        parts.append(Layout(self._returns(status, right - INSIDE), size=3))
        switches = body - max(3, behavior_rows) - q_rows - 3
        parts.append(Layout(self._switches(status, max(1, switches - 2), sizes.compact)))
        root["right"].split_column(*parts)
        return Sized(root, width, height)

    # --- the arena ------------------------------------------------------------------------

    def _arena(self, env: dict | None, status: dict | None, sizes: Sizes) -> Panel:
        mission, dt = self.model.mission, self.model.dt
        if env is None:
            return Panel(Text("waiting for the world…"), title="arena")
        found = not mission.senses or bool(status and status["known"].get("found"))
        legend = self._legend(found, sizes.arena_cols)
        cols, rows = sizes.arena_cols, max(1, sizes.arena_rows - (len(legend) - 1))  # a narrow legend's lines
        arena = self.model.arena
        chars = [[" "] * cols for _ in range(rows)]
        styles: list[list[str]] = [[""] * cols for _ in range(rows)]

        def cell(x: float, y: float) -> tuple[int, int]:
            c = int((x - arena.x_min) / (arena.x_max - arena.x_min) * (cols - 1) + 0.5)
            r = int((arena.y_max - y) / (arena.y_max - arena.y_min) * (rows - 1) + 0.5)
            return min(max(r, 0), rows - 1), min(max(c, 0), cols - 1)

        point = cell(*env["point"])
        chars[point[0]][point[1]], styles[point[0]][point[1]] = (
            (mission.marker, "bold red") if found else ("?", "bold yellow")
        )
        taken = {point}
        together: dict[tuple[int, int], list[int]] = {}  # the robots of each cell: several share one when close
        for i, (x, y, _psi) in enumerate(env["poses"]):
            together.setdefault(cell(x, y), []).append(i)
        for (r, c), ids in together.items():
            psi = env["poses"][ids[0]][2]
            arrow = ARROWS[int(round(psi / (math.pi / 4))) % 8] if len(ids) == 1 else TOGETHER
            chars[r][c], styles[r][c] = arrow, "bold cyan" if len(ids) == 1 else "bold magenta"
            taken.add((r, c))
        for (r, c), ids in together.items():  # the ids beside their cell: right, left, above or below, where free
            name = ",".join(map(str, ids))
            for r2, c2 in ((r, c + 1), (r, c - len(name)), (r - 1, c), (r + 1, c)):
                spots = [(r2, c2 + k) for k in range(len(name))]
                if all(0 <= a < rows and 0 <= b < cols and (a, b) not in taken for a, b in spots):
                    for (a, b), ch in zip(spots, name):
                        chars[a][b], styles[a][b] = ch, "cyan"
                        taken.add((a, b))
                    break
        if point in together:  # the target or box under a robot: shown by its colour, as the goal
            styles[point[0]][point[1]] += " on dark_red"
        if mission.goal is not None:  # on top of whatever is there, by its colour: the goal never hides
            r, c = cell(mission.goal.real, mission.goal.imag)
            if (r, c) in taken:
                styles[r][c] += " on dark_goldenrod"
            else:
                chars[r][c], styles[r][c] = "G", "bold yellow"
        grid = Text(no_wrap=True, overflow="crop")
        for r in range(rows):
            for ch, style in zip(chars[r], styles[r]):
                grid.append(ch, style=style or None)
            grid.append("\n")
        for k, line in enumerate(legend):
            grid.append_text(line)
            if k < len(legend) - 1:
                grid.append("\n")
        t = env["step"] * dt
        if sizes.compact:
            title = f"arena  ep {env['episode']}  t {t:.1f} s"
        else:
            title = f"arena: {env['mission']}  episode {env['episode']}  t = {t:5.1f} s"
            if mission.senses:
                title += f"  sensing {mission.sensing_radius:.2f} m"
        return Panel(grid, title=title, title_align="left")

    def _legend(self, found: bool, width: int) -> list[Text]:
        """What the arena's marks mean, on as many lines of ``width`` as it takes (none cut: at 80 columns it
        is two)."""
        mission = self.model.mission
        entries = [
            [("→", "bold cyan"), ("0", "cyan"), (" robot 0", None)],
            [(TOGETHER, "bold magenta"), (" robots on one spot", None)],
        ]
        thing = f" {mission.observed or 'object'}" + ("" if found else " not found")
        entries.append([(mission.marker if found else "?", "bold red" if found else "bold yellow"), (thing, None)])
        if mission.goal is not None:
            entries.append([("G", "bold yellow"), (" goal", None)])
        return legend_lines(entries, width)

    # --- the robots -----------------------------------------------------------------------

    def _robots(self, env: dict | None, status: dict | None, alive: dict[int, bool], sizes: Sizes, width: int):
        n, size = self.model.n, sizes.group
        title = "robots" if size == 1 else f"robots, {size} to a row"
        if env is None:
            return Panel(Text(""), title=title, title_align="left")
        poses = np.asarray(env["poses"], dtype=float)
        shares = np.asarray(status["shares"] if status is not None else [0.0] * n, dtype=float)
        ages = np.asarray(env["ages"], dtype=float)
        before = self.prev_env
        gap = env["tick"] - before["tick"] if before else 0
        v = w = np.full(n, np.nan)
        if before is not None and before["episode"] == env["episode"] and gap > 0:
            old = np.asarray(before["poses"], dtype=float)
            v = np.hypot(*(poses[:, :2] - old[:, :2]).T) / (gap * self.model.dt)
            w = (np.remainder(poses[:, 2] - old[:, 2] + np.pi, 2 * np.pi) - np.pi) / (gap * self.model.dt)
        self.prev_env = env
        id_width = len(f"{n - 1}–{n - 1}") if size > 1 else len(str(n - 1))
        # Every column with its width, the most wanted first: kept while they fit.
        columns = [
            ("id" if size == 1 else "ids", max(2, id_width)),
            ("mode", 8 if size == 1 else 10),
            ("x", 5),
            ("y", 5),
            ("v", 5),
            ("ψ", 5),
            ("ω", 5),
            ("share", 8),
            ("age ms", 6),
        ]
        shown, used = [], -1
        for name, w_ in columns:
            if used + 1 + w_ <= width:
                shown.append((name, w_))
                used += 1 + w_
        shown.sort(key=lambda c: ORDER.index(c[0]))
        table = Table(box=None, padding=(0, 1, 0, 0), show_edge=False, expand=False)
        for name, w_ in shown:
            table.add_column(name, justify="right" if name != "mode" else "left", min_width=w_, no_wrap=True)
        for a in range(0, n, size):
            rows = slice(a, min(a + size, n))
            ids = range(a, rows.stop)
            modes = [mode_of(i, status, alive) for i in ids]
            if size == 1:
                mode = Text(modes[0], style=MODE_STYLE.get(modes[0], "bold magenta"))
            else:
                auto = sum(m == "AUTO" for m in modes)
                mode = Text(f"{auto}/{len(modes)} AUTO", style="green" if auto == len(modes) else "bold red")
            speed, turn = float(np.mean(v[rows])), float(np.mean(w[rows]))
            cells: dict[str, str | Text] = {
                "id": str(a),
                "ids": f"{a}–{rows.stop - 1}",
                "x": f"{np.mean(poses[rows, 0]):+.2f}",
                "y": f"{np.mean(poses[rows, 1]):+.2f}",
                "ψ": f"{poses[a, 2]:+.2f}" if size == 1 else "·",
                "v": "—" if math.isnan(speed) else f"{speed:.3f}",
                "ω": "—" if math.isnan(turn) else f"{turn:+.2f}",
                "share": f"{np.sum(shares[rows]):.2e}",
                "age ms": f"{1e3 * np.max(ages[rows]):.1f}",
                "mode": mode,
            }
            table.add_row(*(cells[name] for name, _ in shown))
        return Panel(table, title=title, title_align="left")

    # --- the coordinator's side -------------------------------------------------------------

    def _behavior(self, status: dict | None, width: int) -> tuple[Panel, int]:
        """The behavior's panel and its height."""
        if status is None:
            return Panel(Text("waiting for the coordinator…"), title="behavior", title_align="left"), 3
        phi = status["phi"]
        text = Text(no_wrap=True, overflow="ellipsis")
        text.append(label(status["behavior"]), style="bold")
        # The status's epoch counts the run's switches; said as such ("epoch 1" beside "ep 1" read as training's).
        text.append(f"  the run's behavior #{status['epoch'] + 1}\n")
        text.append(f"θ = {status['theta']:.3f} m  φ = ({phi[0]:+.2f}, {phi[1]:+.2f})\n")
        energy = f"energy {status['energy']:.2e}  ε {status['threshold']:.1e}  "
        text.append(energy)
        text.append(sparkline(self.energy, width - len(energy)) + "\n", style="cyan")
        rejected = status["rejected"]
        reasons = ", ".join(f"{k}: {v}" for k, v in sorted(rejected.get("reasons", {}).items()))
        text.append(f"rejected messages {rejected.get('total', 0)}" + (f" ({reasons})" if reasons else ""))
        extra: list[tuple[str, str]] = []
        known = status["known"]
        if known:
            box = known["box"]
            found = known["found"]
            line = f"box found at ({box[0]:+.2f}, {box[1]:+.2f})" if found else "box not found: searching"
            extra.append((line, "bold green" if found else "bold yellow"))
        if status.get("waiting"):
            extra.append((f"PAUSED: waiting for {', '.join(status['waiting'])}", "bold red"))
        team = status.get("team", [])
        if 0 < len(team) < self.model.n:
            left_out = sorted(set(range(self.model.n)) - set(team))
            extra.append((f"DEGRADED: carrying on without robot(s) {', '.join(map(str, left_out))}", "bold yellow"))
        for o in status["overrides"]:
            extra.append(
                (
                    f"OVERRIDE: robot {o['robot']} {o['override']}, by session {o['session']} ({o['bridge']})",
                    "bold magenta",
                )  # fmt: skip
            )
        for line, style in extra:
            text.append("\n" + line, style=style)
        return Panel(text, title="behavior", title_align="left"), 6 + len(extra)

    def _q_table(self, status: dict | None, width: int, compact: bool) -> tuple[RenderableType, int] | None:
        """The Q-table's panel and its height (None: the run has no table, it learns nothing)."""
        if status is None or not status["q"]:
            return None
        q = np.asarray(status["q"], dtype=float)
        names = self.model.library.names
        states = self.model.mission.state_names
        if q.ndim != 2 or q.shape[0] != len(states) or q.shape[1] % len(names):
            return None  # not this run's table
        q = q.reshape(len(states), len(names), -1).max(axis=2)  # learned switching: each behavior's best rule
        column = (width - max(len(s) for s in states)) // len(names) - 1
        full = column >= FULL_NAME
        wide = column >= 8  # room for two decimals
        q = q + 0.0  # no "-0"
        values = [f"{v:.2f}" if wide else f"{v:.0f}" for v in q.ravel()]
        value_width = max(max(len(v) for v in values), 2 if full else max(len(initials(n)) for n in names))
        # The states' names take what the values leave; where that is too little, the rows are numbered and the
        # names are written out below (they were cut: "contact, f…" at 80 columns).
        longest = max(len(s) for s in states)
        numbered = min(longest, width - len(names) * (value_width + 1) - 1) < longest
        rows = [str(s) for s in range(len(states))] if numbered else list(states)
        table = Table(box=None, padding=(0, 1, 0, 0), show_edge=False)
        table.add_column("state", no_wrap=True, width=max(5, max(len(r) for r in rows)))
        for name in names:
            table.add_column(label(name) if full else initials(name), justify="right", no_wrap=not full,
                             min_width=value_width if not full else min(column, 16))  # fmt: skip
        lo, hi = float(q.min()), float(q.max())
        for s, row in enumerate(q):
            cells = []
            for value in row:
                level = 0 if hi == lo else int((value - lo) / (hi - lo) * (len(HEAT) - 1) + 0.5)
                cells.append(Text(f"{value:.2f}" if wide else f"{value:.0f}", style=HEAT[level]))
            table.add_row(rows[s], *cells)
        header = 2 if full and any(" " in label(n) for n in names) else 1
        legend: list[Text] = []
        if numbered:
            legend += legend_lines([[(f"{k} ", "bold"), (name, "dim")] for k, name in enumerate(states)], width, " · ")
        if not full and not compact:
            legend += legend_lines([[(f"{initials(n)} {label(n)}", "dim")] for n in names], width, " · ")
        return Panel(Group(table, *legend), title="Q-table", title_align="left"), len(states) + header + len(legend) + 2

    def _returns(self, status: dict | None, width: int) -> Panel:
        text = Text(no_wrap=True, overflow="crop")
        if status is not None:
            returns = [e["return"] for e in status["episodes"]]
            line = f"episodes {len(returns)}"
            if returns:
                line += f"  last {returns[-1]:.2f}  mean {np.mean(returns):.2f}  "
            text.append(line)
            text.append(sparkline(returns, width - len(line)), style="cyan")
        return Panel(text, title="returns", title_align="left")

    def _switches(self, status: dict | None, lines: int, compact: bool) -> Panel:
        """The last switches, as many as its ``lines`` hold, newest last."""
        text = Text(no_wrap=True, overflow="ellipsis")
        if status is not None:
            dt, episode = self.model.dt, "ep" if compact else "episode"
            shown = [
                f"{s['tick'] * dt:6.1f} s  {episode} {s['episode']}  → {label(s['behavior'])}  θ {s['theta']:.2f} m"
                for s in status["switches"][-lines:]
            ]
            text.append("\n".join(shown))
        return Panel(text, title="switches", title_align="left")
