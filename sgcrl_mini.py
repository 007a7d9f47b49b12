"""Single-goal contrastive RL (SGCRL; Liu, Tang & Eysenbach, NeurIPS 2024), in plain JAX.

Read next to the paper (``single_goal_crl.tex``). The sections follow it:

1. ``Config``: the hyperparameters of ``tab:hyperparameters``, and the presets (in ``config.py``).
2. The episode buffer and geometric future goals (§Contrastive RL: "sampling a future state s_f = s_{t+Δ}").
3. The critic: the inner product φ(s, a)·ψ(g), and the monolithic Q(s, a, g) ablation (``fig:monolithic``);
   options, all off by default, bound it (repr_norm, layer_norm, energy) or deepen it (blocks).
4. The critic loss, Eq. ``eq:critic-loss``: InfoNCE over the B×B logits plus 0.01·logsumexp² (option infonce:
   its direction).
5. The actor and its loss, Eq. ``eq:actor-loss``.
6. One pure, jitted update of ``(state, batch, key)``; K of them fused with ``lax.scan``.
   6b. The baselines of ``fig:baselines``: SAC on the sparse success reward, and SAC + HER.
7. Alg. ``alg:ours``: collect with the single goal s*, update, evaluate on s*.

The one idea of the paper is in ``collect_episodes``: every exploration episode is commanded with the same
hard goal s*. That goal never enters a loss: the critic learns from future states of the agent's own episodes,
and the actor from those and from other rows' future states.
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
import optax

import rundir
import tasks
from config import PRESETS, Config, make_config  # noqa: F401  (sgcrl_mini.Config, .make_config, .PRESETS)

# ==============================================================================================================
# 2. The episode buffer and geometric future goals (SPEC §3)


class EpisodeBuffer(NamedTuple):
    """Whole episodes, FIFO. ``observations[e, k]`` is s_k of stored episode e, k = 0..T."""

    observations: jax.Array  # (capacity, T + 1, obs_dim)
    actions: jax.Array  # (capacity, T, action_dim)
    commanded_goals: jax.Array  # (capacity, goal_dim): the goal the episode was collected with
    size: jax.Array  # () int32: number of stored episodes
    insert_at: jax.Array  # () int32: slot of the next episode


class Batch(NamedTuple):
    state: jax.Array  # (B, obs_dim): s_t
    action: jax.Array  # (B, action_dim): a_t
    future_state: jax.Array  # (B, obs_dim): s_{t+Δ}, the positive goal of row i
    commanded_goal: jax.Array  # (B, goal_dim): the goal its episode was collected with


def init_buffer(capacity: int, episode_length: int, obs_dim: int, action_dim: int) -> EpisodeBuffer:
    return EpisodeBuffer(
        observations=jnp.zeros((capacity, episode_length + 1, obs_dim), jnp.float32),
        actions=jnp.zeros((capacity, episode_length, action_dim), jnp.float32),
        commanded_goals=jnp.zeros((capacity, obs_dim), jnp.float32),
        size=jnp.zeros((), jnp.int32),
        insert_at=jnp.zeros((), jnp.int32),
    )


@partial(jax.jit, donate_argnums=0)
def add_episodes(buffer: EpisodeBuffer, observations, actions, commanded_goals) -> EpisodeBuffer:
    """Store N whole episodes, overwriting the oldest when full. observations: (N, T+1, obs_dim)."""
    capacity = buffer.observations.shape[0]
    slots = (buffer.insert_at + jnp.arange(observations.shape[0])) % capacity
    return EpisodeBuffer(
        observations=buffer.observations.at[slots].set(observations),
        actions=buffer.actions.at[slots].set(actions),
        commanded_goals=buffer.commanded_goals.at[slots].set(commanded_goals),
        size=jnp.minimum(buffer.size + observations.shape[0], capacity),
        insert_at=(buffer.insert_at + observations.shape[0]) % capacity,
    )


def stored_episodes(buffer: EpisodeBuffer) -> EpisodeBuffer:
    """The buffer without its empty slots, as a checkpoint holds it: arrays of ``size`` episodes. The ring fills
    slots 0, 1, ... and overwrites only once full, so the stored episodes are always the first ``size`` slots."""
    size = int(buffer.size)
    return buffer._replace(observations=buffer.observations[:size], actions=buffer.actions[:size],
                           commanded_goals=buffer.commanded_goals[:size])


def restore_buffer(stored: EpisodeBuffer, empty: EpisodeBuffer) -> EpisodeBuffer:
    """Inverse of ``stored_episodes``: the stored episodes back in the first slots of ``empty``, a buffer of
    full capacity from ``init_buffer``, so that the empty slots are the same zeros as before."""
    size = stored.observations.shape[0]
    return EpisodeBuffer(
        observations=empty.observations.at[:size].set(stored.observations),
        actions=empty.actions.at[:size].set(stored.actions),
        commanded_goals=empty.commanded_goals.at[:size].set(stored.commanded_goals),
        size=stored.size,
        insert_at=stored.insert_at,
    )


def future_offsets(key: jax.Array, horizon: jax.Array, gamma: float) -> jax.Array:
    """Δ in {1, ..., horizon} with P(Δ = k) ∝ γ^k: strictly future, truncated at the episode end and
    renormalised (SPEC §3.2, §8 item 5). Inverse CDF of F(k) = (1 - γ^k) / (1 - γ^horizon). Same shape as
    ``horizon``."""
    u = jax.random.uniform(key, horizon.shape)
    total = 1.0 - gamma ** horizon.astype(jnp.float32)
    delta = jnp.floor(jnp.log1p(-u * total) / jnp.log(gamma)).astype(jnp.int32) + 1
    return jnp.clip(delta, 1, horizon)


def sample_batch(buffer: EpisodeBuffer, key: jax.Array, batch_size: int, gamma: float,
                 episode: jax.Array | None = None, t: jax.Array | None = None) -> Batch:
    """B rows (s_t, a_t, s_{t+Δ}), each from an independently drawn episode (SPEC §3.3 item 4), so that the
    other rows' future states are negatives drawn from the marginal over future states. ``episode`` and ``t``,
    both (B,), fix the rows' episodes and times instead of drawing them; Δ is always drawn."""
    key_episode, key_time, key_offset = jax.random.split(key, 3)
    episode_length = buffer.actions.shape[1]
    if episode is None:
        episode = jax.random.randint(key_episode, (batch_size,), 0, buffer.size)
        t = jax.random.randint(key_time, (batch_size,), 0, episode_length)
    future_t = t + future_offsets(key_offset, episode_length - t, gamma)
    return Batch(
        state=buffer.observations[episode, t],
        action=buffer.actions[episode, t],
        future_state=buffer.observations[episode, future_t],
        commanded_goal=buffer.commanded_goals[episode],
    )


