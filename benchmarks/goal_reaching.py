"""Can the pipeline learn to reach goals from good data? (BENCHMARKS.md, section 7.)

python benchmarks/goal_reaching.py --hidden 64,64 --updates 30000

A fixed buffer of 2,000 spiral episodes with random starts and uniform random actions (covering the whole
maze) trains the critic and the actor at batch 256; at checkpoints the greedy policy is commanded from a cell
centre to another cell centre at a given maze distance, 40 pairs per distance, 100 steps each.
"""

import argparse
import sys
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).parents[1]))
import sgcrl_mini as sm  # noqa: E402
import tasks  # noqa: E402

DISTANCES = (2, 4, 8, 12, 16, 24)


def pairs_by_distance(walls):
    free = [tuple(cell) for cell in tasks.free_cells(walls)]
    pairs = {d: [] for d in DISTANCES}
    for a in free:
        distances = tasks.maze_distances(walls, a)
        for b in free:
            if distances[b] in pairs:
                pairs[distances[b]].append((a, b))
    return pairs


def success_by_distance(policy_params, task, pairs, rng):
    result = {}
    for distance, candidates in pairs.items():
        chosen = [candidates[i] for i in rng.choice(len(candidates), size=min(40, len(candidates)), replace=False)]
        starts, goals = (np.array([pair[k] for pair in chosen]) + 0.5 for k in (0, 1))
        envs = task.make_envs(len(chosen), 1)
        envs.reset()
        envs.states, envs.goals = starts.copy(), goals.copy()
        states, reached = starts.copy(), np.zeros(len(chosen), bool)
        for _ in range(task.episode_length):
            states, now = envs.step(np.asarray(sm.policy_greedy(policy_params, states, goals)))
            reached |= now
        result[distance] = round(float(reached.mean()), 2)
    return result


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--hidden", default="64,64")
    parser.add_argument("--updates", type=int, default=30_000)
    args = parser.parse_args()
    task = tasks.get_task("spiral")
    rng = np.random.default_rng(0)
    envs = task.make_envs(2_000, 0)
    episodes = sm.collect_episodes(envs, lambda s, g, t: rng.uniform(-1, 1, (2_000, 2)), multi_goal=True)
    buffer = sm.add_episodes(sm.init_buffer(2_000, task.episode_length, 2, 2), episodes.observations,
                             episodes.actions, episodes.commanded_goals)
    config = sm.make_config("paper", hidden=tuple(int(h) for h in args.hidden.split(",")))
    state = sm.init_train_state(jax.random.key(0), config, 2, 2)
    pairs = pairs_by_distance(task.walls)
    start, done = time.perf_counter(), 0
    for checkpoint in (1_000, 4_000, 15_000, 30_000, 60_000):
        if checkpoint > args.updates:
            break
        while done < checkpoint:
            state, metrics = sm.train_steps(state, buffer, jax.random.key(done), config, 50)
            done += 50
        print(f"hidden {config.hidden} updates {done} wall {time.perf_counter() - start:.0f} s "
              f"accuracy {float(metrics['categorical_accuracy']):.3f} success by maze distance "
              f"{success_by_distance(state.policy_params, task, pairs, rng)}", flush=True)


if __name__ == "__main__":
    main()
