"""The batched engine's commands: ``swarm train`` and ``swarm eval``."""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

from swarm import policy_file
from swarm.commands.common import (
    BehaviorOpt,
    ConfigOpt,
    Meter,
    MissionOpt,
    PolicyMissionOpt,
    RobotsOpt,
    SeedOpt,
    TrainEpisodesOpt,
    behavior_names,
    check_count,
    check_output,
    check_record_dir,
    check_run,
    err,
    model_of,
    parse_seeds,
    policy_or_model,
    train_first,
    train_with_progress,
)
from swarm.engine import EpisodeResult, Trace
from swarm.errors import SwarmError
from swarm.evaluation import (
    evaluate,
    label,
    plot,
    plot_learning,
    plot_seeds,
    plot_timeline,
    plot_trajectory,
    policies_to_compare,
    report,
    report_seeds,
    seed_name,
    seed_report,
    seeds_plot_path,
    sequence_plot_paths,
    shown_episodes,
)
from swarm.model import Model
from swarm.policies import Policy

SeedsOpt = typer.Option(
    None, "--seeds", help="several training seeds, each trained in turn: a range or a list, e.g. 0-4 or 0,2,7"
)


DecentralizedOpt = typer.Option(
    False,
    "--decentralized",
    help="the robots learn, each its own Q-table mixed with its ring neighbours', and run the vote of their "
    "proposals (decentralized Q-learning, docs/model.md)",
)


def seed_path(out: Path, seed: int) -> Path:
    """Where ``swarm train --seeds`` writes the policy of ``seed``: beside ``out``, named after it
    (``box.policy.json`` → ``box.policy.seed3.json``)."""
    return out.with_name(f"{out.stem}.seed{seed}{out.suffix}")


def train(
    mission: str = MissionOpt,
    robots: int | None = RobotsOpt,
    episodes: int | None = typer.Option(
        None, "--episodes", help="training episodes (default: the mission file's, 1000)"
    ),
    seed: int = SeedOpt,
    seeds_text: str | None = SeedsOpt,
    out: Path | None = typer.Option(
        None, "--out", help="policy file to write (default: <mission>.policy.json; with --seeds, FILE.seedS.json each)"
    ),
    plot_path: Path | None = typer.Option(
        None,
        "--plot",
        help="also draw the learning curve to FILE.png (mean return per round of actors, a band; with --seeds, the "
        "band over the seeds)",
    ),
    config_file: Path | None = ConfigOpt,
    behavior: Optional[list[Path]] = BehaviorOpt,
    force: bool = typer.Option(False, "--force", help="write over an existing --out"),
    decentralized: bool = DecentralizedOpt,
) -> None:
    """Learn a policy in the batched engine (Algorithm 1) and write it atomically; with --seeds, one per seed."""
    check_count(seed, "--seed", 0)
    if seeds_text is not None and seed != 0:
        raise SwarmError("give --seed or --seeds, not both")
    seeds = [seed] if seeds_text is None else parse_seeds(seeds_text)
    model = model_of(mission, config_file, robots, behavior_names(behavior))
    episodes = model.learning.episodes if episodes is None else episodes
    check_count(episodes, "--episodes", 1)
    out = Path(f"{model.mission.name}.policy.json") if out is None else out
    outs = {s: out if seeds_text is None else seed_path(out, s) for s in seeds}
    for path in outs.values():
        check_output(path, "--out")
        if path.exists() and not force:  # a policy may be minutes of training: never replaced without a word
            raise SwarmError(f"--out {path} exists: give --force to write over it, or another --out")
    if plot_path is not None:
        check_output(plot_path, "--plot")
    runs: dict[int, list[EpisodeResult]] = {}
    written: list[Path] = []
    try:
        for s, path in outs.items():
            runs[s] = []
            trained = train_with_progress(
                model, episodes, s, quiet=False, results=runs[s], several=len(seeds) > 1, decentralized=decentralized
            )
            try:
                policy_file.save(path, trained, model)
            except OSError as exc:
                raise SwarmError(f"cannot write policy file {path}: {exc.strerror}") from None
            err.print(f"policy written to {path}")
            written.append(path)
    except KeyboardInterrupt:  # Ctrl-C: what was written stays, the training under way is lost
        kept = f"kept {', '.join(map(str, written))}" if written else "nothing written"
        err.print(f"{kept}; the training under way is lost", soft_wrap=True)
        raise
    if plot_path is not None:
        try:
            plot_learning(model, runs, plot_path)
        except OSError as exc:
            raise SwarmError(f"cannot write plot {plot_path}: {exc.strerror}") from None
        err.print(f"learning curve drawn to {plot_path}")


