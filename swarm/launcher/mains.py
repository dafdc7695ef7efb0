"""The main of each process of a swarm: open the session, learn the run, serve, close.

Each takes the Zenoh options of the command line and returns when the run is
over or the process is told to stop. On the way out the participant's mailbox
stops taking messages first, then the session closes (:func:`swarm.net.process.joined`):
a handler still running inside the session would make the close fail, and a
session left open with callback subscribers hangs the interpreter's exit.
"""

from __future__ import annotations

import json
import sys
import threading
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

from swarm.net.process import Participant, joined, supervise
from swarm.net.session import Keys, ZenohOptions, query_one
from swarm.run import RunSpec
from swarm.wire import number

if TYPE_CHECKING:  # each main imports what its role needs, when it runs: a robot process no coordinator's code
    from swarm.coordinator import EpisodeSummary, Learning
    from swarm.policies import Policy


def fetch_run(session, keys: Keys, wait: float, stop: threading.Event) -> RunSpec:
    """The run's description, from the coordinator."""
    return RunSpec.decode(query_one(session, keys.run, wait, "coordinator", stop.is_set))


def say(line: str) -> None:
    """One line to the operator (stderr: a launcher keeps it in the process's log)."""
    print(line, file=sys.stderr, flush=True)


@contextmanager
def announced(who: str, options: ZenohOptions, spec: RunSpec, serving: str) -> Iterator[None]:
    """Say that ``who`` has joined the swarm and what it serves; and, however it ends, that it has left."""
    model = spec.model()
    say(f"{who} joined swarm '{options.namespace}' ({model.mission.name}, {model.n} robots, {spec.clock}): {serving}")
    try:
        yield
    finally:
        say(f"{who} left swarm '{options.namespace}'")


def laws_limit(spec: RunSpec) -> int:
    """The run's ``emulator.interpreted_laws``: up to what robots × team size a process runs the laws interpreted."""
    return int(spec.table["emulator"]["interpreted_laws"])  # read, not a model built again


def serve_world(options: ZenohOptions, wait: float) -> None:
    from swarm import kernels
    from swarm.world import WorldProcess

    stop = threading.Event()
    supervise(stop)
    keys = Keys(options.namespace)
    with joined(options, wait) as session:
        spec = fetch_run(session, keys, wait, stop)
        n = spec.model().n
        kernels.prepare("world", n, n, laws_limit(spec))  # before it announces itself: no first tick late by numba
        with Participant(session, keys, n, "world", 0, stop, witness=options.witness()) as participant:
            WorldProcess(participant, spec).run()


def serve_agents(options: ZenohOptions, ids: list[int], wait: float) -> None:
    from swarm import kernels
    from swarm.agents import Robots

    stop = threading.Event()
    supervise(stop)
    keys = Keys(options.namespace)
    with joined(options, wait) as session:  # one session for all the process's robots
        spec = fetch_run(session, keys, wait, stop)
        n = spec.model().n
        bad = [i for i in ids if not 0 <= i < n]
        if bad:
            from swarm.errors import SwarmError

            raise SwarmError(f"robot id(s) {bad} outside 0..{n - 1}: this swarm has {n} robots")
        kernels.prepare("robot", len(ids), n, laws_limit(spec))  # (as the world's)
        with Participant(
            session, keys, n, "agent", robot_names(ids), stop, idents=ids, witness=options.witness()
        ) as participant:
            robots = Robots(participant, spec, ids)
            with announced(robot_names(ids), options, spec, "its control law from its neighbours' states"):
                robots.run()


def serve_coordinator(
    options: ZenohOptions, spec: RunSpec, policy: Policy | None, learning: Learning | None, summary: Path | None = None
) -> list[EpisodeSummary]:
    """The coordinator's main. A learner holds its checkpoint's lock the whole run (one learner per
    file); ``summary``: where to leave the run's outcome for the launcher, however the run ends."""
    from swarm import kernels, policy_file
    from swarm.coordinator import CoordinatorProcess

    n = spec.model().n
    # Before it joins, not at the first tick or the first formation's slots, on zenoh's thread: numba's start (or a
    # heavy import) there held every other callback back — a robot killed then was seen gone 0.9-2.8 s late.
    kernels.prepare("coordinator", n, n, laws_limit(spec))

    stop = threading.Event()
    supervise(stop)
    keys = Keys(options.namespace)
    with ExitStack() as stack:
        if learning is not None:
            stack.enter_context(policy_file.learner_lock(learning.checkpoint.path))
        session = stack.enter_context(joined(options))
        witness = options.witness()
        participant = stack.enter_context(Participant(session, keys, n, "coordinator", 0, stop, witness=witness))
        process = CoordinatorProcess(participant, spec, policy, learning)
        try:
            return process.run()
        finally:
            if summary is not None:  # read by the launcher after the run, even one that missed every status
                policy_file.write_atomic(summary, json.dumps(process.outcome()) + "\n")


