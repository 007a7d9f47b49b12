# %% [markdown]
# # 7. Why the agent explores: the goal-similarity picture
#
# The paper admits that "we lack a clear theoretical understanding of why it works so effectively".
# Bastankhah, Liu, Arumugam, Griffiths and Eysenbach ("Demystifying the Mechanisms Behind Emergent Exploration in
# Goal-conditioned RL", ICLR 2026, arXiv 2510.14129) propose one. The actor, commanded with $s^*$,
# climbs $f(s, a, s^*) = \phi(s, a)^\top \psi(s^*)$ (the paper trains it on other goals and it generalises to
# $s^*$; the default preset trains it on $s^*$ itself), an *implicit reward*: how similar the critic finds a
# state to the goal. Contrastive learning pushes the representations of states that failing episodes visit
# *away* from $\psi(s^*)$ — they are never followed by $s^*$ — so the visited region grows less attractive than the
# unvisited frontier, and the agent is pushed outward until it finds the goal, after which it exploits.
#
# This notebook tests that hypothesis on the paper's spiral maze with the real algorithm, read from saved
# results (no training here). Every SGCRL run of `sgcrl-mini train` on a maze logs, at every evaluation, the **goal
# similarity map**: for each free cell $c$, $f(c, \pi(c, s^*), s^*)$ with the greedy action commanded with $s^*$
# (`similarity.jsonl`; `sgcrl-mini plot RUN` draws it). The record read here holds two seeds of one real
# ten-seed run of the default preset as it was before 2026-12-21, with the paper's unbounded critic and 64-64 networks,
#
# ```
# sgcrl-mini train spiral --seeds 0-9 --steps 4000000 --hidden 64,64 --no-repr-norm --actor-goals mixed --target-entropy 0 --warmup-steps 10000 --out runs/default-4m
# python benchmarks/results_files.py similarity results/why-it-explores.json 10 runs/default-4m/seed5 runs/default-4m/seed6
# ```
#
# seed 5, in which exploration emerged and the greedy policy solved the spiral, and seed 6, which never left the
# cells of its random warm-up.

# %%
import json
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

import analysis
import tasks

spiral = tasks.get_task("spiral")
record = json.loads((Path(analysis.__file__).parent / "results" / "why-it-explores.json").read_text())
emerged, parked = record["runs"]["seed5"], record["runs"]["seed6"]
for name, run in (("emerged", emerged), ("parked", parked)):
    evals = run["evaluations"]
    solved = next((s for s, e in zip(evals["env_steps"], evals["eval/success"]) if e >= 0.9), None)
    print(f"{name}: seed {run['seed']}, first training episode to reach s*: {run['first_success']}, "
          f"first evaluation >= 0.9 at {solved} env steps, cells visited at the end {evals['train/cells_visited'][-1]}")

# %% [markdown]
# ## The map over training
#
# Four evaluations of each seed, on one colour scale (symmetric-log: the critic's values over cells it has never
# seen grow to thousands, while visited cells stay near zero). The cells training had visited by then are
# outlined in blue; the red diamond is the start, the star $s^*$.

