"""Single-goal contrastive RL (SGCRL; Liu, Tang & Eysenbach, ICLR 2025), in plain JAX.

Read next to the paper (``single_goal_crl.tex``). The sections follow it:

1. ``Config``: the hyperparameters of ``tab:hyperparameters``, and the presets (in ``config.py``).
2. The episode buffer and geometric future goals (§Contrastive RL: "sampling a future state s_f = s_{t+Δ}").
3. The networks. The critic is the inner product φ(s, a)·ψ(g), or the monolithic Q(s, a, g) of the ablation
   (``fig:monolithic``); options, all off by default, bound it (repr_norm, layer_norm, energy) or deepen it
   (blocks). The actor π(a | s, g) is a tanh-Gaussian.
4. The critic loss, Eq. ``eq:critic-loss``: InfoNCE over the B×B logits plus 0.01·logsumexp² (option infonce:
   its direction).
5. The actor loss, Eq. ``eq:actor-loss``.
6. One pure, jitted update of ``(state, batch, key)``; K of them fused with ``lax.scan``.
7. Alg. ``alg:ours``: collect with the single goal s*, update, evaluate on s*.

This file is the paper, with the options above that bound or deepen its critic. The loop that runs Alg. 1 for a
group of seeds at once, with its logs, checkpoints and counters, is ``training.py``; the SAC and SAC + HER
baselines are ``baselines.py``.

The one idea of the paper is in ``collect_episodes``: every exploration episode is commanded with the same
hard goal s*. That goal never enters the paper's losses: the critic learns from future states of the agent's own
episodes, and the actor (its 'mixed' goals, as released) from those and from other rows' future states. The
``actor_goals='single'`` option (the default preset's) asks the actor for s* itself.
"""

from __future__ import annotations

import math
from functools import partial
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

import tasks
from config import PRESETS, Config, make_config  # noqa: F401  (sgcrl_mini.Config, .make_config, .PRESETS)

# ==============================================================================================================
# 2. The episode buffer and geometric future goals


class EpisodeBuffer(NamedTuple):
    """Whole episodes, FIFO. ``observations[e, k]`` is s_k of stored episode e, k = 0..T."""

    observations: jax.Array  # (capacity, T + 1, obs_dim)
    actions: jax.Array  # (capacity, T, action_dim)
    commanded_goals: jax.Array  # (capacity, obs_dim): the goal (a whole state) the episode was collected with
    single_goals: jax.Array  # (capacity, obs_dim): its s*, the same unless goals were sampled
    size: jax.Array  # () int32: number of stored episodes
    insert_at: jax.Array  # () int32: slot of the next episode


class Batch(NamedTuple):
    state: jax.Array  # (B, obs_dim): s_t
    action: jax.Array  # (B, action_dim): a_t
    future_state: jax.Array  # (B, obs_dim): s_{t+Δ}, the positive goal of row i
    commanded_goal: jax.Array  # (B, obs_dim): the goal its episode was collected with
    single_goal: jax.Array  # (B, obs_dim): its episode's s* (the evaluation goal)


def init_buffer(capacity: int, episode_length: int, obs_dim: int, action_dim: int) -> EpisodeBuffer:
    return EpisodeBuffer(
        observations=jnp.zeros((capacity, episode_length + 1, obs_dim), jnp.float32),
        actions=jnp.zeros((capacity, episode_length, action_dim), jnp.float32),
        commanded_goals=jnp.zeros((capacity, obs_dim), jnp.float32),
        single_goals=jnp.zeros((capacity, obs_dim), jnp.float32),
        size=jnp.zeros((), jnp.int32),
        insert_at=jnp.zeros((), jnp.int32),
    )


# The arrays an EpisodeBuffer (and Episodes) holds per episode, in the order add_episodes takes them.
EPISODE_ARRAYS = ("observations", "actions", "commanded_goals", "single_goals")


@partial(jax.jit, donate_argnums=0)
def add_episodes(buffer: EpisodeBuffer, observations, actions, commanded_goals, single_goals=None) -> EpisodeBuffer:
    """Store N whole episodes, overwriting the oldest when full. observations: (N, T+1, obs_dim). ``single_goals``
    (each episode's s*) are the commanded goals if left out, as they are under single-goal collection."""
    single_goals = commanded_goals if single_goals is None else single_goals
    new = dict(zip(EPISODE_ARRAYS, (observations, actions, commanded_goals, single_goals)))
    count, capacity = observations.shape[0], buffer.observations.shape[0]
    slots = (buffer.insert_at + jnp.arange(count)) % capacity
    return buffer._replace(**{name: getattr(buffer, name).at[slots].set(new[name]) for name in EPISODE_ARRAYS},
                           size=jnp.minimum(buffer.size + count, capacity),
                           insert_at=(buffer.insert_at + count) % capacity)


