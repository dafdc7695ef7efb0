"""Shared fixtures: models built from the shipped configuration."""

from __future__ import annotations

import contextlib
import fcntl
import io
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from swarm import config, policy_file
from swarm.engine import EVAL_STREAM, Engine, Job, episode_seed
from swarm.model import Model
from swarm.policy_file import PolicyFile
from swarm.training import train

SWARM = [sys.executable, "-P", "-m", "swarm"]


def swarm_up(*args: str) -> list[str]:
    """The command line of ``swarm up ARGS`` (the installed package)."""
    return [*SWARM, "up", *args]


def lockstep_box(ns: str, policy: Path, seed: int, *args: str) -> list[str]:
    """The command line of one lockstep box episode of ``seed`` with ``policy``, in namespace ``ns``, and ``args``."""
    return swarm_up(
        "--namespace",
        ns,
        "--mission",
        "box",
        "--policy",
        str(policy),
        "--episodes",
        "1",
        "--clock",
        "lockstep",
        "--seed",
        str(seed),
        *args,
    )


def make_model(mission: str = "convoy", robots: int | None = None, **overrides: float) -> Model:
    """A model of ``mission``; ``overrides`` as ``section__key=value``."""
    table = config.load(mission, robots=robots)
    for name, value in overrides.items():
        section, key = name.split("__")
        table = config.merge(table, {section: {key: value}}, "test")
    return Model.from_config(config.validate(table))


# The tiers, longest first: xdist's workers take the tests in collection order, so the minutes-long claims and the
# busy-machine runs start at once instead of last, and the short tests fill in around them.
TIER_ORDER = ("claims", "load", "process")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    def tier(item: pytest.Item) -> int:
        marks = {mark.name for mark in item.iter_markers()}
        return next((k for k, name in enumerate(TIER_ORDER) if name in marks), len(TIER_ORDER))

    items.sort(key=tier)  # stable: within a tier, the files' own order


@pytest.fixture(scope="session", autouse=True)
def temporary_directory(tmp_path_factory):
    """The processes the tests start keep their temporary files (a failed run's logs) under pytest's own
    temporary directory, not in the machine's."""
    where = tmp_path_factory.mktemp("children-tmp")
    before = os.environ.get("TMPDIR")
    os.environ["TMPDIR"] = str(where)
    yield where
    if before is None:
        del os.environ["TMPDIR"]
    else:
        os.environ["TMPDIR"] = before


@pytest.fixture(scope="session")
def convoy() -> Model:
    return make_model("convoy")


@pytest.fixture(scope="session")
def box() -> Model:
    return make_model("box")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


# --- for the emulator's tests ----------------------------------------------------------


def polled(test, timeout: float):
    """``test()``'s first true value, asked until it has one, or its last value once ``timeout`` s have passed."""
    deadline = time.monotonic() + timeout
    while not (value := test()) and time.monotonic() < deadline:
        time.sleep(0.05)  # how often to ask
    return value


def until(test, timeout: float, what: str):
    """``test()``'s first true value (:func:`polled`); fails the test, saying ``what`` did not happen, after
    ``timeout`` s (a bound on a hang, generous: the machine may be busy)."""
    value = polled(test, timeout)
    if not value:
        raise AssertionError(f"{what} within {timeout:g} s")
    return value


def subscribed(session, key: str, timeout: float = 30.0) -> None:
    """Until ``session`` knows of a subscriber on ``key`` elsewhere (zenoh's matching status of a publisher of
    ours): a put from it then reaches that subscriber."""
    matched = threading.Event()
    publisher = session.declare_publisher(key)
    listener = publisher.declare_matching_listener(lambda status: status.matching and matched.set())
    try:
        if publisher.matching_status.matching:
            matched.set()
        assert matched.wait(timeout), f"no subscriber on {key} within {timeout:g} s"
    finally:
        listener.undeclare()
        publisher.undeclare()


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def namespace() -> str:
    return f"t{uuid.uuid4().hex[:10]}"


