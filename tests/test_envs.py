"""The Gymnasium environments (swarm.envs): Gymnasium's own checks, and an episode equal to the engine's — so to
`swarm eval`'s — for the same seed and actions."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

import swarm.envs
from swarm import policy_file
from swarm.engine import EVAL_STREAM, TRAIN_STREAM, Engine, Job, episode_generators, episode_seed, learner_generator
from swarm.evaluation import evaluate
from swarm.learning import epsilon_greedy, q_update, schedules
from swarm.policies import Learner
from swarm.training import train


@pytest.mark.parametrize("env_id", sorted(swarm.envs.IDS.values()))
def test_every_mission_passes_gymnasiums_checks(env_id):
    env = gym.make(env_id)
    check_env(env.unwrapped)
    assert env.action_space == gym.spaces.Discrete(len(env.unwrapped.model.library.behaviors))
    assert env.observation_space == gym.spaces.Discrete(env.unwrapped.model.mission.n_states)


def test_without_tuning_the_action_gives_the_parameters_and_the_arena_is_drawn():
    env = gym.make("swarm/Search-v0", tuning=False, robots=4, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=True)
    env.reset(seed=2)
    lib = env.unwrapped.model.library
    m = lib.index("sweep")
    _, _, _, _, info = env.step({"behavior": m, "theta": np.array([0.5]), "phi": np.array([0.2, -0.3])})
    assert info["behavior"] == "sweep" and info["theta"] == pytest.approx(0.5 * (lib.theta_lo[m] + lib.theta_hi[m]))
    m = lib.index("static_formation")  # not tuned: its φ stays where the action put it
    _, _, _, _, info = env.step({"behavior": m, "theta": np.array([0.0]), "phi": np.array([1.0, -1.0])})
    assert info["theta"] == lib.theta_lo[m] and info["phi"] == (lib.phi_hi.real, lib.phi_lo.imag)
    image = env.render()
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3 and image.std() > 0


def _episode(env, seed: int, act) -> list[tuple]:
    state, _ = env.reset(seed=seed)
    steps = []
    while True:
        action = act(state)
        state, reward, terminated, truncated, info = env.step(action)
        steps.append((action, reward, state, terminated, truncated, info["duration"]))
        if terminated or truncated:
            return steps


def test_a_seed_gives_the_same_episode_for_the_same_actions():
    env = gym.make("swarm/Convoy-v0")
    first = _episode(env, 5, lambda s: s % 3)
    second = _episode(env, 5, lambda s: s % 3)
    assert first == second and len(first) > 2
    assert first[-1][4]  # the convoy has no goal: its episode ends at the time limit


def test_the_episode_is_swarm_evals_for_the_same_seed_and_actions(policies):
    """A trained policy's greedy choices, played on swarm/Box-v0 from reset(seed=7) with its start, give the
    episode `swarm eval --seed 7` runs first: interval by interval the same rewards, the same length."""
    loaded, model = policy_file.load(policies["box"])
    q = loaded.policy.q
    assert all(np.sum(row == row.max()) == 1 for row in q)  # greedy without ties: no draw to reproduce
    expected = evaluate(model, [loaded.policy], episodes=1, seed=7)["trained"][0]
    env = gym.make("swarm/Box-v0")
    env.reset(seed=7)
    # The policy's start for that episode (its learned θ, the episode's own φ), drawn from the episode's generator.
    start = loaded.policy.episode(episode_generators(episode_seed(7, EVAL_STREAM, 0))[1])
    env.unwrapped.store = start.store  # type: ignore[attr-defined]
    played = []
    state = env.unwrapped.teams.observe(0)
    while True:
        state, reward, terminated, truncated, info = env.step(int(np.argmax(q[state])))
        played.append(reward)
        if terminated or truncated:
            break
    assert played == [interval.reward for interval in expected.intervals]
    result = env.unwrapped.result
    assert terminated == expected.reached and result.steps == expected.steps and result.ret == expected.ret


def test_bad_actions_and_steps_out_of_turn_are_refused():
    env = gym.make("swarm/Box-v0").unwrapped
    with pytest.raises(RuntimeError, match="step before reset"):
        env.step(0)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must be a behavior 0..4"):
        env.step(7)
    with pytest.raises(ValueError, match="render_mode must be one of"):
        swarm.envs.SwarmEnv("box", render_mode="human")


def test_the_engine_waits_for_a_decision_left_for_later_and_the_episode_is_unchanged(policies):
    """Engine.steps: a policy that leaves every decision for later (here answered with the trained policy's own),
    in a batch of three, gives the episodes Engine.run gives with the policy deciding at once."""
    loaded, model = policy_file.load(policies["box"])
    jobs = [Job(episode_seed(7, EVAL_STREAM, i), loaded.policy.episode, i) for i in range(3)]
    at_once = {r.index: r for r in Engine(model, 3).run(jobs)}

    class Later:
        def __init__(self, inner):
            self.inner, self.asked = inner, None

        def decide(self, s, env, rng):
            self.asked = (s, env, rng)
            return None

        def interval_ended(self, *args):
            self.inner.interval_ended(*args)

    engine, results = Engine(model, 3), []
    for waiting in engine.steps(
        [Job(j.seed, lambda rng: Later(loaded.policy.episode(rng)), j.index) for j in jobs], results
    ):
        for b in waiting:
            later = engine.coordinator.policies[b]  # the team's own policy, which asked
            assert isinstance(later, Later)
            engine.coordinator.resolve(b, later.inner.decide(*later.asked))
    assert {r.index: (r.ret, r.steps, r.intervals) for r in results} == {
        i: (r.ret, r.steps, r.intervals) for i, r in at_once.items()
    }


def test_the_vector_environment_is_its_sub_environments_run_apart(tmp_path):
    """swarm's vector environment (one batched engine) against Gymnasium's SyncVectorEnv of single environments,
    same-step autoreset both: the same states, rewards, ends and final states, step for step, across episode
    ends (short episodes and dwell limits, so that they come soon)."""
    n, short = 4, tmp_path / "short.toml"
    short.write_text("[mission]\nduration = 12.0\n[switching]\ndwell_limit = 3.0\n")
    ours = gym.make_vec(
        "swarm/Box-v0", num_envs=n, vectorization_mode="vector_entry_point", robots=3, config_file=short
    )
    apart = gym.vector.SyncVectorEnv(
        [lambda: swarm.envs.SwarmEnv("box", robots=3, config_file=short) for _ in range(n)],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    assert ours.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    a, _ = ours.reset(seed=11)
    b, _ = apart.reset(seed=11)
    assert np.array_equal(a, b)
    rng, ends = np.random.default_rng(0), 0
    for _ in range(30):
        actions = rng.integers(0, ours.single_action_space.n, n)
        a, ra, ta, ua, ia = ours.step(actions)
        b, rb, tb, ub, ib = apart.step(actions)
        assert np.array_equal(a, b) and np.array_equal(ra, rb) and np.array_equal(ta, tb) and np.array_equal(ua, ub)
        if "final_obs" in ib:
            assert np.array_equal(ia["_final_obs"], ib["_final_obs"])
            assert all(ia["final_obs"][i] == ib["final_obs"][i] for i in np.flatnonzero(ib["_final_obs"]))
            ends += int(ib["_final_obs"].sum())
    assert ends >= 2  # the run crossed episode ends


def test_the_projects_q_learning_on_the_environment_learns_swarm_trains_table(tmp_path):
    """Algorithm 1 written as a loop over swarm/Box-v0 — ε-greedy on the table, the Q-update after each step, the
    behaviors' parameters tuned in the environment — learns the table `swarm train` learns with the same seed
    (one actor: the loop runs one episode at a time), entry for entry. Short episodes, to be quick."""
    seed, episodes, short = 4, 6, tmp_path / "short.toml"
    short.write_text("[mission]\nduration = 30.0\n[switching]\ndwell_limit = 6.0\n")
    env = gym.make("swarm/Box-v0", robots=4, episodes="train", config_file=short)
    model = env.unwrapped.model
    trained, _ = train(model, episodes=episodes, seed=seed, actors=1)

    learner = Learner(model.library, model.mission, model.learning, learner_generator(seed))
    epsilons, alphas = schedules(model.learning, episodes)
    for k in range(episodes):
        state, info = env.reset(seed=seed if k == 0 else None)  # then each reset the next training episode
        assert (info["seed"], info["episode"]) == (seed, k)
        env.unwrapped.store = learner.store  # one store, tuned across episodes, as the learner's actors share
        rng = episode_generators(episode_seed(seed, TRAIN_STREAM, k))[1]  # what the engine hands the policy
        done = False
        while not done:
            behavior = epsilon_greedy(learner.q[state], float(epsilons[k]), rng)
            after, reward, terminated, truncated, _ = env.step(behavior)
            done = terminated or truncated
            q_update(learner.q, state, behavior, reward, after, done, float(alphas[k]), model.learning.gamma)
            state = after
    assert np.array_equal(learner.q, trained.q) and learner.q.std() > 0
    assert np.array_equal(learner.store.theta, trained.store.theta)
    assert np.array_equal(learner.store.phi, trained.store.phi)


@pytest.mark.filterwarnings("ignore:.*Box observation space (minimum|maximum) value is:UserWarning")  # unbounded
@pytest.mark.parametrize("mission", ["box", "search"])
def test_the_continuous_observation_is_where_the_team_and_its_object_are(mission):
    env = gym.make(f"swarm/{mission.capitalize()}-v0", robots=4, observation="features")
    check_env(env.unwrapped)
    names = swarm.envs.FEATURES
    observation, _ = env.reset(seed=3)
    teams = env.unwrapped.teams
    x = teams.engine.world.points(0)
    features = dict(zip(names, observation["features"]))
    assert (features["centroid_x"], features["centroid_y"]) == pytest.approx((x.mean().real, x.mean().imag))
    assert features["spread"] == pytest.approx(np.sqrt(np.mean(np.abs(x - x.mean()) ** 2)))
    goal = env.unwrapped.model.mission.goal - x.mean()
    assert (features["goal_x"], features["goal_y"]) == pytest.approx((goal.real, goal.imag))
    box = teams.engine.world.env["box"][0] - x.mean()
    seen = (features["object_x"], features["object_y"])
    assert seen == (pytest.approx((box.real, box.imag)) if mission == "box" else (0.0, 0.0))  # the search: not found
    observation, _, _, _, info = env.step(0)
    assert observation["state"] in env.observation_space["state"] and observation["features"][-1] >= 0
    assert (
        info["ended_by"] != "converged"
        or observation["features"][-1] <= env.unwrapped.model.library.energy_threshold[0]
    )


def _short(tmp_path) -> Path:
    short = tmp_path / "short.toml"
    short.write_text("[mission]\nduration = 20.0\n[switching]\ndwell_limit = 4.0\n")
    return short


def test_the_parallel_environment_passes_pettingzoos_checks(tmp_path):
    env = swarm.envs.parallel_env(mission="box", robots=4, config_file=_short(tmp_path))
    parallel_api_test(env, num_cycles=40)
    assert env.possible_agents == ["robot_0", "robot_1", "robot_2", "robot_3"]


def test_the_team_runs_the_behavior_most_robots_propose_and_each_sees_only_its_neighbours(tmp_path):
    """Ties go to the lowest index; a team whose robots all propose what a single environment's agent chooses
    runs the single environment's episode; a robot's neighbours are those of the graph that ran last."""
    assert swarm.envs.agreed([2, 0, 2, 0, 1], 5) == 0 and swarm.envs.agreed([3, 1, 3], 5) == 3
    short = _short(tmp_path)
    team = swarm.envs.parallel_env(mission="box", robots=4, config_file=short)
    single = swarm.envs.SwarmEnv("box", robots=4, config_file=short)
    observations, _ = team.reset(seed=5)
    state, _ = single.reset(seed=5)
    assert all(o["state"] == state and not o["mask"].any() for o in observations.values())  # no graph yet
    lib = team.model.library
    chain, ring = lib.index("leader_follower"), lib.index("cyclic_pursuit")
    for behavior in (chain, ring, chain):
        votes = {a: (behavior if k != 3 else (behavior + 1) % len(lib.behaviors)) for k, a in enumerate(team.agents)}
        observations, rewards, terminated, truncated, infos = team.step(votes)
        state, reward, done, cut, info = single.step(behavior)
        assert infos["robot_0"]["behavior"] == lib.names[behavior] == info["behavior"]
        assert set(rewards.values()) == {reward} and set(terminated.values()) == {done}
        graph = team.env.teams.engine.coordinator.graph
        for i, agent in enumerate(team.possible_agents):
            others = [j for j in range(4) if j != i]
            assert list(observations[agent]["mask"]) == [int(j in graph.neighbours(0, i)) for j in others]
            assert observations[agent]["state"] == state
            seen = observations[agent]["neighbours"][observations[agent]["mask"] == 1]
            x = team.env.teams.engine.world.centre[0]
            assert np.allclose(
                seen[:, 0] + 1j * seen[:, 1], [x[j] - x[i] for j in others if j in graph.neighbours(0, i)]
            )
        # the chain: the ends hear one robot, the others two; the ring: each its two on the cycle
        counts = sorted(int(o["mask"].sum()) for o in observations.values())
        assert counts == ([1, 1, 2, 2] if behavior == chain else [2, 2, 2, 2])
    with pytest.raises(ValueError, match="every agent proposes a behavior: none from"):
        team.step({"robot_0": 0})
