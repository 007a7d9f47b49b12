"""Ablations and plots: variants, the results table, `sgcrl-mini ablate` and `sgcrl-mini plot` end to end."""

import dataclasses
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import analysis
import sgcrl_mini as sm
import tasks
import training

ROOT = Path(__file__).parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def cli(*args, cwd=ROOT):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "200"}
    return subprocess.run([sys.executable, "-m", "cli", *args], capture_output=True, text=True, env=env, cwd=cwd)


def test_grid_of_two_axes_gives_the_four_runs_of_the_papers_ablation():
    base = sm.make_config("default")
    variants = analysis.ablation_variants(base, {"explore": ["single", "multi"], "actor_goals": ["mixed", "single"]})
    assert list(variants) == ["explore=single,actor_goals=single", "explore=single,actor_goals=mixed",
                              "explore=multi,actor_goals=single", "explore=multi,actor_goals=mixed"]
    assert variants["explore=multi,actor_goals=single"].explore == "multi"
    assert variants["explore=multi,actor_goals=single"].actor_goals == "single"  # named: kept


def test_a_variant_leaves_at_the_papers_value_what_its_learner_cannot_use():
    base = sm.make_config("default")
    assert (base.repr_norm, base.actor_goals) == (True, "single")
    critics = analysis.ablation_variants(base, {"critic": ["monolithic"]})
    inner, monolithic = critics["critic=inner"], critics["critic=monolithic"]
    assert inner == base and monolithic.repr_norm is False  # the monolithic critic has no φ, ψ to normalise
    assert dataclasses.replace(monolithic, critic="inner", repr_norm=True) == inner
    for variant in analysis.ablation_variants(base, {"algo": ["sac", "sac-her"]}).values():
        if variant.algo != "sgcrl":
            assert (variant.repr_norm, variant.actor_goals) == (False, "mixed")
            assert dataclasses.replace(variant, algo="sgcrl", repr_norm=True, actor_goals="single") == base
    multi = analysis.ablation_variants(base, {"explore": ["multi"]})["explore=multi"]
    assert multi.actor_goals == "mixed"  # an actor commanded with sampled goals learns them
    # The command line's settings go the same way; one asked for by name is kept, and checked.
    assert sm.make_config("default", algo="sac").repr_norm is False
    assert sm.make_config("default", critic="monolithic").actor_goals == "single"
    with pytest.raises(ValueError, match="repr_norm must be false with algo sac"):
        sm.make_config("default", algo="sac", repr_norm=True)


def test_critic_ablation_runs_both_critics_at_batch_32_with_the_same_update_ratio():
    base = sm.make_config("default", batch_size=256)
    variants = analysis.ablation_variants(base, {"critic": ["monolithic"]})
    assert [c.critic for c in variants.values()] == ["inner", "monolithic"]
    assert {c.batch_size for c in variants.values()} == {32}
    assert {c.updates_per_env_step for c in variants.values()} == {base.updates_per_env_step}


def test_entropy_ablation_takes_every_reading_of_the_entropy_setting():
    base = sm.make_config("default")
    for value in ("off", "fixed"):
        variants = analysis.ablation_variants(base, {"entropy": [value]})
        assert [c.entropy for c in variants.values()] == ["adaptive", value]


def test_against_runs_the_same_settings_on_the_other_task():
    base = sm.make_config("default", task="impossible", batch_size=64)
    variants = analysis.ablation_variants(base, {"task": ["impossible-control"]})
    assert list(variants) == ["task=impossible", "task=impossible-control"]
    assert [c.task for c in variants.values()] == ["impossible", "impossible-control"]
    control = variants["task=impossible-control"]
    assert dataclasses.replace(control, task="impossible") == variants["task=impossible"]


@pytest.mark.parametrize("axis,value", [(axis, analysis.AXES[axis][1]) for axis in analysis.GRID_AXES])
def test_every_variant_takes_a_real_update(axis, value):
    config = sm.make_config("default", hidden=(16, 16), repr_dim=8, batch_size=16, **{axis: value})
    state = sm.init_train_state(jax.random.key(0), config, 2, 2)
    buffer = sm.init_buffer(8, 10, 2, 2)
    rng = np.random.default_rng(0)
    buffer = sm.add_episodes(buffer, rng.uniform(0, 11, (8, 11, 2)).astype(np.float32),
                             rng.uniform(-1, 1, (8, 10, 2)).astype(np.float32), np.full((8, 2), 10.0, np.float32))
    new_state, metrics = sm.train_steps(state, buffer, jax.random.key(1), config, 3)
    assert all(math.isfinite(float(v)) for v in metrics.values())
    changed = jax.tree.map(lambda a, b: bool((a != b).any()), state.critic_params, new_state.critic_params)
    assert all(jax.tree.leaves(changed))


