"""Payloads of the emulator's messages: msgpack maps, checked field by field on receipt.

Pure: bytes in, a checked dict out (or :class:`Rejected` naming why), and the
reverse. The process shells put and take these over Zenoh; nothing here knows
about Zenoh. Every payload carries the schema version ``v``, its kind ``k`` and
a ``tick`` (a batch of robots' payloads: each of them); those about a behavior
carry its ``epoch`` too.

Points travel as ``[x, y]`` (m), poses as ``[x, y, ψ]`` (m, m, rad), speeds in
m/s and rad/s. A receiver drops (and counts, see :class:`RejectCounter`) any
payload that is not msgpack, not a map, of another version or kind, too large,
missing a field, of a wrong type or shape, not finite, about an unknown robot,
or about an older behavior epoch.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal, TypedDict

import msgspec

from swarm.mavlink import OPERATOR_MODES

# 2: odometry and commands carry what a robot senses ("sights"); 3: a run names its mission's file; 4: by its name
# and its contents' hash, not a path to load; 5: states, odometry and commands batched as their robots' own payloads;
# 6: a run names its library's behaviors from users' files, by name and hash
SCHEMA_VERSION = 6
MAX_PAYLOAD = 64 * 1024  # bytes: any message but a behavior (an env message for 1000 robots is ~40 kB)
TABLE_ENTRY = 10  # bytes a behavior's two robots × robots tables may take per entry (a msgpack float is 9)


def number(text: str) -> int | None:
    """The non-negative integer ``text`` spells in ASCII digits, or None: how every id in a key, a token or an
    option is read (``str.isdigit`` takes ``'²'`` and ``'٣'``, which ``int`` then refuses or reads as 3)."""
    return int(text) if text.isascii() and text.isdigit() else None


class Rejected(ValueError):
    """A payload that fails its check; ``reason`` is a short, stable label for counting."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


# --- fields ------------------------------------------------------------------------
#
# Each field is a wire type, checked in C as the payload is decoded (msgspec: msgpack into a typed dict, so
# a wrong type, a missing field, a fixed length or a negative count is found without a Python call per
# value), and what no type can say, checked after in Python: finite numbers, robot ids inside the team, and
# lengths of the team's size.

MAX_COUNT = 2**63 - 1  # counts, ticks, epochs and seeds are 64-bit integers wherever they go (msgpack, numpy, JSON)
Count = Annotated[int, msgspec.Meta(ge=0, le=MAX_COUNT)]


@dataclass(frozen=True)
class Context:
    """What a receiver knows to check against: the team size."""

    robots: int


@dataclass(frozen=True)
class Field:
    """One field of a message: its wire type, and ``after(value, ctx)``, what its type cannot check (or None).
    (Its name is its key in :data:`SCHEMAS`; the checks that report it hold it themselves.)"""

    type: Any
    after: Callable[[Any, Context], None] | None = None


def _finite(value: float, name: str) -> None:
    if not math.isfinite(value):
        raise Rejected("not finite", name)


def _all_finite(values: list[float], name: str) -> None:
    for value in values:
        if not math.isfinite(value):
            raise Rejected("not finite", name)


def real(name: str) -> Field:
    return Field(float, lambda value, ctx: _finite(value, name))


def count(name: str) -> Field:
    """A non-negative integer (ticks, epochs)."""
    return Field(Count)


def robot_id(name: str) -> Field:
    def after(value: int, ctx: Context) -> None:
        if not 0 <= value < ctx.robots:
            raise Rejected("unknown robot", f"{name} = {value}")

    return Field(int, after)


def sequence(name: str, item: Field, length: int | str | None = None) -> Field:
    """A list whose entries are ``item``; ``length`` a number, ``"robots"`` (the team size) or any."""
    kind: Any = list[item.type]  # type: ignore[name-defined]
    if isinstance(length, int):
        kind = Annotated[kind, msgspec.Meta(min_length=length, max_length=length)]
    each = item.after

    def after(value: list, ctx: Context) -> None:
        if length == "robots" and len(value) != ctx.robots:
            raise Rejected("wrong shape", f"{name} has {len(value)} entries, not {ctx.robots}")
        if item.type is float:  # a list of reals: one loop, not a call per entry
            _all_finite(value, name)
        elif each is not None:
            for entry in value:
                each(entry, ctx)

    return Field(kind, after if each is not None or length == "robots" else None)


