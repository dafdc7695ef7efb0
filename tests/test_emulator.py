"""The emulator over real Zenoh: `swarm up` runs whole episodes equal to the engine's, shrugs off garbage, cleans up.

Every swarm here is a real launcher with its router on a free loopback port, a
coordinator, a world and one process per robot; multicast scouting is off.
"""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from conftest import (
    QUICK_SEED,
    SWARM,
    Children,
    SwarmWatch,
    assert_refused,
    assert_the_engines_episode,
    engine_episode,
    last_json,
    leftovers,
    lockstep_box,
    namespace,
    swarm_here,
    swarm_up,
)
from swarm.net.session import Keys, ZenohOptions, free_tcp_port


def up(*args: str, ns: str, timeout: float = 200) -> subprocess.CompletedProcess:
    done = subprocess.run(
        [*SWARM, "up", "--namespace", ns, *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
    )
    assert leftovers(ns) == [], "swarm up left processes behind"
    return done


def test_the_quick_seed_brings_the_box_home_early(policies):
    """The tests' lockstep runs take seed QUICK_SEED for an episode of a few hundred ticks: if the fixture's policy
    changes so that it no longer is, the suite would slow by minutes, unseen."""
    poses, _ = engine_episode(policies["box"], QUICK_SEED)
    assert len(poses) <= 400, len(poses)


def test_lockstep_poses_equal_the_engine_tick_by_tick(policies, tmp_path):
    """A box episode through real processes and Zenoh is the engine's (every mission, and learning online, on the
    nodes: tests/test_bus.py)."""
    seed, mission = QUICK_SEED, "box"
    record = tmp_path / "ticks.jsonl"
    done = up(
        "--mission",
        mission,
        "--policy",
        str(policies[mission]),
        "--episodes",
        "1",
        "--clock",
        "lockstep",
        "--seed",
        str(seed),
        "--record",
        str(record),
        "--json",
        ns=namespace(),
    )
    assert done.returncode == 0, done.stderr
    summary = last_json(done.stdout)
    ticks = [json.loads(line) for line in record.read_text().splitlines()]
    emulated = np.array([t["poses"] for t in ticks])
    assert [t["step"] for t in ticks] == list(range(len(ticks)))  # one whole episode, no tick missing
    expected, ret = engine_episode(policies[mission], seed)
    assert emulated.shape == expected.shape
    assert np.max(np.abs(emulated - expected)) <= 1e-9
    assert summary["episodes"] == 1 and summary["returns"][0] == pytest.approx(ret, abs=1e-9)
    assert summary["collisions"] == 0 and summary["rejected_messages"] == 0 and summary["restarts"] == 0
    assert summary["successes"] == ticks[-1]["reached"] == 1


@pytest.mark.process
def test_robots_several_to_a_process_run_the_same_episode(policies, tmp_path):
    """`swarm agent --ids` hosts robots 2-4 in one process beside single ones: the same poses."""
    ns, port = namespace(), free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    record = tmp_path / "ticks.jsonl"
    with Children() as children:
        proc = children.start(
            lockstep_box(
                ns, policies["box"], QUICK_SEED, "--listen", endpoint, "--remote-agents", "2-4", "--record", str(record)
            )
        )
        agents = children.start(  # it waits for the router to be up (--wait, 60 s)
            [*SWARM, "agent", "--ids", "2-4", "--mode", "client", "--connect", endpoint, "--namespace", ns]
        )
        out, err = proc.communicate(timeout=600)
        agents.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert agents.returncode == 0
    assert_the_engines_episode(record, policies["box"], QUICK_SEED)
    assert leftovers(ns) == []


@pytest.mark.parametrize(
    "args, message",
    [
        (["agent"], "give --id I or --ids RANGE"),
        (["agent", "--ids", "4-2"], "runs backwards"),
        (["coordinator", "--mission", "box"], "give --policy FILE to run, or --learn"),
        (["up", "--mission", "box", "--clock", "sundial", "--policy", "{box}"], "unknown clock 'sundial'"),
        (["up", "--mission", "box", "--speed", "0", "--policy", "{box}"], "--speed must be above 0"),
        (["up", "--mission", "box", "--remote-agents", "9", "--policy", "{box}"], "this swarm has robots 0..4"),
        (["up", "--mission", "box", "--remote-agents", "3", "--policy", "{box}"], "--remote-agents needs --listen"),
        (
            ["up", "--mission", "box", "--robots-per-process", "0", "--policy", "{box}"],
            "--robots-per-process must be at least 1",
        ),
        (["up", "--mission", "box", "--record", "/proc/nope/x.jsonl", "--policy", "{box}"], "--record"),
        (["up", "--mission", "convoy", "--policy", "{box}"], "trained for mission 'box'"),
        (["world", "--mode", "satellite"], "unknown zenoh mode 'satellite'"),
        (["status"], "give --connect ENDPOINT"),
        (["up", "--mission", "box", "--learn", "--checkpoint", "{box}"], "exists: pass it as --policy"),
        (["up", "--mission", "box", "--resume", "--checkpoint", "{box}"], "--resume continues a --learn run"),
        (["up", "--mission", "box", "--learn", "--resume", "--checkpoint", "/nope/x.json"], "no checkpoint at /nope"),
        (
            ["up", "--mission", "box", "--learn", "--resume", "--checkpoint", "{box}", "--policy", "{box}"],
            "takes the policy, robots, configuration and behaviors from --checkpoint",
        ),
        (["up", "--mission", "box", "--learn", "--resume", "--checkpoint", "{box}", "--seed", "9"], "not --seed 9"),
        (["up", "--mission", "box", "--learn", "--resume", "--checkpoint", "{box}"], "already holds all 300 episodes"),
        (
            ["coordinator", "--mission", "convoy", "--learn", "--resume", "--checkpoint", "{box}"],
            "trained for mission 'box'",
        ),
        (["up", "--mission", "box", "--decentralized"], "give --learn too"),
        (["up", "--mission", "box", "--learn", "--decentralized", "--policy", "{box}"], "leave --resume and --policy"),
        (["up", "--mission", "box", "--learn", "--decentralized"], "lockstep only"),
    ],
)
def test_bad_options_are_one_line_errors(args, message, policies):
    assert_refused(swarm_here(*[a.format(box=policies["box"]) for a in args]), message)


def test_real_time_run_logs_episodes_and_a_status_watcher_sees_it(policies):
    """Real time (8× speed), no terminal: plain log lines, a summary table; `swarm status --once` from outside."""
    ns, port = namespace(), free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    with Children() as children:
        proc = children.start(
            swarm_up(
                "--namespace",
                ns,
                "--mission",
                "box",
                "--policy",
                str(policies["box"]),
                "--episodes",
                "1",
                "--speed",
                "8",
                "--listen",
                endpoint,
            )
        )
        status = subprocess.run(
            [*SWARM, "status", "--connect", endpoint, "--namespace", ns, "--once", "--json", "--wait", "60"],
            capture_output=True,
            text=True,
            timeout=90,
        )
        out, err = proc.communicate(timeout=600)
    assert status.returncode == 0, status.stderr
    seen = json.loads(status.stdout)
    assert seen["mission"] == "box" and seen["robots"] == 5 and seen["alive"] == [0, 1, 2, 3, 4]
    assert len(seen["poses"]) == 5 and seen["behavior"] in (
        "static_formation",
        "formation_with_leader",
        "cyclic_pursuit",
        "leader_follower",
        "triangulation_coverage",
    )
    health = seen["health"]  # issue 13: how healthy the run is, from outside
    assert set(health) == {"late", "command_age_p50", "command_age_p99", "closest", "breaches", "contacts"}
    assert 0 <= health["late"] <= 1 and 0 < health["command_age_p50"] <= health["command_age_p99"] < 5
    assert health["breaches"] == 0 and health["contacts"] == 0 and health["closest"] > 0
    assert proc.returncode == 0, err
    assert "episode 0: return" in err and "goal" in err and "% late, command age p50" in err
    assert "box: 1 episode over Zenoh" in out and "rejected messages: 0" in out and "age p50/p99" in out
    assert leftovers(ns) == []


@pytest.mark.process
@pytest.mark.parametrize("signal_name, group", [("SIGTERM", False), ("SIGINT", True)])
def test_interrupted_swarm_stops_cleanly_with_a_summary(signal_name, group, policies, temporary_directory):
    """SIGINT or SIGTERM to the launcher, or SIGINT to its whole process group (a terminal's Ctrl-C): the swarm
    stops, the summary keeps the episode in progress as partial, and the launcher exits 128 + the signal."""
    import os
    import signal as signals

    ns, endpoint = namespace(), f"tcp/127.0.0.1:{free_tcp_port()}"
    argv = [*SWARM, "up", "--namespace", ns, "--mission", "convoy", "--policy", str(policies["convoy"]), "--json"]
    with Children() as children:
        proc = children.start([*argv, "--listen", endpoint], new_session=group)
        # Running in real time, some ticks into the episode (the launcher's handlers are in place before any child) —
        # as the coordinator has taken them, not only as the world put them: on a busy machine the coordinator's
        # queue may still hold the episode's first ticks, and an episode it has seen nothing of is no partial one.
        with ZenohOptions("client", (endpoint,)).open(wait=120) as session:
            watch = SwarmWatch(session, Keys(ns))
            watch.wait_for_status(lambda status: status["tick"] > 10, 120)
            watch.close()
        if group:
            os.killpg(proc.pid, signals.SIGINT)
        else:
            proc.send_signal(getattr(signals, signal_name))
        try:
            out, err = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:  # say where it hung (the launcher's own account), not only that it did
            proc.kill()
            out, err = proc.communicate()
            pytest.fail(f"the launcher did not stop within 60 s of {signal_name}; its stderr ends: {err[-3000:]}")
    assert proc.returncode == 128 + getattr(signals, signal_name), err  # the shell's convention: Ctrl-C exits 130
    summary = last_json(out)
    assert summary["episodes"] == 0 and summary["rejected_messages"] == 0 and summary["restarts"] == 0
    # The episode the signal cut short is kept, marked (issue 32: it vanished from the summary).
    partial = summary["partial"]
    assert partial["episode"] == 0 and partial["steps"] > 0 and partial["return"] < 0 and not partial["reached"]
    assert leftovers(ns) == []
    # Not a failed run: its log folder goes with it (each Ctrl-C left one in the temporary folder, marked FAILED).
    assert not list(temporary_directory.glob(f"swarm-up-{proc.pid}-*"))  # (the children's TMPDIR)


@pytest.mark.process
def test_every_episode_of_a_long_run_reaches_the_summary(tmp_path):
    """More episodes than the status carries (200): `--json` and the table have them all, the coordinator's own
    account (issue 12: the summary used to stop at the status's last 200). Episodes of 0.1 s keep it short."""
    short = tmp_path / "short.toml"
    short.write_text("[mission]\nduration = 0.1\n")
    done = up(
        "--mission",
        "box",
        "--learn",
        "--episodes",
        "205",
        "--clock",
        "lockstep",
        "--config",
        str(short),
        "--checkpoint",
        str(tmp_path / "learned.json"),
        "--json",
        ns=namespace(),
    )
    assert done.returncode == 0, done.stderr
    summary = last_json(done.stdout)
    assert summary["episodes"] == 205 and len(summary["returns"]) == 205
