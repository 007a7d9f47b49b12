"""Learning is tested by training for real and asserting that the deterministic policy reaches the goal."""

import json

import pytest

import sgcrl_mini as sm
import training


def train_and_read(tmp_path, **overrides):
    config = sm.make_config("default", **overrides)
    summary = training.train(config, tmp_path)
    rows = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    return summary, rows


def test_single_goal_crl_learns_to_cross_the_open_room(tmp_path):
    # 64k env steps: measured on seeds 0-4, the default holds the goal at the end in 5 of 5; at 32k in 2 of 5
    # (all 5 reach it, then lose it while α is still 0.17 or more against the bounded logits' order 1), where
    # the paper's unbounded critic held it in 5 of 5.
    summary, rows = train_and_read(
        tmp_path, task="open", seed=1, env_steps=64_000, num_envs=16, hidden=(64, 64), repr_dim=16,
        batch_size=64, warmup_steps=2_000, updates_per_env_step=0.25, eval_every=800)
    # The first evaluation comes before any update: the untrained policy does not reach the goal ...
    assert rows[0]["updates"] == 0 and rows[0]["eval/success"] == 0.0
    # ... and the trained one does, every time.
    assert summary["final_eval_success"] >= 0.9
    assert summary["updates"] == 15_600


@pytest.mark.slow
def test_crl_learns_to_reach_goals_8_cells_away_from_random_data():
    """BENCHMARKS.md section 7 as a test (≈ 2 min): on uniform random spiral data, 30k updates of the 64-64
    networks reach most goals 2-8 maze cells away from 40 random starts (measured 0.80-0.93)."""
    import importlib.util
    from pathlib import Path

    import jax
    import numpy as np

    import tasks

    path = Path(__file__).parents[1] / "benchmarks" / "goal_reaching.py"
    spec = importlib.util.spec_from_file_location("goal_reaching", path)
    goal_reaching = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(goal_reaching)
    task = tasks.get_task("spiral")
    rng = np.random.default_rng(0)
    envs = task.make_envs(2_000, 0)
    episodes = sm.collect_episodes(envs, lambda s, g, t: rng.uniform(-1, 1, (2_000, 2)), multi_goal=True)
    buffer = sm.add_episodes(sm.init_buffer(2_000, 100, 2, 2), episodes.observations, episodes.actions,
                             episodes.commanded_goals)
    config = sm.make_config("paper", hidden=(64, 64))
    state = sm.init_train_state(jax.random.key(0), config, 2, 2)
    pairs = goal_reaching.pairs_by_distance(task.walls)
    before = goal_reaching.success_by_distance(state.policy_params, task, pairs, rng)
    for i in range(600):
        state, _ = sm.train_steps(state, buffer, jax.random.key(i), config, 50)
    after = goal_reaching.success_by_distance(state.policy_params, task, pairs, rng)
    assert before[8] < 0.4
    assert min(after[2], after[4], after[8]) >= 0.6
