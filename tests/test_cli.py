"""The command line: help, the task table, one-line errors with exit code 2, no clobbering, a real run."""

import json
import subprocess
import sys

import pytest
from conftest import JAX_CACHE, ROOT

TINY = ["--steps", "1600", "--num-envs", "4", "--hidden", "16,16", "--batch-size", "8", "--warmup-steps", "400",
        "--eval-every", "800", "--eval-episodes", "2"]


def sgcrl_mini(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "cli", *args], capture_output=True, text=True, cwd=cwd,
                          env={"COLUMNS": "200", "PATH": "", "PYTHONPATH": str(ROOT), **JAX_CACHE})


def test_version_prints_the_installed_version():
    from importlib.metadata import version

    result = sgcrl_mini("--version")
    assert result.returncode == 0 and result.stdout.strip() == f"sgcrl-mini {version('sgcrl-mini')}"


def test_help_lists_the_commands():
    result = sgcrl_mini("--help")
    assert result.returncode == 0
    commands = result.stdout.split("Commands:")[1].strip().splitlines()
    assert [line.split()[0] for line in commands] == ["tasks", "train", "ablate", "plot", "eval"]


def test_train_help_documents_every_config_field_with_its_values_from_config():
    import dataclasses
    import re

    import config

    result = sgcrl_mini("train", "--help")
    assert result.returncode == 0
    text = " ".join(result.stdout.split())  # rich wraps lines
    for option in ("--seed", "--seeds", "--out", "--preset", "--force", "--resume", "--jobs"):
        assert option in text
    paper, default = config.make_config("paper"), config.make_config("default")
    for field in dataclasses.fields(config.Config):
        if field.name in ("task", "seed"):
            continue
        flag = "--steps" if field.name == "env_steps" else "--" + field.name.replace("_", "-")
        shown = lambda c: ",".join(map(str, v)) if isinstance(v := getattr(c, field.name), tuple) else str(v)  # noqa: E731
        first_words = " ".join(field.metadata["help"].split()[:3])
        values = (f"[default: {shown(default)}]" if shown(paper) == shown(default)
                  else f"[paper preset: {shown(paper)}; default preset: {shown(default)}]")
        pattern = re.escape(flag) + r"( / --no-\S+)? (\S+ )?" + re.escape(first_words) + r".*?" + re.escape(values)
        assert re.search(pattern, text), (
            f"{flag}: its help, from Config, with {values}")
    assert "--entropy off|adaptive|fixed" in text and "--explore single|multi" in text


def test_help_the_task_table_and_bad_input_answer_without_importing_jax(tmp_path):
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "ablation.json").write_text("{}")
    calls = [["train", "--help"], ["tasks"], ["train", "spiral", "--steps", "5000"],
             ["ablate", "--explore", "multi", "--batch-size", "1"], ["train", "--out", "nowhere", "--resume"],
             ["ablate", "--explore", "multi", "--out", str(taken)]]
    code = ("import sys, cli\n"
            f"for args in {calls!r}:\n"
            "    try:\n        cli.app(args)\n    except SystemExit:\n        pass\n"
            "print('jax imported' if 'jax' in sys.modules else 'no jax')")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            env={"COLUMNS": "200", "PATH": "", "PYTHONPATH": str(ROOT), **JAX_CACHE})
    assert result.stdout.strip().splitlines()[-1] == "no jax", result.stderr


def test_tasks_table_shows_the_spiral_and_its_single_goal():
    result = sgcrl_mini("tasks")
    assert result.returncode == 0
    line = next(line for line in result.stdout.splitlines() if "spiral" in line and "(10.0, 10.0)" in line)
    assert "100" in line and "(5.0, 5.0)" in line


