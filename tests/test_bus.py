"""The whole protocol on the in-memory bus (issue 12): every node of a swarm in one process, on a virtual clock.

The world, the coordinator and the robots are the nodes the processes run; the bus
carries their messages through the wire's encoding, so what holds here holds
between the processes up to Zenoh itself (which the process tests prove).
"""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from swarm import config, policy_file, wire
from swarm.engine import EVAL_STREAM, TRAIN_STREAM, Engine, Job, episode_seed
from swarm.nodes.bus import Bus
from swarm.nodes.coordinator import Learning
from swarm.policies import Learner
from swarm.run import RunSpec


def engine_run(policy, model, seed: int, episodes: int = 1) -> tuple[list[np.ndarray], list[float]]:
    engine = Engine(model, batch=1, record=True)
    jobs = [Job(episode_seed(seed, EVAL_STREAM, e), policy.episode, e) for e in range(episodes)]
    results = engine.run(jobs)
    return [np.array(engine.traces[e].poses) for e in range(episodes)], [r.ret for r in results]


def bus_run(
    policy, model, seed: int, episodes: int = 1, clock: str = "lockstep", per_process: int = 1, **kw
) -> tuple[Bus, list[dict]]:
    ticks: list[dict] = []
    spec = RunSpec(model.table, seed, EVAL_STREAM, episodes, clock, **kw)
    bus = Bus(spec, policy, on_env=ticks.append, per_process=per_process)
    bus.run(until=600.0)
    return bus, ticks


def poses_of(ticks: list[dict], episode: int) -> np.ndarray:
    return np.array([t["poses"] for t in ticks if t["episode"] == episode])


def run_until(bus: Bus, done, until: float = 600.0) -> None:
    """Step ``bus`` (started) until ``done()``; fail past ``until`` s of virtual time."""
    while not done():
        assert bus.now <= until, "the run never got there"
        bus.step()


def started(policy, model, clock: str, **run) -> tuple[Bus, list[dict]]:
    """A bus of one episode of seed 7 under ``policy``, begun; and the environment messages it will record."""
    ticks: list[dict] = []
    bus = Bus(RunSpec(model.table, 7, EVAL_STREAM, 1, clock, **run), policy, on_env=ticks.append)
    bus.start()
    return bus, ticks


@pytest.fixture(scope="module")
def box_policy(policies):
    return policy_file.load(policies["box"])


@pytest.fixture(scope="module")
def convoy_policy(policies):
    """The convoy's policy in episodes of 10 s (304 ticks) instead of 60, switching behavior at least every 2.5 s
    (the dwell limit; 30 s in the shipped configuration): a few switches an episode."""
    from swarm.model import Model

    loaded, model = policy_file.load(policies["convoy"])
    short = {"mission": {"duration": 10.0}, "switching": {"dwell_limit": 2.5}}
    return loaded, Model.from_config(config.merge(model.table, short, "test"))


@pytest.mark.parametrize("mission, per_process", [("box", 1), ("convoy", 1), ("box", 3), ("convoy", 2)])
def test_a_lockstep_episode_is_the_engines_bit_for_bit(mission, per_process, box_policy, convoy_policy, monkeypatch):
    """Two episodes (the reset between them too): the box's to the goal, the convoy's short ones with a switch
    every few seconds; robots alone, or several to a process computed together."""
    import swarm.nodes.robot

    calls: list[int] = []  # how many robots each call of the law computed
    law = swarm.nodes.robot.robots_control
    monkeypatch.setattr(
        swarm.nodes.robot, "robots_control", lambda lib, rows, *a: calls.append(rows.size) or law(lib, rows, *a)
    )
    loaded, model = {"box": box_policy, "convoy": convoy_policy}[mission]
    bus, ticks = bus_run(loaded.policy, model, seed=7, episodes=2, per_process=per_process)
    assert max(calls) == per_process  # (together, when they share a process)
    expected, returns = engine_run(loaded.policy, model, seed=7, episodes=2)
    for e in range(2):
        assert np.array_equal(poses_of(ticks, e), expected[e])  # not close: equal
    assert [e.ret for e in bus.coordinator.finished] == returns
    assert all(node.rejected.total == 0 for node in (bus.world, bus.coordinator, *bus.robots))