# ==============================================================================================================
# 3. Networks: plain JAX MLPs (SPEC §4)

Params = dict[str, Any]


def glorot_uniform(key, fan_in, fan_out):
    limit = math.sqrt(6.0 / (fan_in + fan_out))
    return jax.random.uniform(key, (fan_in, fan_out), jnp.float32, -limit, limit)


def lecun_uniform(key, fan_in, fan_out):
    limit = math.sqrt(3.0 / fan_in)
    return jax.random.uniform(key, (fan_in, fan_out), jnp.float32, -limit, limit)


def init_mlp(key: jax.Array, sizes: list[int], init=glorot_uniform, normalise: bool = False,
             activate_final: bool = False) -> list[Params]:
    """Layers ``sizes[0] -> sizes[1] -> ...``, weights from ``init``, biases 0. With ``normalise`` each layer
    that :func:`mlp` activates (all but the last, or all with ``activate_final``) holds an empty "layer_norm"
    entry: the normalisation learns nothing, so the entry is how the params say that it is there."""
    keys = jax.random.split(key, len(sizes) - 1)
    layers = [{"w": init(k, n_in, n_out), "b": jnp.zeros(n_out)} for k, n_in, n_out in zip(keys, sizes, sizes[1:])]
    if normalise:
        for layer in layers if activate_final else layers[:-1]:
            layer["layer_norm"] = {}
    return layers


def dense(layer: Params, x: jax.Array) -> jax.Array:
    return x @ layer["w"] + layer["b"]


def layer_norm(x: jax.Array) -> jax.Array:
    """x standardised over its features (last axis), with no learned gain or bias; eps 1e-6 as flax's."""
    mean = jnp.mean(x, axis=-1, keepdims=True)
    return (x - mean) * jax.lax.rsqrt(jnp.var(x, axis=-1, keepdims=True) + 1e-6)


def mlp(layers: list[Params], x: jax.Array, activate_final: bool = False) -> jax.Array:
    for i, layer in enumerate(layers):
        x = dense(layer, x)
        if "layer_norm" in layer:  # JaxGCRL's use_ln: Dense -> LayerNorm -> activation
            x = layer_norm(x)
        if i < len(layers) - 1 or activate_final:
            x = jax.nn.relu(x)
    return x


# The residual networks of "1000 Layer Networks for Self-Supervised RL" (Wang et al. 2025, option ``blocks``):
# depth trains there because every block is normalised and bypassed by a skip connection.