def floats(name: str, length: int | str) -> Field:
    """A list of finite numbers."""
    return sequence(name, real(name), length)


def robot_ids(name: str, length: str | None = None) -> Field:
    return sequence(name, robot_id(name), length)


def points(name: str, length: str | None = None) -> Field:
    """A list of ``[x, y]`` points (one per robot when ``length == "robots"``)."""
    return sequence(name, floats(name, 2), length)


def matrix(name: str) -> Field:
    """A robots × robots table of finite numbers."""
    return sequence(name, floats(name, "robots"), "robots")


def grid(name: str) -> Field:
    """Rows of finite numbers (a Q-table: its receiver checks the shape against its mission's states and actions)."""
    return sequence(name, sequence(name, real(name)))


def text(name: str) -> Field:
    return Field(str)


def flag(name: str) -> Field:
    return Field(bool)


# A finished episode as the status carries it (swarm.nodes.coordinator.EpisodeSummary.as_dict), and a switch of its
# log: every field there, typed, so that what the launcher and the views read of a status is always there.
EpisodeRow = TypedDict(
    "EpisodeRow",
    {
        "episode": Count,
        "return": float,
        "steps": Count,
        "reached": bool,
        "time_to_goal": float | None,
        "collisions": Count,
        "min_separation": float,
        "switches": Count,
        "paused": float,
        "degraded": float,
        "contacts": Count,
        "late": float,
        "command_age_p50": float,
        "command_age_p99": float,
    },
)


class SwitchRow(TypedDict):
    tick: Count
    episode: Count
    behavior: str
    theta: float
    state: Count


class Alive(TypedDict):
    world: bool
    robots: list[Count]


def episode_list(name: str) -> Field:
    """The coordinator's finished episodes, each with every field of :data:`EpisodeRow`."""
    return Field(list[EpisodeRow])


def table(name: str) -> Field:
    """A map of lists of numbers or a list of maps (status tables, shown only)."""
    return Field(dict[Any, Any] | list[Any])


# --- the messages -------------------------------------------------------------------

