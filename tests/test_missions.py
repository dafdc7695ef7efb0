"""A mission in one Python file, its constants in a TOML file beside it: the shipped ones are written so, and a
user's (examples/missions/rally.py) runs through `swarm train`, `swarm eval`, `swarm up` and Gymnasium."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from importlib import resources
from pathlib import Path

import gymnasium as gym
import pytest
from gymnasium.utils.env_checker import check_env

import swarm.envs
from conftest import assert_refused, made_once, swarm_here
from swarm import config
from swarm.missions import Mission, mission_class

RALLY = Path(__file__).resolve().parent.parent / "examples" / "missions" / "rally.py"
SWARM = [sys.executable, "-P", "-m", "swarm"]  # the installed package, as a user runs it


def run_swarm(*args: str, cwd: Path, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*SWARM, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL
    )


@pytest.mark.parametrize("name", config.MISSIONS)
def test_each_shipped_mission_is_one_file_with_its_constants_beside_it(name):
    here = resources.files("swarm") / "missions"
    assert (here / f"{name}.py").is_file() and (here / f"{name}.toml").is_file()
    cls = mission_class(name)
    assert issubclass(cls, Mission) and cls.name == name and cls.__module__ == f"swarm.missions.{name}"


@pytest.fixture(scope="session")
def rally(shared_dir) -> Path:
    """The example mission copied where the tests run (its TOML beside it), and a policy trained through the CLI
    (once per test run)."""
    with made_once(shared_dir, "rally") as where:
        if where is not None:
            for suffix in (".py", ".toml"):
                shutil.copy(RALLY.with_suffix(suffix), where / f"rally{suffix}")
            done = run_swarm("train", "--mission", "rally.py", "--episodes", "60", "--seed", "2", cwd=where)
            assert done.returncode == 0, done.stderr
            assert "policy written to rally.policy.json" in done.stderr
    return shared_dir / "rally"


@pytest.mark.process
def test_a_mission_from_a_file_trains_and_evaluates(rally):
    data = json.loads((rally / "rally.policy.json").read_text())
    assert data["mission"] == "rally" and data["mission_file"] == str(rally / "rally.py")
    assert data["states"] == ["far", "near", "gathered"] and data["config"]["mission"]["gather_radius"] == 0.3
    assert data["config"]["learning"]["episodes"] == 300  # its own TOML overrides the learning file's 1000
    done = run_swarm(
        "eval", "--mission", "rally.py", "--policy", "rally.policy.json", "--episodes", "3", "--json", cwd=rally
    )
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["mission"] == "rally" and report["policies"]["trained"]["success_rate"] is not None
    assert (rally / "rally-eval.png").is_file()  # named after the mission, not the file's path


@pytest.mark.process
def test_a_mission_from_a_file_runs_in_the_emulator_from_its_policy_alone(rally):
    """`swarm up --policy` finds the mission's file from the policy, and every process of the swarm loads it."""
    done = run_swarm(
        "up", "--policy", "rally.policy.json", "--episodes", "1", "--clock", "lockstep", "--json", cwd=rally
    )
    assert done.returncode == 0, done.stderr
    outcome = json.loads(done.stdout.strip().splitlines()[-1])
    assert outcome["episodes"] == 1 and outcome["collisions"] == 0 and outcome["successes"] is not None


@pytest.mark.process
def test_a_mission_from_a_file_is_a_gymnasium_environment(rally):
    env_id = swarm.envs.register(str(rally / "rally.py"))
    assert env_id == "swarm/Rally-v0" and swarm.envs.register("rally") == env_id
    env = gym.make(env_id, robots=4)
    check_env(env.unwrapped)
    assert env.observation_space == gym.spaces.Discrete(3)


def _mission_file(where: Path, name: str, code: str, toml: str | None) -> Path:
    path = where / f"{name}.py"
    path.write_text(code)
    if toml is not None:
        path.with_suffix(".toml").write_text(toml)
    return path


def _toml(name: str) -> str:
    """The example's constants, as mission ``name``'s."""
    return RALLY.with_suffix(".toml").read_text().replace("rally", name)


