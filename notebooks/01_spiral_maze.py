# %% [markdown]
# # 1. The spiral maze, and why exploration is hard
#
# *Single-goal contrastive RL* (SGCRL; Liu, Tang & Eysenbach, ICLR 2025) learns to reach one hard goal
# $s^*$ with **no reward, no demonstrations and no curriculum**. This course steps through it piece by piece,
# always importing the real code of `sgcrl_mini` and `tasks`.
#
# We start with the world: the paper's *Spiral11x11* point maze. A point lives at a continuous position
# $s = (\text{row}, \text{col})$ and moves by at most one cell per axis per step; walls stop it, and it slides along
# them. It starts in the centre, at $(5, 5)$, and the single goal is $s^* = (10, 10)$, at the far end of the
# corridor. An episode lasts $T = 100$ steps and succeeds if the point comes within $1.0$ of $s^*$.

# %% tags=["parameters"]
import os

CI = os.environ.get("SGCRL_NOTEBOOK_BUDGET") == "ci"  # the test suite runs every notebook on a small budget
RANDOM_EPISODES = 200 if CI else 5_000

# %%
import matplotlib.pyplot as plt
import numpy as np

import analysis
import tasks

spiral = tasks.get_task("spiral")
print(spiral.description)
print("free cells:", int((spiral.walls == 0).sum()))
assert spiral.start == (5.0, 5.0) and spiral.goal == (10.0, 10.0) and spiral.episode_length == 100

# %% [markdown]
# The maze is one long corridor. Breadth-first search gives the shortest path in cells from the start's cell
# to every cell: the goal is **54 cells** away, although it is only about 7 cells away as the crow flies.

# %%
distances = tasks.maze_distances(spiral.walls, (5, 5))
print("shortest path from (5, 5) to (10, 10):", distances[10, 10], "cells")
assert distances[10, 10] == 54 and np.hypot(10 - 5, 10 - 5) < 7.1  # 54 cells, about 7 as the crow flies

fig, ax = plt.subplots(figsize=(5, 5))
analysis.draw_maze(ax, spiral)
for row, col in tasks.free_cells(spiral.walls):
    ax.text(col + 0.5, row + 0.5, distances[row, col], ha="center", va="center", fontsize=7)
ax.set_title("maze distance from the start, in cells")
plt.show()

# %% [markdown]
# ## The dynamics
#
# Each step applies the action $a \in [-1, 1]^2$ (plus $\mathcal{N}(0, 0.01^2)$ noise) in 10 substeps of
# $0.1\,a$, moving axis 0 then axis 1, and a substep is refused if it would enter a wall. Pushing diagonally
# into a wall therefore slides along it:

# %%
envs = spiral.make_envs(1, seed=0)
envs.reset()
envs.states = np.array([[1.05, 1.5]])  # just below the top wall
states, _ = envs.step(np.array([[-1.0, 0.5]]))  # up (into the wall) and right
print("row stays at", states[0, 0], "; col slides from 1.5 to", round(states[0, 1], 3))
assert states[0, 0] == 1.05 and abs(states[0, 1] - 2.0) < 0.05  # the wall stops axis 0; axis 1 slides on

# %% [markdown]
# ## A random policy essentially never gets there
#
# The paper measured no success in 40 million steps of uniformly random actions. Let us run random episodes,
# all in one vectorised environment, and count the cells they visit.

# %%
random_envs = spiral.make_envs(RANDOM_EPISODES, seed=1)
rng = np.random.default_rng(2)
states, goals = random_envs.reset()
visits = np.zeros(spiral.walls.size)
reached = np.zeros(RANDOM_EPISODES, bool)
closest = np.full(RANDOM_EPISODES, np.inf)
goal_distance = spiral.goal_distance_cells()
for t in range(spiral.episode_length):
    states, success = random_envs.step(rng.uniform(-1, 1, (RANDOM_EPISODES, 2)))
    reached |= success
    cells = random_envs.cells(states)
    np.add.at(visits, cells, 1)
    closest = np.minimum(closest, goal_distance[cells])
print(f"{RANDOM_EPISODES} random episodes: {reached.sum()} reached the goal; "
      f"the closest came {closest.min():.0f} cells from it (median {np.median(closest):.0f})")
assert reached.sum() == 0 and np.median(closest) > 54 * 2 / 3  # most stop within a third of the corridor

fig, ax = plt.subplots(figsize=(5, 5))
heat = np.log10(1 + visits.reshape(spiral.walls.shape))
image = ax.imshow(np.where(spiral.walls == 1, np.nan, heat), cmap="magma", origin="upper",
                  extent=(0, 11, 11, 0))
analysis.draw_maze(ax, spiral)
fig.colorbar(image, ax=ax, label="log10(1 + visits)")
ax.set_title("where random episodes go")
plt.show()

# %% [markdown]
# Random exploration covers the centre and fades out a third of the way along the corridor. SGCRL's claim is
# that commanding the policy with the single goal $s^*$ in every episode, and learning with contrastive RL,
# makes the agent explore *further*, until it finds the goal. The next notebooks build the pieces.
#
# ## Exercises
# 1. How does the closest approach of random episodes change with the episode length? (Make the envs, then
#    loop for `2 * spiral.episode_length` steps.)
# 2. The `impossible` task's goal sits in a walled-off cell. Use `tasks.maze_distances` to show that no
#    reachable cell is adjacent to it.
# 3. Change the action noise (`envs.action_noise`) to 0.3: does random exploration get much further?