def stored_episodes(buffer: EpisodeBuffer) -> EpisodeBuffer:
    """The buffer without its empty slots, as a checkpoint holds it: arrays of ``size`` episodes. The ring fills
    slots 0, 1, ... and overwrites only once full, so the stored episodes are always the first ``size`` slots."""
    size = int(buffer.size)
    return buffer._replace(**{name: getattr(buffer, name)[:size] for name in EPISODE_ARRAYS})


def restore_buffer(stored: EpisodeBuffer, empty: EpisodeBuffer) -> EpisodeBuffer:
    """Inverse of ``stored_episodes``: the stored episodes back in the first slots of ``empty``, a buffer of
    full capacity from ``init_buffer``, so that the empty slots are the same zeros as before."""
    size = stored.observations.shape[0]
    return empty._replace(**{name: getattr(empty, name).at[:size].set(getattr(stored, name))
                             for name in EPISODE_ARRAYS}, size=stored.size, insert_at=stored.insert_at)


def future_offsets(key: jax.Array, horizon: jax.Array, gamma: float) -> jax.Array:
    """Δ in {1, ..., horizon} with P(Δ = k) ∝ γ^k: strictly future, truncated at the episode end and
    renormalised, as the release's sampler. Inverse CDF of F(k) = (1 - γ^k) / (1 - γ^horizon). Same shape as
    ``horizon``."""
    u = jax.random.uniform(key, horizon.shape)
    total = 1.0 - gamma ** horizon.astype(jnp.float32)
    delta = jnp.floor(jnp.log1p(-u * total) / jnp.log(gamma)).astype(jnp.int32) + 1
    return jnp.clip(delta, 1, horizon)


def sample_batch(buffer: EpisodeBuffer, key: jax.Array, batch_size: int, gamma: float,
                 episode: jax.Array | None = None, t: jax.Array | None = None) -> Batch:
    """B rows (s_t, a_t, s_{t+Δ}), each from an independently drawn episode, so that the other rows' future
    states are negatives drawn from the marginal over future states. ``episode`` and ``t``, both (B,), fix the
    rows' episodes and times instead of drawing them; Δ is always drawn."""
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
        single_goal=buffer.single_goals[episode],
    )


# ==============================================================================================================
# 3. Networks: plain JAX MLPs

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
    return sa_representation(params, state, action), goal_representation(params, goal)


def sa_representation(params: Params, state, action) -> jax.Array:
    """φ(s_i, a_i), (B, d): see ``representations``."""
    sa_repr = network(params["sa_encoder"], jnp.concatenate([state, action], axis=-1))
    if "log_temperature" in params:
        sa_repr = sa_repr / jnp.linalg.norm(sa_repr, axis=-1, keepdims=True) / jnp.exp(params["log_temperature"])
    return sa_repr


def goal_representation(params: Params, goal) -> jax.Array:
    """ψ(g_i), (B, d): see ``representations``."""
    g_repr = network(params["g_encoder"], goal)
    if "log_temperature" in params:
        g_repr = g_repr / jnp.linalg.norm(g_repr, axis=-1, keepdims=True)
    return g_repr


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


def critic_value(params: Params, state, action, goal, energy: str = "dot", goal_rows=None) -> jax.Array:
    """The diagonal ``f(s_i, a_i, g_i)`` alone, without the B×B matrix. (B,). Given ``goal_rows``, row i is
    scored against ``goal[goal_rows[i]]`` instead, and ψ is computed once per row of ``goal``."""
    if "q" in params:
        return q_value(params["q"], state, action, goal if goal_rows is None else goal[goal_rows])
    sa_repr, g_repr = representations(params, state, action, goal)
    if goal_rows is not None:
        g_repr = g_repr[goal_rows]
    if energy == "neg-l2":
        return -l2_distance(sa_repr, g_repr)
    return jnp.sum(sa_repr * g_repr, axis=-1)


