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

import numpy as np
from IPython.display import Image, display

import analysis
import sgcrl_mini as sm
import tasks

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
assert np.array_equal(states, np.concatenate([batch.state, batch.state]))  # 2B rows
assert np.array_equal(goals[:8], batch.future_state) and np.array_equal(goals[8:], np.roll(batch.future_state, 1, 0))
assert not np.isin(np.asarray(batch.commanded_goal), np.asarray(goals)).any()  # s* (here 200 + i) is not a goal

# %% [markdown]
# ## A short SGCRL run on the spiral
#
# `sm.train` is the whole of Algorithm 1: warm-up with random actions, then rounds of collection with $s^*$
# (one episode in each of its `num_envs` = 16 environments, so a run ends at the end of the round that
# reaches `env_steps`) and fused updates; it evaluates the deterministic policy $\tanh(\text{mean})$ on $s^*$ about every
# `eval_every` env steps (10,000 by default; here a twentieth of the run) and logs every training episode.
# (`sgcrl-mini train spiral` runs the same function.)

# %%
spiral = tasks.get_task("spiral")
run_dir = Path(tempfile.mkdtemp()) / "spiral"
config = sm.make_config("default", task="spiral", env_steps=STEPS, eval_every=max(STEPS // 20, 1000))
summary = sm.train(config, run_dir)
print(json.dumps({k: summary[k] for k in ("env_steps", "updates", "wall_s", "first_success_episode",
                                          "best_eval_success", "cells_visited", "closest_goal_distance_cells")}))
rows = analysis.read_run(run_dir)["rows"]  # metrics.jsonl: one row per evaluation
episode_log = (run_dir / "episodes.csv").read_text().splitlines()[1:]  # one line per training episode
assert len(episode_log) == summary["episodes"] == summary["env_steps"] // spiral.episode_length
assert config.num_envs == 16 and STEPS <= summary["env_steps"] < STEPS + 16 * spiral.episode_length  # whole rounds

# %% [markdown]
# `analysis.plot_run` draws a run directory's figure into a PNG file (the same one `sgcrl-mini plot` writes):

# %%
analysis.plot_run(run_dir, run_dir / "plot.png")
display(Image(filename=run_dir / "plot.png"))

# %% [markdown]
# ## What to look for
#
# The right panel draws the evaluation trajectory at points of training, from dark (early) to bright
# (late). In the paper, the trajectories move outward along the corridor before the first success. In this
# implementation they do too, but late: usually for its first million or so env steps the learned policy drives
# straight toward $(10, 10)$ and stops in the corner of cell $(7, 6)$, 51 cells from the goal. $\psi(s^*)$ is
# the critic's extrapolation (notebook 3), and it rises in a straight line toward $(10, 10)$ (BENCHMARKS.md,
# Findings), so the greedy action points down-right, into that corner. A run of this notebook's size shows
# only that fixed point: every evaluation ends there or one cell short of it, in $(6, 6)$, and none succeeds. In the default preset's full runs
# (BENCHMARKS.md, section 3) the policy let go of the corner in nine seeds of ten, by 2.7M env steps; its
# episodes then went farther along the corridor, and half the seeds reached $s^*$; `sgcrl-mini train spiral`
# runs one (about 10 minutes on one core).

# %%
print("where each evaluation ended, in cells from s* along the corridor:",
      [row["eval/final_goal_distance_cells"] for row in rows])
assert tasks.maze_distances(spiral.walls, (7, 6))[10, 10] == 51
ends = [row["eval/final_goal_distance_cells"] for row in rows]
assert summary["best_eval_success"] == 0 and set(ends) <= {51, 52} and ends.count(51) > 0.8 * len(ends)

# %% [markdown]
# ## The trained policy, loaded back
#
# `sm.load_policy(run_dir)` reads a run's config and policy parameters from its checkpoint (what
# `sgcrl-mini eval RUN` does); `sm.policy_greedy(params, states, goals)` is the deterministic action
# $\tanh(\text{mean})$ for a batch of states and goals, and `sm.evaluate` rolls it out commanded with $s^*$.

# %%
config, params = sm.load_policy(run_dir)
action = np.asarray(sm.policy_greedy(params, np.array([spiral.start]), np.array([spiral.goal])))[0]
metrics, path = sm.evaluate(params, spiral, spiral.make_envs(1, seed=0))
end = tuple(int(i) for i in tasks.cell_of(path[-1], spiral.walls.shape))
print(f"greedy action at the start, commanded with s*: ({action[0]:+.2f}, {action[1]:+.2f}); the episode ends "
      f"in cell {end}, {metrics['eval/final_goal_distance_cells']:.0f} cells from s*")
assert action[0] > 0 and action[1] > 0  # down (rows grow downward) and right
assert end == (7, 6) and metrics["eval/success"] == 0

# %% [markdown]
# ## Exercises
# 1. Run with `entropy="off"` (α = 0, as released): how quickly does `train/policy_std` in
#    `metrics.jsonl` collapse toward its floor of 1e-6?
# 2. Train on the `u-maze` task: does the deterministic policy learn to go around the wall?
# 3. Command a different goal: with `params` from `sm.load_policy(run_dir)` as above, roll out
#    `sm.policy_greedy(params, s, g)` for a goal the warm-up visited, e.g. g = (3.5, 5.5). Where does it go?
