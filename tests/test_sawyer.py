"""The Sawyer tasks on Meta-World v3: layouts, goals, success rules, seeding, perturbation, video."""

import ctypes.util
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import tasks

ROOT = Path(__file__).parents[1]
BIN, BOX, PEG = (tasks.get_task(name) for name in ("sawyer-bin", "sawyer-box", "sawyer-peg"))


@pytest.fixture(scope="module")
def resets():
    """One reset of two envs of each task, seed 0."""
    out = {}
    for task in (BIN, BOX, PEG):
        envs = task.make_envs(2, 0)
        states, goals = envs.reset()
        out[task.name] = (envs, states, goals)
    return out


@pytest.mark.parametrize("name,obs_dim", [("sawyer-bin", 7), ("sawyer-box", 11), ("sawyer-peg", 7)])
def test_state_layout_is_hand_gripper_object(resets, name, obs_dim):
    envs, states, goals = resets[name]
    assert states.shape == goals.shape == (2, obs_dim)
    env = envs.envs[0]
    assert np.allclose(states[0, :3], env.get_endeff_pos())
    assert states[0, 3] == pytest.approx(1.0, abs=0.02)  # the gripper starts open
    if name == "sawyer-peg":
        assert np.allclose(states[0, 4:7], env._get_site_pos("pegHead"))
    else:
        assert np.allclose(states[0, 4:7], env._get_pos_objects())
    if name == "sawyer-box":
        assert np.linalg.norm(states[0, 7:11]) == pytest.approx(1.0)  # the lid's orientation, a unit quaternion


def test_the_lid_usually_starts_upright():
    states, _ = BOX.make_envs(8, 0).reset()
    upright = np.linalg.norm(states[:, 7:11] - [0.707, 0, 0, 0.707], axis=1) < 0.01
    assert upright.mean() >= 0.75  # Meta-World now and then resets it tilted against the box


def test_goals_are_the_papers_ideal_final_states(resets):
    for name, offset in (("sawyer-bin", (0, 0, 0.03)), ("sawyer-box", (0, 0, 0.03)), ("sawyer-peg", (0.13, 0, 0.03))):
        envs, _, goals = resets[name]
        assert np.allclose(goals[:, :3] - goals[:, 4:7], offset)
        assert np.all(goals[:, 3] == 0.4)
    assert np.allclose(resets["sawyer-bin"][2][:, 4:7], [0.12, 0.70, 0.02])
    for name in ("sawyer-box", "sawyer-peg"):  # Meta-World's random target of this episode
        envs, _, goals = resets[name]
        assert np.allclose(goals[0, 4:7], envs.envs[0]._target_pos) and not np.allclose(goals[0], goals[1])
    assert np.allclose(resets["sawyer-box"][2][:, 7:], [0.707, 0, 0, 0.707])
    peg_hole = resets["sawyer-peg"][2][:, 4:7]
    assert np.all((-0.32 <= peg_hole[:, 0]) & (peg_hole[:, 0] <= -0.22))
    assert np.all((0.4 <= peg_hole[:, 1]) & (peg_hole[:, 1] <= 0.7))


def test_the_task_list_prints_the_whole_s_star(resets):
    """`sgcrl-mini tasks` shows every part of s*: the bin's numbers are the env's goal, the others' offsets theirs."""
    numbers = [float(x) for x in re.findall(r"-?\d+\.\d+", BIN.goal)]
    assert np.allclose(numbers, resets["sawyer-bin"][2][0], atol=0.005)
    for task in (BOX, PEG):
        goal = resets[task.name][2][0]
        printed = [float(x) for x in re.findall(r"-?\d+\.\d+", task.goal)]
        assert np.allclose(printed[:4], [*(goal[:3] - goal[4:7]), goal[3]], atol=0.005)
        assert np.allclose(printed[4:], goal[7:], atol=0.005)  # the box's lid; nothing for the peg


def placed(task, object_offset, quat_offset=0.0):
    goal = task.goal_state(np.array([0.0, 0.7, 0.1]))
    state = goal.copy()
    state[4:7] += object_offset
    if task.kind == "box":
        state[7] += quat_offset
    return state, goal


