"""The run a coordinator serves, and its policy or learner: checked once, from the command line of ``swarm
coordinator`` or ``swarm up``, before any session or process."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Optional

import typer

from swarm import config, policy_file
from swarm.commands.common import (
    BehaviorOpt,
    ConfigOpt,
    DegradeOpt,
    DelayOpt,
    DropOpt,
    JitterOpt,
    PolicyMissionOpt,
    ResumeOpt,
    RobotsOpt,
    behavior_names,
    check_count,
    check_output,
    option_set,
    policy_or_model,
)
from swarm.errors import SwarmError
from swarm.launcher.run_plan import CoordinatorPlan
from swarm.policy_file import PolicyFile
from swarm.run import RunSpec

if TYPE_CHECKING:
    pass


@dataclass(frozen=True)
class RunOptions:
    """The run as a command line gives it (``swarm coordinator`` and ``swarm up`` take the same set, declared once:
    :func:`run_options`); :func:`coordinator_setup` checks it into a :class:`CoordinatorPlan`."""

    mission: str | None = None
    policy: Path | None = None
    episodes: int | None = None
    clock: str = "realtime"
    speed: float = 1.0
    learn: bool = False
    checkpoint: Path | None = None
    resume: bool = False
    drop: float = 0.0  # probability
    delay: float = 0.0  # ms
    jitter: float = 0.0  # ms
    degrade: bool = False
    decentralized: bool = False  # --learn: the robots learn, each its own table
    seed: int | None = None
    robots: int | None = None
    config_file: Path | None = None
    behaviors: list[Path] | None = None  # users' behaviors' files (--behavior), in the library when none is trained


def run_options(policy_help: str) -> Callable:
    """Give a command the run's options (``--mission --policy --episodes --clock --speed --learn --checkpoint
    --resume --drop --delay --jitter --degrade --decentralized --seed --robots --config --behavior``); it takes them
    as its parameter ``run`` (a :class:`RunOptions`). ``policy_help``: what ``--policy`` does for this command."""
    declared = [
        ("mission", Optional[str], PolicyMissionOpt),
        ("policy", Optional[Path], typer.Option(None, "--policy", help=policy_help)),
        ("episodes", Optional[int], EpisodesOpt),
        ("clock", str, ClockOpt),
        ("speed", float, SpeedOpt),
        ("learn", bool, LearnOpt),
        ("checkpoint", Optional[Path], CheckpointOpt),
        ("resume", bool, ResumeOpt),
        ("drop", float, DropOpt),
        ("delay", float, DelayOpt),
        ("jitter", float, JitterOpt),
        ("degrade", bool, DegradeOpt),
        ("decentralized", bool, RobotsLearnOpt),
        ("seed", Optional[int], typer.Option(None, "--seed", help="seed of the episodes (default 0)")),
        ("robots", Optional[int], RobotsOpt),
        ("config_file", Optional[Path], ConfigOpt),
        ("behaviors", Optional[list[Path]], BehaviorOpt),
    ]
    return option_set(declared, RunOptions, "run")


EpisodesOpt = typer.Option(None, "--episodes", help="episodes to run, then stop (default 0: until stopped)")
ClockOpt = typer.Option("realtime", "--clock", help="realtime (the 0.033 s step, scaled by --speed) or lockstep")
SpeedOpt = typer.Option(1.0, "--speed", help="real-time factor (2: twice as fast)")
LearnOpt = typer.Option(False, "--learn", help="run Algorithm 1 online in the coordinator, checkpointing each episode")
RobotsLearnOpt = typer.Option(
    False,
    "--decentralized",
    help="with --learn: the robots learn, each its own Q-table mixed with its ring neighbours', and vote for the "
    "next behavior; the coordinator holds no table (lockstep; docs/model.md)",
)
CheckpointOpt = typer.Option(
    None, "--checkpoint", help="where --learn writes the policy (default: <mission>.learned.json)"
)


def check_learning(run: RunOptions) -> None:
    """How the run learns, if it does: ``--decentralized`` only with ``--learn``, from the robots' first tables."""
    if run.decentralized:
        if not run.learn:
            raise SwarmError("--decentralized is how a --learn run learns: give --learn too")
        if run.resume or run.policy is not None:
            raise SwarmError("--decentralized learns from the robots' first tables: leave --resume and --policy out")


def coordinator_setup(run: RunOptions) -> CoordinatorPlan:
    """The plan a coordinator starts with, from the command line's run (all checks before any session)."""
    from dataclasses import replace

    check_learning(run)
    plan = resume_setup(run) if run.resume else run_setup(run)
    spec = replace(
        plan.spec,
        drop=run.drop,
        delay=run.delay / 1e3,
        jitter=run.jitter / 1e3,
        degrade=run.degrade,
        decentralized=run.decentralized,
    )
    return replace(plan, spec=spec)


