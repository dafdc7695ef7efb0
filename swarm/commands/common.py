"""What the commands share: their common options, the checks every command makes before any work, training
with a progress bar, and the Zenoh option set (declared once: :func:`zenoh_options`)."""

from __future__ import annotations

import functools
import inspect
import tempfile
import time
from collections import deque
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, Optional

import typer
from rich.console import Console, RenderableType
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.text import Text

from swarm import config, policy_file
from swarm.engine import EpisodeResult
from swarm.errors import SwarmError
from swarm.model import Model
from swarm.policy_file import PolicyFile
from swarm.training import train as train_policy
from swarm.training import train_decentralized
from swarm.wire import MAX_COUNT

err = Console(stderr=True)


def _imported(ref: str | None) -> str | None:
    """``--mission``: a mission's file is made known and imported here, once, within its bound
    (:func:`swarm.missions.import_mission`)."""
    if ref is None or not str(ref).endswith(".py"):
        return ref
    from swarm.launcher.user_code import import_mission

    import_mission(str(ref))
    return ref


MissionOpt = typer.Option(
    ..., "--mission", "-m", callback=_imported, help="convoy, box, search, or a mission's .py file (docs/missions.md)"
)
PolicyMissionOpt = typer.Option(
    None,
    "--mission",
    "-m",
    callback=_imported,
    help="convoy, box, search, or a mission's .py file (default: the --policy's)",
)


def _own_mission(value: Optional[Path]) -> Optional[Path]:
    """``--mission FILE`` of a process that joins a swarm: its own copy of the run's mission file, made known and
    imported here (used when the run names it and the contents match: :func:`swarm.user_files.check_own_copy`)."""
    if value is not None:
        _imported(str(value))
    return value


OwnMissionOpt = typer.Option(
    None,
    "--mission",
    callback=_own_mission,
    help="a swarm that runs a mission from a file: this machine's copy of that .py file (matched by its hash)",
)


def _behaviors_imported(refs: Optional[list[Path]]) -> Optional[list[Path]]:
    """``--behavior``: each behavior's file made known and imported here, once, within its bound
    (:func:`swarm.launcher.user_code.import_behavior`)."""
    from swarm.launcher.user_code import import_behavior

    for ref in refs or ():
        import_behavior(str(ref))
    return refs


BehaviorOpt = typer.Option(
    None,
    "--behavior",
    callback=_behaviors_imported,
    metavar="<path>",
    help="a behavior of your own in the mission's library: its .py file (docs/behaviors.md); give it again for another",
)
OwnBehaviorOpt = typer.Option(
    None,
    "--behavior",
    callback=_behaviors_imported,
    metavar="<path>",
    help="a swarm whose library runs a behavior from a file: this machine's copy of that .py file (matched by its "
    "hash); give it again for another",
)


def behavior_names(refs: Optional[list[Path]]) -> tuple[str, ...]:
    """The names of the behaviors ``--behavior`` gave (their files made known by the option already)."""
    from swarm.behaviors import use_behaviors

    return use_behaviors(refs or ())


RobotsOpt = typer.Option(None, "--robots", "-n", help="team size (default: the mission file's, 5)")


SeedOpt = typer.Option(0, "--seed", help="training seed")


MAX_SEEDS = 100  # training seeds one command trains: each is a whole training


def parse_seeds(text: str) -> list[int]:
    """``--seeds``: training seeds as a range ``0-4``, a list ``0,2,7`` or both (``0-2,9``), each once, in order."""
    seeds: list[int] = []
    for part in text.split(","):
        first, dash, last = part.strip().partition("-")
        if not first.isdecimal() or (dash and not last.isdecimal()):
            raise SwarmError(f"--seeds {text!r}: give training seeds as a range or a list, e.g. 0-4 or 0,2,7")
        low, high = int(first), int(last) if dash else int(first)
        if high < low:
            raise SwarmError(f"--seeds {text!r}: the range {part.strip()} runs backwards")
        if high > MAX_COUNT or high - low >= MAX_SEEDS:
            raise SwarmError(f"--seeds {text!r}: at most {MAX_SEEDS} seeds, each at most {MAX_COUNT}")
        seeds += [s for s in range(low, high + 1) if s not in seeds]
    if len(seeds) > MAX_SEEDS:
        raise SwarmError(f"--seeds {text!r}: at most {MAX_SEEDS} seeds, each at most {MAX_COUNT}")
    return seeds


TrainEpisodesOpt = typer.Option(None, "--train-episodes", help="episodes when training first")


ConfigOpt = typer.Option(
    None, "--config", help="TOML file overriding any constant of the mission, robot or library files"
)


