# %% [markdown]
# # 4. The actor, and Algorithm 1
#
# The policy $\pi(a \mid s, g)$ is a tanh-Gaussian MLP on $(s, g)$. It is trained to choose actions the critic
# scores highly (Eq. `eq:actor-loss`):
# $$\max_\pi\ \mathbb{E}\big[\phi(s, a)^\top \psi(g) + \alpha\, \mathcal{H}(\pi(\cdot \mid s, g))\big],
#   \quad a \sim \pi(\cdot \mid s, g).$$
#
# $\alpha$ weighs the policy's entropy. The paper calls it adaptive (its table: target entropy 0); the release
# ran $\alpha = 0$ (`entropy="off"`, as `--preset paper` does); the default adapts it toward SAC's target
# $-\dim(A) = -2$ (`entropy="adaptive"`, `target_entropy=-2`).
#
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
STEPS = 16_000 if CI else 100_000  # both before any first success (64-64's earliest over 20 seeds: 142,600)

# %%
import json
import tempfile
from pathlib import Path

import numpy as np
from IPython.display import Image, display
from matplotlib.figure import Figure

import analysis
import sgcrl_mini as sm
import training
import tasks

# %% [markdown]
# ## The actor's goals
#
# In the released actor loss (`actor_goals="mixed"`; the paper's Eq. `eq:actor-loss` writes goals drawn from
# the replay's marginal), row $i$ of the actor's batch is asked to reach its own future state $g_i$ and row
# $B + i$ to reach $g_{i-1}$, the future state of another episode:

# %%
config = sm.make_config("default", actor_goals="mixed")
batch = sm.Batch(*(np.arange(8, dtype=np.float32)[:, None] * np.ones((1, 2), np.float32) + k
                   for k in (0.0, 0.0, 100.0, 200.0, 200.0)))  # s, a, future, commanded goal, s*
states, distinct_goals, rows = sm.actor_goals(batch, config)  # row k is asked to reach distinct_goals[rows[k]]
goals = distinct_goals[rows]  # the 2B goals written out; the critic computes ψ once per distinct goal
print("states:", np.asarray(states[:, 0]))
print("goals: ", np.asarray(goals[:, 0]), " (100 + i: own future; then rolled)")
assert np.array_equal(states, np.concatenate([batch.state, batch.state]))  # 2B rows
assert np.array_equal(goals[:8], batch.future_state) and np.array_equal(goals[8:], np.roll(batch.future_state, 1, 0))
assert not np.isin(np.asarray(batch.commanded_goal), np.asarray(goals)).any()  # s* (here 200 + i) is not a goal

# %% [markdown]
# The default preset asks every row for its episode's $s^*$ instead (`actor_goals="single"`), stored with the
# episode (on a single-goal run, the goal it was commanded): the actor then maximises the similarity to $s^*$
# alone, the reading of Bastankhah et al. (2026). The paper ran this single-goal actor loss as an ablation and
# found it worse (fig. `ablations`: it "degrades performance"). Here, at the default's scale with 64-64
# networks, it, the bounded critic and a lower entropy target solved 16 of 20 spiral seeds by 4M env steps
# where the paper's critic and actor solved 3 of 10 by 8M; with the mixed goals alone put back, 0 of 10
# against 6 of 10 by 2M (README, "Status of the spiral").

# %%
states, distinct_goals, rows = sm.actor_goals(batch, sm.make_config("default"))
print("single:", np.asarray(states[:, 0]), "->", np.asarray(distinct_goals[rows][:, 0]))
assert np.array_equal(distinct_goals[rows], batch.single_goal) and len(states) == 8  # B rows, each asked for s*

# %% [markdown]
# ## A short SGCRL run on the spiral
#
# `training.train` is the whole of Algorithm 1: warm-up with random actions, then rounds of collection with $s^*$
# (one episode in each of its `num_envs` = 16 environments, so a run ends at the end of the round that
# reaches `env_steps`) and fused updates; it evaluates the deterministic policy $\tanh(\text{mean})$ on $s^*$ about
# every `eval_every` env steps (10,000 by default; here a twentieth of the run) and logs every training episode.
# (`sgcrl-mini train spiral` runs the same function.)

