"""Speed benchmarks (not tests): python benchmarks/bench.py update|env [--repeats N].

update: updates/s of one jitted update per call (batch sampled by the host, the straightforward way) and of K
        updates fused with lax.scan (batch sampled inside the jit, as train() does), at the paper's size and
        the default preset's; compile time; FLOPs of one update from XLA's cost analysis; and the rate of a
        large float32 matmul measured in the same process, as this CPU's practical peak.
env:    env steps/s of the vectorised maze with random actions at 1, 16, 64, 256 envs, and of collection with the
        policy in the loop (one jitted policy call per step).
sawyer: env steps/s of each Sawyer task with random actions, 16 envs, before (Meta-World's own step and reset) and
        after (the lean physics step and reset of tasks.SawyerEnvs): stepping alone, and a whole round through
        collect_episodes; per wall-clock and per CPU second; the ratio after/before of back-to-back pairs.
Each figure is the median over --repeats timed repetitions.
"""

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).parents[1]))
import sgcrl_mini as sm  # noqa: E402
import training  # noqa: E402
import tasks  # noqa: E402


def timed(fn, repeats):
    times = []
    for _ in range(repeats):
        tick = time.perf_counter()
        fn()
        times.append(time.perf_counter() - tick)
    return statistics.median(times)


def filled_buffer(task, config, episodes=200, seed=0):
    rng = np.random.default_rng(seed)
    buffer = sm.init_buffer(episodes, task.episode_length, task.obs_dim, task.action_dim)
    observations = rng.uniform(0, 11, (episodes, task.episode_length + 1, task.obs_dim)).astype(np.float32)
    actions = rng.uniform(-1, 1, (episodes, task.episode_length, task.action_dim)).astype(np.float32)
    return sm.add_episodes(buffer, observations, actions, observations[:, 0])


def matmul_gflops(repeats, n=2048):
    a = jnp.ones((n, n), jnp.float32)
    f = jax.jit(lambda x: x @ x)
    f(a).block_until_ready()
    return 2 * n**3 / timed(lambda: f(a).block_until_ready(), repeats) / 1e9


def bench_update(config, repeats, fused=50, calls=20):
    task = tasks.get_task(config.task)
    buffer = filled_buffer(task, config)
    state = sm.init_train_state(jax.random.key(0), config, task.obs_dim, task.action_dim)
    key = jax.random.key(1)

    # One update per call; the batch is sampled by a separate jitted call, as a straightforward loop would.
    single = jax.jit(sm.update, static_argnames="config")
    sample = jax.jit(sm.sample_batch, static_argnames=("batch_size", "gamma"))
    batch = sample(buffer, key, config.batch_size, config.gamma)
    tick = time.perf_counter()
    compiled = single.lower(state, batch, key, config).compile()
    compile_single = time.perf_counter() - tick
    flops = compiled.cost_analysis()
    flops = (flops[0] if isinstance(flops, list) else flops).get("flops", float("nan"))

    def run_single():
        s = state
        for i in range(calls * 5):
            b = sample(buffer, jax.random.fold_in(key, i), config.batch_size, config.gamma)
            s, _ = single(s, b, key, config)
        jax.block_until_ready(s)

    run_single()
    tick = time.perf_counter()
    jax.block_until_ready(sm.train_steps(state, buffer, key, config, fused))
    compile_fused = time.perf_counter() - tick

    def run_fused():
        s = state
        for i in range(calls):
            s, _ = sm.train_steps(s, buffer, jax.random.fold_in(key, i), config, fused)
        jax.block_until_ready(s)

    # Alternate the two, so that the host's drift in speed falls on both alike; the ratio is the median of the
    # ratios of back-to-back pairs.
    single_rates, fused_rates = [], []
    for _ in range(repeats):
        single_rates.append(calls * 5 / timed(run_single, 1))
        fused_rates.append(calls * fused / timed(run_fused, 1))
    single_rate, fused_rate = statistics.median(single_rates), statistics.median(fused_rates)
    ratio = statistics.median(f / s for f, s in zip(fused_rates, single_rates))
    return {"batch_size": config.batch_size, "hidden": list(config.hidden), "repr_dim": config.repr_dim,
            "critic": config.critic, "mflop_per_update": round(flops / 1e6, 1),
            "compile_s_single": round(compile_single, 2), "compile_s_fused": round(compile_fused, 2),
            "updates_per_s_single": round(single_rate, 1), f"updates_per_s_fused_{fused}": round(fused_rate, 1),
            "fused_over_single": round(ratio, 2),
            "gflops_fused": round(fused_rate * flops / 1e9, 1)}


def random_action_rate(task, num_envs, steps, repeats):
    """Env steps/s of ``num_envs`` envs of ``task`` under uniform random actions, reset included."""
    envs = task.make_envs(num_envs, 0)
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, num_envs, task.action_dim))

    def run():
        envs.reset()
        for a in actions:
            envs.step(a)

    return round(num_envs * steps / timed(run, repeats))


