"""The policies shipped with the missions: what `swarm up` and `swarm eval` use instead of training first, when
the run is the one they were trained for."""

from __future__ import annotations

import numpy as np
import pytest

from swarm import config, policy_file
from swarm.model import Model
from swarm.training import train

MISSIONS = ["convoy", "box", "search"]


@pytest.mark.parametrize("mission", MISSIONS)
def test_a_shipped_policy_serves_only_the_run_it_was_trained_for(mission):
    model = Model.from_config(config.load(mission))
    shipped = policy_file.shipped(model)
    assert shipped is not None, f"{policy_file.shipped_path(mission)}: missing, or not for the default configuration"
    assert shipped.seed == 0 and shipped.episodes == model.learning.episodes and shipped.table == model.table
    assert policy_file.shipped(model, model.learning.episodes + 1) is None  # other training episodes
    assert policy_file.shipped(Model.from_config(config.load(mission, robots=model.n + 1))) is None  # another team
    other = config.load(mission)
    other["tuning"]["rate"] = float(other["tuning"]["rate"]) * 0.5  # one figure of the configuration
    assert policy_file.shipped(Model.from_config(config.validate(other))) is None


@pytest.mark.claims
@pytest.mark.parametrize("mission", MISSIONS)
def test_the_shipped_policy_is_the_one_swarm_train_makes(mission):
    """Trained again from nothing, the table is the shipped one to the last bit: it cannot go stale."""
    model = Model.from_config(config.load(mission))
    shipped = policy_file.shipped(model)
    assert shipped is not None
    trained, _ = train(model, seed=0)
    assert np.array_equal(trained.q, shipped.policy.q), f"`swarm train --mission {mission}` makes another table now"
    assert np.array_equal(trained.store.theta, shipped.policy.store.theta)
    assert np.array_equal(trained.store.phi, shipped.policy.store.phi)
