"""The ``swarm`` command: train and evaluate in the batched engine, run the emulator's processes, start a whole
swarm (``up``), watch one (``status``), bridge it to MAVLink.

Bad input never shows a traceback: it prints ``swarm: error: <what>`` on one
line and exits with code 2, and no file is written. A run that ends before doing
what it was asked (``up``: a process failed, a stop from elsewhere) exits with
code 1, also with one line.
"""

from __future__ import annotations

import functools
import inspect
import json
import shutil
import sys
import tempfile
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from swarm import config, policy_file
from swarm.errors import RunFailed, SwarmError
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
TrainEpisodesOpt = typer.Option(None, "--train-episodes", help="episodes when training first")
ConfigOpt = typer.Option(
    None, "--config", help="TOML file overriding any constant of the mission, robot or library files"
)


def _model(mission: str, config_file: Optional[Path], robots: Optional[int]) -> Model:
    return Model.from_config(config.load(mission, config_file, robots))


def _policy_or_model(
    mission: Optional[str], policy: Optional[Path], config_file: Optional[Path], robots: Optional[int]
) -> tuple[Optional[PolicyFile], Model]:
    """The policy file and its model, or (without ``--policy``) the model of the mission's configuration."""
    if policy is None:
        if mission is None:
            raise SwarmError("give --mission (or --policy)")
        return None, _model(mission, config_file, robots)
    if config_file is not None or robots is not None:
        raise SwarmError("--config and --robots come from the policy file; leave them out with --policy")
    return policy_file.load(policy, mission)


MAX_COUNT = 2**63 - 1  # counts and seeds travel as 64-bit integers (msgpack, JSON readers, numpy)


def _check_count(value: int, name: str, least: int) -> None:
    if value < least:
        raise SwarmError(f"{name} must be at least {least}, got {value}")
    if value > MAX_COUNT:
        raise SwarmError(f"{name} must be at most {MAX_COUNT} (a 64-bit integer), got {value}")


def _check_run(episodes: int, least: int, seed: int, train_episodes: Optional[int]) -> None:
    """The counts every command that runs episodes takes."""
    _check_count(episodes, "--episodes", least)
    _check_count(seed, "--seed", 0)
    if train_episodes is not None:
        _check_count(train_episodes, "--train-episodes", 1)


def _check_output(path: Path, what: str) -> None:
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


def _train_first(model: Model, episodes: Optional[int], quiet: bool, why: str) -> PolicyFile:
    """Train before running, saying so (unless quiet)."""
    if not quiet:
        err.print(why)
    return _train(model, model.learning.episodes if episodes is None else episodes, 0, quiet=quiet)


@app.command()
def train(
    mission: str = MissionOpt,
    robots: Optional[int] = RobotsOpt,
    episodes: Optional[int] = typer.Option(
        None, "--episodes", help="training episodes (default: the mission file's, 1000)"
    ),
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
            name,
            f"{row['mean_return']:.2f}",
            f"{row['std_return']:.2f}",
            success,
            ttg,
            str(row["collisions"]),
            style=style,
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
    train_episodes: Optional[int] = TrainEpisodesOpt,
) -> None:
    """Compare the trained policy with random, ad-hoc and each behavior alone (SPEC §5)."""
    _check_run(episodes, 1, seed, train_episodes)
    plot_path = Path(f"{mission}-eval.png") if plot_path is None else plot_path
    _check_output(plot_path, "--plot")
    trained, model = _policy_or_model(mission, policy, config_file, robots)
    if trained is None:
        trained = _train_first(model, train_episodes, json_out, "no --policy given: training one first")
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


# --- the emulator's processes ------------------------------------------------------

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


def _zenoh(
    mode: str,
    connect: list[str],
    listen: list[str],
    scouting: bool,
    zenoh_config: Optional[Path],
    namespace: str,
    lease: float | None = None,
):
    from swarm.net.session import ZenohOptions

    options = ZenohOptions(mode, tuple(connect), tuple(listen), scouting, zenoh_config, namespace, lease)
    options.config()  # a bad mode, namespace or config file is a one-line error now, not in a child
    return options