@pytest.mark.parametrize("task,axis,inside,outside", [
    (BIN, 0, 0.049, 0.051), (BIN, 2, 0.049, 0.051),
    (BOX, 1, 0.079, 0.081),
    (PEG, 0, 0.069, 0.071),  # x counts once ...
    (PEG, 1, 0.0345, 0.0355),  # ... y and z twice
    (PEG, 2, 0.0345, 0.0355),
])
def test_success_thresholds_on_placed_objects(task, axis, inside, outside):
    for distance, expected in ((inside, True), (outside, False)):
        offset = np.zeros(3)
        offset[axis] = distance
        state, goal = placed(task, offset)
        assert bool(task.success(state, goal)) is expected


def test_box_success_also_needs_the_lid_upright():
    assert bool(BOX.success(*placed(BOX, np.zeros(3), quat_offset=0.079)))
    assert not bool(BOX.success(*placed(BOX, np.zeros(3), quat_offset=0.081)))


def test_bin_block_placed_at_the_goal_succeeds_in_the_simulator():
    envs = BIN.make_envs(1, 0)
    envs.reset()
    env = envs.envs[0]
    com_offset = env._get_pos_objects() - env.data.qpos[9:12]
    env._set_obj_xyz(np.array([0.12, 0.70, 0.02]) - com_offset)
    states = envs.observe()
    assert np.allclose(states[0, 4:7], [0.12, 0.70, 0.02], atol=1e-6)
    assert bool(BIN.success(states, envs.goals)[0])


@pytest.mark.parametrize("task,policy", [(BIN, "SawyerBinPickingV3Policy"), (BOX, "SawyerBoxCloseV3Policy"),
                                         (PEG, "SawyerPegInsertionSideV3Policy")], ids=["bin", "box", "peg"])
def test_metaworlds_scripted_policy_solves_each_task_through_our_actions_states_and_success(task, policy):
    """Each goal is reachable through the interface the agent has (its 4-D action, 150 steps, our state and the
    released success rule), and a solved state lies near the hand-built s*: the hand and gripper never match it
    exactly, so success sits ≈ 0.08-0.12 from s* in ‖s − s*‖."""
    import metaworld.policies

    import sgcrl_mini as sm

    envs = task.make_envs(10, 0)
    scripted = getattr(metaworld.policies, policy)()
    episodes = sm.collect_episodes(envs, lambda s, g, t: np.stack([scripted.get_action(env._get_obs())
                                                                   for env in envs.envs]), multi_goal=False)
    solved, closest = episodes.success, episodes.min_distance
    assert solved.sum() >= 7
    assert np.all(closest[solved] < 0.13) and np.all(closest[~solved] > 0.13)


def test_the_same_seed_gives_identical_resets_and_first_steps():
    a, b = BOX.make_envs(2, 5), BOX.make_envs(2, 5)
    assert np.array_equal(a.reset()[1], b.reset()[1])
    actions = np.full((2, 4), 0.5)
    assert np.array_equal(a.step(actions)[0], b.step(actions)[0])
    assert not np.array_equal(BOX.make_envs(2, 6).reset()[1], a.reset()[1])


@pytest.mark.parametrize("task", [BIN, BOX, PEG], ids=lambda t: t.name)
def test_the_lean_step_and_reset_give_bit_for_bit_the_states_of_metaworlds_own(task):
    """Two full episodes, through a reset, of the physics-only step and reset and of Meta-World's env.step and
    env.reset with the state read by name, from the same seed and actions. Each env drifts its own way, so that
    some hands are pushed against the mocap's box and some grippers closed."""
    lean = task.make_envs(4, 3)
    reference = tasks.MetaWorldSawyerEnvs(task, 4, np.random.default_rng(3))
    rng = np.random.default_rng(1)
    for _ in range(2):
        for lean_part, reference_part in zip(lean.reset(), reference.reset()):
            assert np.array_equal(lean_part, reference_part)
        drift = rng.uniform(-0.8, 0.8, (4, 4))
        for t in range(task.episode_length):
            actions = rng.uniform(-1, 1, (4, 4)) + drift
            assert np.array_equal(lean.step(actions)[0], reference.step(actions)[0]), f"step {t}"


