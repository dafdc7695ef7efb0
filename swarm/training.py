"""Training: Algorithm 1 over many episodes in the batched engine.

``actors`` episodes run at once, as parallel actors that share one Q-table and
one store of tuned parameters: each closes its intervals into the shared table
in slot order, so a run is deterministic for a given seed and actor count.
Episode ``k`` explores with the ε of the schedule at ``k`` and learns at the α of
its own schedule (both decay exponentially over the episodes).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from swarm.engine import LEARNER_STREAM, TRAIN_STREAM, Engine, EpisodeResult, Job, episode_seed
from swarm.learning import exploration_rate
from swarm.model import Model
from swarm.policies import Learner, TrainedPolicy


def train(
    model: Model,
    episodes: int | None = None,
    seed: int = 0,
    actors: int | None = None,
    on_episode: Callable[[EpisodeResult, float], None] | None = None,
) -> tuple[TrainedPolicy, list[EpisodeResult]]:
    """Learn a policy; ``on_episode(result, epsilon)`` is called as each episode ends."""
    spec = model.learning
    episodes = spec.episodes if episodes is None else episodes
    actors = spec.actors if actors is None else actors
    learner = Learner(model.library, model.mission, spec, np.random.Generator(np.random.PCG64([seed, LEARNER_STREAM])))
    epsilons = exploration_rate(np.arange(episodes), episodes, spec.epsilon_start, spec.epsilon_end)
    # The learning rate decays the same way: early updates move fast, late ones average out the noise.
    alphas = exploration_rate(np.arange(episodes), episodes, spec.alpha, spec.alpha_end)
    jobs = [
        Job(
            episode_seed(seed, TRAIN_STREAM, k),
            (lambda rng, e=float(epsilons[k]), a=float(alphas[k]): learner.episode_with(e, a)),
            k,
        )
        for k in range(episodes)
    ]
    callback = None if on_episode is None else (lambda result: on_episode(result, float(epsilons[result.index])))
    results = Engine(model, batch=min(actors, episodes)).run(jobs, on_result=callback)
    return learner.trained(), sorted(results, key=lambda r: r.index)
