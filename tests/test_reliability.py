"""Runs that survive: determinism, resume, Ctrl-C, SIGKILL, damaged files and non-finite losses."""

import hashlib
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

import rundir
import sgcrl_mini as sm
import training
from conftest import rows_without_time, train_cli

ROOT = Path(__file__).parents[1]
RUN = ["--steps", "8000", "--num-envs", "4", "--hidden", "16,16", "--batch-size", "8", "--warmup-steps", "400",
       "--eval-every", "800", "--eval-episodes", "2", "--checkpoint-every", "800"]


cli = train_cli


def snapshot(run_dir):
    """The run's files by content; ``.lock`` names whichever process held the run last, so it is left out."""
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(run_dir.iterdir())
            if p.name != rundir.LOCK}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """One uninterrupted run that every interrupted one must reproduce."""
    run_dir = tmp_path_factory.mktemp("reference") / "run"
    result = cli("--out", str(run_dir), *RUN)
    assert result.returncode == 0, result.stderr
    return run_dir


def assert_same_run(run_dir, reference):
    assert rows_without_time(run_dir) == rows_without_time(reference)
    for log in ("episodes.csv", "trajectories.jsonl", "similarity.jsonl"):
        assert (run_dir / log).read_bytes() == (reference / log).read_bytes(), log  # line endings too
    # one goal-similarity row per evaluation, none repeated or lost across the interruption
    similarity_rows = (run_dir / "similarity.jsonl").read_text().splitlines()
    expected_steps = [row["env_steps"] for row in rows_without_time(reference)]
    assert [json.loads(row)["env_steps"] for row in similarity_rows] == expected_steps
    summary = json.loads((run_dir / "summary.json").read_text())
    expected = json.loads((reference / "summary.json").read_text())
    for key in ("env_steps", "episodes", "updates", "first_success_episode", "final_eval_success",
                "cells_visited", "final_metrics"):
        assert summary[key] == expected[key], key


def test_the_same_seed_gives_identical_metrics(tmp_path, reference):
    result = cli("--out", str(tmp_path / "again"), *RUN)
    assert result.returncode == 0, result.stderr
    assert_same_run(tmp_path / "again", reference)


def test_another_seed_gives_other_metrics(tmp_path, reference):
    result = cli("--out", str(tmp_path / "other"), *RUN, "--seed", "1")
    assert result.returncode == 0, result.stderr
    assert rows_without_time(tmp_path / "other") != rows_without_time(reference)


def wait_for_checkpoint(process, run_dir, extra_seconds):
    """Until the first checkpoint exists, then ``extra_seconds`` more; the run must still be going then, so that
    the signal that follows lands mid-run (the test fails otherwise: it never resumes a finished run)."""
    deadline = time.time() + 120
    while not (run_dir / "checkpoint.json").exists():
        assert process.poll() is None, process.stderr.read()
        assert time.time() < deadline
        time.sleep(0.02)
    time.sleep(extra_seconds)
    assert process.poll() is None, "the run ended before the signal; lower the delay"


def steps_checkpointed(run_dir):
    return json.loads((run_dir / "checkpoint.json").read_text())["counters"]["env_steps"]


@pytest.mark.parametrize("delay", [0.0, random.Random(1).uniform(0.05, 0.5)])
def test_ctrl_c_checkpoints_exits_130_and_resumes_to_the_same_run(tmp_path, reference, delay):
    run_dir = tmp_path / "run"
    process = cli("--out", str(run_dir), *RUN, wait=False)
    wait_for_checkpoint(process, run_dir, delay)
    process.send_signal(signal.SIGINT)
    stdout, stderr = process.communicate(timeout=120)
    assert process.returncode == 130, stderr
    assert "--resume" in stdout
    assert not json.loads((run_dir / "summary.json").read_text())["finished"]
    assert steps_checkpointed(run_dir) < 8000
    result = cli("--out", str(run_dir), "--resume")
    assert result.returncode == 0, result.stderr
    assert_same_run(run_dir, reference)


@pytest.mark.parametrize("delay", [random.Random(2).uniform(0.0, 0.3), random.Random(3).uniform(0.2, 0.6)])
def test_sigkill_leaves_a_loadable_checkpoint_and_resume_completes_the_same_run(tmp_path, reference, delay):
    run_dir = tmp_path / "run"
    process = cli("--out", str(run_dir), *RUN, wait=False)
    wait_for_checkpoint(process, run_dir, delay)
    process.kill()
    process.communicate(timeout=60)
    assert steps_checkpointed(run_dir) < 8000 and not (run_dir / "summary.json").exists()  # killed mid-run
    result = cli("--out", str(run_dir), "--resume")
    assert result.returncode == 0, result.stderr
    assert_same_run(run_dir, reference)


