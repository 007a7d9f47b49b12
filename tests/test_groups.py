"""Many seeds at once: groups in one batched program, groups over worker processes and Ray, resume of a
killed group, seed lists, sharding over devices."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import launch
import sgcrl_mini as sm
import training
from conftest import rows_without_time, train_cli

TINY = ["--steps", "6000", "--num-envs", "4", "--hidden", "16,16", "--batch-size", "8", "--warmup-steps", "400",
        "--eval-every", "800", "--eval-episodes", "2", "--checkpoint-every", "800"]
ROOT = Path(__file__).parents[1]
cli, rows = train_cli, rows_without_time


def assert_same_seeds(a, b, seeds):
    for seed in seeds:
        assert rows(a / f"seed{seed}") == rows(b / f"seed{seed}"), seed
        for log in ("episodes.csv", "trajectories.jsonl"):
            assert (a / f"seed{seed}" / log).read_text() == (b / f"seed{seed}" / log).read_text(), (seed, log)


# ------------------------------------------------------------------------------------------------ seed lists


def test_seed_lists_are_ranges_and_lists_in_the_order_given():
    assert launch.parse_seeds("0-9") == list(range(10))
    assert launch.parse_seeds("3,5,8") == [3, 5, 8]
    assert launch.parse_seeds("0-2,10") == [0, 1, 2, 10]
    assert launch.plan_groups(list(range(7)), 3) == [[0, 1, 2], [3, 4, 5], [6]]
    assert launch.seeds_label([0, 1, 2]) == "0-2" and launch.seeds_label([3, 5]) == "3,5"


@pytest.mark.parametrize("args,message", [
    (["--seeds", "5-3"], "the range '5-3' runs backwards"),
    (["--seeds", "a"], "'a' is not a seed or a range"),
    (["--seeds", "1,1"], "names a seed twice"),
    (["--seeds", "-1"], "'-1' is not a seed or a range"),
    (["--seeds", "0-2", "--seed", "1"], "--seed and --seeds exclude each other"),
    (["--seeds", "0-2", "--backend", "slurm"], "--backend must be one of local, ray"),
])
def test_bad_seed_lists_get_one_line_and_exit_2(tmp_path, args, message):
    result = cli(*args, "--out", str(tmp_path / "run"))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], result.stderr
    assert not (tmp_path / "run").exists()


def test_a_group_of_configs_that_differ_in_more_than_the_seed_is_refused(tmp_path):
    config = sm.make_config("default", task="open")
    with pytest.raises(ValueError, match="batch_size differ"):
        training.train_group([config, dataclasses.replace(config, seed=1, batch_size=16)],
                             [tmp_path / "a", tmp_path / "b"])
    with pytest.raises(ValueError, match="seeds must differ"):
        training.train_group([config, config], [tmp_path / "a", tmp_path / "b"])


# ------------------------------------------------------------------------------------------------- learning


def test_a_group_of_three_learns_to_cross_the_open_room_in_every_seed(tmp_path):
    """One batched program, three seeds: each starts from a policy that misses the goal and ends reaching it."""
    # 64k env steps, as tests/test_learning.py: the default's bounded critic holds the goal by then.
    config = sm.make_config("default", task="open", env_steps=64_000, num_envs=16, hidden=(64, 64), repr_dim=16,
                            batch_size=64, warmup_steps=2_000, updates_per_env_step=0.25, eval_every=800)
    seeds = (1, 2, 3)  # seed 0's untrained greedy policy happens to cross the empty room already
    configs = [dataclasses.replace(config, seed=seed) for seed in seeds]
    summaries = training.train_group(configs, [tmp_path / f"seed{s}" for s in seeds])
    for seed, summary in zip(seeds, summaries):
        first = rows(tmp_path / f"seed{seed}")[0]
        assert first["updates"] == 0 and first["eval/success"] == 0.0
        assert summary["seed"] == seed and summary["updates"] == 15_600
        assert summary["final_eval_success"] >= 0.9, seed


def test_a_seed_in_a_group_draws_the_random_numbers_it_draws_alone(tmp_path):
    """Same warm-up episodes (NumPy generators), same first updates up to float rounding (JAX keys)."""
    config = sm.make_config("default", task="open", env_steps=1_200, num_envs=4, hidden=(16, 16), batch_size=8,
                            warmup_steps=400, eval_every=400, eval_episodes=2)
    training.train_group([dataclasses.replace(config, seed=s) for s in (4, 1)], [tmp_path / "g4", tmp_path / "g1"])
    training.train(dataclasses.replace(config, seed=1), tmp_path / "alone")
    warmup = (tmp_path / "alone" / "episodes.csv").read_text().splitlines()[:9]  # header + 8 warm-up episodes
    assert (tmp_path / "g1" / "episodes.csv").read_text().splitlines()[:9] == warmup
    assert (tmp_path / "g4" / "episodes.csv").read_text().splitlines()[:9] != warmup
    grouped, alone = rows(tmp_path / "g1"), rows(tmp_path / "alone")
    assert grouped[1]["updates"] == alone[1]["updates"] == 150
    for key in ("train/critic_loss", "train/actor_loss", "train/categorical_accuracy"):
        assert grouped[1][key] == pytest.approx(alone[1][key], rel=1e-3, abs=1e-4), key


# --------------------------------------------------------------------------- the same numbers, however it runs


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """Seeds 0-3 in groups of two, one group after the other in this process."""
    out = tmp_path_factory.mktemp("groups") / "ref"
    result = cli("--seeds", "0-3", "--group-size", "2", "--jobs", "1", "--out", str(out), *TINY)
    assert result.returncode == 0, result.stderr
    assert "2 group(s) of at most 2 seeds in this process" in result.stdout
    return out


def test_a_group_directory_holds_an_ordinary_run_directory_per_seed(reference):
    plan = json.loads((reference / "group.json").read_text())
    assert plan["seeds"] == [0, 1, 2, 3] and plan["groups"] == [[0, 1], [2, 3]]
    for seed in range(4):
        summary = json.loads((reference / f"seed{seed}" / "summary.json").read_text())
        assert summary["seed"] == seed and summary["finished"] and summary["env_steps"] == 6000
        assert json.loads((reference / f"seed{seed}" / "config.json").read_text())["seed"] == seed
    assert rows(reference / "seed0") != rows(reference / "seed1")


def test_a_finished_group_resumed_at_its_budget_trains_nothing_and_rewrites_no_byte(tmp_path, reference):
    import shutil

    import rundir

    group = tmp_path / "finished"
    shutil.copytree(reference, group)

    def files():  # every file of the group but the locks, which name the process that held a run last
        return {p.relative_to(group): p.read_bytes() for p in sorted(group.rglob("*"))
                if p.is_file() and p.name != rundir.LOCK}

    before = files()
    result = cli("--out", str(group), "--resume")
    assert result.returncode == 0, result.stderr
    assert "has finished its budget of 6,000 env steps: nothing to train" in result.stdout
    assert files() == before


def test_worker_processes_give_the_numbers_of_one_process(tmp_path, reference):
    result = cli("--seeds", "0-3", "--group-size", "2", "--jobs", "2", "--out", str(tmp_path / "two"), *TINY)
    assert result.returncode == 0, result.stderr
    assert "2 group(s) of at most 2 seeds on 2 local worker(s)" in result.stdout
    assert_same_seeds(tmp_path / "two", reference, range(4))
    summaries = [json.loads((reference / f"seed{seed}" / "summary.json").read_text()) for seed in range(4)]
    solved = sum(s["best_eval_success"] >= 0.9 for s in summaries)  # ablate's and RESULTS.md's rule
    assert f"solved (an evaluation with success >= 0.9) in {solved} of 4 finished seeds" in result.stdout


def test_a_killed_group_resumes_to_the_rows_of_the_uninterrupted_one(tmp_path, reference):
    """SIGKILL to the whole process tree while it is mid-run, then --resume."""
    out = tmp_path / "killed"
    process = cli("--seeds", "0-3", "--group-size", "2", "--jobs", "2", "--out", str(out), *TINY, wait=False)
    checkpoints = [out / f"seed{s}" / "checkpoint.json" for s in range(4)]

    def standing():  # each seed's checkpointed env steps, None before its first checkpoint
        return [json.loads(p.read_text())["counters"]["env_steps"] if p.exists() else None for p in checkpoints]

    deadline = time.time() + 600
    # Kill at any moment once every seed has a checkpoint, amid a group's checkpoint writes too: a group's
    # checkpoints are replaced all or none, so no kill splits it (a split group rounds differently, README).
    # One group may finish before the other: a seed at the end of its budget is finished, not interrupted.
    while None in (now := standing()) or min(now) >= 6000:
        assert process.poll() is None, process.communicate()
        assert time.time() < deadline
        time.sleep(0.02)
    os.killpg(process.pid, signal.SIGKILL)
    process.communicate(timeout=60)
    stood = [json.loads(path.read_text())["counters"]["env_steps"] for path in checkpoints]
    assert min(stood) < 6000  # killed before the end of the budget
    assert not any((out / f"seed{s}" / "summary.json").exists() for s in range(4) if stood[s] < 6000)
    result = cli("--out", str(out), "--resume")
    assert result.returncode == 0, result.stderr
    assert_same_seeds(out, reference, range(4))


def test_a_finished_group_resumed_with_a_larger_budget_trains_every_seed_on_to_it(tmp_path, reference):
    out = tmp_path / "extended"
    subprocess.run(["cp", "-r", str(reference), str(out)], check=True)
    result = cli("--out", str(out), "--resume", "--steps", "7600", "--jobs", "1")
    assert result.returncode == 0, result.stderr
    for seed in range(4):
        summary = json.loads((out / f"seed{seed}" / "summary.json").read_text())
        assert summary["finished"] and summary["env_steps"] == 7600, seed
        assert json.loads((out / f"seed{seed}" / "config.json").read_text())["env_steps"] == 7600, seed
        before, after = rows(reference / f"seed{seed}"), rows(out / f"seed{seed}")
        assert len(after) > len(before) and after[:len(before)] == before, seed


def test_a_group_resume_refused_by_one_seed_writes_nothing_in_the_others(tmp_path, reference):
    """Seed 1's checkpoint is damaged; seed 0, read first, holds a row past its checkpoint (as after a kill) that
    a resume would cut, and a raised budget would be written into its config.json: neither may happen."""
    out = tmp_path / "damaged"
    subprocess.run(["cp", "-r", str(reference), str(out)], check=True)
    metrics = out / "seed0" / "metrics.jsonl"
    last = json.loads(metrics.read_text().splitlines()[-1])
    metrics.write_text(metrics.read_text() + json.dumps({**last, "env_steps": last["env_steps"] + 800}) + "\n")
    data = (out / "seed1" / "checkpoint.npz").read_bytes()
    (out / "seed1" / "checkpoint.npz").write_bytes(data[: len(data) // 2])
    before = {path: path.read_bytes() for path in sorted(out.rglob("*")) if path.is_file() and path.name != ".lock"}
    result = cli("--out", str(out), "--resume", "--steps", "7600", "--jobs", "1")
    assert result.returncode == 2 and "damaged or not a checkpoint" in result.stderr, result.stderr
    after = {path: path.read_bytes() for path in sorted(out.rglob("*")) if path.is_file() and path.name != ".lock"}
    assert after.keys() == before.keys() and all(after[path] == before[path] for path in before), \
        [path.relative_to(out) for path in before if after.get(path) != before[path]]


@pytest.mark.parametrize("whole_group", [True, False], ids=["ctrl-c", "kill-int-parent"])
def test_ctrl_c_stops_every_worker_with_a_checkpoint_and_resume_finishes(tmp_path, reference, whole_group):
    out = tmp_path / "interrupted"
    process = cli("--seeds", "0-3", "--group-size", "2", "--jobs", "2", "--out", str(out), *TINY, wait=False)
    deadline = time.time() + 600
    while not all((out / f"seed{s}" / "checkpoint.json").exists() for s in range(4)):
        assert process.poll() is None, process.communicate()
        assert time.time() < deadline
        time.sleep(0.02)
    if whole_group:
        os.killpg(process.pid, signal.SIGINT)  # what a terminal's Ctrl-C sends: to the parent and its workers
    else:
        os.kill(process.pid, signal.SIGINT)  # `kill -INT` or a job scheduler: the parent alone
    stdout, stderr = process.communicate(timeout=300)
    assert process.returncode == 130, stderr
    assert "--resume" in stdout
    summaries = [json.loads((out / f"seed{s}" / "summary.json").read_text()) for s in range(4)]
    assert not all(s["finished"] for s in summaries)
    result = cli("--out", str(out), "--resume")
    assert result.returncode == 0, result.stderr
    assert_same_seeds(out, reference, range(4))


def test_ctrl_c_with_groups_still_queued_drops_them_and_says_how_to_resume(tmp_path):
    # Four groups on one worker, with a budget none reaches: at the Ctrl-C seed 0 trains and the others wait.
    # Those still waiting are dropped (those the pool has already handed on start and stop at their first round),
    # and the dropped ones are not reported as an error.
    out = tmp_path / "queued"
    process = cli("--seeds", "0-3", "--group-size", "1", "--jobs", "1", "--out", str(out),
                  *TINY[:1], "600000", *TINY[2:], wait=False)
    deadline = time.time() + 600
    while not (out / "seed0" / "checkpoint.json").exists():
        assert process.poll() is None, process.communicate()
        assert time.time() < deadline
        time.sleep(0.02)
    os.killpg(process.pid, signal.SIGINT)
    stdout, stderr = process.communicate(timeout=300)
    assert process.returncode == 130, stderr
    assert "--resume" in stdout and "Traceback" not in stderr
    assert json.loads((out / "seed0" / "summary.json").read_text())["finished"] is False


def test_a_second_sigint_to_the_parent_aborts_at_once_and_leaves_no_worker(tmp_path):
    out = tmp_path / "aborted"
    process = cli("--seeds", "0-3", "--group-size", "2", "--jobs", "2", "--out", str(out),
                  *TINY[:1], "600000", *TINY[2:], wait=False)  # a budget it will not reach
    deadline = time.time() + 600
    while not all((out / f"seed{s}" / "checkpoint.json").exists() for s in range(4)):
        assert process.poll() is None, process.communicate()
        assert time.time() < deadline
        time.sleep(0.05)
    children = Path(f"/proc/{process.pid}/task/{process.pid}/children").read_text().split()
    assert len(children) >= 2  # the two workers (the resource tracker too)
    os.kill(process.pid, signal.SIGINT)
    time.sleep(0.5)
    os.kill(process.pid, signal.SIGINT)
    process.communicate(timeout=60)  # it did not wait for the workers' budget of 600,000 env steps
    assert process.returncode != 0
    time.sleep(2)
    alive = [pid for pid in children if Path(f"/proc/{pid}").exists()
             and Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"]
    assert alive == []


def test_ray_tasks_give_the_numbers_of_local_processes(tmp_path, reference):
    pytest.importorskip("ray", reason="the optional ray extra: pip install -e '.[ray]'")
    result = cli("--seeds", "0-3", "--group-size", "2", "--jobs", "2", "--backend", "ray", "--out",
                 str(tmp_path / "ray"), *TINY)
    assert result.returncode == 0, result.stderr
    assert_same_seeds(tmp_path / "ray", reference, range(4))


def test_the_seed_axis_is_sharded_over_several_devices(tmp_path):
    """Two CPU devices stand in for two GPUs: the group's arrays are split between them and the run trains."""
    script = (
        "import dataclasses, sys, jax, sgcrl_mini as sm, training\n"
        "tree = training.shard_seeds({'w': jax.numpy.zeros((4, 3))})\n"
        "assert len(jax.local_devices()) == 2 and len(tree['w'].sharding.device_set) == 2\n"
        "c = sm.make_config('default', task='open', env_steps=1200, num_envs=4, hidden=(16, 16), batch_size=8,"
        " warmup_steps=400, eval_every=400, eval_episodes=2)\n"
        "s = training.train_group([dataclasses.replace(c, seed=i) for i in (0, 1)],"
        " [sys.argv[1] + '/a', sys.argv[1] + '/b'])\n"
        "assert all(x['finished'] and x['updates'] == 250 for x in s)\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    result = subprocess.run([sys.executable, "-c", script, str(tmp_path)], capture_output=True, text=True, env=env)
    assert result.returncode == 0, result.stderr
    # The same group on this process's one device: the same episodes and the same updates up to rounding.
    config = sm.make_config("default", task="open", env_steps=1200, num_envs=4, hidden=(16, 16), batch_size=8,
                            warmup_steps=400, eval_every=400, eval_episodes=2)
    training.train_group([dataclasses.replace(config, seed=i) for i in (0, 1)], [tmp_path / "c", tmp_path / "d"])
    for sharded, single in (("a", "c"), ("b", "d")):
        warmup = (tmp_path / single / "episodes.csv").read_text().splitlines()[:9]
        assert (tmp_path / sharded / "episodes.csv").read_text().splitlines()[:9] == warmup
        first, reference = rows(tmp_path / sharded)[1], rows(tmp_path / single)[1]
        assert first["updates"] == reference["updates"] == 150
        for key in ("train/critic_loss", "train/actor_loss"):  # (an accuracy moves in steps of 1/400)
            assert first[key] == pytest.approx(reference[key], rel=1e-3, abs=1e-4), (sharded, key)
