"""The point-maze facts of the paper and its release, one test each."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tasks


def spiral_envs(num_envs=1, seed=0):
    return tasks.get_task("spiral").make_envs(num_envs, seed)


def test_spiral_has_55_free_cells_and_a_54_cell_shortest_path():
    task = tasks.get_task("spiral")
    walls = task.walls
    assert walls.shape == (11, 11)
    assert (walls == 0).sum() == 55
    dist = tasks.maze_distances(walls, (5, 5))
    assert dist[10, 10] == 54


def test_spiral_task_is_the_papers_start_goal_and_horizon():
    task = tasks.get_task("spiral")
    assert task.start == (5.0, 5.0) and task.goal == (10.0, 10.0)
    assert task.episode_length == 100
    assert task.obs_dim == task.goal_dim == task.action_dim == 2


def test_the_small_spiral_is_the_spirals_inner_7x7_with_its_goal_20_cells_down_one_corridor():
    spiral, small = tasks.get_task("spiral"), tasks.get_task("small-spiral")
    assert (small.walls == spiral.walls[2:9, 2:9]).all()
    dist = tasks.maze_distances(small.walls, tuple(tasks.cell_of(np.array(small.start), small.walls.shape)))
    goal_cell = tuple(tasks.cell_of(small.single_goal, small.walls.shape))
    # One corridor: 21 free cells, the goal cell the farthest, 20 cells away.
    assert (small.walls == 0).sum() == 21 and dist[goal_cell] == dist.max() == 20
    # The start and s* at the same corners of their cells as the spiral's (5, 5) and (10, 10).
    assert np.array(small.start) % 1 == pytest.approx(np.array(spiral.start) % 1)
    assert small.single_goal % 1 == pytest.approx(spiral.single_goal % 1)


def test_impossible_goal_cell_is_isolated_and_never_within_reach():
    task = tasks.get_task("impossible")
    walls = task.walls
    dist = tasks.maze_distances(walls, (0, 0))
    reachable = np.argwhere(dist >= 0)
    assert len(reachable) == 47 and (walls == 0).sum() == 48
    assert dist[8, 8] == -1
    # The closest point of each reachable cell (a unit square) to the goal.
    goal = task.single_goal
    closest = np.clip(goal, reachable, reachable + 1)
    assert np.linalg.norm(closest - goal, axis=1).min() >= 1.5 - 1e-9


def test_the_impossible_goals_control_is_the_same_maze_with_its_goal_in_the_farthest_reachable_cell():
    impossible, control = tasks.get_task("impossible"), tasks.get_task("impossible-control")
    assert (control.walls == impossible.walls).all()
    assert control.start == impossible.start and control.episode_length == impossible.episode_length
    dist = tasks.maze_distances(control.walls, (0, 0))
    goal_cell = tuple(tasks.cell_of(control.single_goal, control.walls.shape))
    assert goal_cell == (6, 8) and dist[goal_cell] == dist.max() == 34
    # Next to the walled-off cell (its centre 2.0 from the impossible goal), and itself reachable.
    assert np.linalg.norm(control.single_goal - impossible.single_goal) == pytest.approx(2.0)
    assert control.success(np.array([6.5, 8.5]), control.single_goal)


def test_a_move_into_a_wall_leaves_that_coordinate_unchanged_and_the_other_slides():
    envs = spiral_envs()
    envs.states = np.array([[1.05, 1.5]])  # cell (1, 1); row 0 above it is all wall
    states, _ = envs.step(np.array([[-1.0, 0.5]]))
    assert states[0, 0] == 1.05  # unchanged, to the last bit of its float64
    assert states[0, 1] == pytest.approx(2.0, abs=0.05)  # col slides along the wall by 0.5


def test_action_noise_has_std_0_01():
    envs = tasks.get_task("open").make_envs(20_000, seed=1)
    envs.states = np.full((20_000, 2), 2.0)
    states, _ = envs.step(np.zeros((20_000, 2)))
    displacement = states - 2.0  # 10 substeps of 0.1 * action: the displacement is the noise itself
    assert displacement.mean() == pytest.approx(0.0, abs=3e-4)
    assert displacement.std() == pytest.approx(0.01, rel=0.03)


def test_actions_are_clipped_to_one_cell_per_step():
    envs = tasks.get_task("open").make_envs(100, seed=2)
    envs.states = np.full((100, 2), 0.5)
    states, _ = envs.step(np.tile([5.0, -0.3], (100, 1)))
    assert np.all(states[:, 0] - 0.5 <= 1.0 + 1e-6)
    assert np.all(states[:, 0] - 0.5 >= 0.97)
    assert np.allclose(states[:, 1], 0.2, atol=0.04)


def test_states_stay_inside_the_maze_bounds():
    envs = spiral_envs()
    envs.states = np.array([[1.5, 10.5]])  # the free right column
    for _ in range(3):
        states, _ = envs.step(np.array([[0.0, 1.0]]))
    assert 10.9 <= states[0, 1] <= 11.0
    # the bound itself is inside, and belongs to the last cell; a hair past it is outside
    walls = jnp.asarray(tasks.get_task("spiral").walls)
    assert not bool(tasks.is_blocked(jnp.array([1.5, 11.0]), walls))
    with jax.enable_x64(True):
        assert bool(tasks.is_blocked(jnp.array([1.5, 11.0 + 1e-9], jnp.float64), walls))
    assert tasks.cell_of(np.array([10.0, 11.0]), (11, 11)).tolist() == [10, 10]


def test_success_is_within_radius_one_of_the_goal():
    envs = spiral_envs(3)
    envs.action_noise = 0.0
    envs.states = np.array([[10.0, 9.05], [10.0, 8.95], [9.0, 10.0]])  # 0.95, 1.05 and exactly 1 from (10, 10)
    _, reached = envs.step(np.zeros((3, 2)))
    assert reached.tolist() == [True, False, False]  # strictly within 1.0
    # judged on the state after the action: into the goal's disc from outside it, and out of it from inside
    envs = spiral_envs(2)
    envs.action_noise = 0.0
    envs.states = np.array([[8.5, 10.5], [9.5, 10.5]])  # 1.58 and 0.71 from (10, 10)
    states, reached = envs.step(np.array([[1.0, 0.0], [-1.0, 0.0]]))
    np.testing.assert_allclose(states, [[9.5, 10.5], [8.5, 10.5]], atol=1e-9)
    assert reached.tolist() == [True, False]


def test_reset_returns_the_fixed_start_every_time():
    envs = spiral_envs(3)
    envs.reset()
    envs.step(np.ones((3, 2)))
    states, goals = envs.reset()
    assert np.array_equal(states, np.tile([5.0, 5.0], (3, 1)))
    assert np.array_equal(goals, np.tile([10.0, 10.0], (3, 1)))


def test_multi_goal_reset_draws_random_free_starts_and_goals():
    task = tasks.get_task("spiral")
    envs = task.make_envs(500, seed=3)
    states, goals = envs.reset(multi_goal=True)
    walls = task.walls
    for points in (states, goals):
        cells = tasks.cell_of(points, walls.shape)
        assert np.all(walls[cells[:, 0], cells[:, 1]] == 0)
        assert len(np.unique(cells, axis=0)) > 40  # spread over the 55 free cells
    assert not np.allclose(states, goals)


def test_same_seed_gives_the_same_noise():
    a, b = spiral_envs(4, seed=7), spiral_envs(4, seed=7)
    actions = np.full((4, 2), 0.3)
    assert np.array_equal(a.step(actions)[0], b.step(actions)[0])


def test_unknown_task_names_the_allowed_values():
    with pytest.raises(ValueError, match="allowed: spiral, impossible"):
        tasks.get_task("spirall")


def test_first_success_means_reaching_s_star_even_when_goals_are_sampled():
    envs = spiral_envs(2)
    _, goals = envs.reset(multi_goal=True)
    assert not np.allclose(goals, [10.0, 10.0])
    assert envs.reached_single_goal(np.array([[10.0, 9.5], [5.0, 5.0]])).tolist() == [True, False]


def test_the_loop_counts_the_first_episode_that_reached_s_star_not_its_sampled_goal(tmp_path):
    """Episodes 1 and 3 reach their sampled goals, episode 4 reaches s*: the first success is episode 4
    (1-based), and the success rate counts the commanded goals (2 of 4); episodes.csv has both columns."""
    import sgcrl_mini as sm
    import training

    config = sm.make_config("default", task="open", explore="multi", num_envs=4, hidden=(16, 16))
    run = training.SeedRun(config, tmp_path / "run", resume=False)
    run.open_logs()
    observations = np.full((4, 51, 2), 0.5, np.float32)
    run.record_round(sm.Episodes(observations, np.zeros((4, 50, 2), np.float32), *np.zeros((2, 4, 2), np.float32),
                                 np.array([1, 0, 1, 0], bool), np.array([0, 0, 0, 1], bool), np.zeros(4)))
    assert run.counters.first_success_episode == 4 and run.counters.episodes == 4
    assert run.counters.window_successes == 2 and run.counters.env_steps == 200
    run.logs.close()
    rows = (tmp_path / "run" / "episodes.csv").read_text().splitlines()[1:]
    assert [row.split(",")[:4] for row in rows] == [["1", "50", "1", "0"], ["2", "100", "0", "0"],
                                                    ["3", "150", "1", "0"], ["4", "200", "0", "1"]]


def reference_step(walls, state, action):
    """The release's dynamics written out in plain float64 Python, one env: 10 substeps, axis 0 then axis 1, a
    move kept only if the new point is inside [0, H] x [0, W] and not in a wall cell."""
    height, width = walls.shape
    state = [float(state[0]), float(state[1])]
    for _ in range(10):
        for axis in (0, 1):
            tentative = list(state)
            tentative[axis] += 0.1 * float(action[axis])
            row, col = (min(max(int(np.floor(c)), 0), n - 1) for c, n in zip(tentative, (height, width)))
            inside = 0 <= tentative[0] <= height and 0 <= tentative[1] <= width
            if inside and walls[row, col] == 0:
                state = tentative
    return state


@pytest.mark.parametrize("task_name", ["spiral", "u-maze"])
def test_the_maze_steps_in_float64_axis_0_then_axis_1_as_released(task_name):
    """Saturated actions put states exactly on cell boundaries, where float32 rounding or the other axis order
    decides a collision differently: every step must match the float64 reference to 1e-12."""
    task = tasks.get_task(task_name)
    envs = task.make_envs(64, 5)
    rng = np.random.default_rng(0)
    for _ in range(200):
        before = envs.observe()
        actions = rng.choice([-1.0, 1.0], size=(64, 2)) * rng.choice([1.0, 1.0, 0.7], size=(64, 2))
        noise_rng_state = envs.rng.bit_generator.state
        noise = envs.draw_noise()
        envs.rng.bit_generator.state = noise_rng_state  # step draws the same noise again
        after, _ = envs.step(actions)
        for i in range(64):
            expected = reference_step(task.walls, before[i], np.clip(actions[i] + noise[i], -1.0, 1.0))
            assert np.abs(after[i] - expected).max() < 1e-12, (i, before[i], actions[i])