@pytest.mark.parametrize("task", [BIN, BOX, PEG], ids=lambda t: t.name)
def test_perturbation_moves_the_object_by_exactly_delta(task):
    envs = task.make_envs(2, 1)
    envs.reset()
    before = envs.observe()
    delta = np.array([[0.01, 0.02, 0.03], [0.05, 0.0, 0.04]])
    envs.perturb(delta)
    after = envs.observe()
    assert np.allclose(after[:, 4:7] - before[:, 4:7], delta, atol=1e-9)
    assert np.allclose(after[:, :4], before[:, :4])


def test_multi_goal_bin_goals_lie_between_block_and_bin_in_the_air():
    envs = BIN.make_envs(20, 2)
    states, goals = envs.reset(multi_goal=True)
    assert np.all((goals[:, 6] >= 0.03) & (goals[:, 6] <= 0.12))
    assert np.all(goals[:, 4] >= states[:, 4] - 0.06) and np.all(goals[:, 4] <= 0.17)


def test_a_multi_goal_box_episode_keeps_its_own_s_star_beside_its_sampled_goal():
    """The box's s* moves with metaworld's target every episode; the single-goal actor ablation trains on it."""
    import sgcrl_mini as sm

    envs = BOX.make_envs(2, 4)
    rng = np.random.default_rng(0)
    single_goals = []
    for _ in range(2):
        batch = sm.collect_episodes(envs, lambda s, g, t: rng.uniform(-1, 1, (2, 4)), multi_goal=True)
        assert np.allclose(batch.single_goals, [BOX.goal_state(env._target_pos) for env in envs.envs])
        assert not np.allclose(batch.single_goals, batch.commanded_goals)
        single_goals.append(batch.single_goals)
    assert not np.allclose(*single_goals)


def test_exploration_cells_are_1cm_of_object_xy():
    base = np.zeros(7)
    base[4:6] = (0.101, 0.701)
    nudged = base.copy()
    nudged[4] += 0.008
    moved = base.copy()
    moved[4] += 0.012
    assert BIN.cells(base) == BIN.cells(nudged) != BIN.cells(moved)


def test_a_resumed_sawyer_run_replays_the_uninterrupted_one(tmp_path):
    import sgcrl_mini as sm
    import training

    config = sm.make_config("default", task="sawyer-peg", env_steps=1200, num_envs=2, hidden=(16, 16),
                            batch_size=32, warmup_steps=300, eval_every=300, eval_episodes=1, checkpoint_every=10_000)
    whole = training.train(config, tmp_path / "whole")
    rounds = iter(range(100))
    training.train(config, tmp_path / "part", should_stop=lambda: next(rounds) == 1)
    resumed = training.train(config, tmp_path / "part", resume=True)
    assert resumed["final_metrics"] == whole["final_metrics"]
    for log in ("episodes.csv", "trajectories.jsonl"):
        assert (tmp_path / "part" / log).read_text() == (tmp_path / "whole" / log).read_text()


def test_a_group_of_sawyer_seeds_trains_each_seed_as_alone(tmp_path):
    """The command line runs one Sawyer seed per process; the Python API may group them (without refresh_every)."""
    import dataclasses

    import sgcrl_mini as sm
    import training

    config = sm.make_config("default", task="sawyer-bin", env_steps=600, num_envs=2, hidden=(16, 16),
                            batch_size=32, warmup_steps=300, eval_every=300, eval_episodes=1)
    seeds = [dataclasses.replace(config, seed=seed) for seed in (0, 1)]
    training.train_group(seeds, [tmp_path / "seed0", tmp_path / "seed1"])
    training.train(seeds[1], tmp_path / "alone")
    for log in ("episodes.csv", "trajectories.jsonl"):
        assert (tmp_path / "seed1" / log).read_text() == (tmp_path / "alone" / log).read_text()
    assert (tmp_path / "seed0" / "episodes.csv").read_text() != (tmp_path / "seed1" / "episodes.csv").read_text()


def gl_available():
    return bool(ctypes.util.find_library("OSMesa") or ctypes.util.find_library("EGL"))


