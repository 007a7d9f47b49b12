"""Alg. 1 for a group of seeds at once, with everything a run needs around the algorithm: the loop, its
counters, logs, checkpoints, resume and progress reports.

``sgcrl_mini`` is the algorithm; this module runs it. A *group* of seeds of one config trains together: the
train states, optimiser states, buffers and JAX keys carry a leading seed axis, and collection, updates and
evaluation each run as one batched call over the group (``jax.vmap``). On a point maze a round's episodes are
rolled out inside one jit (``collect_round``), with exactly the dynamics and actions of
``sgcrl_mini.collect_episodes``. A single run is a group of one, through the same code (``train``).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import baselines
import rundir
import sgcrl_mini as sm
import tasks
from config import Config
from sgcrl_mini import (EPISODE_ARRAYS, EpisodeBuffer, Episodes, Params, TrainState, add_episodes, collect_episodes,
                        eval_metrics, finite_or_none, goal_similarity, greedy_action, init_buffer, policy_greedy,
                        policy_sample, restore_buffer, sample_action, stored_episodes)


def init_train_state(key: jax.Array, config: Config, obs_dim: int, action_dim: int) -> TrainState:
    """The learner's initial state: SGCRL's, or a baseline's (``--algo sac``, ``sac-her``)."""
    init = sm.init_train_state if config.algo == "sgcrl" else baselines.init_train_state
    return init(key, config, obs_dim, action_dim)


def learner_step(config: Config) -> Callable:
    """The update ``train_steps`` fuses: SGCRL's, or a baseline's."""
    return sm.sgcrl_step if config.algo == "sgcrl" else baselines.sac_step


# --------------------------------------------------------------------------------------------------------------
# Collecting a round of episodes for every seed of a group


def lagged_actions(policies: list[Params], keys: jax.Array, states: np.ndarray, goals: np.ndarray,
                   t: int) -> np.ndarray:
    """Sampled actions at step t, env i acting with ``policies[i % len(policies)]`` and the key
    ``fold_in(keys[t], i % len(policies))``. (N, action_dim)."""
    groups = [np.arange(lag, len(states), len(policies)) for lag in range(len(policies))]
    sampled = [np.asarray(policy_sample(params, states[group], goals[group], jax.random.fold_in(keys[t], lag)))
               for lag, (params, group) in enumerate(zip(policies, groups))]
    actions = np.empty((len(states), sampled[0].shape[1]))
    for group, group_actions in zip(groups, sampled):
        actions[group] = group_actions
    return actions


def lagged_sample(policies: tuple[Params, ...], goals: jax.Array, states: jax.Array, key: jax.Array) -> jax.Array:
    """:func:`lagged_actions` in JAX, for one step inside a scan: env i samples from ``policies[i % n]``. The
    policy sees the float32 states the buffer stores."""
    num_envs = states.shape[0]
    states = states.astype(jnp.float32)
    actions = None
    for lag, params in enumerate(policies):
        group = np.arange(lag, num_envs, len(policies))
        sampled, _ = sample_action(params, states[group], goals[group], jax.random.fold_in(key, lag))
        actions = jnp.zeros((num_envs, sampled.shape[1]), sampled.dtype) if actions is None else actions
        actions = actions.at[group].set(sampled)
    return actions


def scan_maze(act: Callable, walls: jax.Array, start: jax.Array, noise: jax.Array, inputs: Any) -> tuple:
    """T steps of ``a_t = act(states, inputs[t])`` then ``tasks.slide`` with ``clip(a_t + noise[t])`` under
    ``lax.scan``: the dynamics of ``PointMaze.step`` with its noise (T, N, 2) drawn beforehand. Returns the
    post-step states and the actions, both (T, N, 2)."""

    def step(states, x):
        step_input, step_noise = x
        actions = act(states, step_input)
        next_states = tasks.slide(walls, states, jnp.clip(actions + step_noise, -1.0, 1.0))
        return next_states, (next_states, actions)

    _, (states, actions) = jax.lax.scan(step, start, (inputs, noise))
    return states, actions


# One call each for a whole group's round of maze episodes; every argument but ``walls`` has a leading seed axis.
@jax.jit
def rollout_sampled(policies: tuple[Params, ...], walls, start, goals, keys, noise):
    """Training episodes: env i samples from ``policies[i % n]`` with the step-t key ``fold_in(keys[t], i % n)``."""
    return jax.vmap(lambda p, s, g, k, n: scan_maze(partial(lagged_sample, p, g), walls, s, n, k))(
        policies, start, goals, keys, noise)