ZENOH_OPTIONS = ("mode", "connect", "listen", "scouting", "zenoh_config", "namespace", "lease")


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
    added = [
        inspect.Parameter(n, inspect.Parameter.POSITIONAL_OR_KEYWORD, default=d, annotation=t) for n, t, d in declared
    ]

    def decorate(command: Callable) -> Callable:
        own = inspect.signature(command, eval_str=True)

        @functools.wraps(command)
        def with_zenoh(**kwargs):
            zenoh = _zenoh(*(kwargs.pop(name) for name in ZENOH_OPTIONS))
            return command(**kwargs, zenoh=zenoh)

        # typer reads the signature: the command's own options, then the Zenoh ones
        signature = own.replace(parameters=[p for p in own.parameters.values() if p.name != "zenoh"] + added)
        with_zenoh.__signature__ = signature  # type: ignore[attr-defined]
        with_zenoh.__annotations__ = {p.name: p.annotation for p in signature.parameters.values()}
        return with_zenoh

    return decorate


@app.command("world")
@zenoh_options()
def world_command(
    wait: float = WaitOpt,
    zenoh: Any = None,  # the Zenoh options (see zenoh_options)
) -> None:
    """The world process: integrates the robots' commands, moves the target or box, senses."""
    from swarm.launcher.mains import serve_world

    serve_world(zenoh, wait)


@app.command("agent")
@zenoh_options()
def agent_command(
    robot: Optional[int] = typer.Option(None, "--id", help="the robot this process is"),
    ids: Optional[str] = typer.Option(None, "--ids", help="several robots in one process: 0-9 or 1,4,6-8"),
    wait: float = WaitOpt,
    zenoh: Any = None,  # the Zenoh options (see zenoh_options)
) -> None:
    """A robot process: its neighbours' states in, its wheel command out."""
    from swarm.launcher.mains import parse_ids, serve_agents

    if (robot is None) == (ids is None):
        raise SwarmError("give --id I or --ids RANGE")
    if robot is not None:
        _check_count(robot, "--id", 0)
    serve_agents(
        zenoh,
        [robot] if robot is not None else parse_ids(str(ids)),  # one of the two is given (checked above)
        wait,
    )


bridge_app = typer.Typer(
    no_args_is_help=True, help="MAVLink 2 bridges: ground stations and real vehicles (docs/mavlink.md)."
)
app.add_typer(bridge_app, name="bridge")
MAVLINK_SCHEMES = ("udpout", "udpin", "udp", "tcp", "tcpin")


def _check_mavlink_url(url: str, option: str) -> None:
    """A pymavlink endpoint ``scheme:HOST:PORT`` (one-line error otherwise)."""
    scheme, _, rest = url.partition(":")
    host, _, port = rest.rpartition(":")
    if scheme not in MAVLINK_SCHEMES or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise SwarmError(
            f"{option} {url!r}: expected {'|'.join(MAVLINK_SCHEMES)}:HOST:PORT, e.g. udpout:127.0.0.1:14550"
        )


