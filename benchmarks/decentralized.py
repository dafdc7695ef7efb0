"""Decentralized Q-learning against the central learner, over training seeds (a script, not a test; issue 31).

For each seed: trains the central learner (one table) and the robots' own tables (swarm.policies.
DecentralizedLearner), evaluates both on the same 50 unseen episodes, and prints each one's mean return and
success, the paired difference ± its standard error, and the robots' largest disagreement at the end (a share of
the table's range). Then the pooled difference over the seeds. With ``--plot FILE`` it also draws how the
robots' disagreement falls over the first episodes of a run with one actor (as the emulator learns: one episode
at a time), on a log scale.

    python benchmarks/decentralized.py [--mission search] [--seeds 0 1 2 3 4] [--plot docs/decentralized.png]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from swarm import config
from swarm.evaluation import evaluate
from swarm.learning import disagreement
from swarm.model import Model
from swarm.training import decentralized_learner, train, train_decentralized


def plot_disagreement(model: Model, path: str, episodes: int = 40) -> None:
    """The robots' largest disagreement after each of the first ``episodes`` episodes, one actor, seeds 0–2."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.6))
    for seed in (0, 1, 2):
        learner = decentralized_learner(model, seed)
        seen = [disagreement(learner.q)]

        def watch(result, epsilon, seen=seen, learner=learner) -> None:
            seen.append(disagreement(learner.q))

        train_decentralized(model, episodes, seed, actors=1, learner=learner, on_episode=watch)
        ax.semilogy(range(len(seen)), np.maximum(seen, 1e-17), marker=".", label=f"training seed {seed}")
    ax.axhline(0.01, color="grey", linestyle=":", label="1 % of the table's range")
    ax.set_xlabel("training episodes (one actor: one episode at a time)")
    ax.set_ylabel("largest disagreement\n(share of the table's range)")
    ax.set_title(f"{model.mission.name}, {model.n} robots: the robots' own Q-tables come together")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    print(f"plot written to {path}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mission", default="search")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--episodes", type=int, default=50, help="evaluation episodes a seed")
    parser.add_argument("--plot", default=None)
    args = parser.parse_args()
    model = Model.from_config(config.load(args.mission))
    print("| seed | central: mean J, success | decentralized: mean J, success | difference ± SE | disagreement |")
    print("|---:|---:|---:|---:|---:|")
    differences = []
    for seed in args.seeds:
        start = time.perf_counter()
        central, _ = train(model, seed=seed)
        learner = decentralized_learner(model, seed)
        voted, _ = train_decentralized(model, seed=seed, learner=learner)
        central.name, voted.name = "central", "decentralized"
        results = evaluate(model, [central, voted], episodes=args.episodes, seed=seed)
        a = np.array([r.ret for r in results["central"]])
        b = np.array([r.ret for r in results["decentralized"]])
        d = b - a
        differences.append(d)
        se = d.std(ddof=1) / np.sqrt(d.size)
        rate = {k: np.mean([r.reached for r in v]) for k, v in results.items()}
        print(
            f"| {seed} | {a.mean():.2f}, {rate['central']:.0%} | {b.mean():.2f}, {rate['decentralized']:.0%} | "
            f"{d.mean():+.2f} ± {se:.2f} | {disagreement(voted.q):.1e} |  ({time.perf_counter() - start:.0f} s)",
            flush=True,
        )
    pooled = np.concatenate(differences)
    se = pooled.std(ddof=1) / np.sqrt(pooled.size)
    print(f"pooled over seeds {args.seeds}: {pooled.mean():+.2f} ± {se:.2f} ({pooled.size} paired episodes)")
    if args.plot:
        plot_disagreement(model, args.plot)


if __name__ == "__main__":
    main()
