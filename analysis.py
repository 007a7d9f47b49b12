"""The paper's comparisons on top of ``sgcrl_mini.train``: ablation variants across seeds, their results table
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

import numpy as np

import tasks

# The axes an ablation can vary, each with its SGCRL value first (SPEC §4-§6; paper figs. monolithic,
# envs, ablations).
AXES: dict[str, tuple[str, ...]] = {
    "critic": ("inner", "monolithic"),
    "explore": ("single", "multi"),
    "actor_goals": ("mixed", "single"),
    "entropy": ("off", "adaptive"),
}
# The paper ran the critic comparison at batch 32 for both critics (``fig:monolithic`` footnote).
CRITIC_ABLATION_BATCH = 32


def variant_name(settings: dict[str, str]) -> str:
    """``explore=single,actor_goals=mixed``: a variant's directory name and table label."""
    return ",".join(f"{axis}={value}" for axis, value in settings.items())


def ablation_variants(base, varied: dict[str, list[str]]) -> dict[str, object]:
    """The configs to compare: every combination of the values of each varied axis, the base config's value
    first. ``base`` is a ``sgcrl_mini.Config``; returns ``{variant name: Config}``."""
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
        variants[variant_name(settings)] = dataclasses.replace(base, **settings)
    return variants


# --------------------------------------------------------------------------------------------------------------
# Results


def mean_se(values: list[float]) -> tuple[float | None, float | None]:
    """Mean and standard error of the mean (sample std / sqrt(n)); None for no values, se 0 for one."""
    if not values:
        return None, None
    array = np.asarray(values, dtype=np.float64)
    se = float(array.std(ddof=1) / math.sqrt(len(array))) if len(array) > 1 else 0.0
    return float(array.mean()), se


def read_run(run_dir: Path) -> dict:
    """A finished run's summary and its learning curve."""
    summary = json.loads((run_dir / "summary.json").read_text())
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return {"summary": summary, "rows": rows}


def summarize(runs_by_variant: dict[str, list[dict]]) -> dict:
    """Per variant: final eval success, first-success episode (over the seeds that succeeded, and how many never
    did), cells visited and the closest approach to s*, each as mean and standard error over seeds."""
    results = {}
    for name, runs in runs_by_variant.items():
        summaries = [run["summary"] for run in runs]
        firsts = [s["first_success_episode"] for s in summaries if s["first_success_episode"] is not None]
        closest = [s["closest_goal_distance_cells"] for s in summaries if s["closest_goal_distance_cells"] is not None]
        entry = {"seeds": [s["seed"] for s in summaries], "never_succeeded": len(summaries) - len(firsts)}
        for key, values in (("final_eval_success", [s["final_eval_success"] for s in summaries]),
                            ("best_eval_success", [s["best_eval_success"] for s in summaries]),
                            ("first_success_episode", firsts),
                            ("cells_visited", [s["cells_visited"] for s in summaries]),
                            ("closest_goal_distance_cells", closest)):
            entry[key], entry[f"{key}_se"] = mean_se(values)
        results[name] = entry
    return results


# --------------------------------------------------------------------------------------------------------------
# Plots (matplotlib, written as PNG)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def curves(runs: list[dict], key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Env steps, mean and standard error over seeds of ``key`` along the learning curve (cut to the shortest)."""
    length = min(len(run["rows"]) for run in runs)
    steps = np.array([row["env_steps"] for row in runs[0]["rows"][:length]])
    values = np.array([[row.get(key) or 0.0 for row in run["rows"][:length]] for run in runs], dtype=np.float64)
    se = values.std(axis=0, ddof=1) / math.sqrt(len(runs)) if len(runs) > 1 else np.zeros(length)
    return steps, values.mean(axis=0), se


def plot_comparison(runs_by_variant: dict[str, list[dict]], path: Path, title: str = "") -> None:
    """Eval success, cells visited and closest approach to s* against env steps; mean ± s.e. bands."""
    plt = _pyplot()
    keys = (("eval/success", "eval success on s*"), ("train/cells_visited", "cells visited (cumulative)"),
            ("train/closest_goal_distance_cells", "closest approach to s* (cells)"))
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for name, runs in runs_by_variant.items():
        for ax, (key, label) in zip(axes, keys):
            steps, mean, se = curves(runs, key)
            ax.plot(steps, mean, marker="." if len(steps) < 30 else None, label=f"{name} (n={len(runs)})")
            ax.fill_between(steps, mean - se, mean + se, alpha=0.25)
            ax.set_xlabel("env steps")
            ax.set_ylabel(label)
    axes[0].set_ylim(-0.05, 1.05)
    axes[0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def draw_maze(ax, task: tasks.MazeTask) -> None:
    """Walls as dark squares, rows downward, with the start and s* marked."""
    walls = task.walls
    ax.imshow(walls, cmap="Greys", origin="upper", extent=(0, walls.shape[1], walls.shape[0], 0), vmin=0, vmax=1.3)
    ax.plot(task.start[1], task.start[0], "rD", markersize=8, label="start")
    ax.plot(task.goal[1], task.goal[0], "*", color="gold", markersize=16, markeredgecolor="k", label="s*")
    ax.set_xlim(0, walls.shape[1])
    ax.set_ylim(walls.shape[0], 0)
    ax.set_xlabel("col")
    ax.set_ylabel("row")


def plot_run(run_dir: Path, path: Path, max_trajectories: int = 12) -> None:
    """One run: its learning and exploration curves, and the maze with evaluation trajectories at several
    points of training, coloured from early (dark) to late (bright) — the paper's impossible-goal figure."""
    plt = _pyplot()
    run = read_run(run_dir)
    config = json.loads((run_dir / "config.json").read_text())
    task = tasks.get_task(config["task"])
    trajectory_log = run_dir / "trajectories.jsonl"
    trajectories = [json.loads(line) for line in trajectory_log.read_text().splitlines()] if trajectory_log.exists() else []
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    steps = [row["env_steps"] for row in run["rows"]]
    marker = "." if len(steps) < 30 else None
    axes[0].plot(steps, [row["eval/success"] for row in run["rows"]], marker=marker, label="eval success")
    axes[0].plot(steps, [row["train/success_rate"] for row in run["rows"]], marker=marker, alpha=0.7,
                 label="training success")
    axes[0].set_ylim(-0.05, 1.05)
    axes[0].set_xlabel("env steps")
    axes[0].legend()
    axes[1].plot(steps, [row["train/cells_visited"] for row in run["rows"]], marker=marker)
    axes[1].set_xlabel("env steps")
    axes[1].set_ylabel("cells visited (cumulative)")
    draw_maze(axes[2], task)
    chosen = trajectories[:: max(1, math.ceil(len(trajectories) / max_trajectories))]
    colours = plt.cm.viridis(np.linspace(0, 1, max(len(chosen), 1)))
    for colour, trajectory in zip(colours, chosen):
        states = np.array(trajectory["states"])
        axes[2].plot(states[:, 1], states[:, 0], color=colour, lw=1.5, label=f"{trajectory['env_steps']:,}")
    axes[2].legend(fontsize=6, title="env steps", title_fontsize=7, loc="center left", bbox_to_anchor=(1, 0.5))
    fig.suptitle(f"{run_dir}: {config['task']}, seed {config['seed']}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
