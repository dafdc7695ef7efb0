"""Faults (issue 4, second part): a robot process killed mid-episode is started again and rejoins.

In lockstep the world waits for the missing robot's command and asks again, the
coordinator sends the running behavior again, the neighbours query the robot's
state: the restarted robot picks the tick up where it was, and the episode is
still the engine's, tick for tick.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time
from dataclasses import replace

import msgpack
import pytest

from conftest import (
    QUICK_SEED,
    SWARM,
    Children,
    SwarmWatch,
    assert_refused,
    assert_the_engines_episode,
    last_json,
    leftovers,
    lockstep_box,
    namespace,
    process_of,
    swarm_here,
    swarm_up,
    until,
)
from swarm import config, policy_file
from swarm.model import Model
from swarm.net.session import Keys, ZenohOptions, free_tcp_port


def robot_process(ns: str, robot: int) -> int:
    """The pid of the agent process hosting ``robot`` in swarm ``ns``."""
    return process_of(ns, "agent", "--ids", str(robot))


def robot_process_or_none(ns: str, robot: int) -> int | None:
    """:func:`robot_process`, or None while there is none."""
    try:
        return robot_process(ns, robot)
    except AssertionError:
        return None


@pytest.mark.process
def test_a_robot_killed_mid_episode_is_restarted_and_the_episode_is_the_engines(policies, tmp_path):
    ns, port = namespace(), free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    record = tmp_path / "ticks.jsonl"
    with Children() as children:
        up = children.start(
            lockstep_box(ns, policies["box"], QUICK_SEED, "--listen", endpoint, "--record", str(record), "--json")
        )
        with ZenohOptions("client", (endpoint,)).open(wait=30) as session:
            mid = threading.Event()
            sub = session.declare_subscriber(
                Keys(ns).env, lambda s: msgpack.unpackb(s.payload.to_bytes())["tick"] >= 100 and mid.set()
            )
            assert mid.wait(60), "the swarm never reached tick 100"
            os.kill(robot_process(ns, 2), signal.SIGKILL)
            sub.undeclare()
            out, err = up.communicate(timeout=600)
    assert up.returncode == 0, err
    summary = last_json(out)
    assert summary["episodes"] == 1 and summary["successes"] == 1 and summary["restarts"] == 1
    assert_the_engines_episode(record, policies["box"], QUICK_SEED)
    assert leftovers(ns) == []


@pytest.mark.process
def test_in_real_time_a_restarted_robot_rejoins_on_the_running_behavior(policies):
    """It asks the coordinator for the behavior it missed and commands again under the current epoch."""
    ns, port = namespace(), free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    keys = Keys(ns)
    with Children() as children:
        up = children.start(
            swarm_up(
                "--namespace",
                ns,
                "--mission",
                "convoy",
                "--policy",
                str(policies["convoy"]),
                "--listen",
                endpoint,
                "--json",
            )
        )
        with ZenohOptions("client", (endpoint,)).open(wait=30) as session:
            latest: dict = {}
            commanded = threading.Event()

            def on_status(sample) -> None:
                latest.update(msgpack.unpackb(sample.payload.to_bytes()))

            def on_cmd(sample) -> None:
                cmd = msgpack.unpackb(sample.payload.to_bytes())
                if latest.get("restarted") and cmd["epoch"] == latest.get("epoch"):
                    commanded.set()

            subs = [
                session.declare_subscriber(keys.status, on_status),
                session.declare_subscriber(keys.robot(1, "cmd"), on_cmd),
            ]
            until(lambda: latest.get("alive", {}).get("robots") == [0, 1, 2, 3, 4], 60, "the swarm was never up")
            killed = robot_process(ns, 1)
            os.kill(killed, signal.SIGKILL)
            # From the restarted process on (the launcher starts it again), no command can be the killed one's.
            until(lambda: robot_process_or_none(ns, 1) not in (None, killed), 60, "robot 1 was never restarted")
            latest["restarted"] = True
            assert commanded.wait(20), "the restarted robot never commanded under the running behavior"
            for sub in subs:
                sub.undeclare()
        up.send_signal(signal.SIGINT)
        out, err = up.communicate(timeout=60)
    assert up.returncode == 130, err  # Ctrl-C's: 128 + SIGINT
    assert last_json(out)["restarts"] == 1
    assert leftovers(ns) == []


@pytest.mark.process
def test_a_coordinator_killed_mid_training_resumes_losing_only_the_episode_in_progress(tmp_path):
    """`swarm up --learn`, its coordinator killed with SIGKILL in episode 1 of 3; `--resume` runs episodes 1 and 2,
    and the learned Q-table is the engine's after 3 uninterrupted episodes (one actor). Episodes of 8 s (243
    ticks, not the box's 120 s) keep it short."""
    import numpy as np

    from swarm import config, policy_file
    from swarm.model import Model
    from swarm.training import train

    ns, port = namespace(), free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    checkpoint, short = tmp_path / "learned.json", tmp_path / "short.toml"
    short.write_text("[mission]\nduration = 8.0\n")
    run = ["--namespace", ns, "--mission", "box", "--clock", "lockstep", "--checkpoint", str(checkpoint), "--json"]
    with Children() as children:
        up = children.start(
            [
                *SWARM,
                "up",
                *run,
                "--learn",
                "--episodes",
                "3",
                "--seed",
                "5",
                "--listen",
                endpoint,
                "--config",
                str(short),
            ]
        )
        with ZenohOptions("client", (endpoint,)).open(wait=30) as session:
            mid = threading.Event()
            sub = session.declare_subscriber(
                Keys(ns).env,
                lambda s: (lambda m: m["episode"] == 1 and m["step"] >= 50 and mid.set())(
                    msgpack.unpackb(s.payload.to_bytes())
                ),
            )
            assert mid.wait(120), "the swarm never reached episode 1"
            os.kill(process_of(ns, "coordinator"), signal.SIGKILL)
            sub.undeclare()
            out, err = up.communicate(timeout=60)
    assert up.returncode == 1 and "coordinator exited with code -9" in err, err  # a run that failed
    assert leftovers(ns) == []
    kept, _ = policy_file.load(checkpoint, "box")
    assert kept.episodes == 1 and kept.schedule == 3 and kept.seed == 5  # only the episode in progress is lost

    resumed = subprocess.run(
        [*SWARM, "up", *run, "--learn", "--resume"],
        capture_output=True,
        text=True,
        timeout=800,
        stdin=subprocess.DEVNULL,
    )
    assert resumed.returncode == 0, resumed.stderr
    summary = last_json(resumed.stdout)
    learned, _ = policy_file.load(checkpoint, "box")
    expected, results = train(Model.from_config(config.load("box", short)), episodes=3, seed=5, actors=1)
    assert summary["episodes"] == 2 and learned.episodes == 3
    assert summary["returns"] == [r.ret for r in results[1:]]
    assert np.array_equal(learned.policy.q, expected.q)
    assert np.array_equal(learned.policy.store.theta, expected.store.theta)
    assert leftovers(ns) == []


