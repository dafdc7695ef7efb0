"""Training: Algorithm 1 over many episodes in the batched engine.

``actors`` episodes run at once, as parallel actors that share one Q-table and
one store of tuned parameters: each closes its intervals into the shared table
in slot order, so a run is deterministic for a given seed and actor count.
Episode ``k`` explores with the ε of the schedule at ``k`` and learns at the α of
its own schedule (both decay exponentially over the episodes).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from swarm.engine import TRAIN_STREAM, Engine, EpisodeResult, Job, episode_seed, learner_generator
from swarm.learning import schedules
from swarm.model import Model
from swarm.policies import EpisodePolicy, Learner, TrainedPolicy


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
    learner = Learner(model.library, model.mission, spec, learner_generator(seed))
    epsilons, alphas = schedules(spec, episodes)
    jobs = [
        Job(episode_seed(seed, TRAIN_STREAM, k), _scheduled(learner, float(epsilons[k]), float(alphas[k])), k)
        for k in range(episodes)
    ]
    callback = None if on_episode is None else (lambda result: on_episode(result, float(epsilons[result.index])))
    results = Engine(model, batch=min(actors, episodes)).run(jobs, on_result=callback)
    return learner.trained(), sorted(results, key=lambda r: r.index)


def _scheduled(learner: Learner, epsilon: float, alpha: float) -> Callable[[np.random.Generator], EpisodePolicy]:
    """An episode's policy: the shared learner at this episode's ε and α (its generator is not needed)."""
    return lambda rng: learner.episode_with(epsilon, alpha)
