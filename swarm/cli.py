"""The ``swarm`` command: train and evaluate in the batched engine.

Bad input never shows a traceback: it prints ``swarm: error: <what>`` on one
line and exits with code 2, and no file is written.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from collections import deque
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from swarm import config, policy_file
from swarm.errors import SwarmError
from swarm.evaluation import evaluate, plot, policies_to_compare, report
from swarm.model import Model
from swarm.policy_file import PolicyFile
from swarm.training import train as train_policy

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Learn which coordinated behavior a robot team should run next (Pierpaoli et al.).",
)
err = Console(stderr=True)

MissionOpt = typer.Option(..., "--mission", "-m", help="convoy or box")
RobotsOpt = typer.Option(None, "--robots", "-n", help="team size (default: the mission file's, 5)")
SeedOpt = typer.Option(0, "--seed", help="training seed")
ConfigOpt = typer.Option(None, "--config", help="TOML file overriding any constant of the mission, robot or library files")


def _model(mission: str, config_file: Optional[Path], robots: Optional[int]) -> Model:
    return Model.from_config(config.load(mission, config_file, robots))


def _check_count(value: int, name: str, least: int) -> None:
    if value < least:
        raise SwarmError(f"{name} must be at least {least}, got {value}")


def _check_output(path: Path, what: str) -> None:
    """Fail before any work when ``path`` cannot be written."""
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise SwarmError(f"{what} {path} is a directory")
    if parent.exists() and not parent.is_dir():
        raise SwarmError(f"{what} {path}: {parent} is not a directory")
    if parent.is_dir():
        try:  # find out now, not after minutes of training
            tempfile.TemporaryFile(dir=parent).close()
        except OSError as exc:
            raise SwarmError(f"{what} {path}: cannot write in {parent} ({exc.strerror})") from None


def _train(model: Model, episodes: int, seed: int, quiet: bool) -> PolicyFile:
    """Train with a progress bar on stderr (episodes/s, mean return of the last 50, ε)."""
    recent: deque[float] = deque(maxlen=50)
    columns = (
        TextColumn("[bold]training {task.fields[mission]}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]:>6.1f} ep/s  mean return {task.fields[ret]:>8.2f}  ε {task.fields[eps]:.3f}"),
        TimeElapsedColumn(),
    )
    start = time.perf_counter()
    with Progress(*columns, console=err, disable=quiet, transient=False) as progress:
        task = progress.add_task("train", total=episodes, mission=model.mission.name, rate=0.0, ret=0.0, eps=1.0)

        def tick(result, epsilon: float) -> None:
            recent.append(result.ret)
            rate = progress.tasks[0].completed / max(time.perf_counter() - start, 1e-9)
            progress.update(task, advance=1, rate=rate, ret=sum(recent) / len(recent), eps=epsilon)

        policy, _ = train_policy(model, episodes=episodes, seed=seed, on_episode=tick)
    if not quiet:
        err.print(f"trained {episodes} episodes in {time.perf_counter() - start:.1f} s")
    return PolicyFile(model.mission.name, model.table, policy, seed, episodes)


@app.command()
def train(
    mission: str = MissionOpt,
    robots: Optional[int] = RobotsOpt,
    episodes: Optional[int] = typer.Option(None, "--episodes", help="training episodes (default: the mission file's, 1000)"),
    seed: int = SeedOpt,
    out: Optional[Path] = typer.Option(None, "--out", help="policy file to write (default: <mission>.policy.json)"),
    config_file: Optional[Path] = ConfigOpt,
) -> None:
    """Learn a policy in the batched engine (Algorithm 1) and write it atomically."""
    _check_count(seed, "--seed", 0)
    model = _model(mission, config_file, robots)
    episodes = model.learning.episodes if episodes is None else episodes
    _check_count(episodes, "--episodes", 1)
    out = Path(f"{mission}.policy.json") if out is None else out
    _check_output(out, "--out")
    trained = _train(model, episodes, seed, quiet=False)
    try:
        policy_file.save(out, trained, model)
    except OSError as exc:
        raise SwarmError(f"cannot write policy file {out}: {exc.strerror}") from None
    err.print(f"policy written to {out}")


def _table(rep: dict) -> Table:
    table = Table(title=f"{rep['mission']}: {rep['episodes']} evaluation episodes on unseen seeds")
    table.add_column("policy", no_wrap=True)
    for column in ("mean J", "std J", "success", "to goal (s)", "collisions"):
        table.add_column(column, justify="right")
    for name, row in rep["policies"].items():
        success = "—" if row["success_rate"] is None else f"{100 * row['success_rate']:.0f} %"
        ttg = "—" if row["mean_time_to_goal"] is None else f"{row['mean_time_to_goal']:.1f}"
        style = "bold" if name == "trained" else None
        table.add_row(
            name, f"{row['mean_return']:.2f}", f"{row['std_return']:.2f}", success, ttg, str(row["collisions"]), style=style
        )
    return table


@app.command("eval")
def evaluate_command(
    mission: str = MissionOpt,
    policy: Optional[Path] = typer.Option(None, "--policy", help="policy file (default: train one first)"),
    episodes: int = typer.Option(50, "--episodes", help="evaluation episodes per policy"),
    seed: int = typer.Option(0, "--seed", help="evaluation seed (its episodes are never used in training)"),
    plot_path: Optional[Path] = typer.Option(None, "--plot", help="plot to write (default: <mission>-eval.png)"),
    json_out: bool = typer.Option(False, "--json", help="print one JSON object instead of the table"),
    robots: Optional[int] = RobotsOpt,
    config_file: Optional[Path] = ConfigOpt,
    train_episodes: Optional[int] = typer.Option(None, "--train-episodes", help="episodes when training first"),
) -> None:
    """Compare the trained policy with random, ad-hoc and each behavior alone (SPEC §5)."""
    _check_count(episodes, "--episodes", 1)
    _check_count(seed, "--seed", 0)
    if train_episodes is not None:
        _check_count(train_episodes, "--train-episodes", 1)
    plot_path = Path(f"{mission}-eval.png") if plot_path is None else plot_path
    _check_output(plot_path, "--plot")
    if policy is not None:
        if config_file is not None or robots is not None:
            raise SwarmError("--config and --robots come from the policy file; leave them out with --policy")
        trained, model = policy_file.load(policy, mission)
    else:
        model = _model(mission, config_file, robots)
        if not json_out:
            err.print("no --policy given: training one first")
        n = model.learning.episodes if train_episodes is None else train_episodes
        trained = _train(model, n, 0, quiet=json_out)
    start = time.perf_counter()
    rep = report(model, evaluate(model, policies_to_compare(model, trained.policy), episodes, seed))
    try:
        plot(rep, plot_path)
    except OSError as exc:
        raise SwarmError(f"cannot write plot {plot_path}: {exc.strerror}") from None
    if json_out:
        sys.stdout.write(json.dumps(rep) + "\n")
        return
    out = Console(width=None if sys.stdout.isatty() else 120)  # a pipe or a file gets the whole table
    out.print(_table(rep))
    if rep["rho"] is not None:
        out.print(f"normalised score ρ = (J_trained − J_random) / (J_adhoc − J_random) = [bold]{rep['rho']:.3f}[/bold]")
    out.print(f"evaluated in {time.perf_counter() - start:.1f} s; plot written to {plot_path}")


def _say(message: str) -> None:
    err.print(message, markup=False, highlight=False, soft_wrap=True)


def main() -> None:
    """Entry point: run the app, turning every user error into one line and exit code 2."""
    try:
        app(standalone_mode=False)
    except SwarmError as exc:
        _say(f"swarm: error: {exc}")
        sys.exit(2)
    except (KeyboardInterrupt, typer.Abort):
        _say("swarm: interrupted")
        sys.exit(130)
    except typer.TyperException as exc:  # typer's own usage errors (its vendored click)
        ctx = getattr(exc, "ctx", None)
        if type(exc).__name__ == "NoArgsIsHelpError" and ctx is not None:
            _say(ctx.get_help())
        else:
            _say(f"swarm: error: {exc.format_message()}")
        sys.exit(getattr(exc, "exit_code", 2))


if __name__ == "__main__":
    main()
