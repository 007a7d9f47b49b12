# %% [markdown]
# # 4. The actor, and Algorithm 1
#
# The policy $\pi(a \mid s, g)$ is a tanh-Gaussian MLP on $(s, g)$. It is trained to choose actions the critic
# scores highly (Eq. `eq:actor-loss`):
# $$\max_\pi\ \mathbb{E}\big[\phi(s, a)^\top \psi(g) + \alpha\, \mathcal{H}(\pi(\cdot \mid s, g))\big],
#   \quad a \sim \pi(\cdot \mid s, g).$$
# Which goals? In the released code, $2B$ rows: each state with **its own future state** as goal, and each
# state with the future state of **another row** (the batch rolled by one). The commanded goal $s^*$ never
# appears in any loss.
#
# SGCRL (Alg. `alg:ours`) changes one line of contrastive RL: data are collected by commanding every
# episode with the same hard goal $s^*$.
#
# ```
# initialise π, the buffer, φ and ψ
# while not converged:
#     collect one trajectory with π(a | s, g = s*)        # the single goal
#     update φ, ψ and π with contrastive RL
# return π(a | s, g = s*)
# ```

# %% tags=["parameters"]
import os

CI = os.environ.get("SGCRL_NOTEBOOK_BUDGET") == "ci"
STEPS = 16_000 if CI else 300_000

# %%
import json
import tempfile
from pathlib import Path

import jax
import matplotlib.pyplot as plt
import numpy as np

import analysis
import sgcrl_mini as sm

# %% [markdown]
# ## The actor's goals
#
# Row $B + i$ of the actor's batch is asked to reach $g_{i-1}$, the future state of another episode:

# %%
config = sm.make_config("default")
batch = sm.Batch(*(np.arange(8, dtype=np.float32)[:, None] * np.ones((1, 2), np.float32) + k
                   for k in (0.0, 0.0, 100.0, 200.0)))
states, goals = sm.actor_goals(batch, config)
print("states:", np.asarray(states[:, 0]))
print("goals: ", np.asarray(goals[:, 0]), " (100 + i: own future; then rolled)")

# %% [markdown]
# ## A short SGCRL run on the spiral
#
# `sm.train` is the whole of Algorithm 1: warm-up with random actions, then rounds of collection with $s^*$
# and fused updates; it evaluates the deterministic policy $\tanh(\text{mean})$ on $s^*$ every 10,000 steps
# and logs every training episode. (`sgcrl-mini train spiral` runs the same function.)

# %%
run_dir = Path(tempfile.mkdtemp()) / "spiral"
config = sm.make_config("default", task="spiral", env_steps=STEPS, eval_every=max(STEPS // 20, 1000))
summary = sm.train(config, run_dir)
print(json.dumps({k: summary[k] for k in ("env_steps", "updates", "wall_s", "first_success_episode",
                                          "best_eval_success", "cells_visited", "closest_goal_distance_cells")}))

# %%
analysis.plot_run(run_dir, run_dir / "plot.png")
plt.figure(figsize=(15, 4.5))
plt.imshow(plt.imread(run_dir / "plot.png"))
plt.axis("off")
plt.show()

# %% [markdown]
# ## What to look for
#
# The right panel draws the evaluation trajectory at points of training, from dark (early) to bright
# (late). In the paper, the trajectories move outward along the corridor before the first success. In this
# implementation they do too, but late: usually for its first million or so env steps the learned policy drives
# straight toward $(10, 10)$ and stops in the corner of cell $(7, 6)$, 51 cells from the goal — the critic's
# extrapolation of $\psi(s^*)$ points there (notebook 3) — so a run of this notebook's size shows only that
# fixed point. In the default preset's full runs (BENCHMARKS.md, section 3) the policy let go of the corner
# in nine seeds of ten, by 2.7M env steps; its episodes then went farther along the corridor, and half the seeds
# reached $s^*$; `sgcrl-mini train spiral` runs one (about 10 minutes on one core).
#
# ## Exercises
# 1. Run with `entropy="off"` (α = 0, as released): how quickly does `train/policy_std` in
#    `metrics.jsonl` collapse toward its floor of 1e-6?
# 2. Train on the `u-maze` task: does the deterministic policy learn to go around the wall?
# 3. Command a different goal: evaluate the trained policy with `sm.policy_greedy(params, s, g)` for a goal
#    the warm-up visited, e.g. g = (3.5, 5.5). Where does it go?