SCHEMAS: dict[str, dict[str, Field]] = {
    # world -> robot i, every tick: its own pose and the centres of the robots it senses.
    "odom": {
        "tick": count("tick"),
        "robot": robot_id("robot"),
        "pose": floats("pose", 3),
        "ids": robot_ids("ids"),
        "centres": points("centres"),
        "lag": count("lag"),  # steps: how stale this robot's commands have lately been when the world applied them
        "sights": points("sights"),  # what of the environment the robot senses (search: the box, within range)
    },
    # robot i -> its neighbours: its control point and pose at a tick.
    "state": {
        "tick": count("tick"),
        "epoch": count("epoch"),
        "robot": robot_id("robot"),
        "point": floats("point", 2),
        "pose": floats("pose", 3),
    },
    # the robots of one process -> every robot process: their states as they came, in one batch (see BATCHES).
    "states": {"items": Field(list[bytes])},
    # robot i -> world and coordinator: its unicycle command for a tick and its share of the behavior's energy.
    "cmd": {
        "tick": count("tick"),
        "epoch": count("epoch"),
        "robot": robot_id("robot"),
        "linear": real("linear"),
        "angular": real("angular"),  # v (m/s), ω (rad/s); "v" is the schema version
        "share": real("share"),
        "rejected": count("rejected"),  # how many payloads this robot has dropped so far
        "horizon": count("horizon"),  # steps after its tick the command is safe for (real time); then: stop
        "sights": points("sights"),  # what the robot sensed at this tick's odometry, for the coordinator
    },
    # the world -> the robots of one process: their odometry of a tick, in one batch.
    "odoms": {"items": Field(list[bytes])},
    # the robots of one process -> world and coordinator: their commands of one burst, in one batch.
    "cmds": {"items": Field(list[bytes])},
    # coordinator -> all robots, at a switch: the behavior to run from ``tick`` on, and its graph.
    "behavior": {
        "tick": count("tick"),
        "epoch": count("epoch"),
        "behavior": text("behavior"),
        "theta": real("theta"),
        "phi": floats("phi", 2),
        "cyclic": flag("cyclic"),
        "adjacency": matrix("adjacency"),
        "lengths2": matrix("lengths2"),
        "leader_gain": floats("leader_gain", "robots"),
        "centroid_gain": floats("centroid_gain", "robots"),  # a sweep's pull of the team's centroid, at each member
        "prev": robot_ids("prev", "robots"),
        "next": robot_ids("next", "robots"),
        "members": robot_ids("members"),  # the robots the graph spans (ascending): all, or those left (--degrade)
    },
    # coordinator -> all robots, every tick: the running behavior's parameters at ``tick`` (they move when tuned).
    "params": {"tick": count("tick"), "epoch": count("epoch"), "theta": real("theta"), "phi": floats("phi", 2)},
    # world -> coordinator and watchers, every tick: the episode, every pose, the target or box, the safety record.
    "env": {
        "tick": count("tick"),
        "episode": count("episode"),
        "step": count("step"),
        "mission": text("mission"),
        "point": floats("point", 2),
        "poses": sequence("poses", floats("poses", 3), "robots"),
        "ended": flag("ended"),
        "reached": flag("reached"),
        "collisions": count("collisions"),  # steps inside the safety distance
        "contacts": count("contacts"),  # steps a robot was stopped at another's body or at a wall
        "min_separation": real("min_separation"),
        "late": count("late"),
        "rejected": count("rejected"),
        "ages": floats("ages", "robots"),
        "paused": real("paused"),  # s this episode has been paused, waiting for a robot or the coordinator
    },
    # coordinator -> watchers, a few times a second: what the live view shows.
    "status": {
        "tick": count("tick"),
        "episode": count("episode"),
        "behavior": text("behavior"),
        "epoch": count("epoch"),
        "theta": real("theta"),
        "phi": floats("phi", 2),
        "energy": real("energy"),
        "threshold": real("threshold"),
        "shares": floats("shares", "robots"),
        "q": table("q"),
        "episodes": episode_list("episodes"),
        "switches": Field(list[SwitchRow]),
        "rejected": table("rejected"),
        "done": flag("done"),
        "alive": Field(Alive),  # {"world": bool, "robots": [ids holding their liveliness tokens]}
        "lost": table("lost"),  # the last tokens dropped: [{"role", "id", "at" (Unix time, s)}]
        "waiting": table("waiting"),  # whom the run waits for (tokens down): ["robot 2", "the world"], [] if no one
        "team": robot_ids("team"),  # the robots the running behavior's graph spans (all of them unless degraded)
        "overrides": table("overrides"),  # robots an operator holds or guides: [{"robot", "override", "session",
        # "bridge"}]
        "known": table("known"),  # what the team knows of what it must sense (search: {"found", "box"}); {} if none
    },
    # bridge -> robot i, at each change and twice a second: what a ground station's operator asks of it.
    "override": {
        "tick": count("tick"),
        "robot": robot_id("robot"),
        "mode": text("mode"),  # auto, hold or guided
        "armed": flag("armed"),
        "velocity": floats("velocity", 2),  # GUIDED: the arena velocity (m/s) to drive at
    },
    # the vehicles bridge -> world, at each of the vehicle's positions: the real vehicle standing in for robot i.
    "vehicle": {"tick": count("tick"), "robot": robot_id("robot"), "pose": floats("pose", 3)},
    # a bridge -> watchers, twice a second: what it has dropped or clipped, and each vehicle's state.
    "bridge": {"tick": count("tick"), "rejected": table("rejected"), "vehicles": table("vehicles")},
    # coordinator -> all robots, decentralized learning (--decentralized): round ``round`` of the robots' learning —
    # an interval ended (``update``: its state, column, reward and next state; every robot mixes and updates its
    # table at the episode's rate ``alpha``), and/or the team's next choice is asked (``ask``: from ``ask_state``).
    "learn": {
        "tick": count("tick"),
        "round": count("round"),
        "update": flag("update"),
        "state": count("state"),
        "action": count("action"),
        "reward": real("reward"),
        "next_state": count("next_state"),
        "terminal": flag("terminal"),
        "alpha": real("alpha"),
        "ask": flag("ask"),
        "ask_state": count("ask_state"),
        "learners": robot_ids("learners"),  # the robots that learn this round (ascending; a lost one is out for good)
    },
    # robot i -> the robots (its ring neighbours read it): its Q-table as it stood before round ``round``'s update.
    "table": {"tick": count("tick"), "round": count("round"), "robot": robot_id("robot"), "q": grid("q")},
    # robot i -> coordinator: its proposal for round ``round``'s choice (a column of its table, ties to the lowest).
    "vote": {"tick": count("tick"), "round": count("round"), "robot": robot_id("robot"), "action": count("action")},
    # coordinator -> everyone: the run is over; processes close their sessions and exit.
    "stop": {"tick": count("tick"), "reason": text("reason")},
    # coordinator's answer to a query on its run key: what every other process needs to join.
    "run": {
        "tick": count("tick"),
        "config": text("config"),
        "mission_file": text("mission_file"),  # a mission from a user's file: its name ("" for a shipped one)
        "mission_hash": text("mission_hash"),  # and its SHA-256 (user_files.digest): each process its own copy
        "behavior_files": sequence("behavior_files", text("behavior_files")),  # the library's from users' files
        "behavior_hashes": sequence("behavior_hashes", text("behavior_hashes")),  # and their SHA-256s, in order
        "seed": count("seed"),
        "stream": count("stream"),
        "episodes": count("episodes"),
        "first": count("first"),
        "clock": text("clock"),
        "speed": real("speed"),
        "drop": real("drop"),
        "delay": real("delay"),
        "jitter": real("jitter"),
        "degrade": flag("degrade"),  # carry on without lost robots instead of pausing
        "decentralized": flag("decentralized"),  # the robots learn, each its own table (learn, table, vote)
    },
}