def test_plot_psi_norms_of_a_sawyer_run_draws_the_top_and_side_views_with_the_objects_paths(tmp_path):
    import analysis
    import sgcrl_mini as sm
    import training

    run = tmp_path / "bin"
    config = sm.make_config("default", task="sawyer-bin", env_steps=600, num_envs=2, hidden=(16, 16), batch_size=8,
                            warmup_steps=300, eval_every=300, eval_episodes=1, repr_norm=False)
    training.train(config, run)
    result = cli("plot", str(run), "--psi-norms")
    assert result.returncode == 0, result.stderr
    assert (run / "psi_norms.png").read_bytes().startswith(b"\x89PNG")
    figure = analysis.plot_psi_norms(run)
    top, side = (ax for ax in figure.axes if ax.get_title().startswith(("top view", "side view")))
    assert top.get_title() == "top view at z = 0.03" and side.get_title() == "side view at y = 0.7"
    logged = [np.array(row["states"]) for row in analysis.read_trajectories(run)]
    assert len(logged) >= 2
    # the object's path (state columns 4-6: x, y on the top view; x, z on the side view), not the hand's
    for ax, up in ((top, 5), (side, 6)):
        paths = [line for line in ax.get_lines() if len(line.get_xdata()) > 1]
        assert len(paths) == len(logged)
        for path, states in zip(paths, logged):
            np.testing.assert_array_equal(path.get_xdata(), states[:, 4])
            np.testing.assert_array_equal(path.get_ydata(), states[:, up])


def cli(*args, **environment):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "200", **environment}
    return subprocess.run([sys.executable, "-m", "cli", *args], capture_output=True, text=True, env=env, cwd=ROOT)


def test_sawyer_smoke_run_trains_evaluates_perturbs_and_renders(tmp_path):
    run = tmp_path / "box"
    result = cli("train", "sawyer-box", "--steps", "1200", "--num-envs", "2", "--warmup-steps", "600",
                 "--eval-every", "1200", "--eval-episodes", "2", "--hidden", "16,16", "--batch-size", "32",
                 "--out", str(run))
    assert result.returncode == 0, result.stderr
    summary = json.loads((run / "summary.json").read_text())
    assert summary["episodes"] == 8 and summary["updates"] > 0 and summary["cells_visited"] >= 1
    evaluated = cli("eval", str(run), "--episodes", "2", "--perturb", "dynamic")
    assert evaluated.returncode == 0, evaluated.stderr
    assert "success 0/2" in evaluated.stdout or "success 1/2" in evaluated.stdout or "success 2/2" in evaluated.stdout
    # --perturb all: the three evaluations of the same episodes, as the separate commands give them, with p
    each = [cli("eval", str(run), "--episodes", "2", *flags).stdout.strip()
            for flags in ([], ["--perturb", "static"], ["--perturb", "dynamic"])]
    together = cli("eval", str(run), "--episodes", "2", "--perturb", "all", COLUMNS="60")  # a line each, unwrapped
    assert together.returncode == 0, together.stderr
    lines = together.stdout.strip().splitlines()
    assert lines[0] == each[0] and lines[1].startswith(each[1]) and lines[2].startswith(each[2])
    counts = [int(line.split("success ")[1].split("/")[0]) for line in lines]
    for line, count in zip(lines[1:], counts[1:]):
        # Two paired episodes: p = 0.5 when both pairs differ the same way (0/2 against 2/2), else 1 (no pair
        # differs, one does, or the two differ in opposite ways); test_cli checks the arithmetic on more pairs.
        p = 0.5 if abs(count - counts[0]) == 2 else 1
        assert line.endswith(f", p = {p:.2g} against unperturbed (McNemar, paired episodes)"), line
    if not gl_available():
        pytest.skip("no OpenGL library for offscreen rendering (install libosmesa6)")
    gif = tmp_path / "box.gif"
    rendered = cli("eval", str(run), "--episodes", "1", "--video", str(gif))
    assert rendered.returncode == 0, rendered.stderr
    from PIL import Image

    with Image.open(gif) as image:
        assert image.size == (240, 240) and image.n_frames == 151  # s_0 ... s_T