def open_config(**overrides):
    """A small in-process run of the open maze: 4 envs of 50-step episodes, 200 env steps a round."""
    return sm.make_config("default", **{"task": "open", "env_steps": 4000, "num_envs": 4, "hidden": (16, 16),
                                        "batch_size": 8, "warmup_steps": 400, "eval_every": 400,
                                        "eval_episodes": 2, "checkpoint_every": 10_000, **overrides})


def stop_after_eight_rounds(config, run_dir):
    rounds = iter(range(10_000))
    part = training.train(config, run_dir, should_stop=lambda: next(rounds) == 7)
    assert not part["finished"] and part["env_steps"] == 8 * 200


@pytest.mark.parametrize("overrides", [{"actor_lag": 0}, {"actor_lag": 3}, {"algo": "sac-her"},
                                       {"updates_per_env_step": 0.1}])
def test_resume_in_process_matches_an_uninterrupted_run(tmp_path, overrides):
    config = open_config(**overrides)
    whole = training.train(config, tmp_path / "whole")
    stop_after_eight_rounds(config, tmp_path / "part")
    checkpoint = json.loads((tmp_path / "part" / "checkpoint.json").read_text())
    assert checkpoint["stored_episodes"] == 8 * 4
    if "updates_per_env_step" in overrides:  # 20 updates a round, fused 50 at a time: some are owed at the stop
        assert checkpoint["counters"]["update_debt"] > 0
    resumed = training.train(config, tmp_path / "part", resume=True)
    assert resumed["finished"] and resumed["final_metrics"] == whole["final_metrics"]
    assert rows_without_time(tmp_path / "part") == rows_without_time(tmp_path / "whole")


def test_with_actor_lag_each_round_collects_with_the_newest_policy_and_the_previous_rounds(tmp_path, monkeypatch):
    """actor_lag 2: env i collects with the policy of i mod 3 rounds ago, so round r's policies are
    (its newest, round r-1's newest, round r-1's second); the newest changes every round."""
    seen = []
    collect_round = training.collect_round

    def record(envs, mode, multi_goal, policies=(), *args, **kwargs):
        if mode == "sample":
            seen.append([np.asarray(jax.tree.leaves(p)[0]) for p in policies])
        return collect_round(envs, mode, multi_goal, policies, *args, **kwargs)

    monkeypatch.setattr(training, "collect_round", record)
    training.train(open_config(actor_lag=2, env_steps=2000), tmp_path)
    assert len(seen) == 8 and all(len(policies) == 3 for policies in seen)
    for before, now in zip(seen, seen[1:]):
        assert not np.array_equal(now[0], before[0])
        assert np.array_equal(now[1], before[0]) and np.array_equal(now[2], before[1])


def test_resume_cuts_every_log_back_to_the_rows_its_checkpoint_counts(tmp_path):
    config = open_config()
    training.train(config, tmp_path / "whole")
    stop_after_eight_rounds(config, tmp_path / "part")
    for log in ("metrics.jsonl", "trajectories.jsonl", "similarity.jsonl"):  # rows a crash left past the checkpoint
        with open(tmp_path / "part" / log, "a") as f:
            f.write('{"env_steps": 999999}\n')
    training.train(config, tmp_path / "part", resume=True)
    assert rows_without_time(tmp_path / "part") == rows_without_time(tmp_path / "whole")
    for log in ("trajectories.jsonl", "similarity.jsonl"):
        assert (tmp_path / "part" / log).read_text() == (tmp_path / "whole" / log).read_text(), log


def test_a_checkpoint_holds_the_stored_episodes_not_the_buffer_capacity(tmp_path):
    """2,000 env steps are 40 episodes of the open maze, in a buffer with room for 19,607: the file holds 40."""
    training.train(open_config(env_steps=2000), tmp_path)
    with np.load(tmp_path / "checkpoint.npz") as data:
        assert data["['buffer'].observations"].shape == (40, 51, 2)
        assert data["['buffer'].actions"].shape == (40, 50, 2)
    stored_bytes = 40 * (51 * 2 + 50 * 2 + 2) * 4  # float32 observations, actions and commanded goals
    assert (tmp_path / "checkpoint.npz").stat().st_size < stored_bytes + 200_000  # + networks, optimiser