_NAMES = {kind: frozenset(fields) for kind, fields in SCHEMAS.items()}


def encode(kind: str, **fields: Any) -> bytes:
    """A payload of ``kind`` (checked against its schema before it leaves)."""
    names = _NAMES.get(kind)
    if names is None:
        raise KeyError(f"unknown message kind {kind!r}")
    if fields.keys() != names:
        missing, extra = names - set(fields), set(fields) - names
        raise ValueError(f"{kind}: missing {sorted(missing)}, unexpected {sorted(extra)}")
    return _ENCODER.encode({"v": SCHEMA_VERSION, "k": kind, **fields})


def _plain(value: Any) -> Any:
    """A numpy scalar as the Python number it holds (msgspec encodes only Python's own)."""
    if hasattr(value, "item"):
        return value.item()
    raise NotImplementedError(f"cannot encode {type(value).__name__}")


# msgspec, not msgpack-python, encodes: the same bytes (floats as doubles, ints and strings in their smallest form,
# bytes as bin), but msgpack's packb allocates a 256 kB buffer a call, which is an mmap and a munmap of its own with
# the process's mmap threshold held at 128 kB (net.session.give_back_large_buffers): 15 us an encode, not 4.
_ENCODER = msgspec.msgpack.Encoder(enc_hook=_plain)


def _decoder(kind: str) -> msgspec.msgpack.Decoder:
    """The compiled decoder of ``kind``: a typed dict of the version, the kind and the schema's fields."""
    types = {"v": Literal[SCHEMA_VERSION], "k": Literal[kind]} | {n: f.type for n, f in SCHEMAS[kind].items()}
    return msgspec.msgpack.Decoder(TypedDict(f"{kind}_payload", types))  # type: ignore[operator]


_DECODERS = {kind: _decoder(kind) for kind in SCHEMAS}
_AFTER = {kind: [(n, f.after) for n, f in fields.items() if f.after is not None] for kind, fields in SCHEMAS.items()}


def _rejected(error: msgspec.ValidationError) -> Rejected:
    """The reason label of what msgspec found wrong (its message names the check and where)."""
    message = str(error)
    if message.startswith("Object missing required field"):
        name = message.split("`")[1]
        return Rejected({"v": "wrong version", "k": "wrong kind"}.get(name, "missing field"), name)
    path = message.rpartition(" - at `")[2].rstrip("`") if " - at `" in message else "$"
    name = path[2:].partition("[")[0].partition(".")[0]
    if name in ("v", "k"):
        return Rejected("wrong version" if name == "v" else "wrong kind", message)
    if path == "$" and message.startswith("Expected `object`"):
        return Rejected("not a map")
    if "of length" in message:
        return Rejected("wrong shape", message)
    if ">=" in message or "<=" in message:
        return Rejected("out of range", name)
    return Rejected("wrong type", name or message)


