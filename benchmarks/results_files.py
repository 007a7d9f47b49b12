"""The files of results/ that come from group directories rather than from ``sgcrl-mini ablate``.

    python benchmarks/results_files.py compare OUT_STEM LABEL=DIR [LABEL=DIR ...]
    python benchmarks/results_files.py emergence RUN_DIR OUT.json ENV_STEPS[,ENV_STEPS ...]
    python benchmarks/results_files.py sawyer GROUP_DIR [ENV_STEPS]
    python benchmarks/results_files.py similarity OUT.json EVERY RUN_DIR [RUN_DIR ...]

``compare`` sets group directories (``sgcrl-mini train TASK --seeds ... --out DIR``) side by side as an ablation
would: OUT_STEM.png (``analysis.plot_comparison``), OUT_STEM.json (``analysis.summarize`` per label) and the
table ``ablate`` prints, each label tested against the first.
``emergence`` writes the compact record of one run that notebook 4 reads: its evaluations, the closest approach
of its training episodes to s* (the least over each 160 episodes) and the greedy evaluation trajectories at the
given env steps. ``sawyer`` prints the per-seed table of a Sawyer study that RESULTS.md quotes (read as if it
had stopped at ENV_STEPS, if given): the first successful episode, object cells at 100k / 300k env steps and at
the end, the evaluations' closest approach ‖s − s*‖ (first / best / last), the training episodes' closest
approach and that of the random warm-up's episodes, the critic's late accuracy, and the last policy std and α.
``similarity`` writes the record of some runs' goal-similarity maps that notebook 7 reads: per run, every
evaluation's summaries (with its success, cells visited and the cell its first greedy episode ended in) and the
maps of every EVERY-th evaluation, of the last, and of the first evaluation after the first training episode
that reached s*.
The commands behind each file are in RESULTS.md.
"""

import csv
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parents[1]))
import analysis  # noqa: E402
import cli  # noqa: E402
from study import seed_dirs  # noqa: E402

EPISODES_PER_POINT = 160


def label_and_dir(item: str) -> tuple[str, str]:
    """Split LABEL=DIR where either may hold '=' (a label "algo=sac (8M)", an ablation's variant directory
    "explore=single,actor_goals=mixed"): at the first '=' whose right side is a directory."""
    for at in (i for i, char in enumerate(item) if char == "="):
        if Path(item[at + 1:]).is_dir():
            return item[:at], item[at + 1:]
    sys.exit(f"error: {item!r} names no directory; expected LABEL=DIR")


def compare(stem: Path, labelled: list[str]) -> None:
    runs = {}
    for item in labelled:
        label, directory = label_and_dir(item)
        runs[label] = [analysis.read_run(run_dir) for run_dir in seed_dirs(Path(directory))]
    steps = max(run["rows"][-1]["env_steps"] for found in runs.values() for run in found)
    analysis.plot_comparison(runs, stem.with_suffix(".png"), title=f"{stem.name}, up to {steps:,} env steps")
    results = analysis.summarize(runs)
    stem.with_suffix(".json").write_text(json.dumps({"dirs": labelled, "results": results}, indent=1))
    cli.print_results(results, title=f"{stem.name}, {steps:,} env steps")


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


def similarity(out: Path, every: int, run_dirs: list[Path]) -> None:
    record = {"what": "Goal-similarity maps f(c, pi(c, s*), s*) of some runs (similarity.jsonl rows, every "
                      f"{every}th evaluation, the last, and the first after s* was first reached in training), "
                      "and every evaluation's summaries.", "runs": {}}
    for run_dir in run_dirs:
        rows = analysis.read_run(run_dir)["rows"]
        maps = analysis.read_similarity(run_dir)
        walls_shape = np.array(maps[0]["value"]).shape
        ends = [json.loads(line)["states"][-1] for line in (run_dir / "trajectories.jsonl").read_text().splitlines()]
        with open(run_dir / "episodes.csv", newline="") as f:
            found = next((e for e in csv.DictReader(f) if e["single_goal_success"] == "1"), None)
        keep = set(range(0, len(maps), every)) | {len(maps) - 1}
        if found is not None:
            keep.add(next(i for i, row in enumerate(maps) if row["env_steps"] >= int(found["env_steps"])))
        keys = ("eval/success", "train/cells_visited", *(k for k in rows[-1] if k.startswith("similarity/")))
        record["runs"][run_dir.name] = {
            "seed": json.loads((run_dir / "config.json").read_text())["seed"],
            "first_success": None if found is None else {"episode": int(found["episode"]),
                                                         "env_steps": int(found["env_steps"])},
            "evaluations": {"env_steps": [row["env_steps"] for row in rows],
                            **{key: [row.get(key) for row in rows] for key in keys},
                            "final_cell": [[int(min(max(x, 0), n - 1)) for x, n in zip(end, walls_shape)]
                                           for end in ends]},
            "maps": [maps[i] for i in sorted(keep)],
        }
    out.write_text(json.dumps(record, separators=(",", ":")))


def sawyer(group: Path, at: float) -> None:
    for run_dir in seed_dirs(group):
        rows = [r for r in analysis.read_run(run_dir)["rows"] if r["env_steps"] <= at]
        if not rows:  # a seed stopped before its first evaluation (or not yet started)
            print(f"| {run_dir.name.removeprefix('seed')} | no evaluation logged |")
            continue
        with open(run_dir / "episodes.csv", newline="") as f:
            episodes = [e for e in csv.DictReader(f) if int(e["env_steps"]) <= at]
        warmup_steps = json.loads((run_dir / "config.json").read_text())["warmup_steps"]
        successes = [int(e["episode"]) for e in episodes if e["single_goal_success"] == "1"]
        closest = lambda found: min(float(e["min_distance"]) for e in found)  # noqa: E731
        cells_at = lambda steps: next(r for r in rows if r["env_steps"] >= steps or r is rows[-1])[  # noqa: E731
            "train/cells_visited"]
        evals = [r["eval/min_distance"] for r in rows if r.get("eval/min_distance") is not None]
        last = rows[-1]
        first = f"{successes[0]:,} ({len(successes)} successful in all)" if successes else "none"
        print(f"| {run_dir.name.removeprefix('seed')} | {last['env_steps']:,} | {last['episodes']:,} | "
              f"{last['updates']:,} | {first} | {max(r['eval/success'] or 0.0 for r in rows):.1f} | "
              f"{cells_at(100_000):,} / {cells_at(300_000):,} / {last['train/cells_visited']:,} | "
              f"{evals[0]:.2f} / {min(evals):.2f} / {evals[-1]:.2f} | {closest(episodes):.2f} "
              f"({closest([e for e in episodes if int(e['env_steps']) <= warmup_steps]):.2f}) | "
              f"{analysis.late_critic_accuracy(rows):.2f} | "
              f"{last['train/policy_std']:.2f}, {last['train/alpha']:.2f} |")


if __name__ == "__main__":
    command, *arguments = sys.argv[1:]
    if command == "compare":
        compare(Path(arguments[0]), arguments[1:])
    elif command == "emergence":
        emergence(Path(arguments[0]), Path(arguments[1]), [int(s) for s in arguments[2].split(",")])
    elif command == "similarity":
        similarity(Path(arguments[0]), int(arguments[1]), [Path(a) for a in arguments[2:]])
    elif command == "sawyer":
        sawyer(Path(arguments[0]), float(arguments[1]) if len(arguments) > 1 else float("inf"))
    else:
        sys.exit(f"unknown command {command!r}; allowed: compare, emergence, similarity, sawyer")