def test_mean_and_standard_error():
    assert analysis.mean_se([1.0, 2.0, 3.0, 6.0]) == (3.0, pytest.approx(np.std([1, 2, 3, 6], ddof=1) / 2))
    assert analysis.mean_se([4.0]) == (4.0, None)  # one value: no sample std
    assert analysis.mean_se([]) == (None, None)


def test_summary_counts_the_solved_seeds_with_their_interval_and_reads_the_critics_late_accuracy():
    def run(seed, best, accuracies):
        rows = [{"env_steps": 100 * (i + 1), "train/categorical_accuracy": a} for i, a in enumerate(accuracies)]
        summary = {"seed": seed, "best_eval_success": best, "final_eval_success": best / 2,
                   "first_success_episode": None, "cells_visited": 20, "closest_goal_distance_cells": 30}
        return {"summary": summary, "rows": rows}

    # Seed 0 solved (0.9 counts), seed 1 not (0.89); the accuracy is the mean of the last 10 rows only.
    runs = [run(0, 0.9, [0.0] * 5 + [0.5] * 10), run(1, 0.89, [0.0] * 5 + [0.3] * 10), run(2, 0.0, [0.1] * 3)]
    entry = analysis.summarize({"sgcrl": runs})["sgcrl"]
    assert entry["solved"] == 1 and entry["solved_interval"] == analysis.wilson_interval(1, 3)
    assert entry["critic_accuracy"] == pytest.approx(0.3) and entry["critic_accuracy_se"] > 0
    # SAC logs no categorical accuracy: none, not 0.
    sac = [{"summary": runs[0]["summary"], "rows": [{"env_steps": 100, "train/reward": 0.0}]}]
    assert analysis.summarize({"sac": sac})["sac"]["critic_accuracy"] is None


def test_mcnemars_exact_test_counts_only_the_episodes_that_differ():
    # 7 differing pairs all one way: 2 / 2^7 (the binomial test scipy.stats.binomtest(0, 7) gives 0.015625).
    assert analysis.mcnemar_exact([True] * 9 + [False], [True] * 2 + [False] * 8) == pytest.approx(0.015625)
    # 5 pairs differ, 4 one way and 1 the other: 2 (1 + 5) / 2^5 = 0.375, whatever the 100 agreeing pairs.
    a, b = [True] * 4 + [False] + [True] * 50 + [False] * 50, [False] * 4 + [True] + [True] * 50 + [False] * 50
    assert analysis.mcnemar_exact(a, b) == pytest.approx(0.375) == analysis.mcnemar_exact(b, a)
    assert analysis.mcnemar_exact([True, False], [True, False]) == 1.0  # nothing differs
    assert analysis.mcnemar_exact([True, False, True], [False, True, False]) == 1.0  # 2 against 1: p capped at 1
    # The first's counts, 9/10 against 2/10, paired otherwise: one success shared, so 9 pairs differ, 8 to 1.
    assert analysis.mcnemar_exact([True] * 9 + [False], [False] * 8 + [True, True]) == pytest.approx(
        2 * (1 + 9) / 2**9)
    with pytest.raises(ValueError, match="pairs episodes"):
        analysis.mcnemar_exact([True], [True, False])


def test_fishers_exact_test_matches_its_hypergeometric_tables():
    # Two-sided, summing the tables no likelier than the one seen (the reference values of scipy.stats.fisher_exact).
    assert analysis.fisher_exact(3, 10, 1, 10) == pytest.approx(0.5820433)
    assert analysis.fisher_exact(3, 10, 0, 10) == pytest.approx(0.2105263)
    assert analysis.fisher_exact(9, 10, 3, 10) == pytest.approx(0.0197666)
    assert analysis.fisher_exact(0, 10, 0, 10) == 1.0
    assert analysis.fisher_exact(1, 10, 3, 10) == analysis.fisher_exact(3, 10, 1, 10)