def test_learning_online_is_the_engines_algorithm_1_bit_for_bit(box):
    """`--learn` in lockstep: the coordinator's Q-table and parameter store after two episodes are the
    engine's (one actor), and it checkpoints after each episode."""
    from swarm.engine import learner_generator
    from swarm.training import train

    saved: list[int] = []
    learner = Learner(box.library, box.mission, box.learning, learner_generator(5))
    learning = Learning(learner, 2, lambda _, done: saved.append(done))
    bus = Bus(RunSpec(box.table, 5, TRAIN_STREAM, 2, "lockstep"), learning=learning)
    bus.run(until=600.0)
    expected, results = train(box, episodes=2, seed=5, actors=1)
    assert [e.ret for e in bus.coordinator.finished] == [r.ret for r in results]
    assert np.array_equal(learner.q, expected.q)
    assert np.array_equal(learner.store.theta, expected.store.theta)
    assert np.array_equal(learner.store.phi, expected.store.phi)
    assert saved == [1, 2]


def test_a_real_time_episode_on_an_idle_bus_is_never_late(box_policy):
    loaded, model = box_policy
    bus, ticks = bus_run(loaded.policy, model, seed=7, clock="realtime")
    assert ticks[-1]["ended"] and ticks[-1]["late"] == 0
    assert [t["step"] for t in ticks] == list(range(len(ticks)))
    assert bus.now == pytest.approx(len(ticks) * model.dt, rel=0.01)  # one period a tick, on the virtual clock


def test_garbage_is_dropped_and_counted_by_its_receivers_and_the_episode_is_the_engines(box_policy):
    loaded, model = box_policy
    bus, ticks = started(loaded.policy, model, "lockstep")
    run_until(bus, lambda: bus.world.tick >= 50)
    nan_cmd = msgpack.packb(
        {"v": wire.SCHEMA_VERSION, "k": "cmd", "tick": 50, "epoch": 0, "robot": 1, "linear": float("nan")}
    )
    bus.inject("cmd", 1, nan_cmd)
    bus.inject("odom", 0, b"\xc1 not msgpack")
    bus.inject("params", None, msgpack.packb({"v": wire.SCHEMA_VERSION, "k": "params", "tick": "soon", "epoch": 0}))
    bus.inject(
        "cmd",
        2,
        wire.encode(
            "cmd", tick=50, epoch=0, robot=3, linear=0.0, angular=0.0, share=0.0, rejected=0, horizon=0, sights=[]
        ),
    )
    overflowing = dict(tick=50, epoch=0, robot=1, linear=0.0, angular=0.0, share=0.0, horizon=0, sights=[])
    bus.inject("cmd", 1, wire.encode("cmd", rejected=2**63, **overflowing))  # it killed the coordinator (issue 28)
    run_until(bus, lambda: bus.coordinator.done)
    expected, returns = engine_run(loaded.policy, model, seed=7)
    assert np.array_equal(poses_of(ticks, 0), expected[0])
    assert bus.world.rejected.total == 3 and bus.coordinator.rejected.total == 3  # the three commands each
    assert bus.coordinator.rejected.counts["out of range"] == 1
    assert bus.robots[0].rejected.total == 2  # the malformed odometry, the bad parameters
    assert all(bus.robots[i].rejected.total == 1 for i in (1, 2, 3, 4))  # the bad parameters


