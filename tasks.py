"""The worlds SGCRL explores: point mazes, and the Meta-World Sawyer tasks (bin, box, peg; below).

A point maze is a 2-D point in continuous cell units, ``state = (row, col)``, moving through a grid of walls
(``walls[row, col] == 1``). It is the "point_Spiral11x11" environment of the paper's Fig. `fig:envs`.

Every maze here is *vectorised*: one :class:`PointMaze` steps ``num_envs`` independent points at once, each
seeded through one ``np.random.Generator`` (no global RNG). The wall-sliding substeps are one jitted JAX
function, :func:`slide`, so that the training loop can also run a whole round of policy and maze inside one
``lax.scan`` (``training.collect_round``) with exactly the dynamics of :meth:`PointMaze.step`. The state steps
in float64, as the release's does: JAX computes :func:`slide` in 64 bits inside
``jax.enable_x64``, since a saturated action lands a state exactly on a cell boundary, where float32 rounding
would decide a wall collision differently. The
observation of the agent is the state alone; the goal is handed to the policy separately, and the critic never
sees the commanded goal.

Facts this module implements (each has a test in ``tests/test_tasks.py``):

* 10 substeps of ``dt = 0.1`` per step; in each substep axis 0 then axis 1 moves by ``0.1 * action``, and a
  move is accepted only if it is not blocked, which gives per-axis wall sliding;
* action noise N(0, 0.01²) per axis, then clipping to [-1, 1];
* blocked = a coordinate below 0 or above the maze size, or the cell ``clip(floor(state))`` is a wall;
* 100-step episodes for 11x11 mazes, 50 for the others; success = within 1.0 of the goal at any step
  after an action (the reset state is not checked).
"""

from __future__ import annotations

import atexit
from collections import deque
from dataclasses import dataclass
from functools import cache
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

if TYPE_CHECKING:
    import jax