@jax.jit
def rollout_greedy(params: Params, walls, start, goals, noise):
    """Evaluation episodes: the deterministic action tanh(mean) on the commanded goal."""
    return jax.vmap(lambda p, s, g, n: scan_maze(lambda x, _: greedy_action(p, x.astype(jnp.float32), g), walls, s, n,
                                                 jnp.zeros(n.shape[0])))(params, start, goals, noise)


@jax.jit
def rollout_given(actions, walls, start, noise):
    """Warm-up episodes: actions drawn beforehand (uniform random), (T, N, action_dim) per seed."""
    return jax.vmap(lambda a, s, n: scan_maze(lambda _, x: x, walls, s, n, a))(actions, start, noise)


def maze_episodes(envs: tasks.PointMaze, start: np.ndarray, goals: np.ndarray, states, actions) -> Episodes:
    """The :class:`Episodes` of one seed's round from its scanned states and actions, (T, N, 2) each, with the
    success rules of :func:`collect_episodes`; leaves ``envs`` in the final states."""
    states, actions = np.asarray(states, np.float64), np.asarray(actions, np.float64)
    envs.states = states[-1].copy()
    observations = np.concatenate([start[:, None], states.transpose(1, 0, 2)], axis=1)
    distance = np.linalg.norm(goals[:, None] - observations, axis=-1)  # (N, T + 1)
    single_goal_distance = np.linalg.norm(envs.single_goals[:, None] - observations, axis=-1)
    radius = envs.task.success_radius
    return Episodes(observations, actions.transpose(1, 0, 2), goals, envs.single_goals.copy(),
                    (distance[:, 1:] < radius).any(1), (single_goal_distance[:, 1:] < radius).any(1), distance.min(1))


def seed_slice(tree: Any, g: int) -> Any:
    """Seed g's part of a grouped pytree (every leaf has a leading seed axis)."""
    return jax.tree.map(lambda x: x[g], tree)


def stack_seeds(trees: list[Any]) -> Any:
    """The grouped pytree of per-seed pytrees: a leading seed axis on every leaf."""
    return jax.tree.map(lambda *leaves: jnp.stack(leaves), *trees)


def shard_seeds(tree: Any) -> Any:
    """Spread the seed axis over the local devices (several GPUs, say) when there are several and they divide
    the group; on one device, the tree as it is. Every jitted call of the loop then runs sharded."""
    devices = jax.local_devices()
    num_seeds = jax.tree.leaves(tree)[0].shape[0]
    if len(devices) == 1 or num_seeds % len(devices):
        return tree
    mesh = jax.sharding.Mesh(np.array(devices), ("seed",))
    return jax.device_put(tree, jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("seed")))