@pytest.mark.parametrize(
    "kind, tick, sender, to",
    [
        ("odom", 10, None, "2"),
        ("params", 20, None, "2"),
        ("state", 30, None, "2"),
        ("behavior", "the first switch", None, "2"),
        ("cmd", 40, 2, "world"),
        ("cmd", 40, 2, "coordinator"),
        ("env", 50, None, "coordinator"),
    ],
)
def test_a_lost_message_is_sent_again_and_the_lockstep_episode_is_still_the_engines(
    kind, tick, sender, to, convoy_policy
):
    """Lockstep resends, whichever message is lost: the world puts a silent robot's odometry again, the
    coordinator a stuck tick's behavior and parameters, a robot asks a silent neighbour for its state, and one
    asked again for its command sends it again. A command the world had but the coordinator lost (the world went
    on, the robot with it) the coordinator asks the world for, and an environment too (the world kept its last few:
    lost as a link went down, it stalled the run for good). A behavior is lost at the episode's first switch."""
    loaded, model = convoy_policy
    ticks: list[dict] = []
    if tick == "the first switch":
        first = Engine(model, 1).run([Job(episode_seed(7, EVAL_STREAM, 0), loaded.policy.episode, 0)])[0].intervals[0]
        tick = first.end + 1  # the behavior message names the tick the new behavior first runs

    def lose(d) -> bool:  # the first message of ``kind`` of ``tick`` on its way to ``to`` (a command: from robot 2)
        if d.kind != kind or isinstance(d.msg, str) or d.msg["tick"] != tick or (sender and d.robot != sender):
            return False
        return not bus.lost and d.to == to

    bus = Bus(RunSpec(model.table, 7, EVAL_STREAM, 1, "lockstep"), loaded.policy, on_env=ticks.append, lose=lose)
    bus.run(until=600.0)
    assert len(bus.lost) == 1 and bus.lost[0].kind == kind
    expected, returns = engine_run(loaded.policy, model, seed=7)
    assert np.array_equal(poses_of(ticks, 0), expected[0])
    assert [e.ret for e in bus.coordinator.finished] == returns


def test_a_command_and_the_next_environment_both_lost_to_the_coordinator_do_not_stall_lockstep(convoy_policy):
    """A link down across two ticks (a coordinator stopped past its lease): robot 2's command of tick 40 and the
    environment of tick 41 both lost on their way to the coordinator. The world went on to tick 41 and waits for
    its parameters; the coordinator, still at tick 40, could not tell the world had gone on, never asked it for the
    command, and the run stalled ('no command for tick 31 from robot(s) [0, 1, 2, 3, 4]' in the SIGSTOP test)."""
    loaded, model = convoy_policy
    ticks: list[dict] = []
    lost = {("cmd", 40), ("env", 41)}

    def lose(d) -> bool:
        if d.to != "coordinator" or isinstance(d.msg, str) or (d.kind, d.msg["tick"]) not in lost:
            return False
        if d.kind == "cmd" and d.robot != 2:
            return False
        lost.discard((d.kind, d.msg["tick"]))
        return True

    bus = Bus(RunSpec(model.table, 7, EVAL_STREAM, 1, "lockstep"), loaded.policy, on_env=ticks.append, lose=lose)
    bus.run(until=600.0)
    assert sorted((d.kind, d.msg["tick"]) for d in bus.lost) == [("cmd", 40), ("env", 41)]
    expected, returns = engine_run(loaded.policy, model, seed=7)
    assert np.array_equal(poses_of(ticks, 0), expected[0])
    assert [e.ret for e in bus.coordinator.finished] == returns


