"""The goal-similarity map (similarity.jsonl): f(c, π(c, s*), s*) over a maze's free cells at every evaluation,
its summaries in metrics.jsonl, and its picture."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import analysis
import rundir
import sgcrl_mini as sm
import training
import tasks


def layer(w, b=None):
    w = jnp.asarray(w, jnp.float32)
    return {"w": w, "b": jnp.zeros(w.shape[1]) if b is None else jnp.asarray(b, jnp.float32)}


def still_policy(obs_dim=2, action_dim=2):
    """A policy whose greedy action is 0 everywhere: its mean head's weights are zero."""
    return {"torso": [layer(np.ones((2 * obs_dim, 3)))], "mean": [layer(np.zeros((3, action_dim)))],
            "std": [layer(np.zeros((3, action_dim)))]}


def test_inner_product_similarity_is_phi_dot_psi_of_the_greedy_action_and_its_cosine():
    # φ(s, a) = (s_row, s_col) (the action's weights are irrelevant: a = 0), ψ(g) = (g_row, 2 g_col).
    critic = {"sa_encoder": [layer(np.eye(4, 2))], "g_encoder": [layer(np.diag([1.0, 2.0]))]}
    states = jnp.array([[0.5, 0.5], [3.5, 1.5], [2.5, 4.5]])
    goal = jnp.array([10.0, 10.0])
    value, cosine = sm.goal_similarity(critic, still_policy(), states, goal)
    psi = np.array([10.0, 20.0])
    np.testing.assert_allclose(value, np.asarray(states) @ psi, rtol=1e-6)
    expected_cosine = np.asarray(states) @ psi / (np.linalg.norm(states, axis=1) * np.linalg.norm(psi))
    np.testing.assert_allclose(cosine, expected_cosine, rtol=1e-5)


def test_similarity_scores_with_the_critics_energy_and_bounded_representations():
    critic = {"sa_encoder": [layer(np.eye(4, 2))], "g_encoder": [layer(np.diag([1.0, 2.0]))]}
    states, goal = jnp.array([[0.5, 0.5], [3.5, 1.5]]), jnp.array([10.0, 10.0])
    value, _ = sm.goal_similarity(critic, still_policy(), states, goal, energy="neg-l2")
    np.testing.assert_allclose(value, -np.linalg.norm(np.asarray(states) - [10.0, 20.0], axis=1), rtol=1e-5)
    bounded = {**critic, "log_temperature": jnp.log(jnp.float32(0.5))}  # repr_norm: cosines divided by 0.5
    value, cosine = sm.goal_similarity(bounded, still_policy(), states, goal)
    np.testing.assert_allclose(value, 2.0 * np.asarray(cosine), rtol=1e-5)
    assert np.all(np.abs(np.asarray(cosine)) <= 1.0)


def test_monolithic_similarity_is_q_of_the_greedy_action_with_no_cosine():
    # Q(s, a, g) = s_row - 2 s_col + 0.5 g_row + 1 (one linear layer on concat(s, a, g)).
    critic = {"q": [layer([[1.0], [-2.0], [7.0], [7.0], [0.5], [0.0]], [1.0])]}
    states = jnp.array([[0.5, 0.5], [3.5, 1.5]])
    value, cosine = sm.goal_similarity(critic, still_policy(), states, jnp.array([10.0, 10.0]))
    np.testing.assert_allclose(value, [0.5 - 1.0 + 5.0 + 1.0, 3.5 - 3.0 + 5.0 + 1.0], rtol=1e-6)
    assert np.isnan(np.asarray(cosine)).all()


def test_summaries_split_visited_from_unvisited_cells_and_find_the_peak():
    cells = np.array([[0, 0], [0, 1], [1, 1], [2, 3]])
    value = np.array([1.0, 60.0, 50.0, -4.0])  # the largest value on a visited cell, the unvisited one's below it
    cosine = np.array([0.1, 0.3, 0.9, -0.1])
    visited = np.array([True, True, False, False])
    summary = training.similarity_summary(cells, value, cosine, visited)
    assert summary["similarity/visited_mean"] == 30.5
    assert summary["similarity/unvisited_mean"] == 23.0
    assert summary["similarity/unvisited_max"] == 50.0
    assert summary["similarity/peak_cell"] == [0, 1]  # over every cell
    assert summary["similarity/cosine_visited_mean"] == pytest.approx(0.2)
    assert summary["similarity/cosine_unvisited_mean"] == pytest.approx(0.4)
    everything = training.similarity_summary(cells, value, cosine, np.ones(4, bool))
    assert everything["similarity/unvisited_mean"] is None and everything["similarity/unvisited_max"] is None
    monolithic = training.similarity_summary(cells, value, np.full(4, np.nan), visited)
    assert monolithic["similarity/cosine_visited_mean"] is None


