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
from dataclasses import dataclass, field
from typing import Any, Callable

import msgpack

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

SCHEMAS: dict[str, dict[str, Check]] = {
    # world -> robot i: its own pose.
    "odom": {"tick": count("tick"), "robot": robot_id("robot"), "pose": floats("pose", 3)},
    # world -> robot i: the centres of the robots it senses (collision avoidance).
    "sensed": {"tick": count("tick"), "robot": robot_id("robot"), "ids": robot_ids("ids"), "centres": points("centres")},
    # robot i -> its neighbours and the coordinator: its control point and pose.
    "state": {
        "tick": count("tick"), "epoch": count("epoch"), "robot": robot_id("robot"),
        "point": floats("point", 2), "pose": floats("pose", 3),
    },
    # robot i -> world: its unicycle command.
    "cmd": {
        "tick": count("tick"), "epoch": count("epoch"), "robot": robot_id("robot"),
        "linear": real("linear"), "angular": real("angular"),  # v (m/s), ω (rad/s); "v" is the schema version
    },
    # robot i -> coordinator: its share of the behavior's energy.
    "energy": {"tick": count("tick"), "epoch": count("epoch"), "robot": robot_id("robot"), "share": real("share")},
    # coordinator -> all robots: the behavior to run, its parameters and its graph.
    "behavior": {
        "tick": count("tick"), "epoch": count("epoch"), "behavior": text("behavior"),
        "theta": real("theta"), "phi": floats("phi", 2), "cyclic": flag("cyclic"),
        "adjacency": matrix("adjacency"), "lengths2": matrix("lengths2"), "leader_gain": floats("leader_gain", "robots"),
        "prev": robot_ids("prev", "robots"), "next": robot_ids("next", "robots"),
    },
    # world -> coordinator: the environment (target or box).
    "env": {"tick": count("tick"), "mission": text("mission"), "point": floats("point", 2)},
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
    return checked


def is_stale(message_epoch: int, current_epoch: int) -> bool:
    """Whether a message belongs to a behavior that has already been replaced."""
    return message_epoch < current_epoch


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