def bench_env(repeats, steps=200):
    task = tasks.get_task("spiral")
    results = {f"random_actions_{n}_envs": random_action_rate(task, n, steps, repeats) for n in (1, 16, 64, 256)}
    config = sm.make_config("default")
    params = sm.init_train_state(jax.random.key(0), config, 2, 2).policy_params
    key = jax.random.key(0)
    for n in (16, 64):
        envs = task.make_envs(n, 0)
        keys = jax.random.split(key, task.episode_length)
        act = lambda s, g, t: sm.policy_sample(params, s, g, keys[t])  # noqa: E731
        sm.collect_episodes(envs, act, multi_goal=False)
        seconds = timed(lambda: sm.collect_episodes(envs, act, multi_goal=False), repeats)
        results[f"policy_collection_python_loop_{n}_envs"] = round(n * task.episode_length / seconds)
        # What `train` runs on a maze: the whole episode of policy and maze in one jitted lax.scan.
        policies, keys_ = (training.stack_seeds([params]),), jax.random.split(key, 1)
        training.collect_round([envs], "sample", False, policies, keys_)
        seconds = timed(lambda: training.collect_round([envs], "sample", False, policies, keys_), repeats)
        results[f"policy_collection_fused_{n}_envs"] = round(n * task.episode_length / seconds)
    return results


def bench_groups(repeats, sizes=(1, 2, 5, 10, 20), calls=10, critic="inner"):
    """Seed-updates/s of ``train_steps_group`` (50 fused updates per call) for groups of G seeds of the default
    config in one process: what batching seeds buys one core, updates only."""
    config = sm.make_config("default", critic=critic)
    task = tasks.get_task(config.task)
    results = {}
    for size in sizes:
        buffer = training.stack_seeds([filled_buffer(task, config, seed=g) for g in range(size)])
        state = training.stack_seeds([sm.init_train_state(jax.random.key(g), config, 2, 2) for g in range(size)])
        keys = jax.random.split(jax.random.key(1), size)

        def run():
            s = state
            for _ in range(calls):
                s, _ = training.train_steps_group(s, buffer, keys, config, 50)
            jax.block_until_ready(s)

        run()
        results[f"seed_updates_per_s_group_of_{size}"] = round(size * calls * 50 / timed(run, repeats))
    return results


def wall_and_cpu_seconds(fn):
    """Wall-clock and CPU seconds of one call of ``fn``: on a loaded host the CPU time is the steadier."""
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return {"wall": time.perf_counter() - wall, "cpu": time.process_time() - cpu}


def sawyer_rates(envs_class, task, actions):
    """Env steps/s of one ``envs_class`` of ``task`` driven by ``actions`` (T, N, 4), per wall-clock and per CPU
    second: ``step``, T steps after an untimed reset; ``round``, one episode through ``collect_episodes`` as
    training collects it, reset included."""
    steps, num_envs = actions.shape[:2]
    envs = envs_class(task, num_envs, np.random.default_rng(0))

    def step():
        for a in actions:
            envs.step(a)

    envs.reset()
    rates = {f"step_{clock}": num_envs * steps / seconds for clock, seconds in wall_and_cpu_seconds(step).items()}
    seconds = wall_and_cpu_seconds(lambda: sm.collect_episodes(envs, lambda s, g, t: actions[t], multi_goal=False))
    return rates | {f"round_{clock}": num_envs * steps / s for clock, s in seconds.items()}


def bench_sawyer(repeats, num_envs=16):
    """Env steps/s of each Sawyer task under uniform random actions, 16 envs, before (Meta-World's own reset and
    step, ``tasks.MetaWorldSawyerEnvs``) and after (the lean ``tasks.SawyerEnvs``). The two alternate, so that the
    host's drift falls on both alike; each ratio is the median of the ratios of back-to-back pairs."""
    results = {}
    for name in ("sawyer-bin", "sawyer-box", "sawyer-peg"):
        task = tasks.get_task(name)
        actions = np.random.default_rng(0).uniform(-1, 1, (task.episode_length, num_envs, task.action_dim))
        pairs = [(sawyer_rates(tasks.MetaWorldSawyerEnvs, task, actions), sawyer_rates(tasks.SawyerEnvs, task, actions))
                 for _ in range(repeats)]
        for what in pairs[0][0]:
            before, after = [b[what] for b, _ in pairs], [a[what] for _, a in pairs]
            results[f"{name}_{what}_{num_envs}_envs"] = {
                "before": round(statistics.median(before)), "after": round(statistics.median(after)),
                "after_over_before": round(statistics.median(a / b for a, b in zip(after, before)), 2)}
    return results


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("what", choices=["update", "env", "sawyer", "groups"])
    parser.add_argument("--critic", default="inner")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    if args.what == "update":
        peak = matmul_gflops(args.repeats)
        rows = [bench_update(sm.make_config("paper"), args.repeats),
                bench_update(sm.make_config("default", batch_size=256), args.repeats),
                bench_update(sm.make_config("default"), args.repeats)]
        for row in rows:
            row["fraction_of_matmul_rate"] = round(row["gflops_fused"] / peak, 3)
        print(json.dumps({"matmul_2048_gflops": round(peak, 1), "updates": rows}, indent=1))
    elif args.what == "groups":
        print(json.dumps(bench_groups(args.repeats, critic=args.critic), indent=1))
    elif args.what == "env":
        print(json.dumps(bench_env(args.repeats), indent=1))
    else:
        print(json.dumps(bench_sawyer(args.repeats), indent=1))


if __name__ == "__main__":
    main()
