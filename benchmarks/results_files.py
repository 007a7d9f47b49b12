"""The files of results/ that come from group directories rather than from ``sgcrl-mini ablate``.

    python benchmarks/results_files.py compare OUT_STEM LABEL=DIR [LABEL=DIR ...]
    python benchmarks/results_files.py emergence RUN_DIR OUT.json ENV_STEPS[,ENV_STEPS ...]

``compare`` sets group directories (``sgcrl-mini train TASK --seeds ... --out DIR``) side by side as an ablation
would: OUT_STEM.png (``analysis.plot_comparison``) and OUT_STEM.json (``analysis.summarize`` per label).
``emergence`` writes the compact record of one run that notebook 4 reads: its evaluations, the closest approach
of its training episodes to s* (the least over each 160 episodes) and the greedy evaluation trajectories at the
given env steps. The commands behind each file are in RESULTS.md.
"""

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parents[1]))
import analysis  # noqa: E402
from study import seed_dirs  # noqa: E402

EPISODES_PER_POINT = 160


def compare(stem: Path, labelled: list[str]) -> None:
    runs = {}
    for item in labelled:
        label, directory = item.rsplit("=", 1)
        runs[label] = [analysis.read_run(run_dir) for run_dir in seed_dirs(Path(directory))]
    steps = max(run["rows"][-1]["env_steps"] for found in runs.values() for run in found)
    analysis.plot_comparison(runs, stem.with_suffix(".png"), title=f"{stem.name}, up to {steps:,} env steps")
    stem.with_suffix(".json").write_text(json.dumps({"dirs": labelled, "results": analysis.summarize(runs)},
                                                    indent=1))


def emergence(run_dir: Path, out: Path, at: list[int]) -> None:
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    trajectories = {}
    for line in (run_dir / "trajectories.jsonl").read_text().splitlines():
        record = json.loads(line)
        trajectories[record["env_steps"]] = record["states"]
    episodes = np.loadtxt(run_dir / "episodes.csv", delimiter=",", skiprows=1)  # episode, env_steps, ...
    closest = episodes[:, 5].reshape(-1, EPISODES_PER_POINT).min(axis=1)
    fields = (("env_steps", "env_steps"), ("cells_visited", "train/cells_visited"), ("eval_success", "eval/success"),
              ("final_goal_distance_cells", "eval/final_goal_distance_cells"),
              ("closest_goal_distance_cells", "train/closest_goal_distance_cells"))
    record = {
        "what": "The evaluations (with the cells visited so far and the closest of them to s*), the closest "
                "approach of the training episodes to s* (the least over each 160 episodes), and the greedy "
                "evaluation trajectories at four points of training.",
        "run": str(run_dir),
        "seed": json.loads((run_dir / "config.json").read_text())["seed"],
        "first_success_episode": int(episodes[episodes[:, 3] > 0, 0][0]),
        "evaluations": {name: [row[key] for row in rows] for name, key in fields},
        "episodes": {"per": EPISODES_PER_POINT,
                     "env_steps": [int(x) for x in episodes[EPISODES_PER_POINT - 1::EPISODES_PER_POINT, 1]],
                     "closest_goal_distance_cells": [float(x) for x in closest]},
        "trajectories": {str(s): [[round(a, 3) for a in p] for p in trajectories[s]] for s in at},
    }
    out.write_text(json.dumps(record, separators=(",", ":")))


if __name__ == "__main__":
    command, *arguments = sys.argv[1:]
    if command == "compare":
        compare(Path(arguments[0]), arguments[1:])
    elif command == "emergence":
        emergence(Path(arguments[0]), Path(arguments[1]), [int(s) for s in arguments[2].split(",")])
    else:
        sys.exit(f"unknown command {command!r}; allowed: compare, emergence")
