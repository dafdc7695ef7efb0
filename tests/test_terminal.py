"""The terminal, as a new user meets it (issue 17): `swarm status` leaves when the swarm is gone, options refused
before any work, progress everywhere (one line per stage when piped), `swarm up` keeps what it trained, every
process says when it joins and leaves, zenoh's errors in one line of the user's words, the learning curve."""

from __future__ import annotations

import json
import queue
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest

from conftest import SWARM, Children, SwarmWatch, assert_refused, free_udp_port, leftovers, namespace, swarm_here, until
from swarm.launcher.status import DEFAULT_LEASE
from swarm.net.session import Keys, ZenohOptions, free_tcp_port


class Lines:
    """A child's stderr, line by line as it comes, read on a thread of its own (every wait bounded)."""

    def __init__(self, proc: subprocess.Popen):
        self.queue: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, args=(proc,), daemon=True).start()

    def _read(self, proc: subprocess.Popen) -> None:
        for line in proc.stderr:
            self.queue.put(line)

    def wait_for(self, text: str, timeout: float) -> str:
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"no line with {text!r} within {timeout} s; seen: {self.seen[-10:]}")
            try:
                line = self.queue.get(timeout=left)
            except queue.Empty:
                continue
            self.seen.append(line)
            if text in line:
                return line

    def rest(self) -> list[str]:
        while not self.queue.empty():
            self.seen.append(self.queue.get())
        return self.seen


def _up(policy: Path, port: int, ns: str, *more: str) -> list[str]:
    return [*SWARM, "up", "--policy", str(policy), "--listen", f"tcp/127.0.0.1:{port}", "--namespace", ns, *more]


@pytest.mark.process
@pytest.mark.parametrize("ending", [signal.SIGINT, signal.SIGKILL])
def test_status_leaves_once_the_swarm_is_gone_stopped_or_killed(policies, ending):
    """Ctrl-C on `swarm up`, or the launcher killed: a watching `swarm status` says so and exits 0 within the
    lease, instead of freezing on its last frame."""
    ns, port = namespace(), free_tcp_port()
    with Children() as children:
        up = children.start(_up(policies["convoy"], port, ns, "--episodes", "50", "--clock", "realtime"))
        status = children.start(
            [*SWARM, "status", "--connect", f"tcp/127.0.0.1:{port}", "--namespace", ns, "--wait", "60"]
        )
        lines = Lines(status)
        lines.wait_for(f"watching swarm '{ns}'", 90)
        with ZenohOptions("client", (f"tcp/127.0.0.1:{port}",)).open(wait=60) as session:
            watch = SwarmWatch(session, Keys(ns))
            watch.watch_statuses(6, 60)  # a window to see it follow the running swarm: 1 s or more of its statuses
            watch.close()
        assert status.poll() is None
        up.send_signal(ending)
        status.wait(timeout=DEFAULT_LEASE + 30)  # within the lease; the bound is generous for a busy machine
        up.communicate(timeout=60)
    assert status.returncode == 0, lines.rest()
    assert any(f"the swarm '{ns}' stopped" in line for line in lines.rest()), lines.rest()
    until(lambda: leftovers(ns) == [], 30, "the swarm's processes never left")


@pytest.mark.parametrize(
    "args, message",
    [
        (["up", "--mission", "box", "--clock", "fast"], "unknown clock 'fast'"),
        (["up", "--mission", "box", "--speed", "0"], "--speed must be above 0"),
        (["up", "--mission", "box", "--remote-agents", "7", "--listen", "tcp/127.0.0.1:0"], "robots 0..4"),
        (["up", "--mission", "box", "--foxglove", "nope"], "--foxglove"),
        (["up", "--mission", "box", "--listen", "bogus"], "--listen bogus"),
        (["up", "--mission", "box", "--record", "/proc/no/x.mcap"], "--record"),
        (["train", "--mission", "box", "--plot", "/proc/no/curve.png"], "--plot"),
        (["eval", "--mission", "box", "--record", "/proc/no/dir"], "--record"),
    ],
)
def test_every_option_is_refused_before_any_training(tmp_path, args, message):
    done = swarm_here(*args, cwd=tmp_path)
    assert_refused(done, message)
    assert "training" not in done.stderr
    assert list(tmp_path.iterdir()) == []  # nothing trained, nothing written


