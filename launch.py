"""Many seeds: groups of seeds in one program, groups spread over worker processes, or over Ray.

A *group* is a list of seeds of one config that ``training.train_group`` advances together in one batched
program (on the point mazes; a Sawyer group is one seed, since MuJoCo envs cannot be batched). A *plan* cuts
the seeds of each config into groups of ``group_size`` in the order given, and each group writes one ordinary
run directory per seed. Groups then run one after another in this process (``jobs=1``), ``jobs`` at a time in
worker processes, or as Ray tasks (``backend='ray'``, the optional ``ray`` extra).

Seed S trained inside a group draws exactly the random numbers it draws alone (its JAX keys and NumPy
generators are its own), but batching changes the floating-point rounding of XLA's kernels, so its results are
reproducible for the same group, not bit-identical to seed S alone (README, "Many seeds at once"). The groups
depend only on the seeds and ``group_size`` (whose default follows ``jobs``: :func:`default_group_size`), never
on the backend, and a resumed run keeps its own, so the same seeds and groups give the same numbers however
many cores run them.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path
from typing import Callable, NamedTuple

import rundir
from config import Config

# XLA's CPU backend spends more time coordinating threads than it saves on these small updates (BENCHMARKS.md,
# "Many seeds at once"): each process asks for one compute thread, and more cores mean more processes. (jax
# 0.10.2 ignores the request and keeps one compute thread per core: BENCHMARKS.md, section 2, says why that stays.)
SINGLE_THREADED_XLA = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
DEFAULT_GROUP_SIZE_CPU = 5


def single_threaded_xla() -> None:
    """Ask XLA for one compute thread per process, unless XLA_FLAGS says otherwise; has effect only before
    JAX's backend starts."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_multi_thread_eigen" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {SINGLE_THREADED_XLA}".strip()


def parse_seeds(text: str) -> list[int]:
    """``"0-9"``, ``"3,5,8"`` or a mix such as ``"0-4,10"``: the seeds in the order given, without repeats."""
    seeds: list[int] = []
    form = "seeds are written as 0-9, 3,5,8 or 0-4,10 (non-negative integers)"
    for part in text.split(","):
        part = part.strip()
        low, dash, high = part.partition("-")
        if not low.isdigit() or (dash and not high.isdigit()):
            raise ValueError(f"--seeds: {part!r} is not a seed or a range; {form}")
        first, last = int(low), int(high) if dash else int(low)
        if last < first:
            raise ValueError(f"--seeds: the range {part!r} runs backwards; {form}")
        seeds.extend(range(first, last + 1))
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds: {text!r} names a seed twice")
    return seeds


def seeds_label(seeds: list[int]) -> str:
    """``0-9`` for a contiguous range, else ``3,5,8``: how a group directory is named."""
    if seeds == list(range(seeds[0], seeds[0] + len(seeds))) and len(seeds) > 1:
        return f"{seeds[0]}-{seeds[-1]}"
    return ",".join(map(str, seeds))


