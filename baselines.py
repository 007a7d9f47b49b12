"""The baselines of ``fig:baselines``: SAC on the sparse success reward of s*, and SAC + HER.

Not SGCRL: a reward-driven learner given what SGCRL does without, the 0/1 success reward of s* (paper,
"Baselines"). It shares SGCRL's buffer, policy network, optimiser, collection and evaluation (``sgcrl_mini``);
in place of the contrastive critic it learns twin Q functions Q(s, a, g) by TD with target networks (Haarnoja
et al. 2018). 'sac-her' relabels the goal of a fraction ``her_ratio`` of the rows to a later state of their own
episode (HER's "future" strategy, Andrychowicz et al. 2017), which is what makes the sparse reward ever fire off
the goal. ``training.py`` picks this learner for ``--algo sac`` and ``--algo sac-her``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

import tasks
from config import Config
from sgcrl_mini import (EpisodeBuffer, Params, TrainState, alpha_loss, apply_gradients, init_policy, init_q,
                        new_train_state, policy_metrics, q_value, sample_action)


def init_train_state(key: jax.Array, config: Config, obs_dim: int, action_dim: int) -> TrainState:
    """Twin Q functions {"q1", "q2"}, their target copies and the policy, keyed as SGCRL's state is."""
    key_critic, key_policy = jax.random.split(key)
    key_q1, key_q2 = jax.random.split(key_critic)
    critic_params = {"q1": init_q(key_q1, config, obs_dim, action_dim),
                     "q2": init_q(key_q2, config, obs_dim, action_dim)}
    return new_train_state(critic_params, init_policy(key_policy, config, obs_dim, action_dim), config,
                           target_critic_params=critic_params)


class Transitions(NamedTuple):
    state: jax.Array  # (B, obs_dim): s_t
    action: jax.Array  # (B, action_dim): a_t
    next_state: jax.Array  # (B, obs_dim): s_{t+1}
    goal: jax.Array  # (B, goal_dim): the episode's commanded goal, or (HER) a later state of the episode
    reward: jax.Array  # (B,) 1.0 where s_{t+1} is within the task's success radius of the goal, else 0.0


def sample_transitions(buffer: EpisodeBuffer, key: jax.Array, config: Config, episode: jax.Array | None = None,
                       t: jax.Array | None = None) -> Transitions:
    """B transitions, each from an independently drawn episode and time (or the given ``episode`` and ``t``,
    as in :func:`sample_batch`). With 'sac-her' each row's goal is, with probability ``her_ratio``, the state
    s_{t'} at a time t' drawn uniformly from t+1..T of its episode; the reward is the task's success of s_{t+1}
    on the row's goal. No row is terminal: an episode ends only by its time limit."""
    key_episode, key_time, key_future, key_relabel = jax.random.split(key, 4)
    batch_size, episode_length = config.batch_size, buffer.actions.shape[1]
    if episode is None:
        episode = jax.random.randint(key_episode, (batch_size,), 0, buffer.size)
        t = jax.random.randint(key_time, (batch_size,), 0, episode_length)
    future_t = jax.random.randint(key_future, (batch_size,), t + 1, episode_length + 1)
    her_ratio = config.her_ratio if config.algo == "sac-her" else 0.0
    relabel = jax.random.uniform(key_relabel, (batch_size,)) < her_ratio
    goal = jnp.where(relabel[:, None], buffer.observations[episode, future_t], buffer.commanded_goals[episode])
    next_state = buffer.observations[episode, t + 1]
    reward = tasks.get_task(config.task).success(next_state, goal).astype(jnp.float32)
    return Transitions(buffer.observations[episode, t], buffer.actions[episode, t], next_state, goal, reward)


def twin_q(params: Params, state, action, goal) -> jax.Array:
    """min(Q1, Q2)(s, a, g), the pessimistic value of both TD targets and the actor. (B,)."""
    return jnp.minimum(q_value(params["q1"], state, action, goal), q_value(params["q2"], state, action, goal))


def td_target(target_params: Params, policy_params: Params, alpha: jax.Array, batch: Transitions,
              key: jax.Array, gamma: float) -> jax.Array:
    """y = r + γ (min_k Q̄_k(s', a', g) - α log π(a' | s', g)), a' ~ π(· | s', g): the soft Bellman target
    with the target networks Q̄, bootstrapped at every row. (B,)."""
    next_action, next_log_prob = sample_action(policy_params, batch.next_state, batch.goal, key)
    next_value = twin_q(target_params, batch.next_state, next_action, batch.goal) - alpha * next_log_prob
    return batch.reward + gamma * next_value


def sac_critic_loss(critic_params: Params, target: jax.Array, batch: Transitions) -> tuple[jax.Array, dict]:
    """½ mean over rows and both Q functions of (Q_k(s, a, g) - y)²."""
    q1 = q_value(critic_params["q1"], batch.state, batch.action, batch.goal)
    q2 = q_value(critic_params["q2"], batch.state, batch.action, batch.goal)
    loss = 0.5 * jnp.mean(jnp.stack([q1 - target, q2 - target]) ** 2)
    return loss, {"critic_loss": loss, "q": jnp.mean(q1), "td_target": jnp.mean(target),
                  "reward": jnp.mean(batch.reward)}


def sac_actor_loss(policy_params: Params, critic_params: Params, alpha: jax.Array, batch: Transitions,
                   key: jax.Array) -> tuple[jax.Array, dict]:
    """mean [ α log π(a | s, g) - min_k Q_k(s, a, g) ], a ~ π(· | s, g) reparameterised."""
    actions, log_prob = sample_action(policy_params, batch.state, batch.goal, key)
    loss = jnp.mean(alpha * log_prob - twin_q(critic_params, batch.state, actions, batch.goal))
    return loss, {"actor_loss": loss, **policy_metrics(policy_params, batch.state, batch.goal, log_prob)}


def sac_update(state: TrainState, batch: Transitions, key: jax.Array, config: Config) -> tuple[TrainState, dict]:
    """One SAC step: critic on the TD target, actor on the pre-update critic, α toward entropy -dim(A), then
    the target networks' EMA Q̄ <- (1 - τ) Q̄ + τ Q."""
    key_target, key_actor = jax.random.split(key)
    alpha = jnp.exp(state.log_alpha)
    target = jax.lax.stop_gradient(
        td_target(state.target_critic_params, state.policy_params, alpha, batch, key_target, config.gamma))
    critic_grads, critic_metrics = jax.grad(sac_critic_loss, has_aux=True)(state.critic_params, target, batch)
    policy_grads, actor_metrics = jax.grad(sac_actor_loss, has_aux=True)(
        state.policy_params, state.critic_params, alpha, batch, key_actor)
    action_dim = batch.action.shape[-1]
    alpha_grad = jax.grad(alpha_loss)(state.log_alpha, actor_metrics["entropy"], -float(action_dim))
    new_state = apply_gradients(state, config, critic_grads, policy_grads, alpha_grad)
    new_state = new_state._replace(target_critic_params=optax.incremental_update(
        new_state.critic_params, state.target_critic_params, config.tau))
    return new_state, {**critic_metrics, **actor_metrics, "alpha": alpha}


def sac_step(state: TrainState, buffer: EpisodeBuffer, key_batch: jax.Array, key_update: jax.Array,
             config: Config, episode_times: tuple) -> tuple[TrainState, dict]:
    """One SAC update on transitions drawn from the buffer (at ``episode_times``, as ``sgcrl_mini.sgcrl_step``):
    ``sgcrl_mini.train_steps``' step for a baseline."""
    return sac_update(state, sample_transitions(buffer, key_batch, config, *episode_times), key_update, config)
