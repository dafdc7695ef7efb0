"""Mission and robot constants: shipped TOML files, merged and validated.

A configuration is the robot file, the behavior library file and one mission
file merged into a single table of sections. A user's ``--config FILE`` may
override any constant of it; each override must name a known section and key,
keep the default's type and fall in the constant's range (:data:`RANGES`).
"""

from __future__ import annotations

import copy
import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from swarm.errors import SwarmError

MISSIONS = ("convoy", "box")

Table = dict[str, dict[str, Any]]

# Allowed range of every numeric constant, inclusive: (section.key) -> (low, high).
RANGES: dict[str, tuple[float, float]] = {
    "robot.diameter": (0.01, 1.0),
    "robot.wheel_radius": (0.001, 0.5),
    "robot.axle_length": (0.01, 1.0),
    "robot.max_linear_speed": (0.01, 5.0),
    "robot.max_wheel_speed": (0.1, 1000.0),
    "robot.projection_distance": (0.001, 0.5),
    "robot.time_step": (0.001, 1.0),
    "arena.x_min": (-100.0, 0.0),
    "arena.x_max": (0.0, 100.0),
    "arena.y_min": (-100.0, 0.0),
    "arena.y_max": (0.0, 100.0),
    "arena.start_margin": (0.0, 1.0),
    "barrier.safety_distance": (0.0, 2.0),
    "barrier.gain": (0.0, 1000.0),
    "barrier.wall_gain": (0.0, 1000.0),
    "barrier.sensing_range": (0.0, 100.0),
    "barrier.start_separation": (0.0, 2.0),
    "barrier.steering_passes": (0, 10),
    "barrier.right_hand": (0.0, 10.0),
    "library.leader": (0, 1000),
    "library.leader_gain": (0.0, 100.0),
    "library.phi_margin": (0.0, 10.0),
    "library.theta_min": (0.001, 10.0),
    "library.theta_max": (0.001, 10.0),
    "library.circumradius_max": (0.01, 10.0),
    "cyclic_pursuit.radial_gain": (0.0, 100.0),
    "cyclic_pursuit.angular_gain": (0.0, 100.0),
    "cyclic_pursuit.rotation": (-2.0, 2.0),
    "switching.energy_threshold": (1e-12, 100.0),
    "switching.dwell_limit": (0.001, 1e6),
    "switching.min_dwell": (0.0, 1e6),
    "mission.robots": (2, 1000),
    "mission.duration": (0.1, 1e6),
    "mission.standoff": (0.01, 10.0),
    "mission.target_speed": (0.0, 10.0),
    "mission.target_noise": (0.0, 10.0),
    "mission.wall_clearance": (0.0, 10.0),
    "mission.state_bins": (0.0, 100.0),
    "mission.contact_distance": (0.0, 10.0),
    "mission.goal": (-100.0, 100.0),
    "mission.goal_tolerance": (0.001, 10.0),
    "mission.kappa": (0.0, 1000.0),
    "mission.near_goal": (0.0, 100.0),
    "mission.box_start_min_distance": (0.0, 100.0),
    "learning.episodes": (1, 10_000_000),
    "learning.actors": (1, 100_000),
    "learning.alpha": (0.0, 1.0),
    "learning.alpha_end": (0.0, 1.0),
    "learning.gamma": (0.0, 1.0),
    "learning.epsilon_start": (0.0, 1.0),
    "learning.epsilon_end": (0.0, 1.0),
    "learning.q_init_low": (-1e9, 1e9),
    "learning.q_init_high": (-1e9, 1e9),
    "tuning.rate": (0.0, 1000.0),
    "tuning.centroid_weight": (0.0, 1000.0),
    "tuning.spread_weight": (0.0, 1000.0),
    "tuning.theta_weight": (0.0, 1000.0),
    "emulator.lockstep_timeout": (0.1, 3600.0),
    "emulator.startup_timeout": (0.1, 3600.0),
    "emulator.command_timeout": (0.01, 60.0),
    "emulator.state_max_age": (0.01, 60.0),
    "emulator.status_rate": (0.1, 100.0),
    "emulator.late_tolerance": (0.0, 10.0),
    "emulator.resend_after": (0.01, 60.0),
}

# String constants and the values they may take.
CHOICES: dict[str, tuple[str, ...]] = {"library.parameter_sets": ("fitted", "paper"), "mission.kind": MISSIONS}


def _read_toml(text: str, where: str) -> Table:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SwarmError(f"{where}: not valid TOML ({exc})") from None


def _shipped(name: str) -> Table:
    return _read_toml((resources.files("swarm") / "data" / name).read_text("utf-8"), name)


def defaults(mission: str) -> Table:
    """The shipped configuration of a mission: robot + library + mission file."""
    if mission not in MISSIONS:
        raise SwarmError(f"unknown mission '{mission}' (choose from: {', '.join(MISSIONS)})")
    table: Table = {}
    for name in ("robot.toml", "library.toml", f"missions/{mission}.toml"):
        for section, values in _shipped(name).items():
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


def _check_value(path: str, value: Any) -> None:
    if path in CHOICES:
        if value not in CHOICES[path]:
            raise SwarmError(f"config {path} = {value!r}: must be one of {', '.join(CHOICES[path])}")
        return
    items = value if isinstance(value, list) else [value]
    if path == "library.behaviors":
        return  # names are checked against the library when it is built
    low, high = RANGES[path]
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


def validate(table: Table) -> Table:
    """Check every constant's range and the relations between constants."""
    for section, values in table.items():
        for key, value in values.items():
            _check_value(f"{section}.{key}", value)
    arena, robot, lib = table["arena"], table["robot"], table["library"]
    if not (arena["x_min"] < arena["x_max"] and arena["y_min"] < arena["y_max"]):
        raise SwarmError("config arena: x_min < x_max and y_min < y_max are required")
    if lib["theta_min"] >= lib["theta_max"]:
        raise SwarmError("config library.theta_min must be below library.theta_max")
    if table["learning"]["q_init_low"] > table["learning"]["q_init_high"]:
        raise SwarmError("config learning.q_init_low must not exceed learning.q_init_high")
    if table["barrier"]["gain"] * robot["time_step"] > 1.0 or table["barrier"]["wall_gain"] * robot["time_step"] > 1.0:
        raise SwarmError("config barrier gains times robot.time_step must be <= 1 (discrete-time safety)")
    bins = table["mission"].get("state_bins")
    if bins is not None and (len(bins) == 0 or any(b >= a for b, a in zip(bins, bins[1:]))):
        raise SwarmError("config mission.state_bins must be a non-empty increasing list")
    return table


def load(mission: str, config_file: Path | None = None, robots: int | None = None) -> Table:
    """The validated configuration of ``mission``, with a user's file and robot count applied."""
    table = defaults(mission)
    if config_file is not None:
        try:
            text = Path(config_file).read_text("utf-8")
        except OSError as exc:
            raise SwarmError(f"cannot read config {config_file}: {exc.strerror}") from None
        table = merge(table, _read_toml(text, str(config_file)), str(config_file))
    if table["mission"]["kind"] != mission:
        raise SwarmError(f"config mission.kind is '{table['mission']['kind']}' but the mission is '{mission}'")
    if robots is not None:
        table["mission"]["robots"] = robots
    if table["mission"]["robots"] < 2:
        raise SwarmError(f"--robots must be at least 2, got {table['mission']['robots']}")
    return validate(table)