def default_group_size(num_seeds: int, workers: int) -> int:
    """Seeds per group: all of them on an accelerator, which wants the widest batch; on a CPU enough to give
    every worker a group, at most 5, since one core's update throughput grows only 1.4x at two seeds and
    1.7x at ten (BENCHMARKS.md, section 9) and smaller groups keep every core busy. Starts JAX's backend, so
    asks for single-threaded XLA first."""
    single_threaded_xla()
    import jax

    if jax.default_backend() != "cpu":
        return num_seeds
    return max(1, min(DEFAULT_GROUP_SIZE_CPU, -(-num_seeds // workers)))


class Job(NamedTuple):
    """One group to train: the configs (as JSON) and run directories of its seeds, and whether they resume."""

    configs: tuple[dict, ...]
    run_dirs: tuple[str, ...]
    resume: bool


def plan_groups(seeds: list[int], group_size: int) -> list[list[int]]:
    """The seeds cut into groups of ``group_size``, in the order given."""
    if group_size < 1:
        raise ValueError(f"--group-size must be a positive integer; got {group_size}")
    return [seeds[i:i + group_size] for i in range(0, len(seeds), group_size)]


def seed_status(run_dir: Path, budget: int) -> tuple:
    """('done',) for a run finished at ``budget`` env steps or more, ('resume', env_steps) for one with a
    checkpoint (a run finished at a smaller budget is extended from its last one), ('new',) otherwise."""
    summary = run_dir / "summary.json"
    if summary.exists():
        finished = rundir.read_json(summary)
        if finished.get("finished") and finished["env_steps"] >= budget:
            return ("done",)
    if (run_dir / "checkpoint.json").exists() and (run_dir / "checkpoint.npz").exists():
        return ("resume", rundir.read_json(run_dir / "checkpoint.json")["counters"]["env_steps"])
    return ("new",)


def jobs_for(groups: list[list[int]], config_of: Callable[[int], dict], dir_of: Callable[[int], Path]) -> list[Job]:
    """The jobs that bring every seed of ``groups`` to the end of its budget: seeds finished at it are left alone,
    started ones resume from their checkpoints, missing ones start afresh. A group whose seeds stand at
    different places (a seed whose new checkpoint was lost) is split by where they stand."""
    jobs = []
    for group in groups:
        rundir.complete_checkpoints([dir_of(seed) for seed in group])  # a kill amid the group's checkpoint
        parts: dict[tuple, list[int]] = {}
        for seed in group:
            parts.setdefault(seed_status(dir_of(seed), config_of(seed)["env_steps"]), []).append(seed)
        for status, seeds in parts.items():
            if status == ("done",):
                continue
            if status == ("new",):
                for seed in seeds:
                    rundir.prepare_run_dir(dir_of(seed), force=True)
            jobs.append(Job(tuple(config_of(s) for s in seeds), tuple(str(dir_of(s)) for s in seeds),
                            resume=status[0] == "resume"))
    return jobs


# --------------------------------------------------------------------------------------------------------------
# Running jobs


def run_job(job: Job, on_progress=None, should_stop: Callable[[], bool] | None = None) -> list[dict]:
    """Train one group (in this process) and return its summaries. Without ``should_stop``, SIGINT asks the
    group to stop at the end of its round and checkpoint: how a worker process or Ray task is interrupted."""
    single_threaded_xla()
    import training

    stop = {"requested": False}
    if should_stop is None:
        def request_stop(signum, frame):
            stop["requested"] = True

        # Kept after the job: a worker between jobs must not die of a terminal's Ctrl-C (a dead worker breaks the
        # pool, which then kills the workers still training before they checkpoint).
        signal.signal(signal.SIGINT, request_stop)
        should_stop = lambda: stop["requested"] or (_parent_stop is not None and _parent_stop.is_set())  # noqa: E731
    configs = [Config.from_json(c) for c in job.configs]
    return training.train_group(configs, [Path(d) for d in job.run_dirs], on_progress, job.resume, should_stop)


def run_jobs(jobs: list[Job], workers: int, backend: str = "local",
             watch: Callable[[], None] = lambda: None, stopping: Callable[[], bool] = lambda: False) -> None:
    """Run ``jobs`` on ``workers`` worker processes (``backend='local'``) or Ray tasks (``'ray'``), calling
    ``watch()`` about once a second while they run (the caller reads their run directories to show progress).
    Jobs not yet started when ``stopping()`` turns true are dropped; running ones stop at a round's end, told by
    an event (and, from a terminal's Ctrl-C, by the SIGINT each worker receives with the parent)."""
    if backend == "ray":
        return run_jobs_on_ray(jobs, workers, watch, stopping)
    if backend != "local":
        raise ValueError(f"unknown backend {backend!r}; allowed: local, ray")
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    single_threaded_xla()  # the workers inherit the environment
    context = multiprocessing.get_context("spawn")
    stop_event = context.Event()
    with ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=init_worker,
                             initargs=(stop_event,)) as pool:
        pending = {pool.submit(run_job, job) for job in jobs}
        try:
            while pending:
                done, pending = wait(pending, timeout=1.0, return_when=FIRST_COMPLETED)
                for future in done:
                    future.result()  # a worker's error is raised here
                if stopping():
                    stop_event.set()  # a SIGINT to this process alone (kill -INT, a job scheduler) stops them too
                    pending = {future for future in pending if not future.cancel()}  # the running ones are left
                watch()
        except KeyboardInterrupt:  # the second Ctrl-C: abort at once, without waiting for any round to end
            for child in multiprocessing.active_children():
                child.terminate()
            raise
        except BaseException:  # a worker failed: the others checkpoint at the end of their round and stop
            stop_event.set()
            pool.shutdown(wait=True, cancel_futures=True)
            raise


_parent_stop = None  # in a worker process: the parent's stop event


def init_worker(stop_event) -> None:
    global _parent_stop
    _parent_stop = stop_event
    stop_with_parent()


def stop_with_parent() -> None:
    """A worker whose parent dies (killed, even with SIGKILL) gets SIGINT, so its group checkpoints and stops
    instead of training on unwatched. Linux only (prctl PR_SET_PDEATHSIG); elsewhere nothing."""
    import ctypes
    import sys

    if sys.platform.startswith("linux"):
        ctypes.CDLL(None).prctl(1, signal.SIGINT)  # 1 = PR_SET_PDEATHSIG


def run_jobs_on_ray(jobs: list[Job], workers: int, watch, stopping) -> None:
    """Each job a Ray task of one CPU, writing its run directories itself (so they must be on a file system the
    Ray workers share). Connects to the cluster in RAY_ADDRESS, or starts a local Ray with ``workers`` CPUs."""
    try:
        import ray
    except ImportError:
        raise ValueError("--backend ray needs Ray: pip install -e '.[ray]'") from None
    single_threaded_xla()
    if not ray.is_initialized():
        address = os.environ.get("RAY_ADDRESS")
        ray.init(address=address, num_cpus=None if address else workers, include_dashboard=False,
                 log_to_driver=False, runtime_env={"env_vars": {"XLA_FLAGS": os.environ["XLA_FLAGS"]}})
    task = ray.remote(num_cpus=1, max_calls=1)(run_job)
    pending = [task.remote(job) for job in jobs]
    cancelled = False
    while pending:
        done, pending = ray.wait(pending, num_returns=1, timeout=1.0)
        for ref in done:
            try:
                ray.get(ref)
            except (ray.exceptions.TaskCancelledError, ray.exceptions.RayTaskError):
                if not cancelled:
                    raise
        if stopping() and not cancelled:
            for ref in pending:
                ray.cancel(ref)  # its group keeps its last periodic checkpoint; --resume goes on from there
            cancelled = True
        watch()
