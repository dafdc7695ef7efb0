"""``swarm up``: a whole swarm on this machine (and robots on others), watched, then stopped cleanly.

The launcher holds the swarm's Zenoh router (a session in router mode on a free
loopback port, or on ``--listen``), starts the coordinator, the world and the
robots' processes (one each up to ``emulator.robot_processes`` robots, then ``emulator.shared_processes`` shared:
:func:`robots_per_process`) as children connected to it (as peers; as clients with a
``--member-config`` or past ``emulator.mesh_robots`` robots), shows what the
coordinator and world publish, and stops everything when the run's episodes are
done or on Ctrl-C / SIGTERM: a stop message first, then SIGTERM, then SIGKILL,
each after a bounded wait, and every child reaped.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, TextIO

import zenoh

from swarm.errors import SwarmError
from swarm.kernels import INTERPRETED
from swarm.launcher.child import child_argv
from swarm.net.process import LAUNCHER_ENV, Participant
from swarm.net.session import Keys, ZenohOptions, alive_ids, free_tcp_port, give_back_large_buffers
from swarm.wire import number

STOP_GRACE = 5.0  # s a child has to leave after the stop message, before SIGTERM
RESTARTS = 3  # times a robot process is started again after it dies
RESTART_BACKOFF = 0.5  # s before the first restart; doubled for each further one
TERM_GRACE = 3.0  # s after SIGTERM, before SIGKILL
CHILD_WAIT = 60.0  # s a world or robot process waits for the coordinator to answer (the command's --wait default)


@dataclass
class Child:
    """A process the launcher started: what it is, its handle, where its output goes."""

    name: str
    argv: list[str]
    log: Path
    robots: tuple[int, ...] = ()
    proc: subprocess.Popen | None = None
    restarts: int = 0
    interpreted: bool = False  # it runs the laws interpreted (swarm.kernels.INTERPRETED): no numba to start

    def start(self) -> None:
        env = {**os.environ, LAUNCHER_ENV: str(os.getpid())}  # it stops when this process is gone
        if self.interpreted:
            env[INTERPRETED] = "interpreted"
        with open(self.log, "ab") as out:  # a restart appends: the log keeps why it died
            self.proc = subprocess.Popen(
                self.argv, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT, env=env
            )

    def poll(self) -> int | None:
        """Its exit code, or None while it runs (or before it started)."""
        return None if self.proc is None else self.proc.poll()

    def last_line(self) -> str:
        try:
            lines = [line for line in self.log.read_text("utf-8", "replace").splitlines() if line.strip()]
        except OSError:
            return ""
        return lines[-1] if lines else ""


@dataclass
class UpPlan:
    """What to start: the run (the coordinator's checked plan, a file), where the router listens, which robots are
    remote."""

    robots: int
    run: Path  # the coordinator's plan (swarm.launcher.run_plan.CoordinatorPlan.write)
    listen: list[str]  # the router's endpoints (see open_router)
    namespace: str
    remote: set[int] = field(default_factory=set)
    zenoh_config: Path | None = None
    record: Path | None = None
    workdir: Path = Path(".")
    per_process: int = 1  # robots to an agent process (robots_per_process)
    interpreted: int = 0  # a process whose robots × team size is at most this runs the laws interpreted (the world
    # and the coordinator compute for the whole team)
    mesh: int = 1000  # up to this many robots the processes are peers, past it clients (emulator.mesh_robots)
    watch_env: bool = True
    lease: float | None = None
    member_config: Path | None = None  # the children's zenoh config; they are then clients of the router
    episodes: int = 0  # the episodes asked for (0: until stopped)
    own_files: tuple[tuple[str, Path], ...] = ()  # users' files (kind, path): each process loads its own copy


COMPILE_WAIT = 300.0  # s: the most compiling the laws may take (about 3 s on 2 idle cores)


def compile_ahead(roles: set[str]) -> None:
    """Have the compiled laws of ``roles`` (those of the processes that run them compiled) in numba's cache before
    any process starts, so that each loads them instead of all compiling them at once (a fresh install): in up to two
    processes side by side, the robots' kernels in one and the world's and the coordinator's in the other. Nothing to
    do when they are there, or when every process runs its laws interpreted."""
    from swarm import kernels

    parts = [part for part in (("robot",), ("world", "coordinator")) if roles & set(part)]
    if not parts or kernels.compiled():
        return
    code = "from swarm import kernels; [kernels.warm(role) for role in {!r}]"
    procs = [
        subprocess.Popen([sys.executable, "-c", code.format(part)], stdin=subprocess.DEVNULL, stderr=subprocess.PIPE)
        for part in parts
    ]
    for part, proc in zip(parts, procs):
        try:
            _, err = proc.communicate(timeout=COMPILE_WAIT)
        except subprocess.TimeoutExpired:
            for p in procs:
                p.kill()
                p.wait()
            raise SwarmError(f"compiling the laws took over {COMPILE_WAIT:.0f} s") from None
        if proc.returncode != 0:
            last = err.decode("utf-8", "replace").strip().splitlines()[-1:] or ["no output"]
            raise SwarmError(f"compiling the laws ({', '.join(part)}) failed: {last[0]}")


def robots_per_process(robots: int, emulator: dict) -> int:
    """How many robots share an agent process by default (``emulator`` the configuration's section): one each while
    the team has at most ``robot_processes`` robots, past it ``ceil(robots / shared_processes)``."""
    if robots <= int(emulator["robot_processes"]):
        return 1
    return max(1, -(-robots // int(emulator["shared_processes"])))


LABEL_RUNS = 8  # runs of ids a label spells out (8 runs of 3-digit ids: under 64 characters)


def ids_label(ids: list[int]) -> str:
    """Robot ids in few characters, runs of consecutive ids as ``first-last`` (``0-33``, ``0,2,4-9``): a packed
    process's name and its log file's, which a file system bounds (255 bytes; 67 ids spelled out are 264). Past
    ``LABEL_RUNS`` runs (robots remote among them), the first and the last: a process's ids are one slice of the
    team's, so no two processes' labels are the same."""
    runs: list[list[int]] = []
    for i in ids:
        if runs and i == runs[-1][1] + 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    if len(runs) > LABEL_RUNS:
        runs = [[ids[0], ids[-1]]]
    return ",".join(str(a) if a == b else f"{a}-{b}" for a, b in runs)


@dataclass
class Outcome:
    """What a run did, for the summary table and the JSON line."""

    episodes: list[dict]
    rejected: int
    restarts: int
    interrupted: int | None  # the signal that interrupted the run (SIGINT: Ctrl-C), if one did
    failed: str | None
    partial: dict | None = None  # the episode the run stopped inside: its record so far


class Sink(Protocol):
    """Where the launcher also hands every message it hears, by kind (a Foxglove server or recording:
    :class:`swarm.launcher.foxglove.FoxgloveSink`)."""

    def env(self, msg: dict) -> None: ...

    def status(self, msg: dict) -> None: ...

    def behavior(self, msg: dict) -> None: ...

    def cmd(self, msg: dict) -> None: ...


class Watch:
    """The launcher's view of the swarm: the latest status and environment (and a recording)."""

    def __init__(self, participant: Participant, record: TextIO | None, env: bool, sink: Sink | None = None):
        self.status: dict | None = None
        self.env: dict | None = None
        self.record, self.sink = record, sink
        self.session, self.keys, self.robots = participant.session, participant.keys, participant.mailbox.context.robots
        self._alive: dict[int, bool] = {}
        self._alive_at = -1.0
        box = participant.mailbox
        box.subscribe(participant.session, participant.keys.status, "status")
        if env or record is not None or sink is not None:  # every tick's environment: for a view or a recording
            box.subscribe(participant.session, participant.keys.env, "env")
        if sink is not None:  # and what Foxglove shows besides: the graph, each robot's command
            box.subscribe(participant.session, participant.keys.behavior, "behavior")
            box.subscribe_every(participant.session, participant.keys, "cmd")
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
            elif got.kind == "env":
                self.env = got.msg
                if self.record is not None:
                    self.record.write(json.dumps(got.msg) + "\n")
            if self.sink is not None:
                getattr(self.sink, got.kind)(got.msg)  # env, status, behavior, cmd
            got = self.box.get(0.0)


def router_endpoints(listen: list[str], zenoh_config: Path | None) -> list[str]:
    """Where the swarm's router listens: ``--listen``, else the zenoh config's own listen endpoints, else a free
    port on loopback (nothing of the swarm is reachable from elsewhere unless the user asks)."""
    if listen:
        return list(listen)
    if zenoh_config is not None:
        configured = json.loads(ZenohOptions(config_file=zenoh_config).config().get_json("listen/endpoints") or "[]")
        if configured:
            return list(configured)
    return [f"tcp/127.0.0.1:{free_tcp_port()}"]


_ENDPOINT = re.compile(r"^(?P<proto>[a-z0-9-]+)/(?P<host>.*):(?P<port>\d+)(?P<rest>[?#].*)?$")
_WILDCARDS = {"0.0.0.0": "127.0.0.1", "[::]": "[::1]"}


def any_port(endpoint: str) -> str:
    """The same protocol and interface as ``endpoint``, on a port the system picks: where a child listens, so that
    the swarm's processes are reachable only where its router is (an unusual endpoint: loopback)."""
    m = _ENDPOINT.match(endpoint)
    if m is None:
        return "tcp/127.0.0.1:0"
    return f"{m['proto']}/{m['host']}:0{m['rest'] or ''}"


def reachable(endpoint: str) -> str:
    """Where a process on this machine connects to reach a router listening on ``endpoint``."""
    m = _ENDPOINT.match(endpoint)
    if m is None or m["host"] not in _WILDCARDS:
        return endpoint
    return f"{m['proto']}/{_WILDCARDS[m['host']]}:{m['port']}{m['rest'] or ''}"


ROLES = ("coordinator", "world", "robot")  # the identities of a swarm's processes (the robots share one)


def role_config(member: Path, role: str) -> Path:
    """The zenoh config of ``role``: ``member`` with ``{role}`` in its name replaced (``mtls/{role}.json5``: one
    identity a role, which access control tells apart), or ``member`` itself for every process."""
    return Path(str(member).replace("{role}", role))


def open_router(listen: list[str], zenoh_config: Path | None, namespace: str, lease: float | None):
    """The swarm's router session and the endpoints it listens on (a bad or taken endpoint: a one-line error)."""
    endpoints = router_endpoints(listen, zenoh_config)
    options = ZenohOptions("router", (), tuple(endpoints), False, zenoh_config, namespace, lease)
    give_back_large_buffers()  # the router carries every payload: as every process of the swarm (joined)
    return options.open(), endpoints


def run_swarm(
    plan: UpPlan, router: zenoh.Session, on_tick: Callable[[Watch], None] | None = None, sink: Sink | None = None
) -> Outcome:
    """Start the swarm on ``router`` (from :func:`open_router`, listening on ``plan.listen``), watch it until its run
    is done or it is interrupted, stop it; see the module docstring."""
    connect = [reachable(endpoint) for endpoint in plan.listen]
    # Peers: after meeting at the router they talk directly, a transit less per message than as clients.
    # They listen only on the router's interfaces (zenoh's own default is every interface).
    # With a member config (credentials, access control) they are clients: every message passes the router,
    # where access control is enforced, and no participant listens for links of its own. So they are too in a
    # team past plan.mesh robots: a mesh of N sessions is N²/2 links.
    member = plan.member_config or plan.zenoh_config
    clients = plan.member_config is not None or plan.robots > plan.mesh
    own = list(plan.own_files)  # the world and the robots each load their own copy of a user's mission, behaviors

    def joining(role: str, ids: list[int] | None = None, run: tuple[Path, Path] | None = None) -> list[str]:
        """A coordinator's, world's or robot process's command line (:mod:`swarm.launcher.child`: light, not the
        CLI)."""
        options = ZenohOptions(
            "client" if clients else "peer",
            tuple(connect),
            () if clients else tuple(dict.fromkeys(any_port(e) for e in plan.listen)),
            False,
            None if member is None else role_config(member, "robot" if role == "agent" else role),
            plan.namespace,
            plan.lease,
        )
        return child_argv(role, options, CHILD_WAIT, ids, None if role == "coordinator" else own, run)

    def light(robots: int) -> bool:
        """Whether a process that computes for ``robots`` of the team runs the laws interpreted (as it would decide
        itself: :func:`swarm.kernels.prepare`; said in its environment, where it is seen)."""
        from swarm import kernels

        return kernels.interpreted_for(robots, plan.robots, plan.interpreted)

    logs = plan.workdir
    summary = logs / "summary.json"
    children = [
        Child(
            "coordinator",
            joining("coordinator", run=(plan.run, summary)),
            logs / "coordinator.log",
            interpreted=light(plan.robots),
        ),
        Child("world", joining("world"), logs / "world.log", interpreted=light(plan.robots)),
    ]
    compiled = set() if light(plan.robots) else {"world", "coordinator"}
    local = [i for i in range(plan.robots) if i not in plan.remote]
    for a in range(0, len(local), plan.per_process):
        group = local[a : a + plan.per_process]
        label = ids_label(group)
        interpreted = light(len(group))
        compiled |= set() if interpreted else {"robot"}
        log = logs / f"robot-{label}.log"
        children.append(Child(f"robot {label}", joining("agent", group), log, tuple(group), interpreted=interpreted))
    interrupted = threading.Event()
    by: list[int] = []  # the signal(s) that interrupted it

    def interrupt(signum: int, frame: object) -> None:
        by.append(signum)
        interrupted.set()

    previous = {sig: signal.signal(sig, interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        record = open(plan.record, "w", encoding="utf-8") if plan.record is not None else None
    except OSError as exc:
        raise SwarmError(f"cannot write --record {plan.record}: {exc.strerror}") from None
    failed = None
    restarted: list[str] = []
    gone: list[str] = []  # the process (not a robot's) whose leaving ended the watch, if one did
    try:
        keys = Keys(plan.namespace)
        participant = Participant(router, keys, plan.robots, "launcher", 0, threading.Event())
        watch = Watch(participant, record, plan.watch_env, sink)
        try:
            compile_ahead(compiled)
            for child in children:
                child.start()
            failed = _supervise(watch, children, interrupted, on_tick, restarted, participant.stop, gone)
        finally:
            heard = participant.stopped_by  # a stop from outside, before our own below
            participant.say_stop(0, "launcher")
            _reap(children, lambda: watch.pump(0.05))
            watch.pump(0.2)
        status = watch.status or {}
        # The coordinator's own account, written as it left: complete, however long the launcher was paused.
        result = _read_json(summary) or {
            "episodes": status.get("episodes", []),
            "done": status.get("done", False),
            "stopped_by": None,
            "rejected": status.get("rejected", {}),
        }
        rejected = int(result["rejected"].get("total", 0)) + participant.mailbox.rejected.total
        episodes = result["episodes"]
        if failed is None and not interrupted.is_set() and not result["done"]:
            stop = next(
                (s for s in (heard, result["stopped_by"]) if s is not None and s["session"] != participant.zid), None
            )
            failed = _ended_early(stop, gone[0] if gone else None, len(episodes), plan.episodes)
        partial = result.get("partial") if isinstance(result.get("partial"), dict) else None
        return Outcome(episodes, rejected, len(restarted), by[0] if by else None, failed, partial)
    finally:
        if record is not None:
            record.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text("utf-8"))
    except (OSError, ValueError):
        return None


def _ended_early(stop: dict | None, gone: str | None, done: int, asked: int) -> str:
    """Why a run that nobody interrupted ended before its episodes were done (one line): a stop message from
    another session than the launcher's (its reason, whatever it says, and that session), or the process that
    left."""
    if stop is not None:
        why = f"a stop message ({stop['reason']!r}) from session {stop['session']}"
    else:
        why = f"the {gone or 'coordinator'} left"
    of = f"{done} of {asked}" if asked else f"{done}"
    return f"the run was stopped from outside: {why}, after {of} episodes"


def _supervise(
    watch: Watch,
    children: list[Child],
    interrupted: threading.Event,
    on_tick: Callable[[Watch], None] | None,
    restarts: list[str],
    stopped: threading.Event,
    gone: list[str],
) -> str | None:
    """Watch until a stop message is heard (``stopped``: the coordinator's when its episodes are done), the
    coordinator or the world leaves (its name in ``gone``), a child fails for good, or an interrupt; the failure,
    if any. (A status saying done ends nothing: anyone can put one.)

    A robot process that dies on its own (a non-zero exit: a crash, a signal it did not
    handle) is started again, each at most ``RESTARTS`` times, waiting longer each time; it
    rejoins on the running behavior. ``restarts`` collects the names. One that leaves
    cleanly (exit 0: told to stop) is not.
    """
    left: set[str] = set()
    while not interrupted.is_set():
        watch.pump(0.1)
        if on_tick is not None:
            on_tick(watch)
        if stopped.is_set():
            return None
        for child in children:
            code = child.poll()
            if code is None or child.name in left:
                continue
            if interrupted.is_set():
                return None  # Ctrl-C on a terminal reaches the children too: they leave first
            if code == 0:
                if child.robots:  # stopped by someone (a signal of its own): the run waits for it, or degrades
                    left.add(child.name)
                    continue
                watch.pump(0.3)  # the coordinator's or the world's last messages are on the way
                gone.append(child.name)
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
        while time.monotonic() < deadline and any(c.poll() is None for c in started):
            idle()
        left = [c for c in started if c.poll() is None]
        if not left:
            return
        if action is not None:
            for c in left:
                getattr(c.proc, action)()
    names = ", ".join(c.name for c in started if c.poll() is None)
    raise SwarmError(f"could not stop {names}")


LOGS_PREFIX = "swarm-up-"


def make_logs() -> Path:
    """A new folder for a run's logs, in the temporary directory, named after this launcher's pid; the folders of
    launchers that are gone (killed: nobody could remove them) are removed first."""
    sweep_logs(Path(tempfile.gettempdir()))
    return Path(tempfile.mkdtemp(prefix=f"{LOGS_PREFIX}{os.getpid()}-"))


FAILED_MARK = "FAILED"  # in a run's log folder: why it failed; the folder is then kept


@contextmanager
def run_logs() -> Iterator[Path]:
    """A run's log folder (:func:`make_logs`), gone when the block ends — unless the run failed (:func:`keep_logs`),
    or an error ended the block once processes had written logs there; an error before (training, a bad option)
    leaves nothing behind."""
    folder = make_logs()
    try:
        yield folder
    except BaseException as exc:
        if any(folder.glob("*.log")) and not (folder / FAILED_MARK).exists():
            keep_logs(folder, str(exc) or type(exc).__name__)
        raise
    finally:
        if not (folder / FAILED_MARK).exists():
            shutil.rmtree(folder, ignore_errors=True)


def keep_logs(folder: Path, why: str) -> None:
    """Keep a failed run's log folder (no later launcher removes it), with why it failed."""
    (folder / FAILED_MARK).write_text(why + "\n", encoding="utf-8")


def sweep_logs(where: Path) -> list[Path]:
    """Remove the log folders in ``where`` whose launcher is no longer running and that no failure keeps; the
    ones removed."""
    removed = []
    for folder in where.glob(f"{LOGS_PREFIX}*-*"):
        pid = folder.name[len(LOGS_PREFIX) :].partition("-")[0]
        if number(pid) is None or _running(int(pid)) or not folder.is_dir() or (folder / FAILED_MARK).exists():
            continue
        shutil.rmtree(folder, ignore_errors=True)
        removed.append(folder)
    return removed


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # someone else's
    return True
