"""Update speed of this checkout against another:

    OMP_NUM_THREADS=1 XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1" \
      python benchmarks/compare_update.py OTHER_CHECKOUT [--repeats N]


Loads OTHER_CHECKOUT's sgcrl_mini.py beside this one's (the rest, config and tasks, is this checkout's), and for
the paper's size and the default preset's prints each one's FLOPs per update (XLA's cost analysis: the same on
every run) and fused updates per CPU second (``train_steps``, 50 updates per call; CPU time, not wall time, so
that time the process spends waiting for a core shared with other work does not count), the two timed
alternately, and the ratio this / other as the median of the back-to-back pairs' ratios, which the host's drift
in speed touches least. Run it single-threaded (XLA_FLAGS below), or CPU time counts every thread's.
"""

import argparse
import importlib.util
import json
import statistics
import sys
import time
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).parents[1]))
import sgcrl_mini as sm  # noqa: E402
import tasks  # noqa: E402
from bench import filled_buffer  # noqa: E402


def load_other(checkout: Path):
    spec = importlib.util.spec_from_file_location("sgcrl_mini_other", checkout / "sgcrl_mini.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def flops_per_update(module, state, batch, key, config):
    cost = jax.jit(module.update, static_argnames="config").lower(state, batch, key, config).compile().cost_analysis()
    return (cost[0] if isinstance(cost, list) else cost)["flops"]


def compare(modules, config, repeats, fused=50, calls=10):
    task = tasks.get_task(config.task)
    buffer = filled_buffer(task, config)
    state = sm.init_train_state(jax.random.key(0), config, task.obs_dim, task.action_dim)
    key = jax.random.key(1)
    batch = sm.sample_batch(buffer, key, config.batch_size, config.gamma)

    def run(module):
        s = state
        for i in range(calls):
            s, _ = module.train_steps(s, buffer, jax.random.fold_in(key, i), config, fused)
        jax.block_until_ready(s)

    rates = {name: [] for name in modules}
    for module in modules.values():
        run(module)  # compile
    for _ in range(repeats):
        for name, module in modules.items():
            tick = time.process_time()
            run(module)
            rates[name].append(calls * fused / (time.process_time() - tick))
    row = {"batch_size": config.batch_size, "hidden": list(config.hidden)}
    for name, module in modules.items():
        row[f"mflop_per_update_{name}"] = round(flops_per_update(module, state, batch, key, config) / 1e6, 1)
        row[f"updates_per_cpu_s_{name}"] = round(statistics.median(rates[name]), 1)
    row["this_over_other"] = round(statistics.median(t / o for t, o in zip(rates["this"], rates["other"])), 3)
    return row


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("other", type=Path, help="a checkout of sgcrl-mini to compare with (e.g. a git worktree)")
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    modules = {"this": sm, "other": load_other(args.other)}
    rows = [compare(modules, sm.make_config("paper"), args.repeats),
            compare(modules, sm.make_config("default"), args.repeats)]
    print(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
