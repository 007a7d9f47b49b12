# %% [markdown]
# # 3. The contrastive critic
#
# The critic of contrastive RL scores how likely a future state $g$ is after taking action $a$ in state $s$,
# as an inner product of two learned representations,
# $$f(s, a, g) = \phi(s, a)^\top \psi(g),$$
# with $\phi$ and $\psi$ two MLPs (256-256-64 in the paper; not normalised, no temperature).
# This notebook trains that critic. The default preset bounds it (`repr_norm`: $\phi$ and $\psi$ scaled
# to unit length, $\phi$ then divided by a learned temperature, the release's own switches), which bounds every
# logit, and with it the row offsets $c(s, a)$ shown below; notebook 7 shows what the unbounded critic's
# extrapolation does.
#
# It is trained as a classifier. Take a batch of $B$ rows $(s_i, a_i, g_i)$ where $g_i$ is a future state of
# row $i$'s own episode (notebook 2). The $B \times B$ matrix $L_{ij} = \phi(s_i, a_i)^\top \psi(g_j)$ should
# pick out, in each row, its own future: InfoNCE is a softmax cross-entropy over each row, and the paper adds
# a LogSumExp regulariser (Eq. `eq:critic-loss`):
# $$\mathcal{L} = \frac{1}{B}\sum_i \Big[-L_{ii} + \underbrace{\log \textstyle\sum_j e^{L_{ij}}}_{\mathrm{LSE}_i}
#   + 0.01\, \mathrm{LSE}_i^2\Big].$$
# At its optimum $\phi(s,a)^\top\psi(g) = \log \frac{\rho(g \mid s, a)}{\rho(g)} + c(s, a)$, the paper's
# $\log Q(s, a, g) - \log \rho(g)$ (§Contrastive RL) up to an offset: a (log) Q-value for reaching $g$, learned
# from data alone. The offset $c(s, a)$ is the same for
# every goal of a row, so the softmax over the row cannot see it; only the weak regulariser pulls it toward 0.

# %% tags=["parameters"]
import os

CI = os.environ.get("SGCRL_NOTEBOOK_BUDGET") == "ci"
EPISODES = 32 if CI else 256  # random-walk episodes in each data set
UPDATES = 3_000

# %%
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import analysis
import sgcrl_mini as sm
import tasks

spiral = tasks.get_task("spiral")
config = sm.make_config("default", batch_size=64, repr_norm=False, hidden=(64, 64))  # the paper's critic (below), 64-64
B = config.batch_size


def random_walks(multi_goal):
    """A buffer of EPISODES episodes of uniform random actions; ``multi_goal`` starts each one anywhere."""
    rng = np.random.default_rng(0)
    envs = spiral.make_envs(EPISODES, seed=0)
    episodes = sm.collect_episodes(envs, lambda s, g, t: rng.uniform(-1, 1, (EPISODES, 2)), multi_goal=multi_goal)
    buffer = sm.init_buffer(EPISODES, spiral.episode_length, 2, 2)
    visited = np.zeros(spiral.walls.shape, bool)
    visited[tuple(tasks.cell_of(episodes.observations.reshape(-1, 2), spiral.walls.shape).T)] = True
    return sm.add_episodes(buffer, episodes.observations, episodes.actions, episodes.commanded_goals), visited