def init_residual(key: jax.Array, in_dim: int, width: int, blocks: int, out_dim: int | None,
                  init=glorot_uniform) -> Params:
    """Dense(in_dim -> width), then ``blocks`` blocks of 4 Dense(width -> width), then a linear Dense(width ->
    out_dim), or no output layer where ``out_dim`` is None (the policy torso, whose heads are its outputs)."""
    key_input, key_blocks, key_output = jax.random.split(key, 3)
    params = {"input": init_mlp(key_input, [in_dim, width], init)[0],
              "blocks": [init_mlp(k, [width] * 5, init) for k in jax.random.split(key_blocks, blocks)]}
    if out_dim is not None:
        params["output"] = init_mlp(key_output, [width, out_dim], init)[0]
    return params


def residual_network(params: Params, x: jax.Array) -> jax.Array:
    """Every Dense but the output is followed by LayerNorm and Swish, the first one too (as the encoders of
    their train.py); x + block(x) around each block."""
    x = jax.nn.swish(layer_norm(dense(params["input"], x)))
    for block in params["blocks"]:
        skip = x
        for layer in block:
            x = jax.nn.swish(layer_norm(dense(layer, x)))
        x = x + skip
    return dense(params["output"], x) if "output" in params else x


def network(params: list[Params] | Params, x: jax.Array, activate_final: bool = False) -> jax.Array:
    """The network ``params`` hold: an MLP (a list of layers) or a residual network (a dict). ``activate_final``
    is the MLP's; a residual network without an output layer ends with its last block, activated already."""
    if isinstance(params, dict):
        return residual_network(params, x)
    return mlp(params, x, activate_final)


def init_network(key: jax.Array, config: Config, part: str, in_dim: int, out_dim: int | None,
                 init=glorot_uniform) -> list[Params] | Params:
    """One of φ, ψ, Q (``part`` 'critic') or the policy torso ('actor', ``out_dim`` None: its last hidden layer
    is its output): the residual network with ``config.blocks`` > 0, else the MLP of ``config.hidden``, with
    LayerNorm where ``config.layer_norm`` names the part."""
    if config.blocks > 0:
        return init_residual(key, in_dim, config.hidden[0], config.blocks, out_dim, init)
    normalise = config.layer_norm in (part, "both")
    if out_dim is None:
        return init_mlp(key, [in_dim, *config.hidden], init, normalise, activate_final=True)
    return init_mlp(key, [in_dim, *config.hidden, out_dim], init, normalise)


def init_critic(key: jax.Array, config: Config, obs_dim: int, action_dim: int) -> Params:
    """φ: (s, a) -> R^d and ψ: g -> R^d (inner), or Q: (s, a, g) -> R (monolithic); Glorot init. With
    ``repr_norm``, also the log-temperature s of the release's ``repr_norm_temp``."""
    key_sa, key_g = jax.random.split(key)
    if config.critic == "inner":
        params = {
            "sa_encoder": init_network(key_sa, config, "critic", obs_dim + action_dim, config.repr_dim),
            "g_encoder": init_network(key_g, config, "critic", obs_dim, config.repr_dim),
        }
        if config.repr_norm:
            params["log_temperature"] = jnp.zeros(())  # s = 0: the logits start as cosines, in [-1, 1]
        return params
    return {"q": init_q(key_sa, config, obs_dim, action_dim)}


def init_q(key: jax.Array, config: Config, obs_dim: int, action_dim: int) -> list[Params] | Params:
    """One network Q: concat(s, a, g) -> R, the monolithic critic and each of SAC's twin Q functions."""
    return init_network(key, config, "critic", 2 * obs_dim + action_dim, 1)


def q_value(q: list[Params] | Params, state, action, goal) -> jax.Array:
    """Q(s_i, a_i, g_i) of one network Q. (B,)."""
    return network(q, jnp.concatenate([state, action, goal], axis=-1))[:, 0]


def representations(params: Params, state, action, goal) -> tuple[jax.Array, jax.Array]:
    """φ(s_i, a_i) and ψ(g_i) of the inner critic, each (B, d). With ``repr_norm`` (the release's networks.py,
    ``repr_norm`` and ``repr_norm_temp``) both are unit vectors, and φ is then divided by exp(s)."""
    sa_repr = network(params["sa_encoder"], jnp.concatenate([state, action], axis=-1))
    g_repr = network(params["g_encoder"], goal)
    if "log_temperature" in params:
        sa_repr = sa_repr / jnp.linalg.norm(sa_repr, axis=-1, keepdims=True) / jnp.exp(params["log_temperature"])
        g_repr = g_repr / jnp.linalg.norm(g_repr, axis=-1, keepdims=True)
    return sa_repr, g_repr


def l2_distance(x: jax.Array, y: jax.Array) -> jax.Array:
    """‖x - y‖₂ over the last axis. The 1e-6 under the root (as JaxGCRL's) keeps the gradient finite at x = y."""
    return jnp.sqrt(jnp.sum((x - y) ** 2, axis=-1) + 1e-6)