def test_the_permutation_test_separates_shifted_arms_and_not_equal_ones():
    a = [float(x) for x in range(10)]
    # The arms apart: only the seen split (and its mirror) of C(20, 10) = 184,756 separates them as far.
    assert analysis.permutation_test(a, [x + 100 for x in a], resamples=20_000) < 0.001
    # The same values: every relabelling is as far apart as they are.
    assert analysis.permutation_test(a, a, resamples=2_000) == 1.0
    # A shift of 3 on a spread of 0-9: near the two-sided exact value (0.048 by scipy.stats.permutation_test).
    assert analysis.permutation_test(a, [x + 3 for x in a]) == pytest.approx(0.048, abs=0.005)


def test_summary_tests_each_variant_against_the_first():
    def run(seed, best, cells):
        return {"summary": {"seed": seed, "best_eval_success": best, "final_eval_success": 0.0,
                            "first_success_episode": None, "cells_visited": cells,
                            "closest_goal_distance_cells": 0}, "rows": [{"env_steps": 100}]}

    results = analysis.summarize({"default": [run(s, 1.0 if s < 9 else 0.0, 50 + s) for s in range(10)],
                                  "ablated": [run(s, 0.0, 20 + s) for s in range(10)],
                                  "same": [run(s, 1.0 if s < 9 else 0.0, 50 + s) for s in range(10)]})
    assert "solved_p" not in results["default"]
    assert results["ablated"]["against"] == "default"
    assert results["ablated"]["solved_p"] == analysis.fisher_exact(0, 10, 9, 10) < 0.001
    assert results["ablated"]["cells_visited_p"] < 0.001
    assert results["same"]["solved_p"] == pytest.approx(1.0) and results["same"]["cells_visited_p"] == 1.0


def test_study_reads_a_seeds_evaluations_and_successful_episodes(tmp_path, monkeypatch):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import study

    # Ten evaluations, 100 env steps apart; the last fifth is the last two (900, 1000).
    success = [0.0, 0.9, 0.0, 1.0, 0.5, 0.0, 0.0, 0.95, 0.3, 0.6]
    rows = [{"env_steps": 100 * (i + 1), "eval/success": s, "train/cells_visited": 20 + i,
             "train/closest_goal_distance_cells": 3, "eval/final_goal_distance_cells": 5,
             "train/policy_std": 0.5, "train/alpha": 0.1, "train/categorical_accuracy": 0.2}
            for i, s in enumerate(success)]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(row) + "\n" for row in rows))
    (tmp_path / "config.json").write_text(json.dumps({"seed": 7}))
    reached = {3, 4, 12}  # training episodes that reached s*, 10 env steps each
    closest = [40 - 2 * e for e in range(10)] + [5] * 10  # cells from s* at each episode's nearest: 40 ... 22, 5 ...
    (tmp_path / "episodes.csv").write_text("episode,env_steps,single_goal_success,success,closest_goal_distance_cells\n"
                                           + "".join(f"{e},{10 * (e + 1)},{int(e in reached)},{int(e in reached)},"
                                                     f"{closest[e]}\n" for e in range(20)))
    facts = study.seed_facts(tmp_path)
    assert facts["seed"] == 7 and facts["solved_at"] == 200 and not facts["stays_solved"]
    assert facts["evaluations_solved"] == 3  # 0.9 counts, 0.5 and 0.6 do not
    assert facts["late_eval_success"] == pytest.approx(0.45)
    assert (facts["first_success_episode"], facts["last_success_episode"], facts["successful_episodes"]) == (3, 12, 3)
    assert facts["late_closest_cells"] == 13.5 and facts["late_closest_cells_sd"] == pytest.approx(13.62, abs=0.01)
    # Read as if stopped at 100 env steps: the first evaluation (0.0) and episodes 0-9 only.
    early = study.seed_facts(tmp_path, at=100)
    assert early["successful_episodes"] == 2 and early["last_success_episode"] == 4 and early["evaluations_solved"] == 0
    assert early["late_closest_cells"] == 31  # the median of episodes 0-9 alone (40 ... 22)
    monkeypatch.setattr(study, "LATE_EPISODES", 8)  # the late window: the last 8 episodes, every one 5 cells away
    late = study.seed_facts(tmp_path)
    assert late["late_closest_cells"] == 5 and late["late_closest_cells_sd"] == 0


