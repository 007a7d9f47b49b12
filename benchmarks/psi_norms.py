"""The figures of RESULTS.md's "goal representations' norms" section (fig. repr), from run checkpoints.

    python benchmarks/psi_norms.py RUN [RUN ...]

For each run and each view of ``analysis.psi_norm_views``: the range of ‖ψ(g)‖², where it is lowest, and the
fraction of its variance a quadratic in the view's two coordinates explains; on a maze also the chance that a
wall cell's value (at the cell's centre) exceeds a free cell's, with a permutation test over the cells.
"""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import analysis  # noqa: E402
import tasks  # noqa: E402
import training  # noqa: E402


def quadratic_fit(view: analysis.PsiNormView) -> float:
    x, y = (a.ravel() for a in np.meshgrid(view.x, view.y))
    basis = np.stack([np.ones_like(x), x, y, x**2, y**2, x * y], 1)
    values = view.values.ravel()
    residual = values - basis @ np.linalg.lstsq(basis, values, rcond=None)[0]
    return 1 - residual.var() / values.var()


def above(a: np.ndarray, b: np.ndarray) -> float:
    return float((a[:, None] > b[None, :]).mean())


def walls_above_free(task: tasks.MazeTask, view: analysis.PsiNormView, resamples: int = 20_000) -> tuple[float, float]:
    """P(a wall cell's value > a free cell's) at the cell centres, and its two-sided permutation p."""
    centres = view.values[analysis.MAZE_PIXELS_PER_CELL // 2::analysis.MAZE_PIXELS_PER_CELL,
                          analysis.MAZE_PIXELS_PER_CELL // 2::analysis.MAZE_PIXELS_PER_CELL]
    walls, free = centres[task.walls == 1], centres[task.walls == 0]
    seen, values, rng = above(walls, free), np.concatenate([walls, free]), np.random.default_rng(0)
    extreme = sum(abs(above(p[:len(walls)], p[len(walls):]) - 0.5) >= abs(seen - 0.5)
                  for p in (rng.permutation(values) for _ in range(resamples)))
    return seen, (extreme + 1) / (resamples + 1)


for run in map(Path, sys.argv[1:]):
    config, state = training.load_train_state(run)
    task = tasks.get_task(config.task)
    for view in analysis.psi_norm_views(state.critic_params, task):
        i, j = np.unravel_index(view.values.argmin(), view.values.shape)
        line = (f"{run} {view.name}: ‖ψ‖² {view.values.min():.3g}-{view.values.max():.3g}, lowest at "
                f"({view.x[j]:.2f}, {view.y[i]:.2f}); a quadratic explains {quadratic_fit(view):.3f}")
        if view.name == "floor":
            seen, p = walls_above_free(task, view)
            line += f"; P(wall > free) {seen:.2f}, permutation p {p:.3f}"
        print(line)
