"""What a trained spiral policy can do, read off a run's checkpoint (BENCHMARKS.md, Findings).

python benchmarks/probe.py RUN_DIR [RUN_DIR ...]

For each run: (1) how saturated the policy is: over every pair (state, goal) of free-cell centres, the
fraction whose pre-tanh mean exceeds 5 or 9 in magnitude on some action dimension, the median of tanh'(mean)
(the factor every actor gradient passes through) and the median std; (2) how far it can go: the greedy
policy, started at the task's fixed start and commanded with the centre of the cell k steps along the maze
from the start (k = 2, 4, ..., and s* itself), over 10 episodes: success, and the median cell it ends in
(as maze steps from the start); (3) where exploration stands: the frontier (the visited cell farthest along
the maze), and the critic's map of s*, f(c, tanh(mean π(c, s*)), s*) over every free-cell centre c — the cell
it ranks first among the visited cells and among all, with their depth along the maze and their straight-line
distance to s*: a run parked where the map peaks on a visited cell that is not the frontier is held there by
its critic, not by its policy; (4) what carries an episode to s*, the mean or the noise: 100 episodes from
the start commanded with s*, the pre-tanh action mean + c·std·ε for c = 0 (the greedy policy of evaluation),
0.2, 0.5 and 1 (the policy of training), success on each: a policy whose training episodes reach s* only at
c = 1 gets there by a noisy walk that its mean does not follow.
"""

import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).parents[1]))
import rundir  # noqa: E402
import sgcrl_mini as sm  # noqa: E402
import tasks  # noqa: E402

DEPTHS = (2, 4, 6, 8, 12, 16, 20)


def saturation(policy_params, task) -> str:
    free = tasks.free_cells(task.walls) + 0.5
    states, goals = np.repeat(free, len(free), 0), np.tile(free, (len(free), 1))
    mean, std = (np.asarray(x) for x in sm.policy_gaussian(policy_params, jnp.asarray(states, jnp.float32),
                                                            jnp.asarray(goals, jnp.float32)))
    peak = np.abs(mean).max(axis=1)
    slope = 1.0 - np.tanh(np.abs(mean)) ** 2
    return (f"|mean| > 5 on {np.mean(peak > 5):.2f} of pairs, > 9 on {np.mean(peak > 9):.2f}; "
            f"median tanh'(mean) {np.median(slope):.1e}; median std {np.median(std):.1e}")


def rollout(task, goal, act, episodes: int):
    """Episodes from the task's start commanded with ``goal``, actions ``act(states, goals)``: who reached it, and
    the final states."""
    envs = task.make_envs(episodes, 0)
    states, _ = envs.reset()
    envs.goals = np.tile(goal, (episodes, 1))
    reached = np.zeros(episodes, bool)
    for _ in range(task.episode_length):
        states, now = envs.step(np.asarray(act(states, envs.goals)))
        reached |= now
    return reached, states


def reach(policy_params, task, episodes: int = 10) -> str:
    from_start = tasks.maze_distances(task.walls, tuple(int(x) for x in task.start))
    by_depth = {int(from_start[tuple(c)]): tuple(c) for c in tasks.free_cells(task.walls)}
    targets = [(f"{d}", np.array(by_depth[d]) + 0.5) for d in DEPTHS if d in by_depth]
    targets.append(("s*", task.single_goal))
    out = []
    for name, goal in targets:
        reached, states = rollout(task, goal, lambda s, g: sm.policy_greedy(policy_params, s, g), episodes)
        end = np.median([from_start[tuple(c)] for c in tasks.cell_of(states, task.walls.shape)])
        out.append(f"{name}: {reached.mean():.1f} (ends at {end:.0f})")
    return "  ".join(out)


def noise_scales(policy_params, task, scales=(0.0, 0.2, 0.5, 1.0), episodes: int = 100) -> str:
    gaussian = jax.jit(sm.policy_gaussian)
    out = []
    for c in scales:
        rng = np.random.default_rng(0)

        def act(states, goals):
            mean, std = (np.asarray(x) for x in gaussian(policy_params, jnp.asarray(states, jnp.float32),
                                                         jnp.asarray(goals, jnp.float32)))
            return np.tanh(mean + c * std * rng.standard_normal(mean.shape))

        reached, _ = rollout(task, task.single_goal, act, episodes)
        out.append(f"c = {c:g}: {reached.mean():.2f}")
    return "  ".join(out)


def frontier(arrays, task) -> str:
    from_start = tasks.maze_distances(task.walls, tuple(int(x) for x in task.start))
    free = tasks.free_cells(task.walls)
    visited = np.asarray(arrays["visited"]).reshape(task.walls.shape)[free[:, 0], free[:, 1]]
    depth = from_start[free[:, 0], free[:, 1]]
    state = arrays["train_state"]
    centres = jnp.asarray(free + 0.5, jnp.float32)
    goals = jnp.tile(jnp.asarray(task.single_goal, jnp.float32), (len(free), 1))
    actions = sm.greedy_action(state.policy_params, centres, goals)
    value = np.asarray(sm.critic_value(state.critic_params, centres, actions, goals))

    def describe(i):
        straight = np.linalg.norm(free[i] + 0.5 - task.single_goal)
        return f"cell {tuple(int(x) for x in free[i])} (depth {depth[i]}, {straight:.1f} from s*, value {value[i]:.2f})"

    seen = np.flatnonzero(visited)
    edge = seen[np.argmax(depth[seen])]
    return (f"{len(seen)} cells visited, frontier {describe(edge)}; map peaks on the visited "
            f"{describe(seen[np.argmax(value[seen])])}, over all cells on {describe(int(np.argmax(value)))}")


def main():
    for name in sys.argv[1:]:
        run = Path(name)
        config = sm.Config.from_json(json.loads((run / "config.json").read_text()))
        task = tasks.get_task(config.task)
        template = {"train_state": sm.init_train_state(jax.random.key(0), config, task.obs_dim, task.action_dim),
                    "visited": jnp.zeros(task.num_cells, bool)}
        arrays, meta = rundir.load_checkpoint(run, template)
        policy = arrays["train_state"].policy_params
        print(f"{run} ({meta['counters']['updates']:,} updates, {meta['counters']['env_steps']:,} env steps)")
        print("  saturation:", saturation(policy, task))
        print("  reach from the start, by maze steps:", reach(policy, task))
        print("  exploration:", frontier(arrays, task))
        print("  success on s* with the noise scaled by c (mean + c·std·ε):", noise_scales(policy, task))


if __name__ == "__main__":
    main()
