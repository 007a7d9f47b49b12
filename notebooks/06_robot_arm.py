# %% [markdown]
# # 6. A robot arm
#
# The paper's harder tasks are Meta-World Sawyer tasks: put a block in a bin, a lid on a box, a peg into a
# hole, each from one goal state and no reward. Their state is $[\text{hand } xyz, \text{gripper},
# \text{object}]$ and the goal is an *ideal final state* made by hand: the hand just above (bin, box) or beside
# (peg) the object target, the gripper closed on it (0.4), the object at the target. In `sawyer-bin` the
# target is a constant, the bin's centre $(0.12, 0.70, 0.02)$, and the hand's goal is 3 cm above it.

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
from IPython.display import Image, display

import sgcrl_mini as sm
import tasks

bin_task = tasks.get_task("sawyer-bin")
can_render = bool(ctypes.util.find_library("OSMesa") or ctypes.util.find_library("EGL"))
envs = bin_task.make_envs(1, seed=0, render=can_render)
states, goals = envs.reset()
np.set_printoptions(precision=3, suppress=True)
print("start state:", states[0])
print("goal state: ", goals[0])
assert states.shape == goals.shape == (1, 7)
assert np.allclose(goals[0, 4:7], (0.12, 0.70, 0.02)) and goals[0, 3] == 0.4  # object at the target, gripper 0.4
assert np.allclose(goals[0, :3], goals[0, 4:7] + (0, 0, 0.03))  # the hand 3 cm above the object target

# %% [markdown]
# ## The start, and the goal shown in the simulator
#
# To see the goal we move the block to its target through its free joint, with `envs.perturb`, the same
# mechanism as the paper's perturbation test (it moves each env's object by a displacement, in metres). The
# task's own success rule (`bin_task.success`: the block within 5 cm of its target) then holds.

# %%
start_image = envs.render() if can_render else None
envs.perturb(goals[:, 4:7] - states[:, 4:7])  # the block from where it starts to its target
moved = envs.observe()
print("block now at", moved[0, 4:7], "; success:", bool(bin_task.success(moved, envs.goals)[0]))
assert np.allclose(moved[:, 4:7], goals[:, 4:7], atol=1e-6) and bin_task.success(moved, envs.goals).all()
if can_render:
    goal_image = envs.render()
    fig, axes = plt.subplots(1, 2, figsize=(9, 4.5))
    for ax, image, title in ((axes[0], start_image, "start"), (axes[1], goal_image, "block placed at the goal")):
        ax.imshow(image)
        ax.set_title(title)
        ax.axis("off")
    plt.show()
else:
    print("no offscreen OpenGL here (install libosmesa6); skipping the images")

# %% [markdown]
# ## A rollout as a GIF
#
# `sgcrl-mini eval RUN --video rollout.gif` renders a trained policy. Here, random actions (every fifth
# frame at the CI budget):

# %%
if can_render:
    rng = np.random.default_rng(0)
    frames = []
    sm.collect_episodes(envs, lambda s, g, t: rng.uniform(-1, 1, (1, 4)), multi_goal=False, frames=frames)
    gif = Path(tempfile.mkdtemp()) / "random_rollout.gif"
    analysis.frames_gif(frames[:: 5 if CI else 1], gif)
    print(f"wrote {gif} ({len(frames)} frames of {frames[0].shape[1]}x{frames[0].shape[0]} pixels)")
    assert len(frames) == bin_task.episode_length + 1 and gif.read_bytes()[:6] == b"GIF89a"  # s_0 ... s_T
    display(Image(filename=gif))

# %% [markdown]
# ## The exploration metric: object positions
#
# The paper counts distinct cells of the object's $xy$ visited during training (fig. `bins-visited`). With
# random actions the block barely moves, so few cells are visited: the arm must *learn* to push or carry it.
# Over 40 random episodes (4 at the CI budget) the block moves less than 2 cm from where it starts, in most
# episodes not at all, and the cells visited are hardly more than those of the starting positions.

# %%
explore_envs = bin_task.make_envs(EPISODES, seed=1)
rng = np.random.default_rng(1)
episodes = sm.collect_episodes(explore_envs, lambda s, g, t: rng.uniform(-1, 1, (EPISODES, 4)), multi_goal=False)
block_xy = episodes.observations[:, :, 4:6]  # (EPISODES, T + 1, 2)
moved_by = np.linalg.norm(block_xy - block_xy[:, :1], axis=-1).max(axis=1)  # farthest from its start, per episode
visited = set(bin_task.cells(episodes.observations).ravel().tolist())
starts = set(bin_task.cells(episodes.observations[:, 0]).tolist())
print(f"{EPISODES} random episodes visited {len(visited)} distinct 1 cm cells of the block's xy; "
      f"their {EPISODES} starting positions alone account for {len(starts)}")
print(f"the block moved at most {100 * moved_by.max():.1f} cm from its start (median over episodes "
      f"{100 * np.median(moved_by):.1f} cm)")
assert moved_by.max() < 0.02 and np.mean(moved_by < 0.001) > 0.5  # under 2 cm; in most episodes under 1 mm
assert len(starts) <= len(visited) < len(starts) + EPISODES // 4
# %% [markdown]
# ## A scripted arm: what solving looks like in the state
#
# Meta-World ships a hand-written controller for each task. Stepped through the same `envs.step` as the agent
# (its 4-D action, 150 steps, our state and success rule), it picks the block and drops it in the bin. The
# solved state is not s\* exactly: the hand and the gripper never match the hand-built goal, so success sits at
# $\lVert s - s^*\rVert \approx 0.08$. That is the scale of the "closest approach" that training logs: in
# RESULTS.md ("Bin: three seeds at one update per env step", before the default's options), three seeds ran
# 10,000 episodes each and their episodes came no nearer than 0.17 (the random warm-up: 0.20-0.25); the
# 256-256 default's five, all of which put the block in the bin, came to 0.03-0.11 ("Bin: the 256-256 default").

# %%
from metaworld.policies import SawyerBinPickingV3Policy

scripted = SawyerBinPickingV3Policy()
script_envs = bin_task.make_envs(EPISODES, seed=0)
episodes = sm.collect_episodes(script_envs, lambda s, g, t: np.stack([scripted.get_action(env._get_obs())
                                                                      for env in script_envs.envs]), multi_goal=False)
solved, closest = episodes.success, episodes.min_distance  # met the task's success rule; closest ‖s − s*‖
print(f"the scripted arm solved {solved.sum()} of {EPISODES} episodes; closest approach to s* in the solved ones "
      f"{closest[solved].min():.3f}-{closest[solved].max():.3f}, in the others {closest[~solved].round(2)}")
assert solved.mean() >= 0.5 and np.all(closest[solved] < 0.13)

# %% [markdown]
# ## Exercises
# 1. Build the goal of `sawyer-box` and check that the lid's goal quaternion is upright, (0.707, 0, 0, 0.707).
# 2. Why are the box's and the peg's "single" goals different in every episode? (README, Tasks.)
# 3. Train a few thousand steps with `sgcrl-mini train sawyer-box --steps 20000` and render it with
#    `sgcrl-mini eval RUN --video box.gif`.
