"""The algorithm's facts, from the paper and its release: future goals, batches, networks, losses, the update."""

import dataclasses
import json
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rundir
import sgcrl_mini as sm
import tasks
import training

KEY = jax.random.key(0)


def small_config(**overrides):
    return sm.make_config("paper", **{"hidden": (32, 32), "repr_dim": 8, "batch_size": 16, **overrides})


def random_batch(batch_size=16, obs_dim=2, seed=0, scale=11.0):
    """Random rows with states and goals (future, commanded, single) in [0, scale)^obs_dim (the spiral is 11 x 11)."""
    rng = np.random.default_rng(seed)
    arrays = [rng.uniform(0, scale, (batch_size, obs_dim)), rng.uniform(-1, 1, (batch_size, 2)),
              *(rng.uniform(0, scale, (batch_size, obs_dim)) for _ in range(3))]
    return sm.Batch(*(jnp.asarray(a, jnp.float32) for a in arrays))


# -------------------------------------------------------------------------------------------- future goals


@pytest.mark.parametrize("horizon", [1, 7, 100])
def test_future_offsets_follow_the_truncated_renormalised_geometric(horizon):
    gamma, n = 0.99, 400_000
    deltas = np.asarray(sm.future_offsets(KEY, jnp.full((n,), horizon), gamma))
    assert deltas.min() >= 1 and deltas.max() <= horizon
    support = np.arange(1, horizon + 1)
    pmf = gamma**support / np.sum(gamma**support)
    empirical = np.bincount(deltas, minlength=horizon + 1)[1:] / n
    assert np.abs(empirical - pmf).max() < 0.004
    assert deltas.mean() == pytest.approx(np.sum(support * pmf), rel=0.01)


def make_buffer(num_episodes=50, episode_length=10, capacity=None):
    """Episodes whose observation k of episode e is (e, k), so a sampled row says where it came from."""
    buffer = sm.init_buffer(capacity or num_episodes, episode_length, 2, 2)
    e, k = np.meshgrid(np.arange(num_episodes), np.arange(episode_length + 1), indexing="ij")
    observations = np.stack([e, k], -1).astype(np.float32)
    actions = np.stack([e[:, :-1], k[:, :-1]], -1).astype(np.float32)
    goals = np.stack([e[:, 0], -np.ones(num_episodes)], -1).astype(np.float32)
    return sm.add_episodes(buffer, observations, actions, goals, goals - [0, 1])  # s* of episode e: (e, -2)


def test_sampled_rows_pair_each_state_with_a_strictly_later_state_of_the_same_episode():
    batch = sm.sample_batch(make_buffer(), KEY, 4096, 0.99)
    state, action, future, commanded, single = (np.asarray(x) for x in batch)
    assert np.array_equal(state[:, 0], future[:, 0]) and np.array_equal(state[:, 0], commanded[:, 0])
    assert np.array_equal(state[:, 0], single[:, 0]) and np.all(commanded[:, 1] == -1) and np.all(single[:, 1] == -2)
    assert np.array_equal(state, action)  # a_t is stored with s_t
    assert np.all(future[:, 1] > state[:, 1]) and np.all(future[:, 1] <= 10)
    assert len(np.unique(state[:, 0])) == 50  # rows come from independently drawn episodes


def test_rows_come_from_stored_episodes_only_and_their_futures_from_the_truncated_geometric():
    """A buffer with room for 50 holds 20 episodes: no row may come from an empty slot. From t = 0 of a
    10-step episode, s_{t+k} is drawn with probability γ^k / Σ_{j=1..10} γ^j, k = 1..10: at γ = 0.8, 0.22 for
    s_1 down to 0.03 for s_10."""
    buffer = make_buffer(20, capacity=50)
    state = np.asarray(sm.sample_batch(buffer, KEY, 4096, 0.99).state)
    assert len(np.unique(state[:, 0])) == 20
    assert np.mean(state[:, 0] == 0) < 0.08  # 1/20 of the rows: an empty slot's zeros would read as episode 0
    n, gamma = 20_000, 0.8
    future = np.asarray(sm.sample_batch(buffer, KEY, n, gamma, jnp.zeros(n, int), jnp.zeros(n, int)).future_state)
    pmf = gamma ** np.arange(1, 11) / np.sum(gamma ** np.arange(1, 11))
    assert np.abs(np.bincount(future[:, 1].astype(int), minlength=11)[1:] / n - pmf).max() < 0.01
    # from t = 7 only s_8..s_10 lie ahead: the truncation is at the episode's end, not 10 steps on (JAX would
    # clamp an index past s_10 onto it: P(s_10) would be 0.60 instead of γ³ / (γ + γ² + γ³) = 0.262)
    future = np.asarray(sm.sample_batch(buffer, KEY, n, gamma, jnp.zeros(n, int), jnp.full(n, 7)).future_state)
    pmf = gamma ** np.arange(1, 4) / np.sum(gamma ** np.arange(1, 4))
    assert np.abs(np.bincount(future[:, 1].astype(int), minlength=11)[8:] / n - pmf).max() < 0.01