def test_a_robot_restarted_mid_behavior_asks_for_it_and_the_lockstep_episode_is_the_engines(convoy_policy):
    """Robot 2 dies at tick 200, in the middle of a behavior (the world pauses the tick, without timing out, for
    30 s of virtual time) and starts again knowing nothing: it asks for the running behavior, and the episode goes
    on as if nothing happened."""
    loaded, model = convoy_policy
    bus, ticks = started(loaded.policy, model, "lockstep")
    run_until(bus, lambda: bus.world.tick >= 200)
    bus.lose(2)
    paused_at, tick = bus.now, bus.world.tick
    run_until(bus, lambda: bus.now >= paused_at + 30.0)
    assert bus.world.tick == tick and bus.world.missing() == ["robot 2"]
    assert bus.status is not None and bus.status["waiting"] == ["robot 2"]
    bus.restore(2)
    run_until(bus, lambda: bus.coordinator.done)
    expected, returns = engine_run(loaded.policy, model, seed=7)
    assert np.array_equal(poses_of(ticks, 0), expected[0])
    assert [e.ret for e in bus.coordinator.finished] == returns
    assert bus.coordinator.finished[0].paused >= 29.0


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_degraded_a_lost_robot_is_left_out_and_taken_back_once_it_commands(clock, box_policy):
    """`--degrade`: robot 3 lost at tick 100. Within a tick the coordinator rebuilds the running behavior's graph
    for robots 0, 1, 2, 4 (a new epoch), the world goes on and holds robot 3 where it stands. Robot 3 restarted
    at tick 200 stands by until it commands, then it is in the team again: a graph over all five."""
    loaded, model = box_policy
    bus, ticks = started(loaded.policy, model, clock, degrade=True)
    run_until(bus, lambda: bus.world.tick >= 100)
    bus.lose(3)
    epoch = bus.coordinator.epoch
    run_until(bus, lambda: bus.world.tick >= 103)
    assert bus.coordinator.members().tolist() == [0, 1, 2, 4] and bus.coordinator.epoch > epoch
    held = ticks[-1]["poses"][3]
    run_until(bus, lambda: bus.world.tick >= 200)
    assert ticks[-1]["poses"][3] == held  # held where it stood
    assert bus.world.tick >= 200  # no pause
    bus.restore(3)
    run_until(bus, lambda: bus.coordinator.members().tolist() == [0, 1, 2, 3, 4] or bus.coordinator.done)
    assert bus.coordinator.members().tolist() == [0, 1, 2, 3, 4], "robot 3 was never taken back"
    back_at = bus.world.tick
    run_until(bus, lambda: bus.coordinator.done)
    assert ticks[-1]["poses"][3] != held and bus.world.tick > back_at
    episode = bus.coordinator.finished[0]
    assert episode.degraded == pytest.approx((back_at - 101) * model.dt, abs=3 * model.dt)
    assert episode.paused == 0.0


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_a_share_under_another_epoch_is_refused_and_counted_but_a_late_one_is_not_in_real_time(clock, convoy_policy):
    """A command of a behavior not yet decided is refused ("wrong epoch") in both clocks; one of an earlier
    behavior is refused in lockstep ("stale epoch": no robot computing honestly sends it) and only ignored in
    real time (a robot still on the previous behavior is late, not bad)."""
    loaded, model = convoy_policy
    bus, _ = started(loaded.policy, model, clock)
    run_until(bus, lambda: bus.coordinator.epoch >= 1 and bus.world.tick > 5)
    c, k = bus.coordinator, bus.world.tick

    def share(epoch: int) -> None:
        cmd = wire.encode(
            "cmd", tick=k, epoch=epoch, robot=1, linear=0.0, angular=0.0, share=0.0, rejected=0, horizon=0, sights=[]
        )
        c.receive("cmd", wire.decode("cmd", cmd, bus.context), bus.now)

    share(c.epoch + 5)
    share(c.epoch - 1)
    expected = {"wrong epoch": 1, "stale epoch": 1} if clock == "lockstep" else {"wrong epoch": 1}
    assert dict(c.rejected.counts) == expected
    run_until(bus, lambda: c.done)
    assert c.rejected_counts()["total"] == sum(expected.values())


def test_in_real_time_a_lost_robot_holds_the_tick_until_it_is_back(box_policy):
    """Real time, no --degrade: robot 2 lost at tick 100; the world publishes no tick while it is gone (every robot
    stopped), the status names it, and once it is back the episode goes on to its end, marked paused."""
    loaded, model = box_policy
    bus, ticks = started(loaded.policy, model, "realtime")
    run_until(bus, lambda: bus.world.tick >= 100)
    bus.lose(2)
    lost_at, published = bus.now, len(ticks)
    run_until(bus, lambda: bus.now >= lost_at + 5.0)
    assert len(ticks) <= published + 1  # at most the tick already under way
    assert bus.status is not None and bus.status["waiting"] == ["robot 2"]
    bus.restore(2)
    run_until(bus, lambda: bus.coordinator.done)
    assert ticks[-1]["ended"] and [t["step"] for t in ticks] == list(range(len(ticks)))
    assert 4.9 <= bus.coordinator.finished[0].paused <= 5.2


