"""The impossible goal against its control, read off an ablation directory.

    python benchmarks/impossible.py ablations/impossible-control

For ``sgcrl-mini ablate --task impossible --against impossible-control``: per variant, the reachable cells
visited (of the maze's 47) at fractions of the budget as mean ± standard error over seeds, the seeds that
reached the goal (a successful training episode; none can on ``impossible``), and where the greedy evaluation
episodes of the last fifth of training end: the cells, with how many of those episodes end there.
"""

import collections
import json
import math
import statistics
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parents[1]))
import tasks  # noqa: E402

REACHABLE = 47  # the impossible maze's cells reachable from (0, 0) (tests/test_tasks.py)


def mean_se(values: list[float]) -> str:
    if len(values) < 2:
        return f"{values[0]:.1f}" if values else "-"
    return f"{statistics.mean(values):.1f} ± {statistics.stdev(values) / math.sqrt(len(values)):.1f}"


def variant_facts(variant_dir: Path, seeds: list[int], fractions=(0.1, 0.25, 0.5, 1.0)) -> dict:
    task = tasks.get_task(json.loads((variant_dir / f"seed{seeds[0]}" / "config.json").read_text())["task"])
    cells, reached, ends = collections.defaultdict(list), 0, collections.Counter()
    for seed in seeds:
        run = variant_dir / f"seed{seed}"
        rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
        budget = rows[-1]["env_steps"]
        for fraction in fractions:
            row = next(r for r in rows if r["env_steps"] >= fraction * budget)
            cells[fraction].append(row["train/cells_visited"])
        reached += rows[-1]["train/first_success_episode"] is not None
        for line in (run / "trajectories.jsonl").read_text().splitlines():
            record = json.loads(line)
            if record["env_steps"] >= 0.8 * budget:
                ends[tuple(int(i) for i in tasks.cell_of(np.array(record["states"][-1]), task.walls.shape))] += 1
    return {"task": task.name, "budget": budget, "cells": cells, "reached": reached, "ends": ends}


def main(path: Path) -> None:
    plan = json.loads((path / "ablation.json").read_text())
    seeds = plan["seeds"]
    for variant in plan["variants"]:
        facts = variant_facts(path / variant, seeds)
        print(f"{variant} ({facts['task']}, {len(seeds)} seeds, {facts['budget']:,} env steps)")
        for fraction, values in facts["cells"].items():
            print(f"  cells visited at {fraction:.0%} of the budget: {mean_se(values)} of {REACHABLE} "
                  f"({statistics.mean(values) / REACHABLE:.0%})")
        print(f"  seeds with a training episode that reached the goal: {facts['reached']}/{len(seeds)}")
        total = sum(facts["ends"].values())
        print("  greedy evaluation episodes of the last fifth end in: " + ", ".join(
            f"{cell} {count / total:.0%}" for cell, count in facts["ends"].most_common(6)))


if __name__ == "__main__":
    main(Path(sys.argv[1]))