def critic_logits(params: Params, state, action, goal, energy: str = "dot") -> jax.Array:
    """``logits[i, j] = f(s_i, a_i, g_j)`` for every row i and goal j, ``energy`` as ``Config.energy``. (B, B)."""
    if "q" in params:  # monolithic: B² forward rows (why the paper dropped to B = 32 for it)
        sa = jnp.concatenate([state, action], axis=-1)
        batch = state.shape[0]
        pairs = jnp.concatenate(
            [jnp.broadcast_to(sa[:, None], (batch, batch, sa.shape[-1])),
             jnp.broadcast_to(goal[None, :], (batch, batch, goal.shape[-1]))], axis=-1)
        return network(params["q"], pairs)[..., 0]
    sa_repr, g_repr = representations(params, state, action, goal)  # (B, d) each
    if energy == "neg-l2":
        return -l2_distance(sa_repr[:, None], g_repr[None, :])  # logits[i, j] = -‖φ(s_i, a_i) - ψ(g_j)‖
    return sa_repr @ g_repr.T  # logits[i, j] = φ(s_i, a_i)·ψ(g_j)


def critic_value(params: Params, state, action, goal, energy: str = "dot") -> jax.Array:
    """The diagonal ``f(s_i, a_i, g_i)`` alone, without the B×B matrix. (B,)."""
    if "q" in params:
        return q_value(params["q"], state, action, goal)
    sa_repr, g_repr = representations(params, state, action, goal)
    if energy == "neg-l2":
        return -l2_distance(sa_repr, g_repr)
    return jnp.sum(sa_repr * g_repr, axis=-1)


def init_policy(key: jax.Array, config: Config, obs_dim: int, action_dim: int) -> Params:
    """π(a | s, g): a torso on concat(s, g), activated after every hidden layer, then a tanh-Gaussian head;
    LeCun-uniform weights, zero biases (SPEC §4)."""
    key_torso, key_mean, key_std = jax.random.split(key, 3)
    width = config.hidden[0] if config.blocks > 0 else config.hidden[-1]
    return {
        "torso": init_network(key_torso, config, "actor", 2 * obs_dim, None, lecun_uniform),
        "mean": init_mlp(key_mean, [width, action_dim], lecun_uniform),
        "std": init_mlp(key_std, [width, action_dim], lecun_uniform),
    }


def policy_gaussian(params: Params, state, goal) -> tuple[jax.Array, jax.Array]:
    """Mean and std of the pre-tanh Gaussian: mean soft-clipped to ±10, std = softplus + 1e-6."""
    h = network(params["torso"], jnp.concatenate([state, goal], axis=-1), activate_final=True)
    mean = 10.0 * jnp.tanh(mlp(params["mean"], h) / 10.0)
    std = jax.nn.softplus(mlp(params["std"], h)) + 1e-6
    return mean, std


def sample_action(params: Params, state, goal, key) -> tuple[jax.Array, jax.Array]:
    """a = tanh(u), u ~ N(mean, std), reparameterised; returns (action, log π(a | s, g))."""
    mean, std = policy_gaussian(params, state, goal)
    noise = jax.random.normal(key, mean.shape, mean.dtype)
    u = mean + std * noise
    gaussian_log_prob = -0.5 * noise**2 - jnp.log(std) - 0.5 * jnp.log(2 * jnp.pi)
    # log |d tanh(u)/du| = log(1 - tanh(u)^2), written stably.
    log_det = 2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u))
    return jnp.tanh(u), jnp.sum(gaussian_log_prob - log_det, axis=-1)


def greedy_action(params: Params, state, goal) -> jax.Array:
    """The evaluation action: the mode tanh(mean) (SPEC §4)."""
    return jnp.tanh(policy_gaussian(params, state, goal)[0])


# ==============================================================================================================
# 4. The critic loss, Eq. (eq:critic-loss)


# The axes of the B×B logits that InfoNCE normalises over (``Config.infonce``): axis 1 = over the goals of each
# (s, a) row, as the release; axis 0 = over the (s, a) rows of each goal; 'symmetric' averages the two losses.
INFONCE_AXES = {"forward": (1,), "backward": (0,), "symmetric": (1, 0)}


