"""The paper's comparisons on top of ``training.train``: ablation variants across seeds, their results table
(mean ± standard error, as in every figure of the paper), and the plots.

An ablation directory holds ``ablation.json`` (what was compared), one run directory per variant and seed
(``VARIANT/seedN``, each an ordinary run directory), ``results.json`` and ``comparison.png``.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np

import tasks
from config import CHOICES, applicable

if TYPE_CHECKING:
    from matplotlib.figure import Figure

# The axes an ablation can vary, each with the values a run can take (config.CHOICES; paper figs.
# monolithic, envs, ablations, baselines).
AXES: dict[str, tuple[str, ...]] = {
    **{axis: CHOICES[axis] for axis in ("critic", "explore", "actor_goals", "entropy", "algo")},
    # Not an ablation of the algorithm: the same settings on another task (ablate --against), such as the
    # impossible goal against its reachable control. Its first value is the ablation's --task.
    "task": tuple(tasks.TASKS),
}
GRID_AXES = tuple(axis for axis in AXES if axis != "task")
# The paper ran the critic comparison at batch 32 for both critics (``fig:monolithic`` footnote).
CRITIC_ABLATION_BATCH = 32


def variant_name(settings: dict[str, str]) -> str:
    """``explore=single,actor_goals=mixed``: a variant's directory name and table label."""
    return ",".join(f"{axis}={value}" for axis, value in settings.items())


def ablation_variants(base, varied: dict[str, list[str]]) -> dict[str, object]:
    """The configs to compare: every combination of the values of each varied axis, the base config's value
    first. A variant leaves at the paper's value what its learner cannot use (``config.applicable``: the
    default's bounded critic under the monolithic critic or a baseline, its actor on s* under multi-goal
    exploration). ``base`` is a ``sgcrl_mini.Config``; returns ``{variant name: Config}``."""
    for axis, values in varied.items():
        if axis not in AXES:
            raise ValueError(f"unknown ablation axis {axis!r}; allowed: {', '.join(AXES)}")
        for value in values:
            if value not in AXES[axis]:
                raise ValueError(f"{axis} must be one of {', '.join(AXES[axis])}; got {value!r}")
    if "critic" in varied:
        base = dataclasses.replace(base, batch_size=CRITIC_ABLATION_BATCH)
    axes = {axis: [getattr(base, axis)] + [v for v in values if v != getattr(base, axis)]
            for axis, values in varied.items()}
    variants = {}
    for combination in itertools.product(*axes.values()):
        settings = dict(zip(axes, combination))
        variants[variant_name(settings)] = type(base)(**applicable({**dataclasses.asdict(base), **settings},
                                                                     named=settings))
    return variants


# --------------------------------------------------------------------------------------------------------------
# Results


def mean_se(values: list[float]) -> tuple[float | None, float | None]:
    """Mean and standard error of the mean (sample std / sqrt(n)); None for no values, and a None standard error
    for one value (the sample std of one value is undefined)."""
    if not values:
        return None, None
    array = np.asarray(values, dtype=np.float64)
    se = float(array.std(ddof=1) / math.sqrt(len(array))) if len(array) > 1 else None
    return float(array.mean()), se


def fisher_exact(solved_a: int, n_a: int, solved_b: int, n_b: int) -> float:
    """Two-sided p-value of Fisher's exact test that two arms solve at the same rate: the chance, with the
    margins fixed, of a table no likelier than the one seen (3/10 against 1/10: p = 0.58; 3/10 against 0/10:
    p = 0.21)."""
    solved, n = solved_a + solved_b, n_a + n_b

    def probability(k: int) -> float:  # hypergeometric: k of the solved seeds fall in arm a
        return math.comb(n_a, k) * math.comb(n_b, solved - k) / math.comb(n, solved)

    seen = probability(solved_a)
    tables = range(max(0, solved - n_b), min(n_a, solved) + 1)
    return min(1.0, sum(p for p in map(probability, tables) if p <= seen * (1 + 1e-7)))