def train_critic(buffer):
    """UPDATES updates of sm.train_steps (the actor trains alongside; only the critic is used here)."""
    trained, history = sm.init_train_state(jax.random.key(0), config, 2, 2), []
    for i in range(UPDATES // 50):
        trained, metrics = sm.train_steps(trained, buffer, jax.random.key(10 + i), config, 50)
        history.append(float(metrics["critic_loss"]))
    return trained.critic_params, history


def scores(critic_params, buffer, batches=10):
    """Over fresh batches: the row-wise accuracy, and how often a row's own goal beats another row's goal."""
    accuracy, beats = [], []
    for k in range(batches):
        batch = sm.sample_batch(buffer, jax.random.key(100 + k), B, config.gamma)
        logits = np.asarray(sm.critic_logits(critic_params, batch.state, batch.action, batch.future_state))
        accuracy.append(np.mean(logits.argmax(1) == np.arange(B)))
        beats.append(np.sum(logits < np.diag(logits)[:, None]) / (B * (B - 1)))
    return float(np.mean(accuracy)), float(np.mean(beats))


start_buffer, start_visited = random_walks(multi_goal=False)
state = sm.init_train_state(jax.random.key(0), config, 2, 2)

# %% [markdown]
# ## The logits matrix, before and after training
#
# The first data set is what SGCRL has when it starts learning: random walks from the start $(5, 5)$.
# At initialisation the logits are small, so the loss is about $\log B + 0.01 \log^2 B$ (somewhat above it
# here: the maze's coordinates reach 11, so the initial logits are not quite zero).

# %%
batch = sm.sample_batch(start_buffer, jax.random.key(1), B, config.gamma)
initial_loss = float(sm.critic_loss(state.critic_params, batch, config)[0])
log_b = np.log(B)
print(f"initial loss {initial_loss:.3f}; log B + 0.01 log²B = {log_b + 0.01 * log_b**2:.3f}")
assert 0 < initial_loss - (log_b + 0.01 * log_b**2) < 1.0
before = sm.critic_logits(state.critic_params, batch.state, batch.action, batch.future_state)

start_critic, history = train_critic(start_buffer)
after = np.asarray(sm.critic_logits(start_critic, batch.state, batch.action, batch.future_state))
start_accuracy, start_beats = scores(start_critic, start_buffer)
row_spread, column_spread = after.mean(1).std(), after.mean(0).std()
print(f"after {UPDATES} updates: loss {history[-1]:.3f}; row-wise accuracy {start_accuracy:.3f} (chance 1/B = "
      f"{1 / B:.3f}); a row's own goal beats another row's in {start_beats:.0%} of pairs (chance 50%)")
print(f"spread of the row means {row_spread:.2f}, of the column means {column_spread:.2f}; "
      f"the walks visited {start_visited.sum()} of {(spiral.walls == 0).sum()} free cells")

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
# The loss falls, but the trained matrix shows **horizontal stripes, not a diagonal**. A horizontal stripe is
# a row whose logits are all shifted by one amount: the offset $c(s, a)$, which the row's softmax ignores
# (with 32 walks some goals also make vertical stripes, scored alike from every row). The diagonal
# hardly stands out because these data give it little to stand on: the walks stay within a couple of dozen
# cells around the start, so many rows' futures lie in the same few cells and no critic could tell them apart.
# The row-wise accuracy stays below four times chance (about 0.03 with 32 walks, 0.045 with 256, and no
# better with more updates), although a row's own goal does beat another row's goal more often than not.

# %%
assert history[-1] < initial_loss - 0.3  # the loss falls
assert row_spread > column_spread  # stripes along the rows
assert start_visited.sum() < 30  # a couple of dozen cells
assert 1 / B < start_accuracy < 4 / B and 0.55 < start_beats < 0.8  # above chance, but not by much
assert np.mean(np.diag(after)) > np.mean(after[~np.eye(B, dtype=bool)])

# %% [markdown]
# ## Data that tell the futures apart
#
# Now the same number of random walks, but each starting at a random free state (`multi_goal=True`, the
# range-of-difficulties collection of notebook 5; with random actions the goal does not matter). The rows of a
# batch now come from all over the maze, and another row's future is usually far from one's own.

# %%
spread_buffer, spread_visited = random_walks(multi_goal=True)
spread_critic, spread_history = train_critic(spread_buffer)
spread_accuracy, spread_beats = scores(spread_critic, spread_buffer)
print(f"after {UPDATES} updates: loss {spread_history[-1]:.3f}; row-wise accuracy {spread_accuracy:.3f} "
      f"(chance {1 / B:.3f}); own goal beats another row's in {spread_beats:.0%} of pairs")

batch = sm.sample_batch(spread_buffer, jax.random.key(1), B, config.gamma)
logits = np.asarray(sm.critic_logits(spread_critic, batch.state, batch.action, batch.future_state))
log_softmax = logits - np.asarray(jax.nn.logsumexp(logits, axis=1, keepdims=True))  # the row offsets removed
corridor = tasks.maze_distances(spiral.walls, (5, 5))  # position along the corridor, in cells from the start
position = corridor[tuple(tasks.cell_of(np.asarray(batch.state), spiral.walls.shape).T)]
order = np.argsort(position, kind="stable")
apart = np.abs(position[:, None] - position[None, :])  # how far rows i and j start apart along the corridor

fig, axes = plt.subplots(1, 2, figsize=(10, 4))
for ax, matrix, title in ((axes[0], logits, "logits after training"),
                          (axes[1], log_softmax[order][:, order], "log-softmax, sorted by corridor position")):
    image = ax.imshow(matrix, cmap="viridis")
    ax.set_title(title)
    ax.set_xlabel("goal j")
    ax.set_ylabel("row i = (s_i, a_i)")
    fig.colorbar(image, ax=ax)
plt.show()

# %% [markdown]
# In numbers the diagonal now stands out: the accuracy is several times chance (about 0.13 with 32 walks,
# 0.15 with 256), a row's own goal beats another row's in almost nine pairs of ten, and the mean diagonal
# logit is several units above the mean off-diagonal one. In the raw matrix (left) the stripes still hide
# it. Subtracting each row's LSE removes the row offsets, and sorting the rows (and with them their goals)
# by the position of $s_i$ along the corridor (right) shows a bright band around the diagonal: the critic
# scores a goal highly when it is the future of a state near $s_i$ along the corridor.

# %%
assert spread_visited.sum() == (spiral.walls == 0).sum()  # all over the maze
assert spread_accuracy > 4 / B and spread_accuracy > 2 * start_accuracy and spread_beats > 0.8
assert np.mean(np.diag(logits)) - np.mean(logits[~np.eye(B, dtype=bool)]) > 2.0
assert log_softmax[apart <= 3].mean() > log_softmax[apart >= 10].mean() + 2.0  # the band

# %% [markdown]
# ## What the critic says about the maze
#
# For one state $s$, the map $g \mapsto \max_a \phi(s, a)^\top \psi(g)$ over the cell centres ranks the
# goals by how reachable the critic thinks they are from $s$. Left, the critic of the walks from everywhere,
# seen from $s = (3.5, 5.5)$ (the black triangle): it scores highest the goals along its own stretch of
# corridor, row 3. Right, the critic of the walks from the start, seen from the start: the black line
# encloses the cells those walks visited. No walk reached $s^* = (10, 10)$, so what the critic says there, as
# everywhere outside the line, is extrapolation of the network, not learned from data. Yet $s^*$ is the goal
# SGCRL commands in every episode.

# %%
def goal_map(critic_params, s):
    """max_a f(s, a, g) for g at every free cell centre, over 16 unit actions. (11, 11), NaN on walls."""
    angles = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    actions = np.stack([np.cos(angles), np.sin(angles)], 1)
    sa_repr = sm.sa_representation(critic_params, jnp.asarray(np.tile(s, (16, 1)), jnp.float32),
                                   jnp.asarray(actions, jnp.float32))
    cells = tasks.free_cells(spiral.walls)
    g_repr = sm.goal_representation(critic_params, jnp.asarray(cells + 0.5, jnp.float32))
    values = np.full(spiral.walls.shape, np.nan)
    values[tuple(cells.T)] = np.asarray(jnp.max(sa_repr @ g_repr.T, axis=0))
    return values


corridor_map = goal_map(spread_critic, (3.5, 5.5))
best = np.unravel_index(np.nanargmax(corridor_map), corridor_map.shape)
print(f"seen from (3.5, 5.5), the best-scored goal is the centre of cell {tuple(int(i) for i in best)}")

fig, axes = plt.subplots(1, 2, figsize=(11, 5))
for ax, values, s, title in ((axes[0], corridor_map, (3.5, 5.5), "walks from everywhere"),
                             (axes[1], goal_map(start_critic, spiral.start), spiral.start, "walks from the start")):
    image = ax.imshow(values, cmap="coolwarm", extent=(0, 11, 11, 0))
    analysis.draw_maze(ax, spiral)
    ax.plot(s[1], s[0], "k^", markersize=12)
    ax.set_title(f"max_a φ(s,a)·ψ(g), {title}")
    fig.colorbar(image, ax=ax)
axes[1].contour(np.kron(start_visited, np.ones((10, 10))), levels=[0.5], colors="k", extent=(0, 11, 0, 11))
plt.show()
assert best[0] == 3  # in row 3, the corridor of s
assert not start_visited[10, 10]

# %% [markdown]
# ## Exercises
# 1. Remove the regulariser (`dataclasses.replace(config, logsumexp_coef=0.0)`): what happens to
#    the mean squared logsumexp, $\mathrm{LSE}^2$ (`metrics["logsumexp"]`), during training, and to the stripes?
# 2. Train the `monolithic` critic (`critic="monolithic"`) on the same data. How many forward rows does one
#    loss evaluation need for $B = 64$, and why?
# 3. Seen from $(3.5, 5.5)$, are the cells $(1, 5)$ and $(5, 5)$, behind a wall, scored lower than $(3, 3)$ and
#    $(3, 7)$, as near along the corridor? What does an untrained critic say?
# 4. With $\gamma = 0.9$ the future states are about 10 steps ahead instead of tens. How does the accuracy on
#    the walks from the start change, and why?
