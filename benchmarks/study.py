"""The emergence study's table: how reliably a setting solves the spiral, read off group directories.

    python benchmarks/study.py DIR [DIR ...] [--at ENV_STEPS]

Each DIR is a group directory (``sgcrl-mini train spiral --seeds 0-9 --out DIR``), a variant of an ablation
(``ablations/NAME/VARIANT``) or a run directory. For each:
the env steps reached (the fewest over its seeds), the seeds that explored (visited at least 28 cells, more
than uniformly random episodes of that budget do: ``python benchmarks/study.py --chance`` counts them), the
seeds with a training episode that reached s*, the seeds solved (an evaluation with success >= 0.9) with the 95 % Wilson interval, Fisher's exact test of the
seeds solved against the first DIR's, the seeds whose last evaluation is >= 0.9 too ("stays solved"), the mean
success of the evaluations in the last fifth of the env steps (± s.e. over seeds), the median env steps to the
first evaluation >= 0.9 and to the first successful training episode (seeds that never got there count as
slowest; the median is '-' where fewer than half got there), the median first-success episode, and the median
cells visited at 1M, 2M, 4M env steps and at the end, and how many seeds' last 1,000 training episodes (the
stochastic policy) reached s* at all, with the largest such success rate. Per seed (on stderr, one JSON line
each), also how many evaluations had success >= 0.9, how many training episodes reached s* and the last that
did, the success of the last 1,000 episodes on their own commanded goals (differs from s* under --explore
multi), on a maze the median and s.d. of those episodes' closest approach to s* (episodes.csv's
``closest_goal_distance_cells``: an s.d. near 0 says the policy repeats one path), where the last evaluation
ended (cells along the maze from s*), the last policy std and α, and the critic's categorical accuracy on its
own replay batches (the mean of the last 10 logged rows; chance 1/B). Env steps, not wall time, compare
settings: the seeds of a group share one wall clock. ``--at ENV_STEPS`` reads every run as if it had stopped
there (its logged rows and episodes up to that many env steps), so that a longer run can be set beside a
shorter one at the same budget.
"""

import csv
import json
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parents[1]))
from analysis import SOLVED, fisher_exact, late_critic_accuracy, mean_se, wilson_interval  # noqa: E402


# A seed "explored" when it visited more of the spiral than chance does: 40,000 uniformly random episodes from
# the start (a 4M-step budget's worth) visit 27 cells, 10,000 visit 25 and the 112 of the warm-up 19.
EXPLORED_CELLS = 28
LATE_EPISODES = 1000


def seed_dirs(path: Path) -> list[Path]:
    if (path / "group.json").exists():
        plan = json.loads((path / "group.json").read_text())
        return [path / f"seed{seed}" for seed in plan["seeds"]]
    seeds = sorted(path.glob("seed*/metrics.jsonl"), key=lambda found: int(found.parent.name[len("seed"):]))
    return [found.parent for found in seeds] or [path]  # a variant of an ablation (VARIANT/seedN), or one run


def seed_facts(run_dir: Path, at: float = float("inf")) -> dict:
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    rows = [r for r in rows if r["env_steps"] <= at]
    with open(run_dir / "episodes.csv", newline="") as f:
        episodes = [e for e in csv.DictReader(f) if int(e["env_steps"]) <= at]
    successes = [e for e in episodes if e["single_goal_success"] == "1"]  # training episodes that reached s*
    first = successes[0] if successes else None
    late = [e["single_goal_success"] == "1" for e in episodes[-LATE_EPISODES:]]
    late_own = [e["success"] == "1" for e in episodes[-LATE_EPISODES:]]  # the commanded goal: s* unless multi
    late_closest = [float(e["closest_goal_distance_cells"]) for e in episodes[-LATE_EPISODES:]
                    if e.get("closest_goal_distance_cells")]  # cells from s*; empty off a maze
    solved = next((r for r in rows if r["eval/success"] >= SOLVED), None)

    def cells_at(env_steps: int):
        row = next((r for r in rows if r["env_steps"] >= env_steps), None)
        return None if row is None else row["train/cells_visited"]

    return {"seed": json.loads((run_dir / "config.json").read_text())["seed"],
            "env_steps": rows[-1]["env_steps"],
            "explored": rows[-1]["train/cells_visited"] >= EXPLORED_CELLS,
            "solved_at": None if solved is None else solved["env_steps"],
            "evaluations_solved": sum(r["eval/success"] >= SOLVED for r in rows),
            "late_eval_success": statistics.mean(r["eval/success"] for r in rows
                                                 if r["env_steps"] > 0.8 * rows[-1]["env_steps"]),
            "stays_solved": rows[-1]["eval/success"] >= SOLVED,
            "first_success_episode": None if first is None else int(first["episode"]),
            "first_success_env_steps": None if first is None else int(first["env_steps"]),
            "successful_episodes": len(successes),
            "last_success_episode": int(successes[-1]["episode"]) if successes else None,
            "cells": {m: cells_at(m * 1_000_000) for m in (1, 2, 4)} | {"end": rows[-1]["train/cells_visited"]},
            "closest": rows[-1]["train/closest_goal_distance_cells"],
            # How often the stochastic policy of training reaches s* now, beside the greedy one of evaluation.
            "late_training_success": sum(late) / max(len(late), 1),
            "late_own_goal_success": sum(late_own) / max(len(late_own), 1),
            "late_closest_cells": statistics.median(late_closest) if late_closest else None,
            "late_closest_cells_sd": statistics.pstdev(late_closest) if late_closest else None,
            "last_eval_distance_cells": rows[-1]["eval/final_goal_distance_cells"],
            "policy_std": rows[-1]["train/policy_std"], "alpha": rows[-1]["train/alpha"],
            "late_categorical_accuracy": late_critic_accuracy(rows),  # on its own replay, chance 1/B
            # The goal-similarity map's largest value over unvisited cells (a maze run; None once all are visited).
            "similarity_unvisited_max": rows[-1].get("similarity/unvisited_max"),
            "wall_s": rows[-1].get("wall_s")}