def test_comparison_shows_the_state_space_approach_where_no_run_has_a_maze_distance(tmp_path):
    def run(distances, cells=None):
        return {"rows": [{"env_steps": 100 * (i + 1), "eval/success": 0.0, "eval/min_distance": d,
                          "train/closest_goal_distance_cells": cells} for i, d in enumerate(distances)]}

    sawyer = {"a": [run([0.5, 0.3]), run([0.3, 0.1])]}
    panel = analysis.plot_comparison(sawyer, tmp_path / "s.png").axes[2]
    assert "‖s − s*‖" in panel.get_ylabel()
    assert panel.lines[0].get_ydata().tolist() == pytest.approx([0.4, 0.2])
    maze = {"a": [run([0.5, 0.3], cells=7.0)], "b": [run([0.5, 0.3])]}  # a reachable goal beside an unreachable one
    panel = analysis.plot_comparison(maze, tmp_path / "m.png").axes[2]
    assert "cells" in panel.get_ylabel() and panel.lines[0].get_ydata().tolist() == [7.0, 7.0]


def test_a_curve_has_a_gap_where_the_seeds_logged_no_value_not_a_zero():
    # The closest approach to an unreachable s* (the impossible goal) is logged as null: no distance, not 0.
    runs = [{"rows": [{"env_steps": 100, "d": None}, {"env_steps": 200, "d": 3.0}]},
            {"rows": [{"env_steps": 100, "d": None}, {"env_steps": 200, "d": 5.0}]}]
    steps, mean, se = analysis.curves(runs, "d")
    assert steps.tolist() == [100, 200] and np.isnan(mean[0]) and np.isnan(se[0])
    assert mean[1] == 4.0 and se[1] == pytest.approx(1.0)


def test_curves_line_seeds_up_by_env_steps_and_keep_the_steps_all_of_them_reached():
    runs = [{"rows": [{"env_steps": s, "d": s / 10} for s in (10, 20, 30, 40)]},
            {"rows": [{"env_steps": s, "d": s / 10 + 1} for s in (20, 40, 60, 80)]}]
    steps, mean, se = analysis.curves(runs, "d")
    assert steps.tolist() == [20, 40] and mean.tolist() == [2.5, 4.5]
    one = analysis.curves(runs[:1], "d")
    assert one[0].tolist() == [10, 20, 30, 40] and np.isnan(one[2]).all()  # one seed: no band


def test_the_permutation_test_refuses_missing_values_and_empty_arms():
    for a, b in (([1.0, 2.0, float("nan")], [3.0, 4.0, 5.0]), ([], [1.0, 2.0])):
        with pytest.raises(ValueError, match="finite values in both arms"):
            analysis.permutation_test(a, b)


def test_an_ablation_is_read_without_its_stopped_or_running_seeds(tmp_path):
    """What `plot` and the results see of an ablation: seed 1 of 'a' was stopped (Ctrl-C), seed 0 of 'b' has
    no summary yet."""
    (tmp_path / "ablation.json").write_text(json.dumps({"seeds": [0, 1], "variants": {"a": {}, "b": {}}}))
    for variant, seed, finished in (("a", 0, True), ("a", 1, False), ("b", 0, None), ("b", 1, True)):
        run = tmp_path / variant / f"seed{seed}"
        run.mkdir(parents=True)
        (run / "metrics.jsonl").write_text(json.dumps({"env_steps": 100}) + "\n")
        if finished is not None:
            (run / "summary.json").write_text(json.dumps({"seed": seed, "finished": finished}))
    plan, runs = analysis.read_ablation(tmp_path)
    assert {variant: [run["summary"]["seed"] for run in found] for variant, found in runs.items()} == \
        {"a": [0], "b": [1]}


