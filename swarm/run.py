"""A run of the emulator as every process must know it: the configuration, the episodes, the clock.

The coordinator holds it and answers it to whoever asks (the world, the robots,
a watcher), so a robot started by hand on another machine needs only its id and
where to connect. Pure: a dataclass and its payload, both ways.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np

from swarm import config, user_files, wire
from swarm.engine import EVAL_STREAM, episode_generators, episode_seed
from swarm.errors import SwarmError
from swarm.model import Model

CLOCKS = ("lockstep", "realtime")
MAX_SPEED = 100.0  # real-time factor: past it a tick lasts under 0.33 ms, less than a message takes to arrive
IMPAIR_STREAM = 7  # seed stream of the impaired links' generators (apart from the episodes')


def check_clock(clock: str, speed: float) -> None:
    """Refuse an unknown clock, and a real-time factor that is not a finite number in (0, MAX_SPEED]."""
    if clock not in CLOCKS:
        raise SwarmError(f"unknown clock '{clock}' (choose from: {', '.join(CLOCKS)})")
    if not (math.isfinite(speed) and 0.0 < speed <= MAX_SPEED):
        raise SwarmError(f"--speed must be above 0 and at most {MAX_SPEED:g} (a real-time factor), got {speed:g}")


def check_links(drop: float, delay: float, jitter: float, clock: str) -> None:
    """Refuse impaired links that make no sense: ``drop`` a probability, ``delay`` and ``jitter`` (s) bounded,
    and real time only (lockstep would only wait them out)."""
    if not 0.0 <= drop < 1.0:
        raise SwarmError(f"--drop must be a probability in [0, 1), got {drop:g}")
    if not (0.0 <= delay <= 10.0 and 0.0 <= jitter <= 10.0):
        raise SwarmError(
            f"--delay and --jitter must be between 0 and 10000 ms, got {delay * 1e3:g} and {jitter * 1e3:g}"
        )
    if (drop > 0.0 or delay > 0.0 or jitter > 0.0) and clock != "realtime":
        raise SwarmError("--drop, --delay and --jitter impair real-time links: use --clock realtime")


def _check_behavior_copies(table: config.Table, files: list[str], hashes: list[str]) -> None:
    """The run's behaviors from users' files, as its description names them: each one this process's own copy, the
    same contents (:func:`swarm.user_files.check_own_copy`), and none of the library's behaviors from a file here
    left unnamed (its copy would go unchecked)."""
    if len(files) != len(hashes) or any(not f.endswith(".py") for f in files):
        raise SwarmError("the coordinator's run description names its behaviors' files badly")
    named = {f.removesuffix(".py"): (f, h) for f, h in zip(files, hashes, strict=True)}
    for name, (file, digest) in named.items():
        if name not in table["library"]["behaviors"]:
            raise SwarmError(f"the coordinator's run names behavior file {file}, which its library does not run")
        user_files.check_own_copy("behavior", name, file, digest)
    unnamed = [b for b in config.behavior_files(table) if b not in named]
    if unnamed:
        raise SwarmError(f"the coordinator's run does not say behavior {unnamed[0]!r} comes from a file: refused")


@dataclass(frozen=True)
class RunSpec:
    """What the processes of one swarm share: the model's configuration and the episodes to run.

    Episode ``e`` of a run is episode ``e`` of seed stream ``stream`` of ``seed``
    (:func:`swarm.engine.episode_seed`), the same the engine would run. The run starts
    at episode ``first`` (a resumed run: the episodes before it are done) and ends
    before episode ``episodes`` (0: runs until stopped). ``speed`` scales real time
    (2 = twice as fast).
    """

    table: config.Table
    seed: int = 0
    stream: int = EVAL_STREAM
    episodes: int = 0
    clock: str = "realtime"
    speed: float = 1.0
    first: int = 0
    drop: float = 0.0  # real time: the probability each message to or from a robot is lost
    delay: float = 0.0  # s each of them takes (plus or minus ``jitter``)
    jitter: float = 0.0
    degrade: bool = False  # a lost robot: carry on with the others (graphs rebuilt for them), not pause
    decentralized: bool = False  # the robots learn, each its own table; the coordinator asks and counts their votes

    def __post_init__(self) -> None:
        check_clock(self.clock, self.speed)
        check_links(self.drop, self.delay, self.jitter, self.clock)
        if self.decentralized and self.clock != "lockstep":
            raise SwarmError("--decentralized learns in lockstep only (for now): use --clock lockstep")
        if self.episodes and not 0 <= self.first < self.episodes:
            raise SwarmError(f"the run's first episode {self.first} is not before its last ({self.episodes})")

    @property
    def impaired(self) -> bool:
        """Whether the robots' links drop or delay messages."""
        return self.drop > 0.0 or self.delay > 0.0 or self.jitter > 0.0

    def link_rng(self, receiver: int) -> np.random.Generator:
        """The generator of ``receiver``'s impaired link (a robot's id; the world and the coordinator: ids past
        the robots), apart from the episodes' streams."""
        return np.random.Generator(np.random.PCG64([self.seed, IMPAIR_STREAM, receiver]))

    def model(self) -> Model:
        return Model.from_config(self.table)

    def window(self, model: Model) -> int:
        """How many ticks (and epochs) past its own a receiver takes a message about: past it no honest sender can
        be (lockstep: ``emulator.lockstep_window``; real time: ``emulator.future_window`` seconds of ticks), so a
        farther one is dropped and counted, and nothing is kept of it (issue 28)."""
        emulator = model.table["emulator"]
        if self.clock == "lockstep":
            return int(emulator["lockstep_window"])
        return math.ceil(emulator["future_window"] * self.speed / model.dt)

    def generators(self, episode: int):
        """Episode ``episode``'s world and policy generators."""
        return episode_generators(episode_seed(self.seed, self.stream, episode))

    def encode(self) -> bytes:
        kind = self.table["mission"]["kind"]
        path = config.mission_file(kind)
        behaviors = config.behavior_files(self.table)
        return wire.encode(
            "run",
            tick=0,
            config=json.dumps(self.table),
            mission_file="" if path is None else path.name,
            mission_hash="" if path is None else user_files.digest("mission", kind),
            behavior_files=[p.name for p in behaviors.values()],
            behavior_hashes=[user_files.digest("behavior", b) for b in behaviors],
            seed=self.seed,
            stream=self.stream,
            episodes=self.episodes,
            first=self.first,
            clock=self.clock,
            speed=self.speed,
            drop=self.drop,
            delay=self.delay,
            jitter=self.jitter,
            degrade=self.degrade,
            decentralized=self.decentralized,
        )

    @classmethod
    def decode(cls, payload: bytes) -> RunSpec:
        """The run in a coordinator's answer; raises :class:`SwarmError` if it does not hold together."""
        try:
            msg = wire.decode("run", payload, wire.Context(robots=0))
            table = json.loads(msg["config"])
        except (wire.Rejected, json.JSONDecodeError) as exc:
            raise SwarmError(f"the coordinator's run description is bad ({exc})") from None
        if not isinstance(table, dict) or not isinstance(table.get("mission"), dict):
            raise SwarmError("the coordinator's run description has no mission")
        name = table["mission"].get("kind")
        if msg["mission_file"]:
            user_files.check_own_copy("mission", str(name), msg["mission_file"], msg["mission_hash"])
        if name not in config.known_missions():
            raise SwarmError(f"the coordinator's run names an unknown mission {name!r}")
        table = config.validate(config.merge(config.defaults(name), table, "the coordinator's run"))
        _check_behavior_copies(table, msg["behavior_files"], msg["behavior_hashes"])
        return cls(
            table,
            msg["seed"],
            msg["stream"],
            msg["episodes"],
            msg["clock"],
            msg["speed"],
            msg["first"],
            msg["drop"],
            msg["delay"],
            msg["jitter"],
            msg["degrade"],
            msg["decentralized"],
        )