def init_policy(key: jax.Array, config: Config, obs_dim: int, action_dim: int) -> Params:
    """π(a | s, g): a torso on concat(s, g), activated after every hidden layer, then a tanh-Gaussian head;
    LeCun-uniform weights, zero biases (the release's)."""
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
    """a = tanh(u), u ~ N(mean, std), reparameterised; returns (action, log π(a | s, g)), by the exact change
    of variables (the release clips a to ±0.999 first; docs/algorithm.md)."""
    mean, std = policy_gaussian(params, state, goal)
    noise = jax.random.normal(key, mean.shape, mean.dtype)
    u = mean + std * noise
    gaussian_log_prob = -0.5 * noise**2 - jnp.log(std) - 0.5 * jnp.log(2 * jnp.pi)
    # log |d tanh(u)/du| = log(1 - tanh(u)^2), written stably.
    log_det = 2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u))
    return jnp.tanh(u), jnp.sum(gaussian_log_prob - log_det, axis=-1)


def greedy_action(params: Params, state, goal) -> jax.Array:
    """The evaluation action: the mode tanh(mean)."""
    return jnp.tanh(policy_gaussian(params, state, goal)[0])


@partial(jax.jit, static_argnames="energy")
def goal_similarity(critic_params: Params, policy_params: Params, states, goal,
                    energy: str = "dot") -> tuple[jax.Array, jax.Array]:
    """How similar the critic finds each state to s*: f(c, π(c, s*), s*) with the greedy action, the implicit
    reward the actor climbs (Bastankhah et al. 2026, "Demystifying the mechanisms behind emergent exploration in
    goal-conditioned RL"), and, for the inner-product critic, the cosine of φ(c, π(c, s*)) and ψ(s*) (NaN for
    the monolithic one). ``states`` (N, obs_dim), ``goal`` (obs_dim,) -> two (N,)."""
    goals = jnp.broadcast_to(goal, states.shape)
    actions = greedy_action(policy_params, states, goals)
    value = critic_value(critic_params, states, actions, goals, energy)
    if "q" in critic_params:
        return value, jnp.full_like(value, jnp.nan)
    sa_repr, g_repr = representations(critic_params, states, actions, goals)  # (N, d) each
    cosine = jnp.sum(sa_repr * g_repr, axis=-1) / (jnp.linalg.norm(sa_repr, axis=-1) * jnp.linalg.norm(g_repr, axis=-1))
    return value, cosine


# ==============================================================================================================
# 4. The critic loss, Eq. (eq:critic-loss)


# The axes of the B×B logits that InfoNCE normalises over (``Config.infonce``): axis 1 = over the goals of each
# (s, a) row, as the release; axis 0 = over the (s, a) rows of each goal; 'symmetric' averages the two losses.
INFONCE_AXES = {"forward": (1,), "backward": (0,), "symmetric": (1, 0)}


def critic_loss(critic_params: Params, batch: Batch, config: Config) -> tuple[jax.Array, dict]:
    """mean_i [ -L_ii + LSE_i + 0.01·LSE_i² ] with LSE_i = logsumexp_j L_ij over goals, as released; or with LSE over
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


def actor_goals(batch: Batch, config: Config) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(states, goals, rows) the actor is trained on: its row k is asked to reach ``goals[rows[k]]`` from
    ``states[k]``.

    'mixed' (as released): 2B rows, [s; s] against [future goals; goals rolled by one row], so that row
    B + i is asked to reach g_{i-1}, another episode's future state. The rolled goals are the same B future
    states, so ``goals`` holds them once and ``rows`` = [0, ..., B-1; B-1, 0, ..., B-2]: ψ of the 2B goals
    is ψ of B goals, rolled. 'single' (the ablation of ``fig:ablations``): B rows, each with its episode's s*,
    "the one that is used for evaluation", which under multi-goal collection is not the goal it was commanded."""
    rows = jnp.arange(batch.state.shape[0])
    if config.actor_goals == "single":
        return batch.state, batch.single_goal, rows
    return (jnp.concatenate([batch.state, batch.state]), batch.future_state,
            jnp.concatenate([rows, jnp.roll(rows, 1)]))  # jnp.roll(rows, 1)[i] = i - 1


def actor_loss(policy_params: Params, critic_params: Params, log_alpha: jax.Array, batch: Batch,
               key: jax.Array, config: Config) -> tuple[jax.Array, dict]:
    """mean_k [ α·log π(a_k | s_k, g_k) - f(s_k, a_k, g_k) ], a_k ~ π(· | s_k, g_k) reparameterised.

    Only the diagonal of the critic is needed: each row is scored against its own goal."""
    states, goals, rows = actor_goals(batch, config)
    actions, log_prob = sample_action(policy_params, states, goals[rows], key)
    values = critic_value(critic_params, states, actions, goals, config.energy, rows)
    loss = jnp.mean(entropy_coefficient(log_alpha, config) * log_prob - values)
    return loss, {"actor_loss": loss, **policy_metrics(policy_params, states, goals[rows], log_prob)}