def mcnemar_exact(success_a: Sequence[bool], success_b: Sequence[bool]) -> float:
    """Two-sided p-value of the exact McNemar test that paired episodes (the same starts, two conditions) succeed
    at the same rate: only the pairs that differ count, and under the null the k of those n where a alone
    succeeded is Binomial(n, 1/2); p is twice the smaller tail, at most 1 (9/10 against 2/10 with the 7
    differing pairs all one way: p = 2 / 2^7 = 0.016; no pair differing: p = 1)."""
    if len(success_a) != len(success_b):
        raise ValueError(f"McNemar's test pairs episodes: got {len(success_a)} and {len(success_b)}")
    only_a = sum(bool(a) and not bool(b) for a, b in zip(success_a, success_b))
    only_b = sum(bool(b) and not bool(a) for a, b in zip(success_a, success_b))
    n, k = only_a + only_b, min(only_a, only_b)
    return min(1.0, 2 * sum(math.comb(n, i) for i in range(k + 1)) / 2**n)


def permutation_test(a: list[float], b: list[float], resamples: int = 100_000, seed: int = 0) -> float:
    """Two-sided p-value that two arms' values (cells visited, one per seed) share one distribution: how often a
    random relabelling of the seeds separates the means at least as far as the arms do. No distribution is
    assumed (ten seeds are too few to trust a t-test's normality); Monte Carlo, counting the seen labelling."""
    values = np.concatenate([np.asarray(a, np.float64), np.asarray(b, np.float64)])
    if len(a) == 0 or len(b) == 0 or not np.isfinite(values).all():
        raise ValueError(f"a permutation test needs finite values in both arms; got {list(a)} and {list(b)}")
    seen = abs(np.mean(a) - np.mean(b))
    labels = np.random.default_rng(seed).permuted(np.tile(np.arange(len(values)) < len(a), (resamples, 1)), axis=1)
    gaps = np.abs((labels @ values) / len(a) - (~labels @ values) / len(b))
    return float((1 + np.sum(gaps >= seen - 1e-9)) / (1 + resamples))


def read_run(run_dir: Path) -> dict:
    """A run's summary (None before its first; ``finished`` false in one stopped before its budget, kept while
    it is resumed) and its learning curve (empty before its first row, or before a group's worker has reached
    this seed)."""
    summary_path, metrics_path = run_dir / "summary.json", run_dir / "metrics.jsonl"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else None
    rows = [json.loads(line) for line in metrics_path.read_text().splitlines()] if metrics_path.exists() else []
    return {"summary": summary, "rows": rows}


def read_ablation(directory: Path) -> tuple[dict, dict[str, list[dict]]]:
    """An ablation directory's plan (``ablation.json``) and, per variant with any, its finished runs
    (:func:`read_run`): a seed stopped before its budget, or still training, is left out."""
    plan = json.loads((directory / "ablation.json").read_text())
    runs = {variant: [run for seed in plan["seeds"]
                      if (run := read_run(directory / variant / f"seed{seed}"))["summary"] is not None
                      and run["summary"]["finished"]]
            for variant in plan["variants"]}
    return plan, {variant: found for variant, found in runs.items() if found}


# A seed is "solved" once an evaluation of its greedy policy on s* reaches this success (RESULTS.md).
SOLVED = 0.9
# The critic's accuracy of a run: the mean of its last LATE_ROWS logged rows (each row's, the mean over the last
# fused call of updates before it).
LATE_ROWS = 10


def late_critic_accuracy(rows: list[dict]) -> float | None:
    """The categorical accuracy of the critic on its own replay batches late in the run (chance 1/B); None for a
    learner without a contrastive critic (SAC)."""
    values = series(rows[-LATE_ROWS:], "train/categorical_accuracy")
    values = values[~np.isnan(values)]
    return float(values.mean()) if len(values) else None


