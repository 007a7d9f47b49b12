"""The paper's claim as a test: commanded with the one hard goal s*, the default explores the spiral to it.

The spiral's s* lies 54 cells along a corridor that winds out from the centre; random actions reach about a
third of its 55 cells in the warm-up. Collection on sampled goals (``explore="multi"``), the range-of-difficulties
exploration the paper compares against (fig. ``envs``), solves none of these ten seeds at this budget, so the
test fails if collection stops commanding s* (BENCHMARKS.md section 9, "The learning test of emergence").
"""

import dataclasses

import analysis
import sgcrl_mini as sm
import training

SEEDS = range(10)


def test_ten_seeds_of_the_default_explore_the_spiral_to_its_goal(tmp_path):
    # Measured with this budget, one group of ten in one process: seeds 0, 2, 3 and 9 solved (first evaluation
    # >= 0.9 at 131k-221k env steps) and seven reached s* in training; with sampled goals 0 of 10 solved. In the
    # CLI's groups of five 11 of 20 seeds (0-9, 100-109) were solved by 250k, so with a seed's rounding changed
    # (another CPU), at the pooled 15 of 30, fewer than two of ten come up about once in 90 runs.
    config = sm.make_config("default", task="spiral", env_steps=250_000)
    run_dirs = [tmp_path / f"seed{seed}" for seed in SEEDS]
    training.train_group([dataclasses.replace(config, seed=seed) for seed in SEEDS], run_dirs)
    solved = []
    for seed, run_dir in zip(SEEDS, run_dirs):
        rows = analysis.read_run(run_dir)["rows"]
        assert rows[0]["updates"] == 0 and rows[0]["eval/success"] == 0.0, seed  # the untrained policy misses s*
        if max(row["eval/success"] for row in rows) >= analysis.SOLVED:
            solved.append(seed)
            # a seed the greedy policy solves has reached s* in a training episode first
            assert rows[-1]["train/first_success_episode"] is not None, seed
    assert len(solved) >= 2, f"solved: {solved}"
