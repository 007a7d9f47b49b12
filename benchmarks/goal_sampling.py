"""Why a seed that found s* does not keep it: how often the learner still sees s* afterwards.

    python benchmarks/goal_sampling.py RUN [RUN ...]

Each RUN is a maze run directory (a group's ``seedN``). Printed per run, one row of a Markdown table:

- the first training episode that reached s*, and how many did in all (``episodes.csv``);
- the episodes that reached s* among the replay buffer's window (its capacity in episodes, the newest ones)
  one buffer-length after the first success and at the end of the run: the data the critic is trained on;
- from the buffer of the last checkpoint, exactly (no sampling): the probability that a row's future goal
  s_{t+Δ} lies within the success radius of s* under the geometric future sampler, P(Δ = k) ∝ γ^k truncated
  at the episode end (``sgcrl_mini.future_offsets``), for a row drawn uniformly over episodes and times as
  ``sgcrl_mini.sample_batch`` draws it; and that times B, the expected rows per critic batch whose positive is
  s* (the actor's mixed goals see twice as many rows, the same fraction);
- where the last greedy evaluation ended (cells along the maze from s*), and in the last goal-similarity map
  (``similarity.jsonl``) its peak cell and how far the value at s*'s own cell lies below that peak;
- on stderr, one JSON line per run with all of it and the episodes that reached s* per 2,000 episodes.

A seed that reached s* a handful of times holds those episodes for one buffer-length only; while they are in
the buffer, s* is the positive of about ``p × B`` rows per update, and after they leave it, of none.
"""

import csv
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parents[1]))
import tasks  # noqa: E402
from analysis import read_similarity, similarity_grid  # noqa: E402
from config import Config  # noqa: E402
from rundir import last_row, read_checkpoint  # noqa: E402
from training import buffer_capacity  # noqa: E402


def future_weights(episode_length: int, gamma: float) -> np.ndarray:
    """W[t, u] = P(s_u is the future goal of s_t): P(Δ = k) ∝ γ^k over k in 1..T-t. (T, T + 1)."""
    weights = np.zeros((episode_length, episode_length + 1))
    for t in range(episode_length):
        k = np.arange(1, episode_length - t + 1)
        weights[t, t + k] = gamma ** k / np.sum(gamma ** k)
    return weights


def goal_fraction(observations: np.ndarray, near: np.ndarray, gamma: float) -> float:
    """Mean over stored episodes e and times t of P(s_{t+Δ} is near s*). observations (N, T + 1, d)."""
    weights = future_weights(observations.shape[1] - 1, gamma)
    return float(np.mean(near.astype(np.float64) @ weights.T))


def window_successes(successes: np.ndarray, window: int, episode: int) -> int:
    """Episodes among the ``window`` up to ``episode`` (1-based, inclusive) that reached s*."""
    return int(successes[max(0, episode - window):episode].sum())


def describe(run_dir: Path) -> dict:
    config = Config.from_json(json.loads((run_dir / "config.json").read_text()))
    task = tasks.get_task(config.task)
    with open(run_dir / "episodes.csv") as f:
        successes = np.array([int(row["single_goal_success"]) for row in csv.DictReader(f)])
    arrays, _ = read_checkpoint(run_dir)  # the stored episodes only
    observations = arrays["['buffer'].observations"]
    capacity = buffer_capacity(config, task.episode_length)
    near = np.asarray(task.success(observations, task.single_goal))
    fraction = goal_fraction(observations, near, config.gamma)
    first = int(np.argmax(successes)) + 1 if successes.any() else None
    last = last_row(run_dir)
    values = similarity_grid(read_similarity(run_dir)[-1])
    goal_cell = tuple(tasks.cell_of(task.single_goal, values.shape))
    return {
        "run": str(run_dir), "episodes": len(successes), "first_success": first,
        "successes": int(successes.sum()), "capacity": capacity,
        "window_after_first": (window_successes(successes, capacity, min(first + capacity, len(successes)))
                               if first else 0),
        "window_at_end": window_successes(successes, capacity, len(successes)),
        "buffer_episodes_at_goal": int(near.any(axis=1).sum()),
        "goal_fraction": fraction, "goal_rows_per_batch": fraction * config.batch_size,
        "eval_success": last.get("eval/success"), "eval_end_cells": last.get("eval/final_goal_distance_cells"),
        "peak_cell": [int(i) for i in np.unravel_index(np.nanargmax(values), values.shape)],
        "below_peak_at_goal": float(np.nanmax(values) - values[goal_cell]),
        "successes_per_2000": [int(successes[i:i + 2000].sum()) for i in range(0, len(successes), 2000)],
    }


def main(run_dirs: list[str]) -> None:
    print("| run | first success (episode) | episodes at s* | in the buffer one buffer-length later | "
          "in the buffer at the end | P(future goal at s*) | rows per batch | last eval | greedy ends (cells) |"
          " map's peak | s* below the peak |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for run_dir in run_dirs:
        row = describe(Path(run_dir))
        print(f"| {row['run']} | {row['first_success'] or '-'} | {row['successes']} | {row['window_after_first']}"
              f" | {row['window_at_end']} ({row['buffer_episodes_at_goal']} stored) | {row['goal_fraction']:.2e}"
              f" | {row['goal_rows_per_batch']:.3f} | {row['eval_success']} | {row['eval_end_cells']}"
              f" | {tuple(row['peak_cell'])} | {row['below_peak_at_goal']:.1f} |")
        print(json.dumps(row), file=sys.stderr)


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    main(sys.argv[1:])