@bridge_app.command("gcs")
@zenoh_options()
def bridge_gcs_command(
    mavlink: str = typer.Option(
        "udpout:127.0.0.1:14550", "--mavlink", help="where ground stations listen (pymavlink endpoint)"
    ),
    sysid_base: int = typer.Option(1, "--sysid-base", help="MAVLink system id of robot 0 (robot i is this + i)"),
    origin: str = typer.Option("0,0,0", "--origin", help="LAT,LON,ALT of the arena's (0, 0), for GLOBAL_POSITION_INT"),
    rate: float = typer.Option(
        5.0, "--rate", help="telemetry messages per second, each (until a ground station sets it)"
    ),
    signing: Optional[Path] = typer.Option(
        None,
        "--signing-key",
        help="MAVLink 2 signing: a file with the passphrase (as MAVProxy's 'signing setup' takes it) or 64 hex "
        "digits; unsigned commands are then refused",
    ),
    wait: float = WaitOpt,
    zenoh: Any = None,  # the Zenoh options (see zenoh_options)
) -> None:
    """Every robot of a running swarm as its own MAVLink vehicle for ground stations; their commands as overrides."""
    from swarm.mavlink import Origin

    _check_mavlink_url(mavlink, "--mavlink")
    where = Origin.parse(origin)
    if not 1 <= sysid_base <= 255:
        raise SwarmError(f"--sysid-base must be a MAVLink system id, 1..255, got {sysid_base}")
    if not 0.0 < rate <= 50.0:
        raise SwarmError(f"--rate must be above 0 and at most 50 per second, got {rate:g}")
    key = _signing_key(signing) if signing is not None else None
    from swarm.launcher.mains import serve_gcs_bridge

    serve_gcs_bridge(zenoh, wait, mavlink, sysid_base, where, rate, key)


@bridge_app.command("vehicles")
@zenoh_options()
def bridge_vehicles_command(
    vehicle: list[str] = typer.Option(
        ...,
        "--vehicle",
        help="ROBOT=ENDPOINT: a real vehicle in place of that robot, e.g. 0=udpin:0.0.0.0:14540 (again for more)",
    ),
    autopilot: str = typer.Option("ardupilot", "--autopilot", help="ardupilot (Rover, GUIDED) or px4 (OFFBOARD)"),
    signing: Optional[Path] = typer.Option(None, "--signing-key", help="MAVLink 2 signing key file, as for bridge gcs"),
    wait: float = WaitOpt,
    zenoh: Any = None,  # the Zenoh options (see zenoh_options)
) -> None:
    """Real vehicles in place of robots: their positions are the robots', the robots' commands their setpoints."""
    from swarm.bridge.vehicles import AUTOPILOTS

    if autopilot not in AUTOPILOTS:
        raise SwarmError(f"--autopilot {autopilot!r}: choose from {', '.join(AUTOPILOTS)}")
    endpoints: dict[int, str] = {}
    for entry in vehicle:
        robot, sep, url = entry.partition("=")
        if not sep or not robot.isdigit():
            raise SwarmError(f"--vehicle {entry!r}: expected ROBOT=ENDPOINT, e.g. 0=udpin:0.0.0.0:14540")
        _check_mavlink_url(url, "--vehicle")
        if int(robot) in endpoints:
            raise SwarmError(f"--vehicle: robot {robot} is given twice")
        endpoints[int(robot)] = url
    key = _signing_key(signing) if signing is not None else None
    from swarm.launcher.mains import serve_vehicle_bridge

    serve_vehicle_bridge(zenoh, wait, endpoints, autopilot, key)


