"""Payloads of the emulator's messages: msgpack maps, checked field by field on receipt.

Pure: bytes in, a checked dict out (or :class:`Rejected` naming why), and the
reverse. The process shells put and take these over Zenoh; nothing here knows
about Zenoh. Every payload carries the schema version ``v``, its kind ``k`` and
a ``tick``; those about a behavior carry its ``epoch`` too.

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
from typing import Any

import msgpack

from swarm.mavlink import OPERATOR_MODES

SCHEMA_VERSION = 1
MAX_PAYLOAD = 64 * 1024  # bytes: a behavior message for 50 robots is ~25 kB


class Rejected(ValueError):
    """A payload that fails its check; ``reason`` is a short, stable label for counting."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


# --- field checks -----------------------------------------------------------------

Check = Callable[[Any, "Context"], Any]


@dataclass(frozen=True)
class Context:
    """What a receiver knows to check against: the team size."""

    robots: int


def _number(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise Rejected("wrong type", name)
    if not math.isfinite(value):
        raise Rejected("not finite", name)
    return float(value)


def _integer(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise Rejected("wrong type", name)
    return value


def real(name: str) -> Check:
    return lambda value, ctx: _number(value, name)


def count(name: str) -> Check:
    """A non-negative integer (ticks, epochs)."""

    def check(value: Any, ctx: Context) -> int:
        if _integer(value, name) < 0:
            raise Rejected("out of range", name)
        return value

    return check


def robot_id(name: str) -> Check:
    def check(value: Any, ctx: Context) -> int:
        if not 0 <= _integer(value, name) < ctx.robots:
            raise Rejected("unknown robot", f"{name} = {value}")
        return value

    return check


def sequence(name: str, item: Check, length: int | str | None = None) -> Check:
    """A list whose entries pass ``item``; ``length`` a number, ``"robots"`` (the team size) or any."""

    def check(value: Any, ctx: Context) -> list:
        if not isinstance(value, (list, tuple)):
            raise Rejected("wrong type", name)
        want = ctx.robots if length == "robots" else length
        if want is not None and len(value) != want:
            raise Rejected("wrong shape", f"{name} has {len(value)} entries, not {want}")
        return [item(entry, ctx) for entry in value]

    return check


def floats(name: str, length: int | str) -> Check:
    """A list of finite numbers."""
    return sequence(name, real(name), length)


def robot_ids(name: str, length: str | None = None) -> Check:
    return sequence(name, robot_id(name), length)


def points(name: str, length: str | None = None) -> Check:
    """A list of ``[x, y]`` points (one per robot when ``length == "robots"``)."""
    return sequence(name, floats(name, 2), length)


def matrix(name: str) -> Check:
    """A robots × robots table of finite numbers."""
    return sequence(name, floats(name, "robots"), "robots")


def typed(name: str, kind: type) -> Check:
    """A value of exactly this type (a string, a bool)."""

    def check(value: Any, ctx: Context) -> Any:
        if type(value) is not kind:
            raise Rejected("wrong type", name)
        return value

    return check


def text(name: str) -> Check:
    return typed(name, str)


def flag(name: str) -> Check:
    return typed(name, bool)


# --- the messages -------------------------------------------------------------------


def episode_list(name: str) -> Check:
    """The coordinator's finished episodes: maps of a few numbers (checked loosely: only shown)."""

    def check(value: Any, ctx: Context) -> list:
        if not isinstance(value, list) or not all(isinstance(e, dict) for e in value):
            raise Rejected("wrong type", name)
        return value

    return check


def table(name: str) -> Check:
    """A map of lists of numbers or a list of maps (status tables, shown only)."""

    def check(value: Any, ctx: Context) -> Any:
        if not isinstance(value, (dict, list)):
            raise Rejected("wrong type", name)
        return value

    return check


SCHEMAS: dict[str, dict[str, Check]] = {
    # world -> robot i, every tick: its own pose and the centres of the robots it senses.
    "odom": {
        "tick": count("tick"),
        "robot": robot_id("robot"),
        "pose": floats("pose", 3),
        "ids": robot_ids("ids"),
        "centres": points("centres"),
        "lag": count("lag"),  # steps: how stale this robot's commands have lately been when the world applied them
    },
    # robot i -> its neighbours: its control point and pose at a tick.
    "state": {
        "tick": count("tick"),
        "epoch": count("epoch"),
        "robot": robot_id("robot"),
        "point": floats("point", 2),
        "pose": floats("pose", 3),
    },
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
    },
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
        "switches": table("switches"),
        "rejected": table("rejected"),
        "done": flag("done"),
        "alive": table("alive"),  # {"world": bool, "robots": [ids holding their liveliness tokens]}
        "lost": table("lost"),  # the last tokens dropped: [{"role", "id", "at" (Unix time, s)}]
        "waiting": table("waiting"),  # whom the run waits for (tokens down): ["robot 2", "the world"], [] if no one
        "team": robot_ids("team"),  # the robots the running behavior's graph spans (all of them unless degraded)
        "overrides": table("overrides"),  # robots an operator holds or guides: [{"robot", "override", "session",
        # "bridge"}]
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
    # coordinator -> everyone: the run is over; processes close their sessions and exit.
    "stop": {"tick": count("tick"), "reason": text("reason")},
    # coordinator's answer to a query on its run key: what every other process needs to join.
    "run": {
        "tick": count("tick"),
        "config": text("config"),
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
    },
}


def encode(kind: str, **fields: Any) -> bytes:
    """A payload of ``kind`` (checked against its schema before it leaves)."""
    if kind not in SCHEMAS:
        raise KeyError(f"unknown message kind {kind!r}")
    missing = set(SCHEMAS[kind]) - set(fields)
    extra = set(fields) - set(SCHEMAS[kind])
    if missing or extra:
        raise ValueError(f"{kind}: missing {sorted(missing)}, unexpected {sorted(extra)}")
    return msgpack.packb({"v": SCHEMA_VERSION, "k": kind, **fields}, use_bin_type=True)


def decode(kind: str, payload: bytes, ctx: Context) -> dict[str, Any]:
    """The checked fields of a payload expected to be of ``kind``; raises :class:`Rejected`."""
    if len(payload) > MAX_PAYLOAD:
        raise Rejected("oversized", f"{len(payload)} bytes")
    try:
        data = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception:  # msgpack raises several types for garbage; all mean the same here
        raise Rejected("not msgpack") from None
    if not isinstance(data, dict):
        raise Rejected("not a map")
    if data.get("v") != SCHEMA_VERSION:
        raise Rejected("wrong version", repr(data.get("v")))
    if data.get("k") != kind:
        raise Rejected("wrong kind", repr(data.get("k")))
    checked: dict[str, Any] = {}
    for name, check in SCHEMAS[kind].items():
        if name not in data:
            raise Rejected("missing field", name)
        checked[name] = check(data[name], ctx)
    if kind == "odom" and len(checked["ids"]) != len(checked["centres"]):
        raise Rejected("wrong shape", "ids and centres differ in length")
    if kind == "override" and checked["mode"] not in OPERATOR_MODES:
        raise Rejected("out of range", f"mode {checked['mode']!r}")
    if kind == "behavior":
        members = checked["members"]
        if len(members) < 2 or any(a >= b for a, b in zip(members, members[1:])):
            raise Rejected("wrong shape", "members must be 2 or more ascending robot ids")
    return checked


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
