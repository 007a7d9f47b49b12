# %% [markdown]
# # 2. Episodes and geometric future goals
#
# Contrastive RL needs no reward because it learns from *which states follow which*. Its data are triples
# $(s_t, a_t, s_{t+\Delta})$: a state, the action taken there, and a state of the **same episode** $\Delta$
# steps later, with
# $$P(\Delta = k) \propto \gamma^k, \qquad k = 1, \dots, T - t,$$
# a geometric distribution (paper, §Contrastive RL: "$\Delta \sim \textsc{Geom}(1-\gamma)$") that is
# *truncated* at the end of the episode and renormalised. With $\gamma = 0.99$ the future state is, on
# average, tens of steps ahead: it samples the empirical discounted state occupancy $\rho(s_f \mid s, a)$.

# %% tags=["parameters"]
import os

CI = os.environ.get("SGCRL_NOTEBOOK_BUDGET") == "ci"
SAMPLES = 20_000 if CI else 400_000

# %%
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import sgcrl_mini as sm
import tasks

# %% [markdown]
# ## The buffer holds whole episodes
#
# `EpisodeBuffer` stores observations `[episodes, T + 1, obs_dim]` and actions `[episodes, T, action_dim]`,
# first in, first out. Let us fill one with random episodes of the spiral, collected by the same
# `collect_episodes` the training loop uses.

# %%
spiral = tasks.get_task("spiral")
envs = spiral.make_envs(32, seed=0)
rng = np.random.default_rng(0)
episodes = sm.collect_episodes(envs, lambda s, g, t: rng.uniform(-1, 1, (32, 2)), multi_goal=False)
buffer = sm.init_buffer(64, spiral.episode_length, 2, 2)
buffer = sm.add_episodes(buffer, episodes.observations, episodes.actions, episodes.commanded_goals)
print("episodes stored:", int(buffer.size), "| observations", buffer.observations.shape)
assert int(buffer.size) == 32 and buffer.observations.shape == (64, 101, 2)

# %% [markdown]
# ## Sampling a batch
#
# Each row of a batch comes from an independently drawn episode and time $t$, then $\Delta$ is drawn from the
# truncated geometric. Rows from different episodes matter: the *other* rows' future states serve as the
# negatives of the contrastive loss (notebook 3).

# %%
batch = sm.sample_batch(buffer, jax.random.key(0), 8, 0.99)
for s, a, f in zip(np.asarray(batch.state), np.asarray(batch.action), np.asarray(batch.future_state)):
    print(f"s_t = ({s[0]:5.2f}, {s[1]:5.2f})   a_t = ({a[0]:+.2f}, {a[1]:+.2f})   s_t+Δ = ({f[0]:5.2f}, {f[1]:5.2f})")
# Every future state is a later state of the row's own episode:
stored = episodes.observations.astype(np.float32)
for s, f in zip(np.asarray(batch.state), np.asarray(batch.future_state)):
    places = np.argwhere(np.all(stored == s, axis=-1))  # (episode, t): every episode starts at (5, 5)
    assert any(np.array_equal(f, x) for e, t in places for x in stored[e, t + 1:])

# %% [markdown]
# ## The offsets follow the truncated geometric
#
# `future_offsets` draws $\Delta$ by inverting the truncated CDF $F(k) = (1-\gamma^k)/(1-\gamma^{m})$, where
# $m = T - t$ is what is left of the episode. Compare its histogram with the exact distribution, for a row
# near the start of an episode ($m = 100$) and one near its end ($m = 10$).

# %%
fig, axes = plt.subplots(1, 2, figsize=(11, 3.5))
for ax, horizon in zip(axes, (100, 10)):
    deltas = np.asarray(sm.future_offsets(jax.random.key(horizon), jnp.full((SAMPLES,), horizon), 0.99))
    support = np.arange(1, horizon + 1)
    pmf = 0.99**support / np.sum(0.99**support)
    ax.bar(support, np.bincount(deltas, minlength=horizon + 1)[1:] / SAMPLES, width=1.0, alpha=0.5,
           label="sampled")
    ax.plot(support, pmf, "k.-", label="truncated geometric")
    ax.set_title(f"{horizon} steps left: mean Δ = {deltas.mean():.1f} (exact {np.sum(support * pmf):.1f})")
    assert 1 <= deltas.min() and deltas.max() <= horizon  # never the current state, never past the episode
    assert abs(deltas.mean() - np.sum(support * pmf)) < 0.05 * np.sum(support * pmf)
    ax.set_xlabel("Δ")
    ax.legend()
plt.show()
assert pmf[-1] / pmf[0] > 0.9  # with 10 steps left the distribution is almost flat

# %% [markdown]
# Near the end of an episode the distribution is almost flat: with 10 steps left, $\gamma^k$ hardly
# decays. The goal is never the current state ($\Delta \geq 1$) and never leaves the episode.
#
# ## Exercises
# 1. Draw 100,000 offsets as a batch row does, for $t$ uniform in $0, \dots, T - 1$
#    (`sm.future_offsets(key, T - t, 0.99)`), and plot their histogram. Why is it not the geometric
#    distribution of the first plot? (Hint: the horizon $T - t$ varies.)
# 2. What mean $\Delta$ does $\gamma = 0.9$ give? How would that change what the critic can learn about a
#    54-cell corridor?
# 3. Why would a batch of 256 *consecutive* transitions of one episode be a poor batch for a contrastive loss?
