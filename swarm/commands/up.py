"""``swarm up``: a whole swarm — router, coordinator, world, the robots' processes — with a live view."""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any, Optional

import typer

from swarm import config, policy_file
from swarm.commands.common import (
    LeaseOpt,
    NamespaceOpt,
    TrainEpisodesOpt,
    behavior_names,
    check_count,
    check_output,
    check_run,
    checked_zenoh,
    err,
    keep_trained,
    policy_or_model,
    train_first,
)
from swarm.commands.plan import check_learning, coordinator_setup, run_options
from swarm.errors import RunFailed, SwarmError


@run_options("policy file to run (default: train one first, in the engine)")
def up_command(
    json_out: bool = typer.Option(False, "--json", help="end with one JSON line summarising the run"),
    listen: list[str] = typer.Option([], "--listen", "-l", help="router endpoint (default: a free port on loopback)"),
    remote_agents: str | None = typer.Option(
        None, "--remote-agents", help="robots started elsewhere (swarm agent --id I --connect ...): 3,4"
    ),
    per_process: Optional[int] = typer.Option(
        None,
        "--robots-per-process",
        help="robots hosted by each agent process, each still its own participant (default: one each up to "
        "emulator.robot_processes robots, then emulator.shared_processes processes shared evenly)",
    ),
    record: Path | None = typer.Option(
        None,
        "--record",
        help="record the run: FILE.mcap for Foxglove (docs/foxglove.md), any other name every tick's environment "
        "message as JSON lines",
    ),
    foxglove: str | None = typer.Option(
        None, "--foxglove", help="serve the running swarm to the Foxglove app on [HOST:]PORT (the app's default: 8765)"
    ),
    namespace: str = NamespaceOpt,
    zenoh_config: Path | None = typer.Option(
        None,
        "--zenoh-config",
        help="zenoh config file of the router (and of the other processes, without --member-config)",
    ),
    member_config: Path | None = typer.Option(
        None,
        "--member-config",
        help="zenoh config file of the swarm's processes (credentials); they then connect as clients, through the "
        "router's access control. {role} in its name: each role its own (coordinator, world, robot)",
    ),
    lease: float = LeaseOpt,
    train_episodes: int | None = TrainEpisodesOpt,
    run: Any = None,  # the run's options (see run_options)
) -> None:
    """Start a whole swarm: coordinator, world and the robots' processes over Zenoh, with a live view."""
    from swarm.launcher.mains import parse_ids
    from swarm.launcher.up import (
        ROLES,
        UpPlan,
        keep_logs,
        open_router,
        reachable,
        robots_per_process,
        role_config,
        run_logs,
        run_swarm,
    )
    from swarm.launcher.view import Reporter
    from swarm.run import check_clock, check_links

    # Every option is checked here, before any training, router or process.
    check_run(run.episodes or 0, 0, run.seed or 0, train_episodes)
    if per_process is not None:
        check_count(per_process, "--robots-per-process", 1)
    check_clock(run.clock, run.speed)
    check_links(run.drop, run.delay / 1e3, run.jitter / 1e3, run.clock)
    if record is not None:
        check_output(record, "--record")
        if record.suffix == ".mcap" and record.exists():
            raise SwarmError(f"--record {record} exists: a recording is never written over")
    address = _foxglove_address(foxglove) if foxglove is not None else None
    checked_zenoh("router", [], listen, False, zenoh_config, namespace, lease)
    if member_config is not None:
        for role in ROLES:  # each its own config when the name holds {role}
            checked_zenoh("client", [], [], False, role_config(member_config, role), namespace, lease)
    remote = set(parse_ids(remote_agents)) if remote_agents else set()
    # What the coordinator will serve, checked once, here; without a policy, once one is trained (below).
    check_learning(run)
    train_one = not run.resume and run.policy is None and not run.learn
    if train_one:
        _, model = policy_or_model(run.mission, None, run.config_file, run.robots, behavior_names(run.behaviors))
        asked = run.episodes or 0
    else:
        served = coordinator_setup(run)
        model, asked = served.spec.model(), served.spec.episodes
    if any(i >= model.n for i in remote):
        raise SwarmError(f"--remote-agents {remote_agents}: this swarm has robots 0..{model.n - 1}")
    if remote and not listen:
        raise SwarmError("--remote-agents needs --listen ENDPOINT (e.g. tcp/0.0.0.0:7447) for them to reach")
    if not train_one and served.checkpoint is not None:
        with policy_file.learner_lock(served.checkpoint):
            pass  # no other learner writes it now (the coordinator holds it for the run)
    router, endpoints = open_router(listen, zenoh_config, namespace, lease)  # a bad or taken endpoint fails here
    with run_logs() as workdir:
        with router:
            if train_one:
                trained, ready = train_first(
                    model, train_episodes, json_out, "no --policy given: training one first, in the engine"
                )
                policy_file.save(workdir / "policy.json", trained, model)
                kept = None if ready else keep_trained(trained, model)  # (a shipped one is kept where it ships)
                if kept is None and not ready:
                    err.print("could not save the trained policy here (not writable): it serves this run only")
                elif kept is not None:
                    err.print(f"trained policy saved to {kept}; next time: swarm up --policy {kept}", soft_wrap=True)
                trained_run = replace(
                    run, policy=workdir / "policy.json", robots=None, config_file=None, behaviors=None
                )
                served = coordinator_setup(trained_run)
            served.write(workdir / "run.json")  # handed to the coordinator as it is: no options rebuilt
            reporter = Reporter(model, live=sys.stdout.isatty() and not json_out, quiet=json_out)
            plan = UpPlan(
                model.n,
                workdir / "run.json",
                endpoints,
                namespace,
                remote,
                zenoh_config,
                record if record is None or record.suffix != ".mcap" else None,  # JSON lines; MCAP: the sink's
                workdir,
                per_process or robots_per_process(model.n, model.table["emulator"]),
                mesh=int(model.table["emulator"]["mesh_robots"]),
                interpreted=int(model.table["emulator"]["interpreted_laws"]),
                watch_env=reporter.live is not None,
                lease=lease,
                member_config=member_config,
                episodes=asked,
                own_files=tuple(config.users_files(model.table)),
            )
            # Where the swarm is: a port of its own on loopback unless --listen said, so a watcher needs the line.
            attach = f"swarm status --connect {reachable(endpoints[0])} --namespace {namespace}"
            reporter.say(f"swarm '{namespace}' listening on {', '.join(endpoints)}; watch it with: {attach}")
            if remote:
                where = endpoints[0].replace("0.0.0.0", "<this host>")
                copy = "".join(f" --{kind} <its copy of {path.name}>" for kind, path in plan.own_files)
                reporter.say(
                    f"waiting for robot(s) {sorted(remote)}: start each with "
                    f"swarm agent --id I --connect {where} --namespace {namespace}{copy}"
                )
            sink = _foxglove_sink(model, address, record)
            if sink is not None and sink.port is not None:
                reporter.say(f"Foxglove: open a connection to ws://{address[0] if address else ''}:{sink.port}")
            try:
                outcome = run_swarm(plan, router, reporter.tick, sink)
            finally:
                if sink is not None:
                    sink.close()
            reporter.close()
        reporter.summary(outcome)
        if json_out:
            sys.stdout.write(json.dumps(reporter.summary_json(outcome)) + "\n")
        if outcome.failed:
            keep_logs(workdir, outcome.failed)
            raise RunFailed(f"{outcome.failed} (logs kept in {workdir})")
    if outcome.interrupted is not None:  # the shell's convention: 128 + the signal (Ctrl-C: 130)
        raise typer.Exit(128 + outcome.interrupted)  # (past the logs' block: an interrupted run is no failed one)


