# %% [markdown]
# # 5. Why does it work? The ablations
#
# The paper tests which ingredients matter (figs. `envs`, `ablations`, `monolithic`):
#
# * **single vs range-of-difficulties exploration** — command $s^*$ in every episode, or sample a start and a
#   goal per episode (the original contrastive RL);
# * **many-goal vs single-goal actor loss** — train the actor on future and rolled goals, or only on $s^*$;
# * **inner-product vs monolithic critic** — $\phi(s,a)^\top\psi(g)$ against one network $Q(s, a, g)$.
#
# Each is a flag of `sgcrl-mini train` and of `sgcrl-mini ablate`, which runs every variant over seeds and
# reports mean ± standard error. Here a small version runs live; the measured tables are in RESULTS.md.

# %% tags=["parameters"]
import os

CI = os.environ.get("SGCRL_NOTEBOOK_BUDGET") == "ci"
TASK, STEPS, SEEDS = ("open", 3_200, 2) if CI else ("u-maze", 100_000, 3)

# %%
import dataclasses
import tempfile
from pathlib import Path

import jax
import matplotlib.pyplot as plt
import numpy as np
from IPython.display import Image, display

import analysis
import sgcrl_mini as sm
import training
import tasks

base = sm.make_config("default", task=TASK, env_steps=STEPS, eval_every=max(STEPS // 10, 800),
                      warmup_steps=min(10_000, STEPS // 4), hidden=(64, 64))  # a quarter of the default's width: quick
variants = analysis.ablation_variants(base, {"explore": ["multi"]})
root = Path(tempfile.mkdtemp())
runs = {}
for name, config in variants.items():
    for seed in range(SEEDS):
        run_dir = root / name / f"seed{seed}"
        training.train(dataclasses.replace(config, seed=seed), run_dir)
        runs.setdefault(name, []).append(analysis.read_run(run_dir))
results = analysis.summarize(runs)
for name, entry in results.items():
    print(f"{name:16s} final eval success {entry['final_eval_success']:.2f} ± {entry['final_eval_success_se']:.2f}"
          f" | cells visited {entry['cells_visited']:.1f} ± {entry['cells_visited_se']:.1f}")

# %% [markdown]
# `analysis.plot_comparison` draws the learning curves of every variant, mean ± standard error over the seeds,
# into a PNG file (as `sgcrl-mini ablate` does): evaluation success on $s^*$, cells visited, and the closest
# approach to $s^*$ in cells of maze distance.

# %%
analysis.plot_comparison(runs, root / "comparison.png", title=f"{TASK}: single vs multi-goal exploration")
display(Image(filename=root / "comparison.png"))

# %% [markdown]
# The two variants differ in more than collection: an actor commanded with sampled goals must learn them, so
# under `explore=multi` the variant's actor goes back to the mixed goals of the release (`config.applicable`),
# where the default's actor is trained on $s^*$ alone (`variants["explore=multi"].actor_goals` is `"mixed"`);
# to vary collection alone, ablate `actor_goals` too and compare matching cells.
#
# Three seeds are an anecdote, not a comparison. On the open room (the CI budget) both variants' deterministic
# policies reach the far corner. On the u-maze, the goal behind a wall, one full-size run (2026-12-24, the 2-core
# machine) ended with range-of-difficulties collection solving 2 of 3 seeds by 100k env steps and single-goal
# collection none, though two single-goal seeds had reached s* in training (episodes 518 and 681): on a maze this
# small, episodes that start anywhere meet the goal from the first. What always differs is coverage.
# Range-of-difficulties episodes start anywhere in the maze, so they visit every free cell in every seed;
# single-goal episodes all start at the same state and visit only the cells they get to (15 to 17 of the u-maze's
# 17 in that run). On the spiral (55 free cells, s* 54 from the start) single-goal collection wins: with the
# default's options and 64-64 networks, 8 of 10 seeds solved against 1 of 10 by 4M env steps (README).

# %%
single, multi = results["explore=single"], results["explore=multi"]
free_cells = int((tasks.get_task(TASK).walls == 0).sum())
assert multi["cells_visited"] == free_cells and multi["cells_visited_se"] == 0  # every free cell, every seed
if TASK == "open":  # both reach the far corner, and single-goal episodes walk the whole room
    assert single["final_eval_success"] == multi["final_eval_success"] == 1.0
    assert single["cells_visited"] == free_cells

# %% [markdown]
# ## ψ-norm maps
#
# The paper's appendix (fig. `repr`) plots $\|\psi(g)\|^2$ over goals from an early checkpoint and finds the
# walls of the environment in it. The same map over the spiral, for a critic trained on 64 random walks from
# the start (200 updates at the CI budget, 2,000 at full size), next to the same critic at initialisation:

# %%
spiral = tasks.get_task("spiral")
# the paper's ψ (the default's has unit length), at 64-64 to stay quick
config = sm.make_config("default", batch_size=64, repr_norm=False, hidden=(64, 64))
rng = np.random.default_rng(0)
envs = spiral.make_envs(64, seed=0)
episodes = sm.collect_episodes(envs, lambda s, g, t: rng.uniform(-1, 1, (64, 2)), multi_goal=False)
buffer = sm.add_episodes(sm.init_buffer(64, 100, 2, 2), episodes.observations, episodes.actions,
                         episodes.commanded_goals)
state = sm.init_train_state(jax.random.key(0), config, 2, 2)
_, _, grid = analysis.view_goals(spiral, "floor")  # (row, col) goals, ten to a cell: (111, 111, 2)


def psi_norms(critic_params):
    """‖ψ(g)‖² over the grid of goals (what `sgcrl-mini plot RUN --psi-norms` draws for a run). (111, 111)"""
    (floor,) = analysis.psi_norm_views(critic_params, spiral)
    return floor.values


def quadratic_fit(values):
    """The fraction of the variance of ``values`` over the grid that a quadratic in (row, col) explains."""
    row, col = grid[..., 0].ravel(), grid[..., 1].ravel()
    basis = np.stack([np.ones_like(row), row, col, row**2, col**2, row * col], 1)
    residual = values.ravel() - basis @ np.linalg.lstsq(basis, values.ravel(), rcond=None)[0]
    return 1 - residual.var() / values.var()


initial_norms = psi_norms(state.critic_params)
for i in range(4 if CI else 40):
    state, _ = sm.train_steps(state, buffer, jax.random.key(i), config, 50)
norms = psi_norms(state.critic_params)
fig, axes = plt.subplots(1, 2, figsize=(11, 5))
for ax, values, title in ((axes[0], initial_norms, "at initialisation"), (axes[1], norms, "after training")):
    image = ax.imshow(values, extent=(0, 11, 11, 0), cmap="viridis")
    ax.contour(np.kron(spiral.walls, np.ones((10, 10))), levels=[0.5], colors="w", extent=(0, 11, 0, 11))
    fig.colorbar(image, ax=ax, label="‖ψ(g)‖²")
    ax.set_title(f"‖ψ(g)‖² {title}")
    ax.set_xlabel("col")
    ax.set_ylabel("row")
fig.suptitle("goal-representation norms over the spiral (walls in white)")
plt.show()
peaks = [tuple(float(x) for x in grid[np.unravel_index(v.argmax(), v.shape)]) for v in (initial_norms, norms)]
lows = [tuple(float(x) for x in grid[np.unravel_index(v.argmin(), v.shape)]) for v in (initial_norms, norms)]
print(f"largest ‖ψ(g)‖²: {initial_norms.max():.0f} at initialisation, {norms.max():.0f} after training, at "
      f"{peaks[1]}; a quadratic in (row, col) explains {quadratic_fit(norms):.1%} of the trained map's variance")

# %% [markdown]
# At this length of training the map has no walls in it. Like the untrained critic's, it is a smooth bowl in
# the coordinates, lowest in the top-left corner and highest in the bottom-right one, $(11, 11)$, beyond
# $s^*$, where no walk went: a quadratic in (row, col) explains more than 99% of its variance. Training has
# made the bowl steeper, not more detailed. The paper's own map is of sawyer-bin; RESULTS.md draws it for a
# checkpoint of the paper's critic at 100k env steps (`sgcrl-mini plot RUN --psi-norms`), and finds the same:
# a bowl around where the block lay, no wall.

# %%
assert quadratic_fit(norms) > 0.99  # a smooth bowl: no walls
assert peaks == [(11.0, 11.0)] * 2 and lows == [(0.0, 0.0)] * 2 and norms.max() > initial_norms.max()

# %% [markdown]
# ## The measured comparisons
#
# Runs that separate variants take millions of env steps and ten seeds, hours on a laptop; their results are
# saved in `results/` (the `results.json` that `sgcrl-mini ablate` writes, or the same summary of group
# directories), and RESULTS.md gives each its command, wall time and verdict. Three of them, read back:
#
# * **SGCRL against the reward-driven baselines on the u-maze** (fig. `baselines`): at 64k env steps, against
#   the paper's learner (the default before 2026-12-21), SAC + HER, given the sparse reward and relabelled
#   goals, solves it where SGCRL does not. With today's default at 256k (`results/umaze-baselines-default.json`)
#   SGCRL solves 5 of 10 seeds and SAC + HER still all 10.
# * **The same on the spiral** (the default before 2026-12-21, the paper's critic): SAC + HER, run 8M env
#   steps, parks in every seed for its first 4M and reaches s* in two seeds near the end, more than twice as
#   many episodes in as the SGCRL settings whose seeds reach it (the within-episode refresh, run 4M, and the
#   paper's update ratio, 2M; none of either solves reliably). Plain SAC, 8M, solved one seed of ten (seed 0,
#   from 1.10M) and kept it.
# * **The impossible goal against a reachable one in the same place** (fig. `impossible`): both agents head
#   for their goal and stop against the same walls; they visit the same cells.

# %%
import json

saved = Path(analysis.__file__).parent / "results"


def table(name: str) -> dict:
    results = json.loads((saved / f"{name}.json").read_text())["results"]
    print(name)
    for variant, entry in results.items():
        print(f"  {variant:30s} best eval success {entry['best_eval_success']:.2f}"
              f" ± {entry['best_eval_success_se']:.2f}"
              f" | seeds never at s*: {entry['never_succeeded']}/{len(entry['seeds'])}"
              f" | cells visited {entry['cells_visited']:.1f} ± {entry['cells_visited_se']:.1f}")
    return results


umaze, spiral, impossible = table("umaze-baselines"), table("spiral-baselines"), table("impossible-control")
display(Image(filename=saved / "spiral-baselines.png"))
display(Image(filename=saved / "impossible-ends.png"))

# %%
# u-maze: SAC + HER reaches s* in every seed and solves it at some evaluation more often than SGCRL does.
assert umaze["algo=sac-her"]["never_succeeded"] == 0 and umaze["algo=sgcrl"]["never_succeeded"] > 0
assert umaze["algo=sac-her"]["best_eval_success"] > umaze["algo=sgcrl"]["best_eval_success"]
# spiral: SAC + HER reaches s* in fewer seeds than SGCRL with the within-episode refresh, and more than twice
# as many episodes in as either SGCRL setting that reaches it (its run had two to four times their env steps).
her, sgcrl = spiral["algo=sac-her (8M)"], spiral["sgcrl --refresh-every 5"]
ratio1 = spiral["sgcrl --updates-per-env-step 1 (2M)"]
assert her["never_succeeded"] > sgcrl["never_succeeded"]
assert her["first_success_episode"] > 2 * max(sgcrl["first_success_episode"], ratio1["first_success_episode"])
# impossible goal and control at 8M env steps: neither solved, the impossible goal never reached (it cannot be),
# and the same cells within two standard errors.
stuck, control = impossible["task=impossible"], impossible["task=impossible-control"]
assert stuck["solved"] == control["solved"] == 0 and stuck["never_succeeded"] == 10
assert abs(stuck["cells_visited"] - control["cells_visited"]) < 2 * max(stuck["cells_visited_se"],
                                                                        control["cells_visited_se"])

# %% [markdown]
# With the default as it was on 2026-12-17 (the paper's critic and mixed actor goals, target entropy 0, 64-64
# networks, batch 32), the paper's fig. `ablations` grid, ten seeds × 2M env steps each cell (RESULTS.md's
# appendix has the commands; half an hour to an hour each on two cores): single-goal collection with the mixed
# actor loss (SGCRL), with a single-goal actor loss, and range-of-difficulties collection (CRL) with each of the
# two. Then, for fig. `monolithic`, ten seeds of each critic at 2M env steps, and the two critics fitted for 20k
# updates to the *same* random-walk episodes and scored on held-out ones (`benchmarks/critic_accuracy.py`), which
# the training runs cannot do: each critic there sees its own agent's data.

# %%
grid = table("spiral-grid-2m")
display(Image(filename=saved / "spiral-grid-2m.png"))
runs_by_critic = table("spiral-critic-2m")
display(Image(filename=saved / "spiral-critic-2m.png"))
critics = json.loads((saved / "critic-accuracy.json").read_text())["results"]
held_out = {name: np.asarray(rows)[:, -1, :2].mean(0) for name, rows in critics.items()}  # (accuracy, loss)
for name, (accuracy, loss) in held_out.items():
    print(f"  {name:18s} after 20k updates: held-out accuracy {accuracy:.3f} (chance {1 / 32:.3f}), loss {loss:.3f}")

# %%
sgcrl_2m, single_actor, crl, crl_single_actor = grid.values()
# With that default nothing separates at 2M: at most one seed of ten solved in any cell (the single-goal actor
# loss's seed 0). The default of 2026-12-21 (its options, 64-64) solved 6 of 10 by 2M, against 0 of 10 with
# mixed actor goals (README).
assert sgcrl_2m["solved"] == 0 and single_actor["solved"] == 1 and crl["solved"] == crl_single_actor["solved"] == 0
# Random starts: range-of-difficulties collection visits all 55 cells in every seed, and its critic's batches
# are the easiest to tell apart; the accuracy a run logs follows its data, not only its critic.
for multi in (crl, crl_single_actor):
    assert multi["cells_visited"] == 55 and multi["cells_visited_se"] == 0
    assert multi["critic_accuracy"] > 3 * max(sgcrl_2m["critic_accuracy"], single_actor["critic_accuracy"])
# Both critics solve no seed by 2M; the monolithic one reached s* in training first (one seed, episode 4,364) and
# its accuracy on its own replay is the higher, twice the inner product's.
inner, monolithic = runs_by_critic.values()
assert inner["solved"] == monolithic["solved"] == 0
assert monolithic["first_success_episode"] < inner["first_success_episode"]
assert monolithic["critic_accuracy"] > 2 * inner["critic_accuracy"]
# On the same data the monolithic critic ranks the true future first more often, the inner product has the lower
# loss: on random-walk data the monolithic critic ranks futures at least as well.
for data in ("maze", "warmup"):
    assert held_out[f"{data}/monolithic"][0] > held_out[f"{data}/inner"][0]
    assert held_out[f"{data}/monolithic"][1] > held_out[f"{data}/inner"][1]

# %% [markdown]
# With the default as it was before 2026-12-21 (the paper's critic and mixed actor goals, target entropy 0) at its
# 8M env steps, the same grid's four cells (`sgcrl-mini ablate --grid explore,actor-goals`, 52, 42, 52 and 41
# minutes on two cores on a fast day). At 8M that default solves some seeds, and both of the paper's comparisons
# point its way (the default of 2026-12-21 reversed the actor-goal one): single-goal collection with the mixed
# actor loss solves more seeds than a single-goal actor loss (fig. `ablations`) and than range-of-difficulties
# collection (fig. `envs`). At ten seeds neither gap is significant: 3 of 10 against 1 of 10 each. With
# range-of-difficulties collection a single-goal actor loss solves 3 of 10 too, none of them for long.

# %%
grid_8m = table("spiral-grid-8m")
display(Image(filename=saved / "spiral-grid-8m.png"))

# %%
sgcrl_8m, single_actor_8m, crl_8m, crl_single_actor_8m = grid_8m.values()
assert sgcrl_8m["solved"] == crl_single_actor_8m["solved"] == 3 and single_actor_8m["solved"] == crl_8m["solved"] == 1
# The exploration that gives single-goal SGCRL its solves is the seed lottery of the study notebooks: its seeds
# that solve are the ones whose training reached s* at all.
assert sgcrl_8m["never_succeeded"] == 10 - sgcrl_8m["solved"]
# Range-of-difficulties collection visits every cell; its solves did not last.
assert crl_8m["cells_visited"] == crl_single_actor_8m["cells_visited"] == 55
assert max(crl_8m["final_eval_success"], crl_single_actor_8m["final_eval_success"]) < sgcrl_8m["final_eval_success"]

# %% [markdown]
# And the two critics at 8M (`sgcrl-mini ablate --critic monolithic`, 3.4 h on two cores on a fast day; its
# inner-product arm is the grid's default cell above). The monolithic critic solves one seed of ten against the
# inner product's three, the paper's direction (Fisher's exact test p = 0.58, which `ablate` prints beside the
# table), while it explores as far and fits its own replay better.

# %%
critic_8m = table("spiral-critic-8m")
display(Image(filename=saved / "spiral-critic-8m.png"))

# %%
inner_8m, monolithic_8m = critic_8m.values()
assert inner_8m["solved"] == 3 and monolithic_8m["solved"] == 1
assert monolithic_8m["solved_p"] > 0.5  # ten seeds cannot separate 1 of 10 from 3 of 10
# Exploration is not where they differ: the cells visited agree, and the monolithic critic's accuracy is higher.
assert monolithic_8m["cells_visited_p"] > 0.5 and monolithic_8m["cells_visited"] >= inner_8m["cells_visited"]
assert monolithic_8m["critic_accuracy"] > 1.5 * inner_8m["critic_accuracy"]

# %% [markdown]
# ## Exercises
# 1. Add `"actor_goals": ["mixed"]` to the ablation (the default's are `single`): the paper's 2×2 grid.
#    Which of the four does best here?
# 2. Run the monolithic critic (`{"critic": ["monolithic"]}`): both critics then use batch 32. Why does the
#    paper's footnote say the monolithic critic ran out of memory at batch 256?
# 3. Recompute the ψ-norm map after longer training (`range(400)`), or on the walks of notebook 3 that start
#    anywhere. Do walls appear?