def summarize(runs_by_variant: dict[str, list[dict]]) -> dict:
    """Per variant: the seeds solved (an evaluation with success >= SOLVED) with their 95 % Wilson interval;
    final and best eval success, first-success episode (over the seeds that succeeded, and how many never did),
    cells visited, the closest approach to s* and the critic's late categorical accuracy, each as mean and
    standard error over seeds. Every variant after the first is also tested against the first (the baseline: the
    default, or the ablation's --task): Fisher's exact test on the seeds solved, a permutation test on the cells
    visited."""
    results = {}
    for name, runs in runs_by_variant.items():
        summaries = [run["summary"] for run in runs]
        firsts = [s["first_success_episode"] for s in summaries if s["first_success_episode"] is not None]
        closest = [s["closest_goal_distance_cells"] for s in summaries if s["closest_goal_distance_cells"] is not None]
        accuracies = [a for a in (late_critic_accuracy(run["rows"]) for run in runs) if a is not None]
        solved = sum(s["best_eval_success"] >= SOLVED for s in summaries)
        entry = {"seeds": [s["seed"] for s in summaries], "never_succeeded": len(summaries) - len(firsts),
                 "solved": solved, "solved_interval": wilson_interval(solved, len(summaries))}
        for key, values in (("final_eval_success", [s["final_eval_success"] for s in summaries]),
                            ("best_eval_success", [s["best_eval_success"] for s in summaries]),
                            ("first_success_episode", firsts),
                            ("cells_visited", [s["cells_visited"] for s in summaries]),
                            ("closest_goal_distance_cells", closest),
                            ("critic_accuracy", accuracies)):
            entry[key], entry[f"{key}_se"] = mean_se(values)
        results[name] = entry
    (baseline, first), *others = results.items()
    cells = {name: [run["summary"]["cells_visited"] for run in runs] for name, runs in runs_by_variant.items()}
    for name, entry in others:
        entry["against"] = baseline
        entry["solved_p"] = fisher_exact(entry["solved"], len(entry["seeds"]), first["solved"], len(first["seeds"]))
        entry["cells_visited_p"] = permutation_test(cells[name], cells[baseline])
    return results


# --------------------------------------------------------------------------------------------------------------
# Plots (matplotlib figures built without pyplot: nothing to close, no backend switched under a notebook; written
# as PNG, and returned for a notebook to show)


def curves(runs: list[dict], key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Env steps, mean and standard error over seeds of ``key`` along the learning curve, at the env steps every
    seed evaluated at (so cut to the shortest); NaN, a gap in the line, where a seed logged none (the closest
    approach to an unreachable s*). One seed has no standard error: NaN, no band."""
    common = set.intersection(*({row["env_steps"] for row in run["rows"]} for run in runs))
    steps = np.array(sorted(common))
    values = np.array([series([row for row in run["rows"] if row["env_steps"] in common], key) for run in runs])
    se = values.std(axis=0, ddof=1) / math.sqrt(len(runs)) if len(runs) > 1 else np.full(len(steps), np.nan)
    return steps, values.mean(axis=0), se


def plot_comparison(runs_by_variant: dict[str, list[dict]], path: Path, title: str = "") -> Figure:
    """Eval success, cells visited, closest approach to s* and the critic's categorical accuracy (none drawn for
    SAC) against env steps, and on a maze the goal similarity of visited and unvisited cells; mean ± s.e. bands.
    Written to ``path`` as PNG; returns the Figure. The closest approach is in maze cells; where no run has one (a
    Sawyer task, or only the unreachable goal) it is the eval episodes' closest approach in state space, ‖s − s*‖."""
    from matplotlib.figure import Figure

    in_cells = any(row.get("train/closest_goal_distance_cells") is not None
                   for runs in runs_by_variant.values() for run in runs for row in run["rows"])
    distance = (("train/closest_goal_distance_cells", "closest approach to s* (cells)") if in_cells
                else ("eval/min_distance", "eval's closest approach ‖s − s*‖"))
    keys = (("eval/success", "eval success on s*"), ("train/cells_visited", "cells visited (cumulative)"),
            distance, ("train/categorical_accuracy", "critic accuracy on its replay"))
    maps = any("similarity/visited_mean" in row for runs in runs_by_variant.values() for run in runs
               for row in run["rows"])
    if maps:  # the goal-similarity curves of a maze (symmetric-log: unvisited cells run to 10^3-10^5)
        keys += (("similarity/visited_mean", "goal similarity, visited cells"),
                 ("similarity/unvisited_mean", "goal similarity, unvisited cells"))
    fig = Figure(figsize=(5 * len(keys), 4), layout="tight")
    axes = fig.subplots(1, len(keys))
    for name, runs in runs_by_variant.items():
        for ax, (key, label) in zip(axes, keys):
            steps, mean, se = curves(runs, key)
            ax.plot(steps, mean, marker="." if len(steps) < 30 else None, label=f"{name} (n={len(runs)})")
            ax.fill_between(steps, mean - se, mean + se, alpha=0.25)
            ax.set_xlabel("env steps")
            ax.set_ylabel(label)
    axes[0].set_ylim(-0.05, 1.05)
    axes[0].legend(fontsize=8)
    for ax in axes[4:]:
        ax.set_yscale("symlog", linthresh=1.0)
    fig.suptitle(title)
    fig.savefig(path, dpi=100)
    return fig