def _foxglove_address(text: str) -> tuple[str, int]:
    from swarm.launcher.foxglove import parse_address

    try:
        return parse_address(text)
    except ValueError as exc:
        raise SwarmError(f"--foxglove: {exc}") from None


def _foxglove_sink(model: Any, address: tuple[str, int] | None, record: Path | None) -> Any:
    """The Foxglove sink a run asks for (a live server, an MCAP recording, both), or None."""
    mcap = record if record is not None and record.suffix == ".mcap" else None
    if address is None and mcap is None:
        return None
    from swarm.launcher.foxglove import FoxgloveSink

    try:
        return FoxgloveSink(model, address, mcap)
    except Exception as exc:  # foxglove's own errors: a taken port, an unwritable file
        where = f"{address[0]}:{address[1]}" if mcap is None and address is not None else str(mcap)
        raise SwarmError(f"Foxglove on {where}: {str(exc).splitlines()[0]}") from None


def replay_command(
    recording: Path = typer.Argument(..., help="a recording: swarm up --record FILE.mcap"),
    speed: float = typer.Option(1.0, "--speed", help="times the run's own pace (2: twice as fast)"),
    foxglove: str | None = typer.Option(
        None, "--foxglove", help="serve it to the Foxglove app too, on [HOST:]PORT (the app's default: 8765)"
    ),
) -> None:
    """Play a recording back in the live view (and to Foxglove), at the run's own pace times --speed."""
    from swarm.launcher.replay import replay
    from swarm.launcher.view import Reporter

    if not 0.0 < speed <= 1000.0:
        raise SwarmError(f"--speed must be above 0 and at most 1000, got {speed:g}")
    if not recording.is_file():
        raise SwarmError(f"recording {recording}: no such file")
    address = _foxglove_address(foxglove) if foxglove is not None else None
    reporters: list[Reporter] = []

    def view(model: Any) -> Any:
        reporters.append(Reporter(model, live=sys.stdout.isatty()))
        return reporters[-1].tick

    def served(port: int) -> None:
        reporters[-1].say(f"Foxglove: open a connection to ws://{address[0] if address else ''}:{port}")

    try:
        ticks = replay(recording, speed, address, view, served)
    finally:
        for reporter in reporters:
            reporter.close()
    if reporters:
        reporters[-1].say(f"replayed {ticks} ticks of {recording}")