def collect_round(envs: list[tasks.Envs], mode: str, multi_goal: bool, policies: tuple[Params, ...] = (),
                  keys: jax.Array | None = None, action_rngs: list[np.random.Generator] | None = None,
                  refresh: Callable[[], tuple[Params, ...]] | None = None, refresh_every: int = 0
                  ) -> list[Episodes]:
    """One round of episodes for every seed of a group: one episode in each of a seed's envs, commanded with
    s* unless ``multi_goal`` (Alg. 1, line 3). ``envs[g]`` are seed g's environments.

    ``mode``: 'warmup' (uniform random actions from ``action_rngs[g]``), 'sample' (env i of seed g samples
    from ``policies[i % n][g]`` with the step-t key ``fold_in(split(keys[g], T)[t], i % n)``) or 'greedy'
    (``policies[0]``'s tanh(mean), for evaluation). With ``refresh``, before every step t that is a positive
    multiple of ``refresh_every`` the policies are replaced by ``refresh()`` (the learner's updates in
    between), so that an episode is driven by successive policies, as the release's actors are. A point maze
    runs each stretch of the round of the whole group in one jitted call; a simulator (the Sawyer tasks) steps
    from Python, seed after seed. Both give the same episodes, as a test checks."""
    task = envs[0].task
    T, A = task.episode_length, task.action_dim
    stretch = refresh_every if refresh is not None and refresh_every else T
    if mode == "sample":
        step_keys = jax.vmap(lambda k: jax.random.split(k, T))(keys)  # (G, T)
    if not isinstance(envs[0], tasks.PointMaze):
        current = {"policies": policies}

        def act(g: int) -> Callable:
            if mode == "warmup":
                return lambda s, goal, t: action_rngs[g].uniform(-1.0, 1.0, size=(len(s), A))
            if mode == "greedy":
                own = seed_slice(policies[0], g)
                return lambda s, goal, t: np.asarray(policy_greedy(own, s, goal))

            def sampled(s, goal, t):
                if t and t % stretch == 0 and g == 0:
                    current["policies"] = refresh()
                own = [seed_slice(p, g) for p in current["policies"]]
                return lagged_actions(own, step_keys[g], s, goal, t)
            return sampled
        if stretch < T and len(envs) > 1:
            raise ValueError("refresh_every on a simulator task runs groups of one seed")
        return [collect_episodes(seed_envs, act(g), multi_goal) for g, seed_envs in enumerate(envs)]

    resets = [seed_envs.reset(multi_goal=multi_goal) for seed_envs in envs]
    start, goals = np.stack([s for s, _ in resets]), np.stack([g for _, g in resets])
    if mode == "warmup":  # the same numbers, in the same order, as T draws of one step's actions
        actions = np.stack([rng.uniform(-1.0, 1.0, size=(T, e.num_envs, A)) for rng, e in zip(action_rngs, envs)])
    noise = np.stack([seed_envs.draw_noise(T) for seed_envs in envs])
    walls, goals32 = jnp.asarray(envs[0].walls), goals.astype(np.float32)
    states, actions_taken, now = [], [], start
    for t0 in range(0, T, stretch):
        t1 = min(t0 + stretch, T)
        if t0 and mode == "sample":
            policies = refresh()
        with jax.enable_x64(True):  # the maze steps in float64, as in PointMaze.step; the policy in float32
            if mode == "warmup":
                part, _ = rollout_given(actions[:, t0:t1], walls, now, noise[:, t0:t1])
                part_actions = actions[:, t0:t1]
            elif mode == "greedy":
                part, part_actions = rollout_greedy(policies[0], walls, now, goals32, noise[:, t0:t1])
            else:
                part, part_actions = rollout_sampled(tuple(policies), walls, now, goals32, step_keys[:, t0:t1],
                                                     noise[:, t0:t1])
        part = np.asarray(part, np.float64)  # (G, t1 - t0, N, 2)
        states.append(part)
        actions_taken.append(np.asarray(part_actions))
        now = part[:, -1]
    states, actions_taken = np.concatenate(states, axis=1), np.concatenate(actions_taken, axis=1)
    return [maze_episodes(seed_envs, s, g, states[i], actions_taken[i])
            for i, (seed_envs, (s, g)) in enumerate(zip(envs, resets))]



# --------------------------------------------------------------------------------------------------------------
# Goal similarity, batched updates


def similarity_summary(cells: np.ndarray, value: np.ndarray, cosine: np.ndarray, visited: np.ndarray) -> dict:
    """The goal-similarity map of one evaluation in a few numbers (metrics.jsonl): the mean of f(c, π(c, s*), s*)
    over the free cells training has visited and over those it has not, the largest value over unvisited cells
    (a critic extrapolating without bound marks a stalled seed), the cell (row, col) where f peaks, and the
    cosine's means. ``cells`` (N, 2) the free cells; ``value``, ``cosine`` (N,); ``visited`` (N,) bool."""
    def mean(x):
        return float(x.mean()) if len(x) and np.isfinite(x).all() else None

    unvisited = ~visited
    return {
        "similarity/visited_mean": mean(value[visited]),
        "similarity/unvisited_mean": mean(value[unvisited]),
        "similarity/unvisited_max": float(value[unvisited].max()) if unvisited.any() else None,
        "similarity/peak_cell": [int(i) for i in cells[np.argmax(value)]],
        "similarity/cosine_visited_mean": mean(cosine[visited]),
        "similarity/cosine_unvisited_mean": mean(cosine[unvisited]),
    }


def maze_grid(shape: tuple[int, int], cells: np.ndarray, values: np.ndarray) -> list[list[float | None]]:
    """``values`` of the free ``cells`` as a (rows, cols) nested list, null at walls (and where not finite),
    four significant digits: the layout of a row of similarity.jsonl."""
    grid = [[None] * shape[1] for _ in range(shape[0])]
    for (row, col), value in zip(cells, values):
        grid[row][col] = float(f"{value:.4g}") if np.isfinite(value) else None
    return grid


@partial(jax.jit, static_argnames="energy")
def goal_similarity_group(critic_params: Params, policy_params: Params, states, goal, energy: str):
    """:func:`sgcrl_mini.goal_similarity` for every seed of a group (params with a seed axis). Two (G, N)."""
    return jax.vmap(lambda c, p: goal_similarity(c, p, states, goal, energy))(critic_params, policy_params)