def model_of(mission: str, config_file: Path | None, robots: int | None, behaviors: tuple[str, ...] = ()) -> Model:
    """The model of ``mission``'s configuration, ``behaviors`` (users' files, by name) in its library."""
    return Model.from_config(config.load(mission, config_file, robots, behaviors))


def policy_or_model(
    mission: str | None,
    policy: Path | None,
    config_file: Path | None,
    robots: int | None,
    behaviors: tuple[str, ...] = (),
) -> tuple[PolicyFile | None, Model]:
    """The policy file and its model, or (without ``--policy``) the model of the mission's configuration with
    ``behaviors`` in its library; a policy's library must hold them (it was trained with its library)."""
    if policy is None:
        if mission is None:
            raise SwarmError("give --mission (or --policy)")
        return None, model_of(mission, config_file, robots, behaviors)
    if config_file is not None:
        raise SwarmError("--config comes from the policy file; leave it out with --policy")
    loaded, model = policy_file.load(policy, mission)
    if robots is not None and robots != model.n:
        raise SwarmError(f"--robots {robots}: policy file {policy} is for {model.n} robots (leave --robots out)")
    for name in behaviors:
        if name not in model.library.names:
            raise SwarmError(
                f"--behavior {name}: policy file {policy} was trained without it (its library: "
                f"{', '.join(model.library.names)}); train one with it"
            )
    return loaded, model


def check_count(value: int, name: str, least: int) -> None:
    if value < least:
        raise SwarmError(f"{name} must be at least {least}, got {value}")
    if value > MAX_COUNT:
        raise SwarmError(f"{name} must be at most {MAX_COUNT} (a 64-bit integer), got {value}")


def check_run(episodes: int, least: int, seed: int, train_episodes: int | None) -> None:
    """The counts every command that runs episodes takes."""
    check_count(episodes, "--episodes", least)
    check_count(seed, "--seed", 0)
    if train_episodes is not None:
        check_count(train_episodes, "--train-episodes", 1)


def check_output(path: Path, what: str) -> None:
    """Fail before any work when ``path`` cannot be written."""
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise SwarmError(f"{what} {path} is a directory")
    if parent.exists() and not parent.is_dir():
        raise SwarmError(f"{what} {path}: {parent} is not a directory")
    if not parent.exists():
        raise SwarmError(f"{what} {path}: directory {parent} does not exist")
    if parent.is_dir():
        try:  # find out now, not after minutes of training
            tempfile.TemporaryFile(dir=parent).close()
        except OSError as exc:
            raise SwarmError(f"{what} {path}: cannot write in {parent} ({exc.strerror})") from None


def check_record_dir(path: Path, what: str) -> None:
    """Fail before any work unless ``path`` is a directory to fill: new (its parent there) or empty, so that no
    recording is written over."""
    if path.exists():
        if not path.is_dir():
            raise SwarmError(f"{what} {path} is not a directory")
        if any(path.iterdir()):
            raise SwarmError(f"{what} {path} is not empty: recordings are never written over")
        check_output(path / "probe", what)  # writable (the probe is never made)
    else:
        check_output(path, what)  # its parent is there and writable


METER_WIDE = 110  # columns a progress line needs with its note beside the bar


class NoteBelow(Progress):
    """A progress bar with each task's note on the line below it (a narrow terminal)."""

    def get_renderables(self) -> Iterable[RenderableType]:
        yield self.make_tasks_table(self.tasks)
        for task in self.tasks:
            yield Text(str(task.fields.get("note", "")), no_wrap=True, overflow="ellipsis")


class Interrupts:
    """Ctrl-C (SIGINT) for the commands, counted (:func:`swarm.cli.main` installs :meth:`handler` and says so when
    one came). Inside a :class:`Meter` the first is held until the step under way ends (:meth:`check`): raised
    inside the compiled laws, a KeyboardInterrupt came out as numba's ``SystemError: … returned a result with an
    exception set``, with a traceback. A second one is raised at once."""

    def __init__(self) -> None:
        self.count = 0
        self.held = 0  # meters running: a Ctrl-C waits for their step's end

    def handler(self, signum: int, frame: object) -> None:
        self.count += 1
        if not self.held or self.count > 1:
            raise KeyboardInterrupt

    def check(self) -> None:
        """Raise the KeyboardInterrupt a Ctrl-C held back, if one came."""
        if self.count:
            raise KeyboardInterrupt


interrupts = Interrupts()