def test_ablate_runs_end_to_end_and_plot_reads_it(tmp_path):
    out = tmp_path / "ablation"
    # The baselines of fig:baselines are variants like any other: SGCRL, SAC and SAC + HER.
    args = ["ablate", "--algo", "sac,sac-her", "--task", "open", "--seeds", "0-1", "--steps", "1600",
            "--batch-size", "16", "--warmup-steps", "400", "--out", str(out)]
    result = cli(*args, "--jobs", "2")  # groups of 3 seeds at most: [0, 1]
    assert result.returncode == 0, result.stderr
    results = json.loads((out / "results.json").read_text())["results"]
    assert list(results) == ["algo=sgcrl", "algo=sac", "algo=sac-her"]
    for entry in results.values():
        assert entry["seeds"] == [0, 1]
    for variant in results:
        summary = json.loads((out / variant / "seed1" / "summary.json").read_text())
        assert summary["env_steps"] == 1600 and summary["seed"] == 1
        # --warmup-steps reached every run: its one round of 16 x 100 steps pays for 0.25 updates per step
        assert summary["updates"] == 400
        config = json.loads((out / variant / "seed1" / "config.json").read_text())
        assert config["batch_size"] == 16 and config["algo"] == variant.removeprefix("algo=")
    assert (out / "comparison.png").read_bytes()[:8] == PNG_MAGIC
    assert "final eval success" in result.stdout and "algo=sac-her" in result.stdout
    assert "solved" in result.stdout and "critic accuracy" in result.stdout
    assert results["algo=sgcrl"]["critic_accuracy"] > 0 and results["algo=sac"]["critic_accuracy"] is None

    # The benchmark scripts of RESULTS.md read an ablation's variant directories, whose names hold '=', as they
    # read a group directory: every seed, in order, and a label may hold '=' too.
    def script(name, *arguments):
        return subprocess.run([sys.executable, str(ROOT / "benchmarks" / name), *arguments], capture_output=True,
                              text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}, cwd=tmp_path)

    study = script("study.py", str(out / "algo=sgcrl"), str(out / "algo=sac"))
    assert study.returncode == 0, study.stderr
    assert [json.loads(line.split(" ", 1)[1])["seed"] for line in study.stderr.splitlines()] == [0, 1, 0, 1]
    # Each setting after the first is tested against it: 0 of 2 solved on both sides.
    header, _, first, second = (line.split(" | ") for line in study.stdout.splitlines())
    column = header.index("p against the first")
    assert (first[column], second[column]) == ("-", "1.00")
    compared = script("results_files.py", "compare", str(tmp_path / "side-by-side"),
                      f"algo=sgcrl (open)={out}/algo=sgcrl", f"SAC={out}/algo=sac")
    assert compared.returncode == 0, compared.stderr
    side_by_side = json.loads((tmp_path / "side-by-side.json").read_text())["results"]
    assert list(side_by_side) == ["algo=sgcrl (open)", "SAC"] and side_by_side["SAC"]["seeds"] == [0, 1]
    assert side_by_side["SAC"] == results["algo=sac"] | {"against": "algo=sgcrl (open)"}

    # Resumed with another --jobs, whose default groups would be [0], [1]: the saved groups are kept.
    again = cli(*args, "--resume", "--jobs", "6")
    assert again.returncode == 0 and "6 run(s) finished already" in again.stdout, again.stderr
    regrouped = cli(*args, "--resume", "--group-size", "1")
    assert regrouped.returncode == 2 and "drop --group-size" in regrouped.stderr
    refused = cli(*args)
    assert refused.returncode == 2 and "already exists" in refused.stderr

    baseline = out / "algo=sac-her" / "seed0"
    refused = cli("plot", str(baseline), str(tmp_path / "nowhere"))  # every directory checked before any is drawn
    assert refused.returncode == 2 and "neither a run directory" in refused.stderr
    assert not (baseline / "plot.png").exists()
    plotted = cli("plot", str(out), str(baseline))
    assert plotted.returncode == 0, plotted.stderr
    assert (out / "plot.png").read_bytes()[:8] == PNG_MAGIC
    assert (baseline / "plot.png").read_bytes()[:8] == PNG_MAGIC
    # A baseline has no contrastive critic: its plot shows the sparse reward its TD targets see instead.
    assert "train/reward" in analysis.read_run(baseline)["rows"][-1]
    titles = {ax.get_title() for ax in analysis.plot_run(baseline).axes}
    assert "sparse reward in replay batches" in titles and "critic accuracy" not in titles


@pytest.mark.parametrize("args,message", [
    (["ablate", "--critic", "mlp"], "critic must be one of inner, monolithic; got 'mlp'"),
    (["ablate", "--grid", "explore,colour"], "unknown --grid axis 'colour'; allowed: critic, explore"),
    (["ablate"], "name at least one variant"),
    (["ablate", "--task", "impossible", "--against", "impossible"],
     "--against must name a task other than --task 'impossible'; allowed: spiral, impossible-control"),
    (["ablate", "--grid", "task"], "unknown --grid axis 'task'"),
    (["plot", "nowhere"], "neither a run directory"),
    (["plot", "nowhere", "--out", "x.txt"], "--out writes a PNG file: give a name ending in .png; got 'x.txt'"),
    (["plot", "nowhere", "--out", "nodir/x.png"], "--out 'nodir/x.png': the folder 'nodir' does not exist"),
])
def test_bad_ablation_and_plot_input_gets_one_line_and_exit_code_2(args, message, tmp_path):
    result = cli(*args, cwd=tmp_path)
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [result.stderr.strip()] and message in result.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.fixture(scope="module")
def spiral_run(tmp_path_factory):
    """A short spiral run (batch 8, seed 3) in a directory of its own name."""
    run_dir = tmp_path_factory.mktemp("runs") / "spiral-tiny-seed3"
    config = sm.make_config("default", task="spiral", seed=3, env_steps=1_200, num_envs=4, hidden=(16, 16),
                            batch_size=8, warmup_steps=400, eval_every=400, eval_episodes=2)
    training.train(config, run_dir)
    return run_dir