@partial(jax.jit, static_argnames=("config", "num_updates"))
def train_steps_group(state: TrainState, buffer: EpisodeBuffer, keys: jax.Array, config: Config,
                      num_updates: int) -> tuple[TrainState, dict]:
    """:func:`train_steps` for every seed of a group in one call (state, buffer and keys with a seed axis)."""
    step = learner_step(config)
    return jax.vmap(lambda s, b, k: sm.train_steps(s, b, k, config, num_updates, step))(state, buffer, keys)


add_episodes_group = jax.jit(jax.vmap(add_episodes), donate_argnums=0)
split_keys = jax.jit(jax.vmap(lambda key: tuple(jax.random.split(key))))  # (G,) keys -> two (G,) keys


# --------------------------------------------------------------------------------------------------------------
# The loop


def buffer_capacity(config: Config, episode_length: int) -> int:
    """Episodes the replay buffer holds: ``buffer_steps`` of stored states (T + 1 per episode), and never fewer
    than one round of episodes."""
    return max(config.buffer_steps // (episode_length + 1), config.num_envs)


class NonFiniteLoss(RuntimeError):
    """A loss became NaN or infinite; the last good checkpoint is kept."""


@dataclass
class Counters:
    """Where a run stands: everything besides arrays and RNG states that resuming needs (checkpointed as JSON)."""

    env_steps: int = 0
    episodes: int = 0
    updates: int = 0
    update_debt: float = 0.0
    first_success_episode: int | None = None
    best_eval_success: float = 0.0
    last_eval: dict = field(default_factory=dict)
    last_metrics: dict = field(default_factory=dict)
    next_eval: int = 0
    next_checkpoint: int = 0
    window_episodes: int = 0  # training episodes since the last metrics row
    window_successes: int = 0
    metrics_rows: int = 0  # lines of metrics.jsonl and of trajectories.jsonl
    episode_rows: int = 0  # data lines of episodes.csv
    wall_s: float = 0.0  # wall time of the run before the current process
    timings: dict = field(default_factory=lambda: {"collect": 0.0, "update": 0.0, "evaluate": 0.0, "log": 0.0})


class Progress(NamedTuple):
    """What the loop reports of each seed after every round of episodes (the CLI draws it)."""

    seed: int
    env_steps: int
    total_env_steps: int
    episodes: int
    updates: int
    first_success_episode: int | None
    eval_success: float | None
    cells_visited: int
    closest_goal_distance_cells: float | None
    eval_min_distance: float | None  # the last evaluation's mean closest approach ‖s − s*‖
    metrics: dict
    wall_s: float
    env_steps_per_s: float
    updates_per_s: float
    visited: np.ndarray  # (num_cells,) bool: the cells the training episodes have visited
    eval_path: np.ndarray | None  # (T + 1, obs_dim): the first episode of the last evaluation, if any


def differences(config: Config, other: Config, but: str) -> list[str]:
    """The fields, other than ``but``, in which two configs differ."""
    return [f.name for f in dataclasses.fields(Config)
            if f.name != but and getattr(config, f.name) != getattr(other, f.name)]


def same_run(config: Config, saved: Config) -> None:
    """A run may be resumed with a larger step budget, but nothing else may differ."""
    differ = differences(config, saved, but="env_steps")
    if differ:
        raise ValueError(f"the checkpoint was written with another config ({', '.join(differ)} differ)")


class SeedRun:
    """One seed of a group on the host: its config, environments, NumPy generators, counters, cells visited
    and logs. Its arrays (train state, buffer, key) live in the group's batched pytree."""

    def __init__(self, config: Config, run_dir: Path, resume: bool):
        self.config, self.run_dir = config, Path(run_dir)
        self.task = task = tasks.get_task(config.task)
        seeds = np.random.SeedSequence(config.seed).spawn(3)
        self.envs = task.make_envs(config.num_envs, seeds[0])
        self.eval_envs = task.make_envs(config.eval_episodes, seeds[1])
        self.action_rng = np.random.default_rng(seeds[2])
        self.rngs = {"envs": self.envs.rng, "eval_envs": self.eval_envs.rng, "actions": self.action_rng}
        self.distance_to_goal = task.goal_distance_cells()
        key, key_init = jax.random.split(jax.random.key(config.seed))
        capacity = buffer_capacity(config, task.episode_length)
        initial_state = init_train_state(key_init, config, task.obs_dim, task.action_dim)
        empty_buffer = init_buffer(capacity, task.episode_length, task.obs_dim, task.action_dim)
        self.arrays = {
            "train_state": initial_state,
            # The policies of the last actor_lag + 1 rounds, newest first: env i collects with lagged_policies[i % n].
            "lagged_policies": [initial_state.policy_params] * (config.actor_lag + 1),
            "buffer": empty_buffer,
            "key": jax.random.key_data(key),
            "visited": jnp.zeros(task.num_cells, bool),
        }
        self.counters = Counters(next_eval=config.eval_every, next_checkpoint=config.checkpoint_every)
        if resume:
            saved, meta = rundir.read_checkpoint(self.run_dir)
            if "['buffer'].single_goals" not in saved:  # written before each episode's s* was stored
                if config.explore == "multi" and config.actor_goals == "single":
                    raise ValueError("the checkpoint predates the episodes' stored s*, which --actor-goals single "
                                     "trains on under --explore multi; start the run afresh")
                saved["['buffer'].single_goals"] = saved["['buffer'].commanded_goals"]  # equal, or never read
            # A checkpoint holds the stored episodes only; an older one, without their count, the whole buffer.
            stored = init_buffer(meta.get("stored_episodes", capacity), task.episode_length, task.obs_dim,
                                 task.action_dim)
            self.arrays = rundir.arrays_to_pytree(saved, {**self.arrays, "buffer": stored})
            self.arrays["buffer"] = restore_buffer(self.arrays["buffer"], empty_buffer)
            same_run(config, Config.from_json(meta["config"]))
            self.counters = Counters(**meta["counters"])
            for name, rng in self.rngs.items():
                rng.bit_generator.state = meta["rng_states"][name]
        # The goal-similarity map is drawn over a maze's free cells, from the contrastive critic.
        maps = isinstance(task, tasks.MazeTask) and config.algo == "sgcrl"
        self.map_cells = tasks.free_cells(task.walls) if maps else None  # (N, 2) row, col
        self.resumed = resume
        self.logs = None  # open_logs(), once every seed of the group is accepted
        self.visited = np.array(self.arrays.pop("visited"))
        self.eval_path = None
        self.last_similarity = {}

    def open_logs(self) -> None:
        """Start the logs and write config.json, or on resume cut the logs back to the rows the checkpoint counts
        and write config.json with the budget the run now trains to."""
        rows = (self.counters.metrics_rows, self.counters.episode_rows) if self.resumed else None
        self.logs = rundir.RunLogs(self.run_dir, self.config.to_json(), rows, similarity=self.map_cells is not None)

    def record_round(self, batch: Episodes) -> None:
        """Count a round's episodes (the first to reach s* is the first success), mark the cells they visited
        and write one row of episodes.csv for each."""
        counters, episode_length = self.counters, self.task.episode_length
        cells = self.envs.cells(batch.observations)
        self.visited[np.unique(cells)] = True
        closest = self.distance_to_goal[cells].min(axis=1)
        for i in range(len(batch.success)):
            counters.episodes += 1
            success, reached_single_goal = bool(batch.success[i]), bool(batch.single_goal_success[i])
            if reached_single_goal and counters.first_success_episode is None:
                counters.first_success_episode = counters.episodes
            counters.window_episodes += 1
            counters.window_successes += success
            self.logs.episodes.writerow([counters.episodes, counters.env_steps + (i + 1) * episode_length,
                                         int(success), int(reached_single_goal),
                                         round(float(batch.min_distance[i]), 4), finite_or_none(closest[i])])
        counters.episode_rows += len(batch.success)
        counters.env_steps += len(batch.success) * episode_length

    def record_updates(self, num_updates: int, metrics: dict) -> None:
        self.counters.updates += num_updates
        self.counters.last_metrics = {k: float(v) for k, v in metrics.items()}
        for name in ("critic_loss", "actor_loss"):
            value = self.counters.last_metrics[name]
            if not math.isfinite(value):
                raise NonFiniteLoss(f"{name} became {value} by update {self.counters.updates} (env step "
                                    f"{self.counters.env_steps}, seed {self.config.seed}); the last good "
                                    f"checkpoint is kept in {self.run_dir}")

    def record_evaluation(self, episodes: Episodes, wall_s: float, similarity: tuple | None = None) -> None:
        """Log one evaluation: its metrics row and first trajectory, and on a maze the goal-similarity map
        ``similarity = (value, cosine)`` over ``map_cells`` (similarity.jsonl) with its summary."""
        counters = self.counters
        counters.last_eval = eval_metrics(self.task, self.eval_envs, episodes)
        counters.best_eval_success = max(counters.best_eval_success, counters.last_eval["eval/success"])
        self.eval_path = episodes.observations[0]
        similarity_row = None
        if similarity is not None:
            value, cosine = (np.asarray(x, np.float64) for x in similarity)
            cells, shape = self.map_cells, self.task.walls.shape
            visited = self.visited[cells[:, 0] * shape[1] + cells[:, 1]]
            self.last_similarity = similarity_summary(cells, value, cosine, visited)
            similarity_row = {"env_steps": counters.env_steps, "value": maze_grid(shape, cells, value),
                              "cosine": maze_grid(shape, cells, cosine) if np.isfinite(cosine).all() else None,
                              "visited": cells[visited].tolist()}
        self.logs.write_evaluation(self.metrics_row(wall_s), self.eval_path, similarity_row)
        counters.metrics_rows += 1
        counters.window_episodes = counters.window_successes = 0

    def exploration(self) -> dict:
        return {"train/cells_visited": int(self.visited.sum()),
                "train/closest_goal_distance_cells": finite_or_none(self.distance_to_goal[self.visited].min())}

    def metrics_row(self, wall_s: float) -> dict:
        """One line of metrics.jsonl: the evaluation, exploration so far, and the learner's last metrics."""
        counters = self.counters
        return {
            "env_steps": counters.env_steps, "episodes": counters.episodes, "updates": counters.updates,
            "wall_s": round(wall_s, 3),
            **counters.last_eval,
            "train/success_rate": counters.window_successes / max(counters.window_episodes, 1),
            **self.exploration(),
            "train/first_success_episode": counters.first_success_episode,
            **{f"train/{k}": v for k, v in counters.last_metrics.items()},
            **self.last_similarity,
        }

    def checkpoint(self, arrays: dict, timings: dict, wall_s: float) -> tuple[dict, dict]:
        """The seed's checkpoint as ``rundir.save_checkpoints`` writes it: its arrays and its metadata."""
        self.logs.sync()
        self.counters.wall_s, self.counters.timings = wall_s, dict(timings)
        buffer = stored_episodes(arrays["buffer"])
        meta = {"config": self.config.to_json(), "counters": dataclasses.asdict(self.counters),
                "rng_states": {name: rng.bit_generator.state for name, rng in self.rngs.items()},
                "stored_episodes": int(buffer.size)}
        return {**arrays, "buffer": buffer, "visited": self.visited}, meta

    def progress(self, wall_s: float) -> Progress:
        counters, exploration = self.counters, self.exploration()
        return Progress(
            seed=self.config.seed, env_steps=counters.env_steps, total_env_steps=self.config.env_steps,
            episodes=counters.episodes, updates=counters.updates,
            first_success_episode=counters.first_success_episode,
            eval_success=counters.last_eval.get("eval/success"),
            cells_visited=exploration["train/cells_visited"],
            closest_goal_distance_cells=exploration["train/closest_goal_distance_cells"],
            eval_min_distance=counters.last_eval.get("eval/min_distance"),
            metrics=counters.last_metrics, wall_s=wall_s, env_steps_per_s=counters.env_steps / max(wall_s, 1e-9),
            updates_per_s=counters.updates / max(wall_s, 1e-9), visited=self.visited.copy(),
            eval_path=self.eval_path)

    def summary(self, wall_s: float) -> dict:
        counters = self.counters
        return {
            "task": self.config.task,
            "seed": self.config.seed,
            "finished": counters.env_steps >= self.config.env_steps,
            "env_steps": counters.env_steps,
            "episodes": counters.episodes,
            "updates": counters.updates,
            "wall_s": round(wall_s, 3),
            "first_success_episode": counters.first_success_episode,
            "final_eval_success": counters.last_eval.get("eval/success"),
            "best_eval_success": counters.best_eval_success,
            "cells_visited": int(self.visited.sum()),
            "closest_goal_distance_cells": finite_or_none(self.distance_to_goal[self.visited].min()),
            "final_metrics": counters.last_metrics,
            "time_fractions": {k: round(v / max(wall_s, 1e-9), 4) for k, v in counters.timings.items()},
            "peak_rss_mb": rundir.peak_rss_mb(),
        }


def group_config(configs: list[Config]) -> Config:
    """The config a group shares: its configs may differ in their seed only, and seeds may not repeat."""
    if not configs:
        raise ValueError("a group needs at least one seed")
    seeds = [c.seed for c in configs]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"a group's seeds must differ; got {seeds}")
    for config in configs[1:]:
        differ = differences(config, configs[0], but="seed")
        if differ:
            raise ValueError(f"the seeds of a group share one config, but {', '.join(differ)} differ")
    return configs[0]