def draw_maze(ax, task: tasks.MazeTask) -> None:
    """Walls as dark squares (free cells transparent, so it can go over a heatmap), rows downward, with the
    start and s* marked."""
    walls = task.walls
    ax.imshow(np.where(walls == 1, 1.0, np.nan), cmap="Greys", origin="upper", vmin=0, vmax=1.3,
              extent=(0, walls.shape[1], walls.shape[0], 0))
    ax.plot(task.start[1], task.start[0], "rD", markersize=8, label="start")
    ax.plot(task.goal[1], task.goal[0], "*", color="gold", markersize=16, markeredgecolor="k", label="s*")
    ax.set_xlim(0, walls.shape[1])
    ax.set_ylim(walls.shape[0], 0)
    ax.set_xlabel("col")
    ax.set_ylabel("row")


def series(rows: list[dict], key: str) -> np.ndarray:
    """``key`` along the learning curve, NaN (a gap in the line) where a row lacks it or logged null."""
    return np.array([np.nan if row.get(key) is None else row[key] for row in rows], dtype=np.float64)


def run_title(run_dir: Path, config: dict) -> str:
    """``spiral-default-seed0: spiral, seed 0`` (``..., sac-her`` for a baseline): the run's own name, never where
    it happened to be stored."""
    algo = config.get("algo", "sgcrl")
    return f"{run_dir.resolve().name}: {config['task']}, seed {config['seed']}" + (f", {algo}" * (algo != "sgcrl"))


def plot_run(run_dir: Path, path: Path | None = None, max_trajectories: int = 12) -> Figure:
    """One run's figure: eval and training success on s* (each its own panel), cells visited, distance to s*,
    the critic's accuracy against chance (1 / batch size; for SAC, the fraction of rewarded rows), and the
    evaluation trajectories at several points of training, coloured from early (dark) to late (bright) — the
    paper's impossible-goal figure. Returns the matplotlib Figure, also written to ``path`` as PNG when one is
    given."""
    import matplotlib
    from matplotlib.figure import Figure

    run = read_run(run_dir)
    config = json.loads((run_dir / "config.json").read_text())
    task = tasks.get_task(config["task"])
    maze = isinstance(task, tasks.MazeTask)
    trajectories = read_trajectories(run_dir)
    rows = run["rows"]
    steps = np.array([row["env_steps"] for row in rows])
    marker = "." if len(steps) < 30 else None

    maps = read_similarity(run_dir)
    # Figure without pyplot: nothing to close, no backend switched under a notebook, displayable as it is.
    fig = Figure(figsize=(16, 12.5 if maps else 8.5), layout="constrained")
    top, bottom = fig.subfigures(2, 1, height_ratios=[2, 1]) if maps else (fig, None)
    axes = top.subplot_mosaic([["eval", "train", "cells"], ["distance", "critic", "trajectories"]])
    # A Sawyer task has no maze distance (logged null), so its panel shows the closest approach in state space.
    distance = (("maze distance (cells)",
                 [("eval/final_goal_distance_cells", "final cell of eval episodes"),
                  ("train/closest_goal_distance_cells", "closest cell visited in training")]) if maze
                else ("state-space distance ‖s − s*‖",
                      [("eval/min_distance", "closest approach of eval episodes")]))
    panels = {  # panel: title, y label, [(metric, line label)]
        "eval": ("eval success on s*", "success rate", [("eval/success", None)]),
        "train": ("training success on s*", "success rate", [("train/success_rate", None)]),
        "cells": ("exploration", "cells visited (cumulative)", [("train/cells_visited", None)]),
        "distance": ("distance to s*", *distance),
        "critic": ("critic accuracy", "categorical accuracy (batch)", [("train/categorical_accuracy", None)]),
    }
    sgcrl = config.get("algo", "sgcrl") == "sgcrl"
    if not sgcrl:  # SAC has no contrastive critic: the panel shows the reward its TD targets see
        panels["critic"] = ("sparse reward in replay batches", "fraction of rows with r = 1", [("train/reward", None)])
    for panel, (title, ylabel, keys) in panels.items():
        ax = axes[panel]
        for (key, label), linestyle in zip(keys, ("-", "--")):
            ax.plot(steps, series(rows, key), marker=marker, linestyle=linestyle, label=label)
        ax.set(title=title, xlabel="env steps", ylabel=ylabel)
    for panel in ("eval", "train", "critic"):
        axes[panel].set_ylim(-0.05, 1.05)
    if sgcrl:
        batch_size = config["batch_size"]
        axes["critic"].axhline(1 / batch_size, color="grey", linestyle=":", label=f"chance, 1/{batch_size}")
        axes["critic"].legend(fontsize=9)
    axes["distance"].legend(fontsize=9)

    ax = axes["trajectories"]
    if maze:
        draw_maze(ax, task)
        ax.set_title("evaluation trajectories")
    else:  # a top view of the object's path
        ax.set(title="object path in evaluation", xlabel="object x (m)", ylabel="object y (m)", aspect="equal")
    chosen = trajectories[:: max(1, math.ceil(len(trajectories) / max_trajectories))]
    colours = matplotlib.colormaps["viridis"](np.linspace(0, 1, max(len(chosen), 1)))
    for colour, trajectory in zip(colours, chosen):
        states = np.array(trajectory["states"])
        x, y = (states[:, 1], states[:, 0]) if maze else (states[:, 4], states[:, 5])
        ax.plot(x, y, color=colour, lw=1.5, label=f"{trajectory['env_steps']:,}")
    ax.legend(fontsize=9, title="env steps", title_fontsize=9, loc="upper left", bbox_to_anchor=(1.02, 1),
              borderaxespad=0)
    if maps:
        plot_similarity(bottom, task, maps, rows)
    fig.suptitle(run_title(run_dir, config), fontsize=14)
    if path is not None:
        fig.savefig(path, dpi=100)
    return fig


