"""The baselines of fig:baselines: SAC on the sparse success reward and SAC + HER — the facts that define them
(the reward, the relabelling, the TD target, the target networks) and that they learn."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import baselines
import sgcrl_mini as sm
import training

KEY = jax.random.key(0)
EPISODES, T = 50, 10


def sac_config(algo="sac", **overrides):
    return sm.make_config("paper", **{"task": "open", "algo": algo, "hidden": (32, 32), "batch_size": 16,
                                      **overrides})


def labelled_buffer():
    """Observation k of episode e is (e, k) and its commanded goal (e, 5.5), so a sampled row says where it came
    from, and a goal that is a state of the episode (integer time) is told apart from the commanded one."""
    buffer = sm.init_buffer(EPISODES, T, 2, 2)
    e, k = np.meshgrid(np.arange(EPISODES), np.arange(T + 1), indexing="ij")
    observations = np.stack([e, k], -1).astype(np.float32)
    goals = np.stack([np.arange(EPISODES), np.full(EPISODES, 5.5)], -1).astype(np.float32)
    return sm.add_episodes(buffer, observations, observations[:, :-1], goals)


def sample(algo, batch_size=8192, **overrides):
    config = sac_config(algo, batch_size=batch_size, **overrides)
    return [np.asarray(x) for x in baselines.sample_transitions(labelled_buffer(), KEY, config)]


def test_sac_transitions_are_consecutive_states_of_one_episode_with_its_commanded_goal():
    state, action, next_state, goal, reward = sample("sac")
    assert np.array_equal(next_state[:, 0], state[:, 0]) and np.array_equal(next_state[:, 1], state[:, 1] + 1)
    assert np.array_equal(action, state)  # a_t is stored with s_t
    assert np.array_equal(goal[:, 0], state[:, 0]) and np.all(goal[:, 1] == 5.5)  # never relabelled
    assert set(np.unique(state[:, 1])) == set(range(T))


def test_the_sparse_reward_is_one_exactly_where_the_next_state_is_within_the_success_radius_of_the_goal():
    state, _, next_state, goal, reward = sample("sac")
    # The open room's success radius is 1: (e, t + 1) is within it of (e, 5.5) for t + 1 in {5, 6} only.
    assert set(np.unique(reward)) == {0.0, 1.0}
    np.testing.assert_array_equal(reward, np.isin(state[:, 1] + 1, [5, 6]).astype(np.float32))
    np.testing.assert_array_equal(reward, (np.linalg.norm(next_state - goal, axis=-1) < 1.0).astype(np.float32))


@pytest.mark.parametrize("ratio", [0.8, 0.3])
def test_her_relabels_her_ratio_of_the_goals_to_later_states_of_the_same_episode(ratio):
    state, _, next_state, goal, reward = sample("sac-her", her_ratio=ratio)
    relabelled = goal[:, 1] != 5.5
    assert relabelled.mean() == pytest.approx(ratio, abs=0.02)
    assert np.array_equal(goal[:, 0], state[:, 0])  # the row's own episode
    later = goal[:, 1] - state[:, 1]
    assert later[relabelled].min() == 1 and np.all(goal[relabelled, 1] <= T)
    # HER's "future": t' uniform over t+1..T, so from t = 0 every later time is as likely.
    from_start = goal[relabelled & (state[:, 1] == 0), 1]
    counts = np.bincount(from_start.astype(int), minlength=T + 1)[1:]
    assert counts.min() > 0.6 * counts.mean()
    # A goal relabelled to s_{t+1} is reached by the transition: reward 1.
    assert np.all(reward[relabelled & (later == 1)] == 1.0)


def numpy_mlp(layers, x):
    for i, layer in enumerate(layers):
        x = x @ np.asarray(layer["w"], np.float64) + np.asarray(layer["b"], np.float64)
        if i < len(layers) - 1:
            x = np.maximum(x, 0.0)
    return x[:, 0]


def test_the_td_target_is_the_soft_bellman_backup_through_the_target_networks():
    config = sac_config()
    state = baselines.init_train_state(KEY, config, 2, 2)
    # Target networks other than the online ones, so that using the wrong ones shows.
    target_params = baselines.init_train_state(jax.random.key(1), config, 2, 2).critic_params
    rng = np.random.default_rng(0)
    batch = baselines.Transitions(*(jnp.asarray(rng.uniform(0, 4, (16, 2)), jnp.float32) for _ in range(4)),
                                  reward=jnp.asarray(rng.integers(0, 2, 16), jnp.float32))
    alpha, key = 0.3, jax.random.key(7)
    target = np.asarray(baselines.td_target(target_params, state.policy_params, jnp.float32(alpha), batch, key, 0.99))

    next_action, log_prob = (np.asarray(x, np.float64) for x in
                             sm.sample_action(state.policy_params, batch.next_state, batch.goal, key))
    inputs = np.concatenate([np.asarray(batch.next_state), next_action, np.asarray(batch.goal)], axis=-1)
    next_q = np.minimum(numpy_mlp(target_params["q1"], inputs), numpy_mlp(target_params["q2"], inputs))
    expected = np.asarray(batch.reward) + 0.99 * (next_q - alpha * log_prob)
    np.testing.assert_allclose(target, expected, rtol=1e-5, atol=1e-5)


def test_an_update_moves_the_target_networks_tau_of_the_way_to_the_updated_q_functions():
    config = sac_config(tau=0.05)
    state = baselines.init_train_state(KEY, config, 2, 2)
    target = baselines.init_train_state(jax.random.key(1), config, 2, 2).critic_params
    state = state._replace(target_critic_params=target)
    batch = baselines.sample_transitions(labelled_buffer(), KEY, config)
    new, metrics = baselines.sac_update(state, batch, jax.random.key(2), config)
    # Its critic regressed on the TD target of the target networks, not the online ones.
    key_target, _ = jax.random.split(jax.random.key(2))
    target = baselines.td_target(state.target_critic_params, state.policy_params, jnp.exp(state.log_alpha), batch,
                                 key_target, config.gamma)
    assert float(metrics["td_target"]) == pytest.approx(float(jnp.mean(target)), rel=1e-6)
    for old_target, new_q, new_target in zip(*(jax.tree.leaves(p) for p in (
            state.target_critic_params, new.critic_params, new.target_critic_params))):
        np.testing.assert_allclose(new_target, 0.95 * old_target + 0.05 * new_q, rtol=1e-6, atol=1e-7)
    assert not np.allclose(jax.tree.leaves(new.critic_params)[0], jax.tree.leaves(state.critic_params)[0])
    # α adapts toward entropy -dim(A) = -2: it falls while the entropy is above that, rises while below.
    assert np.sign(float(new.log_alpha - state.log_alpha)) == -np.sign(float(metrics["entropy"]) + 2.0) != 0
    assert {"critic_loss", "actor_loss", "reward", "q", "td_target"} <= set(metrics)


def test_sac_and_sgcrl_options_that_do_not_go_together_are_refused():
    with pytest.raises(ValueError, match="critic and actor_goals choose SGCRL's"):
        sac_config(critic="monolithic")
    with pytest.raises(ValueError, match="her_ratio in"):
        sac_config("sac-her", her_ratio=1.5)
    with pytest.raises(ValueError, match="algo must be one of sgcrl, sac, sac-her; got 'td3'"):
        sac_config("td3")


def test_sac_her_learns_to_cross_the_open_room(tmp_path):
    config = sm.make_config("default", task="open", algo="sac-her", seed=1, env_steps=12_800, num_envs=16,
                            hidden=(64, 64), batch_size=64, warmup_steps=2_000, updates_per_env_step=0.25,
                            eval_every=800)
    summary = training.train(config, tmp_path)
    rows = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert rows[0]["updates"] == 0 and rows[0]["eval/success"] == 0.0  # the untrained policy does not reach it
    assert summary["final_eval_success"] >= 0.9 and rows[-2]["eval/success"] >= 0.9
    assert rows[-1]["train/reward"] > 0.3  # HER's relabelled goals make the sparse reward fire