# Layouts (the release's point_env.py): 1 = wall, indexed walls[row, col].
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
# Not from the paper: the spiral's inner 7x7 (its rows and columns 2-8), the same corridor without its outer two
# turns, so that the goal is 20 cells from the start instead of 54. s* sits where the spiral's does, at the corner
# of the corridor's last cell, and the start at the same corner of the centre cell: a spiral that trains in minutes.
# Tried as the maze of a learning test that collection on sampled goals would fail; by 1M env steps it does not
# separate the two (BENCHMARKS.md, "the learning test this would allow").
SPIRAL7X7 = tuple(row[2:9] for row in SPIRAL11X11[2:9])
# Not from the paper: a small U-shaped corridor whose goal sits behind a wall, so that the greedy straight
# line fails and a policy must learn to go around. Used by the learning test and the notebooks.
U5X5 = (
    ".....",
    ".###.",
    ".#...",
    ".####",
    ".....",
)
# Small 4x4: an empty room.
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

    @property
    def num_cells(self) -> int:
        return self.walls.size

    def success(self, states: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """Within ``success_radius`` of the goal. (..., 2) -> (...) bool; NumPy or JAX arrays."""
        return ((states - goals) ** 2).sum(-1) < self.success_radius**2

    def goal_distance_cells(self) -> np.ndarray:
        """Maze (BFS) distance in cells from every flat cell index to the cell of s*; inf where unreachable."""
        walls = self.walls
        dist = maze_distances(walls, tuple(cell_of(self.single_goal, walls.shape))).astype(np.float64).ravel()
        dist[dist < 0] = np.inf
        return dist

    def make_envs(self, num_envs: int, seed: int | np.random.SeedSequence, render: bool = False) -> PointMaze:
        return PointMaze(self, num_envs, np.random.default_rng(seed))


def _episode_length(name: str) -> int:
    return 100 if "11x11" in name else 50  # the release's env_utils.py:55-58


TASKS: dict[str, MazeTask | SawyerTask] = {
    task.name: task
    for task in (
        MazeTask("spiral", SPIRAL11X11, start=(5.0, 5.0), goal=(10.0, 10.0),
                 episode_length=_episode_length("Spiral11x11"),
                 description="The paper's Spiral11x11: start in the centre, goal at the end of a 54-cell corridor."),
        # Ours: the release has no launch entry; 100 steps lets the agent reach the dead ends.
        MazeTask("impossible", IMPOSSIBLE, start=(0.0, 0.0), goal=(8.5, 8.5), episode_length=100,
                 description="The goal is the centre of a walled-off cell: nothing can reach it "
                             "(paper §Impossible goals)."),
        # The control of the impossible goal (ours): the same walls, start and horizon, with s* in the reachable
        # cell (6, 8), the dead end farthest from the start (34 cells) and one of the two reachable cells next to the
        # walled-off one (its centre 2.0 from the impossible goal): what exploration does when a goal in the same
        # place can be reached.
        MazeTask("impossible-control", IMPOSSIBLE, start=(0.0, 0.0), goal=(6.5, 8.5), episode_length=100,
                 description="Control for impossible: the same maze, its goal in the reachable dead end (6, 8), "
                             "34 cells away, next to the walled-off cell."),
        MazeTask("small-spiral", SPIRAL7X7, start=(3.0, 3.0), goal=(6.0, 6.0), episode_length=50,
                 description="The spiral's inner 7x7 (not in the paper): the goal 20 cells away along the "
                             "same corridor."),
        MazeTask("u-maze", U5X5, start=(4.5, 4.5), goal=(2.5, 3.5), episode_length=50,
                 description="Small spiral-like corridor (not in the paper): the goal is 15 cells away behind "
                             "a wall."),
        MazeTask("open", SMALL4X4, start=(0.5, 0.5), goal=(3.5, 3.5), episode_length=50,
                 description="The empty Small 4x4 room, corner to corner: a quick check that learning works."),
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


# JAX is imported where the dynamics first run, not with the module: the task table and the command line's help
# need none of it, and answer at once.


def is_blocked(states: jax.Array, walls: jax.Array) -> jax.Array:
    """True where a state lies outside ``[0, H] x [0, W]`` or inside a wall cell. (..., 2) -> (...)."""
    import jax.numpy as jnp

    height, width = walls.shape
    outside = (states < 0).any(-1) | (states[..., 0] > height) | (states[..., 1] > width)
    cells = jnp.clip(jnp.floor(states), 0, jnp.array(walls.shape) - 1).astype(jnp.int32)
    return outside | (walls[cells[..., 0], cells[..., 1]] == 1)


def slide(walls: jax.Array, states: jax.Array, actions: jax.Array) -> jax.Array:
    """One step of the release's dynamics after the noise: 10 substeps of dt = 0.1; in each, axis 0 then axis 1 moves by
    ``dt * action`` and the move is kept only if it is not blocked (per-axis wall sliding). (N, 2) -> (N, 2).
    Traced inside the fused rollout; :func:`jitted_slide` compiles it for :meth:`PointMaze.step`."""
    import jax.numpy as jnp

    for _ in range(PointMaze.substeps):
        for axis in (0, 1):
            tentative = states.at[:, axis].add(PointMaze.dt * actions[:, axis])
            states = jnp.where(is_blocked(tentative, walls)[:, None], states, tentative)
    return states


@cache
def jitted_slide():
    import jax

    return jax.jit(slide)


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
    """``num_envs`` point agents in one maze, stepped together.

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
        """Uniform free cell plus U[0, 1)^2 inside it. (n, 2)."""
        cells = self._free[self.rng.integers(len(self._free), size=n)]
        return cells + self.rng.random((n, 2))

    def reset(self, multi_goal: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Fixed start and single goal s*, or with ``multi_goal`` a random goal then a random start per env."""
        self.single_goals = np.tile(self.task.single_goal, (self.num_envs, 1))
        if multi_goal:
            self.goals = self.sample_free_states(self.num_envs)
            self.states = self.sample_free_states(self.num_envs)
        else:
            # Fresh arrays every reset: never alias the task's constants.
            self.goals = np.tile(self.task.single_goal, (self.num_envs, 1))
            self.states = np.tile(np.array(self.task.start, dtype=np.float64), (self.num_envs, 1))
        return self.states.copy(), self.goals.copy()

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, 2)
        actions = np.clip(actions + self.draw_noise(), -1.0, 1.0)
        import jax

        with jax.enable_x64(True):  # float64 dynamics (module docstring)
            states = np.asarray(jitted_slide()(self.walls, self.states, actions), dtype=np.float64)
        self.states = states
        reached = np.linalg.norm(self.goals - states, axis=-1) < self.task.success_radius
        return states.copy(), reached

    def draw_noise(self, steps: int | None = None) -> np.ndarray:
        """The action noise N(0, 0.01²) of one step, (N, 2), or of ``steps`` steps, (steps, N, 2): the same
        numbers, in the same order, as that many calls of :meth:`step` would draw."""
        shape = (self.num_envs, 2) if steps is None else (steps, self.num_envs, 2)
        return self.rng.normal(0.0, self.action_noise, size=shape)

    def observe(self) -> np.ndarray:
        return self.states.copy()

    def reached_single_goal(self, states: np.ndarray) -> np.ndarray:
        """Whether each state is within the success radius of s* (whatever goal the episode was commanded)."""
        return np.linalg.norm(self.single_goals - states, axis=-1) < self.task.success_radius

    def perturb(self, deltas: np.ndarray) -> None:
        raise ValueError("perturbations move a Sawyer task's object; a point maze has none")

    def render(self) -> None:
        raise ValueError("a point maze is drawn from its states (analysis.maze_gif), not rendered")

    def cells(self, states: np.ndarray) -> np.ndarray:
        """Flat cell index of each state, the unit of the exploration metric (distinct cells visited)."""
        cells = cell_of(states, self.walls.shape)
        return cells[..., 0] * self.walls.shape[1] + cells[..., 1]


# ==============================================================================================================
# Sawyer manipulation tasks on Meta-World v3
#
# The state is [hand xyz (3), gripper opening (1), object part]; the goal has the same layout and is built by
# hand as an "ideal" final state: the hand a little above (bin, box) or beside (peg) the object target, the
# gripper at 0.4 (closed on the object), the object at its target. Meta-World's own observation, reward and
# success are not used: its physics runs unchanged, through :func:`physics_step` and
# :func:`physics_reset`, which leave out only what computes them (tested bit for bit against Meta-World's own step
# and reset, which :class:`MetaWorldSawyerEnvs` keeps as the reference).

GRIPPER_GOAL = 0.4
BOX_QUAT_GOAL = np.array([0.707, 0.0, 0.0, 0.707])  # the lid upright, mujoco order (w, x, y, z)
BIN_GOAL = np.array([0.12, 0.70, 0.02])  # a true constant
# 1 cm cells of the object's xy inside the arm's reach, the unit of the exploration metric (paper fig. bins-visited).
OBJECT_XY_LOW, OBJECT_XY_HIGH, CELL_SIZE = np.array([-0.5, 0.2]), np.array([0.5, 1.1]), 0.01


def fmt(vector) -> str:
    """(0.12, 0.70, 0.02): a vector as a table prints it."""
    return "(" + ", ".join(f"{x:.2f}" for x in np.ravel(vector)) + ")"


@dataclass(frozen=True)
class SawyerTask:
    """A Meta-World v3 task in the paper's layout."""

    name: str
    env_name: str
    kind: str  # "bin" | "box" | "peg"
    obs_dim: int
    hand_offset: tuple[float, float, float]
    """Hand target minus object target in the goal state."""
    perturb_step: int
    """The step of the paper's dynamic perturbation (fig. perturb); bin has none in the paper."""
    description: str = ""
    episode_length: int = 150
    action_dim: int = 4
    start: str = "random"

    @property
    def goal_dim(self) -> int:
        return self.obs_dim

    @property
    def goal(self) -> str:
        """The whole s*, as :meth:`goal_state` builds it: [hand, gripper, object (, lid quaternion)]."""
        if self.kind == "bin":
            hand, _, obj = np.split(self.goal_state(BIN_GOAL), [3, 4])
            return f"hand {fmt(hand)}, gripper {GRIPPER_GOAL:.2f}, object {fmt(obj)}"
        lid = f", lid quaternion {fmt(BOX_QUAT_GOAL)}" if self.kind == "box" else ""
        return (f"hand at the target + {fmt(self.hand_offset)}, gripper {GRIPPER_GOAL:.2f}, object at metaworld's "
                f"target (per episode){lid}")

    @property
    def num_cells(self) -> int:
        shape = np.ceil((OBJECT_XY_HIGH - OBJECT_XY_LOW) / CELL_SIZE).astype(int)
        return int(shape[0] * shape[1])

    def goal_state(self, object_goal: np.ndarray) -> np.ndarray:
        """[object target + hand offset, 0.4, object target (, q* for the box lid)]. (obs_dim,)"""
        parts = [object_goal + np.array(self.hand_offset), [GRIPPER_GOAL], object_goal]
        if self.kind == "box":
            parts.append(BOX_QUAT_GOAL)
        return np.concatenate(parts)

    def success(self, states: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """The released wrappers' success rules. (..., obs_dim) -> (...) bool; NumPy or JAX
        arrays (SAC's reward is computed inside the jitted update)."""
        error = states[..., 4:7] - goals[..., 4:7]
        if self.kind == "bin":
            return (error**2).sum(-1) < 0.05**2
        if self.kind == "box":
            quat_error = states[..., 7:11] - goals[..., 7:11]
            return ((error**2).sum(-1) < 0.08**2) & ((quat_error**2).sum(-1) < 0.08**2)
        return ((error * np.array([1.0, 2.0, 2.0])) ** 2).sum(-1) < 0.07**2

    def goal_distance_cells(self) -> np.ndarray:
        """No maze distance here: every cell is at an unknown (inf) distance, logged as null."""
        return np.full(self.num_cells, np.inf)

    def cells(self, states: np.ndarray) -> np.ndarray:
        """Flat index of the 1 cm cell of the object's xy (clipped to the reach box)."""
        shape = np.ceil((OBJECT_XY_HIGH - OBJECT_XY_LOW) / CELL_SIZE).astype(int)
        index = np.clip(np.floor((states[..., 4:6] - OBJECT_XY_LOW) / CELL_SIZE).astype(np.int64), 0, shape - 1)
        return index[..., 0] * shape[1] + index[..., 1]

    def make_envs(self, num_envs: int, seed: int | np.random.SeedSequence, render: bool = False) -> SawyerEnvs:
        return SawyerEnvs(self, num_envs, np.random.default_rng(seed), render=render)


SAWYER_TASKS = (
    SawyerTask("sawyer-bin", "bin-picking-v3", "bin", obs_dim=7, hand_offset=(0.0, 0.0, 0.03), perturb_step=50,
               description="Pick the block and place it in the blue bin at (0.12, 0.70, 0.02)."),
    SawyerTask("sawyer-box", "box-close-v3", "box", obs_dim=11, hand_offset=(0.0, 0.0, 0.03), perturb_step=20,
               description="Put the lid on the box, upright (the box moves every episode)."),
    SawyerTask("sawyer-peg", "peg-insert-side-v3", "peg", obs_dim=7, hand_offset=(0.13, 0.0, 0.03),
               perturb_step=50, description="Insert the peg sideways into the hole (the box moves every episode)."),
)
TASKS.update({task.name: task for task in SAWYER_TASKS})


def make_metaworld_env(env_name: str, seed: int, render: bool):
    """A Meta-World v3 env with a fresh, reproducible object and target every reset."""
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    kwargs = {"render_mode": "rgb_array", "camera_name": "corner", "width": 240, "height": 240} if render else {}
    env = ALL_V3_ENVIRONMENTS[env_name](**kwargs)
    env._partially_observable = False
    env._freeze_rand_vec = False  # a new random configuration every reset
    env._set_task_called = True  # step() refuses to run otherwise
    env.seeded_rand_vec = True  # draw it from env.np_random, seeded below, not from the global RNG
    env.seed(seed)
    return env


def physics_step(env, action: np.ndarray) -> None:
    """The physics of Meta-World's ``SawyerXYZEnv.step``, through its own functions, and nothing else.

    Left out, as none of it changes the simulation: the observation (``_get_obs``: frame stacking, and for the peg
    a scipy rotation every step), its clipping into ``_last_stable_obs``, the dense reward and info dict
    (``evaluate_state``), which took half (box) to three quarters (peg) of a step; the target sites
    (``_set_pos_site``), which ``mj_forward`` writes over at once; and the ``_did_see_sim_exception`` branch,
    which Meta-World v3 never enters (nothing sets that flag). The mocap is still clipped to its box, inside
    ``set_xyz_action``, as that moves the hand."""
    import mujoco

    env.set_xyz_action(action[:3])
    if env.curr_path_length >= env.max_path_length:
        raise ValueError("You must reset the env manually once truncate==True")
    env.do_simulation([action[-1], -action[-1]], n_frames=env.frame_skip)
    env.curr_path_length += 1
    # Not only for the state (mj_step leaves positions one substep behind qpos): mj_forward also writes the warm
    # start of the next step's constraint solver, so without it the trajectory differs from the second step on.
    mujoco.mj_forward(env.model, env.data)


def physics_reset(env) -> None:
    """Meta-World's ``env.reset()`` without the hand's 250 settling substeps of its first ``reset_model``.

    ``SawyerXYZEnv.reset`` calls ``reset_model`` and then ``MujocoEnv.reset``, which wipes the simulation
    (``mj_resetData``) and calls ``reset_model`` again. Only two things outlive the first call: its draws from
    ``env.np_random`` and its moves of the model (the box's place), and neither depends on where the hand settles:
    the draws are uniform, rejected on their own values, and the box's height is read from a body without joints,
    which stays where the model puts it."""
    import mujoco

    env.curr_path_length = 0
    env._reset_hand = _no_hand_reset  # shadows the method for the first call only
    try:
        env.reset_model()
    finally:
        del env._reset_hand
    mujoco.mj_resetData(env.model, env.data)
    env.reset_model()


def _no_hand_reset(steps: int = 50) -> None:
    pass


class StateIndex(NamedTuple):
    """Where a task's state lies in MuJoCo's arrays: body ids (``data.xpos``) and site ids (``data.site_xpos``),
    looked up once, as the lookups by name took 40 % of the state's time."""

    hand: int
    right_finger: int
    left_finger: int
    object_body: int
    """The object's body (bin, box), whose position and (box) orientation are the object part; -1 for the peg."""
    object_site: int
    """The peg's head, the peg's object part; -1 otherwise."""

    @classmethod
    def of(cls, kind: str, model) -> StateIndex:
        body = {"bin": "obj", "box": "top_link"}.get(kind)
        return cls(model.body("hand").id, model.site("rightEndEffector").id, model.site("leftEndEffector").id,
                   model.body(body).id if body else -1, model.site("pegHead").id if kind == "peg" else -1)


class SawyerEnvs:
    """``num_envs`` Meta-World environments stepped one after another, with the interface of PointMaze."""

    def __init__(self, task: SawyerTask, num_envs: int, rng: np.random.Generator, render: bool = False):
        self.task = task
        self.num_envs = num_envs
        self.rng = rng
        self.envs = [make_metaworld_env(task.env_name, int(seed), render)
                     for seed in rng.integers(2**31 - 1, size=num_envs)]
        self.goals = np.zeros((num_envs, task.obs_dim))
        self.single_goals = np.zeros((num_envs, task.obs_dim))
        self.closes_at_exit = False
        self.index = StateIndex.of(task.kind, self.envs[0].model)

    def state(self, env) -> np.ndarray:
        """[hand (3), gripper opening (1), object part]: a new array, never Meta-World's live views. The values of
        ``env.get_endeff_pos()``, the fingers' sites, ``env._get_pos_objects()`` (the peg's head for the peg) and
        ``env._get_quat_objects()`` (box), read by id."""
        data, index = env.data, self.index
        fingers = data.site_xpos[index.right_finger] - data.site_xpos[index.left_finger]
        gripper = np.clip(np.linalg.norm(fingers) / 0.1, 0.0, 1.0)
        if self.task.kind == "peg":
            obj = data.site_xpos[index.object_site]
        else:
            obj = data.xpos[index.object_body]
        parts = [data.xpos[index.hand], [gripper], obj]
        if self.task.kind == "box":
            parts.append(data.xquat[index.object_body])
        return np.concatenate(parts)

    def single_object_goal(self, env) -> np.ndarray:
        """The single goal's object part: bin, the constant; box and peg, Meta-World's target this episode."""
        return BIN_GOAL.copy() if self.task.kind == "bin" else np.array(env._target_pos)

    def sampled_object_goal(self, env, start_object: np.ndarray) -> np.ndarray:
        """A range-of-difficulties goal: a point between the object's start and the target, as released."""
        t = self.rng.uniform()
        if self.task.kind == "bin":
            bin_point = env.data.body("bin_goal").xpos.copy() + self.rng.uniform(-0.05, 0.05, 3)
            goal = t * bin_point + (1 - t) * start_object
            goal[2] = self.rng.uniform(0.03, 0.12)  # the block in the air
            return goal
        return t * np.array(env._target_pos) + (1 - t) * start_object

    def reset(self, multi_goal: bool = False) -> tuple[np.ndarray, np.ndarray]:
        states = []
        for i, env in enumerate(self.envs):
            # Reseeded from self.rng every episode, so one generator (checkpointed by the training loop) holds all
            # the randomness and a resumed run replays exactly the episodes of an uninterrupted one.
            env.seed(int(self.rng.integers(2**31 - 1)))
            self.reset_env(env)
            state = self.state(env)
            self.single_goals[i] = self.task.goal_state(self.single_object_goal(env))
            self.goals[i] = (self.task.goal_state(self.sampled_object_goal(env, state[4:7])) if multi_goal
                             else self.single_goals[i])
            states.append(state)
        return np.stack(states), self.goals.copy()

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        for env, action in zip(self.envs, np.asarray(actions, dtype=np.float64)):
            self.step_env(env, np.clip(action, -1.0, 1.0))
        states = self.observe()
        return states, self.task.success(states, self.goals)

    reset_env = staticmethod(physics_reset)
    step_env = staticmethod(physics_step)

    def observe(self) -> np.ndarray:
        return np.stack([self.state(env) for env in self.envs])

    def reached_single_goal(self, states: np.ndarray) -> np.ndarray:
        return self.task.success(states, self.single_goals)

    def cells(self, states: np.ndarray) -> np.ndarray:
        return self.task.cells(states)

    def perturb(self, deltas: np.ndarray) -> None:
        """Move each env's object by ``deltas[i]`` metres through its free joint, velocity zeroed."""
        for env, delta in zip(self.envs, np.asarray(deltas)):
            env._set_obj_xyz(env.data.qpos[9:12].copy() + delta)

    def render(self) -> np.ndarray:
        """An RGB image of env 0, upright (the envs must be made with ``render=True``). The envs are closed at
        exit if not before."""
        image = np.flipud(self.envs[0].render())  # Meta-World v3's offscreen images come upside down
        if not self.closes_at_exit:
            # The first render made the GL context and MuJoCo's exit handler that terminates the EGL display;
            # exit handlers run last-registered first, so this one frees the context before that.
            atexit.register(self.close)
            self.closes_at_exit = True
        return image

    def close(self) -> None:
        """Free the renderers' GL contexts now. The envs can outlive every reference of ours (PyOpenGL keeps an
        import error whose frames hold them), and a context left to the garbage collector is freed at
        interpreter exit, after the GL modules are torn down: "Exception ignored ... eglGetCurrentContext"."""
        atexit.unregister(self.close)
        for env in self.envs:
            env.close()
            env.mujoco_renderer = None  # the closed renderer too, so that its context goes now, not at exit


class MetaWorldSawyerEnvs(SawyerEnvs):
    """:class:`SawyerEnvs` through Meta-World's own ``env.reset()`` and ``env.step()``, the state read through its
    accessors by name: the reference that the lean path must match bit for bit (``tests/test_sawyer.py``) and the
    "before" of ``benchmarks/bench.py sawyer``."""

    def state(self, env) -> np.ndarray:
        hand = np.array(env.get_endeff_pos())
        fingers = env._get_site_pos("rightEndEffector") - env._get_site_pos("leftEndEffector")
        gripper = np.clip(np.linalg.norm(fingers) / 0.1, 0.0, 1.0)
        obj = env._get_site_pos("pegHead") if self.task.kind == "peg" else np.array(env._get_pos_objects())
        parts = [hand, [gripper], obj]
        if self.task.kind == "box":
            parts.append(np.array(env._get_quat_objects()))
        return np.concatenate(parts)

    @staticmethod
    def reset_env(env) -> None:
        env.reset()

    @staticmethod
    def step_env(env, action: np.ndarray) -> None:
        env.step(action)


Task = MazeTask | SawyerTask
Envs = PointMaze | SawyerEnvs
