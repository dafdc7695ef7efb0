"""A behavior in one Python file (issue 32): examples/behaviors/wedge.py, which the library does not have, joins a
mission's library through `swarm train`, `swarm eval`, `swarm up` (every process loads its own copy, matched by its
hash) and the Gymnasium environments; a bad file is one line before any work."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import swarm.envs  # noqa: F401  (registers the ids)
from conftest import QUICK_SEED, Children, assert_refused, assert_the_engines_episode, made_once, swarm_here
from swarm import config, user_files, wire
from swarm.behaviors import make_behavior, use_behavior
from swarm.errors import SwarmError
from swarm.model import Model
from swarm.net.session import Keys, ZenohOptions, free_tcp_port
from swarm.run import RunSpec

WEDGE = Path(__file__).resolve().parent.parent / "examples" / "behaviors" / "wedge.py"
SWARM = [sys.executable, "-P", "-m", "swarm"]  # the installed package, as a user runs it


def run_swarm(*args: str, cwd: Path, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*SWARM, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL
    )


@pytest.fixture(scope="session")
def wedged(shared_dir) -> Path:
    """Where a box policy trained with the wedge lies, trained through the CLI (once per test run). The example's
    own path throughout: a process knows one file by a behavior's name, and the tests' own process loads it too."""
    with made_once(shared_dir, "wedge") as where:
        if where is not None:
            args = ("train", "--mission", "box", "--behavior", str(WEDGE), "--episodes", "300", "--seed", "1")
            done = run_swarm(*args, "--out", "wedge.policy.json", cwd=where)
            assert done.returncode == 0, done.stderr
    return shared_dir / "wedge"


def test_the_wedge_is_a_checked_behavior_for_every_team_size():
    """Its energy is zero on its own template at every θ: a V with its point at slot 0, led, rigid."""
    name = use_behavior(str(WEDGE))
    assert name == "wedge" and user_files.file_of("behavior", "wedge") == WEDGE
    for n in range(2, 21):
        b = make_behavior("wedge", n, 1.0)
        assert b.adjacency.shape == (n, n) and b.led and b.leader_gain[0] == 1.0 and not b.leader_gain[1:].any()
        distances = np.abs(b.template[:, None] - b.template[None, :])
        assert np.allclose(b.lengths[b.adjacency > 0], distances[b.adjacency > 0])
        assert b.theta is not None and 0.27 == b.theta[0] <= b.theta[1]


@pytest.mark.claims
@pytest.mark.parametrize("robots", [5, 8])
def test_the_wedge_converges_from_random_starts_as_the_librarys_behaviors_do(robots):
    """SPEC's 95 % of random starts at every θ across its Θ (the library's own test, tests/test_convergence.py)."""
    from test_convergence import TARGET, convergence_rates

    use_behavior(str(WEDGE))
    table = config.load("convoy", robots=robots, behaviors=("wedge",))
    model = Model.from_config(config.validate(config.merge(table, {"mission": {"duration": 31.0}}, "test")))
    rates = convergence_rates(model, model.library.index("wedge"))
    print(f"wedge, {robots} robots: converged in " + ", ".join(f"{100 * r:.1f} %" for r in rates) + " of starts")
    assert min(rates) >= TARGET, rates


@pytest.mark.process
def test_a_policy_trained_with_the_wedge_names_its_file_and_evaluates_it(wedged):
    data = json.loads((wedged / "wedge.policy.json").read_text())
    assert data["behaviors"][-1] == "wedge" and data["behavior_files"] == [str(WEDGE)]
    assert data["config"]["library"]["behaviors"][-1] == "wedge"
    done = run_swarm("eval", "--policy", "wedge.policy.json", "--episodes", "3", "--json", cwd=wedged)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert {"single:wedge", "single:wedge:tuned"} <= set(report["policies"])


@pytest.mark.process
def test_the_wedge_runs_in_swarm_up_each_process_its_own_copy_as_the_engine_does(wedged, tmp_path):
    """`swarm up --policy` finds the behavior's file from the policy and hands it to every process, which loads its
    own copy: the lockstep episode is the engine's, tick for tick."""
    record = tmp_path / "run.jsonl"
    done = run_swarm(
        "up", "--policy", str(wedged / "wedge.policy.json"), "--episodes", "1", "--clock", "lockstep",
        "--seed", str(QUICK_SEED), "--record", str(record), "--json", cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout.strip().splitlines()[-1])["episodes"] == 1
    assert_the_engines_episode(record, wedged / "wedge.policy.json", QUICK_SEED)


def test_the_wedge_is_in_the_gymnasium_environments_library():
    env = gym.make("swarm/Box-v0", behaviors=[str(WEDGE)])
    check_env(env.unwrapped)
    library = env.unwrapped.model.library
    assert library.names[-1] == "wedge" and env.action_space == gym.spaces.Discrete(len(library.names))
    env.reset(seed=0)
    _, reward, *_ = env.step(library.index("wedge"))
    assert np.isfinite(reward)
    vector = gym.make_vec("swarm/Box-v0", num_envs=2, vectorization_mode="vector_entry_point", behaviors=[str(WEDGE)])
    assert vector.single_action_space == env.action_space


WEDGE_CODE = WEDGE.read_text()


def _as(name: str, old: str = "", new: str = "") -> str:
    """The example's code as behavior ``name``'s, with ``old`` replaced by ``new``."""
    code = WEDGE_CODE.replace('name="wedge"', f'name="{name}"')
    assert old in code
    return code.replace(old, new) if old else code


