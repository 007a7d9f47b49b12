# %% [markdown]
# # 5. Why does it work? The ablations
#
# The paper tests which ingredients matter (figs. `ablations`, `monolithic`):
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
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import analysis
import sgcrl_mini as sm
import tasks

base = sm.make_config("default", task=TASK, env_steps=STEPS, eval_every=max(STEPS // 10, 800),
                      warmup_steps=min(10_000, STEPS // 4))
variants = analysis.ablation_variants(base, {"explore": ["multi"]})
root = Path(tempfile.mkdtemp())
runs = {}
for name, config in variants.items():
    for seed in range(SEEDS):
        run_dir = root / name / f"seed{seed}"
        sm.train(dataclasses.replace(config, seed=seed), run_dir)
        runs.setdefault(name, []).append(analysis.read_run(run_dir))
for name, entry in analysis.summarize(runs).items():
    print(f"{name:16s} final eval success {entry['final_eval_success']:.2f} ± {entry['final_eval_success_se']:.2f}"
          f" | cells visited {entry['cells_visited']:.1f} ± {entry['cells_visited_se']:.1f}")

# %%
analysis.plot_comparison(runs, root / "comparison.png", title=f"{TASK}: single vs multi-goal exploration")
plt.figure(figsize=(15, 4))
plt.imshow(plt.imread(root / "comparison.png"))
plt.axis("off")
plt.show()

# %% [markdown]
# ## ψ-norm maps
#
# The paper's appendix (fig. `repr`) plots $\|\psi(g)\|^2$ over goals from an early checkpoint and finds the
# walls of the environment in it. The same map over the spiral, for a critic trained on random-walk data:

# %%
spiral = tasks.get_task("spiral")
config = sm.make_config("default", batch_size=64)
rng = np.random.default_rng(0)
envs = spiral.make_envs(64, seed=0)
episodes = sm.collect_episodes(envs, lambda s, g, t: rng.uniform(-1, 1, (64, 2)), multi_goal=False)
buffer = sm.add_episodes(sm.init_buffer(64, 100, 2, 2), episodes.observations, episodes.actions,
                         episodes.commanded_goals)
state = sm.init_train_state(jax.random.key(0), config, 2, 2)
for i in range(4 if CI else 40):
    state, _ = sm.train_steps(state, buffer, jax.random.key(i), config, 50)
grid = np.stack(np.meshgrid(np.linspace(0, 11, 111), np.linspace(0, 11, 111), indexing="ij"), -1)
norms = jnp.sum(sm.mlp(state.critic_params["g_encoder"], jnp.asarray(grid.reshape(-1, 2), jnp.float32))**2, -1)
fig, ax = plt.subplots(figsize=(5.5, 5))
image = ax.imshow(np.asarray(norms).reshape(111, 111), extent=(0, 11, 11, 0), cmap="viridis")
ax.contour(np.kron(spiral.walls, np.ones((10, 10))), levels=[0.5], colors="w", extent=(0, 11, 0, 11),
           origin="upper")
fig.colorbar(image, ax=ax, label="‖ψ(g)‖²")
ax.set_title("goal-representation norms over the spiral (walls in white)")
plt.show()

# %% [markdown]
# ## Exercises
# 1. Add `"actor_goals": ["single"]` to the ablation: the paper's 2×2 grid. Which of the four does best here?
# 2. Run the monolithic critic (`{"critic": ["monolithic"]}`): both critics then use batch 32. Why does the
#    paper's footnote say the monolithic critic ran out of memory at batch 256?
# 3. Recompute the ψ-norm map after longer training. Do the walls become clearer?
