"""The policy file round-trips exactly and is written atomically."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import make_model
from swarm import policy_file
from swarm.errors import SwarmError
from swarm.policy_file import PolicyFile
from swarm.training import train


def test_round_trip(tmp_path):
    model = make_model("box")
    trained, _ = train(model, episodes=12, seed=3, actors=6)
    path = tmp_path / "sub" / "box.json"
    policy_file.save(path, PolicyFile("box", model.table, trained, 3, 12), model)
    loaded, again = policy_file.load(path, "box")
    assert np.array_equal(loaded.policy.q, trained.q)
    assert np.array_equal(loaded.policy.store.theta, trained.store.theta)
    assert np.array_equal(loaded.policy.store.phi, trained.store.phi)
    assert loaded.seed == 3 and loaded.episodes == 12 and again.n == model.n
    assert [p.name for p in path.parent.iterdir()] == ["box.json"]  # no temporary file left


def test_overwrite_is_all_or_nothing(tmp_path):
    path = tmp_path / "p.json"
    path.write_text("old")
    policy_file.write_atomic(path, "new")
    assert path.read_text() == "new"
    with pytest.raises(TypeError):  # the write fails half-way: the old file must survive, no temp left
        policy_file.write_atomic(path, 42)  # type: ignore[arg-type]
    assert path.read_text() == "new"
    assert [p.name for p in tmp_path.iterdir()] == ["p.json"]


def test_theta_outside_its_set_is_refused(tmp_path):
    model = make_model("convoy")
    trained, _ = train(model, episodes=4, seed=0, actors=4)
    path = tmp_path / "p.json"
    policy_file.save(path, PolicyFile("convoy", model.table, trained, 0, 4), model)
    data = json.loads(path.read_text())
    data["theta"][0] = 5.0
    path.write_text(json.dumps(data))
    with pytest.raises(SwarmError, match=r"'theta' of static_formation \(5\) lies outside its Θ = \[0.27, "):
        policy_file.load(path)


@pytest.mark.parametrize("seed", [-1, 2**63])
def test_a_seed_out_of_range_is_refused(seed, tmp_path):
    """A seed is a count (issue 12: a negative one used to load, `math.isfinite` of an int being true)."""
    model = make_model("convoy")
    trained, _ = train(model, episodes=4, seed=0, actors=4)
    path = tmp_path / "p.json"
    policy_file.save(path, PolicyFile("convoy", model.table, trained, 0, 4), model)
    data = json.loads(path.read_text())
    data["seed"] = seed
    path.write_text(json.dumps(data))
    with pytest.raises(SwarmError, match="bad 'seed'"):
        policy_file.load(path)


def test_a_checkpoint_has_one_learner_at_a_time(tmp_path):
    path = tmp_path / "learned.json"
    with policy_file.learner_lock(path):
        assert policy_file.lock_path(path).read_text().strip() == str(__import__("os").getpid())
        with pytest.raises(SwarmError, match="being written by another learner"):
            with policy_file.learner_lock(path):  # a second open file description: refused, as another process is
                pass
    assert not policy_file.lock_path(path).exists()
    with policy_file.learner_lock(path):  # free again
        pass


@pytest.mark.parametrize("command", ["train", "checkpoint"])
def test_a_full_disk_is_one_line_and_the_file_there_is_kept(tmp_path, command):
    """A checkpoint's filesystem full: a traceback (`OSError: [Errno 28]`, policy_file.py). The disk here is
    made full for the command alone by the kernel's file-size limit (RLIMIT_FSIZE: every write past 1 kB fails,
    EFBIG, as a full disk fails them with ENOSPC; no root, no mount): one line, exit 2, the old file whole."""
    import subprocess
    import sys

    old = tmp_path / "p.json"
    old.write_text("the previous checkpoint\n")
    run = {
        "train": "main(['train', '--mission', 'box', '--episodes', '1', '--out', 'p.json', '--force'])",
        "checkpoint": "from swarm import policy_file\nwith policy_file.learner_lock(Path('p.json')):\n"
        "    policy_file.write_atomic(Path('p.json'), 'x' * 5000)",
    }[command]
    code = (
        "import resource, signal, sys\nfrom pathlib import Path\nfrom swarm.cli import main\n"
        "from swarm.errors import SwarmError\n"
        "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\nresource.setrlimit(resource.RLIMIT_FSIZE, (1000, 1000))\n"
        "try:\n" + "".join(f"    {line}\n" for line in run.splitlines()) + "except SwarmError as exc:\n"
        "    print(f'swarm: error: {exc}', file=sys.stderr)\n    sys.exit(2)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 2, done.stderr
    last = done.stderr.strip().splitlines()[-1]
    assert last == "swarm: error: cannot write p.json: File too large (what was there is kept)", done.stderr
    assert "Traceback" not in done.stderr
    assert old.read_text() == "the previous checkpoint\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.json"]  # no temporary file, no lock left
