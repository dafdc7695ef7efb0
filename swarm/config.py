"""Mission and robot constants: shipped TOML files, merged and validated.

A configuration is the robot file, the behavior library file, the learning file
and one mission's file merged into a single table of sections (a mission's file
may override the learning's constants). A user's ``--config FILE`` may
override any constant of it; each override must name a known section and key,
keep the default's type and fall in the constant's range. Each constant's range (or
choices) and the reason for its default are on its own line of the shipped file,
beside the default (:func:`schema`): the schema lives once.
"""

from __future__ import annotations

import copy
import math
import re
import tomllib
from dataclasses import dataclass, fields
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar, get_type_hints

from swarm import user_files
from swarm.errors import SwarmError

MISSIONS = ("convoy", "box", "search")  # the shipped missions: swarm/missions/<name>.py and .toml

Table = dict[str, dict[str, Any]]
S = TypeVar("S")

# A constant's line in a shipped file: `key = default  # [low, high] reason`, `# {a|b} reason` or `# <names> reason`.
_LINE = re.compile(
    r"^(?P<key>\w+)\s*=.*?#\s*"
    r"(?:\[(?P<low>[^,\]]+),\s*(?P<high>[^\]]+)\]|\{(?P<choices>[^}]+)\}|<names>)"
    r"\s*(?P<why>.*)$"
)


@dataclass(frozen=True)
class Constant:
    """What a constant may be: its range (inclusive) or its choices, and why it has its default. Its type is its
    default's (a float default takes any number, an int one only whole numbers)."""

    low: float = -math.inf
    high: float = math.inf
    choices: tuple[str, ...] = ()
    reason: str = ""
    names: bool = False  # a list of names, checked where they are used (the library's behaviors)


def use_mission(ref: str) -> str:
    """The name of the mission ``ref`` names: a shipped mission's name, or a Python file that defines one, its
    constants in the TOML file of the same name beside it (docs/missions.md). A file's mission is known by the
    file's name from then on, in this process (and in a run's others: :class:`swarm.run.RunSpec` carries it)."""
    if ref in known_missions():
        return ref
    if not ref.endswith(".py"):
        raise SwarmError(f"unknown mission '{ref}' (choose from: {', '.join(MISSIONS)}, or give a mission's .py file)")
    return user_files.use("mission", ref, MISSIONS)


def known_missions() -> tuple[str, ...]:
    """The shipped missions and those from files used so far."""
    return (*MISSIONS, *user_files.given("mission"))


def mission_file(mission: str) -> Path | None:
    """The Python file a user's mission is defined in (None for a shipped mission)."""
    return user_files.file_of("mission", mission)


def behavior_files(table: Table) -> dict[str, Path]:
    """The behaviors of ``table``'s library that come from users' files, each one's file, in the library's order."""
    found = {str(b): user_files.file_of("behavior", str(b)) for b in table["library"]["behaviors"]}
    return {name: path for name, path in found.items() if path is not None}


def users_files(table: Table) -> list[tuple[str, Path]]:
    """The users' files every process of a run of ``table`` needs its own copy of, as ``(kind, path)``: its
    mission's, if it comes from a file, then its library's behaviors' that do."""
    mission = mission_file(table["mission"]["kind"])
    own = [("mission", mission)] if mission is not None else []
    return own + [("behavior", path) for path in behavior_files(table).values()]


def _files(mission: str) -> list[tuple[str, str]]:
    """The files of a mission's configuration, in the order they are merged: each one's name and text."""
    shipped = resources.files("swarm")
    where = [(name, shipped / "data" / name) for name in ("robot.toml", "library.toml", "learning.toml")]
    path = mission_file(mission)
    where.append(
        (str(path.with_suffix(".toml")), path.with_suffix(".toml"))
        if path
        else (f"{mission}.toml", shipped / "missions" / f"{mission}.toml")
    )
    try:
        return [(name, source.read_text("utf-8")) for name, source in where]
    except OSError as exc:
        raise SwarmError(f"cannot read the configuration of mission {mission}: {exc}") from None


@cache
def schema(mission: str) -> dict[str, Constant]:
    """Every constant's :class:`Constant` in ``mission``'s configuration, by ``section.key``, read from its
    files: the schema lives once, on each constant's own line, beside its default."""
    found: dict[str, Constant] = {}
    for name, text in _files(mission):
        section = ""
        for n, line in enumerate(text.splitlines(), 1):
            if line.startswith("["):
                section = line.strip("[] ")
                continue
            if not line.strip() or line.lstrip().startswith("#"):
                continue
            m = _LINE.match(line)
            if m is None:
                raise SwarmError(f"{name}:{n}: a constant without its range, choices or <names>: {line.strip()}")
            if m["choices"]:
                constant = Constant(choices=tuple(m["choices"].split("|")), reason=m["why"])
            elif m["low"] is not None:
                constant = Constant(float(m["low"]), float(m["high"]), reason=m["why"])
            else:
                constant = Constant(names=True, reason=m["why"])
            found[f"{section}.{m['key']}"] = constant
    return found