def policy_metrics(policy_params: Params, states, goals, log_prob) -> dict:
    """Entropy (the estimate α adapts on), mean std, and saturation of the policy on the actor's rows."""
    mean, std = policy_gaussian(policy_params, states, goals)
    return {"entropy": -jnp.mean(log_prob), "policy_std": jnp.mean(std),
            # Rows whose pre-tanh mean is past 5 on some dimension: tanh' < 2e-4 there, so the actor's
            # gradient through the mean has all but vanished (with α = 0 the policy freezes; BENCHMARKS.md).
            "policy_saturation": jnp.mean(jnp.max(jnp.abs(mean), axis=-1) > 5.0)}


def entropy_coefficient(log_alpha: jax.Array, config: Config) -> jax.Array:
    """α: 0 with ``entropy='off'`` (as released), else exp(log α) (1 for 'fixed', learnt for 'adaptive')."""
    return jnp.zeros(()) if config.entropy == "off" else jnp.exp(log_alpha)


def alpha_loss(log_alpha: jax.Array, entropy: jax.Array, target_entropy: float) -> jax.Array:
    """α·(H - target): α shrinks while the entropy H is above target (the adaptive option). H is estimated on
    the actor's own rows (the release draws fresh actions on the batch's rows; docs/algorithm.md)."""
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
    return new_train_state(init_critic(key_critic, config, obs_dim, action_dim),
                           init_policy(key_policy, config, obs_dim, action_dim), config)


def new_train_state(critic_params: Params, policy_params: Params, config: Config,
                    target_critic_params: Params | None = None) -> TrainState:
    """Fresh optimiser states around freshly initialised networks."""
    optimizer = make_optimizer(config)
    log_alpha = jnp.zeros(())  # α = 1: where the adaptive option starts and the fixed option stays
    return TrainState(critic_params, policy_params, log_alpha, optimizer.init(critic_params),
                      optimizer.init(policy_params), optimizer.init(log_alpha), target_critic_params or {})


def update(state: TrainState, batch: Batch, key: jax.Array, config: Config) -> tuple[TrainState, dict]:
    """One SGD step on the critic and the actor (and α). The actor is scored by the pre-update critic, held
    fixed by ``stop_gradient``: one gradient of the sum of the two losses is each loss's own gradient, and
    with the 'mixed' actor goals (the future states) lets XLA compute ψ of those goals once for both."""

    def losses(critic_params, policy_params):
        critic, critic_metrics = critic_loss(critic_params, batch, config)
        actor, actor_metrics = actor_loss(policy_params, jax.lax.stop_gradient(critic_params), state.log_alpha,
                                          batch, key, config)
        return critic + actor, {**critic_metrics, **actor_metrics}

    (critic_grads, policy_grads), metrics = jax.grad(losses, argnums=(0, 1), has_aux=True)(
        state.critic_params, state.policy_params)
    alpha_grad = None
    if config.entropy == "adaptive":
        alpha_grad = jax.grad(alpha_loss)(state.log_alpha, metrics["entropy"], config.target_entropy)
    new_state = apply_gradients(state, config, critic_grads, policy_grads, alpha_grad)
    return new_state, {**metrics, "alpha": entropy_coefficient(state.log_alpha, config)}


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


def sgcrl_step(state: TrainState, buffer: EpisodeBuffer, key_batch: jax.Array, key_update: jax.Array,
               config: Config, episode_times: tuple) -> tuple[TrainState, dict]:
    """One SGCRL update on a batch of future goals drawn from the buffer: at the rows' given ``episode_times``
    = (episode, t), or drawn afresh for (None, None)."""
    batch = sample_batch(buffer, key_batch, config.batch_size, config.gamma, *episode_times)
    return update(state, batch, key_update, config)