class Meter:
    """Progress on stderr over ``total`` steps: a bar on a terminal; anywhere else (a pipe, a file, CI's log) a
    line at each stage instead, where a bar would be cut to the width rich guesses. Ctrl-C ends it at a step's end
    (:class:`Interrupts`)."""

    def __init__(self, title: str, total: int, quiet: bool):
        self.title, self.total, self.quiet, self.done = title, total, quiet, 0
        self.bar: Progress | None = None
        if not quiet and err.is_terminal:
            bar = (TextColumn(f"[bold]{title}"), BarColumn(), MofNCompleteColumn())
            times = (TimeElapsedColumn(), TimeRemainingColumn())
            if err.width < METER_WIDE:  # the note on a line of its own, not everything cut to "0:0…"
                self.bar = NoteBelow(*bar, *times, console=err, transient=False)
            else:
                self.bar = Progress(*bar, TextColumn("{task.fields[note]}"), *times, console=err, transient=False)
            self.task = self.bar.add_task(title, total=total, note="")

    def __enter__(self) -> Meter:
        interrupts.held += 1
        if self.bar is not None:
            self.bar.start()
        return self

    def __exit__(self, *exc: object) -> None:
        interrupts.held -= 1
        if self.bar is not None:
            self.bar.stop()

    def step(self, note: str, stage: bool) -> None:
        """One step done; ``note`` says how it goes; ``stage``: a step worth a line where there is no bar (the last
        always is). A Ctrl-C held back is raised here."""
        self.done += 1
        if self.bar is not None:
            self.bar.update(self.task, advance=1, note=note)
        elif not self.quiet and (stage or self.done == self.total):
            err.print(f"{self.title}: {self.done}/{self.total}  {note}", markup=False, highlight=False, soft_wrap=True)
        interrupts.check()


LONG_TRAINING = 30.0  # s: a training estimated to take longer says how to shorten it


