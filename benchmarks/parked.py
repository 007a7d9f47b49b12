"""What a spiral seed that stays on its warm-up cells differs in, early, from one that leaves them.

    python benchmarks/parked.py DIR [DIR ...] --parked 4,5,104,107 [--at 50000,100000,150000]

Each DIR is a group directory of the spiral (``sgcrl-mini train spiral --seeds ... --out DIR``); ``--parked``
names the seeds known (from a longer run of the same seeds on the same machine) to keep their warm-up cells.
For every logged quantity of metrics.jsonl worth a look, and for three read off the goal-similarity map
(similarity.jsonl), the table gives, at each budget of ``--at``, the median (min-max) over the parked seeds and
over the others, and ``analysis.permutation_test``'s two-sided p of the difference in means. The map's three:
the *pull* (the largest f(c, π(c, s*), s*) over the unvisited cells next to a visited one, less the largest over
visited cells: positive when the critic rates a cell just beyond the frontier above every cell the agent knows),
the *slope* (the Spearman correlation over visited cells between f and closeness to s* along the maze: positive
when the critic already ranks the warm-up cells in the order that leads to s*), and the *peak distance* (cells
along the maze from the map's peak to s*).
"""

import argparse
import statistics
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parents[1]))
import tasks  # noqa: E402
from analysis import permutation_test, read_run, read_similarity, similarity_grid  # noqa: E402
from study import seed_dirs  # noqa: E402

LOGGED = {
    "train/cells_visited": "cells visited",
    "train/closest_goal_distance_cells": "closest cell to s* (cells)",
    "train/categorical_accuracy": "critic accuracy",
    "train/alpha": "α",
    "train/entropy": "actor entropy",
    "train/policy_std": "policy std",
    "train/policy_saturation": "policy saturation",
    "margin": "logit margin (pos − neg)",
    "similarity/visited_mean": "f over visited cells",
    "similarity/unvisited_max": "largest f over unvisited cells",
    "similarity/cosine_visited_mean": "cosine over visited cells",
}
FROM_MAP = {"pull": "pull at the frontier", "slope": "slope toward s* (Spearman)", "peak": "peak cells from s*"}


def ranks(x: np.ndarray) -> np.ndarray:
    order = np.argsort(x, kind="stable")
    r = np.empty(len(x))
    r[order] = np.arange(len(x))
    for value in np.unique(x):  # ties share their mean rank
        r[x == value] = r[x == value].mean()
    return r


def map_facts(row: dict, goal_distance: np.ndarray) -> dict:
    """The pull, slope and peak distance of one similarity.jsonl row (``goal_distance`` a (rows, cols) grid)."""
    value = similarity_grid(row)
    visited = np.zeros(value.shape, bool)
    for r, c in row["visited"]:
        visited[r, c] = True
    free = np.isfinite(value)
    near = np.zeros_like(visited)  # unvisited free cells with a visited neighbour
    for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        near |= np.roll(visited, (dr, dc), axis=(0, 1))
    near &= free & ~visited
    pull = float(value[near].max() - value[visited].max()) if near.any() else None
    x, y = value[visited], -goal_distance[visited]
    slope = float(np.corrcoef(ranks(x), ranks(y))[0, 1]) if len(x) > 2 and x.std() > 0 else None
    peak = np.unravel_index(np.nanargmax(value), value.shape)
    return {"pull": pull, "slope": slope, "peak": float(goal_distance[peak])}


def seed_row(run_dir: Path, at: int, goal_distance: np.ndarray) -> dict:
    row = [r for r in read_run(run_dir)["rows"] if r["env_steps"] <= at][-1]
    row["margin"] = row["train/logits_pos"] - row["train/logits_neg"]
    latest_map = [m for m in read_similarity(run_dir) if m["env_steps"] <= at][-1]
    return {**row, **map_facts(latest_map, goal_distance)}


def spread(values: list[float]) -> str:
    return f"{statistics.median(values):.3g} ({min(values):.3g} to {max(values):.3g})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dirs", nargs="+", type=Path)
    parser.add_argument("--parked", required=True, help="comma-separated seeds that keep their warm-up cells")
    parser.add_argument("--at", default="50000,100000,150000", help="comma-separated env-step budgets")
    args = parser.parse_args()
    parked = {int(s) for s in args.parked.split(",")}
    task = tasks.get_task("spiral")
    goal_distance = task.goal_distance_cells().reshape(task.walls.shape)
    runs = [run for d in args.dirs for run in seed_dirs(d)]
    seeds = [int(run.name[len("seed"):]) for run in runs]
    names = {**LOGGED, **FROM_MAP}
    for at in (int(a) for a in args.at.split(",")):
        facts = [seed_row(run, at, goal_distance) for run in runs]
        print(f"\nat {at:,} env steps: {sum(s in parked for s in seeds)} parked seeds, "
              f"{sum(s not in parked for s in seeds)} others\n")
        print("| quantity | parked | others | p |\n| --- | --- | --- | --- |")
        for key, name in names.items():
            a = [f[key] for f, s in zip(facts, seeds) if s in parked and f.get(key) is not None]
            b = [f[key] for f, s in zip(facts, seeds) if s not in parked and f.get(key) is not None]
            if len(a) < 2 or len(b) < 2:
                continue
            print(f"| {name} | {spread(a)} | {spread(b)} | {permutation_test(a, b):.2g} |")


if __name__ == "__main__":
    main()