def _signing_key(path: Path) -> bytes:
    from swarm.bridge.link import signing_key

    try:
        return signing_key(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise SwarmError(f"--signing-key {path}: {exc}") from None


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


ResumeOpt = typer.Option(False, "--resume", help="with --learn: go on from --checkpoint, at the episode after its last")
DropOpt = typer.Option(0.0, "--drop", help="real time: probability each message to or from a robot is lost")
DelayOpt = typer.Option(0.0, "--delay", help="real time: ms each message to or from a robot takes")
JitterOpt = typer.Option(0.0, "--jitter", help="real time: ms of uniform jitter on --delay")
DegradeOpt = typer.Option(
    False,
    "--degrade",
    help="a lost robot: carry on with the others, the graphs rebuilt for them (default: pause until it is back)",
)


@app.command("coordinator")
@zenoh_options()
def coordinator_command(
    mission: Optional[str] = typer.Option(None, "--mission", "-m", help="convoy or box (default: the policy file's)"),
    policy: Optional[Path] = typer.Option(None, "--policy", help="policy file to run (or to start learning from)"),
    learn: bool = typer.Option(False, "--learn", help="run Algorithm 1 online, checkpointing after each episode"),
    checkpoint: Optional[Path] = typer.Option(
        None, "--checkpoint", help="where --learn writes the policy (default: <mission>.learned.json)"
    ),
    resume: bool = ResumeOpt,
    drop: float = DropOpt,
    delay: float = DelayOpt,
    jitter: float = JitterOpt,
    degrade: bool = DegradeOpt,
    episodes: Optional[int] = typer.Option(None, "--episodes", help="episodes to run (default 0: until stopped)"),
    clock: str = typer.Option("realtime", "--clock", help="lockstep or realtime"),
    speed: float = typer.Option(1.0, "--speed", help="real-time factor (2: twice as fast)"),
    seed: Optional[int] = typer.Option(None, "--seed", help="seed of the episodes (default 0)"),
    robots: Optional[int] = RobotsOpt,
    config_file: Optional[Path] = ConfigOpt,
    zenoh: Any = None,  # the Zenoh options (see zenoh_options)
    summary: Optional[Path] = typer.Option(
        None,
        "--summary",
        help="write the run's outcome here as JSON when the coordinator leaves (how swarm up learns it)",
    ),
) -> None:
    """The coordinator process: sums the energy, switches behaviors, learns; serves the run's description."""
    from swarm.launcher.mains import serve_coordinator

    if summary is not None:
        _check_output(summary, "--summary")
    spec, run_policy, learning = _coordinator_setup(
        mission,
        policy,
        learn,
        checkpoint,
        resume,
        episodes,
        clock,
        speed,
        seed,
        robots,
        config_file,
        (drop, delay, jitter),
        degrade,
    )
    serve_coordinator(zenoh, spec, run_policy, learning, summary)


def _coordinator_setup(
    mission,
    policy,
    learn,
    checkpoint,
    resume,
    episodes,
    clock,
    speed,
    seed,
    robots,
    config_file,
    links=(0.0, 0.0, 0.0),
    degrade=False,
):
    """The run, and the policy or learner, a coordinator starts with (all checks before any session).

    ``links``: ``--drop`` (probability), ``--delay`` and ``--jitter`` (ms) of the robots' links; ``degrade``:
    ``--degrade``.
    """
    from dataclasses import replace

    spec, policy, learning = _run_setup(
        mission, policy, learn, checkpoint, resume, episodes, clock, speed, seed, robots, config_file
    )
    drop, delay, jitter = links
    return replace(spec, drop=drop, delay=delay / 1e3, jitter=jitter / 1e3, degrade=degrade), policy, learning


def _run_setup(mission, policy, learn, checkpoint, resume, episodes, clock, speed, seed, robots, config_file):
    from swarm.engine import EVAL_STREAM, TRAIN_STREAM, learner_generator
    from swarm.nodes.coordinator import Learning
    from swarm.policies import Learner
    from swarm.run import RunSpec

    _check_count(episodes or 0, "--episodes", 0)
    _check_count(seed or 0, "--seed", 0)
    if resume:
        return _resume_setup(mission, policy, learn, checkpoint, episodes, clock, speed, seed, robots, config_file)
    episodes, seed = episodes or 0, seed or 0
    if policy is None and not learn:
        raise SwarmError("give --policy FILE to run, or --learn to learn online")
    if policy is None and mission is None:
        raise SwarmError("--learn without --policy needs --mission")
    loaded, model = _policy_or_model(mission, policy, config_file, robots)
    spec = RunSpec(model.table, seed, TRAIN_STREAM if learn else EVAL_STREAM, episodes, clock, speed)
    if not learn:
        return spec, loaded.policy, None
    path = _checkpoint_path(checkpoint, model.mission.name)
    _check_output(path, "--checkpoint")
    if path.exists() and (policy is None or path.resolve() != Path(policy).resolve()):
        # Learning from scratch over an earlier run's checkpoint would lose it.
        raise SwarmError(
            f"--checkpoint {path} exists: pass it as --policy to go on learning from it, "
            "--resume to continue its run, or choose another --checkpoint"
        )

    learner = Learner(model.library, model.mission, model.learning, learner_generator(seed))
    if loaded is not None:  # continue from what the file learned
        _restore(learner, loaded)
    schedule = episodes or model.learning.episodes
    return spec, None, Learning(learner, schedule, Checkpointer(path, model, seed, schedule))


def _checkpoint_path(checkpoint: Optional[Path], mission: str) -> Path:
    return Path(f"{mission}.learned.json") if checkpoint is None else checkpoint


def _restore(learner, loaded: PolicyFile) -> None:
    """A learner's state (its Q-table and parameter store) as a policy file holds it."""
    learner.q[:] = loaded.policy.q
    learner.store.theta[:], learner.store.phi[:] = loaded.policy.store.theta, loaded.policy.store.phi


def _resume_setup(mission, policy, learn, checkpoint, episodes, clock, speed, seed, robots, config_file):
    """``--learn --resume``: the checkpoint's run, from the episode after the last one it holds.

    The learner's whole state is the Q-table and the parameter store, and each episode's
    generators come from the run's seed and the episode's index, so the resumed run goes
    on exactly as the interrupted one would have.
    """
    from swarm.engine import TRAIN_STREAM
    from swarm.nodes.coordinator import Learning
    from swarm.policies import Learner
    from swarm.run import RunSpec

    if not learn:
        raise SwarmError("--resume continues a --learn run: give --learn too")
    if policy is not None or robots is not None or config_file is not None:
        raise SwarmError("--resume takes the policy, robots and configuration from --checkpoint; do not give them")
    if checkpoint is None and mission is None:
        raise SwarmError("--resume needs --checkpoint FILE (or --mission, for <mission>.learned.json)")
    path = _checkpoint_path(checkpoint, mission)
    if not path.exists():
        raise SwarmError(f"--resume: no checkpoint at {path}")
    try:
        loaded, model = policy_file.load(path, mission)
    except SwarmError as exc:
        raise SwarmError(f"cannot resume: {exc} (the file is left as it is)") from None
    if seed is not None and seed != loaded.seed:
        raise SwarmError(f"--resume: {path} is a run of seed {loaded.seed}, not --seed {seed}")
    if episodes is not None and episodes != loaded.schedule:
        raise SwarmError(f"--resume: {path} is a run of {loaded.schedule} episodes, not --episodes {episodes}")
    if loaded.episodes >= loaded.schedule:
        raise SwarmError(f"--resume: {path} already holds all {loaded.schedule} episodes of its run")
    import numpy as np

    spec = RunSpec(model.table, loaded.seed, TRAIN_STREAM, loaded.schedule, clock, speed, first=loaded.episodes)
    learner = Learner(model.library, model.mission, model.learning, np.random.default_rng(0))  # state restored next
    _restore(learner, loaded)
    return spec, None, Learning(learner, loaded.schedule, Checkpointer(path, model, loaded.seed, loaded.schedule))


@app.command("up")
def up_command(
    mission: str = MissionOpt,
    robots: Optional[int] = RobotsOpt,
    policy: Optional[Path] = typer.Option(
        None, "--policy", help="policy file to run (default: train one first, in the engine)"
    ),
    episodes: Optional[int] = typer.Option(
        None, "--episodes", help="episodes to run, then stop (default 0: until Ctrl-C)"
    ),
    clock: str = typer.Option("realtime", "--clock", help="realtime (the 0.033 s step, scaled by --speed) or lockstep"),
    speed: float = typer.Option(1.0, "--speed", help="real-time factor (2: twice as fast)"),
    learn: bool = typer.Option(
        False, "--learn", help="run Algorithm 1 online in the coordinator, checkpointing each episode"
    ),
    checkpoint: Optional[Path] = typer.Option(
        None, "--checkpoint", help="where --learn writes the policy (default: <mission>.learned.json)"
    ),
    resume: bool = ResumeOpt,
    drop: float = DropOpt,
    delay: float = DelayOpt,
    jitter: float = JitterOpt,
    degrade: bool = DegradeOpt,
    seed: Optional[int] = typer.Option(None, "--seed", help="seed of the episodes (default 0)"),
    json_out: bool = typer.Option(False, "--json", help="end with one JSON line summarising the run"),
    listen: list[str] = typer.Option([], "--listen", "-l", help="router endpoint (default: a free port on loopback)"),
    remote_agents: Optional[str] = typer.Option(
        None, "--remote-agents", help="robots started elsewhere (swarm agent --id I --connect ...): 3,4"
    ),
    per_process: int = typer.Option(
        1, "--robots-per-process", help="robots hosted by each agent process (each still its own participant)"
    ),
    record: Optional[Path] = typer.Option(
        None, "--record", help="write every tick's environment message (poses, target or box) as JSON lines"
    ),
    namespace: str = NamespaceOpt,
    zenoh_config: Optional[Path] = typer.Option(
        None,
        "--zenoh-config",
        help="zenoh config file of the router (and of the other processes, without --member-config)",
    ),
    member_config: Optional[Path] = typer.Option(
        None,
        "--member-config",
        help="zenoh config file of the swarm's processes (credentials); they then connect as clients, through the "
        "router's access control",
    ),
    lease: float = LeaseOpt,
    config_file: Optional[Path] = ConfigOpt,
    train_episodes: Optional[int] = TrainEpisodesOpt,
) -> None:
    """Start a whole swarm: coordinator, world and a process per robot over Zenoh, with a live view."""
    from swarm.launcher.mains import parse_ids
    from swarm.launcher.up import UpPlan, keep_logs, make_logs, open_router, run_swarm
    from swarm.launcher.view import Reporter
    from swarm.run import check_clock, check_links

    # Every option is checked here, before any training, router or process.
    _check_run(episodes or 0, 0, seed or 0, train_episodes)
    _check_count(per_process, "--robots-per-process", 1)
    check_clock(clock, speed)
    check_links(drop, delay / 1e3, jitter / 1e3, clock)
    if record is not None:
        _check_output(record, "--record")
    _zenoh("router", [], listen, False, zenoh_config, namespace, lease)
    if member_config is not None:
        _zenoh("client", [], [], False, member_config, namespace, lease)
    remote = set(parse_ids(remote_agents)) if remote_agents else set()
    coordinator_args = [
        "--clock",
        clock,
        "--speed",
        str(speed),
        "--drop",
        str(drop),
        "--delay",
        str(delay),
        "--jitter",
        str(jitter),
        *(["--degrade"] if degrade else []),
    ]
    links = (drop, delay, jitter)
    loaded = None
    if resume:  # the checkpoint holds the run: its configuration, seed and episodes
        spec, _, _ = _coordinator_setup(
            mission, policy, learn, checkpoint, True, episodes, clock, speed, seed, robots, config_file, links
        )
        model, asked = spec.model(), spec.episodes
        coordinator_args += [
            "--mission",
            mission,
            "--learn",
            "--resume",
            "--checkpoint",
            str(_checkpoint_path(checkpoint, mission)),
        ]
    else:
        episodes, seed, asked = episodes or 0, seed or 0, episodes or 0
        coordinator_args += ["--episodes", str(episodes), "--seed", str(seed)]
        loaded, model = _policy_or_model(mission, policy, config_file, robots)
        if policy is not None or learn:  # everything the coordinator will check (a policy trained first: below)
            _coordinator_setup(
                mission,
                policy,
                learn,
                checkpoint,
                False,
                episodes,
                clock,
                speed,
                seed,
                None if policy else robots,
                None if policy else config_file,
                links,
            )
        if learn:
            coordinator_args += ["--learn", "--checkpoint", str(_checkpoint_path(checkpoint, mission))]
    if any(i >= model.n for i in remote):
        raise SwarmError(f"--remote-agents {remote_agents}: this swarm has robots 0..{model.n - 1}")
    if remote and not listen:
        raise SwarmError("--remote-agents needs --listen ENDPOINT (e.g. tcp/0.0.0.0:7447) for them to reach")
    if learn:
        with policy_file.learner_lock(_checkpoint_path(checkpoint, mission)):
            pass  # no other learner writes it now (the coordinator holds it for the run)
    router, endpoints = open_router(listen, zenoh_config, namespace, lease)  # a bad or taken endpoint fails here
    with router:
        trained = None
        if not resume and loaded is None and not learn:
            trained = _train_first(
                model, train_episodes, json_out, "no --policy given: training one first, in the engine"
            )
        workdir = make_logs()
        if trained is not None:
            policy = workdir / "policy.json"
            policy_file.save(policy, trained, model)
        if not resume:
            if policy is not None:
                coordinator_args += ["--policy", str(policy)]
            else:
                coordinator_args += ["--mission", mission]
                if robots is not None:
                    coordinator_args += ["--robots", str(robots)]
                if config_file is not None:
                    coordinator_args += ["--config", str(config_file)]
        reporter = Reporter(model, live=sys.stdout.isatty() and not json_out, quiet=json_out)
        plan = UpPlan(
            model.n,
            coordinator_args,
            endpoints,
            namespace,
            remote,
            zenoh_config,
            record,
            workdir,
            per_process,
            watch_env=reporter.live is not None,
            lease=lease,
            member_config=member_config,
            episodes=asked,
        )
        if remote:
            where = endpoints[0].replace("0.0.0.0", "<this host>")
            reporter.say(
                f"waiting for robot(s) {sorted(remote)}: start each with "
                f"swarm agent --id I --connect {where} --namespace {namespace}"
            )
        outcome = run_swarm(plan, router, reporter.tick)
        reporter.close()
    reporter.summary(outcome)
    if json_out:
        sys.stdout.write(json.dumps(reporter.summary_json(outcome)) + "\n")
    if outcome.failed:
        keep_logs(workdir, outcome.failed)
        raise RunFailed(f"{outcome.failed} (logs kept in {workdir})")
    shutil.rmtree(workdir, ignore_errors=True)


@app.command("status")
@zenoh_options("client", "zenoh mode: client (default here), peer or router")
def status_command(
    zenoh: Any = None,  # the Zenoh options (see zenoh_options)
    wait: float = typer.Option(10.0, "--wait", help="seconds to wait for the swarm to answer"),
    once: bool = typer.Option(False, "--once", help="print the swarm as it is now and exit"),
    json_out: bool = typer.Option(False, "--json", help="with --once: one JSON object"),
) -> None:
    """Attach the live view to a running swarm, from any machine that can reach it."""
    from swarm.launcher.status import attach

    if not zenoh.connect and not zenoh.multicast_scouting:
        raise SwarmError("give --connect ENDPOINT (the swarm's router, e.g. tcp/10.0.0.2:7447) or --multicast-scouting")
    attach(zenoh, wait, once, json_out)


def _say(message: str) -> None:
    err.print(message, markup=False, highlight=False, soft_wrap=True)


def main() -> None:
    """Entry point: run the app, turning every user error into one line and exit code 2."""
    try:
        app(standalone_mode=False)
    except SwarmError as exc:
        _say(f"swarm: error: {exc}")
        sys.exit(exc.exit_code)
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
    except Exception as exc:
        if type(exc).__name__ != "ZError":  # zenoh's own errors (a bad endpoint, a refused config) are user errors
            raise
        _say(f"swarm: error: zenoh: {str(exc).splitlines()[0]}")
        sys.exit(2)


if __name__ == "__main__":
    main()