def section_spec(cls: type[S], table: Table, section: str) -> S:
    """The frozen dataclass ``cls`` of ``[section]``: each field the constant of its name, as the field's type
    (``int`` or ``float``; the ranges were checked when the table was)."""
    hints = get_type_hints(cls)
    values = table[section]
    return cls(**{f.name: hints[f.name](values[f.name]) for f in fields(cls)})  # type: ignore[call-arg, arg-type]


def _read_toml(text: str, where: str) -> Table:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SwarmError(f"{where}: not valid TOML ({exc})") from None


def defaults(mission: str) -> Table:
    """The default configuration of a mission: robot + library + learning + the mission's own file."""
    if mission not in known_missions():
        raise SwarmError(f"unknown mission '{mission}' (choose from: {', '.join(known_missions())})")
    table: Table = {}
    for name, text in _files(mission):
        for section, values in _read_toml(text, name).items():
            table.setdefault(section, {}).update(values)
    return table


def _same_type(default: Any, value: Any) -> bool:
    if isinstance(default, bool) or isinstance(value, bool):
        return isinstance(default, bool) and isinstance(value, bool)
    if isinstance(default, float):
        return isinstance(value, (int, float))
    if isinstance(default, list):
        return isinstance(value, list)
    return isinstance(value, type(default))


def _check_value(mission: str, path: str, value: Any) -> None:
    constant = schema(mission)[path]
    if constant.choices:
        if value not in constant.choices:
            raise SwarmError(f"config {path} = {value!r}: must be one of {', '.join(constant.choices)}")
        return
    items = value if isinstance(value, list) else [value]
    if constant.names:
        return  # names are checked against the library when it is built
    low, high = constant.low, constant.high
    for item in items:
        if isinstance(item, bool) or not isinstance(item, (int, float)):
            raise SwarmError(f"config {path}: {item!r} is not a number")
        if not math.isfinite(item) or not low <= item <= high:
            raise SwarmError(f"config {path} = {item!r}: out of range [{low:g}, {high:g}]")


def merge(base: Table, override: Table, where: str) -> Table:
    """Return ``base`` with the constants of ``override`` replaced, after checking each."""
    merged = copy.deepcopy(base)
    for section, values in override.items():
        if not isinstance(values, dict):
            raise SwarmError(f"{where}: '{section}' must be a [section] table")
        if section not in merged:
            raise SwarmError(f"{where}: unknown section [{section}] (known: {', '.join(sorted(merged))})")
        for key, value in values.items():
            path = f"{section}.{key}"
            if key not in merged[section]:
                raise SwarmError(f"{where}: unknown constant {path}")
            default = merged[section][key]
            if not _same_type(default, value):
                raise SwarmError(f"{where}: {path} must be {type(default).__name__}, got {type(value).__name__}")
            if isinstance(default, list) and path == "mission.goal" and len(value) != len(default):
                raise SwarmError(f"{where}: {path} must have {len(default)} entries")
            merged[section][key] = float(value) if isinstance(default, float) else value
    return merged


MAX_SWITCH_RULES = 10  # switching rules a behavior may be paired with (the Q-table grows with each)


def validate(table: Table) -> Table:
    """Check every constant's range and the relations between constants."""
    mission = table["mission"]["kind"]
    if mission not in known_missions():
        raise SwarmError(f"config mission.kind = {mission!r}: must be one of {', '.join(known_missions())}")
    for section, values in table.items():
        for key, value in values.items():
            _check_value(mission, f"{section}.{key}", value)
    arena, robot, lib = table["arena"], table["robot"], table["library"]
    if not (arena["x_min"] < arena["x_max"] and arena["y_min"] < arena["y_max"]):
        raise SwarmError("config arena: x_min < x_max and y_min < y_max are required")
    if lib["theta_min"] >= lib["theta_max"]:
        raise SwarmError("config library.theta_min must be below library.theta_max")
    if table["learning"]["q_init_low"] > table["learning"]["q_init_high"]:
        raise SwarmError("config learning.q_init_low must not exceed learning.q_init_high")
    if table["barrier"]["gain"] * robot["time_step"] > 1.0 or table["barrier"]["wall_gain"] * robot["time_step"] > 1.0:
        raise SwarmError("config barrier gains times robot.time_step must be <= 1 (discrete-time safety)")
    scales = table["learning"]["switch_scales"]
    if not 1 <= len(scales) <= MAX_SWITCH_RULES or len(set(scales)) != len(scales):
        raise SwarmError(
            f"config learning.switch_scales must be 1 to {MAX_SWITCH_RULES} different scales of ε, got {scales}"
        )
    bins = table["mission"].get("state_bins")
    if bins is not None and (len(bins) == 0 or any(b >= a for b, a in zip(bins, bins[1:]))):
        raise SwarmError("config mission.state_bins must be a non-empty increasing list")
    return table


