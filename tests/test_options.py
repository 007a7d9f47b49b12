"""The critic and network options that are not the paper's (``Config`` repr_norm, layer_norm, energy, infonce,
blocks): each does what its help string says, and with all of them off the networks and losses are the paper's."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from test_sgcrl import critic_loss_before_and_after, random_batch, small_config

import rundir
import sgcrl_mini as sm

KEY = jax.random.key(0)


def encoded(params, batch):
    """φ(s_i, a_i) and ψ(g_i) of the inner critic, straight from its two networks (before any repr_norm)."""
    sa = sm.network(params["sa_encoder"], jnp.concatenate([batch.state, batch.action], -1))
    return np.asarray(sa, np.float64), np.asarray(sm.network(params["g_encoder"], batch.future_state), np.float64)


# -------------------------------------------------------------------------------------------- all off


def reference_mlp_params(key, sizes, init):
    keys = jax.random.split(key, len(sizes) - 1)
    return [{"w": init(k, n_in, n_out), "b": jnp.zeros(n_out)} for k, n_in, n_out in zip(keys, sizes, sizes[1:])]


def reference_mlp(layers, x, activate_final=False):
    for i, layer in enumerate(layers):
        x = x @ layer["w"] + layer["b"]
        if i < len(layers) - 1 or activate_final:
            x = jax.nn.relu(x)
    return x


def reference_params(key, config, obs_dim, action_dim):
    """The critic and policy params as the code before the options made them (init_train_state's key splits)."""
    key_critic, key_policy = jax.random.split(key)
    key_sa, key_g = jax.random.split(key_critic)
    hidden = list(config.hidden)
    critic = {"sa_encoder": reference_mlp_params(key_sa, [obs_dim + action_dim, *hidden, config.repr_dim],
                                                 sm.glorot_uniform),
              "g_encoder": reference_mlp_params(key_g, [obs_dim, *hidden, config.repr_dim], sm.glorot_uniform)}
    key_torso, key_mean, key_std = jax.random.split(key_policy, 3)
    policy = {"torso": reference_mlp_params(key_torso, [2 * obs_dim, *hidden], sm.lecun_uniform),
              "mean": reference_mlp_params(key_mean, [hidden[-1], action_dim], sm.lecun_uniform),
              "std": reference_mlp_params(key_std, [hidden[-1], action_dim], sm.lecun_uniform)}
    return critic, policy


def reference_critic_loss(critic, batch, config):
    sa = reference_mlp(critic["sa_encoder"], jnp.concatenate([batch.state, batch.action], axis=-1))
    logits = sa @ reference_mlp(critic["g_encoder"], batch.future_state).T
    logsumexp = jax.nn.logsumexp(logits, axis=1)
    return jnp.mean(-jnp.diag(logits) + logsumexp + config.logsumexp_coef * logsumexp**2)


def reference_actor_loss(policy, critic, batch, key):
    """α = 0 ('entropy off'), mixed goals: the released actor loss."""
    states = jnp.concatenate([batch.state, batch.state])
    goals = jnp.concatenate([batch.future_state, jnp.roll(batch.future_state, 1, axis=0)])
    h = reference_mlp(policy["torso"], jnp.concatenate([states, goals], axis=-1), activate_final=True)
    mean = 10.0 * jnp.tanh(reference_mlp(policy["mean"], h) / 10.0)
    std = jax.nn.softplus(reference_mlp(policy["std"], h)) + 1e-6
    actions = jnp.tanh(mean + std * jax.random.normal(key, mean.shape, mean.dtype))
    sa = reference_mlp(critic["sa_encoder"], jnp.concatenate([states, actions], axis=-1))
    return jnp.mean(0.0 - jnp.sum(sa * reference_mlp(critic["g_encoder"], goals), axis=-1))


def test_all_options_off_give_the_parameter_pytree_of_the_plain_networks():
    config = small_config()
    state = sm.init_train_state(KEY, config, 2, 2)
    for ours, reference in zip((state.critic_params, state.policy_params), reference_params(KEY, config, 2, 2)):
        assert jax.tree.structure(ours) == jax.tree.structure(reference)
        for a, b in zip(jax.tree.leaves(ours), jax.tree.leaves(reference)):
            assert np.array_equal(a, b)


def test_all_options_off_give_one_updates_losses_and_gradients_bit_for_bit():
    config = small_config()
    state = sm.init_train_state(KEY, config, 2, 2)
    batch = random_batch()
    critic, policy = reference_params(KEY, config, 2, 2)
    _, metrics = sm.update(state, batch, KEY, config)
    assert float(metrics["critic_loss"]) == float(reference_critic_loss(critic, batch, config))
    assert float(metrics["actor_loss"]) == float(reference_actor_loss(policy, critic, batch, KEY))
    ours = jax.grad(lambda p: sm.critic_loss(p, batch, config)[0])(state.critic_params)
    for a, b in zip(jax.tree.leaves(ours), jax.tree.leaves(jax.grad(reference_critic_loss)(critic, batch, config))):
        assert np.array_equal(a, b)
    # The update's new policy is one step of the paper's Adam (3e-4, eps 1e-7) on the released actor loss's
    # gradient, reparameterised through the sampled action: a stop_gradient on it would leave the loss as is.
    ours = jax.grad(lambda p: sm.actor_loss(p, state.critic_params, state.log_alpha, batch, KEY, config)[0])
    reference = jax.grad(reference_actor_loss)(policy, critic, batch, KEY)
    for a, b in zip(jax.tree.leaves(ours(state.policy_params)), jax.tree.leaves(reference)):
        assert np.allclose(a, b, rtol=1e-5, atol=1e-7)
    new_state, _ = sm.update(state, batch, KEY, config)
    adam = optax.adam(3e-4, eps=1e-7)
    steps, _ = adam.update(reference, adam.init(policy))
    expected = optax.apply_updates(policy, steps)
    assert jax.tree.structure(new_state.policy_params) == jax.tree.structure(expected)
    for a, b in zip(jax.tree.leaves(new_state.policy_params), jax.tree.leaves(expected)):
        assert np.allclose(a, b, rtol=0, atol=1e-7)
    assert not np.allclose(jax.tree.leaves(new_state.policy_params)[0], jax.tree.leaves(policy)[0], atol=1e-5)
    # and the new critic is the same Adam step on the released critic loss's gradient
    steps, _ = adam.update(jax.grad(reference_critic_loss)(critic, batch, config), adam.init(critic))
    for a, b in zip(jax.tree.leaves(new_state.critic_params), jax.tree.leaves(optax.apply_updates(critic, steps))):
        assert np.allclose(a, b, rtol=0, atol=1e-7)


# -------------------------------------------------------------------------------------------- repr_norm


def test_repr_norm_logits_at_init_are_the_cosines_of_phi_and_psi():
    config = small_config(repr_norm=True)
    params = sm.init_critic(KEY, config, 2, 2)
    batch = random_batch()
    logits = np.asarray(sm.critic_logits(params, batch.state, batch.action, batch.future_state))
    sa, g = encoded(params, batch)
    cosines = (sa @ g.T) / np.outer(np.linalg.norm(sa, axis=1), np.linalg.norm(g, axis=1))
    assert np.allclose(logits, cosines, atol=1e-6)
    assert np.abs(logits).max() <= 1 + 1e-6 and np.ptp(logits) > 0.1
    diag = sm.critic_value(params, batch.state, batch.action, batch.future_state)
    assert np.allclose(diag, np.diag(logits), atol=1e-6)


def test_repr_norm_divides_the_logits_by_the_learned_temperature():
    config = small_config(repr_norm=True)
    params = sm.init_critic(KEY, config, 2, 2)
    batch = random_batch()
    at_one = sm.critic_logits(params, batch.state, batch.action, batch.future_state)
    params["log_temperature"] = jnp.log(jnp.float32(0.1))
    assert np.allclose(sm.critic_logits(params, batch.state, batch.action, batch.future_state), 10 * at_one,
                       atol=1e-5)


def test_repr_norm_temperature_is_a_critic_param_that_the_critic_optimiser_trains():
    assert "log_temperature" not in sm.init_critic(KEY, small_config(), 2, 2)
    config = small_config(repr_norm=True)
    state = sm.init_train_state(KEY, config, 2, 2)
    assert float(state.critic_params["log_temperature"]) == 0.0
    grads = jax.grad(lambda p: sm.critic_loss(p, random_batch(), config)[0])(state.critic_params)
    assert abs(float(grads["log_temperature"])) > 1e-3
    new_state, _ = sm.update(state, random_batch(), KEY, config)
    assert float(new_state.critic_params["log_temperature"]) != 0.0


def test_a_checkpoint_with_repr_norm_keeps_the_temperature(tmp_path):
    config = small_config(repr_norm=True)
    state = sm.init_train_state(KEY, config, 2, 2)
    state = state._replace(critic_params={**state.critic_params, "log_temperature": jnp.float32(0.25)})
    rundir.save_checkpoints([tmp_path], [{"train_state": state}], [{}])
    template = sm.init_train_state(jax.random.key(1), config, 2, 2)
    restored, _ = rundir.load_checkpoint(tmp_path, {"train_state": template})
    assert float(restored["train_state"].critic_params["log_temperature"]) == 0.25
    with np.load(tmp_path / "checkpoint.npz", allow_pickle=False) as data:
        assert "['train_state'].critic_params['log_temperature']" in data.files


# -------------------------------------------------------------------------------------------- layer_norm


def test_layer_norm_gives_each_row_zero_mean_and_unit_variance():
    x = jax.random.normal(KEY, (5, 32)) * 7.0 + 3.0
    normalised = np.asarray(sm.layer_norm(x))
    assert np.allclose(normalised.mean(axis=1), 0, atol=1e-5)
    assert np.allclose(normalised.var(axis=1), 1, atol=1e-4)


def test_layer_norm_comes_before_every_hidden_relu_and_not_after_the_output():
    layers = sm.init_mlp(KEY, [3, 8, 8, 4], normalise=True)
    x = np.asarray(jax.random.normal(jax.random.key(1), (6, 3)), np.float64)

    def standardise(h):  # by hand: zero mean, unit variance per row
        return (h - h.mean(axis=1, keepdims=True)) / np.sqrt(h.var(axis=1, keepdims=True) + 1e-6)

    w = [np.asarray(layer["w"], np.float64) for layer in layers]  # biases are 0 at init
    h = np.maximum(standardise(x @ w[0]), 0)
    h = np.maximum(standardise(h @ w[1]), 0)
    expected = h @ w[2]
    assert np.allclose(sm.mlp(layers, jnp.asarray(x, jnp.float32)), expected, atol=1e-4)
    assert ["layer_norm" in layer for layer in layers] == [True, True, False]


@pytest.mark.parametrize("part,critic_normalised,actor_normalised",
                         [("none", False, False), ("critic", True, False), ("actor", False, True),
                          ("both", True, True)])
def test_layer_norm_goes_into_the_networks_it_names(part, critic_normalised, actor_normalised):
    config = small_config(layer_norm=part)
    state = sm.init_train_state(KEY, config, 2, 2)
    critic, policy = state.critic_params, state.policy_params
    for encoder in ("sa_encoder", "g_encoder"):
        assert ["layer_norm" in layer for layer in critic[encoder]] == [critic_normalised] * 2 + [False]
    # The torso's last layer is hidden too (the heads are the policy's outputs); the heads are never normalised.
    assert ["layer_norm" in layer for layer in policy["torso"]] == [actor_normalised] * 2
    assert not any("layer_norm" in layer for layer in policy["mean"] + policy["std"])


def test_layer_norm_reaches_the_monolithic_q():
    params = sm.init_critic(KEY, small_config(critic="monolithic", layer_norm="critic"), 2, 2)
    assert ["layer_norm" in layer for layer in params["q"]] == [True, True, False]


# -------------------------------------------------------------------------------------------- energy


def test_neg_l2_logits_are_minus_the_distance_of_phi_and_psi():
    config = small_config(energy="neg-l2")
    params = sm.init_critic(KEY, config, 2, 2)
    batch = random_batch()
    logits = np.asarray(sm.critic_logits(params, batch.state, batch.action, batch.future_state, "neg-l2"))
    sa, g = encoded(params, batch)
    distances = np.linalg.norm(sa[:, None, :] - g[None, :, :], axis=-1)
    assert np.allclose(logits, -distances, atol=1e-5) and distances.min() > 0.1
    diag = sm.critic_value(params, batch.state, batch.action, batch.future_state, "neg-l2")
    assert np.allclose(diag, np.diag(logits), atol=1e-5)


def test_the_critic_loss_and_the_actor_score_with_the_configured_energy():
    config = small_config(energy="neg-l2")
    params = sm.init_critic(KEY, config, 2, 2)
    batch = random_batch()
    _, metrics = sm.critic_loss(params, batch, config)
    logits = sm.critic_logits(params, batch.state, batch.action, batch.future_state, "neg-l2")
    assert float(metrics["logits_pos"]) == pytest.approx(float(jnp.mean(jnp.diag(logits))), rel=1e-6)
    policy = sm.init_policy(KEY, config, 2, 2)
    loss, _ = sm.actor_loss(policy, params, jnp.zeros(()), batch, KEY, config)
    states, goals, rows = sm.actor_goals(batch, config)
    actions, _ = sm.sample_action(policy, states, goals[rows], KEY)
    values = sm.critic_value(params, states, actions, goals[rows], "neg-l2")
    assert float(loss) == pytest.approx(-float(jnp.mean(values)), rel=1e-6) and float(loss) > 0


# -------------------------------------------------------------------------------------------- infonce


def numpy_forward_infonce(logits, coef=0.01):
    """mean_i [ -L_ii + LSE_i + c·LSE_i² ], LSE_i over row i: the release's loss, by hand."""
    lse = np.log(np.exp(logits).sum(axis=1))
    return np.mean(-np.diag(logits) + lse + coef * lse**2), np.mean(lse**2)


@pytest.mark.parametrize("energy", ["dot", "neg-l2"])
def test_backward_infonce_is_the_forward_loss_of_the_transposed_logits(energy):
    config = small_config(infonce="backward", energy=energy)
    params = sm.init_critic(KEY, config, 2, 2)
    batch = random_batch()
    loss, metrics = sm.critic_loss(params, batch, config)
    logits = np.asarray(sm.critic_logits(params, batch.state, batch.action, batch.future_state, energy), np.float64)
    expected_loss, expected_square = numpy_forward_infonce(logits.T)
    assert float(loss) == pytest.approx(expected_loss, rel=1e-5)
    assert float(metrics["logsumexp"]) == pytest.approx(expected_square, rel=1e-5)
    assert abs(expected_loss - numpy_forward_infonce(logits)[0]) > 1e-3  # the two directions differ here
    assert float(metrics["categorical_accuracy"]) == np.mean(logits.argmax(1) == np.arange(16))  # still by row


def test_symmetric_infonce_is_the_mean_of_the_forward_and_backward_losses():
    config = small_config(infonce="symmetric")
    params = sm.init_critic(KEY, config, 2, 2)
    batch = random_batch()
    loss, metrics = sm.critic_loss(params, batch, config)
    logits = np.asarray(sm.critic_logits(params, batch.state, batch.action, batch.future_state), np.float64)
    (forward, forward_square), (backward, backward_square) = numpy_forward_infonce(logits), \
        numpy_forward_infonce(logits.T)
    assert float(loss) == pytest.approx((forward + backward) / 2, rel=1e-5)
    assert float(metrics["logsumexp"]) == pytest.approx((forward_square + backward_square) / 2, rel=1e-5)


# -------------------------------------------------------------------------------------------- blocks


def count(tree):
    return sum(leaf.size for leaf in jax.tree.leaves(tree))


def test_blocks_give_the_residual_networks_their_parameter_count():
    blocks, width, config = 2, 16, small_config(blocks=2, hidden=(16, 99))  # width is hidden[0]
    state = sm.init_train_state(KEY, config, 2, 2)
    residual = blocks * 4 * (width * width + width)
    assert count(state.critic_params["sa_encoder"]) == (4 * width + width) + residual + (width * 8 + 8)
    assert count(state.critic_params["g_encoder"]) == (2 * width + width) + residual + (width * 8 + 8)
    assert count(state.policy_params["torso"]) == (4 * width + width) + residual  # no output layer: the heads
    assert count(state.policy_params["mean"]) == width * 2 + 2


def test_a_residual_block_is_four_normalised_swish_layers_around_a_skip():
    params = sm.init_residual(KEY, 3, 8, 1, 4)
    x = jax.random.normal(jax.random.key(1), (6, 3))

    def layer(layer, h):
        return jax.nn.swish(sm.layer_norm(h @ layer["w"] + layer["b"]))

    h = layer(params["input"], x)
    skip = h
    for block_layer in params["blocks"][0]:
        h = layer(block_layer, h)
    expected = (h + skip) @ params["output"]["w"] + params["output"]["b"]
    assert np.allclose(sm.network(params, x), expected, atol=1e-5)


def test_a_block_with_zero_weights_is_the_identity_through_its_skip():
    params = sm.init_residual(KEY, 3, 8, 2, 4)
    x = jax.random.normal(jax.random.key(1), (6, 3))
    zeroed = {**params, "blocks": [params["blocks"][0], jax.tree.map(jnp.zeros_like, params["blocks"][1])]}
    one_block = {**params, "blocks": params["blocks"][:1]}
    assert np.allclose(sm.network(zeroed, x), sm.network(one_block, x), atol=1e-6)
    assert not np.allclose(sm.network(params, x), sm.network(one_block, x), atol=1e-3)


def test_blocks_reach_the_monolithic_q():
    params = sm.init_critic(KEY, small_config(critic="monolithic", blocks=1), 2, 2)
    assert set(params["q"]) == {"input", "blocks", "output"} and params["q"]["output"]["w"].shape == (32, 1)


# -------------------------------------------------------------------------------------------- training, config


@pytest.mark.parametrize("options", [{"repr_norm": True}, {"layer_norm": "both"}, {"energy": "neg-l2"},
                                     {"infonce": "backward"}, {"infonce": "symmetric"}, {"blocks": 1},
                                     {"critic": "monolithic", "layer_norm": "critic"}],
                         ids=lambda options: ",".join(f"{k}={v}" for k, v in options.items()))
def test_updates_with_each_option_drive_the_critic_loss_down(options):
    first, last, metrics = critic_loss_before_and_after(small_config(**options), 150)
    assert math.isfinite(float(metrics["actor_loss"])) and last < first - 0.2, (first, last)


@pytest.mark.parametrize("overrides,message", [
    ({"layer_norm": "encoders"}, "layer_norm must be one of none, critic, actor, both"),
    ({"energy": "l2"}, "energy must be one of dot, neg-l2"),
    ({"infonce": "both"}, "infonce must be one of forward, backward, symmetric"),
    ({"blocks": -1}, "blocks must be a non-negative integer"),
    ({"blocks": True}, "blocks must be a non-negative integer"),
    ({"repr_norm": "yes"}, "repr_norm must be true or false"),
    ({"blocks": 2, "layer_norm": "critic"}, "layer_norm must be none when blocks > 0"),
    ({"critic": "monolithic", "energy": "neg-l2"}, "energy must be dot with the monolithic critic"),
    ({"critic": "monolithic", "repr_norm": True}, "repr_norm must be false with the monolithic critic"),
    ({"algo": "sac", "infonce": "symmetric"}, "infonce must be forward with algo sac"),
    ({"algo": "sac-her", "blocks": 1}, "blocks must be 0 with algo sac-her"),
])
def test_option_validation_names_the_field_and_its_values(overrides, message):
    with pytest.raises(ValueError, match=message):
        sm.make_config("paper", **overrides)


def test_the_options_are_off_but_the_defaults_bound_and_round_trip_through_json():
    for preset, repr_norm in (("paper", False), ("default", True)):
        config = sm.make_config(preset)
        assert (config.repr_norm, config.layer_norm, config.energy, config.infonce, config.blocks) == (
            repr_norm, "none", "dot", "forward", 0)
    config = small_config(repr_norm=True, layer_norm="actor", energy="neg-l2", infonce="symmetric")
    assert sm.Config.from_json(config.to_json()) == config
