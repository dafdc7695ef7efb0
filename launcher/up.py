"""``swarm up``: a whole swarm on this machine (and robots on others), watched, then stopped cleanly.

The launcher holds the swarm's Zenoh router (a session in router mode on a free
loopback port, or on ``--listen``), starts the coordinator, the world and one
process per robot as children connected to it (as peers; as clients with a
``--member-config``), shows what the
coordinator and world publish, and stops everything when the run's episodes are
done or on Ctrl-C / SIGTERM: a stop message first, then SIGTERM, then SIGKILL,
each after a bounded wait, and every child reaped.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, TextIO

from net.process import Participant
from net.session import Keys, ZenohOptions, alive_ids, free_tcp_port
from swarm import wire
from swarm.errors import SwarmError

STOP_GRACE = 5.0  # s a child has to leave after the stop message, before SIGTERM
RESTARTS = 3  # times a robot process is started again after it dies
RESTART_BACKOFF = 0.5  # s before the first restart; doubled for each further one
TERM_GRACE = 3.0  # s after SIGTERM, before SIGKILL


@dataclass
class Child:
    """A process the launcher started: what it is, its handle, where its output goes."""

    name: str
    argv: list[str]
    log: Path
    robots: tuple[int, ...] = ()
    proc: subprocess.Popen | None = None
    restarts: int = 0

    def start(self) -> None:
        with open(self.log, "ab") as out:  # a restart appends: the log keeps why it died
            self.proc = subprocess.Popen(self.argv, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT)

    def last_line(self) -> str:
        try:
            lines = [line for line in self.log.read_text("utf-8", "replace").splitlines() if line.strip()]
        except OSError:
            return ""
        return lines[-1] if lines else ""


@dataclass
class UpPlan:
    """What to start: the run (as coordinator options), where the router listens, which robots are remote."""

    robots: int
    coordinator_args: list[str]
    listen: list[str]
    namespace: str
    remote: set[int] = field(default_factory=set)
    zenoh_config: Path | None = None
    record: Path | None = None
    workdir: Path = Path(".")
    per_process: int = 1
    watch_env: bool = True
    lease: float | None = None
    member_config: Path | None = None  # the children's zenoh config; they are then clients of the router


@dataclass
class Outcome:
    """What a run did, for the summary table and the JSON line."""

    episodes: list[dict]
    rejected: int
    restarts: int
    interrupted: bool
    failed: str | None


class Watch:
    """The launcher's view of the swarm: the latest status and environment (and a recording)."""

    def __init__(self, participant: Participant, record: TextIO | None, env: bool):
        self.status: dict | None = None
        self.env: dict | None = None
        self.record = record
        self.session, self.keys, self.robots = participant.session, participant.keys, participant.mailbox.context.robots
        self._alive: dict[int, bool] = {}
        self._alive_at = -1.0
        box = participant.mailbox
        box.subscribe(participant.session, participant.keys.status, "status")
        if env or record is not None:  # every tick's environment: only for a view or a recording
            box.subscribe(participant.session, participant.keys.env, "env")
        self.box = box

    def alive(self) -> dict[int, bool]:
        """Which robots hold their liveliness tokens: as the coordinator's status says, else asked once a second."""
        if self.status is not None:
            up = set(self.status["alive"].get("robots", []))
            return {i: i in up for i in range(self.robots)}
        now = time.monotonic()
        if now - self._alive_at >= 1.0:
            self._alive_at = now
            up = alive_ids(self.session, self.keys, "agent", timeout=0.5)
            self._alive = {i: str(i) in up for i in range(self.robots)}
        return self._alive

    def pump(self, timeout: float) -> None:
        got = self.box.get(timeout)
        while got is not None:
            if got.kind == "status":
                self.status = got.msg
            else:
                self.env = got.msg
                if self.record is not None:
                    self.record.write(json.dumps(got.msg) + "\n")
            got = self.box.get(0.0)


def _child_argv(role: str, *args: str) -> list[str]:
    return [sys.executable, "-m", "swarm", role, *args]


