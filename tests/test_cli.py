"""The command line: it trains, evaluates, and refuses bad input in one line.

The exit-code contract is held once through the installed command as a real process (the training fixture, a
refusal); every other case runs ``swarm.cli.main`` in the test's own process, the same code without an
interpreter's start.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

from conftest import SWARM, Children, assert_refused, swarm_here, until


def swarm(*args: str, cwd: Path, timeout: float = 240) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith("COLUMNS")}
    env["COLUMNS"] = "200"
    return subprocess.run([*SWARM, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """A small convoy policy trained through the installed command, a real process: exit 0, a line, a file."""
    where = tmp_path_factory.mktemp("trained")
    done = swarm("train", "--mission", "convoy", "--episodes", "40", "--seed", "1", "--out", "convoy.json", cwd=where)
    assert done.returncode == 0, done.stderr
    assert "policy written to convoy.json" in done.stderr
    return where / "convoy.json"


def test_train_writes_a_policy_file(trained):
    data = json.loads(trained.read_text())
    assert data["format"] == "swarm-policy" and data["mission"] == "convoy" and data["robots"] == 5
    assert len(data["q"]) == 4 and len(data["q"][0]) == 5
    assert data["seed"] == 1 and data["episodes"] == 40
    assert not [p for p in trained.parent.iterdir() if p.name.endswith(".tmp")]


def test_a_refusal_through_the_installed_command_is_one_line_and_exit_2(tmp_path):
    done = swarm("train", "--mission", "dance", "--out", "keep.json", cwd=tmp_path, timeout=120)
    assert done.returncode == 2 and done.stderr.count("\n") == 1 and "unknown mission 'dance'" in done.stderr
    assert list(tmp_path.iterdir()) == []


def test_eval_json_has_the_documented_shape(trained, tmp_path):
    done = swarm_here(
        "eval",
        "--mission",
        "convoy",
        "--policy",
        str(trained),
        "--episodes",
        "3",
        "--json",
        "--plot",
        "fig.png",
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert set(report) == {"mission", "episodes", "rho", "margin", "policies"}
    assert report["mission"] == "convoy" and report["episodes"] == 3 and isinstance(report["rho"], float)
    policies = report["policies"]
    best = max((name for name in policies if name.startswith("single:")), key=lambda n: policies[n]["mean_return"])
    paired = [a - b for a, b in zip(policies["trained"]["returns"], policies[best]["returns"])]
    assert report["margin"]["over"] == best and report["margin"]["difference"] == pytest.approx(sum(paired) / 3)
    assert {"trained", "random", "adhoc", "single:cyclic_pursuit", "single:cyclic_pursuit:tuned"} <= set(policies)
    for row in policies.values():
        assert {"mean_return", "std_return", "success_rate", "mean_time_to_goal", "returns"} <= set(row)
        assert len(row["returns"]) == 3
    assert (tmp_path / "fig.png").stat().st_size > 10_000


def test_train_and_eval_over_seeds(tmp_path):
    """`--seeds`: `swarm train` writes a policy per seed (each the one `--seed S` writes), `swarm eval` trains one
    per seed and reports each seed's margin and the mean over seeds with its confidence interval."""
    short = ["--mission", "convoy", "--config", "short.toml"]
    (tmp_path / "short.toml").write_text("[mission]\nduration = 3.0\n")
    done = swarm_here("train", *short, "--episodes", "6", "--seeds", "2,0", "--out", "c.json", "--plot", "curve.png",
                      cwd=tmp_path)  # fmt: skip
    assert done.returncode == 0, done.stderr
    one = swarm_here("train", *short, "--episodes", "6", "--seed", "2", "--out", "c2.json", cwd=tmp_path)
    assert one.returncode == 0, one.stderr
    assert (tmp_path / "c.seed2.json").read_bytes() == (tmp_path / "c2.json").read_bytes()
    assert json.loads((tmp_path / "c.seed0.json").read_text())["seed"] == 0
    assert (tmp_path / "curve.png").stat().st_size > 10_000
    done = swarm_here("eval", *short, "--seeds", "0-2", "--train-episodes", "6", "--episodes", "3", "--json",
                      "--plot", "e.png", cwd=tmp_path)  # fmt: skip
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert [row["seed"] for row in report["seeds"]] == [0, 1, 2] and report["confidence"] == 0.95
    policies = report["policies"]
    assert {"trained:seed0", "trained:seed1", "trained:seed2", "random", "adhoc"} <= set(policies)
    assert "trained" not in policies
    best = max((name for name in policies if name.startswith("single:")), key=lambda n: policies[n]["mean_return"])
    for row in report["seeds"]:
        mine = policies[f"trained:seed{row['seed']}"]
        paired = [a - b for a, b in zip(mine["returns"], policies[best]["returns"])]
        assert row["margin"]["over"] == best and row["margin"]["difference"] == pytest.approx(sum(paired) / 3)
        assert row["mean_return"] == mine["mean_return"]
    margins = [row["margin"]["difference"] for row in report["seeds"]]
    over = report["over_seeds"]["margin"]
    assert over["mean"] == pytest.approx(sum(margins) / 3) and over["low"] < over["mean"] < over["high"]
    assert report["over_seeds"]["success_rate"] is None and report["over_seeds"]["rho"]["seeds"] == 3
    assert (tmp_path / "e-seeds.png").stat().st_size > 10_000


