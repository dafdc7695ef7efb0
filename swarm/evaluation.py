"""Evaluation (SPEC §5): every policy on the same unseen seeds, a table and a plot.

Episode ``i`` of an evaluation starts from the same robots, target or box and
disturbance for every policy compared (seed stream :data:`EVAL_STREAM`, never
used in training), and each episode's policy acts on its own copy of what it
learned, so a result does not depend on which other episodes shared its batch.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from swarm.engine import EVAL_STREAM, Engine, EpisodeResult, Job, episode_seed
from swarm.model import Model
from swarm.policies import AdhocPolicy, Policy, RandomPolicy, SinglePolicy, TrainedPolicy

EVAL_BATCH = 256  # episodes in flight at once: large enough to amortise the step, small enough for the cache


def policies_to_compare(model: Model, trained: TrainedPolicy) -> list[Policy]:
    """Trained, random, ad-hoc (convoy), and every behavior alone, fixed and tuned."""
    lib = model.library
    policies: list[Policy] = [trained, RandomPolicy(lib)]
    if model.mission.has_adhoc:
        policies.append(AdhocPolicy(lib, model.mission))
    for m in range(len(lib.behaviors)):
        policies.append(SinglePolicy(lib, m, tune=False, name=f"single:{lib.names[m]}"))
        policies.append(SinglePolicy(lib, m, tune=True, name=f"single:{lib.names[m]}:tuned"))
    return policies


def evaluate(
    model: Model,
    policies: list[Policy],
    episodes: int = 50,
    seed: int = 0,
    batch: int = EVAL_BATCH,
    on_episode: Callable[[EpisodeResult], None] | None = None,
) -> dict[str, list[EpisodeResult]]:
    """Run each policy on episodes ``0..episodes-1`` of the evaluation stream of ``seed``."""
    jobs = []
    for p, policy in enumerate(policies):
        for i in range(episodes):
            jobs.append(Job(episode_seed(seed, EVAL_STREAM, i), policy.episode, p * episodes + i))
    results = Engine(model, batch=min(batch, len(jobs))).run(jobs, on_result=on_episode)
    by_policy: dict[str, list[EpisodeResult]] = {policy.name: [] for policy in policies}
    for result in sorted(results, key=lambda r: r.index):
        by_policy[policies[result.index // episodes].name].append(result)
    return by_policy


@dataclass(frozen=True)
class PolicySummary:
    """One row of the evaluation table."""

    mean_return: float
    std_return: float
    success_rate: float | None
    mean_time_to_goal: float | None
    collisions: int
    returns: list[float]

    def as_dict(self) -> dict:
        return {
            "mean_return": self.mean_return,
            "std_return": self.std_return,
            "success_rate": self.success_rate,
            "mean_time_to_goal": self.mean_time_to_goal,
            "collisions": self.collisions,
            "returns": self.returns,
        }


def summarise(model: Model, results: list[EpisodeResult]) -> PolicySummary:
    """Mean and spread of the returns; success and time to goal where the mission has a goal."""
    returns = [r.ret for r in results]
    has_goal = model.mission.has_goal
    times = [r.time_to_goal for r in results if r.time_to_goal is not None]  # the episodes that reached it
    return PolicySummary(
        mean_return=float(np.mean(returns)),
        std_return=float(np.std(returns)),
        success_rate=float(np.mean([r.reached for r in results])) if has_goal else None,
        mean_time_to_goal=float(np.mean(times)) if times else None,
        collisions=int(sum(r.collisions for r in results)),
        returns=returns,
    )


def normalised_score(summaries: dict[str, PolicySummary]) -> float | None:
    """``ρ = (J_trained - J_random) / (J_adhoc - J_random)`` (convoy only)."""
    if "adhoc" not in summaries:
        return None
    trained, random, adhoc = (summaries[k].mean_return for k in ("trained", "random", "adhoc"))
    return (trained - random) / (adhoc - random)


def margin(summaries: dict[str, PolicySummary]) -> dict | None:
    """What the learned sequence adds over the best behavior alone (by mean return, tuned or not): the mean of
    the episode-by-episode differences of return (every policy meets the same episodes) and its standard error."""
    singles = [name for name in summaries if name.startswith("single:")]
    if "trained" not in summaries or not singles:
        return None
    best = max(singles, key=lambda name: summaries[name].mean_return)
    difference = np.array(summaries["trained"].returns) - np.array(summaries[best].returns)
    se = float(difference.std(ddof=1) / np.sqrt(difference.size)) if difference.size > 1 else float("nan")
    return {"over": best, "difference": float(difference.mean()), "se": se}


def report(model: Model, by_policy: dict[str, list[EpisodeResult]]) -> dict:
    """The evaluation as one JSON-ready object (the shape ``swarm eval --json`` prints)."""
    summaries = {name: summarise(model, results) for name, results in by_policy.items()}
    episodes = len(next(iter(by_policy.values())))
    return {
        "mission": model.mission.name,
        "episodes": episodes,
        "rho": normalised_score(summaries),
        "margin": margin(summaries),
        "policies": {name: s.as_dict() for name, s in summaries.items()},
    }


def plot(report_: dict, path: Path, main: tuple[str, ...] = ("trained", "adhoc", "random")) -> None:
    """Return per evaluation episode, one line per policy, like the paper's Fig. 2 / Fig. 4."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 4.5), gridspec_kw={"width_ratios": [3, 2]})
    colors = {"trained": "tab:blue", "adhoc": "tab:red", "random": "tab:green"}
    policies = report_["policies"]
    for name in main:
        if name in policies:
            left.plot(policies[name]["returns"], marker="o", ms=3, color=colors[name], label=name)
    best_single = max(
        (n for n in policies if n.startswith("single:")), key=lambda n: policies[n]["mean_return"], default=None
    )
    if best_single:
        left.plot(policies[best_single]["returns"], ls="--", color="tab:gray", label=f"best alone: {best_single}")
    left.set_xlabel("evaluation episode")
    left.set_ylabel("return J")
    title = f"{report_['mission']}: {report_['episodes']} unseen episodes"
    if report_["rho"] is not None:
        title += f", ρ = {report_['rho']:.2f}"
    left.set_title(title)
    left.legend(fontsize=8)
    names = list(policies)
    means = [policies[n]["mean_return"] for n in names]
    stds = [policies[n]["std_return"] for n in names]
    right.barh(range(len(names)), means, xerr=stds, color=[colors.get(n, "tab:gray") for n in names])
    right.set_yticks(range(len(names)), names, fontsize=7)
    right.invert_yaxis()
    right.set_xlabel("mean return ± std")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