def critic_loss(critic_params: Params, batch: Batch, config: Config) -> tuple[jax.Array, dict]:
    """mean_i [ -L_ii + LSE_i + 0.01·LSE_i² ] with LSE_i = logsumexp_j L_ij over goals (SPEC §5); or with LSE over
    the other axis, or the mean of both losses, as ``config.infonce`` says."""
    logits = critic_logits(critic_params, batch.state, batch.action, batch.future_state, config.energy)  # (B, B)
    logsumexps = [jax.nn.logsumexp(logits, axis=axis) for axis in INFONCE_AXES[config.infonce]]  # (B,) each
    positives = jnp.diag(logits)
    # One loss per direction; 'symmetric' is the mean of the two.
    loss = jnp.mean(jnp.stack([jnp.mean(-positives + logsumexp + config.logsumexp_coef * logsumexp**2)
                               for logsumexp in logsumexps]))
    batch_size = logits.shape[0]
    identity = jnp.eye(batch_size)
    metrics = {
        "critic_loss": loss,
        "categorical_accuracy": jnp.mean(jnp.argmax(logits, axis=1) == jnp.arange(batch_size)),
        "binary_accuracy": jnp.mean((logits > 0) == identity),
        "logits_pos": jnp.mean(positives),
        "logits_neg": jnp.sum(logits * (1 - identity)) / (batch_size * (batch_size - 1)),
        "logsumexp": jnp.mean(jnp.stack([jnp.mean(logsumexp**2) for logsumexp in logsumexps])),
    }
    return loss, metrics


# ==============================================================================================================
# 5. The actor loss, Eq. (eq:actor-loss)


def actor_goals(batch: Batch, config: Config) -> tuple[jax.Array, jax.Array]:
    """(states, goals) the actor is trained on.

    'mixed' (as released): 2B rows, [s; s] against [future goals; goals rolled by one row], so that row
    B + i is asked to reach g_{i-1}, another episode's future state. 'single' (the ablation of
    ``fig:ablations``): B rows, each with its episode's commanded goal s*."""
    if config.actor_goals == "single":
        return batch.state, batch.commanded_goal
    rolled = jnp.roll(batch.future_state, 1, axis=0)  # rolled[i] = g_{i-1}
    return (jnp.concatenate([batch.state, batch.state]),
            jnp.concatenate([batch.future_state, rolled]))


def actor_loss(policy_params: Params, critic_params: Params, log_alpha: jax.Array, batch: Batch,
               key: jax.Array, config: Config) -> tuple[jax.Array, dict]:
    """mean_k [ α·log π(a_k | s_k, g_k) - f(s_k, a_k, g_k) ], a_k ~ π(· | s_k, g_k) reparameterised.

    Only the diagonal of the critic is needed: each row is scored against its own goal."""
    states, goals = actor_goals(batch, config)
    actions, log_prob = sample_action(policy_params, states, goals, key)
    values = critic_value(critic_params, states, actions, goals, config.energy)
    alpha = 0.0 if config.entropy == "off" else jnp.exp(log_alpha)
    loss = jnp.mean(alpha * log_prob - values)
    return loss, {"actor_loss": loss, **policy_metrics(policy_params, states, goals, log_prob)}


def policy_metrics(policy_params: Params, states, goals, log_prob) -> dict:
    """Entropy (the estimate α adapts on), mean std, and saturation of the policy on the actor's rows."""
    mean, std = policy_gaussian(policy_params, states, goals)
    return {"entropy": -jnp.mean(log_prob), "policy_std": jnp.mean(std),
            # Rows whose pre-tanh mean is past 5 on some dimension: tanh' < 2e-4 there, so the actor's
            # gradient through the mean has all but vanished (with α = 0 the policy freezes; BENCHMARKS.md).
            "policy_saturation": jnp.mean(jnp.max(jnp.abs(mean), axis=-1) > 5.0)}


def alpha_loss(log_alpha: jax.Array, entropy: jax.Array, target_entropy: float) -> jax.Array:
    """α·(H - target): α shrinks while the entropy H is above target (adaptive option, SPEC §5)."""
    return jnp.exp(log_alpha) * jax.lax.stop_gradient(entropy - target_entropy)


# ==============================================================================================================
# 6. The update


class TrainState(NamedTuple):
    critic_params: Params  # SGCRL: φ and ψ (or the monolithic Q); SAC: the twin Q functions {"q1", "q2"}
    policy_params: Params
    log_alpha: jax.Array
    critic_opt_state: Any
    policy_opt_state: Any
    alpha_opt_state: Any
    target_critic_params: Params  # SAC's target networks; SGCRL has none ({})


def make_optimizer(config: Config) -> optax.GradientTransformation:
    return optax.adam(config.learning_rate, eps=config.adam_eps)