@pytest.mark.parametrize("args,message", [
    (["train", "spiralx"], "unknown task 'spiralx'; allowed: spiral, impossible, impossible-control, small-spiral, u-maze, open"),
    (["train", "spiral", "--explore", "both"], "explore must be one of single, multi; got 'both'"),
    (["train", "spiral", "--preset", "fast"], "unknown preset 'fast'; allowed: paper, default"),
    (["train", "spiral", "--critic", "mlp"], "critic must be one of inner, monolithic"),
    (["train", "spiral", "--steps", "0"], "--steps"),
    (["train", "spiral", "--steps", "ten"], "--steps"),
    (["train", "spiral", "--batch-size", "1"], "--batch-size must be >= 2"),
    (["train", "spiral", "--hidden", "256,x"], "--hidden must be comma-separated positive integers"),
    (["train", "spiral", "--updates-per-env-step", "0"], "--updates-per-env-step must be > 0"),
    (["train", "spiral", "--batch-size", "20000"], "lower --batch-size or raise --warmup-steps"),
    (["train", "spiral", "--no-such-flag"], "No such option"),
    (["train", "spiral", "--steps", "5000"], "--steps (5,000) is below --warmup-steps (14,000)"),
    (["train", "--steps", "20000"], "name the TASK to train on: spiral, impossible"),
    (["ablate", "--explore", "multi", "--steps", "5000"], "--steps (5,000) is below --warmup-steps (14,000)"),
    (["ablate", "--explore", "single"], "--explore single is the default preset's own setting: nothing to compare; "
                                        "name another: multi"),
    (["ablate", "--actor-goals", "single", "--entropy", "adaptive"], "--actor-goals single is the default preset"),
    (["ablate", "--explore", "multi", "--out", "typo", "--resume"], "--resume: no ablation to resume in typo"),
    # the default's own --actor-goals beside a real variant is accepted: the refusal is the later one of --resume
    (["ablate", "--explore", "multi", "--actor-goals", "single", "--out", "typo", "--resume"], "no ablation to resume"),
    (["eval", "runs/none", "--perturb", "both"], "--perturb must be one of static, dynamic, all; got 'both'"),
    (["eval", "runs/none", "--video", "clip.mp4"], "--video writes a GIF file: give a name ending in .gif"),
    (["eval", "runs/none", "--video", "nodir/x.gif"], "--video 'nodir/x.gif': the folder 'nodir' does not exist"),
    (["train", "--resume"], "--resume needs --out DIR"),
    (["train", "--out", "run", "--resume", "--preset", "paper"], "--preset cannot be combined with --resume"),
    (["train", "--out", "run", "--resume"], "no checkpoint to resume in run"),
])
def test_bad_input_gets_one_line_and_exit_code_2(args, message, tmp_path):
    result = sgcrl_mini(*args, cwd=tmp_path)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0]
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_eval_perturb_all_tests_each_perturbed_evaluation_against_the_unperturbed_one_pair_by_pair(
        tmp_path, monkeypatch):
    # Episodes a real policy could give (the smoke test's tiny one scores 0 everywhere, where every p is 1).
    from typer.testing import CliRunner

    import analysis
    import cli

    episode_success = {None: [True] * 9 + [False], "static": [False, False] + [True] * 7 + [False],
                       "dynamic": [True, True] + [False] * 8}

    calls = []

    def evaluate_run(run, episodes, seed, perturb, video):
        calls.append((seed, perturb, video))
        successes = sum(episode_success[perturb])
        return {"task": "sawyer-peg", "successes": successes, "success_rate": successes / episodes,
                "ci95": analysis.wilson_interval(successes, episodes), "episode_success": episode_success[perturb]}

    monkeypatch.setattr(analysis, "evaluate_run", evaluate_run)
    (tmp_path / "config.json").write_text("{}")
    video = tmp_path / f"rollout-{'of-a-long-name-' * 12}.gif"  # wider than any console
    result = CliRunner().invoke(cli.app, ["eval", str(tmp_path), "--episodes", "10", "--perturb", "all",
                                          "--seed", "7", "--video", str(video)])
    assert result.exit_code == 0, result.output
    # pairing needs the same episodes: one seed for the three evaluations; the video is the unperturbed one's
    assert calls == [(7, None, video), (7, "static", None), (7, "dynamic", None)]
    *lines, wrote = result.output.strip().splitlines()
    assert wrote == f"wrote {video}"  # whole, however long the path
    assert [line.split(": success ")[1].split(" ")[0] for line in lines] == ["9/10", "7/10", "2/10"]
    assert "p = " not in lines[0]
    for line, kind in zip(lines[1:], ["static", "dynamic"]):
        p = analysis.mcnemar_exact(episode_success[kind], episode_success[None])
        assert line.endswith(f", perturbation {kind}, p = {p:.2g} against unperturbed (McNemar, paired episodes)")
    assert ", p = 0.5 against" in lines[1]  # 2 pairs differ, both one way: 2 / 2^2
    assert ", p = 0.016 against" in lines[2]  # 7 pairs differ, all one way: 2 / 2^7 (Fisher's 0.0055 unpaired)


