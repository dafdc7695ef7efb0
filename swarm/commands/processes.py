r"""The emulator's process commands, each one process of a swarm: ``world``, ``agent``, ``coordinator``, the
MAVLink ``bridge``\ s, and ``status`` (the live view from outside)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import typer

from swarm.commands.common import OwnBehaviorOpt, OwnMissionOpt, WaitOpt, check_count, check_output, zenoh_options
from swarm.commands.plan import RunOptions, coordinator_setup, run_options
from swarm.errors import SwarmError
from swarm.launcher.run_plan import CoordinatorPlan
from swarm.wire import number


@zenoh_options()
def world_command(
    wait: float = WaitOpt,
    mission: Optional[Path] = OwnMissionOpt,
    behavior: Optional[list[Path]] = OwnBehaviorOpt,
    zenoh: Any = None,  # the Zenoh options (see zenoh_options)
) -> None:
    """The world process: integrates the robots' commands, moves the target or box, senses."""
    from swarm.launcher.mains import serve_world
    from swarm.net.process import leave

    serve_world(zenoh, wait)
    leave()


@zenoh_options()
def agent_command(
    robot: int | None = typer.Option(None, "--id", help="the robot this process is"),
    ids: str | None = typer.Option(None, "--ids", help="several robots in one process: 0-9 or 1,4,6-8"),
    wait: float = WaitOpt,
    mission: Optional[Path] = OwnMissionOpt,
    behavior: Optional[list[Path]] = OwnBehaviorOpt,
    zenoh: Any = None,  # the Zenoh options (see zenoh_options)
) -> None:
    """A robot process: its neighbours' states in, its wheel command out."""
    from swarm.launcher.mains import parse_ids, serve_agents
    from swarm.net.process import leave

    if (robot is None) == (ids is None):
        raise SwarmError("give --id I or --ids RANGE")
    if robot is not None:
        check_count(robot, "--id", 0)
    serve_agents(
        zenoh,
        [robot] if robot is not None else parse_ids(str(ids)),  # one of the two is given (checked above)
        wait,
    )
    leave()


bridge_app = typer.Typer(
    no_args_is_help=True, help="MAVLink 2 bridges: ground stations and real vehicles (docs/mavlink.md)."
)


MAVLINK_SCHEMES = ("udpout", "udpin", "udp", "tcp", "tcpin")


def _check_mavlink_url(url: str, option: str) -> None:
    """A pymavlink endpoint ``scheme:HOST:PORT`` (one-line error otherwise)."""
    scheme, _, rest = url.partition(":")
    host, _, port = rest.rpartition(":")
    if scheme not in MAVLINK_SCHEMES or not host or not 0 < (number(port) or 0) < 65536:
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
    signing: Path | None = typer.Option(
        None,
        "--signing-key",
        help="MAVLink 2 signing: a file with the passphrase (as MAVProxy's 'signing setup' takes it) or 64 hex "
        "digits; unsigned commands are then refused",
    ),
    wait: float = WaitOpt,
    mission: Optional[Path] = OwnMissionOpt,
    behavior: Optional[list[Path]] = OwnBehaviorOpt,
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
    signing: Path | None = typer.Option(None, "--signing-key", help="MAVLink 2 signing key file, as for bridge gcs"),
    wait: float = WaitOpt,
    mission: Optional[Path] = OwnMissionOpt,
    behavior: Optional[list[Path]] = OwnBehaviorOpt,
    zenoh: Any = None,  # the Zenoh options (see zenoh_options)
) -> None:
    """Real vehicles in place of robots: their positions are the robots', the robots' commands their setpoints."""
    from swarm.bridge.vehicles import AUTOPILOTS

    if autopilot not in AUTOPILOTS:
        raise SwarmError(f"--autopilot {autopilot!r}: choose from {', '.join(AUTOPILOTS)}")
    endpoints: dict[int, str] = {}
    for entry in vehicle:
        robot, sep, url = entry.partition("=")
        if not sep or number(robot) is None:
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


@zenoh_options()
@run_options("policy file to run (or to start learning from)")
def coordinator_command(
    summary: Path | None = typer.Option(
        None,
        "--summary",
        help="write the run's outcome here as JSON when the coordinator leaves (how swarm up learns it)",
    ),
    plan_file: Path | None = typer.Option(
        None, "--run", help="the run as swarm up checked it (a plan file), instead of the run's options"
    ),
    run: Any = None,  # the run's options (see run_options)
    zenoh: Any = None,  # the Zenoh options (see zenoh_options)
) -> None:
    """The coordinator process: sums the energy, switches behaviors, learns; serves the run's description."""
    from swarm.launcher.mains import serve_coordinator

    if summary is not None:
        check_output(summary, "--summary")
    if plan_file is not None:
        if run != RunOptions():
            raise SwarmError("--run holds the whole run: give no other run option with it")
        plan = CoordinatorPlan.read(plan_file)
    else:
        plan = coordinator_setup(run)
    serve_coordinator(zenoh, plan.spec, *plan.start(), summary)


@zenoh_options("client", "zenoh mode: client (default here), peer or router")
def status_command(
    zenoh: Any = None,  # the Zenoh options (see zenoh_options)
    wait: float = typer.Option(10.0, "--wait", help="seconds to wait for the swarm to answer"),
    mission: Optional[Path] = OwnMissionOpt,
    behavior: Optional[list[Path]] = OwnBehaviorOpt,
    once: bool = typer.Option(False, "--once", help="print the swarm as it is now and exit"),
    json_out: bool = typer.Option(False, "--json", help="with --once: one JSON object"),
) -> None:
    """Attach the live view to a running swarm, from any machine that can reach it."""
    from swarm.launcher.status import attach

    if not zenoh.connect and not zenoh.multicast_scouting:
        raise SwarmError("give --connect ENDPOINT (the swarm's router, e.g. tcp/10.0.0.2:7447) or --multicast-scouting")
    attach(zenoh, wait, once, json_out)