def panels(figure) -> dict:
    return {ax.get_title(): ax for ax in figure.axes}


def metric(run_dir: Path, key: str) -> np.ndarray:
    return np.array([row[key] for row in analysis.read_run(run_dir)["rows"]], dtype=np.float64)


def test_run_figure_has_a_panel_per_curve_and_the_maze(spiral_run):
    figure = analysis.plot_run(spiral_run)
    labels = {title: ax.get_ylabel() for title, ax in panels(figure).items()}
    curves = {"eval success on s*": "success rate", "training success on s*": "success rate",
              "exploration": "cells visited (cumulative)", "distance to s*": "maze distance (cells)",
              "critic accuracy": "categorical accuracy (batch)", "evaluation trajectories": "row"}
    assert {title: labels[title] for title in curves} == curves
    # below them, the goal-similarity band: a map per evaluation (this run has three), its colour bar, the curves
    band = set(labels) - set(curves)
    assert band == {"goal similarity at 400 env steps", "goal similarity at 800 env steps",
                    "goal similarity at 1,200 env steps", "", "similarity: visited vs unvisited cells"}


def test_eval_and_training_success_are_drawn_in_panels_of_their_own(spiral_run):
    by_title = panels(analysis.plot_run(spiral_run))
    for title, key in (("eval success on s*", "eval/success"), ("training success on s*", "train/success_rate")):
        (line,) = by_title[title].get_lines()
        np.testing.assert_array_equal(line.get_ydata(), metric(spiral_run, key))


def test_distance_panel_draws_where_eval_episodes_ended_and_the_closest_cell_visited(spiral_run):
    lines = panels(analysis.plot_run(spiral_run))["distance to s*"].get_lines()
    assert [line.get_label() for line in lines] == ["final cell of eval episodes", "closest cell visited in training"]
    np.testing.assert_array_equal(lines[0].get_ydata(), metric(spiral_run, "eval/final_goal_distance_cells"))
    np.testing.assert_array_equal(lines[1].get_ydata(), metric(spiral_run, "train/closest_goal_distance_cells"))


def test_critic_accuracy_is_drawn_against_chance_at_one_over_the_batch_size(spiral_run):
    accuracy, chance = panels(analysis.plot_run(spiral_run))["critic accuracy"].get_lines()
    np.testing.assert_array_equal(accuracy.get_ydata(), metric(spiral_run, "train/categorical_accuracy"))
    assert chance.get_label() == "chance, 1/8" and list(chance.get_ydata()) == [1 / 8, 1 / 8]


def test_title_is_the_runs_name_task_and_seed_never_a_path(spiral_run, monkeypatch):
    assert analysis.plot_run(spiral_run).get_suptitle() == "spiral-tiny-seed3: spiral, seed 3"
    monkeypatch.chdir(spiral_run)
    assert analysis.plot_run(Path(".")).get_suptitle() == "spiral-tiny-seed3: spiral, seed 3"


def test_maze_legend_is_legible_and_beside_the_maze_inside_the_figure(spiral_run):
    figure = analysis.plot_run(spiral_run)
    figure.draw_without_rendering()
    maze = panels(figure)["evaluation trajectories"]
    legend = maze.get_legend()
    assert min(text.get_fontsize() for text in [legend.get_title(), *legend.get_texts()]) >= 8
    box = legend.get_window_extent()
    page = figure.bbox
    assert page.x0 <= box.x0 and box.x1 <= page.x1 and page.y0 <= box.y0 and box.y1 <= page.y1
    assert not any(box.overlaps(ax.get_window_extent()) for ax in figure.axes)


def test_plot_run_returns_the_figure_and_writes_a_png_only_where_asked(spiral_run, tmp_path):
    figure = analysis.plot_run(spiral_run)
    assert type(figure).__name__ == "Figure" and not (spiral_run / "plot.png").exists()
    assert analysis.plot_run(spiral_run, tmp_path / "run.png") is not None
    assert (tmp_path / "run.png").read_bytes()[:8] == PNG_MAGIC


