# %% [markdown]
# # 3. The contrastive critic
#
# The critic of contrastive RL scores how likely a future state $g$ is after taking action $a$ in state $s$,
# as an inner product of two learned representations,
# $$f(s, a, g) = \phi(s, a)^\top \psi(g),$$
# with $\phi$ and $\psi$ two MLPs (256-256-64 in the paper; not normalised, no temperature).
#
# It is trained as a classifier. Take a batch of $B$ rows $(s_i, a_i, g_i)$ where $g_i$ is a future state of
# row $i$'s own episode (notebook 2). The $B \times B$ matrix $L_{ij} = \phi(s_i, a_i)^\top \psi(g_j)$ should
# pick out, in each row, its own future: InfoNCE is a softmax cross-entropy over each row, and the paper adds
# a LogSumExp regulariser (Eq. `eq:critic-loss`):
# $$\mathcal{L} = \frac{1}{B}\sum_i \Big[-L_{ii} + \underbrace{\log \textstyle\sum_j e^{L_{ij}}}_{\mathrm{LSE}_i}
#   + 0.01\, \mathrm{LSE}_i^2\Big].$$
# At its optimum $\phi(s,a)^\top\psi(g) = \log \frac{p^\pi(g \mid s, a)}{p(g)} + c(s, a)$: a (log) Q-value
# for reaching $g$, learned from data alone.

# %% tags=["parameters"]
import os

CI = os.environ.get("SGCRL_NOTEBOOK_BUDGET") == "ci"
EPISODES, UPDATES = (32, 200) if CI else (256, 3_000)

# %%
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import analysis
import sgcrl_mini as sm
import tasks

spiral = tasks.get_task("spiral")
config = sm.make_config("default", batch_size=64)
rng = np.random.default_rng(0)
envs = spiral.make_envs(EPISODES, seed=0)
episodes = sm.collect_episodes(envs, lambda s, g, t: rng.uniform(-1, 1, (EPISODES, 2)), multi_goal=False)
buffer = sm.init_buffer(EPISODES, spiral.episode_length, 2, 2)
buffer = sm.add_episodes(buffer, episodes.observations, episodes.actions, episodes.commanded_goals)
state = sm.init_train_state(jax.random.key(0), config, 2, 2)

# %% [markdown]
# ## The logits matrix, before and after training
#
# At initialisation the logits are small, so the loss is about $\log B + 0.01 \log^2 B$ (a little above it
# here: the maze's coordinates reach 11, so the initial logits are not quite zero). Training on random-walk
# data makes the diagonal stand out.

# %%
batch = sm.sample_batch(buffer, jax.random.key(1), config.batch_size, config.gamma)
loss, metrics = sm.critic_loss(state.critic_params, batch, config)
log_b = np.log(config.batch_size)
print(f"initial loss {float(loss):.3f}; log B + 0.01 log²B = {log_b + 0.01 * log_b**2:.3f}")
before = sm.critic_logits(state.critic_params, batch.state, batch.action, batch.future_state)

trained, history = state, []
for i in range(UPDATES // 50):
    trained, m = sm.train_steps(trained, buffer, jax.random.key(10 + i), config, 50)
    history.append(float(m["critic_loss"]))
after = sm.critic_logits(trained.critic_params, batch.state, batch.action, batch.future_state)
metrics = sm.critic_loss(trained.critic_params, batch, config)[1]
print(f"after {UPDATES} updates: loss {history[-1]:.3f}, row-wise accuracy "
      f"{float(metrics['categorical_accuracy']):.2f} (chance {1 / config.batch_size:.3f})")

fig, axes = plt.subplots(1, 3, figsize=(14, 4))
for ax, logits, title in ((axes[0], before, "logits at initialisation"), (axes[1], after, "after training")):
    image = ax.imshow(np.asarray(logits), cmap="viridis")
    ax.set_title(title)
    ax.set_xlabel("goal j")
    ax.set_ylabel("row i = (s_i, a_i)")
    fig.colorbar(image, ax=ax)
axes[2].plot(np.arange(1, len(history) + 1) * 50, history)
axes[2].set_xlabel("updates")
axes[2].set_ylabel("critic loss")
plt.show()

# %% [markdown]
# ## What the critic says about the maze
#
# For a goal $g$, the map $s \mapsto \max_a \phi(s, a)^\top \psi(g)$ over the cell centres shows where the
# critic thinks $g$ is reachable from. For a goal inside the data (cell (3, 5), which random walks reach) it
# follows the corridor. For $s^* = (10, 10)$, which no random walk has reached, $\psi(s^*)$ is pure
# extrapolation of the network.

# %%
def value_map(critic_params, goal):
    angles = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    actions = np.stack([np.cos(angles), np.sin(angles)], 1).astype(np.float32)
    g_repr = sm.mlp(critic_params["g_encoder"], jnp.asarray([goal], jnp.float32))[0]
    values = np.full(spiral.walls.shape, np.nan)
    for row, col in tasks.free_cells(spiral.walls):
        s = jnp.asarray(np.tile([row + 0.5, col + 0.5], (16, 1)), jnp.float32)
        sa_repr = sm.mlp(critic_params["sa_encoder"], jnp.concatenate([s, actions], 1))
        values[row, col] = float(jnp.max(sa_repr @ g_repr))
    return values


fig, axes = plt.subplots(1, 2, figsize=(11, 5))
for ax, goal in zip(axes, ((3.5, 5.5), spiral.goal)):
    image = ax.imshow(value_map(trained.critic_params, goal), cmap="coolwarm", extent=(0, 11, 11, 0))
    analysis.draw_maze(ax, spiral)
    ax.plot(goal[1], goal[0], "k*", markersize=14)
    ax.set_title(f"max_a φ(s,a)·ψ(g), g = {goal}")
    fig.colorbar(image, ax=ax)
plt.show()

# %% [markdown]
# ## Exercises
# 1. Remove the regulariser (`sm.make_config("default", logsumexp_coef=0.0)`): what happens to the mean
#    logsumexp (`metrics["logsumexp"]`) during training?
# 2. Train the `monolithic` critic (`critic="monolithic"`) on the same data. How many forward rows does one
#    loss evaluation need for $B = 64$, and why?
# 3. Plot the value map for a goal at the start, (5.5, 5.5). Does it look like a distance?