def run_setup(run: RunOptions) -> CoordinatorPlan:
    """A run that starts from its first episode: a policy to run, or a learner (new, or from ``--policy``)."""
    from swarm.engine import EVAL_STREAM, TRAIN_STREAM

    mission, policy, learn, checkpoint = run.mission, run.policy, run.learn, run.checkpoint
    check_count(run.episodes or 0, "--episodes", 0)
    check_count(run.seed or 0, "--seed", 0)
    episodes, seed = run.episodes or 0, run.seed or 0
    if policy is None and not learn:
        raise SwarmError("give --policy FILE to run, or --learn to learn online")
    if policy is None and mission is None:
        raise SwarmError("--learn without --policy needs --mission")
    loaded, model = policy_or_model(mission, policy, run.config_file, run.robots, behavior_names(run.behaviors))
    central_only(loaded, policy)
    spec = RunSpec(model.table, seed, TRAIN_STREAM if learn else EVAL_STREAM, episodes, run.clock, run.speed)
    if not learn:
        assert policy is not None  # a run that does not learn has a policy (checked above)
        return CoordinatorPlan(spec, policy)
    path = checkpoint_path(checkpoint, model.mission.name)
    check_output(path, "--checkpoint")
    if path.exists() and (policy is None or path.resolve() != Path(policy).resolve()):
        # Learning from scratch over an earlier run's checkpoint would lose it.
        raise SwarmError(
            f"--checkpoint {path} exists: pass it as --policy to go on learning from it, "
            "--resume to continue its run, or choose another --checkpoint"
        )
    return CoordinatorPlan(spec, None if policy is None else Path(policy), path)


def central_only(loaded: PolicyFile | None, path: Path | None) -> None:
    """Refuse a policy of the robots' own tables (``--decentralized``) for a swarm: its coordinator would hold every
    table, which is the one thing decentralized learning must not do (over Zenoh it is not built yet)."""
    from swarm.policies import VotedPolicy

    if loaded is not None and isinstance(loaded.policy, VotedPolicy):
        raise SwarmError(
            f"policy file {path} holds the robots' own tables (trained --decentralized): a swarm over Zenoh does "
            f"not run them yet; compare it with swarm eval --policy {path}"
        )


def checkpoint_path(checkpoint: Path | None, mission: str) -> Path:
    return Path(f"{mission}.learned.json") if checkpoint is None else checkpoint


def resume_setup(run: RunOptions) -> CoordinatorPlan:
    """``--learn --resume``: the checkpoint's run, from the episode after the last one it holds.

    The learner's whole state is the Q-table and the parameter store, and each episode's
    generators come from the run's seed and the episode's index, so the resumed run goes
    on exactly as the interrupted one would have.
    """
    from swarm.engine import TRAIN_STREAM

    mission, checkpoint, episodes, seed = run.mission, run.checkpoint, run.episodes, run.seed
    check_count(episodes or 0, "--episodes", 0)
    check_count(seed or 0, "--seed", 0)
    if not run.learn:
        raise SwarmError("--resume continues a --learn run: give --learn too")
    if run.policy is not None or run.robots is not None or run.config_file is not None or run.behaviors:
        raise SwarmError(
            "--resume takes the policy, robots, configuration and behaviors from --checkpoint; do not give them"
        )
    if checkpoint is None and mission is None:
        raise SwarmError("--resume needs --checkpoint FILE (or --mission, for <mission>.learned.json)")
    path = checkpoint_path(checkpoint, config.use_mission(str(mission)) if checkpoint is None else "")
    if not path.exists():
        raise SwarmError(f"--resume: no checkpoint at {path}")
    try:
        loaded, model = policy_file.load(path, mission)
    except SwarmError as exc:
        raise SwarmError(f"cannot resume: {exc} (the file is left as it is)") from None
    central_only(loaded, path)
    if seed is not None and seed != loaded.seed:
        raise SwarmError(f"--resume: {path} is a run of seed {loaded.seed}, not --seed {seed}")
    if episodes is not None and episodes != loaded.schedule:
        raise SwarmError(f"--resume: {path} is a run of {loaded.schedule} episodes, not --episodes {episodes}")
    if loaded.episodes >= loaded.schedule:
        raise SwarmError(f"--resume: {path} already holds all {loaded.schedule} episodes of its run")
    spec = RunSpec(model.table, loaded.seed, TRAIN_STREAM, loaded.schedule, run.clock, run.speed, first=loaded.episodes)
    return CoordinatorPlan(spec, checkpoint=path, resume=True)