def test_a_maze_video_has_a_frame_per_state_and_the_point_moves(tmp_path):
    from PIL import Image

    import tasks

    states = np.array([[4.5, 4.5], [4.5, 3.5], [4.5, 2.5], [4.5, 1.5]])
    analysis.maze_gif(tasks.get_task("u-maze"), states, tmp_path / "walk.gif")
    with Image.open(tmp_path / "walk.gif") as gif:
        assert gif.n_frames == len(states)
        frames = []
        for i in range(gif.n_frames):
            gif.seek(i)
            frames.append(np.asarray(gif.convert("RGB"), dtype=np.int64))
    assert all(np.abs(a - b).sum() > 0 for a, b in zip(frames, frames[1:]))


def test_study_prices_a_group_by_its_shared_clock_and_ranges_the_runaway_similarity():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import study

    # two seeds of one group: 12 s of one wall clock for 2M seed-env-steps = 6 µs per seed-env-step
    group = [{"wall_s": 10.0, "env_steps": 1_000_000}, {"wall_s": 12.0, "env_steps": 1_000_000}]
    assert study.cost_per_step(group) == "6"
    assert study.cost_per_step([{"wall_s": None, "env_steps": 10}]) == "-"
    assert study.similarity_range([3.0, None, 1.0, 10.0]) == "3 (1-10)"
    assert study.similarity_range([None]) == "-"


def test_goal_sampling_computes_the_samplers_own_chance_of_drawing_s_star_as_the_future_goal():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import goal_sampling

    rng = np.random.default_rng(0)
    episodes, length, gamma = 40, 10, 0.9
    near = rng.random((episodes, length + 1)) < 0.2  # which stored states lie at s*
    buffer = sm.init_buffer(episodes, length, 2, 2)
    observations = np.stack([near, np.zeros_like(near)], -1).astype(np.float32)  # state[0] = 1 at s*
    buffer = sm.add_episodes(buffer, observations, np.zeros((episodes, length, 2), np.float32),
                             np.zeros((episodes, 2), np.float32))
    batch = sm.sample_batch(buffer, jax.random.PRNGKey(1), 400_000, gamma)
    empirical = float(np.mean(np.asarray(batch.future_state)[:, 0]))
    exact = goal_sampling.goal_fraction(observations, near, gamma)
    assert exact == pytest.approx(empirical, abs=0.003)
    assert np.allclose(goal_sampling.future_weights(length, gamma).sum(axis=1), 1.0)
    # the weights start one step ahead: a state seen only at t = 0 is never a future goal
    only_first = np.zeros_like(near)
    only_first[:, 0] = True
    assert goal_sampling.goal_fraction(observations, only_first, gamma) == 0.0


def test_parked_reads_the_pull_slope_and_peak_off_a_similarity_map():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import parked

    # a 1 x 5 corridor inside walls, s* at the right end: distances 4..0 along it
    goal_distance = np.array([[np.inf] * 7, [np.inf, 4, 3, 2, 1, 0, np.inf], [np.inf] * 7])
    value = [[None] * 7, [None, 1.0, 2.0, 3.0, 0.5, 9.0, None], [None] * 7]
    row = {"value": value, "visited": [[1, 1], [1, 2], [1, 3]]}
    facts = parked.map_facts(row, goal_distance)
    assert facts["pull"] == pytest.approx(0.5 - 3.0)  # the unvisited neighbour (1, 4), not (1, 5) beyond it
    assert facts["slope"] == pytest.approx(1.0)  # f rises toward s* over the visited cells
    assert facts["peak"] == 0.0
    value[1][1:4] = [3.0, 2.0, 1.0]
    facts = parked.map_facts(row, goal_distance)
    assert facts["slope"] == pytest.approx(-1.0) and facts["pull"] == pytest.approx(0.5 - 3.0)


def test_sawyer_table_names_a_seed_that_logged_no_evaluation_instead_of_failing(tmp_path, capsys):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import results_files

    group = tmp_path / "group"
    (group / "seed4").mkdir(parents=True)
    (group / "group.json").write_text(json.dumps({"seeds": [4]}))
    (group / "seed4" / "metrics.jsonl").write_text("")
    (group / "seed5").mkdir()  # a seed whose worker never reached it has no metrics file at all
    (group / "group.json").write_text(json.dumps({"seeds": [4, 5]}))
    results_files.sawyer(group, float("inf"))
    assert capsys.readouterr().out.split("\n")[:2] == ["| 4 | no evaluation logged |", "| 5 | no evaluation logged |"]