def init_train_state(key: jax.Array, config: Config, obs_dim: int, action_dim: int) -> TrainState:
    key_critic, key_policy = jax.random.split(key)
    optimizer = make_optimizer(config)
    if config.algo == "sgcrl":
        critic_params, target_critic_params = init_critic(key_critic, config, obs_dim, action_dim), {}
    else:
        key_q1, key_q2 = jax.random.split(key_critic)
        critic_params = {"q1": init_q(key_q1, config, obs_dim, action_dim),
                         "q2": init_q(key_q2, config, obs_dim, action_dim)}
        target_critic_params = critic_params
    policy_params = init_policy(key_policy, config, obs_dim, action_dim)
    log_alpha = jnp.zeros(())  # α = 1: where the adaptive option starts and the fixed option stays
    return TrainState(critic_params, policy_params, log_alpha, optimizer.init(critic_params),
                      optimizer.init(policy_params), optimizer.init(log_alpha), target_critic_params)


def update(state: TrainState, batch: Batch, key: jax.Array, config: Config) -> tuple[TrainState, dict]:
    """One SGD step on the critic and the actor (and α). The actor is scored by the pre-update critic."""
    critic_grads, critic_metrics = jax.grad(critic_loss, has_aux=True)(state.critic_params, batch, config)
    policy_grads, actor_metrics = jax.grad(actor_loss, has_aux=True)(
        state.policy_params, state.critic_params, state.log_alpha, batch, key, config)
    alpha_grad = None
    if config.entropy == "adaptive":
        alpha_grad = jax.grad(alpha_loss)(state.log_alpha, actor_metrics["entropy"], config.target_entropy)
    new_state = apply_gradients(state, config, critic_grads, policy_grads, alpha_grad)
    alpha = jnp.zeros(()) if config.entropy == "off" else jnp.exp(state.log_alpha)
    return new_state, {**critic_metrics, **actor_metrics, "alpha": alpha}


def apply_gradients(state: TrainState, config: Config, critic_grads: Params, policy_grads: Params,
                    alpha_grad: jax.Array | None) -> TrainState:
    """One Adam step each on the critic, the policy and (given its gradient) log α."""
    optimizer = make_optimizer(config)
    critic_updates, critic_opt_state = optimizer.update(critic_grads, state.critic_opt_state)
    policy_updates, policy_opt_state = optimizer.update(policy_grads, state.policy_opt_state)
    log_alpha, alpha_opt_state = state.log_alpha, state.alpha_opt_state
    if alpha_grad is not None:
        alpha_update, alpha_opt_state = optimizer.update(alpha_grad, state.alpha_opt_state)
        log_alpha = optax.apply_updates(state.log_alpha, alpha_update)
    return state._replace(
        critic_params=optax.apply_updates(state.critic_params, critic_updates),
        policy_params=optax.apply_updates(state.policy_params, policy_updates),
        log_alpha=log_alpha,
        critic_opt_state=critic_opt_state,
        policy_opt_state=policy_opt_state,
        alpha_opt_state=alpha_opt_state,
    )


@partial(jax.jit, static_argnames=("config", "num_updates"))
def train_steps(state: TrainState, buffer: EpisodeBuffer, key: jax.Array, config: Config,
                num_updates: int) -> tuple[TrainState, dict]:
    """``num_updates`` updates fused with ``lax.scan``, each on a fresh batch sampled inside the jit.
    Returns the new state and the metrics averaged over the updates."""

    episode_length = buffer.actions.shape[1]
    key, key_episode, key_shift = jax.random.split(key, 3)
    # batches="episodes": the release's transposed episode batches (SPEC §3.3). The call draws B episodes, each
    # at a random shift, and its updates walk through consecutive time steps of those same B episodes.
    episode = jax.random.randint(key_episode, (config.batch_size,), 0, buffer.size)
    shift = jax.random.randint(key_shift, (config.batch_size,), 0, episode_length)

    def one_update(state, inputs):
        key, k = inputs
        key_batch, key_update = jax.random.split(key)
        rows = (episode, (shift + k) % episode_length) if config.batches == "episodes" else (None, None)
        if config.algo != "sgcrl":
            return sac_update(state, sample_transitions(buffer, key_batch, config, *rows), key_update, config)
        batch = sample_batch(buffer, key_batch, config.batch_size, config.gamma, *rows)
        return update(state, batch, key_update, config)

    inputs = (jax.random.split(key, num_updates), jnp.arange(num_updates))
    state, metrics = jax.lax.scan(one_update, state, inputs)
    return state, jax.tree.map(jnp.mean, metrics)


policy_sample = jax.jit(lambda params, state, goal, key: sample_action(params, state, goal, key)[0])
policy_greedy = jax.jit(greedy_action)


# ==============================================================================================================
# 6b. The baselines of fig:baselines: SAC on the sparse success reward, and SAC + HER
#
# Not SGCRL: a reward-driven learner given what SGCRL does without, the 0/1 success reward of s* (paper,
# "Baselines"). The same buffer, policy network, optimiser, collection and evaluation; in place of the contrastive
# critic, twin Q functions Q(s, a, g) learned by TD with target networks (Haarnoja et al. 2018). 'sac-her'
# relabels the goal of a fraction ``her_ratio`` of the rows to a later state of their own episode (HER's
# "future" strategy, Andrychowicz et al. 2017), which is what makes the sparse reward ever fire off the goal.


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