def test_train_never_writes_over_a_policy_without_force(tmp_path):
    """Issue 32: `swarm train` wrote over an existing policy file without a word. Now it refuses before any training
    and the file is kept, byte for byte; `--force` writes over it; with --seeds, each seed's file is checked."""
    short = ["--mission", "convoy", "--config", "short.toml", "--episodes", "2"]
    (tmp_path / "short.toml").write_text("[mission]\nduration = 1.0\n")
    (tmp_path / "p.json").write_text("minutes of training\n")
    (tmp_path / "q.seed1.json").write_text("another seed's\n")
    for more, message in (
        (["--out", "p.json"], "--out p.json exists"),
        (["--out", "q.json", "--seeds", "0-1"], "--out q.seed1.json exists"),
    ):
        done = swarm_here("train", *short, *more, cwd=tmp_path)
        assert_refused(done, message)
        assert "--force" in done.stderr and "training" not in done.stderr
    assert (tmp_path / "p.json").read_text() == "minutes of training\n" and not (tmp_path / "q.seed0.json").exists()
    done = swarm_here("train", *short, "--out", "p.json", "--force", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert json.loads((tmp_path / "p.json").read_text())["format"] == "swarm-policy"


@pytest.mark.parametrize(
    "args, message",
    [
        (["agent", "--id", "0", "--connect", "bogus"], "--connect bogus: Endpoints must be of the form"),
        (["world", "--listen", "tcp/1.2.3.4:7447", "--wait", "0"], "cannot open a session on tcp/1.2.3.4:7447"),
        (["status", "--connect", "tcp/127.0.0.1:1", "--wait", "0"], "Unable to connect to any of [tcp/127.0.0.1:1]"),
        (["status", "--connect", "tcp/127.0.0.1:1", "--zenoh-config", "bad.json5"], "(line 1, column 1)"),
    ],
)
def test_zenoh_errors_are_one_line_in_the_users_words(tmp_path, args, message):
    (tmp_path / "bad.json5").write_text("{bad\n")
    done = swarm_here(*args, cwd=tmp_path)
    assert_refused(done, message)
    assert ".rs" not in done.stderr and ".cargo" not in done.stderr


@pytest.mark.process
def test_up_keeps_the_policy_it_trained_and_takes_it_back(tmp_path):
    """Without --policy, `swarm up` trains, saves what it trained (never over a file) and says how to run it
    again; --robots equal to the policy's is accepted, another count refused before any work."""
    (tmp_path / "short.toml").write_text("[mission]\nduration = 2.0\n")
    run = ["up", "--mission", "convoy", "--config", "short.toml", "--train-episodes", "3", "--episodes", "1",
           "--clock", "lockstep", "--json"]  # fmt: skip
    first = subprocess.run([*SWARM, *run], capture_output=True, text=True, timeout=800, cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    assert "trained policy saved to convoy.policy.json; next time: swarm up --policy convoy.policy.json" in first.stderr
    kept = (tmp_path / "convoy.policy.json").read_bytes()
    second = subprocess.run([*SWARM, *run], capture_output=True, text=True, timeout=800, cwd=tmp_path)
    assert second.returncode == 0 and "saved to convoy.policy.2.json" in second.stderr, second.stderr
    assert (tmp_path / "convoy.policy.json").read_bytes() == kept
    again = ["up", "--policy", "convoy.policy.json", "--episodes", "1", "--clock", "lockstep", "--json"]
    same = subprocess.run([*SWARM, *again, "--robots", "5"], capture_output=True, text=True, timeout=800, cwd=tmp_path)
    assert same.returncode == 0, same.stderr
    assert json.loads(same.stdout.strip().splitlines()[-1])["episodes"] == 1
    other = subprocess.run([*SWARM, *again, "--robots", "4"], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert other.returncode == 2 and "is for 5 robots" in other.stderr and other.stderr.count("\n") == 1


@pytest.mark.process
def test_an_agent_and_a_bridge_say_when_they_join_and_when_they_leave(short_box):
    ns, port, udp = namespace(), free_tcp_port(), free_udp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    with Children() as children:
        up = children.start(_up(short_box, port, ns, "--remote-agents", "4", "--episodes", "1", "--json"))
        agent = children.start([*SWARM, "agent", "--id", "4", "--connect", endpoint, "--namespace", ns])
        bridge = children.start(
            [*SWARM, "bridge", "gcs", "--connect", endpoint, "--namespace", ns, "--mavlink", f"udpout:127.0.0.1:{udp}"]
        )
        robot, station = Lines(agent), Lines(bridge)
        joined = robot.wait_for("joined", 90)
        assert f"robot 4 joined swarm '{ns}' (box, 5 robots, realtime)" in joined
        served = station.wait_for("joined", 90)
        assert "the gcs bridge joined swarm" in served and f"udpout:127.0.0.1:{udp}" in served
        assert "system ids 1..5" in served
        up.communicate(timeout=600)  # one 6 s episode, then the swarm stops
        agent.wait(timeout=30)
        bridge.send_signal(signal.SIGINT)
        bridge.wait(timeout=30)
        assert robot.wait_for("left", 10).strip() == f"robot 4 left swarm '{ns}'"
        assert station.wait_for("left", 10).strip() == f"the gcs bridge left swarm '{ns}'"
    assert up.returncode == 0 and agent.returncode == 0


@pytest.mark.process
def test_piped_progress_is_a_line_per_stage_and_train_draws_its_learning_curve(short_box, tmp_path):
    """Piped (CI's log, a file), `swarm train` gives a line per tenth of its episodes and `swarm eval` one per
    policy done, never a bar cut to a guessed width; `swarm train --plot` draws the learning curve."""
    train = subprocess.run(
        [*SWARM, "train", "--mission", "convoy", "--episodes", "20", "--plot", "curve.png", "--out", "c.json"],
        capture_output=True, text=True, timeout=300, cwd=tmp_path,
    )  # fmt: skip
    assert train.returncode == 0, train.stderr
    stages = [line for line in train.stderr.splitlines() if line.startswith("training convoy: ")]
    assert [line.split()[2] for line in stages] == [f"{k}/20" for k in range(2, 21, 2)], train.stderr
    assert "━" not in train.stderr and "…" not in train.stderr
    assert (tmp_path / "curve.png").stat().st_size > 10_000 and "learning curve drawn to curve.png" in train.stderr
    evaluated = subprocess.run(
        [*SWARM, "eval", "--policy", str(short_box), "--episodes", "2", "--plot", "e.png"],  # the mission: the policy's
        capture_output=True, text=True, timeout=300, cwd=tmp_path,
    )  # fmt: skip
    assert evaluated.returncode == 0, evaluated.stderr
    stages = [line for line in evaluated.stderr.splitlines() if line.startswith("evaluating box: ")]
    assert len(stages) == 12 and stages[-1].startswith("evaluating box: 24/24")  # 12 policies, 2 episodes each
    assert "trained done" in evaluated.stderr and "━" not in evaluated.stderr


@pytest.mark.process
def test_up_says_where_to_attach_and_status_attaches_with_that_line(policies):
    """Issue 32: `swarm up` opened its router on a free loopback port and never said which; `swarm status` alone
    asked for --connect. Now `up` prints the exact `swarm status` line, and that line attaches."""
    import shlex

    ns = namespace()
    with Children() as children:
        up = children.start([*SWARM, "up", "--policy", str(policies["convoy"]), "--namespace", ns,
                             "--episodes", "50", "--clock", "realtime"])  # fmt: skip
        said = Lines(up).wait_for("watch it with: ", 120)
        attach = shlex.split(said.split("watch it with: ", 1)[1])
        assert attach[:3] == ["swarm", "status", "--connect"] and attach[-2:] == ["--namespace", ns], said
        status = children.start([*SWARM, *attach[1:], "--once", "--wait", "60"])
        out, err = status.communicate(timeout=90)
        assert status.returncode == 0, err
        assert f"swarm '{ns}'" in out + err
        up.send_signal(signal.SIGINT)
        up.communicate(timeout=60)
    until(lambda: leftovers(ns) == [], 30, "the swarm's processes never left")