EVAL_COLUMNS = ("mean J", "std J", "success", "to goal (s)", "collisions")
EVAL_COLUMNS_SHORT = ("mean J", "std J", "success", "goal s", "coll.")
EVAL_WIDE = 96  # columns the evaluation's table needs with its long headers and the longest policy names


def _table(rep: dict, width: int) -> Table:
    """Each policy's row of an evaluation, fitted to a terminal ``width`` wide
    (:func:`swarm.launcher.view.fitted_table`)."""
    from swarm.launcher.view import fitted_table

    table, compact = fitted_table(
        f"{rep['mission']}: {rep['episodes']} evaluation episodes on unseen seeds", width, EVAL_WIDE
    )
    table.add_column("policy", no_wrap=True)
    for column in EVAL_COLUMNS_SHORT if compact else EVAL_COLUMNS:
        table.add_column(column, justify="right", no_wrap=compact)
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


def _seeds_table(rep: dict) -> Table:
    """Each training seed's row of an evaluation over seeds, and their mean with its confidence interval."""
    over, level = rep["over_seeds"], f"{100 * rep['confidence']:.0f} %"
    against = rep["seeds"][0]["margin"]["over"] if rep["seeds"][0]["margin"] else None
    table = Table(title=f"{rep['mission']}: {len(rep['seeds'])} training seeds, each on the same unseen episodes")
    table.add_column("training seed", no_wrap=True)
    columns = ["mean J", "success"] + ([f"− {label(against)} ± SE"] if against else []) + (["ρ"] if over["rho"] else [])
    for column in columns:
        table.add_column(column, justify="right")

    def cells(mean_return, success, margin, rho) -> list[str]:
        row = [mean_return, success] + ([margin] if against else []) + ([rho] if over["rho"] else [])
        return row

    for row in rep["seeds"]:
        success = "—" if row["success_rate"] is None else f"{100 * row['success_rate']:.0f} %"
        margin = f"{row['margin']['difference']:+.2f} ± {row['margin']['se']:.2f}" if against else ""
        rho = f"{row['rho']:.3f}" if row["rho"] is not None else ""
        table.add_row(str(row["seed"]), *cells(f"{row['mean_return']:.2f}", success, margin, rho))

    def spread(value: dict | None, fmt: str, scale: float = 1.0) -> str:
        if value is None:
            return "—"
        if value["low"] is None:
            return format(scale * value["mean"], fmt)
        low, high = (format(scale * value[k], fmt) for k in ("low", "high"))
        return f"{format(scale * value['mean'], fmt)} [{low}, {high}]"

    table.add_row(
        f"mean [{level} CI]",
        *cells(
            spread(over["mean_return"], ".2f"),
            spread(over["success_rate"], ".0f", 100.0) + (" %" if over["success_rate"] else ""),
            spread(over["margin"], "+.2f"),
            spread(over["rho"], ".3f"),
        ),
        style="bold",
    )
    return table