# ==============================================================================================================
# 7. Algorithm 1: collect with the single goal s*, update, evaluate
#
# Training runs a *group* of seeds of one config at once: the train states, optimiser states, buffers and JAX
# keys carry a leading seed axis, and collection, updates and evaluation each run as one batched call over the
# group (``jax.vmap``). A single run is a group of one, through the same code.


class Episodes(NamedTuple):
    observations: np.ndarray  # (N, T + 1, obs_dim)
    actions: np.ndarray  # (N, T, action_dim)
    commanded_goals: np.ndarray  # (N, goal_dim)
    success: np.ndarray  # (N,) bool: reached the commanded goal at some step after an action
    single_goal_success: np.ndarray  # (N,) bool: reached s* (the same as success unless goals were sampled)
    min_distance: np.ndarray  # (N,) closest Euclidean distance to the commanded goal


def collect_episodes(envs: tasks.Envs, act: Callable[[np.ndarray, np.ndarray, int], np.ndarray],
                     multi_goal: bool, perturb: tuple[int, np.ndarray] | None = None,
                     frames: list | None = None) -> Episodes:
    """Run one episode in each env, stepping from Python; ``act(states, goals, t)`` gives the actions.

    This is the line of Alg. 1 that makes SGCRL: unless ``multi_goal``, every env is commanded with s*.
    ``perturb = (t, deltas)`` moves each env's object by ``deltas[i]`` just before step t; ``frames`` collects
    a rendered image of env 0 at every step."""
    states, goals = envs.reset(multi_goal=multi_goal)
    observations, actions = [states], []
    success = np.zeros(envs.num_envs, bool)
    single_goal_success = np.zeros(envs.num_envs, bool)
    min_distance = np.linalg.norm(goals - states, axis=-1)
    for t in range(envs.task.episode_length):
        if perturb is not None and perturb[0] == t:
            envs.perturb(perturb[1])
            states = envs.observe()
        if frames is not None:
            frames.append(envs.render())
        action = np.asarray(act(states, goals, t), dtype=np.float64)
        states, reached = envs.step(action)
        observations.append(states)
        actions.append(action)
        success |= reached
        single_goal_success |= envs.reached_single_goal(states)
        min_distance = np.minimum(min_distance, np.linalg.norm(goals - states, axis=-1))
    return Episodes(np.stack(observations, 1), np.stack(actions, 1), goals, success, single_goal_success,
                    min_distance)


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
    actions = jnp.zeros_like(states)
    for lag, params in enumerate(policies):
        group = np.arange(lag, num_envs, len(policies))
        sampled, _ = sample_action(params, states[group], goals[group], jax.random.fold_in(key, lag))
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
    return Episodes(observations, actions.transpose(1, 0, 2), goals, (distance[:, 1:] < radius).any(1),
                    (single_goal_distance[:, 1:] < radius).any(1), distance.min(1))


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
        if refresh is not None and len(envs) > 1:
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


def eval_metrics(task: tasks.Task, envs: tasks.Envs, episodes: Episodes) -> dict:
    """Success of evaluation episodes on s*, their closest approach, and where they ended (SPEC §6.1)."""
    final_cells = envs.cells(episodes.observations[:, -1])
    return {
        "eval/success": float(episodes.success.mean()),
        "eval/min_distance": float(episodes.min_distance.mean()),
        "eval/final_goal_distance_cells": finite_or_none(np.mean(task.goal_distance_cells()[final_cells])),
    }


def evaluate(policy_params: Params, task: tasks.Task, envs: tasks.Envs, **rollout) -> tuple[dict, np.ndarray]:
    """Success of one deterministic policy tanh(mean), commanded with s* (SPEC §6.1, §8 item 11), stepped from
    Python; ``rollout`` (perturbations, frames) goes to ``collect_episodes``. Returns the metrics and the
    states of the first episode, (T + 1, obs_dim). The training loop evaluates a group with
    ``collect_round(..., 'greedy')``, which gives the same episodes."""
    episodes = collect_episodes(envs, lambda s, g, t: policy_greedy(policy_params, s, g), multi_goal=False,
                                **rollout)
    return eval_metrics(task, envs, episodes), episodes.observations[0]


@partial(jax.jit, static_argnames=("config", "num_updates"))
def train_steps_group(state: TrainState, buffer: EpisodeBuffer, keys: jax.Array, config: Config,
                      num_updates: int) -> tuple[TrainState, dict]:
    """:func:`train_steps` for every seed of a group in one call (state, buffer and keys with a seed axis)."""
    return jax.vmap(lambda s, b, k: train_steps(s, b, k, config, num_updates))(state, buffer, keys)