def serve_bridge(options: ZenohOptions, wait: float, name: str, make, serving) -> None:
    """A bridge's main: join the swarm as ``bridge/<name>``, learn the run, and serve ``make(participant, spec)``
    (which raises :class:`SwarmError` if the run does not suit it); ``serving(spec)`` says what it serves."""
    stop = threading.Event()
    supervise(stop)
    keys = Keys(options.namespace)
    with joined(options, wait) as session:
        spec = fetch_run(session, keys, wait, stop)
        with Participant(session, keys, spec.model().n, "bridge", name, stop, witness=options.witness()) as participant:
            bridge = make(participant, spec)
            with announced(f"the {name} bridge", options, spec, serving(spec)):
                bridge.run()


def serve_gcs_bridge(
    options: ZenohOptions, wait: float, url: str, sysid_base: int, origin, rate: float, signing_key: bytes | None = None
) -> None:
    from swarm.bridge.gcs import GroundStationBridge
    from swarm.errors import SwarmError

    def make(participant: Participant, spec: RunSpec) -> GroundStationBridge:
        n = spec.model().n
        if sysid_base + n - 1 > 255:
            raise SwarmError(
                f"--sysid-base {sysid_base}: {n} robots need system ids up to {sysid_base + n - 1}, past 255"
            )
        return GroundStationBridge(participant, spec, url, sysid_base, origin, rate, signing_key)

    def serving(spec: RunSpec) -> str:
        n = spec.model().n
        return f"MAVLink on {url}, robots 0..{n - 1} as system ids {sysid_base}..{sysid_base + n - 1}"

    serve_bridge(options, wait, "gcs", make, serving)


def serve_vehicle_bridge(
    options: ZenohOptions, wait: float, endpoints: dict[int, str], autopilot: str, signing_key: bytes | None = None
) -> None:
    from swarm.bridge.vehicles import VehicleBridge
    from swarm.errors import SwarmError

    def make(participant: Participant, spec: RunSpec) -> VehicleBridge:
        n = spec.model().n
        if spec.clock != "realtime":
            raise SwarmError("real vehicles run in real time: start the swarm with --clock realtime")
        bad = sorted(i for i in endpoints if i >= n)
        if bad:
            raise SwarmError(f"--vehicle: robot(s) {bad} outside 0..{n - 1}: this swarm has {n} robots")
        return VehicleBridge(participant, spec, endpoints, autopilot, signing_key)

    def serving(spec: RunSpec) -> str:
        vehicles = ", ".join(f"robot {i} = {where}" for i, where in sorted(endpoints.items()))
        return f"{autopilot} vehicles standing in for {vehicles}"

    serve_bridge(options, wait, "vehicles", make, serving)


def robot_names(ids: list[int]) -> str:
    """Robots ``ids`` (ascending) as a line names them: ``robot 3``, ``robots 0-9``, ``robots 1,4,6``."""
    if len(ids) == 1:
        return f"robot {ids[0]}"
    if ids == list(range(ids[0], ids[-1] + 1)):
        return f"robots {ids[0]}-{ids[-1]}"
    return f"robots {','.join(map(str, ids))}"


def parse_ids(text: str) -> list[int]:
    """``3``, ``0-9`` or ``1,4,6-8`` as a sorted list of robot ids."""
    from swarm.errors import SwarmError

    ids: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        lo, sep, hi = part.partition("-")
        a, b = number(lo), number(hi) if sep else number(lo)
        if a is None or b is None:
            raise SwarmError(f"robot ids '{text}': use numbers and ranges, like 3 or 0-9 or 1,4,6-8")
        if b < a:
            raise SwarmError(f"robot ids '{text}': range {part} runs backwards")
        ids.update(range(a, b + 1))
    return sorted(ids)