def read_trajectories(run_dir: Path) -> list[dict]:
    """The rows of a run's trajectories.jsonl: at each evaluation, its env steps and the first episode's states."""
    path = Path(run_dir) / "trajectories.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def read_similarity(run_dir: Path) -> list[dict]:
    """The rows of a run's similarity.jsonl (none for a Sawyer task, SAC, or a run that predates the file)."""
    path = Path(run_dir) / "similarity.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def similarity_grid(row: dict, key: str = "value") -> np.ndarray:
    """One map of a similarity.jsonl row as a (rows, cols) float array, NaN at walls."""
    return np.array(row[key], dtype=np.float64)


def snapshot_rows(maps: list[dict], count: int = 4) -> list[dict]:
    """``count`` rows spread evenly from the first evaluation to the last."""
    return [maps[i] for i in sorted(set(np.linspace(0, len(maps) - 1, count).round().astype(int)))]


def draw_similarity_map(ax, task: tasks.MazeTask, row: dict, norm) -> object:
    """The goal-similarity map f(c, π(c, s*), s*) of one evaluation over the maze, on a colour scale shared by
    the panels that use ``norm`` (dark low, bright high), each cell training had visited by then outlined."""
    from matplotlib.patches import Rectangle

    image = ax.imshow(similarity_grid(row), cmap="magma", norm=norm, origin="upper",
                      extent=(0, task.walls.shape[1], task.walls.shape[0], 0))
    draw_maze(ax, task)
    for cell_row, cell_col in row["visited"]:
        ax.add_patch(Rectangle((cell_col, cell_row), 1, 1, fill=False, edgecolor="deepskyblue", lw=1.2))
    ax.set_title(f"goal similarity at {row['env_steps']:,} env steps", fontsize=9)
    return image


def similarity_norm(maps: list[dict]):
    """One colour scale for several maps: symmetric-log, since a stalled critic's values over unvisited cells
    run to 10^3-10^5 while visited cells stay near 0 (linear within ±1)."""
    from matplotlib.colors import SymLogNorm

    values = np.concatenate([similarity_grid(row).ravel() for row in maps])
    values = values[np.isfinite(values)]
    return SymLogNorm(linthresh=1.0, vmin=float(values.min()), vmax=float(values.max()))


