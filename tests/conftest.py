"""Shared fixtures: models built from the shipped configuration."""

from __future__ import annotations

import numpy as np
import pytest

from swarm import config
from swarm.model import Model


def make_model(mission: str = "convoy", robots: int | None = None, **overrides: float) -> Model:
    """A model of ``mission``; ``overrides`` as ``section__key=value``."""
    table = config.load(mission, robots=robots)
    for name, value in overrides.items():
        section, key = name.split("__")
        table = config.merge(table, {section: {key: value}}, "test")
    return Model.from_config(config.validate(table))


@pytest.fixture(scope="session")
def convoy() -> Model:
    return make_model("convoy")


@pytest.fixture(scope="session")
def box() -> Model:
    return make_model("box")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
