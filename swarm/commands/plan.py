"""The run a coordinator serves, and its policy or learner: checked once, from the command line of ``swarm
coordinator`` or ``swarm up``, before any session or process."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Optional

import numpy as np
import typer

from swarm import config, policy_file
from swarm.commands.common import (
    ConfigOpt,
    DegradeOpt,
    DelayOpt,
    DropOpt,
    JitterOpt,
    PolicyMissionOpt,
    ResumeOpt,
    RobotsOpt,
    check_count,
    check_output,
    option_set,
    policy_or_model,
)
from swarm.errors import SwarmError
from swarm.model import Model
from swarm.policy_file import PolicyFile
from swarm.run import RunSpec

if TYPE_CHECKING:
    from swarm.nodes.coordinator import Learning
    from swarm.policies import Policy


@dataclass(frozen=True)
class Checkpointer:
    """Writes a learner's policy to ``path`` after each episode (the run's seed and schedule with it)."""

    path: Path
    model: Model
    seed: int
    schedule: int

    def __call__(self, learner, episodes: int) -> None:
        policy = PolicyFile(
            self.model.mission.name, self.model.table, learner.trained(), self.seed, episodes, self.schedule
        )
        policy_file.save(self.path, policy, self.model)


@dataclass(frozen=True)
class CoordinatorPlan:
    """What a coordinator serves, checked: the run, and where its policy (``policy``) or learner (``checkpoint``,
    which it writes after each episode; ``resume``: and reads first) comes from. ``swarm up`` checks it once and
    hands it to its coordinator as a file (``swarm coordinator --run FILE``): the options are not rebuilt."""

    spec: RunSpec
    policy: Path | None = None  # the policy file to run, or to start learning from
    checkpoint: Path | None = None  # --learn: where the learner checkpoints
    resume: bool = False  # --learn --resume: the learner is the checkpoint's, from its next episode

    def start(self) -> tuple[Policy | None, Learning | None]:
        """The policy to run, or the learner (with its schedule and checkpoints)."""
        from swarm.engine import learner_generator
        from swarm.nodes.coordinator import Learning
        from swarm.policies import Learner, RobotsLearner

        model = self.spec.model()
        if self.checkpoint is None:
            assert self.policy is not None, "a plan runs a policy or learns"
            return policy_file.load(self.policy)[0].policy, None
        if self.resume:
            loaded, _ = policy_file.load(self.checkpoint)
            learner = Learner(model.library, model.mission, model.learning, np.random.default_rng(0))  # restored next
            restore(learner, loaded)
            return None, Learning(
                learner, loaded.schedule, Checkpointer(self.checkpoint, model, loaded.seed, loaded.schedule)
            )
        schedule = self.spec.episodes or model.learning.episodes
        if self.spec.decentralized:  # the robots learn, each its own table: the coordinator holds none
            robots = RobotsLearner(model.library, model.mission, model.learning, learner_generator(self.spec.seed))
            return None, Learning(robots, schedule, Checkpointer(self.checkpoint, model, self.spec.seed, schedule))
        learner = Learner(model.library, model.mission, model.learning, learner_generator(self.spec.seed))
        if self.policy is not None:  # continue from what the file learned
            restore(learner, policy_file.load(self.policy)[0])
        return None, Learning(learner, schedule, Checkpointer(self.checkpoint, model, self.spec.seed, schedule))

    def write(self, path: Path) -> None:
        """The plan as a file for ``swarm coordinator --run``."""
        mission = config.mission_file(self.spec.table["mission"]["kind"])
        policy_file.write_atomic(
            path,
            json.dumps(
                {
                    "run": self.spec.encode().hex(),
                    "mission_file": None if mission is None else str(mission),  # the launcher's own, given it
                    "policy": None if self.policy is None else str(self.policy.resolve()),
                    "checkpoint": None if self.checkpoint is None else str(self.checkpoint.resolve()),
                    "resume": self.resume,
                }
            )
            + "\n",
        )

    @classmethod
    def read(cls, path: Path) -> CoordinatorPlan:
        """The plan in a file :meth:`write` wrote; raises :class:`SwarmError` naming what is wrong."""
        try:
            raw = json.loads(path.read_text())
            if raw.get("mission_file"):  # a local file the launcher was given, as if on this command line
                config.use_mission(raw["mission_file"])
            spec = RunSpec.decode(bytes.fromhex(raw["run"]))
            policy, checkpoint, resume = raw["policy"], raw["checkpoint"], raw["resume"]
        except OSError as exc:
            raise SwarmError(f"--run {path}: {exc.strerror}") from None
        except (ValueError, KeyError, TypeError) as exc:
            raise SwarmError(f"--run {path}: not a run plan ({exc})") from None
        if (policy is None and checkpoint is None) or not isinstance(resume, bool):
            raise SwarmError(f"--run {path}: names neither a policy nor a checkpoint")
        return cls(
            spec, None if policy is None else Path(policy), None if checkpoint is None else Path(checkpoint), resume
        )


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


def run_options(policy_help: str) -> Callable:
    """Give a command the run's options (``--mission --policy --episodes --clock --speed --learn --checkpoint
    --resume --drop --delay --jitter --degrade --decentralized --seed --robots --config``); it takes them as its
    parameter ``run`` (a :class:`RunOptions`). ``policy_help``: what ``--policy`` does for this command."""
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
    loaded, model = policy_or_model(mission, policy, run.config_file, run.robots)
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


def restore(learner, loaded: PolicyFile) -> None:
    """A learner's state (its Q-table and parameter store) as a policy file holds it."""
    learner.q[:] = loaded.policy.q
    learner.store.theta[:], learner.store.phi[:] = loaded.policy.store.theta, loaded.policy.store.phi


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
    if run.policy is not None or run.robots is not None or run.config_file is not None:
        raise SwarmError("--resume takes the policy, robots and configuration from --checkpoint; do not give them")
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