def plot_similarity(fig, task: tasks.MazeTask, maps: list[dict], rows: list[dict]) -> None:
    """The lower band of a run's figure: the goal-similarity map at four points of training, and the mean over
    visited and unvisited cells (with the unvisited maximum) against env steps."""
    chosen = snapshot_rows(maps)
    axes = fig.subplots(1, len(chosen) + 1, width_ratios=[1] * len(chosen) + [1.6])
    norm = similarity_norm(chosen)
    for ax, row in zip(axes, chosen):
        image = draw_similarity_map(ax, task, row, norm)
        ax.set(xlabel="", ylabel="")
    fig.colorbar(image, ax=axes[:len(chosen)], shrink=0.8, label="f(c, π(c, s*), s*)")
    ax, steps = axes[-1], np.array([row["env_steps"] for row in rows])
    for key, label, style in (("similarity/visited_mean", "visited cells, mean", "-"),
                              ("similarity/unvisited_mean", "unvisited cells, mean", "--"),
                              ("similarity/unvisited_max", "unvisited cells, max", ":")):
        ax.plot(steps, series(rows, key), linestyle=style, label=label)
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set(title="similarity: visited vs unvisited cells", xlabel="env steps", ylabel="f(c, π(c, s*), s*)")
    ax.yaxis.tick_right()  # its label on the right: on the left it would sit beside the colour bar's, the same text
    ax.yaxis.set_label_position("right")
    ax.legend(fontsize=8)


# --------------------------------------------------------------------------------------------------------------
# The norms of the goal representations (the paper's appendix figure ``repr``)

# bin-picking-v3's two bins (its model's geoms): centres (∓0.12, 0.70), 0.2 m square, walls 0.06 m high.
BIN_CENTRES_X, BIN_Y, BIN_HALF_WIDTH, BIN_HEIGHT = (-0.12, 0.12), 0.70, 0.10, 0.06
# A Sawyer task is seen from the top at the height of a block resting in a bin (metaworld's block is 0.02 m to
# its centre, the bin's floor 0.01 m thick) and from the side through the bins' centre line.
TOP_VIEW_Z, SIDE_VIEW_Y, VIEW_Z_RANGE = 0.03, BIN_Y, (0.0, 0.4)
MAZE_PIXELS_PER_CELL = 10
VIEWS = {  # name: title, x label, y label, the state coordinates along x and y (a Sawyer task's: the object's)
    "floor": ("maze floor", "col", "row", (1, 0)),
    "top": (f"top view at z = {TOP_VIEW_Z}", "x (m)", "y (m)", (4, 5)),
    "side": (f"side view at y = {SIDE_VIEW_Y}", "x (m)", "z (m)", (4, 6)),
}


@dataclasses.dataclass(frozen=True)
class PsiNormView:
    """‖ψ(g)‖² over the goals of one view (``VIEWS``): ``values[i, j]`` at (``x[j]``, ``y[i]``)."""

    name: str
    x: np.ndarray  # (W,)
    y: np.ndarray  # (H,)
    values: np.ndarray  # (H, W)


def task_views(task: tasks.Task) -> tuple[str, ...]:
    return ("floor",) if isinstance(task, tasks.MazeTask) else ("top", "side")


def grid_axis(low: float, high: float, step: float) -> np.ndarray:
    """low, low + step, ..., high."""
    return low + step * np.arange(round((high - low) / step) + 1)


