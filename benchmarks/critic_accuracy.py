"""Inner-product against monolithic critic on the same data: how well each tells an episode's future apart.

    python benchmarks/critic_accuracy.py [--seeds 0-9] [--updates 20000] [--episodes 2000] [--json OUT]

The paper explains fig. `monolithic` by representations: φ(s, a)·ψ(g) would generalise where one network
Q(s, a, g) does not. In a training run the two critics see different data (each its own agent's episodes), so
their logged accuracies mix the critic with the exploration it caused. Here both learn from the same fixed
episodes, with the same batches in the same order, by the critic loss alone (the default preset:
64-64 networks, d = 64, B = 32, Adam 3e-4), and are scored on held-out episodes of the same kind: the
categorical accuracy of the B×B matrix (does row i rank its own future s_{t+Δ} first among the batch's B
futures; chance 1/B) and the critic loss, on 100 fixed batches of held-out episodes and 100 of training ones.

Two datasets of uniform-random actions on the spiral, 100 steps an episode:
``maze``: each episode starts in a uniformly drawn free cell (the whole maze, as range-of-difficulties
exploration sees it); ``warmup``: every episode starts at the fixed start (what SGCRL's random warm-up
collects, its 14-22 cells). Prints a line per dataset, critic and checkpoint: the mean ± s.e. over seeds.
"""

import argparse
import json
import sys
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

sys.path.insert(0, str(Path(__file__).parents[1]))
import sgcrl_mini as sm  # noqa: E402
import tasks  # noqa: E402
from launch import parse_seeds  # noqa: E402

EVAL_BATCHES = 100


def random_episodes(task: tasks.Task, count: int, seed: int, maze_wide: bool) -> sm.EpisodeBuffer:
    """``count`` episodes of uniform-random actions, from random free cells or from the fixed start."""
    envs = task.make_envs(count, seed=seed)
    rng = np.random.default_rng(seed)
    episodes = sm.collect_episodes(envs, lambda s, g, t: rng.uniform(-1, 1, (count, 2)), multi_goal=maze_wide)
    buffer = sm.init_buffer(count, task.episode_length, 2, 2)
    return sm.add_episodes(buffer, episodes.observations, episodes.actions, episodes.commanded_goals)


@partial(jax.jit, static_argnames=("config", "num_updates"))
def fit(params, opt_state, buffer, key, config, num_updates):
    """``num_updates`` Adam steps of the critic loss alone, each on a fresh batch of ``buffer``."""
    optimizer = sm.make_optimizer(config)

    def step(carry, key):
        params, opt_state = carry
        batch = sm.sample_batch(buffer, key, config.batch_size, config.gamma)
        grads, _ = jax.grad(sm.critic_loss, has_aux=True)(params, batch, config)
        updates, opt_state = optimizer.update(grads, opt_state)
        return (optax.apply_updates(params, updates), opt_state), None

    (params, opt_state), _ = jax.lax.scan(step, (params, opt_state), jax.random.split(key, num_updates))
    return params, opt_state


@partial(jax.jit, static_argnames=("config",))
def score(params, buffer, key, config):
    """Mean categorical accuracy and critic loss over EVAL_BATCHES batches of ``buffer`` (fixed by ``key``)."""
    def one(key):
        _, metrics = sm.critic_loss(params, sm.sample_batch(buffer, key, config.batch_size, config.gamma), config)
        return metrics["categorical_accuracy"], metrics["critic_loss"]

    accuracy, loss = jax.vmap(one)(jax.random.split(key, EVAL_BATCHES))
    return jnp.mean(accuracy), jnp.mean(loss)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0-9")
    parser.add_argument("--updates", type=int, default=20_000)
    parser.add_argument("--every", type=int, default=5_000)
    parser.add_argument("--episodes", type=int, default=2_000, help="training episodes; a quarter as many held out")
    parser.add_argument("--json", type=Path, help="also write the per-seed numbers here")
    args = parser.parse_args()
    task = tasks.get_task("spiral")
    checkpoints = list(range(args.every, args.updates + 1, args.every))
    seeds, results = parse_seeds(args.seeds), {}
    for dataset in ("maze", "warmup"):
        data = {seed: (random_episodes(task, args.episodes, 2 * seed, dataset == "maze"),
                       random_episodes(task, args.episodes // 4, 2 * seed + 1, dataset == "maze")) for seed in seeds}
        for critic in ("inner", "monolithic"):
            config = sm.make_config("default", critic=critic)
            rows = []
            for seed in seeds:
                train, held_out = data[seed]
                key_init, key_fit, key_score = jax.random.split(jax.random.key(seed), 3)
                params = sm.init_critic(key_init, config, 2, 2)  # the same init key for both critics
                opt_state = sm.make_optimizer(config).init(params)
                row = []
                for k, _ in enumerate(checkpoints):
                    params, opt_state = fit(params, opt_state, train, jax.random.fold_in(key_fit, k), config,
                                            args.every)
                    held = score(params, held_out, key_score, config)
                    seen = score(params, train, key_score, config)
                    row.append([float(x) for x in (*held, *seen)])
                rows.append(row)
            rows = np.asarray(rows)  # (seeds, checkpoints, [held acc, held loss, train acc, train loss])
            results[f"{dataset}/{critic}"] = rows.tolist()
            for k, updates in enumerate(checkpoints):
                mean, se = rows[:, k].mean(0), rows[:, k].std(0, ddof=1) / np.sqrt(len(rows))
                print(f"{dataset:6s} {critic:10s} {updates:>7,} updates | held-out accuracy {mean[0]:.3f} ± {se[0]:.3f}"
                      f", loss {mean[1]:.3f} ± {se[1]:.3f} | training accuracy {mean[2]:.3f} ± {se[2]:.3f}, loss "
                      f"{mean[3]:.3f} ± {se[3]:.3f} | chance {1 / config.batch_size:.3f}", flush=True)
    if args.json:
        args.json.write_text(json.dumps({"args": vars(args) | {"json": str(args.json)}, "checkpoints": checkpoints,
                                         "columns": ["held_accuracy", "held_loss", "train_accuracy", "train_loss"],
                                         "results": results}))


if __name__ == "__main__":
    main()