def test_rows_can_be_fixed_to_given_episodes_and_times():
    episode, t = jnp.array([3, 7, 7]), jnp.array([0, 5, 9])
    batch = sm.sample_batch(make_buffer(), KEY, 3, 0.99, episode, t)
    assert np.asarray(batch.state).tolist() == [[3, 0], [7, 5], [7, 9]]
    assert np.all(np.asarray(batch.future_state)[:, 1] > np.asarray(t))


def batches_of_fused_updates(monkeypatch, config, num_updates, field="state"):
    """The s_t (or another ``field``) of every row of every batch that ``train_steps``' fused updates train on,
    (updates, B, 2): the update is replaced by one that records its batch (observation k of episode e is (e, k))."""
    seen = []

    def record(state, batch, key, config):
        jax.debug.callback(lambda rows: seen.append(np.asarray(rows)), getattr(batch, field), ordered=True)
        return state, {}

    monkeypatch.setattr(sm, "update", record)
    state = sm.init_train_state(KEY, config, 2, 2)
    sm.train_steps.__wrapped__(state, make_buffer(), KEY, config, num_updates)  # traced anew: the patched update
    return np.stack(seen)


def test_episode_batches_walk_the_same_episodes_through_consecutive_times(monkeypatch):
    rows = batches_of_fused_updates(monkeypatch, small_config(batches="episodes"), 12)
    episode, t = rows[..., 0], rows[..., 1]
    assert (episode == episode[0]).all() and len(np.unique(episode[0])) > 8  # the same B episodes throughout
    assert np.array_equal(t, (t[0] + np.arange(12)[:, None]) % 10)  # one step later each update, wrapping at T


def test_iid_batches_draw_fresh_episodes_and_times_for_every_update(monkeypatch):
    rows = batches_of_fused_updates(monkeypatch, small_config(), 12)
    assert not (rows[1:, :, 0] == rows[0, :, 0]).all(axis=1).any()
    assert not (rows[1:, :, 1] == (rows[:-1, :, 1] + 1) % 10).all(axis=1).any()


@pytest.mark.parametrize("gamma", [0.99, 0.5])
def test_the_training_batches_draw_their_future_goals_with_the_configs_discount(monkeypatch, gamma):
    """From s_t of a 10-step episode, E[Δ] = Σ k γ^k / Σ γ^k over k = 1..10 - t, averaged over t = 0..9:
    1.73 at γ = 0.5, 3.22 at 0.99 (an update that sampled with another γ than ``config.gamma`` fails one)."""
    config = small_config(gamma=gamma, batch_size=256)
    states = batches_of_fused_updates(monkeypatch, config, 50)
    futures = batches_of_fused_updates(monkeypatch, config, 50, "future_state")
    horizons = [np.arange(1, h + 1) for h in range(10, 0, -1)]  # the steps ahead of t = 0, ..., 9
    expected = np.mean([np.sum(k * gamma**k) / np.sum(gamma**k) for k in horizons])
    assert np.mean(futures[..., 1] - states[..., 1]) == pytest.approx(expected, rel=0.02)


def test_episode_batches_train_like_iid_batches():
    config = small_config(batches="episodes")
    state = sm.init_train_state(KEY, config, 2, 2)
    new_state, metrics = sm.train_steps(state, make_buffer(), KEY, config, 5)
    assert int(new_state.critic_opt_state[0].count) == 5 and math.isfinite(float(metrics["critic_loss"]))


def test_lagged_actors_act_with_the_policy_of_their_group():
    config = small_config()
    old = sm.init_train_state(jax.random.key(1), config, 2, 2).policy_params
    new = sm.init_train_state(jax.random.key(2), config, 2, 2).policy_params
    states, goals = np.full((6, 2), 3.0), np.full((6, 2), 9.0)
    keys = jax.random.split(KEY, 4)
    actions = training.lagged_actions([new, old], keys, states, goals, t=2)
    assert np.allclose(actions[0::2], sm.policy_sample(new, states[0::2], goals[0::2], jax.random.fold_in(keys[2], 0)))
    assert np.allclose(actions[1::2], sm.policy_sample(old, states[1::2], goals[1::2], jax.random.fold_in(keys[2], 1)))



@pytest.mark.parametrize("explore", ["single", "multi"])
def test_training_commands_s_star_in_every_episode_unless_explore_multi_and_evaluates_greedily(
        tmp_path, monkeypatch, explore):
    """Alg. 1 as run: which rounds ``run_group`` collects (and with which goals), and the goals its buffer holds."""
    import tasks

    calls, collect_round = [], training.collect_round

    def recorded(envs, mode, multi_goal, *args, **kwargs):
        calls.append((mode, multi_goal, kwargs.get("refresh") is not None))
        return collect_round(envs, mode, multi_goal, *args, **kwargs)

    monkeypatch.setattr(training, "collect_round", recorded)
    config = sm.make_config("default", task="spiral", explore=explore, env_steps=2_400, num_envs=4, hidden=(16, 16),
                            batch_size=8, warmup_steps=800, eval_every=800, eval_episodes=2)
    training.train(config, tmp_path)
    multi = explore == "multi"
    assert [c for c in calls if c[0] != "greedy"] == [("warmup", multi, False)] * 2 + [("sample", multi, True)] * 4
    assert [c for c in calls if c[0] == "greedy"] == [("greedy", False, False)] * 3  # at 800, 1,600, 2,400

    task = tasks.get_task("spiral")
    template = {"buffer": sm.init_buffer(24, task.episode_length, 2, 2)}  # the checkpoint holds the stored episodes
    buffer = rundir.load_checkpoint(tmp_path, template)[0]["buffer"]
    goals = np.asarray(buffer.commanded_goals)
    assert int(buffer.size) == 24
    on_s_star = np.all(goals == task.single_goal.astype(np.float32), axis=1)
    assert on_s_star.all() if not multi else not on_s_star[8:].any()
    assert np.array_equal(buffer.single_goals, np.tile(task.single_goal, (24, 1)).astype(np.float32))  # s* kept