def cost_per_step(facts: list[dict]) -> str:
    """Wall µs per seed and env step: the seeds of a group share one wall clock; '-' where none was logged."""
    walls = [f["wall_s"] for f in facts if f["wall_s"] is not None]
    return f"{1e6 * max(walls) / sum(f['env_steps'] for f in facts):.0f}" if walls else "-"


def similarity_range(values: list) -> str:
    """Median (min-max) of the seeds' largest unvisited similarity; '-' for runs without the map."""
    values = [v for v in values if v is not None]
    if not values:
        return "-"
    return f"{statistics.median(values):,.0f} ({min(values):,.0f}-{max(values):,.0f})"


def median_or_dash(values: list, count: int, missing_slowest: bool = True) -> str:
    """Median with missing values counted as slowest (a time never reached), or with ``missing_slowest`` false
    left out (a count at a budget a run did not reach); '-' when half the seeds or fewer have a value."""
    if 2 * len(values) <= count:
        return "-"
    missing = [float("inf")] * (count - len(values)) if missing_slowest else []
    return f"{statistics.median(sorted(values) + missing):,.0f}"


def mean_pm(values: list) -> str:
    mean, se = mean_se(values)
    return "-" if mean is None else f"{mean:.2f}" + ("" if se is None else f" ± {se:.2f}")


def main(paths: list[str], at: float = float("inf")) -> None:
    header = ("setting", "env steps", "explored", "reached s* in training", "solved", "95% interval", "p against the first", "stays solved",
              "mean eval success, last fifth", "median env steps to eval>=0.9", "median first-success episode",
              "median cells 1M/2M/4M/end", "µs per seed-env-step",
              "median largest unvisited similarity (range)",
              f"training success, last {LATE_EPISODES:,} episodes (seeds > 0; max)")
    print(" | ".join(header))
    print(" | ".join("---" for _ in header))
    for i, path in enumerate(map(Path, paths)):
        facts = [seed_facts(d, at) for d in seed_dirs(path) if (d / "metrics.jsonl").exists()]
        if not facts:
            sys.exit(f"error: {path} holds no run with a metrics.jsonl (a group or run directory of train)")
        n = len(facts)
        solved = [f for f in facts if f["solved_at"] is not None]
        low, high = wilson_interval(len(solved), n)
        if i == 0:
            first = (len(solved), n)
        p = "-" if i == 0 else f"{fisher_exact(len(solved), n, *first):.2f}"
        cells = "/".join(median_or_dash([f["cells"][k] for f in facts if f["cells"][k] is not None], n, False)
                         for k in (1, 2, 4, "end"))
        steps = f"{min(f['env_steps'] for f in facts) / 1e6:.2f}M"
        reached = sum(f["first_success_episode"] is not None for f in facts)
        print(" | ".join([path.name, steps, f"{sum(f['explored'] for f in facts)}/{n}", f"{reached}/{n}",
                          f"{len(solved)}/{n}",
                          f"{low:.2f}-{high:.2f}", p,
                          f"{sum(f['stays_solved'] for f in facts)}/{n}",
                          mean_pm([f["late_eval_success"] for f in facts]),
                          median_or_dash([f["solved_at"] for f in solved], n),
                          median_or_dash([f["first_success_episode"] for f in facts
                                          if f["first_success_episode"] is not None], n), cells,
                          cost_per_step(facts),
                          similarity_range([f["similarity_unvisited_max"] for f in facts]),
                          f"{sum(f['late_training_success'] > 0 for f in facts)}/{n}; "
                          f"{max(f['late_training_success'] for f in facts):.2f}"]))
    for path in map(Path, paths):
        for d in seed_dirs(path):
            if (d / "metrics.jsonl").exists():
                print(path.name, json.dumps(seed_facts(d, at)), file=sys.stderr)


def chance(counts=(112, 10_000, 40_000)) -> None:
    """Cells of the spiral visited by N uniformly random episodes from the start (the basis of EXPLORED_CELLS)."""
    import numpy as np

    import tasks

    spiral = tasks.get_task("spiral")
    for seed, n in enumerate(counts):
        envs, rng, cells = spiral.make_envs(n, seed), np.random.default_rng(seed), set()
        envs.reset()
        for _ in range(spiral.episode_length):
            states, _ = envs.step(rng.uniform(-1, 1, (n, 2)))
            cells |= set(np.unique(envs.cells(states)).tolist())
        print(f"{n:,} random episodes: {len(cells)} cells")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    if sys.argv[1:] == ["--chance"]:
        chance()
    else:
        args = sys.argv[1:]
        at = float("inf")
        if "--at" in args:
            i = args.index("--at")
            at = int(args[i + 1])
            del args[i:i + 2]
        main(args, at)
