"""The policies shipped with the missions: what `swarm up` and `swarm eval` use instead of training first, when
the run is the one they were trained for."""

from __future__ import annotations

import os
import subprocess
import sys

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


def _numpy_avx512() -> list[str]:
    """The AVX-512 features numpy dispatches to on this machine (none on a machine without them)."""
    from numpy._core import _multiarray_umath as umath

    found = [f for f in umath.__cpu_dispatch__ if umath.__cpu_features__.get(f)]
    return [f for f in found if "AVX512" in f or f == "X86_V4"]


def test_training_makes_the_same_table_with_numpy_on_avx512_as_on_avx2(tmp_path):
    """A shipped table must come out of `swarm train` on an AVX-512 CPU as on the AVX2 one it was made on: numpy's
    AVX-512 power, exp and log differ from libm's in the last bit (the decay of ε and α took one), so a run trained
    with numpy's AVX-512 held off, in a process of its own, gives this process's table to the last bit. (Below
    AVX2, numpy's reductions round otherwise: a CPU without it makes tables a few bits off.)"""
    features = _numpy_avx512()
    if not features:
        pytest.skip("numpy has no AVX-512 to dispatch to on this CPU: nothing to hold off")
    out = tmp_path / "box.policy.json"
    env = {**os.environ, "NPY_DISABLE_CPU_FEATURES": " ".join(features)}
    command = [sys.executable, "-m", "swarm", "train", "--mission", "box", "--episodes", "200", "--out", str(out)]
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr
    model = Model.from_config(config.load("box"))
    baseline, _ = policy_file.load(out, "box")
    trained, _ = train(model, episodes=200, seed=0)
    assert np.array_equal(trained.q, baseline.policy.q)
    assert np.array_equal(trained.store.theta, baseline.policy.store.theta)
    assert np.array_equal(trained.store.phi, baseline.policy.store.phi)
