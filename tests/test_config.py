"""Mission and robot files: every constant has a reason and a range; overrides are checked."""

from __future__ import annotations

import re
from importlib import resources

import numpy as np
import pytest

from swarm import config
from swarm.errors import SwarmError
from swarm.model import Model

SHIPPED = [
    "data/robot.toml",
    "data/library.toml",
    "data/learning.toml",
    *(f"missions/{mission}.toml" for mission in config.MISSIONS),
]


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_constant_has_a_one_line_reason(name):
    text = (resources.files("swarm") / name).read_text("utf-8")
    constants = [line for line in text.splitlines() if re.match(r"^\w+\s*=", line)]
    assert constants
    for line in constants:
        assert "#" in line and len(line.split("#", 1)[1].strip()) > 5 or _reason_above(text, line), line


def _reason_above(text: str, line: str) -> bool:
    lines = text.splitlines()
    i = lines.index(line)
    return i > 0 and lines[i - 1].startswith("#")


@pytest.mark.parametrize("mission", config.MISSIONS)
def test_the_schema_is_every_shipped_constant_with_its_range_and_reason(mission):
    """Each constant of a mission's configuration has, on its own line, its range (numbers), choices (text) or
    <names>, and the reason for its default: the schema (config.schema) is read from there, and only from there."""
    schema, table = config.schema(mission), config.defaults(mission)
    paths = {f"{section}.{key}" for section, values in table.items() for key in values}
    assert paths == set(schema)
    for path, constant in schema.items():
        value = table[path.split(".")[0]][path.split(".")[1]]
        assert len(constant.reason) > 5, path
        if isinstance(value, str):
            assert value in constant.choices, path
        elif not constant.names:
            items = value if isinstance(value, list) else [value]
            assert all(constant.low <= v <= constant.high for v in items), path  # the default is in its range


def test_a_range_read_from_its_line_is_enforced(tmp_path):
    low, high = config.schema("box")["barrier.gain"].low, config.schema("box")["barrier.gain"].high
    override = tmp_path / "c.toml"
    override.write_text(f"[barrier]\ngain = {high * 2}\n")
    with pytest.raises(SwarmError, match=rf"config barrier.gain = {high * 2!r}: out of range \[{low:g}, {high:g}\]"):
        config.load("box", override)


def test_override_changes_the_model(tmp_path):
    override = tmp_path / "c.toml"
    override.write_text('[mission]\nstandoff = 0.3\n[library]\nparameter_sets = "paper"\n')
    model = Model.from_config(config.load("convoy", override))
    assert model.mission.standoff == 0.3
    assert np.all(model.library.theta_lo == 0.05) and np.all(model.library.theta_hi == 1.1)
    assert model.library.phi_lo == -1 - 1j and model.library.phi_hi == 1 + 1j


def test_fitted_parameter_sets_follow_the_team_size():
    five = Model.from_config(config.load("box"))
    lib = five.library
    assert np.all(lib.theta_lo == 0.27)
    led = lib.index("formation_with_leader")  # hangs from its leader: a diameter of room, not a radius
    assert lib.theta_hi[led] == pytest.approx(0.9 * 0.5877852522924731)  # 0.53 for N = 5
    others = np.arange(len(lib.behaviors)) != led
    assert lib.theta_hi[others] == pytest.approx(1.4 * 0.5877852522924731)  # 0.82 for N = 5
    assert lib.phi_lo == -1.5 - 0.9j and lib.phi_hi == 1.5 + 0.9j
    three = Model.from_config(config.load("box", robots=3))
    assert three.library.theta_hi[others] == pytest.approx(1.1)


@pytest.mark.parametrize(
    "mission,text,expected",
    [
        ("convoy", "[mission]\nstandoff = 5.0\n", "standoff + mission.wall_clearance"),
        ("box", "[library]\nphi_margin = 1.5\n", "library.phi_margin"),
        ("box", "[arena]\nstart_margin = 1.0\n", "arena.start_margin"),
        ("box", "[mission]\nbox_start_min_distance = 9.0\n", "box_start_min_distance"),
    ],
)
def test_constants_that_leave_no_room_are_refused(tmp_path, mission, text, expected):
    bad = tmp_path / "c.toml"
    bad.write_text(text)
    with pytest.raises(SwarmError, match=expected.replace("+", r"\+")):
        Model.from_config(config.load(mission, bad))


def test_relations_between_constants_are_checked(tmp_path):
    bad = tmp_path / "c.toml"
    bad.write_text("[barrier]\ngain = 40.0\n")
    with pytest.raises(SwarmError, match="time_step must be <= 1"):
        config.load("box", bad)
    bad.write_text("[mission]\nstate_bins = [0.5, 0.2]\n")
    with pytest.raises(SwarmError, match="increasing"):
        config.load("convoy", bad)
    bad.write_text('[mission]\nkind = "box"\n')
    with pytest.raises(SwarmError, match="mission is 'convoy'"):
        config.load("convoy", bad)


@pytest.mark.parametrize("mission", ["convoy", "box"])
def test_the_arena_holds_the_team(mission):
    """Up to 16 robots the Robotarium's 3.2 m × 2 m, bit for bit; past it the arena grows about its centre, aspect
    kept, just enough for the team's smallest polygon (side θ_min) to fit the room a formation is given."""
    shipped = config.defaults(mission)["arena"]
    for n in (2, 5, 16):
        assert config.load(mission, robots=n)["arena"] == shipped
    previous = 3.2
    for n in (17, 50, 100):
        table = config.load(mission, robots=n)
        arena, lib = table["arena"], table["library"]
        width, height = arena["x_max"] - arena["x_min"], arena["y_max"] - arena["y_min"]
        assert width > previous and width / height == pytest.approx(1.6)
        assert arena["x_min"] + arena["x_max"] == pytest.approx(0.0) and arena["y_min"] + arena["y_max"] == 0.0
        smallest = lib["theta_min"] / (2 * np.sin(np.pi / n))
        assert smallest == pytest.approx(lib["circumradius_max"])  # just fits, as at 16 it nearly does
        assert lib["circumradius_max"] / height == pytest.approx(0.7 / 2.0)  # the room grew with the arena
        previous = width
        Model.from_config(table)  # random starts fit: no "do not fit" refusal
        # Read back by another process (the run's table), it stays as it is: the rule applies once.
        again = config.validate(config.merge(config.defaults(mission), table, "the run"))
        config.hold_team(again)
        assert again["arena"] == arena


@pytest.mark.parametrize("mission", ["box", "search"])
def test_a_ring_of_the_smallest_side_holds_the_box_at_every_team_size(mission):
    """Up to 3 robots the contact distance is the configured 0.2 m; past it at least 1.1 × the radius of the
    team's smallest ring (θ_min its side), so a ring can still enclose the box; a search senses at least that far.
    The rule applies once: the run's table read back stays as it is."""
    for n in (2, 3):
        assert config.load(mission, robots=n)["mission"]["contact_distance"] == 0.2
    for n in (4, 5, 7, 8, 10):
        table = config.load(mission, robots=n)
        ring = table["library"]["theta_min"] / (2 * np.sin(np.pi / n))
        assert table["mission"]["contact_distance"] == pytest.approx(1.1 * ring) and 1.1 * ring > 0.2
        if mission == "search":
            assert table["mission"]["sensing_radius"] >= table["mission"]["contact_distance"]
        again = config.validate(config.merge(config.defaults(mission), table, "the run"))
        config.hold_box(again)
        assert again["mission"] == table["mission"]
    assert "contact_distance" not in config.load("convoy", robots=8)["mission"]
