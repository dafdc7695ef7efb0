"""The coordinator's plan: the run it serves, and where its policy or learner comes from — checked once by the command
line (:mod:`swarm.commands.plan`), then handed to the coordinator as a file, which its process reads here without
the command line's libraries (``swarm coordinator --run FILE``, or ``swarm up``'s child)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from swarm import config, policy_file
from swarm.errors import SwarmError
from swarm.launcher.user_code import use_file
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
        own = config.users_files(self.spec.table)
        policy_file.write_atomic(
            path,
            json.dumps(
                {
                    "run": self.spec.encode().hex(),
                    "files": [[kind, str(path)] for kind, path in own],  # the launcher's own, given it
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
            for kind, ref in raw["files"]:  # local files the launcher was given, as if on this command line
                use_file(kind, ref)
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


def restore(learner, loaded: PolicyFile) -> None:
    """A learner's state (its Q-table and parameter store) as a policy file holds it."""
    learner.q[:] = loaded.policy.q
    learner.store.theta[:], learner.store.phi[:] = loaded.policy.store.theta, loaded.policy.store.phi