@pytest.fixture(scope="module", params=[True, False], ids=["bounded", "unbounded"])
def small_run(tmp_path_factory, request):
    run_dir = tmp_path_factory.mktemp("similarity") / "run"
    config = sm.make_config("default", task="u-maze", env_steps=3000, num_envs=4, hidden=(16, 16), batch_size=8,
                            warmup_steps=1000, eval_every=1000, eval_episodes=2, repr_norm=request.param)
    training.train(config, run_dir)
    return config, run_dir


def test_the_logged_map_is_the_critic_evaluated_by_hand_at_every_free_cell(small_run):
    config, run_dir = small_run
    task = tasks.get_task(config.task)
    rows = [json.loads(line) for line in (run_dir / "similarity.jsonl").read_text().splitlines()]
    metrics = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [row["env_steps"] for row in rows] == [row["env_steps"] for row in metrics] == [1000, 2000, 3000]
    # The last evaluation used the parameters the final checkpoint holds.
    template = sm.init_train_state(jax.random.key(0), config, task.obs_dim, task.action_dim)
    state = rundir.load_checkpoint(run_dir, {"train_state": template})[0]["train_state"]
    walls, goal = task.walls, task.single_goal.astype(np.float32)
    value, cosine = np.array(rows[-1]["value"], float), np.array(rows[-1]["cosine"], float)
    assert np.isnan(value[walls == 1]).all() and np.isfinite(value[walls == 0]).all()
    for row, col in tasks.free_cells(walls):
        centre = np.array([[row + 0.5, col + 0.5]], np.float32)
        action = sm.greedy_action(state.policy_params, centre, goal[None])
        sa_repr = sm.mlp(state.critic_params["sa_encoder"], jnp.concatenate([centre, action], axis=-1))[0]
        g_repr = sm.mlp(state.critic_params["g_encoder"], goal[None])[0]
        by_cosine = float(sa_repr @ g_repr / (jnp.linalg.norm(sa_repr) * jnp.linalg.norm(g_repr)))
        # The bounded critic's logit is the cosine over its learned temperature exp(s); the paper's is φ·ψ.
        by_hand = (by_cosine / float(jnp.exp(state.critic_params["log_temperature"])) if config.repr_norm
                   else float(sa_repr @ g_repr))
        assert value[row, col] == pytest.approx(by_hand, rel=1e-3, abs=1e-6)
        assert cosine[row, col] == pytest.approx(by_cosine, rel=1e-3, abs=1e-6)
    # The summaries in metrics.jsonl are those of the map and the cells visited by then.
    visited = np.zeros(walls.shape, bool)
    visited[tuple(np.array(rows[-1]["visited"]).T)] = True
    assert visited.sum() == metrics[-1]["train/cells_visited"]
    arrays, _ = rundir.read_checkpoint(run_dir)  # every state of every episode so far (the buffer holds them all)
    stored = arrays["['buffer'].observations"][:int(arrays["['buffer'].size"])]
    stored_cells = {tuple(c) for c in tasks.cell_of(stored.reshape(-1, 2), walls.shape)}
    assert stored_cells == {tuple(c) for c in rows[-1]["visited"]}
    free = walls == 0
    assert metrics[-1]["similarity/visited_mean"] == pytest.approx(value[free & visited].mean(), rel=1e-3)
    assert metrics[-1]["similarity/peak_cell"] == list(np.unravel_index(np.nanargmax(value), walls.shape))


def test_plot_draws_the_map_and_its_curves(small_run):
    _, run_dir = small_run
    fig = analysis.plot_run(run_dir, run_dir / "plot.png")
    titles = [ax.get_title() for ax in fig.get_axes()]
    assert any(t.startswith("goal similarity at") for t in titles)
    assert "similarity: visited vs unvisited cells" in titles
    assert (run_dir / "plot.png").stat().st_size > 0


def test_a_sawyer_or_sac_run_writes_no_map(tmp_path):
    config = sm.make_config("default", task="open", algo="sac", env_steps=800, num_envs=4, hidden=(16, 16),
                            batch_size=8, warmup_steps=400, eval_every=400, eval_episodes=2)
    training.train(config, tmp_path / "sac")
    assert not (tmp_path / "sac" / "similarity.jsonl").exists()
    assert "similarity/visited_mean" not in json.loads((tmp_path / "sac" / "metrics.jsonl").read_text().splitlines()[0])