def test_evaluation_metrics_read_where_each_episode_ended_not_where_it_began():
    """Two spiral episodes from the start (54 cells from s*): one ends at s*'s cell, one back at the start."""
    import tasks

    spiral = tasks.get_task("spiral")
    path = np.linspace([5.5, 5.5], [10.2, 10.2], 101)
    observations = np.stack([path, path[::-1]]).astype(np.float32)
    observations[1, 0] = observations[0, 0]
    episodes = sm.Episodes(observations, np.zeros((2, 100, 2)), np.full((2, 2), 10.0), np.full((2, 2), 10.0),
                           np.array([True, False]), np.array([True, False]), np.array([0.3, 7.0]))
    metrics = sm.eval_metrics(spiral, spiral.make_envs(2, 0), episodes)
    assert metrics == {"eval/success": 0.5, "eval/min_distance": 3.65, "eval/final_goal_distance_cells": 27.0}


def test_an_evaluation_round_acts_greedily_on_s_star():
    import tasks

    task = tasks.get_task("spiral")
    policy = sm.init_train_state(KEY, small_config(), 2, 2).policy_params
    (episodes,) = training.collect_round([task.make_envs(5, 0)], "greedy", False, (training.stack_seeds([policy]),))
    assert np.array_equal(episodes.commanded_goals, np.tile(task.single_goal, (5, 1)))
    for t in range(task.episode_length):
        states = episodes.observations[:, t].astype(np.float32)
        expected = sm.policy_greedy(policy, states, np.tile(task.single_goal, (5, 1)).astype(np.float32))
        assert np.allclose(episodes.actions[:, t], expected, atol=1e-5), t


@pytest.mark.parametrize("mode,multi_goal", [("sample", False), ("sample", True), ("greedy", False),
                                             ("warmup", False)])
def test_a_groups_maze_round_in_one_jit_gives_the_episodes_of_the_python_loop(mode, multi_goal):
    """The fused, batched maze rollout of a group of two seeds against stepping each seed from Python."""
    import tasks
    from functools import partial

    task = tasks.get_task("spiral")
    config = small_config()
    # Two seeds, each with two lagged policies (env i acts with policy i % 2).
    policies = [[sm.init_train_state(jax.random.key(10 * g + s), config, 2, 2).policy_params for s in (1, 2)]
                for g in range(2)]
    stacked = tuple(training.stack_seeds([policies[g][lag] for g in range(2)]) for lag in range(2))
    keys = jax.random.split(KEY, 2)
    fused = training.collect_round([task.make_envs(6, 3 + g) for g in range(2)], mode, multi_goal, stacked, keys,
                                   [np.random.default_rng(g) for g in range(2)])
    for g in range(2):
        envs = task.make_envs(6, 3 + g)
        if mode == "sample":
            act = partial(training.lagged_actions, policies[g], jax.random.split(keys[g], task.episode_length))
        elif mode == "greedy":
            act = lambda s, goal, t, p=policies[g][0]: np.asarray(sm.policy_greedy(p, s, goal))
        else:
            act = lambda s, goal, t, rng=np.random.default_rng(g): rng.uniform(-1.0, 1.0, size=(6, 2))
        loop = sm.collect_episodes(envs, act, multi_goal=multi_goal)
        if mode != "greedy":  # the envs went different ways
            assert np.ptp(fused[g].observations[:, -1], axis=0).max() > 0.5
        for name in sm.Episodes._fields:
            assert np.array_equal(getattr(fused[g], name), getattr(loop, name)), (g, name)
    assert not np.array_equal(fused[0].observations, fused[1].observations)  # each seed is its own