# %%
def four_maps(run):
    maps = run["maps"]
    return [maps[0], maps[len(maps) // 3], maps[2 * len(maps) // 3], maps[-1]]


chosen = {"emerged (seed 5)": four_maps(emerged), "parked (seed 6)": four_maps(parked)}
norm = analysis.similarity_norm([row for rows in chosen.values() for row in rows])
figure = Figure(figsize=(16, 8), layout="constrained")
axes = figure.subplots(2, 4)
for ax_row, (name, rows) in zip(axes, chosen.items()):
    for ax, row in zip(ax_row, rows):
        image = analysis.draw_similarity_map(ax, spiral, row, norm)
    ax_row[0].set_ylabel(f"{name}\nrow")
figure.colorbar(image, ax=axes, shrink=0.6, label="f(c, π(c, s*), s*)")
figure

# %% [markdown]
# ## Visited against unvisited cells
#
# The hypothesis predicts that the cells failing episodes visit become *less* similar to $s^*$ than the cells
# they have not visited. `metrics.jsonl` logs the mean of the map over each set at every evaluation.

# %%
figure = Figure(figsize=(14, 4), layout="constrained")
axes = figure.subplots(1, 2, sharey=True)
for ax, (name, run) in zip(axes, (("emerged (seed 5)", emerged), ("parked (seed 6)", parked))):
    evals = run["evaluations"]
    steps = np.array(evals["env_steps"]) / 1e6
    for key, label in (("similarity/visited_mean", "visited cells"), ("similarity/unvisited_mean", "unvisited cells")):
        ax.plot(steps, np.array(evals[key], dtype=float), label=label)  # a gap where all cells were visited
    if run["first_success"]:
        ax.axvline(run["first_success"]["env_steps"] / 1e6, color="gold", label="first training episode at s*")
    ax.set(title=name, xlabel="env steps (millions)", yscale="symlog")
    ax.legend()
axes[0].set_ylabel("mean f(c, π(c, s*), s*)")
figure


# %%
def fraction(run, test, after=500_000, before=None):
    """The fraction of a run's evaluations in (after, before) for which test(evaluation) holds, over those for
    which it says anything (not None)."""
    evals = run["evaluations"]
    rows = [{key: values[i] for key, values in evals.items()} for i in range(len(evals["env_steps"]))]
    verdicts = [test(r) for r in rows if r["env_steps"] > after and (before is None or r["env_steps"] < before)]
    verdicts = [v for v in verdicts if v is not None]
    return sum(verdicts) / len(verdicts)


def frontier(r):
    """Unvisited cells more similar to s* than visited ones (None once every cell is visited)."""
    if r["similarity/unvisited_mean"] is None:
        return None
    return r["similarity/unvisited_mean"] > r["similarity/visited_mean"]
found_at = emerged["first_success"]["env_steps"]
print(f"unvisited more similar than visited: emerged seed before it found s* "
      f"{fraction(emerged, frontier, before=found_at):.2f}, parked seed {fraction(parked, frontier):.2f} "
      "of the evaluations after 0.5M env steps")
assert fraction(emerged, frontier, before=found_at) > 0.9 and fraction(parked, frontier) > 0.9

# %% [markdown]
# **Where the figures agree with the hypothesis.** In both seeds, once the critic has trained for half a
# million env steps, the unvisited cells are more similar to $s^*$ than the visited ones at almost every
# evaluation: the visited region has been pushed away from the goal, as the analysis predicts.
#
# **Where they disagree.** The push does not tell the parked seed where to go. The map's peak is not at the
# frontier of the corridor — the next unvisited cell along the maze — but at $s^*$ itself or a cell beside it,
# on the other side of the walls: the critic extrapolates from the coordinates and ranks the cells nearest
# $s^*$ *in a straight line* highest, cells no episode has ever been in.

# %%
def peak_near_goal(r):
    return abs(r["similarity/peak_cell"][0] - 10) + abs(r["similarity/peak_cell"][1] - 10) <= 2


print(f"the map peaks within 2 cells of s*: parked seed {fraction(parked, peak_near_goal):.2f}, emerged seed "
      f"before it found s* {fraction(emerged, peak_near_goal, before=found_at):.2f}, after "
      f"{fraction(emerged, peak_near_goal, after=found_at):.2f}")
assert fraction(parked, peak_near_goal) > 0.8 and fraction(emerged, peak_near_goal, before=found_at) > 0.8


# %% [markdown]
# Over the cells it has never seen the critic's values run away: the largest of them
# (`similarity/unvisited_max`) grows past ten thousand while a seed is parked (about 90,000 in seed 5 before it
# emerged; past 200,000 in seed 6, which stayed parked). In the seed that emerged it
# collapsed, from about 90,000 to about 50, over the 0.12M env steps in which its training episodes went down
# the corridor (the cells visited grew from 14 to 53), as the first of them reached $s^*$.

# %%
def unvisited_max(run, after=0, before=float("inf")):
    evals = run["evaluations"]
    return [m for steps, m in zip(evals["env_steps"], evals["similarity/unvisited_max"])
            if after <= steps < before and m is not None]


print(f"largest value over unvisited cells: parked seed at the end {unvisited_max(parked)[-1]:,.0f}; emerged seed "
      f"in the 0.4M env steps before it found s* up to {max(unvisited_max(emerged, found_at - 400_000, found_at)):,.0f},"
      f" after it at most {max(unvisited_max(emerged, found_at)):,.0f}")
assert unvisited_max(parked)[-1] > 2e5 and max(unvisited_max(emerged, found_at - 400_000, found_at)) > 1e4
assert max(unvisited_max(emerged, found_at)) < 1e3


# %% [markdown]
# ## Exercise: predict where a parked seed's greedy episode ends
#
# If the greedy policy simply steers at the map's peak, a point pushed straight at the peak cell, sliding along
# the walls as the maze's dynamics allow, should end where the greedy evaluation episode ends. Before running the
# next cell, look at the maps above and guess the cell; then check the guess against every evaluation of the
# parked seed. (Try the emerged seed after it solved too: does the prediction still hold once the policy knows
# the corridor?)

# %%
def steered_at(target, task=spiral):
    """The final cell of one episode from the start whose every action points straight at ``target``."""
    envs = task.make_envs(1, 0)
    state, _ = envs.reset()
    for _ in range(task.episode_length):
        state, _ = envs.step(np.clip(3.0 * (np.asarray(target) + 0.5 - state), -1.0, 1.0))
    return tuple(int(x) for x in np.floor(state[0]))


def predicted(run, after=500_000, before=None):
    """The fraction of evaluations whose greedy episode ended within one cell of the steered-at-the-peak one."""
    ends = {}
    def agrees(r):
        peak = tuple(r["similarity/peak_cell"])
        ends.setdefault(peak, steered_at(peak))
        return abs(ends[peak][0] - r["final_cell"][0]) + abs(ends[peak][1] - r["final_cell"][1]) <= 1
    return fraction(run, agrees, after, before), ends


share, ends = predicted(parked)
print(f"parked seed: the greedy episode ends where steering at the peak ends in {share:.2f} of its evaluations "
      f"after 0.5M env steps; peak -> end: {ends}")
solved_at = next(s for s, e in zip(emerged["evaluations"]["env_steps"], emerged["evaluations"]["eval/success"])
                 if e >= 0.9)
between, after_solved = predicted(emerged, found_at, solved_at)[0], predicted(emerged, solved_at)[0]
print(f"emerged seed: {between:.2f} between its first success in training and its first solved evaluation, "
      f"{after_solved:.2f} after")
assert share > 0.8 and after_solved < 0.3

# %% [markdown]
# **What it says about why a seed parks.** The parked seed's greedy policy drives straight at the map's peak,
# beside $s^*$ through the walls, and stops where the walls stop it, in the corner of cell (7, 6) (or, when the
# peak sits higher up the right-hand column, of (6, 6)); its training episodes, the same policy with noise,
# stay in the cells around it. The contrastive push away from the visited cells is there, as the analysis
# says, but the critic has no visited cell near $s^*$ to learn the walls from, so the implicit reward points
# through a wall, and its values there run away. Exploration emerged in the seed whose noisy episodes went
# far enough along the corridor: the runaway values collapsed as soon as the critic saw those states, the map's
# peak left $s^*$ for the corridor (the top-right corner, (1, 10)), the episodes reached $s^*$, and, a million
# env steps later, the greedy policy stopped obeying the straight line (the last two fractions). In this
# picture a bounded critic, one whose values over unseen cells cannot run away, is the experiment to try next.
# It was tried: the default preset now bounds the critic (`repr_norm`) and, with the actor trained on $s^*$ and
# a lower entropy target, solved 16 of 20 spiral seeds by 4M env steps with 64-64 networks, 15 of 20 by 2M
# with the paper's 256-256, its width since 2026-12-22, and 18 of 20 by 0.61M with the release's 14k random
# warm-up, its warm-up since 2026-12-24 (README, "Status of the spiral").
#
# *Further exercises.* (1) Does a seed's `similarity/unvisited_max` in `metrics.jsonl` predict, early on, whether
# it will park? Compare the ten seeds of a `--seeds 0-9` run. (2) Train with the default, whose `--repr-norm` bounds the
# critic's values to the cosine over a temperature: does the peak leave $s^*$ for the corridor's frontier?
