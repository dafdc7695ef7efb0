"""What ``swarm up``, ``swarm status`` and ``swarm replay`` show: a live view on a terminal (laid out for its size:
:mod:`swarm.launcher.panels`), plain log lines elsewhere, a summary after.
"""

from __future__ import annotations

import math
import sys
import time
from collections import deque

from rich import box
from rich.console import Console, RenderableType
from rich.live import Live
from rich.table import Table
from rich.text import Text

from swarm import health
from swarm.health import HEALTH_SETTLE, HEALTH_WINDOW
from swarm.launcher.panels import View
from swarm.model import Model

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

    def settled(self) -> bool:
        """Whether the ticks seen span enough time (:data:`~swarm.health.HEALTH_SETTLE`) for their late share to
        mean anything: the first tick or two of a run, late while every process starts, read "100 % late"."""
        return len(self.seen) >= 2 and self.seen[-1][0] - self.seen[0][0] >= HEALTH_SETTLE

    def unsafe(self) -> bool:
        return self.env is not None and (self.env["collisions"] > 0 or self.env["contacts"] > 0)

    def figures(self) -> dict[str, float | int]:
        """The health figures now (see :mod:`swarm.health`); a world must have been seen."""
        assert self.env is not None, "health needs an environment message"
        return health.figures(self.late_share(), self.env["ages"], self.env)

    def holding(self) -> bool:
        """Whether real time is held, as far as can be told yet (not before the late share is settled)."""
        return not self.settled() or health.holding(self.late_share())

    def line(self, width: int = 200) -> Text:
        """One line of at most ``width`` columns, red when robots have been unsafe or real time is not held, with
        the figures (shorter words where the terminal is narrow)."""
        if self.env is None:
            return Text("health: waiting for the world's first tick", style="dim", no_wrap=True, overflow="crop")
        f = self.figures()
        late, p50, p99 = 100 * f["late"], 1e3 * f["command_age_p50"], 1e3 * f["command_age_p99"]
        closest, breaches, contacts = f"{f['closest']:.3f}", f["breaches"], f["contacts"]
        held, settled = self.holding(), self.settled()
        share, tight = (f"{late:.0f} %", f"{late:.0f}%") if settled else ("— %", "—%")
        # From the fullest words to the fewest: the first that fits the terminal (120 columns cut the first).
        lines = [
            f"health: late {share} of the last second  command age p50 {p50:.0f} ms p99 {p99:.0f} ms  closest "
            f"this episode {closest} m  breaches {breaches}  contacts {contacts}"
            + ("" if held else "  — this machine is not holding real time at this --speed"),
            f"late {share:>5}  age p50 {p50:3.0f} p99 {p99:4.0f} ms  episode's closest {closest} m  breaches "
            f"{breaches}  contacts {contacts}" + ("" if held else "  NOT REAL TIME"),
            ("" if held else "NOT REAL TIME ")
            + f"late {tight}  age {p50:.0f}/{p99:.0f} ms  closest {closest} m  breaches {breaches}  "
            f"contacts {contacts}",
            ("NOT REAL TIME " if not held else "")
            + f"late {tight} age {p50:.0f}/{p99:.0f}ms closest {closest}m breaches {breaches} contacts {contacts}",
        ]
        text = next((line for line in lines if len(line) <= width), lines[-1])
        if self.unsafe() or not held:
            style = "bold red"
        else:
            style = "yellow" if settled and health.strained(self.late_share()) else "green"
        return Text(text, style=style, no_wrap=True, overflow="crop")


SUMMARY_COLUMNS = (
    "episode", "return", "goal (s)", "behaviors", "collisions", "contacts", "closest (m)", "late", "age p50/p99 (ms)"
)  # fmt: skip
SUMMARY_COLUMNS_SHORT = ("ep", "return", "goal s", "runs", "coll.", "cont.", "closest m", "late", "age ms 50/99")
SUMMARY_WIDE = 112  # columns the end-of-run table needs with its long headers


def counted(n: int, noun: str) -> str:
    """``n`` and ``noun``, plural but for one ("1 episode", "2 episodes")."""
    return f"{n} {noun}{'' if n == 1 else 's'}"


def fitted_table(title: str, width: int, natural: int) -> tuple[Table, bool]:
    """A table for a terminal ``width`` wide, and whether it is compact: below the table's ``natural`` width (with
    its long headers), short headers and no side borders, not headers and figures cut to "episo…" (an 80-column
    terminal cut every one)."""
    compact = width < natural
    if compact:
        return Table(title=title, box=box.SIMPLE_HEAD, padding=(0, 1, 0, 0), show_edge=False), True
    return Table(title=title), False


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
        self.view = View(model)
        self.last_status_tick = -1
        self.last_draw = 0.0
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
            self.view.remember(status["energy"])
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
            f"episode {e['episode']}: return {e['return']:.2f}{goal}, {counted(e['switches'], 'behavior')}, "
            f"{counted(e['collisions'], 'collision')}, closest {e['min_separation']:.3f} m, "
            f"{100 * e.get('late', 0.0):.0f} % late, command age p50 {1e3 * e.get('command_age_p50', 0.0):.0f} ms "
            f"p99 {1e3 * e.get('command_age_p99', 0.0):.0f} ms{paused}"
        )

    # --- the live view ----------------------------------------------------------------

    def render(
        self,
        status: dict | None,
        env: dict | None,
        alive: dict[int, bool] | None = None,
        size: tuple[int, int] | None = None,
    ) -> RenderableType:
        """The whole view, laid out for a terminal of ``size`` (columns, rows; default: this one's)."""
        width, height = size or (self.out.size.width, self.out.size.height)
        return self.view.render(status, env, alive or {}, self.health.line(width), width, height)

    # --- after -----------------------------------------------------------------------------

    def close(self) -> None:
        if self.live is not None:
            self.live.stop()

    def summary(self, outcome) -> None:
        if self.quiet:
            return
        count = len(outcome.episodes)
        cut = " and one cut short" if outcome.partial is not None else ""
        title = f"{self.model.mission.name}: {counted(count, 'episode')}{cut} over Zenoh"
        table, compact = fitted_table(title, self.out.width, SUMMARY_WIDE)
        for column in SUMMARY_COLUMNS_SHORT if compact else SUMMARY_COLUMNS:
            table.add_column(column, justify="right", no_wrap=compact)
        rows = [*outcome.episodes, *([] if outcome.partial is None else [outcome.partial])]
        for e in rows:
            goal = "—" if not self.model.mission.has_goal else (f"{e['time_to_goal']:.1f}" if e["reached"] else "no")
            partial = e is outcome.partial
            table.add_row(
                f"{e['episode']}{'*' if compact else ' (partial)'}" if partial else str(e["episode"]),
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
        if compact and outcome.partial is not None:
            self.out.print(f"* episode {outcome.partial['episode']} was cut short: its record until the stop")
        self.out.print(
            f"rejected messages: {outcome.rejected}  restarts: {outcome.restarts}"
            + ("  (interrupted)" if outcome.interrupted is not None else "")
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
            "partial": outcome.partial,  # the episode a stop cut short (its return and record so far), or null
            "paused": [e.get("paused", 0.0) for e in outcome.episodes],
            "degraded": [e.get("degraded", 0.0) for e in outcome.episodes],
            **{k: [e.get(k, 0.0) for e in outcome.episodes] for k in ("late", "command_age_p50", "command_age_p99")},
        }