@partial(jax.jit, static_argnames=("config", "num_updates", "step"))
def train_steps(state: TrainState, buffer: EpisodeBuffer, key: jax.Array, config: Config,
                num_updates: int, step: Callable = sgcrl_step) -> tuple[TrainState, dict]:
    """``num_updates`` updates fused with ``lax.scan``, each on a fresh batch sampled inside the jit; ``step``
    is the learner's (SGCRL's, or a baseline's: ``baselines.sac_step``). Returns the new state and the metrics
    averaged over the updates."""

    episode_length = buffer.actions.shape[1]
    key, key_episode, key_shift = jax.random.split(key, 3)
    # batches="episodes": the release's transposed episode batches. The call draws B episodes, each
    # at a random shift, and its updates walk through consecutive time steps of those same B episodes
    # (with iid batches the two draws are unused, and XLA drops them).
    episode = jax.random.randint(key_episode, (config.batch_size,), 0, buffer.size)
    shift = jax.random.randint(key_shift, (config.batch_size,), 0, episode_length)

    def one_update(state, inputs):
        key, update_index = inputs
        key_batch, key_update = jax.random.split(key)
        episode_times = ((episode, (shift + update_index) % episode_length) if config.batches == "episodes"
                         else (None, None))
        return step(state, buffer, key_batch, key_update, config, episode_times)

    inputs = (jax.random.split(key, num_updates), jnp.arange(num_updates))
    state, metrics = jax.lax.scan(one_update, state, inputs)
    return state, jax.tree.map(jnp.mean, metrics)


policy_sample = jax.jit(lambda params, state, goal, key: sample_action(params, state, goal, key)[0])
policy_greedy = jax.jit(greedy_action)


# ==============================================================================================================
# 7. Algorithm 1: collect with the single goal s*, update, evaluate
#
# Each round of Alg. 1 collects one episode per env commanded with s* (``collect_episodes``), adds it to the
# buffer (``add_episodes``), pays the new env steps' updates (``train_steps``), and now and then evaluates the
# greedy policy on s* (``evaluate``). ``training.py`` runs these rounds for a group of seeds at once, with
# the maze's episodes rolled out inside one jit; a test checks they are the episodes of the loop below.


class Episodes(NamedTuple):
    observations: np.ndarray  # (N, T + 1, obs_dim)
    actions: np.ndarray  # (N, T, action_dim)
    commanded_goals: np.ndarray  # (N, obs_dim)
    single_goals: np.ndarray  # (N, obs_dim): each episode's s* (its commanded goal unless goals were sampled)
    success: np.ndarray  # (N,) bool: reached the commanded goal at some step after an action
    single_goal_success: np.ndarray  # (N,) bool: reached s* (the same as success unless goals were sampled)
    min_distance: np.ndarray  # (N,) closest Euclidean distance to the commanded goal


def collect_episodes(envs: tasks.Envs, act: Callable[[np.ndarray, np.ndarray, int], np.ndarray],
                     multi_goal: bool, perturb: tuple[int, np.ndarray] | None = None,
                     frames: list | None = None) -> Episodes:
    """Run one episode in each env, stepping from Python; ``act(states, goals, t)`` gives the actions.

    This is the line of Alg. 1 that makes SGCRL: unless ``multi_goal``, every env is commanded with s*.
    ``perturb = (t, deltas)`` moves each env's object by ``deltas[i]`` just before step t; ``frames`` collects
    a rendered image of env 0 at every state, the last one included (T + 1)."""
    states, goals = envs.reset(multi_goal=multi_goal)
    single_goals = envs.single_goals.copy()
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
    if frames is not None:
        frames.append(envs.render())
    return Episodes(np.stack(observations, 1), np.stack(actions, 1), goals, single_goals, success,
                    single_goal_success, min_distance)


def eval_metrics(task: tasks.Task, envs: tasks.Envs, episodes: Episodes) -> dict:
    """Success of evaluation episodes on s*, their closest approach, and where they ended."""
    final_cells = envs.cells(episodes.observations[:, -1])
    return {
        "eval/success": float(episodes.success.mean()),
        "eval/min_distance": float(episodes.min_distance.mean()),
        "eval/final_goal_distance_cells": finite_or_none(np.mean(task.goal_distance_cells()[final_cells])),
    }


def evaluate(policy_params: Params, task: tasks.Task, envs: tasks.Envs, **rollout) -> tuple[dict, Episodes]:
    """Success of one deterministic policy tanh(mean), commanded with s*, stepped from
    Python; ``rollout`` (perturbations, frames) goes to ``collect_episodes``. Returns the metrics and the
    episodes (their ``success`` per episode, their states ``observations``, (N, T + 1, obs_dim)). The training
    loop evaluates a group with ``collect_round(..., 'greedy')``, which gives the same episodes."""
    episodes = collect_episodes(envs, lambda s, g, t: policy_greedy(policy_params, s, g), multi_goal=False,
                                **rollout)
    return eval_metrics(task, envs, episodes), episodes


def finite_or_none(value: float) -> float | None:
    """JSON has no infinity: the distance to an unreachable goal is written as null."""
    return float(value) if np.isfinite(value) else None
