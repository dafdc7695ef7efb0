"""The batched engine's commands: ``swarm train`` and ``swarm eval``."""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from swarm import policy_file
from swarm.commands.common import (
    ConfigOpt,
    Meter,
    MissionOpt,
    PolicyMissionOpt,
    RobotsOpt,
    SeedOpt,
    TrainEpisodesOpt,
    check_count,
    check_output,
    check_record_dir,
    check_run,
    err,
    model_of,
    policy_or_model,
    train_first,
    train_with_progress,
)
from swarm.engine import EpisodeResult, Trace
from swarm.errors import SwarmError
from swarm.evaluation import (
    evaluate,
    plot,
    plot_learning,
    plot_timeline,
    plot_trajectory,
    policies_to_compare,
    report,
    sequence_plot_paths,
    shown_episodes,
)
from swarm.model import Model


def train(
    mission: str = MissionOpt,
    robots: int | None = RobotsOpt,
    episodes: int | None = typer.Option(
        None, "--episodes", help="training episodes (default: the mission file's, 1000)"
    ),
    seed: int = SeedOpt,
    out: Path | None = typer.Option(None, "--out", help="policy file to write (default: <mission>.policy.json)"),
    plot_path: Path | None = typer.Option(
        None, "--plot", help="also draw the learning curve to FILE.png (mean return per round of actors, a band)"
    ),
    config_file: Path | None = ConfigOpt,
) -> None:
    """Learn a policy in the batched engine (Algorithm 1) and write it atomically."""
    check_count(seed, "--seed", 0)
    model = model_of(mission, config_file, robots)
    episodes = model.learning.episodes if episodes is None else episodes
    check_count(episodes, "--episodes", 1)
    out = Path(f"{model.mission.name}.policy.json") if out is None else out
    check_output(out, "--out")
    if plot_path is not None:
        check_output(plot_path, "--plot")
    results: list[EpisodeResult] = []
    trained = train_with_progress(model, episodes, seed, quiet=False, results=results)
    try:
        policy_file.save(out, trained, model)
    except OSError as exc:
        raise SwarmError(f"cannot write policy file {out}: {exc.strerror}") from None
    err.print(f"policy written to {out}")
    if plot_path is not None:
        try:
            plot_learning(model, results, plot_path)
        except OSError as exc:
            raise SwarmError(f"cannot write plot {plot_path}: {exc.strerror}") from None
        err.print(f"learning curve drawn to {plot_path}")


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
            name,
            f"{row['mean_return']:.2f}",
            f"{row['std_return']:.2f}",
            success,
            ttg,
            str(row["collisions"]),
            style=style,
        )
    return table


def recording_name(policy: str, episode: int) -> Path:
    """Where ``swarm eval --record DIR`` writes a policy's episode, under DIR."""
    return Path(policy.replace(":", "-")) / f"episode-{episode:03d}.mcap"


def _recorder(model: Model, root: Path) -> Callable[[EpisodeResult, Trace, str], None]:
    """Each finished episode to its recording under ``root``."""
    from swarm.launcher.foxglove import record_episode

    root.mkdir(exist_ok=True)

    def write(result: EpisodeResult, trace: Trace, policy: str) -> None:
        path = root / recording_name(policy, result.index)
        try:
            path.parent.mkdir(exist_ok=True)
            record_episode(model, result, trace, path, policy)
        except OSError as exc:
            raise SwarmError(f"cannot write recording {path}: {exc.strerror}") from None

    return write


def _counter(meter: Meter, policies: list, episodes: int) -> Callable[[EpisodeResult], None]:
    """Each finished evaluation episode to ``meter``: a stage when it completes its policy's episodes."""
    left = [episodes] * len(policies)

    def count(result: EpisodeResult) -> None:
        p = result.index // episodes
        left[p] -= 1
        finished = sum(k == 0 for k in left)
        note = f"{finished} of {len(policies)} policies done"
        meter.step(f"{policies[p].name} done, {note}" if left[p] == 0 else note, left[p] == 0)

    return count


def evaluate_command(
    mission: str | None = PolicyMissionOpt,
    policy: Path | None = typer.Option(None, "--policy", help="policy file (default: train one first)"),
    episodes: int = typer.Option(50, "--episodes", help="evaluation episodes per policy"),
    seed: int = typer.Option(0, "--seed", help="evaluation seed (its episodes are never used in training)"),
    plot_path: Path | None = typer.Option(None, "--plot", help="plot to write (default: <mission>-eval.png)"),
    json_out: bool = typer.Option(False, "--json", help="print one JSON object instead of the table"),
    robots: int | None = RobotsOpt,
    config_file: Path | None = ConfigOpt,
    train_episodes: int | None = TrainEpisodesOpt,
    record: Path | None = typer.Option(
        None,
        "--record",
        help="a new or empty directory to write every evaluated episode of every policy to, as Foxglove "
        "recordings (POLICY/episode-NNN.mcap, docs/foxglove.md); about 1 s and 2.5 MB per 2-minute episode",
    ),
) -> None:
    """Compare the trained policy with random, ad-hoc and each behavior alone (SPEC §5)."""
    check_run(episodes, 1, seed, train_episodes)
    trained, model = policy_or_model(mission, policy, config_file, robots)  # the files read: no work yet
    plot_path = Path(f"{model.mission.name}-eval.png") if plot_path is None else plot_path
    timeline_path, trajectory_path = sequence_plot_paths(plot_path)
    for path in (plot_path, timeline_path, trajectory_path):
        check_output(path, "--plot")
    if record is not None:
        check_record_dir(record, "--record")
    if trained is None:
        trained, _ = train_first(model, train_episodes, json_out, "no --policy given: training one first")
    start = time.perf_counter()
    recorder = None if record is None else _recorder(model, record)
    compared = policies_to_compare(model, trained.policy)
    with Meter(f"evaluating {model.mission.name}", len(compared) * episodes, quiet=json_out) as meter:
        rep = report(
            model,
            evaluate(model, compared, episodes, seed, on_episode=_counter(meter, compared, episodes), record=recorder),
        )
    try:
        plot(rep, plot_path)
        shown = shown_episodes(model, trained.policy, seed=seed)
        plot_timeline(model, shown, timeline_path)
        plot_trajectory(model, shown[0], trajectory_path)
    except OSError as exc:
        raise SwarmError(f"cannot write plot {plot_path}: {exc.strerror}") from None
    if json_out:
        sys.stdout.write(json.dumps(rep) + "\n")
        return
    out = Console(width=None if sys.stdout.isatty() else 120)  # a pipe or a file gets the whole table
    out.print(_table(rep))
    if rep["rho"] is not None:
        out.print(f"normalised score ρ = (J_trained − J_random) / (J_adhoc − J_random) = [bold]{rep['rho']:.3f}[/bold]")
    if rep["margin"] is not None:
        gain = rep["margin"]
        out.print(
            f"trained − best alone ({gain['over']}): [bold]{gain['difference']:+.2f}[/bold] ± {gain['se']:.2f} "
            "(standard error of the episode-by-episode difference)"
        )
    if record is not None:
        out.print(f"every episode recorded to {record}/<policy>/episode-NNN.mcap (open them in Foxglove)")
    out.print(
        f"evaluated in {time.perf_counter() - start:.1f} s; plots written to {plot_path} (returns), "
        f"{timeline_path} (the trained policy's behaviors over time) and {trajectory_path} (the arena at three moments)"
    )