@pytest.fixture(scope="module")
def bin_run(tmp_path_factory):
    """One round of two sawyer-bin episodes, to render."""
    run = tmp_path_factory.mktemp("bin") / "run"
    trained = cli("train", "sawyer-bin", "--steps", "300", "--num-envs", "2", "--warmup-steps", "300",
                  "--eval-every", "300", "--eval-episodes", "1", "--hidden", "16,16", "--batch-size", "8",
                  "--out", str(run))
    assert trained.returncode == 0, trained.stderr
    return run


@pytest.mark.parametrize("backend, library", [("egl", "EGL"), ("osmesa", "OSMesa")])
def test_a_video_leaves_no_traceback_at_exit(tmp_path, bin_run, backend, library):
    """The renderer's GL context is freed before the interpreter exits, not by the garbage collector once the GL
    modules are torn down (which prints "Exception ignored in ... eglGetCurrentContext")."""
    if not ctypes.util.find_library(library):
        pytest.skip(f"no {library} library for offscreen rendering")
    rendered = cli("eval", str(bin_run), "--episodes", "1", "--video", str(tmp_path / "bin.gif"), MUJOCO_GL=backend)
    assert rendered.returncode == 0, rendered.stderr
    assert "Exception ignored" not in rendered.stderr and "Traceback" not in rendered.stderr, rendered.stderr
    assert (tmp_path / "bin.gif").stat().st_size > 0


def test_sawyer_seeds_train_as_groups_of_one_each_identical_to_the_seed_alone(tmp_path):
    """MuJoCo cannot be batched: --seeds runs one process per seed, and each is exactly the single run."""
    args = ["--steps", "600", "--num-envs", "2", "--warmup-steps", "300", "--eval-every", "300",
            "--eval-episodes", "1", "--hidden", "16,16", "--batch-size", "32"]
    grouped = cli("train", "sawyer-peg", "--seeds", "0-1", "--jobs", "2", "--out", str(tmp_path / "group"), *args)
    assert grouped.returncode == 0, grouped.stderr
    assert json.loads((tmp_path / "group" / "group.json").read_text())["groups"] == [[0], [1]]
    alone = cli("train", "sawyer-peg", "--seed", "1", "--out", str(tmp_path / "alone"), *args)
    assert alone.returncode == 0, alone.stderr
    for log in ("episodes.csv", "trajectories.jsonl"):
        assert (tmp_path / "group" / "seed1" / log).read_text() == (tmp_path / "alone" / log).read_text()
    grouped, alone = tmp_path / "group" / "seed0" / "episodes.csv", tmp_path / "alone" / "episodes.csv"
    assert grouped.read_text() != alone.read_text()


@pytest.mark.parametrize("task", [BIN, BOX])
def test_psi_norm_views_put_hand_and_object_together_at_the_grasp_value(task):
    """fig. repr: ‖ψ(g)‖² where hand = object = x and the gripper is at 0.4, seen from the top and the side."""
    import jax
    import jax.numpy as jnp

    import analysis
    import sgcrl_mini as sm

    config = sm.make_config("default", task=task.name, repr_norm=False, hidden=(16, 16))
    params = sm.init_critic(jax.random.key(0), config, task.obs_dim, task.action_dim)
    top, side = analysis.psi_norm_views(params, task)
    lid = [0.707, 0.0, 0.0, 0.707] if task.kind == "box" else []
    for view, point in ((top, lambda x, y: [x, y, 0.03]), (side, lambda x, z: [x, 0.70, z])):
        i, j = 30, 10
        goal = jnp.array([[*point(view.x[j], view.y[i]), 0.4, *point(view.x[j], view.y[i]), *lid]], jnp.float32)
        psi = sm.mlp(params["g_encoder"], goal)
        assert view.values[i, j] == pytest.approx(float(jnp.sum(psi**2)), rel=1e-5)
    # the object's reach in 1 cm pixels, and 0-0.4 m above the table
    np.testing.assert_allclose([top.x[0], top.x[-1], top.y[0], top.y[-1], side.y[0], side.y[-1]],
                               [-0.5, 0.5, 0.2, 1.1, 0.0, 0.4], atol=1e-12)
    assert top.values.shape == (91, 101) and side.values.shape == (41, 101)
    for spacing in (np.diff(top.x), np.diff(top.y), np.diff(side.x), np.diff(side.y)):
        np.testing.assert_allclose(spacing, 0.01)
