"""The worlds SGCRL explores: point mazes (SPEC §1).

A point maze is a 2-D point in continuous cell units, ``state = (row, col)``, moving through a grid of walls
(``walls[row, col] == 1``). It is the "point_Spiral11x11" environment of the paper's Fig. `fig:envs`.

Every maze here is *vectorised*: one :class:`PointMaze` steps ``num_envs`` independent points at once in
NumPy, each seeded through one ``np.random.Generator`` (no global RNG). The observation of the agent is the
state alone; the goal is handed to the policy separately, and the critic never sees the commanded goal.

Facts this module implements (each has a test in ``tests/test_tasks.py``):

* 10 substeps of ``dt = 0.1`` per step; in each substep axis 0 then axis 1 moves by ``0.1 * action``, and a
  move is accepted only if it is not blocked, which gives per-axis wall sliding (SPEC §1.3);
* action noise N(0, 0.01²) per axis, then clipping to [-1, 1];
* blocked = a coordinate below 0 or above the maze size, or the cell ``clip(floor(state))`` is a wall;
* 100-step episodes for 11x11 mazes, 50 for the others; success = within 1.0 of the goal at any step
  after an action (the reset state is not checked, SPEC §6.1).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

# Layouts (SPEC §1.1): 1 = wall, indexed walls[row, col].
SPIRAL11X11 = (
    "###########",
    "#..........",
    "#.########.",
    "#.#......#.",
    "#.#.####.#.",
    "#.#.#..#.#.",
    "#.#.##.#.#.",
    "#.#....#.#.",
    "#.######.#.",
    "#........#.",
    "##########.",
)
IMPOSSIBLE = (
    ".#.......",
    ".#.#####.",
    ".#....#..",
    ".####.#.#",
    ".#....#..",
    ".#.#####.",
    "...#...#.",
    ".#.#.#.##",
    ".#...#.#.",
)
# Not from the paper: a small U-shaped corridor whose goal sits behind a wall, so that the greedy straight
# line fails and a policy must learn to go around. Used by the learning test and the notebooks.
U5X5 = (
    ".....",
    ".###.",
    ".#...",
    ".####",
    ".....",
)
# Small 4x4 (SPEC §1.1): an empty room.
SMALL4X4 = (
    "....",
    "....",
    "....",
    "....",
)


def parse_walls(rows: tuple[str, ...]) -> np.ndarray:
    """Turn a picture of the maze ('#' wall, '.' free) into an int array, ``walls[row, col]``."""
    return np.array([[1 if ch == "#" else 0 for ch in row] for row in rows], dtype=np.int64)


@dataclass(frozen=True)
class MazeTask:
    """A point-maze task: walls, the single hard goal s*, and its fixed start."""

    name: str
    """The name used on the command line (``sgcrl-mini train NAME``)."""
    layout: tuple[str, ...]
    """The maze picture, one string per row."""
    start: tuple[float, float]
    """The fixed start state (row, col) for single-goal collection and evaluation."""
    goal: tuple[float, float]
    """The single hard goal s* (row, col)."""
    episode_length: int
    """Steps per episode (T)."""
    description: str = ""

    obs_dim: int = 2
    action_dim: int = 2
    success_radius: float = 1.0

    @property
    def walls(self) -> np.ndarray:
        return parse_walls(self.layout)

    @property
    def goal_dim(self) -> int:
        return self.obs_dim

    @property
    def single_goal(self) -> np.ndarray:
        return np.array(self.goal, dtype=np.float64)

    def make_envs(self, num_envs: int, seed: int | np.random.SeedSequence) -> PointMaze:
        return PointMaze(self, num_envs, np.random.default_rng(seed))


def _episode_length(name: str) -> int:
    return 100 if "11x11" in name else 50  # SPEC §1.3: env_utils.py:55-58


TASKS: dict[str, MazeTask] = {
    task.name: task
    for task in (
        MazeTask(
            name="spiral",
            layout=SPIRAL11X11,
            start=(5.0, 5.0),
            goal=(10.0, 10.0),
            episode_length=_episode_length("Spiral11x11"),
            description="The paper's Spiral11x11: start in the centre, goal at the end of a 54-cell corridor.",
        ),
        MazeTask(
            name="impossible",
            layout=IMPOSSIBLE,
            start=(0.0, 0.0),
            goal=(8.5, 8.5),
            # SPEC §1.5 [OURS]: the release has no launch entry; 100 steps lets the agent reach the dead ends.
            episode_length=100,
            description="The goal is the centre of a walled-off cell: nothing can reach it (paper §Impossible goals).",
        ),
        MazeTask(
            name="u-maze",
            layout=U5X5,
            start=(4.5, 4.5),
            goal=(2.5, 3.5),
            episode_length=50,
            description="Small spiral-like corridor (not in the paper): the goal is 15 cells away behind a wall.",
        ),
        MazeTask(
            name="open",
            layout=SMALL4X4,
            start=(0.5, 0.5),
            goal=(3.5, 3.5),
            episode_length=50,
            description="The empty Small 4x4 room, corner to corner: a quick check that learning works.",
        ),
    )
}


def get_task(name: str) -> MazeTask:
    """The task called ``name``; a ValueError names the allowed values otherwise."""
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; allowed: {', '.join(TASKS)}")
    return TASKS[name]


# --------------------------------------------------------------------------------------------------------------
# Geometry of the grid: which states are blocked, which cells are free, maze (BFS) distances.


def cell_of(states: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Integer cell (row, col) of continuous states, ``clip(floor(state), 0, shape - 1)``. (..., 2) -> (..., 2)."""
    upper = np.array(shape) - 1
    return np.clip(np.floor(states), 0, upper).astype(np.int64)