def train_with_progress(
    model: Model,
    episodes: int,
    seed: int,
    quiet: bool,
    results: list[EpisodeResult] | None = None,
    fewer: str = "--episodes",
    several: bool = False,
    decentralized: bool = False,
) -> PolicyFile:
    """Train with a progress meter on stderr (episodes/s, mean return of the last 50, ε, time left; piped: a line
    per tenth); ``results``, if given, receives every training episode's result in episode order. If a tenth in the
    estimate of what is left is over :data:`LONG_TRAINING`, it names the option ``fewer`` that trains fewer.
    ``several``: one of several training seeds, so the meter names its seed. ``decentralized``: the robots learn,
    each its own table (:func:`swarm.training.train_decentralized`)."""
    recent: deque[float] = deque(maxlen=50)
    start = time.perf_counter()
    tenth = max(1, episodes // 10)
    title = f"training {model.mission.name}" + (f" (seed {seed})" if several else "")
    title += " decentralized" if decentralized else ""
    with Meter(title, episodes, quiet) as meter:

        def tick(result, epsilon: float) -> None:
            recent.append(result.ret)
            rate = (meter.done + 1) / max(time.perf_counter() - start, 1e-9)
            note = f"{rate:6.1f} ep/s  mean return {sum(recent) / len(recent):8.2f}  ε {epsilon:.3f}"
            meter.step(note, (meter.done + 1) % tenth == 0)
            left = (episodes - meter.done) / rate
            if meter.done == tenth and left > LONG_TRAINING and not quiet:
                err.print(
                    f"training takes about {left:.0f} s more ({episodes} episodes); {fewer} N trains fewer",
                    soft_wrap=True,
                )

        learn = train_decentralized if decentralized else train_policy
        try:
            policy, done = learn(model, episodes=episodes, seed=seed, on_episode=tick)
        except KeyboardInterrupt:
            err.print(f"training stopped after {meter.done} of {episodes} episodes", soft_wrap=True)
            raise
    if results is not None:
        results.extend(done)
    if not quiet:
        which = f" (seed {seed})" if several else ""
        err.print(f"trained {episodes} episodes{which} in {time.perf_counter() - start:.1f} s")
    return PolicyFile(model.mission.name, model.table, policy, seed, episodes)


def train_first(
    model: Model,
    episodes: int | None,
    quiet: bool,
    why: str,
    seed: int = 0,
    several: bool = False,
    decentralized: bool = False,
) -> tuple[PolicyFile, bool]:
    """Train with ``seed`` before running, saying so (unless quiet) — or, when the mission ships the policy that
    training would make (:func:`swarm.policy_file.shipped`: seed 0, central), that one, saying so. Returns the policy
    and whether it was shipped. ``several``, ``decentralized``: as :func:`train_with_progress`'s."""
    ready = policy_file.shipped(model, episodes) if seed == 0 and not decentralized else None
    if ready is not None:
        if not quiet:
            name = model.mission.name
            err.print(
                f"shipped policy for {name}, {model.n} robots, seed 0: `swarm train --mission {name}` makes it again",
                soft_wrap=True,
            )
        return ready, True
    if not quiet:
        err.print(why)
    count = model.learning.episodes if episodes is None else episodes
    trained = train_with_progress(
        model, count, seed, quiet=quiet, fewer="--train-episodes", several=several, decentralized=decentralized
    )
    return trained, False


def keep_trained(trained: PolicyFile, model: Model, where: Path = Path(".")) -> Path | None:
    """Save a policy trained for a run where the user will find it: ``<mission>.policy.json`` in ``where``, or
    the first of ``<mission>.policy.2.json``, ``.3``, … that is free (never over a file). None: not writable."""
    name = model.mission.name
    path = where / f"{name}.policy.json"
    k = 2
    while path.exists():
        path, k = where / f"{name}.policy.{k}.json", k + 1
    try:
        policy_file.save(path, trained, model)
    except OSError:
        return None
    return path


ConnectOpt = typer.Option(
    [], "--connect", "-e", help="zenoh endpoint to connect to, e.g. tcp/10.0.0.2:7447 (repeatable)"
)


ListenOpt = typer.Option([], "--listen", "-l", help="zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)")


ScoutOpt = typer.Option(
    False, "--multicast-scouting/--no-multicast-scouting", help="find peers by multicast (off: explicit endpoints)"
)


ZenohConfigOpt = typer.Option(None, "--zenoh-config", help="zenoh JSON5 config file (TLS, access control, ...)")


NamespaceOpt = typer.Option(
    "swarm", "--namespace", help="key prefix of this swarm; swarms in different namespaces never meet"
)


LeaseOpt = typer.Option(2.0, "--lease", help="seconds of silence before a peer counts as gone (zenoh's link lease)")


WaitOpt = typer.Option(60.0, "--wait", help="seconds to wait for the coordinator to answer")


def checked_zenoh(
    mode: str,
    connect: list[str],
    listen: list[str],
    scouting: bool,
    zenoh_config: Path | None,
    namespace: str,
    lease: float | None = None,
):
    from swarm.net.session import ZenohOptions

    options = ZenohOptions(mode, tuple(connect), tuple(listen), scouting, zenoh_config, namespace, lease)
    options.config()  # a bad mode, namespace or config file is a one-line error now, not in a child
    return options


def option_set(declared: list[tuple[str, Any, Any]], build: Callable[..., Any], param: str) -> Callable:
    """Give a command the options ``declared`` (name, annotation, ``typer.Option``), declared here once for every
    command that takes them; the command takes ``build(*values)`` as its parameter ``param``."""
    names = [name for name, _, _ in declared]
    added = [
        inspect.Parameter(n, inspect.Parameter.POSITIONAL_OR_KEYWORD, default=d, annotation=t) for n, t, d in declared
    ]

    def decorate(command: Callable) -> Callable:
        own = inspect.signature(command, eval_str=True)

        @functools.wraps(command)
        def with_options(**kwargs):
            built = build(*(kwargs.pop(name) for name in names))
            return command(**kwargs, **{param: built})

        # typer reads the signature: the command's own options, then the set's
        signature = own.replace(parameters=[p for p in own.parameters.values() if p.name != param] + added)
        with_options.__signature__ = signature  # type: ignore[attr-defined]
        with_options.__annotations__ = {p.name: p.annotation for p in signature.parameters.values()}
        return with_options

    return decorate


def zenoh_options(mode: str = "peer", mode_help: str = "zenoh mode: peer, client or router") -> Callable:
    """Give a command the Zenoh option set (``--mode --connect --listen --[no-]multicast-scouting --zenoh-config
    --namespace --lease``, after zenoh-python's examples), declared here once; the command takes them checked, as
    its parameter ``zenoh`` (a :class:`swarm.net.session.ZenohOptions`)."""
    declared = [
        ("mode", str, typer.Option(mode, "--mode", help=mode_help)),
        ("connect", list[str], ConnectOpt),
        ("listen", list[str], ListenOpt),
        ("scouting", bool, ScoutOpt),
        ("zenoh_config", Optional[Path], ZenohConfigOpt),
        ("namespace", str, NamespaceOpt),
        ("lease", float, LeaseOpt),
    ]
    return option_set(declared, checked_zenoh, "zenoh")


ResumeOpt = typer.Option(False, "--resume", help="with --learn: go on from --checkpoint, at the episode after its last")


DropOpt = typer.Option(0.0, "--drop", help="real time: probability each message to or from a robot is lost")


DelayOpt = typer.Option(0.0, "--delay", help="real time: ms each message to or from a robot takes")


JitterOpt = typer.Option(0.0, "--jitter", help="real time: ms of uniform jitter on --delay")


DegradeOpt = typer.Option(
    False,
    "--degrade",
    help="a lost robot: carry on with the others, the graphs rebuilt for them (default: pause until it is back)",
)