# %%
spiral = tasks.get_task("spiral")
run_dir = Path(tempfile.mkdtemp()) / "spiral"
# 64-64 networks and a 10k warm-up, the default until 2026-12-22: slower to explore, so the parking shows
config = sm.make_config("default", task="spiral", env_steps=STEPS, eval_every=max(STEPS // 20, 1000),
                        hidden=(64, 64), warmup_steps=10_000)
summary = training.train(config, run_dir)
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
# The bottom-right panel of the top block ("evaluation trajectories") draws the evaluation trajectory at
# points of training, from dark (early) to bright (late). In the paper, the trajectories move outward along the corridor before the first success. In this
# implementation they do too, but late: usually for its first few hundred thousand env steps, often a million,
# the learned policy drives straight toward $(10, 10)$ and stops in the corner of cell $(7, 6)$, 51 cells from
# the goal. $\psi(s^*)$ is
# the critic's extrapolation (notebook 3), and it rises in a straight line toward $(10, 10)$ (BENCHMARKS.md,
# Findings), so the greedy action points down-right, into that corner. A run of this notebook's size shows
# only that fixed point: most evaluations end there, and none succeeds. Later most seeds let go of the corner,
# and then their episodes run along the whole corridor within a hundred thousand env steps
# (README, "Status of the spiral", and RESULTS.md: with these 64-64 networks and the default's options, 8 of 10
# seeds solved the spiral by 4M env steps, in a median of 1.43M; with the default's 256-256 and 14k warm-up, 9 of
# seeds 0-9 by 0.43M).
# The next section shows a seed that did.

# %%
print("where each evaluation ended, in cells from s* along the corridor:",
      [row["eval/final_goal_distance_cells"] for row in rows])
assert tasks.maze_distances(spiral.walls, (7, 6))[10, 10] == 51
ends = [row["eval/final_goal_distance_cells"] for row in rows]
assert summary["best_eval_success"] == 0 and ends.count(51) > 0.8 * len(ends)

# %% [markdown]
# ## A seed in which exploration emerges
#
# `results/spiral_emergence_default_seed2.json` is the record of one long run (seed 2 of the 64-64 default's
# `sgcrl-mini train spiral --seeds 0-9 --hidden 64,64 --warmup-steps 10000 --steps 4000000 --out runs/default`, 1,977 s for the ten seeds on two cores;
# the record is written by
# `python benchmarks/results_files.py emergence runs/default/seed2 results/spiral_emergence_default_seed2.json
# 1000000,1100800,1190400,4000000`): its evaluations, the closest approach of its training episodes to $s^*$,
# and the greedy evaluation trajectory at four points. For 1M env steps its greedy episodes end 45 or more
# cells from $s^*$; then, with no reward and nothing changed, its training episodes go round the corridor
# within 0.1M env steps, reach $s^*$, and the greedy policy follows them.

# %%
record = json.loads((Path(analysis.__file__).parent / "results" / "spiral_emergence_default_seed2.json").read_text())
evals, episodes = record["evaluations"], record["episodes"]

figure = Figure(figsize=(12, 4), layout="constrained")
curve, closest, maze = figure.subplots(1, 3)
curve.plot(np.array(evals["env_steps"]) / 1e6, evals["eval_success"], lw=1, label="eval success on s*")
curve.plot(np.array(evals["env_steps"]) / 1e6, np.array(evals["cells_visited"]) / 55, label="cells visited / 55")
curve.set(xlabel="env steps (millions)", title="evaluations")
curve.legend()
closest.plot(np.array(episodes["env_steps"]) / 1e6, episodes["closest_goal_distance_cells"])
closest.set(xlabel="env steps (millions)", ylabel="cells from s*",
            title=f"training episodes: closest to s* (best of {episodes['per']})")
analysis.draw_maze(maze, spiral)
for steps, states in record["trajectories"].items():
    states = np.array(states)
    maze.plot(states[:, 1], states[:, 0], lw=2, label=f"{int(steps) / 1e6:.2f}M")
maze.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0))
maze.set_title("greedy episode on s*")
figure.savefig(run_dir / "emergence.png")
display(Image(filename=run_dir / "emergence.png"))

# %%
steps, ends = np.array(evals["env_steps"]), np.array(evals["final_goal_distance_cells"])
frontier = evals["closest_goal_distance_cells"][0]  # the random warm-up's closest approach to s*
first_good = steps[np.argmax(np.array(evals["eval_success"]) >= 0.9)]
past_warmup = np.array(episodes["env_steps"])[np.argmax(np.array(episodes["closest_goal_distance_cells"]) < frontier)]
print(f"warm-up's frontier: {frontier:.0f} cells from s*; episodes first went past it by {past_warmup:,} env "
      f"steps; first successful training episode: episode {record['first_success_episode']:,}; first greedy "
      f"evaluation with success >= 0.9 at {first_good:,} env steps")
assert (ends[steps <= 1_000_000] >= 45).all()  # parked: every evaluation ends 45 cells or more from s*
assert past_warmup < 1_000_000 < record["first_success_episode"] * spiral.episode_length < first_good < 1_200_000
assert evals["eval_success"][-1] >= 0.9  # the episodes led, the greedy policy followed, and it stayed solved

# %% [markdown]
# ## The trained policy, loaded back
#
# `training.load_policy(run_dir)` reads a run's config and policy parameters from its checkpoint (what
# `sgcrl-mini eval RUN` does); `sm.policy_greedy(params, states, goals)` is the deterministic action
# $\tanh(\text{mean})$ for a batch of states and goals, and `sm.evaluate` rolls it out commanded with $s^*$.

# %%
config, params = training.load_policy(run_dir)
action = np.asarray(sm.policy_greedy(params, np.array([spiral.start]), np.array([spiral.goal])))[0]
metrics, evaluated = sm.evaluate(params, spiral, spiral.make_envs(1, seed=0))
path = evaluated.observations[0]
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
# 3. Command a different goal: with `params` from `training.load_policy(run_dir)` as above, roll out
#    `sm.policy_greedy(params, s, g)` for a goal the warm-up visited, e.g. g = (3.5, 5.5). Where does it go?