def train(config: Config, run_dir: Path | str, on_progress: Callable[[list[Progress]], None] | None = None,
          resume: bool = False, should_stop: Callable[[], bool] = lambda: False) -> dict:
    """Alg. 1 for one seed: a group of one (:func:`train_group`). Returns the run's summary dict."""
    return train_group([config], [run_dir], on_progress, resume, should_stop)[0]


def train_group(configs: list[Config], run_dirs: list[Path | str],
                on_progress: Callable[[list[Progress]], None] | None = None, resume: bool = False,
                should_stop: Callable[[], bool] = lambda: False) -> list[dict]:
    """Alg. 1 (``alg:ours``) for a group of seeds of one config at once. Writes one ordinary run directory per
    seed and returns their summary dicts.

    Each round: every one of the ``num_envs`` envs of every seed runs one episode, commanded with s* (uniform
    random actions during warm-up); the episodes go into each seed's buffer; the learner catches up to
    ``updates_per_env_step`` updates per env step collected so far, in fused calls of ``updates_per_call``.
    The seeds advance in lockstep, so one schedule serves them all. With ``resume`` every seed continues from
    the checkpoint in its run directory exactly where it stood (all must stand at the same env step). When
    ``should_stop()`` turns true the loop checkpoints at the end of the round and returns with
    ``summary["finished"] = False``. The run directories stay locked meanwhile (:func:`rundir.claimed`)."""
    config = group_config(configs)
    with rundir.claimed(run_dirs):  # no other process trains these seeds meanwhile
        if resume:
            rundir.complete_checkpoints(run_dirs)
        runs = [SeedRun(c, d, resume) for c, d in zip(configs, run_dirs)]  # each checkpoint read and checked
        if any(run.counters.env_steps != runs[0].counters.env_steps for run in runs):
            raise ValueError("the checkpoints of a group stand at different env steps; resume its seeds one by one")
        try:
            for run in runs:  # every seed accepted: only now is anything written
                run.open_logs()
            return run_group(config, runs, on_progress, should_stop)
        finally:
            for run in runs:
                if run.logs is not None:
                    run.logs.close()


