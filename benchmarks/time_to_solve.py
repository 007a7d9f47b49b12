"""Sections 3-5 of BENCHMARKS.md read off finished run directories.

python benchmarks/time_to_solve.py RUN_DIR [RUN_DIR ...]

For each run: its size (env steps, episodes, updates, wall), the first successful training episode (with the
env steps and wall time at which it happened), the first evaluation with success >= 0.9 (env steps, updates,
wall), the cells visited and the closest approach to s*, when the cells visited first grew past the random
warm-up's (env steps, wall), where the wall time went, and the peak resident memory. Then the median and range
over the runs of the wall time to each milestone (a run that never reached it counts as the slowest), and how
many runs had reached each within 5, 10 and 20 minutes: the counts of BENCHMARKS.md's per-minute comparison
of batch sizes.
"""

import csv
import json
import statistics
import sys
from pathlib import Path


def milestones(run_dir: Path) -> dict:
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    summary = json.loads((run_dir / "summary.json").read_text()) if (run_dir / "summary.json").exists() else {}
    last = rows[-1]

    def wall_at(env_steps: int) -> float:  # the first evaluation row at or after env_steps
        return next((r for r in rows if r["env_steps"] >= env_steps), last)["wall_s"]

    with open(run_dir / "episodes.csv", newline="") as f:
        first = next((e for e in csv.DictReader(f) if e["single_goal_success"] == "1"), None)
    solved = next((r for r in rows if r["eval/success"] >= 0.9), None)
    warm_up = rows[0]["train/cells_visited"]
    grew = next((r for r in rows if r["train/cells_visited"] > warm_up + 1), None)
    return {
        "run": str(run_dir), "env_steps": last["env_steps"], "episodes": last["episodes"],
        "updates": last["updates"], "wall_s": last["wall_s"],
        "first_success": None if first is None else
        (int(first["episode"]), int(first["env_steps"]), wall_at(int(first["env_steps"]))),
        "eval_0.9": None if solved is None else (solved["env_steps"], solved["updates"], solved["wall_s"]),
        "cells": (warm_up, last["train/cells_visited"]), "closest": last["train/closest_goal_distance_cells"],
        "explored_from": None if grew is None else (grew["env_steps"], grew["wall_s"]),
        "time_fractions": summary.get("time_fractions"), "peak_rss_mb": summary.get("peak_rss_mb"),
    }


def spread(values: list, count: int) -> str:
    """Median and range of the wall times; a run that never got there counts as slower than every other."""
    if len(values) < count:
        reached = f"{len(values)} of {count} reached"
        if 2 * len(values) > count:  # the median is still a reached value
            ordered = sorted(values) + [float("inf")] * (count - len(values))
            reached += f", median {statistics.median(ordered):,.0f} s"
        return reached if not values else f"{reached}; those: {', '.join(f'{v:,.0f}' for v in sorted(values))} s"
    return f"median {statistics.median(values):,.0f} s (range {min(values):,.0f}-{max(values):,.0f} s)"


MILESTONES = {"explored": "explored_from", "had a success": "first_success", "reached eval >= 0.9": "eval_0.9"}


def main(run_dirs: list[str]) -> None:
    runs = [milestones(Path(d)) for d in run_dirs]
    for m in runs:
        print(json.dumps(m))
    # every milestone is a tuple ending with its wall time, or None for a run that never reached it
    wall = {name: [m[key][-1] for m in runs if m[key]] for name, key in MILESTONES.items()}
    print("wall time to the first successful episode:", spread(wall["had a success"], len(runs)))
    print("wall time to exploration past the warm-up's cells:", spread(wall["explored"], len(runs)))
    print("wall time to eval success >= 0.9:", spread(wall["reached eval >= 0.9"], len(runs)))
    for minutes in (5, 10, 20):  # the per-minute comparison of BENCHMARKS.md, section 3
        counts = " / ".join(f"{sum(t <= 60 * minutes for t in times)}" for times in wall.values())
        print(f"within {minutes} min of wall time, runs that {' / '.join(MILESTONES)}: {counts} of {len(runs)}")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    main(sys.argv[1:])