def test_a_checkpoint_of_the_whole_buffer_still_resumes_to_the_same_run(tmp_path):
    """Older checkpoints hold the buffer at its full capacity, empty slots included, no count of episodes and
    no s* per episode (under single-goal collection, the commanded goals)."""
    config = open_config()
    training.train(config, tmp_path / "whole")
    stop_after_eight_rounds(config, tmp_path / "part")
    arrays, meta = rundir.read_checkpoint(tmp_path / "part")
    capacity = config.buffer_steps // 51
    for name in ("observations", "actions", "commanded_goals"):
        stored = arrays[f"['buffer'].{name}"]
        empty = np.zeros((capacity - len(stored), *stored.shape[1:]), stored.dtype)
        arrays[f"['buffer'].{name}"] = np.concatenate([stored, empty])
    del meta["stored_episodes"], arrays["['buffer'].single_goals"]
    np.savez(tmp_path / "part" / "checkpoint.npz", __meta__=np.array(json.dumps(meta)), **arrays)
    assert training.train(config, tmp_path / "part", resume=True)["finished"]
    assert rows_without_time(tmp_path / "part") == rows_without_time(tmp_path / "whole")


# ----------------------------------------------------------------------------------------- bad input, on disk


@pytest.fixture()
def finished_run(tmp_path, reference):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    for path in reference.iterdir():
        (run_dir / path.name).write_bytes(path.read_bytes())
    return run_dir


def assert_refused(result, run_dir, before, message):
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr
    assert snapshot(run_dir) == before


def test_resume_of_a_directory_without_checkpoint_is_refused(tmp_path):
    run_dir = tmp_path / "empty"
    run_dir.mkdir()
    (run_dir / "notes.txt").write_text("mine")
    before = snapshot(run_dir)
    assert_refused(cli("--out", str(run_dir), "--resume"), run_dir, before, "no checkpoint to resume")