def test_a_groups_closing_line_counts_the_finished_seeds_whose_best_evaluation_reached_0_9(capsys):
    import cli

    def summary(seed, best, final, finished=True):
        return {"seed": seed, "best_eval_success": best, "final_eval_success": final, "finished": finished}

    # solved once and lost (best, not final, counts); just short; exactly 0.9; solved but not finished; not started
    summaries = [summary(0, 0.95, 0.2), summary(1, 0.89, 0.89), summary(2, 0.9, 0.9), summary(3, 1.0, 1.0, False),
                 None]
    cli.print_group_summary(summaries, ROOT / "group")
    assert capsys.readouterr().out.strip().splitlines()[-1] == (
        "solved (an evaluation with success >= 0.9) in 2 of 3 finished seeds, 5 in all")


def test_resuming_a_group_with_other_seeds_is_refused_and_loses_nothing(tmp_path):
    group = tmp_path / "group"
    group.mkdir()
    (group / "group.json").write_text('{"seeds": [0, 1], "groups": [[0, 1]]}')
    for args in (["--seeds", "0-2"], ["--group-size", "1"]):
        result = sgcrl_mini("train", "--out", str(group), "--resume", *args)
        assert result.returncode == 2 and "drop --seeds and --group-size" in result.stderr, result.stderr
    assert [p.name for p in group.iterdir()] == ["group.json"]


def test_plot_and_eval_of_a_group_directory_point_to_its_seeds(tmp_path):
    group = tmp_path / "group"
    group.mkdir()
    (group / "group.json").write_text('{"seeds": [0, 1], "groups": [[0, 1]]}')
    for command in ("plot", "eval"):
        result = sgcrl_mini(command, str(group))
        assert result.returncode == 2 and result.stderr.count("\n") == 1
        assert "is a group of seeds (group.json)" in result.stderr and f"{group}/seedN" in result.stderr
    assert [p.name for p in group.iterdir()] == ["group.json"]


def test_a_bare_command_prints_the_help_and_exits_0():
    result = sgcrl_mini()
    assert result.returncode == 0 and result.stderr == "" and "Commands" in result.stdout


def test_an_existing_run_directory_is_not_overwritten(tmp_path):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "summary.json").write_text("precious")
    result = sgcrl_mini("train", "open", "--out", str(run_dir), *TINY)
    assert result.returncode == 2
    assert "already exists" in result.stderr and "--force" in result.stderr
    assert [p.name for p in run_dir.iterdir()] == ["summary.json"]
    assert (run_dir / "summary.json").read_text() == "precious"


def test_ablate_neither_resumes_nor_forces_over_a_directory_that_holds_no_ablation(tmp_path):
    out = tmp_path / "not-an-ablation"
    out.mkdir()
    (out / "notes.txt").write_text("precious")
    for flag, message in (("--resume", "no ablation to resume"), ("--force", "--force overwrites only an ablation")):
        result = sgcrl_mini("ablate", "--explore", "multi", "--out", str(out), flag, cwd=tmp_path)
        assert result.returncode == 2
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and message in lines[0]
        assert [p.name for p in out.iterdir()] == ["notes.txt"] and (out / "notes.txt").read_text() == "precious"


