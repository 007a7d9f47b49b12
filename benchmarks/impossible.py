"""The impossible goal against its control, read off an ablation directory.

    python benchmarks/impossible.py ABLATION_DIR [--figure PNG]
    python benchmarks/impossible.py ablations/impossible-against-impossible-control --figure results/impossible-ends.png

For ``sgcrl-mini ablate --task impossible --against impossible-control``: per variant, the reachable cells
visited (of the maze's 47) at fractions of the budget as mean ± standard error over seeds, the seeds that
reached the goal (a successful training episode; none can on ``impossible``), and where the greedy evaluation
episodes of the last fifth of training end: the cells, with how many of those episodes end there; then each
variant against the first: a permutation test on the cells visited at the end, Fisher's exact test on the seeds
that reached the goal. With
``--figure PATH``, the mazes with those end points, one panel per variant.
"""

import collections
import json
import statistics
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parents[1]))
import analysis  # noqa: E402
import tasks  # noqa: E402

REACHABLE = 47  # the impossible maze's cells reachable from (0, 0) (tests/test_tasks.py)


def mean_se(values: list[float]) -> str:
    mean, se = analysis.mean_se(values)
    return "-" if mean is None else f"{mean:.1f}" + ("" if se is None else f" ± {se:.1f}")


def variant_facts(variant_dir: Path, seeds: list[int], fractions=(0.1, 0.25, 0.5, 1.0)) -> dict:
    task = tasks.get_task(json.loads((variant_dir / f"seed{seeds[0]}" / "config.json").read_text())["task"])
    cells, reached, ends, points = collections.defaultdict(list), 0, collections.Counter(), []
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
                points.append(record["states"][-1])
                ends[tuple(int(i) for i in tasks.cell_of(np.array(record["states"][-1]), task.walls.shape))] += 1
    return {"task": task, "budget": budget, "cells": cells, "reached": reached, "ends": ends,
            "points": np.array(points)}


def figure(facts_by_variant: dict[str, dict], path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5 * len(facts_by_variant), 5), layout="constrained")
    for ax, (variant, facts) in zip(fig.subplots(1, len(facts_by_variant)), facts_by_variant.items()):
        analysis.draw_maze(ax, facts["task"])
        jitter = np.random.default_rng(0).uniform(-0.1, 0.1, facts["points"].shape)
        ax.plot(*(facts["points"] + jitter)[:, ::-1].T, "o", color="tab:blue", alpha=0.3, markersize=5,
                label="end of a greedy episode")
        ax.set_title(f"{facts['task'].name}: last fifth of training, {facts['budget']:,} env steps")
        ax.legend(loc="lower left", fontsize=8)
    fig.savefig(path, dpi=100)


def main(path: Path, figure_path: Path | None) -> None:
    plan = json.loads((path / "ablation.json").read_text())
    seeds = plan["seeds"]
    facts_by_variant = {}
    for variant in plan["variants"]:
        facts = facts_by_variant[variant] = variant_facts(path / variant, seeds)
        print(f"{variant} ({facts['task'].name}, {len(seeds)} seeds, {facts['budget']:,} env steps)")
        for fraction, values in facts["cells"].items():
            print(f"  cells visited at {fraction:.0%} of the budget: {mean_se(values)} of {REACHABLE} "
                  f"({statistics.mean(values) / REACHABLE:.0%})")
        print(f"  seeds with a training episode that reached the goal: {facts['reached']}/{len(seeds)}")
        total = sum(facts["ends"].values())
        print("  greedy evaluation episodes of the last fifth end in: " + ", ".join(
            f"{cell} {count / total:.0%}" for cell, count in facts["ends"].most_common(6)))
    (first, a), *others = facts_by_variant.items()
    for variant, b in others:
        cells_p = analysis.permutation_test(b["cells"][1.0], a["cells"][1.0])
        reached_p = analysis.fisher_exact(b["reached"], len(seeds), a["reached"], len(seeds))
        print(f"{variant} against {first}: cells visited at the end, permutation test p = {cells_p:.2f}; "
              f"seeds that reached the goal, Fisher's exact test p = {reached_p:.2f}")
    if figure_path is not None:
        figure(facts_by_variant, figure_path)
        print(f"wrote {figure_path}")


if __name__ == "__main__":
    arguments = sys.argv[1:]
    main(Path(arguments[0]), Path(arguments[2]) if arguments[1:2] == ["--figure"] else None)