def load(
    mission: str, config_file: Path | None = None, robots: int | None = None, behaviors: tuple[str, ...] = ()
) -> Table:
    """The validated configuration of ``mission`` (a name or a mission's file, :func:`use_mission`), with a user's
    file and robot count applied, and ``behaviors`` (names; users' files, :func:`swarm.behaviors.use_behavior`) in
    its library after the ones it names already — a behavior it names keeps its place there."""
    mission = use_mission(mission)
    table = defaults(mission)
    if config_file is not None:
        try:
            text = Path(config_file).read_text("utf-8")
        except OSError as exc:
            raise SwarmError(f"cannot read config {config_file}: {exc.strerror}") from None
        table = merge(table, _read_toml(text, str(config_file)), str(config_file))
    library = table["library"]["behaviors"]
    table["library"]["behaviors"] = [*library, *(b for b in behaviors if b not in library)]
    if table["mission"]["kind"] != mission:
        raise SwarmError(f"config mission.kind is '{table['mission']['kind']}' but the mission is '{mission}'")
    if robots is not None:
        table["mission"]["robots"] = robots
    team = schema(mission)["mission.robots"]  # the team sizes the rules that grow with N hold (docs/model.md)
    if not team.low <= table["mission"]["robots"] <= team.high:
        raise SwarmError(
            f"--robots must be between {team.low:g} and {team.high:g} (the arena grows to hold the team up to "
            f"{team.high:g}), got {table['mission']['robots']}"
        )
    hold_team(table)
    hold_box(table)
    return validate(table)


def smallest_circumradius(table: Table) -> float:
    """The circumradius of the team's smallest polygon, of side θ_min: its smallest formation, and the radius of
    its smallest cyclic-pursuit ring."""
    return table["library"]["theta_min"] / (2.0 * math.sin(math.pi / table["mission"]["robots"]))


def arena_scale(table: Table) -> float:
    """How much the arena must grow to hold the team (1: not at all); see :func:`hold_team`."""
    return max(1.0, smallest_circumradius(table) / table["library"]["circumradius_max"])


def hold_box(table: Table) -> None:
    """A ring of the team's smallest side holds the box (box, search): the one rule by which the contact distance
    grows with N (docs/model.md).

    A box is carried while the nearest robot is within the contact distance, and a small ring carries it by
    enclosing it; but ``N`` robots at least θ_min apart make a ring of radius θ_min / (2 sin(π/N)) at the least —
    0.17 m at 5 robots, 0.26 m at 8, past the 0.2 m contact distance from 7 on, where no ring can hold the box.
    So the contact distance is at least ``mission.contact_margin`` times that radius, and a search's sensing
    radius at least the contact distance. Idempotent, like :func:`hold_team`."""
    mission = table["mission"]
    if "contact_margin" not in mission:
        return
    mission["contact_distance"] = max(
        mission["contact_distance"], mission["contact_margin"] * smallest_circumradius(table)
    )
    if "sensing_radius" in mission:
        mission["sensing_radius"] = max(mission["sensing_radius"], mission["contact_distance"])


def hold_team(table: Table) -> None:
    """The arena holds the team: the one rule by which it grows with N (docs/model.md).

    The library's formations are polygons of side θ ≥ θ_min, and ``library.circumradius_max``
    is the room the arena gives one. Up to the team whose smallest polygon fits that room
    (21 robots in the Robotarium's 3.2 m × 2 m) nothing changes; past it the arena and the
    room grow by the same factor about the arena's centre, its aspect kept: the smallest
    formation of the team fits as it does at 21, and random starts keep their spacing.
    """
    scale = arena_scale(table)
    if scale <= 1.0 + 1e-9:  # a table already grown (the run's, read back by another process) stays as it is
        return
    arena, lib = table["arena"], table["library"]
    for lo, hi in (("x_min", "x_max"), ("y_min", "y_max")):
        middle = 0.5 * (arena[lo] + arena[hi])
        arena[lo], arena[hi] = middle + scale * (arena[lo] - middle), middle + scale * (arena[hi] - middle)
    lib["circumradius_max"] *= scale
    lib["led_circumradius_max"] *= scale