class Learner:
    """The group's learner (Alg. 1, line 4): train states, buffers, JAX keys and the lagged policies, each with a
    leading seed axis. ``catch_up(env_steps)`` does the updates that many newly collected env steps pay for."""

    def __init__(self, config: Config, runs: list[SeedRun], arrays: dict):
        self.config, self.runs = config, runs
        self.state, self.buffer = arrays["train_state"], arrays["buffer"]
        self.lagged_policies = arrays["lagged_policies"]  # newest first: env i collects with [i % n]
        self.keys = jax.vmap(jax.random.wrap_key_data)(arrays["key"])
        self.debt = runs[0].counters.update_debt
        self.seconds = 0.0

    def next_keys(self) -> jax.Array:
        self.keys, keys = split_keys(self.keys)
        return keys

    def add(self, rounds: list[Episodes]) -> None:
        self.buffer = add_episodes_group(self.buffer, *(
            jnp.asarray(np.stack([getattr(r, name) for r in rounds]), jnp.float32)
            for name in EPISODE_ARRAYS))

    def catch_up(self, env_steps: int) -> tuple[Params, ...]:
        """``updates_per_env_step`` updates per env step, in fused calls of ``updates_per_call`` (the remainder
        carries over); then the newest policy joins the lagged ones. Returns the policies to collect with."""
        tick, config = time.perf_counter(), self.config
        self.debt += env_steps * config.updates_per_env_step
        while self.debt >= config.updates_per_call:
            self.state, metrics = train_steps_group(self.state, self.buffer, self.next_keys(), config,
                                                    config.updates_per_call)
            metrics = jax.device_get(metrics)
            for g, run in enumerate(self.runs):
                run.record_updates(config.updates_per_call, {k: v[g] for k, v in metrics.items()})
            self.debt -= config.updates_per_call
        for run in self.runs:
            run.counters.update_debt = self.debt
        self.lagged_policies = [self.state.policy_params] + self.lagged_policies[:-1]
        self.seconds += time.perf_counter() - tick
        return tuple(self.lagged_policies)

    def arrays(self, g: int) -> dict:
        """Seed g's arrays, as its checkpoint holds them."""
        return seed_slice({"train_state": self.state, "lagged_policies": self.lagged_policies,
                           "buffer": self.buffer, "key": jax.random.key_data(self.keys)}, g)


