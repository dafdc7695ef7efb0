"""The policy file: a learned Q-table and tuned parameters, with what they were learned on.

JSON, written atomically (temporary file, fsync, rename), so a crash never
leaves half a file where a good one stood. Reading checks every field; a file
that does not fit raises :class:`SwarmError` naming the problem.
"""

from __future__ import annotations

import fcntl
import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from swarm import __version__, config
from swarm.behaviors import use_behavior
from swarm.config import Table
from swarm.errors import SwarmError
from swarm.model import Model
from swarm.policies import ParameterStore, TrainedPolicy, VotedPolicy, columns
from swarm.wire import MAX_COUNT

FORMAT = "swarm-policy"
FORMAT_VERSION = 1
MAX_SEED = MAX_COUNT  # seeds are 64-bit integers wherever they travel (msgpack, numpy, JSON readers)


@dataclass
class PolicyFile:
    """A trained policy and its provenance."""

    mission: str
    table: Table
    policy: TrainedPolicy | VotedPolicy  # (a VotedPolicy: the robots' own tables, learned decentralized)
    seed: int
    episodes: int
    schedule: int = 0  # the episodes ε and α decay over (0: ``episodes``); a checkpoint's run resumes on it

    def to_json(self, model: Model) -> dict:
        return {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "swarm_version": __version__,
            "mission": self.mission,
            **({"mission_file": str(f)} if (f := config.mission_file(self.mission)) else {}),  # a user's mission
            **({"behavior_files": [str(p) for p in b.values()]} if (b := config.behavior_files(self.table)) else {}),
            "robots": model.n,
            "seed": self.seed,
            "episodes": self.episodes,
            "schedule": self.schedule or self.episodes,
            "behaviors": list(model.library.names),
            "states": list(model.mission.state_names),
            # The robots' own tables, learned decentralized: each one, and their mean where one table is read.
            **({"tables": self.policy.q.tolist()} if isinstance(self.policy, VotedPolicy) else {}),
            "q": (self.policy.q.mean(axis=0) if isinstance(self.policy, VotedPolicy) else self.policy.q).tolist(),
            "theta": self.policy.store.theta.tolist(),
            "phi": [[z.real, z.imag] for z in self.policy.store.phi],
            "config": self.table,
        }


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` so that readers see the old file or the new one, never a part."""
    path = Path(path)
    directory = path.parent if str(path.parent) else Path(".")
    directory.mkdir(parents=True, exist_ok=True)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    except OSError as exc:
        raise SwarmError(f"cannot write {path}: {exc.strerror}") from None
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; a policy file is an ordinary file
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError):  # a full disk, a file too large: the old file is still there, whole
            raise SwarmError(f"cannot write {path}: {exc.strerror} (what was there is kept)") from None
        raise
    dir_fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(dir_fd)  # the rename itself survives a crash
    finally:
        os.close(dir_fd)


def lock_path(path: Path) -> Path:
    """The lock file of the learner writing checkpoint ``path`` (beside it, hidden)."""
    path = Path(path)
    return path.with_name(f".{path.name}.lock")


@contextmanager
def learner_lock(path: Path) -> Iterator[None]:
    """Hold checkpoint ``path`` for one learner while the block runs; raise :class:`SwarmError` naming the
    learner that holds it already.

    An advisory ``flock`` on :func:`lock_path` (with the holder's pid in it): the kernel lets it
    go when its process dies however it dies, so a crashed learner never blocks the next; the
    file is removed when the block ends.
    """
    lock = lock_path(path)
    while True:
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise SwarmError(f"--checkpoint {path}: cannot lock it ({exc.strerror})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "unknown"
            os.close(fd)
            raise SwarmError(
                f"--checkpoint {path} is being written by another learner (pid {holder}): "
                "stop it first, or choose another --checkpoint"
            ) from None
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(lock))
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # its last holder removed it between our open and our lock: lock the one there now
    try:
        try:
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
        except OSError as exc:  # a full disk: the lock holds without its holder's pid, said in one line
            raise SwarmError(f"--checkpoint {path}: cannot lock it ({exc.strerror})") from None
        yield
    finally:
        lock.unlink(missing_ok=True)
        os.close(fd)


def save(path: Path, policy_file: PolicyFile, model: Model) -> None:
    """Write a policy file atomically."""
    write_atomic(path, json.dumps(policy_file.to_json(model), indent=1) + "\n")


def _field(data: dict, key: str, kind: type | tuple[type, ...], where: str):
    if key not in data:
        raise SwarmError(f"policy file {where}: missing field '{key}'")
    if not isinstance(data[key], kind) or isinstance(data[key], bool) and kind is not bool:
        raise SwarmError(f"policy file {where}: field '{key}' has the wrong type")
    return data[key]


def _matrix(value: list, rows: int, cols: int, key: str, where: str) -> np.ndarray:
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise SwarmError(f"policy file {where}: '{key}' is not a table of numbers") from None
    if array.shape != (rows, cols):
        raise SwarmError(f"policy file {where}: '{key}' is {array.shape}, expected ({rows}, {cols})")
    if not np.all(np.isfinite(array)):
        raise SwarmError(f"policy file {where}: '{key}' holds NaN or infinite values")
    return array


def load(path: Path, mission: str | None = None) -> tuple[PolicyFile, Model]:
    """Read and check a policy file; ``mission``, if given, must match it."""
    where = str(path)
    try:
        text = Path(path).read_text("utf-8")
    except OSError as exc:
        raise SwarmError(f"cannot read policy file {where}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise SwarmError(f"policy file {where} is corrupt (not text)") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SwarmError(f"policy file {where} is corrupt (not JSON: {exc.msg} at line {exc.lineno})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise SwarmError(f"{where} is not a swarm policy file")
    if _field(data, "format_version", int, where) != FORMAT_VERSION:
        raise SwarmError(f"policy file {where}: format version {data['format_version']} is not {FORMAT_VERSION}")
    name = _field(data, "mission", str, where)
    if mission is not None and name != config.use_mission(mission):
        raise SwarmError(f"policy file {where} was trained for mission '{name}', not '{mission}'")
    if name not in config.known_missions():  # a mission from a user's file: the one it was trained with
        source = data.get("mission_file")
        if not isinstance(source, str):
            raise SwarmError(f"policy file {where}: unknown mission '{name}'")
        try:
            config.use_mission(source)
        except SwarmError as exc:
            raise SwarmError(f"policy file {where} is for mission '{name}' of {source}: {exc}") from None
    for source in _field(data, "behavior_files", list, where) if "behavior_files" in data else []:
        if not isinstance(source, str):
            raise SwarmError(f"policy file {where}: 'behavior_files' must list the paths of behaviors' files")
        try:
            use_behavior(source)  # the files it was trained with, as its mission's
        except SwarmError as exc:
            raise SwarmError(f"policy file {where} runs a behavior of {source}: {exc}") from None
    stored = _field(data, "config", dict, where)
    table = config.validate(config.merge(config.defaults(name), stored, f"policy file {where}"))
    model = Model.from_config(table)
    robots = _field(data, "robots", int, where)
    if robots != model.n:
        raise SwarmError(f"policy file {where}: robots = {robots} but its config says {model.n}")
    if _field(data, "behaviors", list, where) != list(model.library.names):
        raise SwarmError(f"policy file {where}: its behaviors do not match its config's library")
    m, s = len(model.library.behaviors), model.mission.n_states
    scales = model.learning.switch_scales  # a column for each behavior with each switching rule
    q = _matrix(_field(data, "q", list, where), s, columns(model.library, model.learning), "q", where)
    theta = _matrix([_field(data, "theta", list, where)], 1, m, "theta", where)[0]
    phi_xy = _matrix(_field(data, "phi", list, where), m, 2, "phi", where)
    lib = model.library
    outside = (theta < lib.theta_lo - 1e-9) | (theta > lib.theta_hi + 1e-9)
    if outside.any():
        k = int(np.argmax(outside))
        raise SwarmError(
            f"policy file {where}: 'theta' of {lib.names[k]} ({theta[k]:g}) lies outside its Θ = "
            f"[{lib.theta_lo[k]:g}, {lib.theta_hi[k]:g}]"
        )
    store = ParameterStore(theta=theta, phi=phi_xy[:, 0] + 1j * phi_xy[:, 1])
    seed = _field(data, "seed", int, where)
    episodes = _field(data, "episodes", int, where)
    schedule = _field(data, "schedule", int, where) if "schedule" in data else episodes
    if not 0 <= seed <= MAX_SEED or episodes < 0 or schedule < 0:
        raise SwarmError(f"policy file {where}: bad 'seed', 'episodes' or 'schedule'")
    policy: TrainedPolicy | VotedPolicy = TrainedPolicy(q, store, model.library, scales)
    if "tables" in data:  # learned decentralized: the robots' own tables
        rows = _field(data, "tables", list, where)
        if len(rows) != model.n:
            raise SwarmError(f"policy file {where}: 'tables' holds {len(rows)} tables, not one for each of {model.n}")
        tables = np.stack([_matrix(t, s, columns(model.library, model.learning), "tables", where) for t in rows])
        policy = VotedPolicy(tables, store, model.library, scales)
    return PolicyFile(name, table, policy, seed, episodes, schedule), model


def shipped_path(mission: str) -> Path:
    """Where the policy shipped with a mission lives: beside its configuration, ``swarm/missions/<name>.policy.json``
    (``swarm train --mission <name> --out <it> --force`` makes it)."""
    return Path(__file__).parent / "missions" / f"{mission}.policy.json"


def shipped(model: Model, episodes: int | None = None) -> PolicyFile | None:
    """The policy shipped with ``model``'s mission, if it is the one training would make now: a shipped mission (not a
    user's file), the same configuration to the last figure (team size included), training seed 0 and ``episodes``
    (None: the mission's own). A test trains each again and checks it is the very same table."""
    name = model.mission.name
    path = shipped_path(name)
    if config.mission_file(name) is not None or not path.is_file():
        return None
    loaded, _ = load(path, name)
    wanted = model.learning.episodes if episodes is None else episodes
    if loaded.seed != 0 or loaded.episodes != wanted or loaded.table != model.table:
        return None
    return loaded