def is_blocked(states: np.ndarray, walls: np.ndarray) -> np.ndarray:
    """True where a state lies outside ``[0, H] x [0, W]`` or inside a wall cell. (..., 2) -> (...)."""
    height, width = walls.shape
    outside = (states < 0).any(-1) | (states[..., 0] > height) | (states[..., 1] > width)
    cells = cell_of(states, walls.shape)
    return outside | (walls[cells[..., 0], cells[..., 1]] == 1)


def free_cells(walls: np.ndarray) -> np.ndarray:
    """All free cells as an (n, 2) int array, in row-major order."""
    return np.argwhere(walls == 0)


def maze_distances(walls: np.ndarray, source: tuple[int, int]) -> np.ndarray:
    """BFS distance in cells (4-neighbour moves) from ``source`` to every cell; -1 where unreachable or a wall."""
    dist = np.full(walls.shape, -1, dtype=np.int64)
    dist[source] = 0
    queue = deque([source])
    while queue:
        row, col = queue.popleft()
        for d_row, d_col in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            nxt = (row + d_row, col + d_col)
            inside = 0 <= nxt[0] < walls.shape[0] and 0 <= nxt[1] < walls.shape[1]
            if inside and walls[nxt] == 0 and dist[nxt] < 0:
                dist[nxt] = dist[row, col] + 1
                queue.append(nxt)
    return dist


# --------------------------------------------------------------------------------------------------------------
# The vectorised environment.


class PointMaze:
    """``num_envs`` point agents in one maze, stepped together (SPEC §1.3-§1.4).

    ``reset(multi_goal)`` returns ``(states, goals)``, both (N, 2) float64; ``step(actions)`` returns
    ``(states, reached)`` where ``reached[i]`` says the post-step state is within the success radius of env
    i's goal. Episode bookkeeping (the T-step limit, "success at any step") lives in the training loop.
    """

    substeps = 10
    dt = 0.1
    action_noise = 0.01

    def __init__(self, task: MazeTask, num_envs: int, rng: np.random.Generator):
        self.task = task
        self.walls = task.walls
        self.num_envs = num_envs
        self.rng = rng
        self._free = free_cells(self.walls)
        self.reset()

    def sample_free_states(self, n: int) -> np.ndarray:
        """Uniform free cell plus U[0, 1)^2 inside it (SPEC §1.4). (n, 2)."""
        cells = self._free[self.rng.integers(len(self._free), size=n)]
        return cells + self.rng.random((n, 2))

    def reset(self, multi_goal: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Fixed start and single goal s*, or with ``multi_goal`` a random goal then a random start per env."""
        if multi_goal:
            self.goals = self.sample_free_states(self.num_envs)
            self.states = self.sample_free_states(self.num_envs)
        else:
            # Fresh arrays every reset: never alias the task's constants (SPEC §8 item 19).
            self.goals = np.tile(self.task.single_goal, (self.num_envs, 1))
            self.states = np.tile(np.array(self.task.start, dtype=np.float64), (self.num_envs, 1))
        return self.states.copy(), self.goals.copy()

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, 2)
        actions = actions + self.rng.normal(0.0, self.action_noise, size=actions.shape)
        actions = np.clip(actions, -1.0, 1.0)
        states = self.states.copy()
        for _ in range(self.substeps):
            for axis in (0, 1):
                tentative = states.copy()
                tentative[:, axis] += self.dt * actions[:, axis]
                accept = ~is_blocked(tentative, self.walls)
                states[accept] = tentative[accept]
        self.states = states
        reached = np.linalg.norm(self.goals - states, axis=-1) < self.task.success_radius
        return states.copy(), reached

    def cells(self, states: np.ndarray) -> np.ndarray:
        """Flat cell index of each state, the unit of the exploration metric (distinct cells visited)."""
        cells = cell_of(states, self.walls.shape)
        return cells[..., 0] * self.walls.shape[1] + cells[..., 1]