def process_of(ns: str, role: str, *args: str) -> int:
    """The pid of the ``swarm ROLE`` process of swarm ``ns`` (or ``swarm up``'s child of that role) whose command
    line holds ``args`` in a row."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            argv = [a.decode() for a in (entry / "cmdline").read_bytes().split(b"\0")]
        except OSError:
            continue
        if (
            ns in argv
            and argv[3:5] in (["swarm", role], ["swarm.launcher.child", role])
            and any(argv[k : k + len(args)] == list(args) for k in range(len(argv)))
        ):
            return int(entry.name)
    raise AssertionError(f"no {role} process {' '.join(args)} in swarm {ns}")


def leftovers(ns: str) -> list[int]:
    """Processes still running whose command line names namespace ``ns``."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if ns.encode() in cmdline:
            found.append(int(entry.name))
    return found


@pytest.fixture(scope="session")
def shared_dir(tmp_path_factory, worker_id: str) -> Path:
    """A directory every worker of this test run shares (xdist's workers have a base directory each, under one)."""
    base = tmp_path_factory.getbasetemp()
    return base if worker_id == "master" else base.parent


@contextlib.contextmanager
def made_once(shared: Path, name: str) -> Iterator[Path | None]:
    """``shared/name`` for a fixture's product: yields the directory to make it in if no worker has made it yet
    (the others wait, under a lock, and then get None), and marks it made once the block ends."""
    where = shared / name
    with (shared / f"{name}.lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if (where / ".made").exists():
            yield None
            return
        where.mkdir(exist_ok=True)
        yield where
        (where / ".made").touch()


@pytest.fixture(scope="session")
def policies(shared_dir) -> dict[str, Path]:
    """A briefly trained policy per mission (any policy will do: the engine runs the same one). The box's is trained
    long enough to bring the box home (evaluation seed 7 and others), which ends its episodes early. Trained once
    per test run, whichever worker first asks (30 s of CPU each worker paid)."""
    missions = (("box", 300), ("convoy", 60))
    with made_once(shared_dir, "policies") as making:
        for mission, episodes in missions if making is not None else ():
            model = Model.from_config(config.load(mission))
            policy, _ = train(model, episodes=episodes, seed=3)
            policy_file.save(making / f"{mission}.json", PolicyFile(mission, model.table, policy, 3, episodes), model)
    return {mission: shared_dir / "policies" / f"{mission}.json" for mission, _ in missions}


QUICK_SEED = 8  # an evaluation seed whose box episode with the `policies` fixture's box policy reaches the goal in
# 8.4 s, 256 ticks (seed 7's takes 35 s): the seed of a lockstep run whose test is about anything but the episode's
# length (tests/test_emulator.py checks that it stays quick)


@pytest.fixture(scope="session")
def short_box(policies, shared_dir) -> Path:
    """The box policy with 6 s episodes: a run or a recording of a few hundred ticks."""
    with made_once(shared_dir, "short-box") as where:
        if where is not None:
            loaded, model = policy_file.load(policies["box"])
            loaded.table["mission"]["duration"] = 6.0
            policy_file.save(where / "box.json", loaded, model)
    return shared_dir / "short-box" / "box.json"


def assert_the_engines_episode(record: Path, policy: Path, seed: int) -> None:
    """The poses a swarm recorded (``swarm up --record``) are the engine's episode 0 of ``seed``, tick for tick."""
    emulated = np.array([json.loads(line)["poses"] for line in record.read_text().splitlines()])
    expected, _ = engine_episode(policy, seed)
    assert emulated.shape == expected.shape and np.max(np.abs(emulated - expected)) <= 1e-9


def engine_episode(policy: Path, seed: int) -> tuple[np.ndarray, float]:
    loaded, model = policy_file.load(policy)
    engine = Engine(model, batch=1, record=True)
    result = engine.run([Job(episode_seed(seed, EVAL_STREAM, 0), loaded.policy.episode, 0)])[0]
    return np.array(engine.traces[0].poses), result.ret


@dataclass
class Ran:
    """What a command did: its exit code and what it printed."""

    returncode: int
    stdout: str
    stderr: str


def swarm_here(*args: str, cwd: Path | None = None) -> Ran:
    """``swarm ARGS`` run in the test's own process (``swarm.cli.main``), in ``cwd``: for the command line's
    refusals, which end before any work, without paying an interpreter's start for each. The temporary folder is
    ``cwd``'s ``tmp`` if there is one (what a refused run must leave empty)."""
    from swarm.cli import main

    out, err = io.StringIO(), io.StringIO()
    here, temp = os.getcwd(), tempfile.tempdir
    code = 0
    try:
        if cwd is not None:
            os.chdir(cwd)
            if (cwd / "tmp").is_dir():
                tempfile.tempdir = str(cwd / "tmp")
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                main(list(args))
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    finally:
        os.chdir(here)
        tempfile.tempdir = temp
    return Ran(code, out.getvalue(), err.getvalue())


def assert_refused(done: Ran, message: str) -> str:
    """A refusal: exit 2, one line on stderr naming ``message``, no traceback, and no process started."""
    import psutil

    assert done.returncode == 2, (done.returncode, done.stderr)
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("swarm: error: ") and message in lines[0], done.stderr
    assert "Traceback" not in done.stderr + done.stdout
    assert psutil.Process().children() == [], "a refused command started a process"
    return lines[0]


class Children:
    """Processes a test starts; on the way out, any still running is killed and reaped (a failed wait leaks none)."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []

    def start(self, argv: list[str], new_session: bool = False, **popen: Any) -> subprocess.Popen:
        """``argv`` started, its output piped as text; ``popen``: more of Popen's arguments (``cwd``, ...)."""
        proc = subprocess.Popen(
            argv,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            stdin=subprocess.DEVNULL,
            start_new_session=new_session,
            **popen,
        )
        self.procs.append(proc)
        return proc

    def __enter__(self) -> Children:
        return self

    def __exit__(self, *exc) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.kill()
            proc.wait()  # reaped whatever became of its pipes (communicate() raised on a closed stdin: a zombie left)


def last_json(out: str) -> dict:
    """The JSON object on the last line of a command's output."""
    return json.loads(out.strip().splitlines()[-1])


class SwarmWatch:
    """Every environment message and the latest status of a swarm, from a session of our own."""

    def __init__(self, session, keys):
        import msgpack

        self._unpack = msgpack.unpackb
        self.envs: list[tuple[float, dict]] = []  # (arrival, message)
        self.status: dict = {}
        self.statuses = 0  # how many have come
        self.changed = threading.Condition()
        self._subs = [
            session.declare_subscriber(keys.env, self._on_env),
            session.declare_subscriber(keys.status, self._on_status),
        ]

    def _on_env(self, sample) -> None:
        with self.changed:
            self.envs.append((time.monotonic(), self._unpack(sample.payload.to_bytes())))
            self.changed.notify_all()

    def _on_status(self, sample) -> None:
        with self.changed:
            self.status = self._unpack(sample.payload.to_bytes())
            self.statuses += 1
            self.changed.notify_all()

    def wait_for(self, test, timeout: float) -> None:
        """Until ``test(self)`` holds (fails the test after ``timeout`` s)."""
        with self.changed:
            assert self.changed.wait_for(lambda: test(self), timeout), (self.status, self.envs[-1:])

    def wait_for_status(self, test, timeout: float) -> dict:
        """Until a status for which ``test(status)`` holds; that status."""
        self.wait_for(lambda w: bool(w.status) and test(w.status), timeout)
        return self.status

    def watch_statuses(self, count: int, timeout: float) -> None:
        """Until ``count`` more statuses have come: a window for watching an absence, of the swarm's own pace (the
        coordinator's status_rate; the first may come at once), so a busy machine that slows the swarm stretches
        it, not a fixed time."""
        start = self.statuses
        self.wait_for(lambda w: w.statuses >= start + count, timeout)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


def stop_swarm(session, keys, procs: list[subprocess.Popen]) -> list[str]:
    """Tell a swarm started by hand to stop, wait for each of its processes, and give back each one's standard error."""
    from swarm import wire

    session.put(keys.stop, wire.encode("stop", tick=0, reason="test"))
    return [proc.communicate(timeout=30)[1] for proc in procs]