@pytest.mark.parametrize("damage", ["truncated", "not json", "wrong shape"])
def test_resuming_from_a_corrupt_checkpoint_is_a_one_line_error_and_the_file_is_kept(damage, policies, tmp_path):
    checkpoint = tmp_path / "learned.json"
    good = policies["box"].read_text()
    bad = {
        "truncated": good[: len(good) // 2],
        "not json": "\x00\x01garbage",
        "wrong shape": good.replace('"q": [', '"q": [[1.0], ', 1),
    }[damage]
    checkpoint.write_text(bad)
    line = assert_refused(
        swarm_here("up", "--mission", "box", "--learn", "--resume", "--checkpoint", str(checkpoint)), "cannot resume"
    )
    assert "left as it is" in line and checkpoint.read_text() == bad


@pytest.mark.process
def test_a_lost_robot_pauses_the_episode_until_it_is_back(policies, tmp_path):
    """Robot 3 killed and started again by hand 4 s later (no launcher to restart it): the world holds the
    lockstep episode meanwhile, past a 2 s lockstep timeout; the status says whom it waits for, the episode ends,
    marked paused, reaches the goal and is still the engine's, tick for tick. (The same in real time, and the
    protocol in both clocks, on the nodes: tests/test_bus.py.)"""
    clock = "lockstep"
    from swarm import policy_file

    loaded, model = policy_file.load(policies["box"])
    loaded.table["emulator"]["lockstep_timeout"] = 2.0  # the pause must outlast it
    policy = tmp_path / "box.json"
    policy_file.save(policy, loaded, model)
    ns, port = namespace(), free_tcp_port()
    endpoint, keys = f"tcp/127.0.0.1:{port}", Keys(ns)
    common = ["--mode", "peer", "--connect", endpoint, "--namespace", ns]
    with ZenohOptions("router", (), (endpoint,)).open() as router, Children() as children:
        watch = SwarmWatch(router, keys)
        procs = [
            children.start(
                [
                    *SWARM,
                    "coordinator",
                    "--policy",
                    str(policy),
                    "--episodes",
                    "1",
                    "--clock",
                    clock,
                    "--speed",
                    "2",
                    "--seed",
                    str(QUICK_SEED),
                    *common,
                ]
            ),
            children.start([*SWARM, "world", *common]),
            *[children.start([*SWARM, "agent", "--ids", str(i), *common]) for i in range(5)],
        ]
        try:
            watch.wait_for(lambda w: w.envs and w.envs[-1][1]["tick"] >= 100, 60)
            procs[2 + 3].send_signal(signal.SIGKILL)
            killed = time.monotonic()
            watch.wait_for_status(lambda s: s["waiting"] == ["robot 3"], 5)
            seen = time.monotonic()
            watch.watch_statuses(21, 60)  # a window to see the world hold its tick: 4 s or more of statuses
            held = [m["tick"] for t, m in watch.envs if t > seen + 0.2]
            assert len(set(held)) <= 1, f"the world went on without robot 3: ticks {held[:10]}"
            assert procs[1].poll() is None, "the world gave up waiting"
            procs.append(children.start([*SWARM, "agent", "--ids", "3", *common]))
            watch.wait_for_status(lambda s: s["waiting"] == [], 60)
            back = time.monotonic()  # robot 3 is back (its start takes seconds on a busy machine)
            watch.wait_for_status(lambda s: s["done"], 120)
            for proc in procs:
                proc.communicate(timeout=30)
        finally:
            watch.close()
    assert [p.returncode for p in procs] == [0, 0, 0, 0, 0, -9, 0, 0]
    episode = watch.status["episodes"][0]
    # Paused for as long as robot 3 was gone: from its kill to its return (seen by the status, at most a status
    # period late), no longer.
    assert 3.5 <= episode["paused"] <= back - killed + 0.5, (episode, back - killed)
    assert episode["reached"], episode
    record = tmp_path / "ticks.jsonl"
    record.write_text("".join(json.dumps(m) + "\n" for _, m in watch.envs))
    assert_the_engines_episode(record, policy, QUICK_SEED)
    assert leftovers(ns) == []


@pytest.mark.load
def test_impaired_links_delay_and_drop_the_robots_messages_and_the_run_goes_on(policies, tmp_path):
    """`--drop 0.1 --delay 20 --jitter 5` in real time: every odometry → command round trip at the world takes
    two impaired hops (≥ 30 ms, against a few ms unimpaired), commands go missing, and the episode still ends."""
    import numpy as np

    ns, record = namespace(), tmp_path / "ticks.jsonl"
    # Episodes of 20 s (606 ticks; 10 s at twice real time) are enough to measure.
    policy = tmp_path / "box.json"  # the fixture's policy, for the shorter episodes
    loaded, model = policy_file.load(policies["box"])
    short_model = Model.from_config(config.merge(model.table, {"mission": {"duration": 20.0}}, "test"))
    policy_file.save(policy, replace(loaded, table=short_model.table), short_model)
    done = subprocess.run(
        swarm_up(
            "--namespace",
            ns,
            "--policy",
            str(policy),
            "--episodes",
            "1",
            "--speed",
            "2",
            "--drop",
            "0.1",
            "--delay",
            "20",
            "--jitter",
            "5",
            "--record",
            str(record),
            "--json",
        ),
        capture_output=True,
        text=True,
        timeout=800,
        stdin=subprocess.DEVNULL,
    )
    assert done.returncode == 0, done.stderr
    ticks = [json.loads(line) for line in record.read_text().splitlines()]
    ages = np.array([t["ages"] for t in ticks[30:]])
    assert np.median(ages) >= 0.030, f"median odometry → command latency {np.median(ages) * 1e3:.1f} ms"
    assert ticks[-1]["late"] > 0.05 * len(ticks)  # lost and late commands
    summary = last_json(done.stdout)
    assert summary["episodes"] == 1 and summary["rejected_messages"] == 0
    assert leftovers(ns) == []


@pytest.mark.process
def test_with_degrade_a_lost_robot_is_left_out_and_the_rest_carry_on(policies, tmp_path):
    """`--degrade`, real time: robot 3 killed at tick 100 (no launcher to restart it). The run does not pause:
    within a tick of the loss the coordinator rebuilds the running behavior's graph for robots 0, 1, 2 and 4 (a new
    epoch, robot 3 without an edge), the world goes on ticking and holds robot 3 where it stands. Started again by
    hand, robot 3 is taken back in; the episode ends unpaused, marked as run partly degraded. (Both clocks, and
    the take-back tick by tick, on the nodes: tests/test_bus.py.)"""
    clock = "realtime"
    ns, port = namespace(), free_tcp_port()
    endpoint, keys = f"tcp/127.0.0.1:{port}", Keys(ns)
    common = ["--mode", "peer", "--connect", endpoint, "--namespace", ns]
    with ZenohOptions("router", (), (endpoint,)).open() as router, Children() as children:
        watch = SwarmWatch(router, keys)
        behaviors: list[dict] = []
        sub = router.declare_subscriber(
            keys.behavior, lambda s: behaviors.append(msgpack.unpackb(s.payload.to_bytes()))
        )
        procs = [
            children.start(
                [
                    *SWARM,
                    "coordinator",
                    "--policy",
                    str(policies["box"]),
                    "--episodes",
                    "1",
                    "--clock",
                    clock,
                    "--speed",
                    "2",
                    "--seed",
                    "7",
                    "--degrade",
                    *common,
                ]
            ),
            children.start([*SWARM, "world", *common]),
            *[children.start([*SWARM, "agent", "--ids", str(i), *common]) for i in range(5)],
        ]
        try:
            watch.wait_for(lambda w: w.envs and w.envs[-1][1]["tick"] >= 100, 60)
            procs[2 + 3].send_signal(signal.SIGKILL)
            killed_at = watch.envs[-1][1]["tick"]
            watch.wait_for_status(lambda s: s["team"] == [0, 1, 2, 4], 5)
            tick_then = watch.envs[-1][1]["tick"]
            watch.wait_for(lambda w: w.envs[-1][1]["tick"] >= tick_then + 30 or w.envs[-1][1]["ended"], 20)
            assert watch.status["waiting"] == []
            held = [m["poses"][3] for _, m in watch.envs if m["tick"] > tick_then]
            assert held and all(p == held[0] for p in held), "robot 3 moved while it was out"
            procs.append(children.start([*SWARM, "agent", "--ids", "3", *common]))
            watch.wait_for_status(lambda s: s["team"] == [0, 1, 2, 3, 4], 30)  # taken back
            watch.wait_for_status(lambda s: s["done"], 120)
            for proc in procs:
                proc.communicate(timeout=30)
        finally:
            sub.undeclare()
            watch.close()
    assert [p.returncode for p in procs] == [0, 0, 0, 0, 0, -9, 0, 0]
    episode = watch.status["episodes"][0]
    assert episode["paused"] == 0.0 and episode["degraded"] > 0.0, episode
    degraded = [b for b in behaviors if b["members"] == [0, 1, 2, 4]]
    assert degraded, [b["members"] for b in behaviors]
    for b in degraded:
        adjacency = b["adjacency"]
        assert not any(adjacency[3]) and not any(row[3] for row in adjacency) and b["prev"][3] == b["next"][3] == 3
        assert b["leader_gain"][3] == 0.0
    print(
        f"\n{clock}: killed at tick ~{killed_at}, left out from tick {degraded[0]['tick']}; {episode}; "
        f"members over the episode: {[b['members'] for b in behaviors]}"
    )
    assert leftovers(ns) == []