def run_group(config: Config, runs: list[SeedRun], on_progress, should_stop) -> list[dict]:
    lead = runs[0].counters  # the schedule (env steps, updates, next evaluation, ...) is every seed's
    learner = Learner(config, runs, shard_seeds(stack_seeds([run.arrays for run in runs])))
    for run in runs:
        del run.arrays
    envs, eval_envs = [run.envs for run in runs], [run.eval_envs for run in runs]
    multi_goal = config.explore == "multi"
    stretch = config.refresh_every or runs[0].task.episode_length  # env steps per env between updates
    timings = dict(lead.timings)
    start = time.perf_counter() - lead.wall_s
    map_states, single_goal = None, None  # the goal-similarity map: the free cells' centres, commanded with s*
    if runs[0].map_cells is not None:
        map_states = jnp.asarray(runs[0].map_cells + 0.5, jnp.float32)
        single_goal = jnp.asarray(runs[0].task.single_goal, jnp.float32)

    def clocked(phase: str, tick: float) -> None:
        timings[phase] += time.perf_counter() - tick

    while lead.env_steps < config.env_steps:
        # Collect: one episode per env, commanded with s* (Alg. 1, line 3); with refresh_every, the learner
        # catches up between stretches of the episodes (they enter the buffer when whole).
        tick, learned = time.perf_counter(), learner.seconds  # the learner's time is the update's, not collection's
        warmup_round = lead.env_steps < config.warmup_steps
        if warmup_round:
            rounds = collect_round(envs, "warmup", multi_goal, action_rngs=[run.action_rng for run in runs])
        else:
            rounds = collect_round(envs, "sample", multi_goal, tuple(learner.lagged_policies), learner.next_keys(),
                                   refresh=lambda: learner.catch_up(stretch * config.num_envs),
                                   refresh_every=config.refresh_every)
        learner.add(rounds)
        timings["collect"] += time.perf_counter() - tick - (learner.seconds - learned)
        tick = time.perf_counter()
        for run, batch in zip(runs, rounds):
            run.record_round(batch)
        clocked("log", tick)

        # Update (Alg. 1, line 4): what the round's steps not yet paid for pay for (all of a warm-up round's).
        if lead.env_steps >= config.warmup_steps:
            T = runs[0].task.episode_length
            unpaid = T if warmup_round else T - (T - 1) // stretch * stretch
            learner.catch_up(unpaid * config.num_envs)
        timings["update"] += learner.seconds - learned

        finished = lead.env_steps >= config.env_steps
        if lead.env_steps >= lead.next_eval or finished:
            tick = time.perf_counter()
            evaluations = collect_round(eval_envs, "greedy", False, (learner.state.policy_params,))
            maps = [None] * len(runs)
            if map_states is not None:
                value, cosine = jax.device_get(goal_similarity_group(
                    learner.state.critic_params, learner.state.policy_params, map_states, single_goal, config.energy))
                maps = list(zip(value, cosine))
            clocked("evaluate", tick)
            tick = time.perf_counter()
            for run, episodes, similarity in zip(runs, evaluations, maps):
                run.counters.next_eval += config.eval_every
                run.record_evaluation(episodes, time.perf_counter() - start, similarity)
            clocked("log", tick)

        stopping = should_stop()
        due = lead.env_steps >= lead.next_checkpoint
        if due or finished or stopping:
            tick = time.perf_counter()
            if due:
                for run in runs:
                    run.counters.next_checkpoint += config.checkpoint_every
            trees, metas = zip(*(run.checkpoint(learner.arrays(g), timings, time.perf_counter() - start)
                                 for g, run in enumerate(runs)))
            rundir.save_checkpoints([run.run_dir for run in runs], trees, metas)
            clocked("log", tick)

        if on_progress is not None:
            on_progress([run.progress(time.perf_counter() - start) for run in runs])
        if stopping:
            break

    wall_s = time.perf_counter() - start
    for run in runs:
        run.counters.timings = timings
    summaries = [run.summary(wall_s) for run in runs]
    for run, summary in zip(runs, summaries):
        rundir.write_json_atomic(run.run_dir / "summary.json", summary)
    return summaries


def load_train_state(run_dir: Path) -> tuple[Config, TrainState]:
    """The config and learner state (critic, policy, ...) of a finished or checkpointed run."""
    config = Config.from_json(rundir.read_json(Path(run_dir) / "config.json"))
    task = tasks.get_task(config.task)
    template = init_train_state(jax.random.key(0), config, task.obs_dim, task.action_dim)
    state, _ = rundir.load_checkpoint(Path(run_dir), {"train_state": template})
    return config, state["train_state"]


def load_policy(run_dir: Path) -> tuple[Config, Params]:
    """The config and policy parameters of a finished or checkpointed run."""
    config, state = load_train_state(run_dir)
    return config, state.policy_params