def test_eval_table_names_every_policy(trained, tmp_path):
    done = swarm_here("eval", "--mission", "convoy", "--policy", str(trained), "--episodes", "2", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    for name in ("trained", "random", "adhoc", "single:leader_follower:tuned", "ρ ="):
        assert name in done.stdout


def _bad(tmp_path: Path, *args: str, files: dict[str, str] | None = None) -> str:
    """Run a command that must fail: one line, exit 2, no traceback, nothing written or changed."""
    for name, text in (files or {}).items():
        (tmp_path / name).write_text(text)
    sentinel = tmp_path / "keep.json"
    sentinel.write_text("precious")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    line = assert_refused(swarm_here(*args, cwd=tmp_path), "")
    after = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert after == before  # nothing written, nothing overwritten
    return line


def test_unknown_mission(tmp_path):
    assert "unknown mission 'dance'" in _bad(tmp_path, "train", "--mission", "dance", "--out", "keep.json")


def test_unknown_behavior_in_config(tmp_path):
    line = _bad(
        tmp_path,
        "train",
        "--mission",
        "box",
        "--config",
        "c.toml",
        "--out",
        "keep.json",
        files={"c.toml": '[library]\nbehaviors = ["static_formation", "moonwalk"]\n'},
    )
    assert "unknown behavior 'moonwalk'" in line


@pytest.mark.parametrize(
    "text,expected",
    [
        ("[mission]\nstandof = 0.4\n", "unknown constant mission.standof"),
        ("[mision]\nstandoff = 0.4\n", "unknown section [mision]"),
        ('[mission]\nstandoff = "far"\n', "mission.standoff must be float"),
        ("[mission]\nstandoff = -0.4\n", "mission.standoff = -0.4: out of range"),
        ("[learning]\nalpha = 1.5\n", "learning.alpha = 1.5: out of range"),
        ("[mission]\nstandoff =\n", "not valid TOML"),
        ('[library]\nparameter_sets = "huge"\n', "library.parameter_sets = 'huge'"),
    ],
)
def test_bad_config_constant(tmp_path, text, expected):
    line = _bad(
        tmp_path, "train", "--mission", "convoy", "--config", "c.toml", "--out", "keep.json", files={"c.toml": text}
    )
    assert expected in line


def test_missing_config_file(tmp_path):
    assert "cannot read config nowhere.toml" in _bad(tmp_path, "train", "--mission", "box", "--config", "nowhere.toml")


@pytest.mark.parametrize(
    "args,expected",
    [
        (("train", "--mission", "box", "--seed", "-1"), "--seed must be at least 0"),
        (("train", "--mission", "box", "--episodes", "0"), "--episodes must be at least 1"),
        (("eval", "--mission", "box", "--episodes", "0"), "--episodes must be at least 1"),
        (("eval", "--mission", "box", "--seed", "-3"), "--seed must be at least 0"),
        (("eval", "--mission", "box", "--train-episodes", "0"), "--train-episodes must be at least 1"),
        (("train", "--mission", "box", "--seeds", "4-2"), "--seeds '4-2': the range 4-2 runs backwards"),
        (("train", "--mission", "box", "--seeds", "0-"), "give training seeds as a range or a list, e.g. 0-4"),
        (("train", "--mission", "box", "--seeds", "-1"), "give training seeds as a range or a list"),
        (("train", "--mission", "box", "--seeds", "0,,2"), "give training seeds as a range or a list"),
        (("train", "--mission", "box", "--seeds", "0-100"), "at most 100 seeds"),
        (("train", "--mission", "box", "--seed", "3", "--seeds", "0-1"), "give --seed or --seeds, not both"),
        (("train", "--mission", "box", "--seeds", "0-1", "--out", "/proc/p.json"), "--out /proc/p.seed0.json"),
        (("eval", "--mission", "box", "--seeds", "0-1", "--policy", "keep.json"), "leave --policy out"),
        (("eval", "--mission", "box", "--seeds", "1-0"), "runs backwards"),
        (("eval", "--mission", "box", "--seeds", "0-1", "--plot", "/proc/p.png"), "cannot write in /proc"),
        (("train", "--mission", "box", "--out", "."), "is a directory"),
        (("train", "--mission", "box", "--out", "/proc/p.json"), "cannot write in /proc"),
        (("eval", "--mission", "box", "--plot", "/proc/p.png"), "cannot write in /proc"),
        (("bridge", "gcs", "--mavlink", "udp:nowhere"), "expected udpout|udpin|udp|tcp|tcpin:HOST:PORT"),
        (("bridge", "gcs", "--mavlink", "serial:/dev/ttyS0:57600"), "--mavlink 'serial:/dev/ttyS0:57600'"),
        (("bridge", "gcs", "--origin", "47.3,8.5"), "expected LAT,LON,ALT"),
        (("bridge", "gcs", "--sysid-base", "0"), "--sysid-base must be a MAVLink system id"),
        (("bridge", "gcs", "--rate", "0"), "--rate must be above 0"),
        (("bridge", "gcs", "--signing-key", "missing.key"), "--signing-key missing.key"),
        (("bridge", "gcs", "--signing-key", "empty.key"), "the key file is empty"),
    ],
)
def test_bad_counts_and_paths(tmp_path, args, expected):
    assert expected in _bad(tmp_path, *args, files={"empty.key": "\n"})


@pytest.mark.parametrize("robots", ["1", "1001"])
def test_a_team_size_the_rules_cannot_hold_is_said_in_robots_own_words(tmp_path, robots):
    """--robots 300 was refused as `config library.circumradius_max = 12.89…: out of range [0.01, 10]` (the
    arena's rule grew a constant past its own range): the range the schema gives, [2, 1000], is now true for every
    shipped mission (box and convoy train at 1000; a derived constant's range holds what the rules derive)."""
    line = _bad(tmp_path, "train", "--mission", "box", "--robots", robots)
    assert f"--robots must be between 2 and 1000 (the arena grows to hold the team up to 1000), got {robots}" in line


def test_a_library_that_names_a_behavior_twice(tmp_path):
    line = _bad(
        tmp_path,
        "train",
        "--mission",
        "box",
        "--config",
        "c.toml",
        files={"c.toml": '[library]\nbehaviors = ["cyclic_pursuit", "cyclic_pursuit"]\n'},
    )
    assert "config library.behaviors names a behavior twice" in line


def test_usage_errors_are_one_line_too(tmp_path):
    assert "No such option: --bogus" in _bad(tmp_path, "train", "--mission", "box", "--bogus")
    assert "--robots" in _bad(tmp_path, "train", "--mission", "box", "--robots", "many")


@pytest.mark.parametrize(
    "text,expected",
    [
        ("{not json", "is corrupt (not JSON"),
        ('{"format": "something-else"}', "is not a swarm policy file"),
        ("\x00\x01\xff", "corrupt"),
    ],
)
def test_corrupt_policy_file(tmp_path, text, expected):
    line = _bad(
        tmp_path, "eval", "--mission", "convoy", "--policy", "p.json", "--plot", "keep.png", files={"p.json": text}
    )
    assert expected in line


def test_mismatched_policy_files(trained, tmp_path):
    data = json.loads(trained.read_text())
    assert "trained for mission 'convoy', not 'box'" in _bad(
        tmp_path, "eval", "--mission", "box", "--policy", str(trained)
    )
    wrong_shape = dict(data, q=data["q"][:2])
    assert "'q' is (2, 5), expected (4, 5)" in _bad(
        tmp_path, "eval", "--mission", "convoy", "--policy", "p.json", files={"p.json": json.dumps(wrong_shape)}
    )
    nan = dict(data, q=[[float("nan")] * 5] * 4)
    assert "NaN" in _bad(
        tmp_path, "eval", "--mission", "convoy", "--policy", "p.json", files={"p.json": json.dumps(nan)}
    )
    other_team = dict(data, robots=7)
    assert "robots = 7" in _bad(
        tmp_path, "eval", "--mission", "convoy", "--policy", "p.json", files={"p.json": json.dumps(other_team)}
    )
    no_seed = {k: v for k, v in data.items() if k != "seed"}
    assert "missing field 'seed'" in _bad(
        tmp_path, "eval", "--mission", "convoy", "--policy", "p.json", files={"p.json": json.dumps(no_seed)}
    )
    truncated = trained.read_text()[: len(trained.read_text()) // 2]
    assert "corrupt" in _bad(tmp_path, "eval", "--mission", "convoy", "--policy", "p.json", files={"p.json": truncated})


def test_a_coordinator_plan_round_trips_and_a_bad_one_is_a_one_line_error(trained, tmp_path):
    """`swarm up` checks the run once and hands it to its coordinator as a plan file (`--run`): the plan read
    back is the one written; a plan with other run options, or a broken plan file, is refused before any
    session, naming the problem."""
    from swarm.commands.plan import RunOptions, coordinator_setup
    from swarm.launcher.run_plan import CoordinatorPlan

    plan = coordinator_setup(RunOptions(policy=trained, episodes=3, clock="lockstep", seed=4))
    plan.write(tmp_path / "run.json")
    back = CoordinatorPlan.read(tmp_path / "run.json")
    assert back.spec == plan.spec and back.policy == trained.resolve() and back.checkpoint is None
    policy, learning = back.start()
    assert learning is None and policy is not None
    assert_refused(
        swarm_here("coordinator", "--run", "run.json", "--episodes", "2", cwd=tmp_path), "--run holds the whole run"
    )
    (tmp_path / "bad.json").write_text('{"run": "zz", "policy": null}')
    line = assert_refused(swarm_here("coordinator", "--run", "bad.json", cwd=tmp_path), "")
    assert line.startswith("swarm: error: --run bad.json: not a run plan")


def _as_a_shell_starts_it() -> None:
    """Ctrl-C as a terminal's job has it: pytest-xdist's workers ignore SIGINT, and their children would too."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _in_a_terminal(args: list[str], cwd: Path, until: str, then_wait: str | None = None) -> tuple[int, str]:
    """``swarm ARGS`` on a terminal of its own (a pty: its progress bar drawn), Ctrl-C sent to it as a terminal
    sends it (SIGINT to its process group) once ``until`` has appeared in what it wrote; its exit code and all it
    wrote. Every wait bounded."""
    import pty
    import select
    import signal
    import time

    leader, follower = pty.openpty()

    proc = subprocess.Popen([*SWARM, *args], cwd=cwd, stdin=follower, stdout=follower, stderr=follower,
                            start_new_session=True, preexec_fn=_as_a_shell_starts_it)  # fmt: skip
    os.close(follower)
    seen, sent, deadline = b"", False, time.monotonic() + 120
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([leader], [], [], 0.2)
            if ready:
                try:
                    chunk = os.read(leader, 65536)
                except OSError:  # the terminal closed: the command is gone
                    break
                if not chunk:
                    break
                seen += chunk
            if not sent and until.encode() in seen:
                os.killpg(proc.pid, signal.SIGINT)
                sent = True
        assert sent, f"never saw {until!r}: {seen.decode(errors='replace')[-2000:]}"
        return proc.wait(timeout=60), seen.decode(errors="replace")
    finally:
        os.close(leader)
        if proc.poll() is None:
            proc.kill()
        proc.wait()


@pytest.mark.process
def test_ctrl_c_in_train_says_what_it_kept_and_exits_130(tmp_path):
    """Issue 32: Ctrl-C during `swarm train` printed nothing and exited 0; raised inside the compiled laws it came
    out as numba's `SystemError: … returned a result with an exception set` (2 of 6 tries). It waits for the
    episode under way, says how far training got and what it kept, and exits 130 (the shell's convention)."""
    code, shown = _in_a_terminal(["train", "--mission", "box", "--episodes", "20000", "--out", "q.json"], tmp_path,
                                 until="ep/s")  # fmt: skip
    assert code == 130, shown
    assert "training stopped after" in shown and "nothing written" in shown and "swarm: interrupted" in shown, shown
    assert "Traceback" not in shown and "SystemError" not in shown and not (tmp_path / "q.json").exists()
    args = ["train", "--mission", "box", "--seeds", "0-1", "--episodes", "200", "--out", "q.json"]
    code, shown = _in_a_terminal(args, tmp_path, until="policy written to")  # seed 0's, then seed 1 trains
    assert code == 130 and "Traceback" not in shown, shown
    assert "kept q.seed0.json; the training under way is lost" in " ".join(shown.split()), shown
    assert (tmp_path / "q.seed0.json").exists() and not (tmp_path / "q.seed1.json").exists()


@pytest.mark.process
def test_ctrl_c_while_the_command_line_still_loads_is_one_line_too(tmp_path):
    """A Ctrl-C in a command's first half-second — its imports — printed Python's KeyboardInterrupt traceback."""
    import signal

    import psutil

    with Children() as children:
        proc = children.start(["swarm", "train", "--mission", "box", "--episodes", "5", "--out", "q.json"],
                              cwd=tmp_path, preexec_fn=_as_a_shell_starts_it)  # fmt: skip
        watched = psutil.Process(proc.pid)
        # Into its imports: the command line's take 0.3 s of CPU and more, a look every 0.05 s.
        until(lambda: sum(watched.cpu_times()[:2]) >= 0.08, 30, "the command did not start")
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert err.strip().splitlines()[-1] == "swarm: interrupted", err
    assert not (tmp_path / "q.json").exists()