@pytest.mark.parametrize(
    "name, code, message",
    [
        ("bare", "x = 1\n", "it must set BEHAVIOR to a function (n, leader_gain) -> swarm.behaviors.Behavior"),
        ("broken", "def (:\n", "SyntaxError"),
        ("sweep", _as("sweep"), "'sweep' cannot name a behavior"),
        ("misnamed", WEDGE_CODE, "its behavior is named 'wedge', not the file's 'misnamed'"),
        ("apart", _as("apart", "adjacency = graphs.complete(n)", "adjacency = np.zeros((n, n))"),
         "its graph is not connected"),
        ("lopsided", _as("lopsided", "adjacency = graphs.complete(n)", "adjacency = np.triu(graphs.complete(n))"),
         "its adjacency must be symmetric"),
        ("short", _as("short", "template=shape,", "template=shape[1:],"), "its template has shape"),
        ("raising", _as("raising", "shape = template(n)", "shape = template(n) + {}"), "TypeError"),
        ("upside", _as("upside", "theta=(THETA_MIN, theta_max)", "theta=(0.5, 0.1)"), "its theta (0.5, 0.1)"),
        ("numbers", _as("numbers", "BEHAVIOR = wedge", "BEHAVIOR = lambda n, k: 3"),
         "gave 3, not a swarm.behaviors.Behavior"),
    ],
    ids=["no BEHAVIOR", "not Python", "a shipped name", "misnamed", "disconnected", "asymmetric", "a short template",
         "raises", "a bad Θ", "not a Behavior"],
)  # fmt: skip
def test_a_bad_behavior_file_is_a_one_line_error_before_any_work(tmp_path, name, code, message):
    path = tmp_path / f"{name}.py"
    path.write_text(code)
    line = assert_refused(
        swarm_here("train", "--mission", "box", "--behavior", str(path), "--episodes", "1", cwd=tmp_path), message
    )
    assert f"behavior file {path}" in line, line
    assert not list(tmp_path.glob("*.json"))


def test_a_behavior_file_that_is_not_there_or_not_python_or_never_finishes_is_one_line(tmp_path, monkeypatch):
    from swarm.launcher import user_code

    assert_refused(swarm_here("train", "--mission", "box", "--behavior", "nowhere.py", cwd=tmp_path), "no such file")
    (tmp_path / "wedge.txt").write_text(WEDGE_CODE)
    assert_refused(swarm_here("eval", "--mission", "box", "--behavior", "wedge.txt", cwd=tmp_path), "a behavior's .py")
    monkeypatch.setattr(user_code, "IMPORT_TIMEOUT", 1.0)
    (tmp_path / "spinning.py").write_text("while True:\n    pass\n")
    for command in (["train", "--mission", "box"], ["up", "--mission", "box", "--json"]):
        line = assert_refused(swarm_here(*command, "--behavior", "spinning.py", cwd=tmp_path), "spinning.py")
        assert line.endswith("importing it did not finish within 1 s"), line


def test_a_policy_trained_without_a_behavior_refuses_it(tmp_path, policies):
    use_behavior(str(WEDGE))
    line = assert_refused(
        swarm_here("eval", "--policy", str(policies["box"]), "--behavior", str(WEDGE), cwd=tmp_path), "--behavior"
    )
    assert "was trained without it" in line


def _wedged_run() -> RunSpec:
    use_behavior(str(WEDGE))
    return RunSpec(config.load("box", behaviors=("wedge",)), episodes=1, clock="lockstep")


def test_a_run_with_a_behavior_from_a_file_names_it_by_hash_and_never_by_omission():
    spec = _wedged_run()
    assert RunSpec.decode(spec.encode()) == spec  # this process has the same copy
    msg = wire.decode("run", spec.encode(), wire.Context(0))
    assert msg["behavior_files"] == ["wedge.py"] and msg["behavior_hashes"] == [user_files.digest("behavior", "wedge")]
    silent = wire.encode("run", **{**msg, "behavior_files": [], "behavior_hashes": []})
    with pytest.raises(SwarmError, match="does not say behavior 'wedge' comes from a file"):
        RunSpec.decode(silent)  # its copy here would go unchecked


@pytest.mark.process
def test_a_robot_joins_a_run_with_a_behavior_from_a_file_only_with_its_own_same_copy(tmp_path):
    """Without its copy, or with a copy that differs, a robot process refuses in one line (exit 2): no file is loaded
    because the network named it."""
    payload = _wedged_run().encode()
    changed = tmp_path / "wedge.py"
    changed.write_text(WEDGE_CODE.replace("HALF_ANGLE = np.deg2rad(40.0)", "HALF_ANGLE = np.deg2rad(45.0)"))
    endpoint, ns = f"tcp/127.0.0.1:{free_tcp_port()}", "wedged"
    with ZenohOptions("router", (), (endpoint,)).open() as router, Children() as children:
        answer = router.declare_queryable(Keys(ns).run, lambda query: query.reply(Keys(ns).run, payload))
        common = ["--id", "0", "--mode", "peer", "--connect", endpoint, "--namespace", ns, "--wait", "60"]
        without = children.start([*SWARM, "agent", *common])
        different = children.start([*SWARM, "agent", *common, "--behavior", str(changed)])
        for proc, message in (
            (without, "give this process its own copy with --behavior FILE"),
            (different, "their contents differ"),
        ):
            _, err = proc.communicate(timeout=120)
            assert proc.returncode == 2, err
            lines = err.strip().splitlines()
            assert len(lines) == 1 and message in lines[0] and "wedge" in lines[0], err
        answer.undeclare()