def test_ablate_force_replaces_the_ablation_and_keeps_what_else_its_directory_holds(tmp_path):
    out = tmp_path / "ablation"
    args = ["ablate", "--task", "open", "--seeds", "0", "--steps", "400", "--warmup-steps", "200", "--batch-size",
            "8", "--hidden", "8,8", "--eval-every", "400", "--jobs", "1", "--out", str(out)]
    assert sgcrl_mini(*args, "--explore", "multi", cwd=tmp_path).returncode == 0
    (out / "notes.txt").write_text("precious")
    (out / "plot.png").write_text("an old plot of the ablation")
    # forced with another variant: the saved ablation's variants go (not only the new ones), the user's file stays
    result = sgcrl_mini(*args, "--entropy", "off", "--force", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert (out / "notes.txt").read_text() == "precious"
    assert {p.name for p in out.iterdir()} == {"ablation.json", "results.json", "comparison.png", "notes.txt",
                                              "entropy=adaptive", "entropy=off"}
    assert json.loads((out / "entropy=off" / "seed0" / "summary.json").read_text())["finished"]


def test_train_writes_a_complete_run_directory_and_force_replaces_it(tmp_path):
    run_dir = tmp_path / "run"
    result = sgcrl_mini("train", "open", "--out", str(run_dir), *TINY)
    assert result.returncode == 0, result.stderr
    names = {p.name for p in run_dir.iterdir()}
    assert names == {"config.json", "metrics.jsonl", "episodes.csv", "trajectories.jsonl", "similarity.jsonl",
                     "checkpoint.npz", "checkpoint.json", "summary.json", ".lock"}
    summary = json.loads((run_dir / "summary.json").read_text())
    for key in ("task", "seed", "env_steps", "episodes", "updates", "wall_s", "first_success_episode",
                "final_eval_success", "best_eval_success", "cells_visited"):
        assert key in summary
    assert summary["env_steps"] == 1600 and summary["episodes"] == 32
    # 0.25 updates per env step from the last warm-up round on: (1600 - 200) x 0.25
    assert summary["updates"] == 350
    assert set(summary["time_fractions"]) == {"collect", "update", "evaluate", "log"}
    assert 0.9 <= sum(summary["time_fractions"].values()) <= 1.001  # the timed parts are (almost) all of it
    if sys.platform == "linux":  # a process holding JAX and XLA: hundreds of MiB, not bytes or GiB
        assert 100 < summary["peak_rss_mb"] < 20_000
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [row["env_steps"] for row in rows] == [800, 1600]
    trajectories = [json.loads(line) for line in (run_dir / "trajectories.jsonl").read_text().splitlines()]
    assert [t["env_steps"] for t in trajectories] == [800, 1600] and len(trajectories[0]["states"]) == 51
    assert trajectories[0]["states"][0] == [0.5, 0.5]  # evaluation starts at the fixed start
    episodes = (run_dir / "episodes.csv").read_text().splitlines()
    assert episodes[0].startswith("episode,env_steps,success") and len(episodes) == 33
    config = json.loads((run_dir / "config.json").read_text())
    assert config["hidden"] == [16, 16] and config["task"] == "open"

    again = sgcrl_mini("train", "open", "--out", str(run_dir), "--force", *TINY, "--seed", "3")
    assert again.returncode == 0, again.stderr
    assert json.loads((run_dir / "summary.json").read_text())["seed"] == 3
    assert len((run_dir / "episodes.csv").read_text().splitlines()) == 33


def test_default_run_directory_never_clobbers(tmp_path):
    for _ in range(2):
        assert sgcrl_mini("train", "open", *TINY, cwd=tmp_path).returncode == 0
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["open-default-seed0", "open-default-seed0-2"]


def test_resume_takes_the_task_from_the_run_directory(tmp_path):
    run_dir = tmp_path / "run"
    assert sgcrl_mini("train", "open", *TINY, "--out", str(run_dir)).returncode == 0
    result = sgcrl_mini("train", "--out", str(run_dir), "--resume", "--steps", "3200")
    assert result.returncode == 0, result.stderr
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["task"] == "open" and summary["env_steps"] == 3200 and summary["finished"]


def test_the_set_up_installs_jupyterlab_and_every_notebook_is_one_it_opens():
    from pathlib import Path

    import nbformat

    lab = Path(sys.executable).with_name("jupyter-lab")
    result = subprocess.run([str(lab), "--version"], capture_output=True, text=True)
    assert result.returncode == 0 and int(result.stdout.split(".")[0]) >= 4
    notebooks = sorted((Path(__file__).parents[1] / "notebooks").glob("*.ipynb"))
    assert len(notebooks) == 7
    for path in notebooks:
        nbformat.validate(nbformat.read(path, as_version=4))


def test_the_live_view_maps_the_cells_visited_and_the_last_evaluation_path():
    import numpy as np

    import display
    import tasks

    task = tasks.get_task("u-maze")
    walls, width = task.walls, task.walls.shape[1]
    free = [tuple(cell) for cell in np.argwhere(walls == 0)]
    start, goal = tuple(tasks.cell_of(np.array(task.start), walls.shape)), tuple(
        tasks.cell_of(np.array(task.goal), walls.shape))
    others = [cell for cell in free if cell not in (start, goal)]
    path_cell, visited_cell, unvisited_cell = others[0], others[1], others[2]
    visited = np.zeros(walls.size, bool)
    for cell in (start, path_cell, visited_cell):
        visited[cell[0] * width + cell[1]] = True
    text = display.maze_map(task, visited, np.array([task.start, np.add(path_cell, 0.5)]))
    lines = text.plain.split("\n")

    def drawn(cell):
        offset = sum(len(line) + 1 for line in lines[:cell[0]]) + 2 * cell[1]
        styles = " ".join(str(span.style) for span in text.spans if span.start <= offset < span.end)
        return lines[cell[0]][2 * cell[1]:2 * cell[1] + 2], styles

    assert drawn(start)[0] == "S " and drawn(goal)[0] == "s*" and drawn(path_cell)[0] == "::"
    assert "on blue" in drawn(visited_cell)[1] and drawn(visited_cell)[0] == "  "
    assert "on blue" not in drawn(unvisited_cell)[1] and drawn(unvisited_cell)[0] == "  "
    wall = tuple(np.argwhere(walls == 1)[0])
    assert "grey" in drawn(wall)[1]


def test_a_resumed_run_s_bar_starts_at_its_steps_and_its_elapsed_time_goes_on():
    import display
    import tasks

    display = display.Display(40_000, [0], tasks.get_task("open"), done=20_000)
    assert display.bar.tasks[0].completed == 20_000
    display.update([{"seed": 0, "env_steps": 21_000, "episodes": 420, "eval_success": 1.0, "cells_visited": 16,
                     "closest": 0.0, "first_success_episode": 3, "accuracy": 0.5, "wall_s": 3_725.0}])
    assert display.bar.tasks[0].completed == 21_000 and display.bar.tasks[0].fields["elapsed"] == "1:02:05"


def test_without_a_terminal_a_plain_line_is_printed_only_when_it_changed(capsys):
    """Workers' logs change only at their evaluations: the view, read every second, must not repeat itself."""
    import display
    import tasks

    view = display.Display(40_000, [0], tasks.get_task("open"))
    view.plain_every_s = 0.0
    row = {"seed": 0, "env_steps": 800, "episodes": 16, "eval_success": 0.0, "cells_visited": 9, "closest": 2.0,
           "first_success_episode": None, "accuracy": 0.5, "wall_s": 5.0}
    for update in ([row], [row], [row], [{**row, "env_steps": 1_600, "wall_s": 9.0}], []):
        view.update(update)
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 2 and "seed 0: 800 env steps" in lines[0] and "seed 0: 1,600 env steps" in lines[1]


def test_the_time_remaining_comes_from_the_pace_of_rows_a_minute_apart():
    import display
    import tasks

    display = display.Display(1_000_000, [0], tasks.get_task("sawyer-bin"))
    now = [0.0]
    display.bar.get_time = lambda: now[0]
    for now[0], steps in ((0.0, 24_000), (40.0, 48_000), (80.0, 72_000)):  # 600 env steps/s
        display.update([{"seed": 0, "env_steps": steps, "episodes": steps // 150, "eval_success": 0.0,
                         "cells_visited": 100, "closest": None, "first_success_episode": None, "accuracy": 0.9,
                         "wall_s": now[0]}])
    assert "remaining 0:25:47" in display.plain_line()  # (1M - 72k) / 600 s


def test_a_sawyer_seed_s_closest_approach_is_its_last_evaluation_s_distance_a_maze_s_is_in_cells(tmp_path):
    import display

    row = {"env_steps": 24_000, "episodes": 160, "eval/success": 0.0, "eval/min_distance": 0.3123,
           "train/cells_visited": 180, "train/closest_goal_distance_cells": None, "wall_s": 40.0}
    (tmp_path / "metrics.jsonl").write_text(json.dumps(row) + "\n")
    assert display.progress_of_dir(tmp_path, 0)["closest"] == 0.3123
    (tmp_path / "metrics.jsonl").write_text(json.dumps({**row, "train/closest_goal_distance_cells": 7.0}) + "\n")
    assert display.progress_of_dir(tmp_path, 0)["closest"] == 7.0


def test_tensorboard_events_hold_the_rows_of_metrics_jsonl_and_force_removes_them(tmp_path):
    pytest.importorskip("tensorboard", reason="the tensorboard extra is not installed")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run_dir = tmp_path / "run"
    assert sgcrl_mini("train", "open", "--out", str(run_dir), "--tensorboard", *TINY).returncode == 0
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    events = EventAccumulator(str(run_dir / "tensorboard"))
    events.Reload()
    numeric = {k for row in rows for k, v in row.items()
               if k != "env_steps" and isinstance(v, (int, float)) and not isinstance(v, bool)}
    assert set(events.Tags()["scalars"]) == numeric and "eval/success" in numeric
    for name in ("eval/success", "train/critic_loss", "train/cells_visited"):
        logged = [(e.step, e.value) for e in events.Scalars(name)]
        assert logged == [(row["env_steps"], pytest.approx(row[name])) for row in rows]
    assert sgcrl_mini("train", "open", "--out", str(run_dir), "--force", *TINY).returncode == 0
    assert not (run_dir / "tensorboard").exists()  # only when asked: --force leaves nothing of the old run


def test_the_ablation_table_cuts_no_cell_on_a_narrow_terminal(monkeypatch):
    import io

    from rich.console import Console

    import cli

    row = dict(solved_interval=(0.0, 0.3), solved=1, seeds=[0, 1], final_eval_success=0.5, final_eval_success_se=0.1,
               first_success_episode=3, first_success_episode_se=1, never_succeeded=0, cells_visited=5,
               cells_visited_se=1, closest_goal_distance_cells=1, closest_goal_distance_cells_se=0.1,
               critic_accuracy=0.3, critic_accuracy_se=0.01)
    results = {"explore=single,actor_goals=single": row,
               "explore=multi,actor_goals=mixed": dict(row, solved_p=1.0, cells_visited_p=0.5)}
    for width in (80, 120):
        monkeypatch.setattr(cli, "console", Console(width=width, file=io.StringIO()))
        cli.print_results(results, "title")
        text = cli.console.file.getvalue()
        assert "…" not in text  # folded onto more lines, never cut
        first_column = "".join(line.split("│")[1].strip() for line in text.splitlines() if line.startswith("│"))
        assert first_column == "".join(results)  # each name whole, read down its column
