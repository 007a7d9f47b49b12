"""Learning is tested by training for real and asserting that the deterministic policy reaches the goal."""

import json

import pytest

import sgcrl_mini as sm


def train_and_read(tmp_path, **overrides):
    config = sm.make_config("default", **overrides)
    summary = sm.train(config, tmp_path)
    rows = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    return summary, rows


def test_single_goal_crl_learns_to_cross_the_open_room(tmp_path):
    summary, rows = train_and_read(
        tmp_path, task="open", seed=1, env_steps=32_000, num_envs=16, hidden=(64, 64), repr_dim=16,
        batch_size=64, warmup_steps=2_000, updates_per_env_step=0.25, eval_every=800)
    # The first evaluation comes before any update: the untrained policy does not reach the goal ...
    assert rows[0]["updates"] == 0 and rows[0]["eval/success"] == 0.0
    # ... and the trained one does, every time.
    assert summary["final_eval_success"] >= 0.9
    assert summary["updates"] == 7_600