def test_refresh_every_drives_one_episode_with_successive_policies():
    """refresh_every = 40 of a 100-step episode: the policy is replaced before steps 40 and 80, as the learner's
    updates would replace it; the fused round equals stepping with that schedule of policies from Python."""
    import tasks

    task = tasks.get_task("spiral")
    config = small_config()
    schedule = [sm.init_train_state(jax.random.key(s), config, 2, 2).policy_params for s in (1, 2, 3)]
    handed = iter([(training.stack_seeds([p]),) for p in schedule[1:]])
    keys = jax.random.split(KEY, 1)
    first = (training.stack_seeds([schedule[0]]),)
    fused = training.collect_round([task.make_envs(6, 3)], "sample", False, first, keys,
                                   refresh=lambda: next(handed), refresh_every=40)[0]
    step_keys = jax.random.split(keys[0], task.episode_length)
    act = lambda s, g, t: training.lagged_actions([schedule[t // 40]], step_keys, s, g, t)  # noqa: E731
    loop = sm.collect_episodes(task.make_envs(6, 3), act, multi_goal=False)
    for name in sm.Episodes._fields:
        assert np.array_equal(getattr(fused, name), getattr(loop, name)), name
    unrefreshed = training.collect_round([task.make_envs(6, 3)], "sample", False, first, keys)[0]
    assert np.array_equal(unrefreshed.actions[:, :40], fused.actions[:, :40])
    assert not np.array_equal(unrefreshed.actions[:, 40:], fused.actions[:, 40:])


def test_an_episode_that_starts_within_reach_of_its_goal_and_leaves_has_not_succeeded():
    """Success counts the states after an action, never the reset state (a sampled start may fall in the goal's
    disc): from (9.6, 10.5), 0.64 from s* = (10, 10), straight up the spiral's last corridor and away."""
    envs = tasks.get_task("spiral").make_envs(1, 0)
    envs.action_noise = 0.0
    reset = envs.reset

    def reset_near_the_goal(multi_goal=False):
        states, goals = reset(multi_goal)
        envs.states = np.array([[9.6, 10.5]])
        return envs.states.copy(), goals

    envs.reset = reset_near_the_goal
    episodes = sm.collect_episodes(envs, lambda s, g, t: np.array([[-1.0, 0.0]]), multi_goal=False)
    assert episodes.observations[0, 0].tolist() == [9.6, 10.5] and episodes.observations[0, 1, 0] < 9.0
    assert not episodes.success[0] and not episodes.single_goal_success[0]
    assert episodes.min_distance[0] == pytest.approx(np.hypot(0.4, 0.5))  # the start is still the closest
    # the fused rollout's episodes (training.maze_episodes) follow the same rule
    fused = training.maze_episodes(envs, episodes.observations[:, 0], episodes.commanded_goals,
                                   episodes.observations[:, 1:].transpose(1, 0, 2), episodes.actions.transpose(1, 0, 2))
    assert not fused.success[0] and not fused.single_goal_success[0]
    assert fused.min_distance[0] == episodes.min_distance[0]


def test_refresh_every_updates_within_the_episode_and_pays_the_same_updates(tmp_path):
    base = small_config(task="open", env_steps=2_400, num_envs=4, warmup_steps=400, eval_every=400,
                        eval_episodes=2, updates_per_env_step=1.0, updates_per_call=10)
    whole = training.train(base, tmp_path / "whole")
    refreshed = training.train(dataclasses.replace(base, refresh_every=10), tmp_path / "refreshed")
    assert whole["updates"] == refreshed["updates"] == 2_200  # from the warm-up's last round on
    assert whole["final_metrics"] != refreshed["final_metrics"]  # the episodes saw other policies
    with pytest.raises(ValueError, match=r"refresh_every must be an integer in \[0, 50\]"):
        dataclasses.replace(base, refresh_every=51)


def test_buffer_is_fifo_over_whole_episodes():
    buffer = make_buffer(num_episodes=5)
    assert int(buffer.size) == 5
    new = np.full((2, 11, 2), 99.0, np.float32)
    buffer = sm.add_episodes(buffer, new, np.zeros((2, 10, 2), np.float32), np.zeros((2, 2), np.float32))
    assert int(buffer.size) == 5
    assert np.asarray(buffer.observations)[:2, 0, 0].tolist() == [99.0, 99.0]  # the oldest two replaced
    assert np.asarray(buffer.observations)[2:, 0, 0].tolist() == [2.0, 3.0, 4.0]


@pytest.mark.parametrize("rounds, stored", [([3], 3), ([5, 7], 8)], ids=["filling", "wrapped"])
def test_a_checkpoint_keeps_the_stored_episodes_and_restores_the_buffer_bit_for_bit(rounds, stored):
    rng = np.random.default_rng(0)
    buffer = sm.init_buffer(8, 10, 2, 2)
    for n in rounds:
        buffer = sm.add_episodes(buffer, *(rng.normal(size=shape).astype(np.float32)
                                           for shape in [(n, 11, 2), (n, 10, 2), (n, 2)]))
    kept = sm.stored_episodes(buffer)
    assert kept.observations.shape == (stored, 11, 2) and kept.actions.shape == (stored, 10, 2)
    restored = sm.restore_buffer(kept, sm.init_buffer(8, 10, 2, 2))
    for name, array in buffer._asdict().items():
        assert np.array_equal(getattr(restored, name), array), name


# -------------------------------------------------------------------------------------------- networks


def test_glorot_and_lecun_initialisers_have_their_limits():
    w = np.asarray(sm.glorot_uniform(KEY, 256, 64))
    limit = math.sqrt(6 / (256 + 64))
    assert np.abs(w).max() <= limit and np.abs(w).max() > 0.99 * limit
    w = np.asarray(sm.lecun_uniform(KEY, 256, 2))
    limit = math.sqrt(3 / 256)
    assert np.abs(w).max() <= limit and np.abs(w).max() > 0.9 * limit


def test_inner_product_critic_shapes_and_logits():
    config = small_config()
    params = sm.init_critic(KEY, config, 2, 2)
    batch = random_batch()
    logits = sm.critic_logits(params, batch.state, batch.action, batch.future_state)
    assert logits.shape == (16, 16)
    sa = sm.mlp(params["sa_encoder"], jnp.concatenate([batch.state, batch.action], -1))
    g = sm.mlp(params["g_encoder"], batch.future_state)
    assert np.allclose(logits[3, 5], sa[3] @ g[5], atol=1e-5)
    diag = sm.critic_value(params, batch.state, batch.action, batch.future_state)
    assert np.allclose(diag, jnp.diag(logits), atol=1e-5)


def test_monolithic_critic_logits_are_q_of_every_row_against_every_goal():
    config = small_config(critic="monolithic")
    params = sm.init_critic(KEY, config, 2, 2)
    batch = random_batch()
    logits = sm.critic_logits(params, batch.state, batch.action, batch.future_state)
    assert logits.shape == (16, 16)
    q_3_5 = sm.mlp(params["q"], jnp.concatenate([batch.state[3], batch.action[3], batch.future_state[5]]))
    assert np.allclose(logits[3, 5], q_3_5[0], atol=1e-5)
    diag = sm.critic_value(params, batch.state, batch.action, batch.future_state)
    assert np.allclose(diag, jnp.diag(logits), atol=1e-5)


def test_policy_head_soft_clips_the_mean_and_floors_the_std():
    config = small_config()
    params = sm.init_policy(KEY, config, 2, 2)
    params["mean"][0]["w"] = params["mean"][0]["w"] * 1e4
    params["std"][0]["w"] = params["std"][0]["w"] * 0 - 1e4
    batch = random_batch()
    mean, std = sm.policy_gaussian(params, batch.state, batch.future_state)
    assert np.abs(mean).max() <= 10.0 and np.abs(mean).max() > 9.0
    assert np.allclose(std, 1e-6, rtol=1e-3)
    # soft, not hard: a head whose output is the bias (5, -20) gives 10·tanh(b / 10) = (4.621, -9.640)
    params["mean"][0]["w"] = params["mean"][0]["w"] * 0
    params["mean"][0]["b"] = jnp.array([5.0, -20.0])
    mean, _ = sm.policy_gaussian(params, batch.state, batch.future_state)
    np.testing.assert_allclose(mean, np.tile([4.6211716, -9.6402758], (len(mean), 1)), rtol=1e-5)


def test_sampled_log_prob_is_the_tanh_change_of_variables():
    config = small_config()
    params = sm.init_policy(KEY, config, 2, 2)
    batch = random_batch(scale=1.0)  # unsaturated actions, where arctanh is accurate in float32
    action, log_prob = sm.sample_action(params, batch.state, batch.future_state, KEY)
    mean, std = sm.policy_gaussian(params, batch.state, batch.future_state)
    u = np.arctanh(np.clip(np.asarray(action, np.float64), -1 + 1e-7, 1 - 1e-7))
    normal = -0.5 * ((u - mean) / std) ** 2 - np.log(std) - 0.5 * np.log(2 * np.pi)
    expected = np.sum(normal - np.log(1 - np.tanh(u) ** 2), -1)
    assert np.allclose(log_prob, expected, atol=2e-3)
    assert np.allclose(sm.greedy_action(params, batch.state, batch.future_state), np.tanh(mean), atol=1e-6)


# -------------------------------------------------------------------------------------------- losses


def test_critic_loss_matches_an_explicit_numpy_formula():
    config = small_config()
    params = sm.init_critic(KEY, config, 2, 2)
    batch = random_batch()
    loss, metrics = sm.critic_loss(params, batch, config)
    logits = np.asarray(sm.critic_logits(params, batch.state, batch.action, batch.future_state), np.float64)
    lse = np.log(np.exp(logits).sum(axis=1))  # over goals, per row
    expected = np.mean(-np.diag(logits) + lse + 0.01 * lse**2)
    assert float(loss) == pytest.approx(expected, rel=1e-5)
    assert float(metrics["categorical_accuracy"]) == np.mean(logits.argmax(1) == np.arange(16))


def test_critic_loss_at_init_is_about_log_b_plus_the_regulariser():
    config = sm.make_config("paper")  # paper-size networks, B = 256
    params = sm.init_critic(KEY, config, 2, 2)
    loss, _ = sm.critic_loss(params, random_batch(256, scale=1.0), config)  # logits ≈ 0 at init
    log_b = math.log(256)
    assert float(loss) == pytest.approx(log_b + 0.01 * log_b**2, rel=0.01)


def test_actor_goals_are_future_states_then_goals_rolled_by_one_row():
    batch = random_batch()
    states, goals, rows = sm.actor_goals(batch, small_config())
    assert states.shape == goals[rows].shape == (32, 2)
    assert np.array_equal(states[:16], batch.state) and np.array_equal(states[16:], batch.state)
    assert np.array_equal(goals, batch.future_state)  # the B distinct goals, each once
    assert np.array_equal(goals[rows][:16], batch.future_state)
    for i in range(16):
        assert np.array_equal(goals[rows][16 + i], batch.future_state[i - 1])


def test_single_goal_actor_ablation_uses_each_episodes_s_star_not_its_commanded_goal():
    """Under multi-goal collection an episode's commanded goal is sampled; the ablation trains on s*, "the one
    that is used for evaluation" (the random batch's commanded and single goals differ)."""
    batch = random_batch()
    states, goals, rows = sm.actor_goals(batch, small_config(actor_goals="single"))
    assert np.array_equal(states, batch.state) and np.array_equal(goals[rows], batch.single_goal)


def test_an_episodes_s_star_defaults_to_its_commanded_goal():
    """Single-goal collection commands s*: ``add_episodes`` without single goals stores the commanded ones."""
    observations = np.zeros((2, 4, 2), np.float32)
    commanded = np.array([[1.0, 2.0], [3.0, 4.0]], np.float32)
    buffer = sm.add_episodes(sm.init_buffer(4, 3, 2, 2), observations, np.zeros((2, 3, 2)), commanded)
    assert np.array_equal(buffer.single_goals[:2], commanded)


@pytest.mark.parametrize("critic,energy", [("inner", "dot"), ("inner", "neg-l2"), ("monolithic", "dot")])
def test_actor_values_on_shared_goals_are_the_critic_on_each_rows_own_goal(critic, energy):
    """ψ of the actor's 2B goals is computed once per distinct goal; each row must still get f(s_k, a_k, g_k)
    with its own goal, here against the critic evaluated on the 2B goals written out."""
    config = small_config(critic=critic, energy=energy, batch_size=8 if critic == "monolithic" else 16)
    batch = random_batch(config.batch_size)
    params = sm.init_critic(KEY, config, 2, 2)
    states, goals, rows = sm.actor_goals(batch, config)
    actions = jnp.asarray(np.random.default_rng(1).uniform(-1, 1, (len(states), 2)), jnp.float32)
    shared = sm.critic_value(params, states, actions, goals, energy, rows)
    written_out = jnp.concatenate([batch.future_state, jnp.roll(batch.future_state, 1, axis=0)])
    np.testing.assert_allclose(shared, sm.critic_value(params, states, actions, written_out, energy),
                               rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("entropy", ["off", "adaptive"])
def test_one_gradient_of_both_losses_is_each_losss_own_gradient(entropy):
    """``update`` takes one gradient of critic + actor, the actor seeing the critic through stop_gradient: the
    critic's gradient must be its loss's alone and the policy's the actor loss's alone."""
    config = small_config(entropy=entropy)
    state = sm.init_train_state(KEY, config, 2, 2)
    batch = random_batch()
    key = jax.random.key(7)
    critic_grads, _ = jax.grad(sm.critic_loss, has_aux=True)(state.critic_params, batch, config)
    policy_grads, _ = jax.grad(sm.actor_loss, has_aux=True)(state.policy_params, state.critic_params,
                                                             state.log_alpha, batch, key, config)
    alpha_grad = None if entropy == "off" else jax.grad(sm.alpha_loss)(
        state.log_alpha, sm.actor_loss(state.policy_params, state.critic_params, state.log_alpha, batch, key,
                                       config)[1]["entropy"], config.target_entropy)
    expected = sm.apply_gradients(state, config, critic_grads, policy_grads, alpha_grad)
    updated, _ = sm.update(state, batch, key, config)
    for got, want in zip(jax.tree.leaves(updated), jax.tree.leaves(expected)):
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    assert not np.allclose(updated.critic_params["g_encoder"][0]["w"], state.critic_params["g_encoder"][0]["w"])


def test_entropy_off_means_alpha_zero_and_adaptive_alpha_weighs_the_log_probability_by_exp_log_alpha():
    config = small_config()
    state = sm.init_train_state(KEY, config, 2, 2)
    batch = random_batch()
    new_state, metrics = sm.update(state, batch, KEY, config)
    assert float(metrics["alpha"]) == 0.0
    assert float(new_state.log_alpha) == float(state.log_alpha)
    # With α = 0.25 the two losses differ by α · mean log π = -0.25 · entropy, on the same sampled actions.
    log_alpha = jnp.log(jnp.float32(0.25))
    off, _ = sm.actor_loss(state.policy_params, state.critic_params, log_alpha, batch, KEY, config)
    adaptive, metrics = sm.actor_loss(state.policy_params, state.critic_params, log_alpha, batch, KEY,
                                      small_config(entropy="adaptive"))
    assert abs(float(metrics["entropy"])) > 0.1
    assert float(adaptive - off) == pytest.approx(-0.25 * float(metrics["entropy"]), rel=1e-4)


@pytest.mark.parametrize("std_bias,direction", [(0.5, -1), (-5.0, +1)])
def test_adaptive_alpha_moves_the_entropy_toward_target_zero(std_bias, direction):
    config = small_config(entropy="adaptive")
    state = sm.init_train_state(KEY, config, 2, 2)
    state.policy_params["std"][0]["b"] = jnp.full(2, std_bias)  # a wide (entropy > 0) or narrow (< 0) policy
    new_state, metrics = sm.update(state, random_batch(scale=1.0), KEY, config)
    assert np.sign(float(metrics["entropy"])) == -direction
    assert np.sign(float(new_state.log_alpha) - float(state.log_alpha)) == direction


@pytest.mark.parametrize("offset,direction", [(-1.0, -1), (+1.0, +1)])
def test_target_entropy_is_where_adaptive_alpha_turns(offset, direction):
    """The same policy and batch: α falls when its entropy is above --target-entropy and rises when below."""
    state = sm.init_train_state(KEY, small_config(entropy="adaptive"), 2, 2)
    batch = random_batch(scale=1.0)
    _, metrics = sm.update(state, batch, KEY, small_config(entropy="adaptive"))
    entropy = float(metrics["entropy"])
    new_state, _ = sm.update(state, batch, KEY, small_config(entropy="adaptive", target_entropy=entropy + offset))
    assert np.sign(float(new_state.log_alpha) - float(state.log_alpha)) == direction


def test_fixed_entropy_holds_alpha_at_one_and_charges_log_prob():
    config, off = small_config(entropy="fixed"), small_config()
    state = sm.init_train_state(KEY, config, 2, 2)
    batch = random_batch()
    new_state, metrics = sm.update(state, batch, KEY, config)
    assert float(metrics["alpha"]) == 1.0 and float(new_state.log_alpha) == 0.0
    # The same batch and key: the loss differs from α = 0 by exactly mean log π = -entropy.
    loss_fixed, aux = sm.actor_loss(state.policy_params, state.critic_params, state.log_alpha, batch, KEY, config)
    loss_off, _ = sm.actor_loss(state.policy_params, state.critic_params, state.log_alpha, batch, KEY, off)
    assert float(loss_fixed - loss_off) == pytest.approx(-float(aux["entropy"]), rel=1e-5)
    assert abs(float(aux["entropy"])) > 0.1


@pytest.mark.parametrize("mean_bias,saturated", [(0.0, 0.0), (7.0, 1.0), (-7.0, 1.0)])
def test_policy_saturation_counts_rows_whose_pre_tanh_mean_is_past_five(mean_bias, saturated):
    config = small_config()
    state = sm.init_train_state(KEY, config, 2, 2)
    mean_layer = state.policy_params["mean"][0]
    mean_layer["w"] = jnp.zeros_like(mean_layer["w"])  # the pre-tanh mean is 10·tanh(bias / 10) in every row
    mean_layer["b"] = jnp.array([mean_bias, 0.0])
    _, metrics = sm.actor_loss(state.policy_params, state.critic_params, state.log_alpha, random_batch(), KEY,
                               config)
    assert float(metrics["policy_saturation"]) == saturated


def critic_loss_before_and_after(config, updates):
    """The critic loss on one fixed batch before and after ``updates`` updates on it, and their last metrics."""
    state = sm.init_train_state(KEY, config, 2, 2)
    batch = random_batch()
    first = float(sm.critic_loss(state.critic_params, batch, config)[0])
    step = jax.jit(sm.update, static_argnames="config")
    for _ in range(updates):
        state, metrics = step(state, batch, KEY, config)
    return first, float(sm.critic_loss(state.critic_params, batch, config)[0]), metrics


def test_updates_on_one_batch_drive_the_critic_loss_down():
    first, last, _ = critic_loss_before_and_after(small_config(), 300)
    assert last < first - 1.0


def test_fused_train_steps_run_k_updates_on_sampled_batches():
    config = small_config()
    state = sm.init_train_state(KEY, config, 2, 2)
    losses = []

    def recorded_step(*args):  # SGCRL's step, its critic loss seen at each of the five updates
        state, metrics = sm.sgcrl_step(*args)
        jax.debug.callback(lambda loss: losses.append(float(loss)), metrics["critic_loss"], ordered=True)
        return state, metrics

    new_state, metrics = sm.train_steps(state, make_buffer(), KEY, config, 5, recorded_step)
    assert int(new_state.critic_opt_state[0].count) == 5
    assert set(metrics) >= {"critic_loss", "categorical_accuracy", "actor_loss", "entropy"}
    # The metrics are the mean over the five updates, each on its own batch: not the last update's.
    assert len(losses) == 5 and len(set(losses)) == 5
    assert float(metrics["critic_loss"]) == pytest.approx(np.mean(losses), rel=1e-6)


# -------------------------------------------------------------------------------------------- config, files


def test_config_defaults_are_the_papers():
    config = sm.make_config("paper")
    assert (config.batch_size, config.learning_rate, config.adam_eps, config.gamma) == (256, 3e-4, 1e-7, 0.99)
    assert (config.hidden, config.repr_dim, config.warmup_steps, config.buffer_steps) == ((256, 256), 64,
                                                                                          10_000, 1_000_000)
    assert config.updates_per_env_step == 1.0 and config.entropy == "off" and config.actor_goals == "mixed"


@pytest.mark.parametrize("field,value,message", [
    ("batch_size", 0, "batch_size must be a positive integer"),
    ("explore", "both", "explore must be one of single, multi"),
    ("critic", "mlp", "critic must be one of inner, monolithic"),
    ("gamma", 1.0, "gamma must be in"),
    ("task", "maze", "unknown task 'maze'"),
])
def test_config_validation_names_the_bad_field(field, value, message):
    with pytest.raises(ValueError, match=message):
        sm.make_config("paper", **{field: value})


def test_config_round_trips_through_json():
    config = small_config(explore="multi")
    assert sm.Config.from_json(config.to_json()) == config
    assert dataclasses.is_dataclass(config)


def test_checkpoint_round_trips_and_is_not_a_pickle(tmp_path):
    config = small_config()
    state = sm.init_train_state(KEY, config, 2, 2)
    rundir.save_checkpoints([tmp_path], [{"train_state": state}], [{"env_steps": 7}])
    template = sm.init_train_state(jax.random.key(1), config, 2, 2)
    restored, meta = rundir.load_checkpoint(tmp_path, {"train_state": template})
    assert meta == {"env_steps": 7}
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(restored["train_state"])):
        assert np.array_equal(a, b)
    with np.load(tmp_path / "checkpoint.npz", allow_pickle=False) as data:
        assert "['train_state'].critic_params['sa_encoder'][0]['w']" in data.files


def test_a_kill_between_a_groups_renames_leaves_checkpoints_resume_completes(tmp_path, monkeypatch):
    """Two seeds' checkpoints at step 1, then the second phase of step 2 cut short after the first rename (before
    its checkpoint.json): on resume both stand at step 2, their readable copies with them."""
    config = small_config()
    state = sm.init_train_state(KEY, config, 2, 2)
    dirs = [tmp_path / "seed0", tmp_path / "seed1"]
    for d in dirs:
        d.mkdir()

    def metas(steps):
        return [{"counters": {"env_steps": steps}, "seed": s} for s in range(2)]

    rundir.save_checkpoints(dirs, [{"train_state": state}] * 2, metas(1))
    renames = []

    def killed_after_one(source, target):
        if renames:
            raise KeyboardInterrupt
        renames.append(target)
        os.rename(source, target)

    monkeypatch.setattr(rundir.os, "replace", killed_after_one)
    with pytest.raises(KeyboardInterrupt):
        rundir.save_checkpoints(dirs, [{"train_state": state}] * 2, metas(2))
    monkeypatch.undo()
    standing = [rundir.checkpoint_meta(d / "checkpoint.npz")["counters"]["env_steps"] for d in dirs]
    assert standing == [2, 1] and json.loads((dirs[0] / "checkpoint.json").read_text())["counters"]["env_steps"] == 1
    rundir.complete_checkpoints(dirs)
    for d, meta in zip(dirs, metas(2)):
        assert rundir.read_checkpoint(d)[1] == meta and json.loads((d / "checkpoint.json").read_text()) == meta
    assert not (dirs[1] / "checkpoint.npz.tmp").exists()


def test_a_kill_in_the_first_phase_keeps_every_previous_checkpoint(tmp_path):
    """A new file complete for one seed only is not put in place: the group stays at its previous step."""
    tree = {"train_state": sm.init_train_state(KEY, small_config(), 2, 2)}
    dirs = [tmp_path / "seed0", tmp_path / "seed1", tmp_path / "scratch"]
    for d in dirs:
        d.mkdir()
    rundir.save_checkpoints(dirs[:2], [tree] * 2, [{"counters": {"env_steps": 1}}] * 2)
    rundir.save_checkpoints(dirs[2:], [tree], [{"counters": {"env_steps": 2}}])
    os.replace(dirs[2] / "checkpoint.npz", dirs[0] / "checkpoint.npz.tmp")  # seed 0's new file, never renamed
    rundir.complete_checkpoints(dirs[:2])
    assert [rundir.read_checkpoint(d)[1]["counters"]["env_steps"] for d in dirs[:2]] == [1, 1]


def test_checkpoint_of_another_network_size_is_refused(tmp_path):
    state = sm.init_train_state(KEY, small_config(), 2, 2)
    rundir.save_checkpoints([tmp_path], [{"train_state": state}], [{}])
    template = sm.init_train_state(KEY, small_config(hidden=(64, 64)), 2, 2)
    with pytest.raises(ValueError, match="has shape"):
        rundir.load_checkpoint(tmp_path, {"train_state": template})


def test_the_default_preset_is_the_one_the_readme_documents_and_benchmarks_measured():
    """Every value of PRESETS['default'] appears, in words, in the README's preset table (whose figures come
    from BENCHMARKS.md): a default changed without its measurement and its documentation fails here."""
    from pathlib import Path

    readme = (Path(__file__).parents[1] / "README.md").read_text()
    row = next(line for line in readme.splitlines() if line.startswith("| `default` |"))
    default, config = sm.PRESETS["default"], sm.make_config("default")
    words = {"hidden": f"{'-'.join(map(str, config.hidden))} networks",  # named even where it is the paper's
             "batch_size": f"batch {default['batch_size']}",
             "num_envs": f"{default['num_envs']} envs",
             "updates_per_env_step": f"{default['updates_per_env_step']:g} updates per env step",
             "entropy": {"adaptive": "adaptive α", "off": "α = 0", "fixed": "α = 1"}[default["entropy"]],
             "env_steps": f"{default['env_steps'] / 1e6:g}M env steps",
             "refresh_every": f"refresh every {default.get('refresh_every')} env steps",
             "warmup_steps": f"{default.get('warmup_steps', 0) / 1e3:g}k warm-up transitions",
             "target_entropy": f"target entropy {default.get('target_entropy', 0):g}",
             "repr_norm": "bounded critic (`--repr-norm`)" if default.get("repr_norm") else "unbounded critic",
             "actor_goals": f"actor goals `{default.get('actor_goals')}`"}
    assert set(default) <= set(words), set(default) - set(words)
    for name in {*default, "hidden"}:
        assert words[name] in row, (name, words[name])