def evaluate_command(
    mission: str | None = PolicyMissionOpt,
    policy: Path | None = typer.Option(None, "--policy", help="policy file (default: train one first)"),
    episodes: int = typer.Option(50, "--episodes", help="evaluation episodes per policy"),
    seed: int = typer.Option(0, "--seed", help="evaluation seed (its episodes are never used in training)"),
    seeds_text: str | None = typer.Option(
        None,
        "--seeds",
        help="training seeds: train a policy with each and compare them all, e.g. 0-4 (each seed's margin and the "
        "mean over seeds with its 95 % confidence interval; the evaluation episodes stay those of --seed)",
    ),
    plot_path: Path | None = typer.Option(None, "--plot", help="plot to write (default: <mission>-eval.png)"),
    json_out: bool = typer.Option(False, "--json", help="print one JSON object instead of the table"),
    robots: int | None = RobotsOpt,
    config_file: Path | None = ConfigOpt,
    behavior: Optional[list[Path]] = BehaviorOpt,
    train_episodes: int | None = TrainEpisodesOpt,
    record: Path | None = typer.Option(
        None,
        "--record",
        help="a new or empty directory to write every evaluated episode of every policy to, as Foxglove "
        "recordings (POLICY/episode-NNN.mcap, docs/foxglove.md); about 1 s and 2.5 MB per 2-minute episode",
    ),
    decentralized: bool = DecentralizedOpt,
) -> None:
    """Compare the trained policy with random, ad-hoc and each behavior alone (SPEC §5); with --seeds, the policies
    of several training seeds."""
    check_run(episodes, 1, seed, train_episodes)
    seeds = None if seeds_text is None else parse_seeds(seeds_text)
    if seeds is not None and policy is not None:
        raise SwarmError("--seeds trains a policy with each seed: leave --policy out")
    if decentralized and policy is not None:
        raise SwarmError("--decentralized trains the policy first: leave --policy out (a file says how it was learned)")
    trained, model = policy_or_model(mission, policy, config_file, robots, behavior_names(behavior))  # no work yet
    plot_path = Path(f"{model.mission.name}-eval.png") if plot_path is None else plot_path
    timeline_path, trajectory_path = sequence_plot_paths(plot_path)
    plots = [plot_path, timeline_path, trajectory_path] + ([] if seeds is None else [seeds_plot_path(plot_path)])
    for path in plots:
        check_output(path, "--plot")
    if record is not None:
        check_record_dir(record, "--record")
    if seeds is not None:
        why, several = "--seeds: training a policy with each seed first", len(seeds) > 1
        by_seed = {
            s: train_first(model, train_episodes, json_out, why, s, several, decentralized)[0].policy for s in seeds
        }
        named: list[Policy] = [replace(by_seed[s], name=seed_name(s)) for s in seeds]
        compared = named + policies_to_compare(model, named[0])[1:]  # the others once: no seed changes them
    else:
        if trained is None:
            why = "no --policy given: training one first" + (" (decentralized)" if decentralized else "")
            trained, _ = train_first(model, train_episodes, json_out, why, decentralized=decentralized)
        compared = policies_to_compare(model, trained.policy)
    start = time.perf_counter()
    recorder = None if record is None else _recorder(model, record)
    with Meter(f"evaluating {model.mission.name}", len(compared) * episodes, quiet=json_out) as meter:
        by_policy = evaluate(
            model, compared, episodes, seed, on_episode=_counter(meter, compared, episodes), record=recorder
        )
    rep = report(model, by_policy) if seeds is None else report_seeds(model, by_policy, seeds)
    try:
        plot(rep if seeds is None else seed_report(model, by_policy, seeds[0]), plot_path)
        if seeds is not None:
            plot_seeds(rep, seeds_plot_path(plot_path))
        shown = shown_episodes(model, compared[0], seed=seed)  # the trained policy (of the first seed)
        plot_timeline(model, shown, timeline_path)
        plot_trajectory(model, shown[0], trajectory_path)
    except OSError as exc:
        raise SwarmError(f"cannot write plot {plot_path}: {exc.strerror}") from None
    if json_out:
        sys.stdout.write(json.dumps(rep) + "\n")
        return
    out = Console(width=None if sys.stdout.isatty() else 120)  # a pipe or a file gets the whole table
    out.print(_table(rep, out.width))
    if seeds is not None:
        out.print(_seeds_table(rep))
    if rep.get("rho") is not None:
        out.print(f"normalised score ρ = (J_trained − J_random) / (J_adhoc − J_random) = [bold]{rep['rho']:.3f}[/bold]")
    if rep.get("margin") is not None:
        gain = rep["margin"]
        out.print(
            f"trained − best alone ({gain['over']}): [bold]{gain['difference']:+.2f}[/bold] ± {gain['se']:.2f} "
            "(standard error of the episode-by-episode difference)"
        )
    if record is not None:
        out.print(f"every episode recorded to {record}/<policy>/episode-NNN.mcap (open them in Foxglove)")
    which = "" if seeds is None else f" of seed {seeds[0]}"
    also = "" if seeds is None else f", {seeds_plot_path(plot_path)} (each training seed's margin)"
    out.print(
        f"evaluated in {time.perf_counter() - start:.1f} s; plots written to {plot_path} (returns{which}), "
        f"{timeline_path} (the trained policy's behaviors over time{which}), {trajectory_path} (the arena at three "
        f"moments){also}"
    )