@pytest.mark.parametrize("latency, jitter", [(0.1, 0.05), (0.3, 0.1)])
def test_late_messages_never_bring_robots_inside_the_safety_distance(latency, jitter, box_policy):
    """Real time, every message late by ``latency`` ± ``jitter`` s (the bus's clock, no machine in the way): the
    robots allow for how stale what they know is (their safety distance grows with it, and the world stops a
    command older than its robot allowed for), so no pair ever comes inside the safety distance, no body touches
    another or a wall, and every pose stays in the arena. At 0.1 s the goal is still reached."""
    loaded, model = box_policy
    ticks: list[dict] = []
    spec = RunSpec(model.table, 7, EVAL_STREAM, 1, "realtime")
    bus = Bus(spec, loaded.policy, latency=latency, jitter=jitter, on_env=ticks.append)
    bus.run(until=600.0)
    last, arena = ticks[-1], model.arena
    poses = np.array([t["poses"] for t in ticks])
    assert last["ended"] and last["late"] > 0.9 * len(ticks)  # every tick late: the links are slow
    assert last["collisions"] == 0 and last["contacts"] == 0, (last["collisions"], last["min_separation"])
    assert last["min_separation"] >= model.barrier.safety_distance
    assert (poses[..., 0] >= arena.x_min).all() and (poses[..., 0] <= arena.x_max).all()
    assert (poses[..., 1] >= arena.y_min).all() and (poses[..., 1] <= arena.y_max).all()
    if latency <= 0.1:
        assert last["reached"]
    # The episode's summary says how unhealthy it was: its late share, and command ages of two legs' latency.
    (episode,) = bus.coordinator.finished
    assert episode.late == pytest.approx(last["late"] / last["step"]) and episode.late > 0.9
    assert 2 * (latency - jitter) <= episode.command_age_p50 <= 2 * (latency + jitter)
    assert episode.command_age_p50 <= episode.command_age_p99 <= 2 * (latency + jitter) + model.dt


@pytest.mark.claims  # (20 s: the team-size claims' tier)
def test_fifty_robots_five_to_a_process_are_the_engines_bit_for_bit():
    """At 50 robots (issue 29), packed as `swarm up` packs 100 (five to a process) and computed together, a short
    convoy episode under behaviors drawn at random (a switch every 2.5 s at the latest) is the engine's, pose for
    pose."""
    from swarm.model import Model
    from swarm.policies import RandomPolicy

    short = {"mission": {"duration": 5.0}, "switching": {"dwell_limit": 2.5}}
    model = Model.from_config(config.merge(config.load("convoy", robots=50), short, "test"))
    policy = RandomPolicy(model.library)
    bus, ticks = bus_run(policy, model, seed=7, episodes=1, per_process=5)
    expected, returns = engine_run(policy, model, seed=7, episodes=1)
    assert len(bus.coordinator.finished) == 1 and np.array_equal(poses_of(ticks, 0), expected[0])
    assert [e.ret for e in bus.coordinator.finished] == returns


def test_a_run_stopped_inside_an_episode_keeps_it_as_partial(box_policy):
    """The coordinator's account of a run stopped mid-episode holds that episode's record so far (issue 32: Ctrl-C
    lost it): its last tick taken, the return accrued until then (the box's rewards are all negative: above the
    whole episode's), not reached; once the episode has finished there is nothing partial."""
    loaded, model = box_policy
    bus, ticks = started(loaded.policy, model, "lockstep")
    run_until(bus, lambda: bus.world.tick >= 50)
    partial = bus.coordinator.partial()
    assert partial is not None and partial.episode == 0 and not partial.reached
    assert partial.steps == bus.coordinator.last_env["step"] and partial.ret < 0
    assert bus.coordinator.outcome(None)["partial"]["return"] == partial.ret
    run_until(bus, lambda: bool(bus.coordinator.finished))
    assert bus.coordinator.finished[0].ret < partial.ret and bus.coordinator.partial() is None
    assert bus.coordinator.outcome(None)["partial"] is None
