# %% [markdown]
# # 6. A robot arm
#
# The paper's harder tasks are Meta-World Sawyer tasks: put a block in a bin, a lid on a box, a peg into a
# hole, each from one goal state and no reward. Their state is $[\text{hand } xyz, \text{gripper},
# \text{object}]$ and the goal is an *ideal final state* made by hand: the hand just above the object target,
# the gripper closed on it (0.4), the object at the target.

# %% tags=["parameters"]
import os

CI = os.environ.get("SGCRL_NOTEBOOK_BUDGET") == "ci"
EPISODES = 4 if CI else 40

# %%
import ctypes.util

import analysis

os.environ.setdefault("MUJOCO_GL", analysis.default_gl_backend())  # before MuJoCo is imported
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import sgcrl_mini as sm
import tasks

bin_task = tasks.get_task("sawyer-bin")
envs = bin_task.make_envs(1, seed=0, render=bool(ctypes.util.find_library("OSMesa") or
                                                 ctypes.util.find_library("EGL")))
states, goals = envs.reset()
np.set_printoptions(precision=3, suppress=True)
print("start state:", states[0])
print("goal state: ", goals[0])

# %% [markdown]
# ## The start, and the goal shown in the simulator
#
# To see the goal we move the block to its target through its free joint (the same mechanism as the paper's
# perturbation test).

# %%
can_render = envs.envs[0].render_mode == "rgb_array"
if can_render:
    start_image = envs.render()
    env = envs.envs[0]
    com_offset = env._get_pos_objects() - env.data.qpos[9:12]
    env._set_obj_xyz(goals[0, 4:7] - com_offset)
    goal_image = envs.render()
    fig, axes = plt.subplots(1, 2, figsize=(9, 4.5))
    for ax, image, title in ((axes[0], start_image, "start"), (axes[1], goal_image, "block placed at the goal")):
        ax.imshow(image)
        ax.set_title(title)
        ax.axis("off")
    plt.show()
    print("success with the block at the goal:", bool(bin_task.success(envs.observe(), envs.goals)[0]))
else:
    print("no offscreen OpenGL here (install libosmesa6); skipping the images")

# %% [markdown]
# ## A rollout as a GIF
#
# `sgcrl-mini eval RUN --video rollout.gif` renders a trained policy. Here, random actions:

# %%
if can_render:
    rng = np.random.default_rng(0)
    frames = []
    sm.collect_episodes(envs, lambda s, g, t: rng.uniform(-1, 1, (1, 4)), multi_goal=False, frames=frames)
    gif = Path(tempfile.mkdtemp()) / "random_rollout.gif"
    analysis.frames_gif(frames[:: 5 if CI else 1], gif)
    print(f"wrote {gif} ({len(frames)} frames)")

# %% [markdown]
# ## The exploration metric: object positions
#
# The paper counts distinct cells of the object's $xy$ visited during training (fig. `bins-visited`). With
# random actions the block barely moves, so few cells are visited: the arm must *learn* to push or carry it.

# %%
explore_envs = bin_task.make_envs(EPISODES, seed=1)
states, _ = explore_envs.reset()
rng = np.random.default_rng(1)
visited = set(explore_envs.cells(states).tolist())
for t in range(bin_task.episode_length):
    states, _ = explore_envs.step(rng.uniform(-1, 1, (EPISODES, 4)))
    visited.update(explore_envs.cells(states).tolist())
print(f"{EPISODES} random episodes visited {len(visited)} distinct 1 cm cells of the block's xy; "
      f"their {EPISODES} starting positions alone account for up to {EPISODES}")

# %% [markdown]
# ## Exercises
# 1. Build the goal of `sawyer-box` and check that the lid's goal quaternion is upright, (0.707, 0, 0, 0.707).
# 2. Why are the box's and the peg's "single" goals different in every episode? (README, Tasks.)
# 3. Train a few thousand steps with `sgcrl-mini train sawyer-box --steps 20000` and render it with
#    `sgcrl-mini eval RUN --video box.gif`.