@pytest.mark.parametrize(
    "name, code, toml, message",
    [
        ("lost", "", None, "its constants belong in lost.toml beside it, which is missing"),
        ("bare", "x = 1\n", _toml("bare"), "it must set MISSION to its Mission class"),
        ("broken", "def (:\n", _toml("broken"), "SyntaxError"),
        ("box", "", _toml("box"), "'box' cannot name a mission"),
        ("other", RALLY.read_text(), _toml("other"), "its class's name is 'rally'"),
    ],
    ids=["no TOML", "no MISSION", "not Python", "a shipped name", "a misnamed class"],
)
def test_a_bad_mission_file_is_a_one_line_error_before_any_work(tmp_path, name, code, toml, message):
    path = _mission_file(tmp_path, name, code, toml)
    assert_refused(swarm_here("train", "--mission", str(path), "--episodes", "1", cwd=tmp_path), message)
    assert not list(tmp_path.glob("*.json"))
    assert_refused(swarm_here("eval", "--mission", str(tmp_path / "nowhere.py"), cwd=tmp_path), "no such file")


def _rally_as(name: str, **replaced: str) -> str:
    """The example mission's code as mission ``name``'s, with the lines ``replaced`` (old: new)."""
    code = RALLY.read_text().replace("Rally", name.title()).replace('"rally"', f'"{name}"')
    for old, new in replaced.items():
        assert old in code
        code = code.replace(old, new)
    return code


@pytest.mark.parametrize(
    "name, old, new, message",
    [
        ("nanreward", 'return -(self.mission["kappa"] + self.farthest(x, env))', "return np.full(x.shape[0], np.nan)",
         "mission nanreward: reward() gave nan, not one finite number per episode"),
        ("wrongstate", "return np.where(self.reached(x, env), 2, np.where(near, 1, 0))", "return near * 7",
         "mission wrongstate: observe() gave 7, not one state in 0..2 per episode"),
        ("nanstate", "return np.where(self.reached(x, env), 2, np.where(near, 1, 0))",
         "return np.full(x.shape[0], np.nan)", "mission nanstate: observe() gave nan, not one state in 0..2"),
    ],
    ids=["a NaN reward", "a state out of range", "a NaN state"],
)  # fmt: skip
def test_a_mission_that_gives_a_nan_reward_or_a_wrong_state_is_one_line_and_leaves_nothing(
    tmp_path, name, old, new, message
):
    """A mission whose reward was NaN: a traceback (`ValueError: a cannot be empty…`, the greedy choice over a NaN
    Q-table) and an empty `swarm-up-*` folder. Now one line naming the mission and what it gave, in `train` and in
    `up` (which trains first), and `up` leaves no folder behind."""
    import tempfile

    path = _mission_file(tmp_path, name, _rally_as(name, **{old: new}), _toml(name))
    assert_refused(swarm_here("train", "--mission", str(path), "--episodes", "2", cwd=tmp_path), message)
    assert not list(tmp_path.glob("*.json"))
    before = set(Path(tempfile.gettempdir()).glob(f"swarm-up-{os.getpid()}-*"))
    assert_refused(swarm_here("up", "--mission", str(path), "--train-episodes", "2", "--json", cwd=tmp_path), message)
    assert set(Path(tempfile.gettempdir()).glob(f"swarm-up-{os.getpid()}-*")) == before


@pytest.mark.parametrize(
    "name, code", [("busy", "while True:\n    pass\n"), ("asleep", "import time\ntime.sleep(3600)\n")]
)
def test_a_mission_file_that_never_finishes_importing_is_one_line_within_the_bound(tmp_path, monkeypatch, name, code):
    """Its module's top level is a user's code: one that never returns hung the command for ever. (The bound is
    10 s; 1 s here.)"""
    from swarm.launcher import user_code

    monkeypatch.setattr(user_code, "IMPORT_TIMEOUT", 1.0)
    path = _mission_file(tmp_path, name, code, _toml(name))
    for command in (["train", "--episodes", "1"], ["up", "--json"]):
        line = assert_refused(swarm_here(*command, "--mission", str(path), cwd=tmp_path), f"{name}.py")
        assert line.endswith("importing it did not finish within 1 s"), line