add_episodes_group = jax.jit(jax.vmap(add_episodes), donate_argnums=0)
split_keys = jax.jit(jax.vmap(lambda key: tuple(jax.random.split(key))))  # (G,) keys -> two (G,) keys


# --------------------------------------------------------------------------------------------------------------
# The loop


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
        capacity = max(config.buffer_steps // (task.episode_length + 1), config.num_envs)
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
            # A checkpoint holds the stored episodes only; an older one, without their count, the whole buffer.
            stored = init_buffer(meta.get("stored_episodes", capacity), task.episode_length, task.obs_dim,
                                 task.action_dim)
            self.arrays = rundir.arrays_to_pytree(saved, {**self.arrays, "buffer": stored})
            self.arrays["buffer"] = restore_buffer(self.arrays["buffer"], empty_buffer)
            same_run(config, Config.from_json(meta["config"]))
            self.counters = Counters(**meta["counters"])
            for name, rng in self.rngs.items():
                rng.bit_generator.state = meta["rng_states"][name]
        rows = (self.counters.metrics_rows, self.counters.episode_rows) if resume else None
        self.logs = rundir.RunLogs(self.run_dir, config.to_json(), rows)
        self.visited = np.array(self.arrays.pop("visited"))
        self.eval_path = None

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

    def record_evaluation(self, episodes: Episodes, wall_s: float) -> None:
        counters = self.counters
        counters.last_eval = eval_metrics(self.task, self.eval_envs, episodes)
        counters.best_eval_success = max(counters.best_eval_success, counters.last_eval["eval/success"])
        self.eval_path = episodes.observations[0]
        self.logs.write_evaluation(self.metrics_row(wall_s), self.eval_path)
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
        }

    def checkpoint(self, arrays: dict, timings: dict, wall_s: float) -> None:
        self.logs.sync()
        self.counters.wall_s, self.counters.timings = wall_s, dict(timings)
        buffer = stored_episodes(arrays["buffer"])
        meta = {"config": self.config.to_json(), "counters": dataclasses.asdict(self.counters),
                "rng_states": {name: rng.bit_generator.state for name, rng in self.rngs.items()},
                "stored_episodes": int(buffer.size)}
        rundir.save_checkpoint(self.run_dir, {**arrays, "buffer": buffer, "visited": self.visited}, meta)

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
    ``summary["finished"] = False``."""
    config = group_config(configs)
    runs = [SeedRun(c, d, resume) for c, d in zip(configs, run_dirs)]
    try:
        return run_group(config, runs, on_progress, should_stop)
    finally:
        for run in runs:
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
            for name in ("observations", "actions", "commanded_goals")))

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
    if any(run.counters.env_steps != lead.env_steps for run in runs):
        raise ValueError("the checkpoints of a group stand at different env steps; resume its seeds one by one")
    learner = Learner(config, runs, shard_seeds(stack_seeds([run.arrays for run in runs])))
    for run in runs:
        del run.arrays
    envs, eval_envs = [run.envs for run in runs], [run.eval_envs for run in runs]
    multi_goal = config.explore == "multi"
    stretch = config.refresh_every or runs[0].task.episode_length  # env steps per env between updates
    timings = dict(lead.timings)
    start = time.perf_counter() - lead.wall_s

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
            clocked("evaluate", tick)
            tick = time.perf_counter()
            for run, episodes in zip(runs, evaluations):
                run.counters.next_eval += config.eval_every
                run.record_evaluation(episodes, time.perf_counter() - start)
            clocked("log", tick)

        stopping = should_stop()
        due = lead.env_steps >= lead.next_checkpoint
        if due or finished or stopping:
            tick = time.perf_counter()
            for g, run in enumerate(runs):
                if due:
                    run.counters.next_checkpoint += config.checkpoint_every
                run.checkpoint(learner.arrays(g), timings, time.perf_counter() - start)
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


def load_policy(run_dir: Path) -> tuple[Config, Params]:
    """The config and policy parameters of a finished or checkpointed run."""
    config = Config.from_json(rundir.read_json(Path(run_dir) / "config.json"))
    task = tasks.get_task(config.task)
    template = init_train_state(jax.random.key(0), config, task.obs_dim, task.action_dim)
    state, _ = rundir.load_checkpoint(Path(run_dir), {"train_state": template})
    return config, state["train_state"].policy_params


def finite_or_none(value: float) -> float | None:
    """JSON has no infinity: the distance to an unreachable goal is written as null."""
    return float(value) if np.isfinite(value) else None
