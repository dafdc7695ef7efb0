"""Evaluation (SPEC §5): every policy on the same unseen seeds, a table and a plot.

Episode ``i`` of an evaluation starts from the same robots, target or box and
disturbance for every policy compared (seed stream :data:`EVAL_STREAM`, never
used in training), and each episode's policy acts on its own copy of what it
learned, so a result does not depend on which other episodes shared its batch.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from swarm.engine import EVAL_STREAM, Engine, EpisodeResult, Job, Trace, episode_seed
from swarm.model import Model
from swarm.policies import AdhocPolicy, Policy, RandomPolicy, SinglePolicy

EVAL_BATCH = 256  # episodes in flight at once: large enough to amortise the step, small enough for the cache


def policies_to_compare(model: Model, trained: Policy) -> list[Policy]:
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
    record: Callable[[EpisodeResult, Trace, str], None] | None = None,
) -> dict[str, list[EpisodeResult]]:
    """Run each policy on episodes ``0..episodes-1`` of the evaluation stream of ``seed``; ``record``, if given,
    is handed each episode as it finishes, step by step, with its policy's name (its result's ``index`` is then
    the episode's: ``0..episodes-1``)."""
    jobs = []
    for p, policy in enumerate(policies):
        for i in range(episodes):
            jobs.append(Job(episode_seed(seed, EVAL_STREAM, i), policy.episode, p * episodes + i))
    engine = Engine(model, batch=min(batch, len(jobs)), record=record is not None)

    def finished(result: EpisodeResult) -> None:
        if record is not None:  # written as it ends, and forgotten: an evaluation's traces would fill the memory
            trace = engine.traces.pop(result.index)
            record(replace(result, index=result.index % episodes), trace, policies[result.index // episodes].name)
        if on_episode is not None:
            on_episode(result)

    results = engine.run(jobs, on_result=finished)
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


CONFIDENCE = 0.95  # the level of the intervals over training seeds


def seed_name(seed: int) -> str:
    """The name of the policy trained with ``seed`` in an evaluation over several training seeds."""
    return f"trained:seed{seed}"


def interval(values: list[float], level: float = CONFIDENCE, bounds: tuple[float, float] | None = None) -> dict:
    """The mean of ``values`` (one per training seed), their standard deviation and the Student-t confidence
    interval of the mean at ``level`` (none from a single value), within ``bounds`` if given (a rate's [0, 1])."""
    a = np.array(values, dtype=float)
    mean = float(a.mean())
    if a.size < 2:
        return {"mean": mean, "sd": None, "low": None, "high": None, "seeds": int(a.size)}
    from scipy.stats import t  # only here: its import costs a command that never reports over seeds

    sd = float(a.std(ddof=1))
    half = float(t.ppf(0.5 + level / 2, a.size - 1)) * sd / np.sqrt(a.size)
    low, high = mean - half, mean + half
    if bounds is not None:
        low, high = max(low, bounds[0]), min(high, bounds[1])
    return {"mean": mean, "sd": sd, "low": low, "high": high, "seeds": int(a.size)}


def seed_report(model: Model, by_policy: dict[str, list[EpisodeResult]], seed: int) -> dict:
    """The evaluation of the policy trained with ``seed`` against the others (those not trained), in the shape of
    :func:`report`: what the single-seed table and plot show."""
    others = {name: results for name, results in by_policy.items() if not name.startswith("trained:")}
    return report(model, {"trained": by_policy[seed_name(seed)], **others})


def report_seeds(model: Model, by_policy: dict[str, list[EpisodeResult]], seeds: list[int]) -> dict:
    """An evaluation over several training seeds as one JSON-ready object: every policy's row (the trained ones as
    ``trained:seedS``), each seed's normalised score and margin over the best behavior alone, and over the seeds
    the mean of each with its confidence interval (:func:`interval`)."""
    each = [seed_report(model, by_policy, s) for s in seeds]
    rows = [
        {"seed": s, "rho": rep["rho"], "margin": rep["margin"], **rep["policies"]["trained"]}
        for s, rep in zip(seeds, each)
    ]
    success = [row["success_rate"] for row in rows]
    return {
        "mission": model.mission.name,
        "episodes": each[0]["episodes"],
        "confidence": CONFIDENCE,
        "seeds": rows,
        "over_seeds": {
            "mean_return": interval([row["mean_return"] for row in rows]),
            "margin": None if rows[0]["margin"] is None else interval([row["margin"]["difference"] for row in rows]),
            "rho": None if rows[0]["rho"] is None else interval([row["rho"] for row in rows]),
            "success_rate": None if success[0] is None else interval(success, bounds=(0.0, 1.0)),
        },
        "policies": {name: summarise(model, results).as_dict() for name, results in by_policy.items()},
    }


def _pyplot() -> Any:
    """matplotlib's pyplot, drawing to files (no display needed); imported only when a plot is asked for."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


STYLE = {  # the main lines of the evaluation figure: colour and marker, told apart in print
    "trained": ("tab:blue", "o"),
    "adhoc": ("tab:red", "s"),
    "random": ("tab:green", "^"),
    "best": ("tab:gray", "x"),
}
FIGURE_FONT = 10  # pt: tick labels and legends a printed page can read


def plot(report_: dict, path: Path, main: tuple[str, ...] = ("trained", "adhoc", "random")) -> None:
    """Return per evaluation episode, one line per policy, like the paper's Fig. 2 / Fig. 4; below, each line's
    difference to the reference (ad-hoc where the mission has one, else the best behavior alone), where lines a
    few units apart on the returns' scale would draw as one; on the right, every policy's mean (written to
    ``path``; :func:`comparison_figure`)."""
    plt = _pyplot()
    fig = comparison_figure(report_, main)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def comparison_figure(report_: dict, main: tuple[str, ...] = ("trained", "adhoc", "random")) -> Any:
    """The figure :func:`plot` writes: the returns, their differences to the reference, and every policy's mean
    return with its standard error (the claims are in standard errors) and its success rate."""
    plt = _pyplot()

    fig = plt.figure(figsize=(13, 6.5))
    grid = fig.add_gridspec(2, 2, width_ratios=[3, 2], height_ratios=[3, 2])
    returns, differences, means = fig.add_subplot(grid[0, 0]), fig.add_subplot(grid[1, 0]), fig.add_subplot(grid[:, 1])
    policies = report_["policies"]
    singles = [n for n in policies if n.startswith("single:")]
    best = max(singles, key=lambda n: policies[n]["mean_return"], default=None)
    lines = {name: name for name in main if name in policies}
    if best is not None:
        lines["best"] = best
    reference = "adhoc" if "adhoc" in lines else "best"
    episodes = np.arange(report_["episodes"])
    for key, name in lines.items():
        color, marker = STYLE[key]
        shown = f"best alone: {label(name)}" if key == "best" else label(name)
        values = np.array(policies[name]["returns"])
        returns.plot(episodes, values, marker=marker, ms=4, lw=1, color=color, label=shown)
        if key != reference and reference in lines:
            gap = values - np.array(policies[lines[reference]]["returns"])
            differences.plot(episodes, gap, marker=marker, ms=4, lw=1, color=color, label=shown)
    differences.axhline(0.0, color=STYLE[reference][0], lw=1.5)
    returns.set_ylabel("return J", fontsize=FIGURE_FONT)
    title = f"{report_['mission']}: {report_['episodes']} unseen episodes"
    if report_["rho"] is not None:
        title += f", ρ = {report_['rho']:.2f}"
    returns.set_title(title, fontsize=FIGURE_FONT + 1)
    returns.legend(fontsize=FIGURE_FONT - 1)
    against = "ad-hoc" if reference == "adhoc" else f"best alone ({label(best)})" if best else "—"
    differences.set_ylabel(f"J − J({against}),\nepisode by episode", fontsize=FIGURE_FONT - 1)
    differences.set_xlabel("evaluation episode", fontsize=FIGURE_FONT)
    names = list(policies)
    colors = {name: STYLE[key][0] for key, name in lines.items()}
    n = max(report_["episodes"], 1)
    mean = [policies[name]["mean_return"] for name in names]
    means.barh(
        range(len(names)),
        mean,
        xerr=[policies[name]["std_return"] / np.sqrt(n) for name in names],  # the standard error of the mean
        color=[colors.get(name, "silver") for name in names],
    )
    for k, name in enumerate(names):  # the success rate at each bar's end, where the mission has a goal
        rate = policies[name]["success_rate"]
        if rate is not None:
            means.annotate(f"{100 * rate:.0f} %", (mean[k], k), xytext=(-3, 0), textcoords="offset points",
                           ha="right", va="center", fontsize=FIGURE_FONT - 2)  # fmt: skip
    means.set_yticks(range(len(names)), [label(name) for name in names], fontsize=FIGURE_FONT)
    means.invert_yaxis()
    goal = " (at each bar: success)" if any(policies[name]["success_rate"] is not None for name in names) else ""
    means.set_title(f"every policy: mean return ± SE over {n} episodes{goal}", fontsize=FIGURE_FONT)
    means.set_xlabel("mean return ± standard error", fontsize=FIGURE_FONT)
    for ax in (returns, differences, means):
        ax.tick_params(labelsize=FIGURE_FONT - 1)
    return fig


def learning_curve(results: list[EpisodeResult], actors: int) -> dict[str, np.ndarray]:
    """Training's returns in rounds of ``actors`` episodes (the episodes that ran side by side): each round's last
    episode, its mean return, the 10th and 90th percentiles over its actors, and its success rate."""
    rets = np.array([r.ret for r in sorted(results, key=lambda r: r.index)])
    reached = np.array([r.reached for r in sorted(results, key=lambda r: r.index)], dtype=float)
    edges = np.arange(0, rets.size, actors)
    rounds = [slice(a, min(a + actors, rets.size)) for a in edges]
    return {
        "episode": np.array([r.stop for r in rounds]),
        "mean": np.array([rets[r].mean() for r in rounds]),
        "low": np.array([np.percentile(rets[r], 10) for r in rounds]),
        "high": np.array([np.percentile(rets[r], 90) for r in rounds]),
        "success": np.array([reached[r].mean() for r in rounds]),
    }


def plot_learning(model: Model, runs: dict[int, list[EpisodeResult]], path: Path) -> None:
    """The learning curve of ``swarm train --plot``: mean return per round of actors, for each training seed of
    ``runs`` (seed → its episodes' results). One seed: a band from the 10th to the 90th percentile over its actors;
    several: each seed's curve, their mean, and a band from the lowest to the highest seed's. For a mission with a
    goal, below: the share of episodes that reached it."""
    plt = _pyplot()
    first = next(iter(runs.values()))
    actors = min(model.learning.actors, len(first))
    curves = {seed: learning_curve(results, actors) for seed, results in runs.items()}
    episode = next(iter(curves.values()))["episode"]
    means = np.array([c["mean"] for c in curves.values()])
    success = np.array([c["success"] for c in curves.values()]).mean(axis=0)
    if len(curves) == 1:
        (curve,) = curves.values()
        low, high, band = curve["low"], curve["high"], f"10th–90th percentile over {actors} actors"
        seeds = f"seed {next(iter(curves))}"
    else:
        low, high, band = means.min(axis=0), means.max(axis=0), f"lowest to highest of {len(curves)} training seeds"
        seeds = f"{len(curves)} training seeds"
    has_goal = model.mission.has_goal
    fig, axes = plt.subplots(2 if has_goal else 1, 1, figsize=(9, 6 if has_goal else 4), sharex=True, squeeze=False)
    ax = axes[0, 0]
    ax.fill_between(episode, low, high, color="tab:blue", alpha=0.25, label=band)
    if len(curves) > 1:
        for row in means:
            ax.plot(episode, row, color="tab:blue", lw=0.6, alpha=0.5)
    ax.plot(episode, means.mean(axis=0), color="tab:blue", lw=1.5, label="mean return")
    ax.set_ylabel("return J", fontsize=FIGURE_FONT)
    ax.set_title(f"{model.mission.name}: learning curve, {len(first)} episodes in rounds of {actors} actors, {seeds}",
                 fontsize=FIGURE_FONT + 1)  # fmt: skip
    ax.legend(fontsize=FIGURE_FONT - 1, loc="lower right")
    if has_goal:
        axes[1, 0].plot(episode, 100 * success, color="tab:green", marker="o", ms=3)
        axes[1, 0].set_ylabel("reached the goal (%)", fontsize=FIGURE_FONT)
        axes[1, 0].set_ylim(-5, 105)
    axes[-1, 0].set_xlabel("training episode", fontsize=FIGURE_FONT)
    for a in axes[:, 0]:
        a.tick_params(labelsize=FIGURE_FONT - 1)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def seeds_plot_path(plot_path: Path) -> Path:
    """Where ``swarm eval --seeds --plot FILE`` draws the margin of each training seed: beside FILE."""
    return plot_path.with_name(f"{plot_path.stem}-seeds{plot_path.suffix or '.png'}")


def plot_seeds(report_: dict, path: Path) -> None:
    """Each training seed's margin over the best behavior alone with its standard error, and their mean with its
    confidence interval (:func:`report_seeds`)."""
    plt = _pyplot()
    rows, over = report_["seeds"], report_["over_seeds"]["margin"]
    fig, ax = plt.subplots(figsize=(7, 4))
    x = np.arange(len(rows))
    shown = f"trained − best alone, ± 1 SE ({report_['episodes']} paired episodes)"
    ax.errorbar(x, [r["margin"]["difference"] for r in rows], yerr=[r["margin"]["se"] for r in rows], fmt="o",
                color="tab:blue", capsize=4, label=shown)  # fmt: skip
    if over["low"] is not None:
        ax.axhspan(over["low"], over["high"], color="tab:blue", alpha=0.15,
                   label=f"mean over seeds, {100 * report_['confidence']:.0f} % confidence interval")  # fmt: skip
    ax.axhline(over["mean"], color="tab:blue", lw=1.2)
    ax.axhline(0.0, color="black", lw=0.8)
    ax.set_xticks(x, [str(r["seed"]) for r in rows])
    ax.set_xlabel("training seed", fontsize=FIGURE_FONT)
    ax.set_ylabel(f"J trained − J {label(rows[0]['margin']['over'])}", fontsize=FIGURE_FONT)
    ax.set_title(f"{report_['mission']}: the learned sequence over the best behavior alone, per training seed",
                 fontsize=FIGURE_FONT + 1)  # fmt: skip
    ax.legend(fontsize=FIGURE_FONT - 1)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


SHOWN_EPISODES = 3  # evaluation episodes whose sequence of behaviors the plots show


@dataclass(frozen=True)
class ShownEpisode:
    """One evaluation episode as the sequence plots draw it: its result, every robot's pose and the target or
    box at every step."""

    result: EpisodeResult
    poses: np.ndarray  # (steps + 1, N, 3)
    points: np.ndarray  # (steps + 1,) complex


def sequence_plot_paths(plot_path: Path) -> tuple[Path, Path]:
    """Where ``swarm eval --plot FILE`` writes its timeline and trajectory figures: beside FILE, named after it."""
    return (
        plot_path.with_name(f"{plot_path.stem}-timeline{plot_path.suffix or '.png'}"),
        plot_path.with_name(f"{plot_path.stem}-trajectory{plot_path.suffix or '.png'}"),
    )


def shown_episodes(model: Model, policy: Policy, episodes: int = SHOWN_EPISODES, seed: int = 0) -> list[ShownEpisode]:
    """The first ``episodes`` evaluation episodes of ``policy`` (the same the evaluation ran), recorded."""
    engine = Engine(model, batch=max(1, episodes), record=True)
    jobs = [Job(episode_seed(seed, EVAL_STREAM, i), policy.episode, i) for i in range(episodes)]
    results = sorted(engine.run(jobs), key=lambda r: r.index)
    return [
        ShownEpisode(r, np.array(engine.traces[r.index].poses), np.array(engine.traces[r.index].points))
        for r in results
    ]


def label(name: str) -> str:
    """A behavior's or policy's name as a figure prints it: ``cyclic pursuit``, ``cyclic pursuit (tuned)``."""
    if name == "adhoc":
        return "ad-hoc"
    name = name.removeprefix("single:")
    tuned = name.endswith(":tuned")
    return name.removesuffix(":tuned").replace("_", " ") + (" (tuned)" if tuned else "")


def _colors(model: Model) -> dict[int, Any]:
    import matplotlib

    palette = matplotlib.colormaps["tab10"]
    return {m: palette(m % 10) for m in range(len(model.library.behaviors))}


def plot_timeline(model: Model, shown: list[ShownEpisode], path: Path) -> None:
    """The behavior that ran over time, a strip per episode coloured by behavior (the goal marked where reached)."""
    plt = _pyplot()
    from matplotlib.patches import Patch

    dt, names, colors = model.dt, model.library.names, _colors(model)
    fig, ax = plt.subplots(figsize=(10, 0.7 * len(shown) + 1.6))
    used: set[int] = set()
    for row, episode in enumerate(shown):
        for interval in episode.result.intervals:
            used.add(interval.behavior)
            span = (interval.start * dt, (interval.end - interval.start) * dt)
            ax.broken_barh([span], (row - 0.35, 0.7), color=colors[interval.behavior], edgecolor="white", lw=0.5)
        if episode.result.reached:
            ax.plot(episode.result.steps * dt, row, marker="*", ms=12, color="black")
    ax.set_yticks(range(len(shown)), [f"episode {e.result.index}" for e in shown])
    ax.invert_yaxis()
    ax.set_xlabel("time (s)")
    ax.set_title(f"{model.mission.name}: the behaviors the trained policy ran (★: at the goal)")
    fig.text(0.01, 0.01, "each bar is one interval: a behavior chosen again (it converged, or reached its dwell limit) "
             "starts a bar of its own", fontsize=8, color="dimgray")  # fmt: skip
    handles = [Patch(color=colors[m], label=label(names[m])) for m in sorted(used)]
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.35), ncol=min(len(handles), 5), fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def moments(result: EpisodeResult) -> list[int]:
    """Three steps worth drawing: the start, the first switch to another behavior (else the middle), the end."""
    changes = [b.start for a, b in zip(result.intervals, result.intervals[1:]) if b.behavior != a.behavior]
    middle = changes[0] if changes else result.steps // 2
    return [0, middle, result.steps]


def draw_arena(ax: Any, model: Model, poses: np.ndarray, point: complex, axes: bool = False) -> None:
    """The arena on ``ax`` at one moment: its walls, the robots at ``poses`` ``(N, 3)`` with their headings, the
    target or box at ``point`` with the radius within which robots sense or touch it, the goal with its radius
    (what the mission says a view draws of it); ``axes``: with its axes in metres (a figure's, not an image's)."""
    from matplotlib.patches import Circle, Rectangle

    arena, mission = model.arena, model.mission
    ax.add_patch(Rectangle((arena.x_min, arena.y_min), arena.x_max - arena.x_min, arena.y_max - arena.y_min,
                           fill=False, lw=1.5, color="black"))  # fmt: skip
    for x, y, psi in poses:
        ax.add_patch(Circle((x, y), model.robot.radius, color="tab:blue", zorder=3))
        ax.arrow(x, y, 0.12 * np.cos(psi), 0.12 * np.sin(psi), width=0.008, color="black", zorder=4)
    marker = "s" if mission.shape == "square" else "o"
    ax.plot(point.real, point.imag, marker=marker, ms=9, color="tab:red", zorder=5)
    if mission.object_radius > 0:
        ax.add_patch(Circle((point.real, point.imag), mission.object_radius, fill=False, ls=":", lw=0.8,
                            color="tab:red"))  # fmt: skip
    if mission.goal is not None:
        goal = (mission.goal.real, mission.goal.imag)
        ax.plot(*goal, marker="*", ms=14, color="gold", mec="black", zorder=5)
        if mission.goal_radius > 0:
            ax.add_patch(Circle(goal, mission.goal_radius, fill=False, ls="--", lw=0.8, color="goldenrod"))
    ax.set_xlim(arena.x_min - 0.05, arena.x_max + 0.05)
    ax.set_ylim(arena.y_min - 0.05, arena.y_max + 0.05)
    ax.set_aspect("equal")
    if axes:
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.tick_params(labelsize=8)
    else:
        ax.axis("off")


def arena_image(model: Model, poses: np.ndarray, point: complex) -> np.ndarray:
    """The arena at one moment (:func:`draw_arena`) as an RGB image ``(height, width, 3)`` of ``uint8``."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=100)
    draw_arena(ax, model, poses, point)
    fig.tight_layout()
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return image


def trajectory_legend(model: Model, behaviors: set[int]) -> list[Any]:
    """What the trajectory plot's marks mean: each behavior's track colour, the target's or box's track and the
    radius within which it is sensed or touched, the goal and its radius, a robot and its heading."""
    from matplotlib.lines import Line2D

    mission, names, colors = model.mission, model.library.names, _colors(model)
    thing = "box" if mission.shape == "square" else "target"
    handles = [
        Line2D([], [], color=colors[m], lw=1.5, label=f"tracks under {label(names[m])}") for m in sorted(behaviors)
    ]
    handles.append(
        Line2D(
            [], [], color="tab:red", lw=1.0, marker="s" if thing == "box" else "o", label=f"the {thing} and its track"
        )
    )
    if mission.object_radius > 0:
        handles.append(
            Line2D(
                [], [], color="tab:red", ls=":", lw=0.8, label=f"within {mission.object_radius:.2f} m of the {thing}"
            )
        )
    if mission.goal is not None:
        handles.append(Line2D([], [], color="gold", marker="*", ms=10, mec="black", ls="", label="the goal"))
        if mission.goal_radius > 0:
            handles.append(
                Line2D([], [], color="goldenrod", ls="--", lw=0.8, label=f"the goal's {mission.goal_radius:.2f} m")
            )
    handles.append(Line2D([], [], color="tab:blue", marker="o", ls="", label="a robot (arrow: its heading)"))
    return handles


def plot_trajectory(model: Model, episode: ShownEpisode, path: Path) -> None:
    """The arena at three moments of an episode, like the paper's Fig. 3: robots and their tracks since the last
    moment, the target or box (and its track), the goal, and the behavior running named."""
    plt = _pyplot()
    mission, dt, names = model.mission, model.dt, model.library.names
    colors = _colors(model)
    steps = moments(episode.result)
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    for k, (ax, step) in enumerate(zip(axes, steps)):
        since = steps[k - 1] if k else 0
        running = next((i for i in episode.result.intervals if i.start <= step < i.end), episode.result.intervals[-1])
        for interval in episode.result.intervals:  # the tracks since the last moment, coloured by who drove them
            a, b = max(interval.start, since), min(interval.end, step)
            if a < b:
                track = episode.poses[a : b + 1]
                for i in range(model.n):
                    ax.plot(track[:, i, 0], track[:, i, 1], lw=0.8, color=colors[interval.behavior], alpha=0.6)
        points = episode.points[since : step + 1]
        ax.plot(points.real, points.imag, lw=1.0, color="tab:red", alpha=0.7)
        draw_arena(ax, model, episode.poses[step], complex(points[-1]), axes=True)
        ax.set_title(f"t = {step * dt:.1f} s: {label(names[running.behavior])}", color=colors[running.behavior])
    fig.suptitle(f"{mission.name}, evaluation episode {episode.result.index}: the arena at three moments")
    fig.legend(handles=trajectory_legend(model, {i.behavior for i in episode.result.intervals}), loc="lower center",
               ncol=4, fontsize=8, frameon=False)  # fmt: skip
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