def view_goals(task: tasks.Task, view: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The axes and goals of one view: a maze's floor ("floor", tenths of a cell; a state is (row, col)), or a
    Sawyer task's goals as the paper builds them, the hand and the object both at the point and the gripper at
    the grasp value 0.4 (a box's lid upright): "top" over the object's xy reach at z = 0.03, "side" over its x
    and z from 0 to 0.4 m at y = 0.70, in 1 cm pixels. Returns x (W,), y (H,) and the goals (H, W, goal_dim)."""
    if view not in task_views(task):
        raise ValueError(f"{task.name} has no view {view!r}; allowed: {', '.join(task_views(task))}")
    if view == "floor":
        rows, cols = task.walls.shape
        x, y = grid_axis(0, cols, 1 / MAZE_PIXELS_PER_CELL), grid_axis(0, rows, 1 / MAZE_PIXELS_PER_CELL)
        return x, y, np.stack(np.meshgrid(y, x, indexing="ij"), -1)
    (x_low, y_low), (x_high, y_high) = tasks.OBJECT_XY_LOW, tasks.OBJECT_XY_HIGH
    x = grid_axis(x_low, x_high, tasks.CELL_SIZE)
    y = grid_axis(y_low, y_high, tasks.CELL_SIZE) if view == "top" else grid_axis(*VIEW_Z_RANGE, tasks.CELL_SIZE)
    yy, xx = np.meshgrid(y, x, indexing="ij")
    points = (np.stack([xx, yy, np.full_like(xx, TOP_VIEW_Z)], -1) if view == "top"
              else np.stack([xx, np.full_like(xx, SIDE_VIEW_Y), yy], -1)).reshape(-1, 3)
    goals = np.stack([task.goal_state(point) for point in points])
    goals[:, :3] = points  # the hand at the object, not above it
    return x, y, goals.reshape(len(y), len(x), -1)


def psi_norm_views(critic_params, task: tasks.Task) -> list[PsiNormView]:
    """fig. ``repr``: ‖ψ(g)‖² of the critic's goal encoder over the goals of each view of the task (a maze: its
    floor; a Sawyer task: top and side, see :func:`view_goals`)."""
    import jax.numpy as jnp

    import sgcrl_mini as sm

    if "g_encoder" not in critic_params:
        raise ValueError("this critic (the monolithic one, or SAC's twin Q) has no goal representation ψ to map")
    if "log_temperature" in critic_params:
        raise ValueError("this critic normalises ψ (repr_norm): ‖ψ(g)‖² is 1 for every goal; train with "
                         "--no-repr-norm (or --preset paper) to map it")
    views = []
    for view in task_views(task):
        x, y, goals = view_goals(task, view)
        psi = sm.goal_representation(critic_params, jnp.asarray(goals.reshape(-1, goals.shape[-1]), jnp.float32))
        views.append(PsiNormView(view, x, y, np.asarray(jnp.sum(psi**2, -1), np.float64).reshape(goals.shape[:2])))
    return views


def plot_psi_norms(run_dir: Path, path: Path | None = None, rollouts: int = 5) -> Figure:
    """The paper's appendix figure ``repr`` for a run's checkpoint: ‖ψ(g)‖² over each view, with the run's last
    ``rollouts`` logged evaluation trajectories (the object's path for a Sawyer task) drawn over it, their starts
    as red diamonds (and on sawyer-bin the bins outlined, s* starred). Written to ``path`` as PNG when one is
    given."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    import training

    config, state = training.load_train_state(Path(run_dir))
    task = tasks.get_task(config.task)
    views = psi_norm_views(state.critic_params, task)
    trajectories = [np.array(row["states"]) for row in read_trajectories(run_dir)[-rollouts:]]
    fig = Figure(figsize=(6.5 * len(views), 5.5), layout="constrained")
    for ax, view in zip(fig.subplots(1, len(views), squeeze=False)[0], views):
        title, xlabel, ylabel, (across, up) = VIEWS[view.name]
        image = ax.pcolormesh(view.x, view.y, view.values, cmap="coolwarm", shading="nearest")
        fig.colorbar(image, ax=ax, label="‖ψ(g)‖²")
        if view.name == "floor":  # the walls hatched, not covered: the paper looks for them in the map
            rows, cols = task.walls.shape
            cells = tasks.cell_of(view_goals(task, "floor")[2], task.walls.shape)
            inside = task.walls[cells[..., 0], cells[..., 1]]
            if inside.any():  # an open room has none to draw
                ax.contourf(view.x, view.y, inside, levels=[0.5, 1.5], colors="none", hatches=["//"])
                ax.contour(view.x, view.y, inside, levels=[0.5], colors="k", linewidths=0.6)
            ax.plot(task.goal[1], task.goal[0], "*", color="gold", markersize=16, markeredgecolor="k")
            ax.set_ylim(rows, 0)
        for states in trajectories:
            ax.plot(states[:, across], states[:, up], lw=1.2)
            ax.plot(states[0, across], states[0, up], "rD", markersize=6)
        if getattr(task, "kind", None) == "bin":  # the others' s* moves every episode
            for centre in BIN_CENTRES_X:
                low, height = (BIN_Y - BIN_HALF_WIDTH, 2 * BIN_HALF_WIDTH) if view.name == "top" else (0, BIN_HEIGHT)
                ax.add_patch(Rectangle((centre - BIN_HALF_WIDTH, low), 2 * BIN_HALF_WIDTH, height, fill=False,
                                       edgecolor="k", lw=0.8, linestyle="--"))
            goal = task.goal_state(tasks.BIN_GOAL)
            ax.plot(goal[across], goal[up], "*", color="gold", markersize=16, markeredgecolor="k")
        if view.name != "floor":
            ax.set_aspect("equal")
        ax.set(title=title, xlabel=xlabel, ylabel=ylabel)
    fig.suptitle(f"‖ψ(g)‖², {run_title(Path(run_dir), dataclasses.asdict(config))}")
    if path is not None:
        fig.savefig(path, dpi=100)
    return fig


# --------------------------------------------------------------------------------------------------------------
# Evaluating a saved policy, perturbations, videos


def wilson_interval(successes: int, trials: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a success rate (sound at 0/n and n/n, unlike the normal interval)."""
    if trials == 0:
        return 0.0, 1.0
    p = successes / trials
    centre = (p + z**2 / (2 * trials)) / (1 + z**2 / trials)
    half = z * math.sqrt(p * (1 - p) / trials + z**2 / (4 * trials**2)) / (1 + z**2 / trials)
    return max(0.0, centre - half), min(1.0, centre + half)


def default_gl_backend() -> str:
    """MuJoCo's offscreen backend when ``MUJOCO_GL`` is unset: OSMesa where its library is installed (Debian:
    libosmesa6), else EGL (a GPU driver's)."""
    import ctypes.util

    return "osmesa" if ctypes.util.find_library("OSMesa") else "egl"


def evaluate_run(run_dir: Path, episodes: int, seed: int, perturb: str | None = None,
                 video: Path | None = None) -> dict:
    """Success of a run's saved deterministic policy on its single goal over ``episodes`` episodes, with the
    paper's perturbations (``static``: the object moved by δ ~ U(0, 0.05) m per axis at the start;
    ``dynamic``: at the task's perturbation step) and optionally a GIF of the first episode."""
    import os

    if video is not None:
        os.environ.setdefault("MUJOCO_GL", default_gl_backend())  # before mujoco is first imported
    import sgcrl_mini as sm
    import training

    config, policy_params = training.load_policy(run_dir)
    task = tasks.get_task(config.task)
    if perturb is not None and not isinstance(task, tasks.SawyerTask):
        raise ValueError(f"--perturb moves a Sawyer task's object; {task.name} is a point maze")
    rng = np.random.default_rng(seed)
    render = video is not None and isinstance(task, tasks.SawyerTask)
    envs = task.make_envs(episodes, rng.integers(2**31 - 1), render=render)
    rollout = {}
    if perturb is not None:
        step = 0 if perturb == "static" else task.perturb_step
        rollout["perturb"] = (step, rng.uniform(0.0, 0.05, size=(episodes, 3)))
    frames = [] if render else None
    metrics, evaluated = sm.evaluate(policy_params, task, envs, frames=frames, **rollout)
    successes = int(evaluated.success.sum())
    low, high = wilson_interval(successes, episodes)
    if video is not None:
        if render:
            frames_gif(frames, video)
        else:
            maze_gif(task, evaluated.observations[0], video)
    return {"task": task.name, "episodes": episodes, "successes": successes, "success_rate": successes / episodes,
            "ci95": [low, high], "perturb": perturb, "episode_success": evaluated.success.tolist(), **metrics}


def frames_gif(frames: list[np.ndarray], path: Path, fps: int = 25) -> None:
    """RGB frames (H, W, 3) to an animated GIF."""
    from PIL import Image

    images = [Image.fromarray(np.asarray(frame, dtype=np.uint8)) for frame in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)


def maze_gif(task: tasks.MazeTask, states: np.ndarray, path: Path, fps: int = 20) -> None:
    """The point moving through the maze along ``states`` (T + 1, 2), as an animated GIF."""
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4, 4))
    FigureCanvasAgg(fig)  # the canvas the writer grabs frames from
    ax = fig.subplots()
    draw_maze(ax, task)
    (trail,) = ax.plot([], [], "b-", lw=1.5)
    (point,) = ax.plot([], [], "bo", markersize=8)

    def draw(t):
        trail.set_data(states[: t + 1, 1], states[: t + 1, 0])
        point.set_data(states[t : t + 1, 1], states[t : t + 1, 0])
        return trail, point

    FuncAnimation(fig, draw, frames=len(states), blit=True).save(path, writer=PillowWriter(fps=fps))