def unnormalised_critic(task_name: str, **overrides):
    config = sm.make_config("default", task=task_name, repr_norm=False, hidden=(16, 16), **overrides)
    task = tasks.get_task(task_name)
    return sm.init_critic(jax.random.key(0), config, task.obs_dim, task.action_dim), task


def test_a_mazes_psi_norm_map_is_the_goal_encoders_squared_norm_over_its_floor():
    params, task = unnormalised_critic("spiral")
    (view,) = analysis.psi_norm_views(params, task)
    assert view.name == "floor" and view.values.shape == (111, 111) and view.x[-1] == view.y[-1] == 11.0
    i, j = 20, 50
    psi = sm.mlp(params["g_encoder"], jnp.array([[view.y[i], view.x[j]]], jnp.float32))  # a state is (row, col)
    assert view.values[i, j] == pytest.approx(float(jnp.sum(psi**2)), rel=1e-5)
    assert view.values.std() > 0
    x, y, goals = analysis.view_goals(task, "floor")
    np.testing.assert_array_equal(goals[i, j], [y[i], x[j]])  # rows down the first axis, columns across
    wide = dataclasses.replace(task, layout=(".....",) * 3)  # 3 rows, 5 columns: the axes cannot be swapped
    x, y, goals = analysis.view_goals(wide, "floor")
    assert (len(x), len(y), goals.shape) == (51, 31, (31, 51, 2)) and x[-1] == 5.0 and y[-1] == 3.0
    np.testing.assert_allclose(goals[30, 7], [3.0, 0.7], atol=1e-12)
    with pytest.raises(ValueError, match="allowed: floor"):
        analysis.view_goals(task, "top")


def test_psi_norm_maps_refuse_critics_without_a_free_psi():
    _, task = unnormalised_critic("spiral")
    config = sm.make_config("default", task="spiral", hidden=(16, 16))
    normalised = sm.init_critic(jax.random.key(0), config, task.obs_dim, task.action_dim)
    with pytest.raises(ValueError, match="repr_norm"):
        analysis.psi_norm_views(normalised, task)
    monolithic, _ = unnormalised_critic("spiral", critic="monolithic")
    sac = training.init_train_state(jax.random.key(0), sm.make_config("default", algo="sac", hidden=(16, 16)),
                                    task.obs_dim, task.action_dim).critic_params
    for critic in (monolithic, sac):
        with pytest.raises(ValueError, match="no goal representation"):
            analysis.psi_norm_views(critic, task)


def test_plot_psi_norms_maps_a_runs_checkpoint_and_refuses_a_normalised_one_in_one_line(spiral_run, tmp_path):
    run = tmp_path / "open-free-psi"
    config = sm.make_config("default", task="open", env_steps=600, num_envs=4, hidden=(16, 16), batch_size=8,
                            warmup_steps=200, eval_every=300, eval_episodes=2, repr_norm=False)
    training.train(config, run)
    result = cli("plot", str(run), "--psi-norms")
    assert result.returncode == 0, result.stderr
    assert (run / "psi_norms.png").read_bytes().startswith(PNG_MAGIC) and not (run / "plot.png").exists()
    figure = analysis.plot_psi_norms(run)
    (ax,) = [ax for ax in figure.axes if ax.get_title() == "maze floor"]
    _, state = training.load_train_state(run)
    (view,) = analysis.psi_norm_views(state.critic_params, tasks.get_task("open"))
    np.testing.assert_allclose(ax.collections[0].get_array().reshape(view.values.shape), view.values)
    paths = [line for line in ax.get_lines() if len(line.get_xdata()) > 1]
    logged = [np.array(row["states"]) for row in analysis.read_trajectories(run)]
    assert len(paths) == len(logged) == 2  # the two evaluations' logged trajectories, col across, row down
    for path, states in zip(paths, logged):
        np.testing.assert_array_equal(path.get_xdata(), states[:, 1])
        np.testing.assert_array_equal(path.get_ydata(), states[:, 0])
    before = sorted(p.name for p in spiral_run.iterdir())
    refused = cli("plot", str(spiral_run), "--psi-norms")
    assert refused.returncode == 2 and refused.stderr.strip().count("\n") == 0 and "--no-repr-norm" in refused.stderr
    assert sorted(p.name for p in spiral_run.iterdir()) == before