def test_a_truncated_checkpoint_is_refused_and_nothing_changes(finished_run):
    data = (finished_run / "checkpoint.npz").read_bytes()
    (finished_run / "checkpoint.npz").write_bytes(data[: len(data) // 2])
    before = snapshot(finished_run)
    assert_refused(cli("--out", str(finished_run), "--resume", "--steps", "20000"), finished_run, before,
                   "damaged or not a checkpoint")


def test_a_checkpoint_from_another_network_size_is_refused(finished_run):
    config = json.loads((finished_run / "config.json").read_text())
    config["hidden"] = [32, 32]
    (finished_run / "config.json").write_text(json.dumps(config))
    before = snapshot(finished_run)
    assert_refused(cli("--out", str(finished_run), "--resume", "--steps", "20000"), finished_run, before,
                   "another config")


def test_a_checkpoint_from_another_config_of_the_same_shapes_is_refused(finished_run):
    config = json.loads((finished_run / "config.json").read_text())
    config["gamma"] = 0.9
    (finished_run / "config.json").write_text(json.dumps(config))
    before = snapshot(finished_run)
    assert_refused(cli("--out", str(finished_run), "--resume", "--steps", "20000"), finished_run, before,
                   "gamma differ")


def test_a_raised_budget_is_saved_so_a_later_plain_resume_keeps_it(finished_run):
    """8,000 env steps done; --steps 8,100 trains one round of 200 steps past it, to 8,200."""
    raised = cli("--out", str(finished_run), "--resume", "--steps", "8100")
    assert raised.returncode == 0, raised.stderr
    assert json.loads((finished_run / "config.json").read_text())["env_steps"] == 8100
    assert json.loads((finished_run / "summary.json").read_text())["env_steps"] == 8200
    before = snapshot(finished_run)
    for again in (["--resume"], ["--resume", "--steps", "8100"]):  # finished past its budget: nothing to train
        result = cli("--out", str(finished_run), *again)
        assert result.returncode == 0, result.stderr
        assert "has finished its budget of 8,100 env steps: nothing to train" in result.stdout
        assert snapshot(finished_run) == before  # not a byte rewritten, summary.json's times included
    assert_refused(cli("--out", str(finished_run), "--resume", "--steps", "8000"), finished_run, before,
                   "--steps (8,000) is below the 8,200 env steps the run has done")  # what it did, not its budget


def test_resume_with_a_budget_below_the_steps_done_is_refused(finished_run):
    before = snapshot(finished_run)
    assert_refused(cli("--out", str(finished_run), "--resume", "--steps", "4000"), finished_run, before,
                   "--steps (4,000) is below the 8,000 env steps the run has done")


def test_resume_with_a_different_option_is_refused(finished_run):
    before = snapshot(finished_run)
    assert_refused(cli("--out", str(finished_run), "--resume", "--batch-size", "16"), finished_run, before,
                   "--resume keeps the run's config: --batch-size is 8 there, not 16")


def test_an_existing_run_is_refused_without_resume_or_force(finished_run):
    before = snapshot(finished_run)
    assert_refused(cli("--out", str(finished_run), *RUN), finished_run, before, "already exists")


def hold_lock(run_dir):
    """Another process holding ``run_dir``'s lock, as a run training there does."""
    code = ("import sys, time, rundir\n"
            "with rundir.lock(sys.argv[1]):\n    print('held', flush=True)\n    time.sleep(600)")
    holder = subprocess.Popen([sys.executable, "-c", code, str(run_dir)], stdout=subprocess.PIPE, text=True,
                              cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert holder.stdout.readline().strip() == "held"
    return holder


def test_a_run_another_process_is_training_is_neither_resumed_nor_overwritten(finished_run, tmp_path):
    holder = hold_lock(finished_run)
    try:
        before = snapshot(finished_run)
        in_use = f"run directory {finished_run} is in use by another process (pid {holder.pid})"
        assert_refused(cli("--out", str(finished_run), "--resume", "--steps", "8100"), finished_run, before, in_use)
        assert_refused(cli("--out", str(finished_run), "--force", *RUN), finished_run, before, in_use)
        with pytest.raises(rundir.RunInUse, match=f"pid {holder.pid}"):  # the trainer itself takes the lock
            training.train(sm.Config.from_json(json.loads((finished_run / "config.json").read_text())),
                           finished_run, resume=True)
        assert snapshot(finished_run) == before
        ablation = tmp_path / "ablation"  # a seed of an ablation in use: the whole ablation is kept
        (ablation / "sgcrl").mkdir(parents=True)
        (ablation / "ablation.json").write_text('{"variants": {"sgcrl": {}}}')
        seed_dir = finished_run.rename(ablation / "sgcrl" / "seed0")
        ablate = ["ablate", "--task", "open", "--explore", "multi", "--seeds", "0", "--out", str(ablation), "--force",
                  *RUN]
        result = subprocess.run([sys.executable, "-m", "cli", *ablate], capture_output=True, text=True, cwd=ROOT,
                                env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=300)
        assert result.returncode == 2 and f"{seed_dir} is in use by another process" in result.stderr, result.stderr
        assert snapshot(seed_dir) == before
    finally:
        holder.kill()
        holder.wait()
    rundir.refuse_if_in_use(tmp_path)  # the lock goes with the process that held it


def test_a_batch_larger_than_the_first_buffer_is_refused(tmp_path):
    result = cli("--out", str(tmp_path / "run"), "--batch-size", "4096", "--warmup-steps", "400",
                 "--num-envs", "4")
    assert result.returncode == 2 and "--batch-size (4096) is larger than the 400 transitions" in result.stderr
    assert not (tmp_path / "run").exists()


def test_a_non_finite_loss_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path, monkeypatch):
    real = training.train_steps_group
    calls = {"n": 0}

    def poisoned(state, buffer, keys, config, num_updates):
        calls["n"] += 1
        state, metrics = real(state, buffer, keys, config, num_updates)
        nan = np.full(len(keys), np.float32("nan"))
        return state, {**metrics, "critic_loss": nan} if calls["n"] == 6 else metrics

    monkeypatch.setattr(training, "train_steps_group", poisoned)
    config = open_config(checkpoint_every=200)
    with pytest.raises(training.NonFiniteLoss, match=r"critic_loss became nan by update 300 \(env step 1400, seed 0\)"):
        training.train(config, tmp_path)
    meta = json.loads((tmp_path / "checkpoint.json").read_text())
    assert meta["counters"]["env_steps"] == 1200  # the last round before the bad one
    monkeypatch.setattr(training, "train_steps_group", real)
    assert training.train(config, tmp_path, resume=True)["finished"]