def run_swarm(plan: UpPlan, on_tick: Callable[[Watch], None] | None = None) -> Outcome:
    """Start the swarm, watch it until its run is done or it is interrupted, stop it; see the module docstring."""
    listen = plan.listen or [f"tcp/127.0.0.1:{free_tcp_port()}"]
    connect = [endpoint.replace("0.0.0.0", "127.0.0.1") for endpoint in listen]
    # Peers: after meeting at the router they talk directly, a transit less per message than as clients.
    # With a member config (credentials, access control) they are clients: every message passes the router,
    # where access control is enforced, and no participant listens for links of its own.
    member = plan.member_config or plan.zenoh_config
    common = ["--mode", "client" if plan.member_config else "peer", "--namespace", plan.namespace]
    if plan.lease is not None:
        common += ["--lease", str(plan.lease)]
    for endpoint in connect:
        common += ["--connect", endpoint]
    if member is not None:
        common += ["--zenoh-config", str(member)]
    logs = plan.workdir
    children = [Child("coordinator", _child_argv("coordinator", *plan.coordinator_args, *common), logs / "coordinator.log"),
                Child("world", _child_argv("world", *common), logs / "world.log")]
    local = [i for i in range(plan.robots) if i not in plan.remote]
    for a in range(0, len(local), plan.per_process):
        group = local[a : a + plan.per_process]
        label = ",".join(map(str, group))
        children.append(Child(f"robot {label}", _child_argv("agent", "--ids", label, *common),
                              logs / f"robot-{label}.log", tuple(group)))
    interrupted = threading.Event()
    previous = {sig: signal.signal(sig, lambda signum, frame: interrupted.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    router = ZenohOptions("router", (), tuple(listen), False, plan.zenoh_config, plan.namespace, plan.lease)
    try:
        record = open(plan.record, "w", encoding="utf-8") if plan.record is not None else None
    except OSError as exc:
        raise SwarmError(f"cannot write --record {plan.record}: {exc.strerror}") from None
    failed = None
    restarted: list[str] = []
    try:
        with router.open() as session:
            keys = Keys(plan.namespace)
            participant = Participant(session, keys, plan.robots, "launcher", 0, threading.Event())
            watch = Watch(participant, record, plan.watch_env)
            try:
                for child in children:
                    child.start()
                failed = _supervise(watch, children, interrupted, on_tick, restarted)
            finally:
                participant.out.put(keys.stop, wire.encode("stop", tick=0, reason="launcher"))
                _reap(children, lambda: watch.pump(0.05))
                watch.pump(0.2)
            status = watch.status or {}
            rejected = int(status.get("rejected", {}).get("total", 0)) + participant.mailbox.rejected.total
            return Outcome(status.get("episodes", []), rejected, len(restarted), interrupted.is_set(), failed)
    finally:
        if record is not None:
            record.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _supervise(watch: Watch, children: list[Child], interrupted: threading.Event,
               on_tick: Callable[[Watch], None] | None, restarts: list[str]) -> str | None:
    """Watch until the coordinator says done, a child fails for good, or an interrupt; the failure, if any.

    A robot process that dies is started again (each at most ``RESTARTS`` times, waiting
    longer each time); it rejoins on the running behavior. ``restarts`` collects the names.
    """
    while not interrupted.is_set():
        watch.pump(0.1)
        if on_tick is not None:
            on_tick(watch)
        if watch.status is not None and watch.status["done"]:
            return None
        for child in children:
            code = child.proc.poll()
            if code is None:
                continue
            if interrupted.is_set():
                return None  # Ctrl-C on a terminal reaches the children too: they leave first
            if child.name == "coordinator" and code == 0:
                watch.pump(0.3)  # its last status is on the way
                return None
            if child.robots and child.restarts < RESTARTS:
                time.sleep(RESTART_BACKOFF * 2**child.restarts)
                child.restarts += 1
                restarts.append(child.name)
                child.start()
                continue
            return f"{child.name} exited with code {code}: {child.last_line()}"
    return None


def _reap(children: list[Child], idle: Callable[[], None]) -> None:
    """Wait for every child, then SIGTERM, then SIGKILL the ones still there; each wait bounded."""
    started = [c for c in children if c.proc is not None]
    for grace, action in ((STOP_GRACE, "terminate"), (TERM_GRACE, "kill"), (TERM_GRACE, None)):
        deadline = time.monotonic() + grace
        while time.monotonic() < deadline and any(c.proc.poll() is None for c in started):
            idle()
        left = [c for c in started if c.proc.poll() is None]
        if not left:
            return
        if action is not None:
            for c in left:
                getattr(c.proc, action)()
    names = ", ".join(c.name for c in started if c.proc.poll() is None)
    raise SwarmError(f"could not stop {names}")
