"""Training: Algorithm 1 over many episodes in the batched engine.

``actors`` episodes run at once, as parallel actors that share one Q-table and
one store of tuned parameters: each closes its intervals into the shared table
in slot order, so a run is deterministic for a given seed and actor count.
Episode ``k`` explores with the ε of the schedule at ``k`` and learns at the α of
its own schedule (both decay exponentially over the episodes).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np

from swarm.engine import TRAIN_STREAM, Engine, EpisodeResult, Job, episode_seed, learner_generator
from swarm.learning import schedules
from swarm.model import Model
from swarm.policies import DecentralizedLearner, EpisodePolicy, Learner, TrainedPolicy, VotedPolicy


def train(
    model: Model,
    episodes: int | None = None,
    seed: int = 0,
    actors: int | None = None,
    on_episode: Callable[[EpisodeResult, float], None] | None = None,
) -> tuple[TrainedPolicy, list[EpisodeResult]]:
    """Learn a policy; ``on_episode(result, epsilon)`` is called as each episode ends."""
    learner = Learner(model.library, model.mission, model.learning, learner_generator(seed))
    results = _learn(model, learner, episodes, seed, actors, on_episode)
    return learner.trained(), results


def train_decentralized(
    model: Model,
    episodes: int | None = None,
    seed: int = 0,
    actors: int | None = None,
    on_episode: Callable[[EpisodeResult, float], None] | None = None,
    learner: DecentralizedLearner | None = None,
) -> tuple[VotedPolicy, list[EpisodeResult]]:
    """Learn as :func:`train` does, the robots each with its own table (:class:`swarm.policies.DecentralizedLearner`).
    ``learner``: the one to train (:func:`decentralized_learner`), for a caller whose ``on_episode`` watches its
    tables (``learner.q``) as each episode ends."""
    learner = decentralized_learner(model, seed) if learner is None else learner
    results = _learn(model, learner, episodes, seed, actors, on_episode)
    return learner.trained(), results


def decentralized_learner(model: Model, seed: int = 0) -> DecentralizedLearner:
    """The learner :func:`train_decentralized` starts from for ``seed``."""
    return DecentralizedLearner(model.library, model.mission, model.learning, learner_generator(seed))


def _learn(
    model: Model,
    learner: Learner | DecentralizedLearner,
    episodes: int | None,
    seed: int,
    actors: int | None,
    on_episode: Callable[[EpisodeResult, float], None] | None,
) -> list[EpisodeResult]:
    """Run the training episodes into ``learner``; their results in episode order."""
    [results] = learn_together(model, [(learner, seed)], episodes, actors, on_episode)
    return results


def learn_together(
    model: Model,
    learners: Sequence[tuple[Learner | DecentralizedLearner, int]],
    episodes: int | None = None,
    actors: int | None = None,
    on_episode: Callable[[EpisodeResult, float], None] | None = None,
) -> list[list[EpisodeResult]]:
    """Train each ``(learner, seed)`` as :func:`train` would alone, all in one run of the engine: each learner's
    episodes in slots of their own (``actors`` of them), which take its jobs in the order a run of its own would.
    Teams share nothing but their learner, so each learns exactly what it would alone, to the last bit; the wider
    batch only makes a step cheaper per episode. Each learner's results in episode order."""
    spec = model.learning
    episodes = spec.episodes if episodes is None else episodes
    slots = min(spec.actors if actors is None else actors, episodes)
    epsilons, alphas = schedules(spec, episodes)
    # Learner r's episode k is job r·episodes + k: which learner a result is of, whichever slot ran it.
    queues = [
        iter(
            [
                Job(
                    episode_seed(seed, TRAIN_STREAM, k),
                    _scheduled(learner, float(epsilons[k]), float(alphas[k])),
                    r * episodes + k,
                )
                for k in range(episodes)
            ]
        )
        for r, (learner, seed) in enumerate(learners)
    ]

    def own(result: EpisodeResult) -> EpisodeResult:
        return replace(result, index=result.index % episodes)

    callback = (
        None if on_episode is None else (lambda result: on_episode(own(result), float(epsilons[own(result).index])))
    )
    finished: list[EpisodeResult] = []
    for waiting in Engine(model, batch=slots * len(learners)).steps(
        lambda b: next(queues[b // slots], None), finished, callback
    ):
        raise RuntimeError(f"teams {waiting} wait for a decision: a learner decides at once")
    apart: list[list[EpisodeResult]] = [[] for _ in learners]
    for result in sorted(finished, key=lambda r: r.index):
        apart[result.index // episodes].append(own(result))
    return apart


def _scheduled(
    learner: Learner | DecentralizedLearner, epsilon: float, alpha: float
) -> Callable[[np.random.Generator], EpisodePolicy]:
    """An episode's policy: the shared learner at this episode's ε and α (its generator is not needed)."""
    return lambda rng: learner.episode_with(epsilon, alpha)