def max_payload(kind: str, ctx: Context) -> int:
    """The most bytes a payload of ``kind`` may have: :data:`MAX_PAYLOAD`, for a behavior room for its two robots ×
    robots tables on top (100 robots: ~200 kB), which grow with the team's square, and for a batch
    :data:`BATCH_PAYLOAD`."""
    if kind in BATCHES:
        return BATCH_PAYLOAD
    return MAX_PAYLOAD + (2 * TABLE_ENTRY * ctx.robots**2 if kind == "behavior" else 0)


def decode(kind: str, payload: bytes, ctx: Context) -> dict[str, Any]:
    """The checked fields of a payload expected to be of ``kind``; raises :class:`Rejected`."""
    if len(payload) > max_payload(kind, ctx):
        raise Rejected("oversized", f"{len(payload)} bytes")
    try:
        checked = _DECODERS[kind].decode(payload)
    except msgspec.ValidationError as exc:
        raise _rejected(exc) from None
    except msgspec.DecodeError:  # garbage, truncated, trailing bytes: all mean the same here
        raise Rejected("not msgpack") from None
    del checked["v"], checked["k"]
    for name, after in _AFTER[kind]:
        after(checked[name], ctx)
    if kind == "odom" and len(checked["ids"]) != len(checked["centres"]):
        raise Rejected("wrong shape", "ids and centres differ in length")
    if kind == "override" and checked["mode"] not in OPERATOR_MODES:
        raise Rejected("out of range", f"mode {checked['mode']!r}")
    if kind in BATCHES:
        checked["items"] = _items(kind, checked, ctx)
    if kind == "behavior":
        members = checked["members"]
        if len(members) < 2 or any(a >= b for a, b in zip(members, members[1:])):
            raise Rejected("wrong shape", "members must be 2 or more ascending robot ids")
    return checked


BATCHES = {"states": "state", "odoms": "odom", "cmds": "cmd"}
"""A batch's kind -> the kind of its items. A batch is several robots' payloads of one kind, each as it would be
put alone, in one message: ``items``, ascending by robot, on a key that names each of them in that order
(``robot/<first>/<batch>/<second>/…``). The robots of one process put their
states and their commands so, and the world their odometry: a message per process, not per robot."""

BATCH_OF = {item: kind for kind, item in BATCHES.items()}  # a kind -> the kind of its batches

BATCH_PAYLOAD = 4 * MAX_PAYLOAD  # bytes a batch may take (a process of 100 robots' odometry: ~30 kB)


def _items(kind: str, checked: dict[str, Any], ctx: Context) -> list[dict[str, Any]]:
    """A batch's items, each checked as its own message; raises :class:`Rejected` for the batch at the first bad
    one, or if its robots do not ascend."""
    payloads = checked["items"]
    if not 0 < len(payloads) <= ctx.robots:
        raise Rejected("wrong shape", f"{len(payloads)} items: a batch holds 1 to {ctx.robots}")
    of = BATCHES[kind]
    items = [decode(of, payload, ctx) for payload in payloads]
    if any(a["robot"] >= b["robot"] for a, b in zip(items, items[1:])):
        raise Rejected("wrong shape", "robots must ascend")
    return items


def batch(kind: str, payloads: list[bytes]) -> bytes:
    """The ``kind`` batch (:data:`BATCHES`) of robots' payloads, ascending by robot."""
    return encode(kind, items=payloads)


def keyed_robot(kind: str, msg: dict[str, Any]) -> int | None:
    """The robot a checked message's key must name (``robot/<i>/…``): its ``robot``, a batch's first item's."""
    return msg["items"][0]["robot"] if kind in BATCHES else msg.get("robot")


@dataclass
class RejectCounter:
    """Counts dropped payloads by reason; ``first`` says whether a reason is new (log it once)."""

    counts: Counter = field(default_factory=Counter)

    def add(self, reason: str) -> bool:
        self.counts[reason] += 1
        return self.counts[reason] == 1

    @property
    def total(self) -> int:
        return sum(self.counts.values())
