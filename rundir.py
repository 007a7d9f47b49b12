"""The run directory on disk: atomic JSON, npz checkpoints, the logs and their truncation on resume.

This module knows files, not the algorithm: it never imports ``sgcrl_mini``, and JAX only to read and write a
checkpoint, so that the command line checks its input without starting JAX. A run directory holds
``config.json``, ``metrics.jsonl``, ``episodes.csv``, ``trajectories.jsonl``, on a maze ``similarity.jsonl``,
``checkpoint.npz`` (with a readable ``checkpoint.json``) and ``summary.json``. A group of seeds trained together
writes one ordinary run directory per seed, ``DIR/seedN``, next to ``DIR/group.json``, which names the seeds.
A run directory being trained holds the lock on its ``.lock`` file (:func:`claimed`), so that a second process
cannot train, resume or overwrite it at the same time.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import shutil
import sys
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

try:
    import fcntl
except ImportError:  # Windows: runs are not locked there
    fcntl = None

RUN_FILES = ("config.json", "metrics.jsonl", "episodes.csv", "trajectories.jsonl", "similarity.jsonl",
             "checkpoint.npz", "checkpoint.json", "summary.json", "plot.png")
EPISODE_COLUMNS = ("episode", "env_steps", "success", "single_goal_success", "min_distance",
                   "closest_goal_distance_cells")


def write_json_atomic(path: Path, data: dict) -> None:
    """Write to a temporary name, fsync, then rename: the file is either the old one or the new one."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        json.dump(data, f, indent=2)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def read_json(path: Path) -> Any:
    return json.loads(Path(path).read_text())


# --------------------------------------------------------------------------------------------------------------
# Checkpoints: one npz of arrays keyed by pytree path, metadata as a JSON string, no pickle.


def pytree_to_arrays(tree: Any) -> dict[str, np.ndarray]:
    """Flatten a pytree to ``{path string: array}``, the npz layout of a checkpoint."""
    import jax

    leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
    return {jax.tree_util.keystr(path): np.asarray(leaf) for path, leaf in leaves}


def arrays_to_pytree(arrays: dict[str, np.ndarray], template: Any) -> Any:
    """Inverse of ``pytree_to_arrays`` against a template of the same structure; checks names and shapes."""
    import jax
    import jax.numpy as jnp

    leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
    restored = []
    for path, leaf in leaves:
        name = jax.tree_util.keystr(path)
        if name not in arrays:
            raise ValueError(f"checkpoint lacks the array {name}: it was written by another configuration")
        if arrays[name].shape != np.shape(leaf):
            raise ValueError(f"checkpoint array {name} has shape {arrays[name].shape}, expected {np.shape(leaf)}: "
                             "it was written by another configuration")
        restored.append(jnp.asarray(arrays[name], dtype=jnp.asarray(leaf).dtype))
    return jax.tree_util.tree_unflatten(treedef, restored)


# What reading a missing, truncated or foreign checkpoint file raises.
DAMAGED = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile)


def save_checkpoints(run_dirs: list[Path], trees: list[Any], metas: list[dict]) -> None:
    """One file per seed, ``checkpoint.npz``: the arrays keyed by pytree path plus the metadata as a JSON string
    (no pickle anywhere); ``checkpoint.json`` is a readable copy of the metadata. A group's checkpoints are
    replaced all or none, in two phases: every seed's new file is written in full and synced under a temporary
    name first, and only then do they replace the previous ones. A run killed in the first phase keeps every
    previous checkpoint; one killed between the renames leaves complete new files, which
    :func:`complete_checkpoints` puts in place on resume."""
    for run_dir, tree, meta in zip(run_dirs, trees, metas):
        with open(Path(run_dir) / "checkpoint.npz.tmp", "wb") as f:
            np.savez(f, __meta__=np.array(json.dumps(meta)), **pytree_to_arrays(tree))
            f.flush()
            os.fsync(f.fileno())
    for run_dir, meta in zip(run_dirs, metas):
        os.replace(Path(run_dir) / "checkpoint.npz.tmp", Path(run_dir) / "checkpoint.npz")
        write_json_atomic(Path(run_dir) / "checkpoint.json", meta)


def checkpoint_meta(path: Path) -> dict | None:
    """The metadata of the checkpoint file at ``path`` (its arrays left unread), None if it is missing or damaged."""
    try:
        with np.load(path, allow_pickle=False) as data:
            return json.loads(str(data["__meta__"]))
    except DAMAGED:
        return None


def complete_checkpoints(run_dirs: list[Path]) -> None:
    """Finish the second phase of :func:`save_checkpoints` where a kill cut it short: a seed whose checkpoint
    stands behind the group's newest, with that newest step waiting complete under the temporary name, gets it
    (a rename only happens once every seed's new file is complete). ``checkpoint.json`` is brought back in line
    with ``checkpoint.npz`` wherever a kill fell between the two."""
    def env_steps(meta: dict | None) -> int | None:
        return None if meta is None else meta["counters"]["env_steps"]

    steps = [env_steps(checkpoint_meta(Path(d) / "checkpoint.npz")) for d in run_dirs]
    newest = max((s for s in steps if s is not None), default=None)
    for run_dir, standing in zip(map(Path, run_dirs), steps):
        waiting = run_dir / "checkpoint.npz.tmp"
        if standing != newest and waiting.exists() and env_steps(checkpoint_meta(waiting)) == newest:
            os.replace(waiting, run_dir / "checkpoint.npz")
        meta = checkpoint_meta(run_dir / "checkpoint.npz")
        readable = run_dir / "checkpoint.json"
        if meta is not None and (not readable.exists() or read_json(readable) != meta):
            write_json_atomic(readable, meta)


def read_checkpoint(run_dir: Path) -> tuple[dict[str, np.ndarray], dict]:
    """The arrays of ``checkpoint.npz`` by name, and its metadata. A missing, truncated or foreign file raises
    ValueError with a one-line reason."""
    path = Path(run_dir) / "checkpoint.npz"
    if not path.exists():
        raise ValueError(f"no checkpoint in {run_dir} (expected {path})")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
        meta = json.loads(str(arrays.pop("__meta__")))
    except DAMAGED as error:
        raise ValueError(f"checkpoint {path} is damaged or not a checkpoint ({type(error).__name__})") from None
    return arrays, meta


def load_checkpoint(run_dir: Path, template: Any) -> tuple[Any, dict]:
    """The pytree saved by ``save_checkpoints`` (shaped like ``template``) and its metadata."""
    arrays, meta = read_checkpoint(run_dir)
    return arrays_to_pytree(arrays, template), meta


# --------------------------------------------------------------------------------------------------------------
# Directories and logs


def prepare_run_dir(run_dir: Path, force: bool) -> None:
    """Create ``run_dir``; refuse an existing non-empty one unless ``force`` (then its run files are removed)."""
    run_dir = Path(run_dir)
    if run_dir.exists() and not run_dir.is_dir():
        raise FileExistsError(f"{run_dir} exists and is not a directory")
    if run_dir.exists() and any(run_dir.iterdir()):
        if not force:
            raise FileExistsError(f"run directory {run_dir} already exists; pass --resume to continue it, "
                                  "--force to overwrite it, or --out to choose another")
        refuse_if_in_use(run_dir)
        for name in RUN_FILES + ("group.json",):
            (run_dir / name).unlink(missing_ok=True)
        shutil.rmtree(run_dir / "tensorboard", ignore_errors=True)
        for seed_dir in run_dir.glob("seed*"):  # the seeds of a group
            if (seed_dir / "config.json").exists():
                prepare_run_dir(seed_dir, force=True)
    run_dir.mkdir(parents=True, exist_ok=True)


LOCK = ".lock"


class RunInUse(RuntimeError):
    """Another process holds the lock of a run directory."""


@contextlib.contextmanager
def lock(run_dir: Path):
    """Hold ``run_dir``'s lock (an exclusive ``flock`` on ``run_dir/.lock``, which names the holder's pid) while
    the block runs; the operating system lets go of it when the process ends, however it ends. Raises
    :class:`RunInUse` at once if another process holds it."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    with open(run_dir / LOCK, "a+") as f:
        take_lock(f, run_dir)
        f.truncate(0)
        f.write(f"{os.getpid()}\n")
        f.flush()
        yield


@contextlib.contextmanager
def claimed(run_dirs: list[Path]):
    """Hold the locks of all ``run_dirs`` while the block runs (:func:`lock`)."""
    with contextlib.ExitStack() as stack:
        for run_dir in run_dirs:
            stack.enter_context(lock(run_dir))
        yield


def refuse_if_in_use(directory: Path) -> None:
    """Raise :class:`RunInUse` if a run anywhere under ``directory`` (itself, a group's seeds, an ablation's
    variants) is being trained by another process. Writes nothing."""
    directory = Path(directory)
    for lock_file in sorted(directory.rglob(LOCK)) if directory.is_dir() else []:
        with open(lock_file) as f:
            take_lock(f, lock_file.parent)  # and let go of it as the file closes


def take_lock(f, run_dir: Path) -> None:
    if fcntl is None:
        return
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.seek(0)
        holder = f.read().strip() or "unknown"
        raise RunInUse(f"run directory {run_dir} is in use by another process (pid {holder}); wait for it to "
                       "end or stop it first") from None


def keep_first_lines(path: Path, count: int) -> None:
    """Cut a log back to its first ``count`` lines (after a crash it may hold rows past the checkpoint)."""
    lines = path.read_bytes().splitlines(keepends=True)[:count] if path.exists() else []  # as written, byte for byte
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(b"".join(lines))
    os.replace(tmp, path)


class RunLogs:
    """The logs of a run, open for appending: ``metrics.jsonl``, ``trajectories.jsonl`` and, with
    ``similarity``, ``similarity.jsonl`` (one row per evaluation each), and ``episodes.csv`` (one row per
    training episode).

    Both write ``config.json``. A new run starts the logs empty (``episodes.csv`` with its header); a resumed
    one first cuts them back to the rows its checkpoint counts, so no row is duplicated or missing."""

    def __init__(self, run_dir: Path, config: dict, rows: tuple[int, int] | None = None, similarity: bool = False):
        self.run_dir = run_dir = Path(run_dir)
        per_evaluation = ["metrics.jsonl", "trajectories.jsonl"] + ["similarity.jsonl"] * similarity
        run_dir.mkdir(parents=True, exist_ok=True)
        write_json_atomic(run_dir / "config.json", config)  # a resumed run's: with the budget it now trains to
        if rows is None:
            for name in per_evaluation:
                (run_dir / name).write_text("")
            (run_dir / "episodes.csv").write_text(",".join(EPISODE_COLUMNS) + "\n")
        else:
            metrics_rows, episode_rows = rows
            for name in per_evaluation:
                keep_first_lines(run_dir / name, metrics_rows)
            keep_first_lines(run_dir / "episodes.csv", episode_rows + 1)
        self.metrics, self.trajectories, *similarity_file = (open(run_dir / name, "a") for name in per_evaluation)
        self.similarity = similarity_file[0] if similarity_file else None
        self.episodes_file = open(run_dir / "episodes.csv", "a", newline="")
        self.episodes = csv.writer(self.episodes_file, lineterminator="\n")  # as the header: one line ending
        self.files = (self.metrics, self.trajectories, *similarity_file, self.episodes_file)
        self.tensorboard = TensorBoardEvents(run_dir / "tensorboard") if config.get("tensorboard") else None

    def write_evaluation(self, row: dict, trajectory: np.ndarray, similarity: dict | None = None) -> None:
        self.metrics.write(json.dumps(row) + "\n")
        if self.tensorboard is not None:
            self.tensorboard.write(row)
        self.trajectories.write(json.dumps({"env_steps": row["env_steps"],
                                            "states": np.round(trajectory, 3).tolist()}) + "\n")
        if self.similarity is not None and similarity is not None:
            self.similarity.write(json.dumps(similarity) + "\n")
        for f in self.files:  # visible at once to anyone watching the run
            f.flush()

    def sync(self) -> None:
        """The logs reach the disk before the checkpoint that counts them."""
        for f in self.files:
            f.flush()
            os.fsync(f.fileno())

    def close(self) -> None:
        for f in self.files:
            f.close()
        if self.tensorboard is not None:
            self.tensorboard.close()


class TensorBoardEvents:
    """The rows of ``metrics.jsonl`` as TensorBoard scalars, under the same names, at step = env steps (the
    ``tensorboard`` extra; ``tensorboard --logdir runs`` shows every run). A resumed run appends a new event
    file; rows past its checkpoint that a crash left behind are not repeated in metrics.jsonl, but TensorBoard
    may still show them."""

    def __init__(self, directory: Path):
        from tensorboard.summary.writer.event_file_writer import EventFileWriter

        self.writer = EventFileWriter(str(directory))

    def write(self, row: dict) -> None:
        import time

        from tensorboard.compat.proto.event_pb2 import Event
        from tensorboard.compat.proto.summary_pb2 import Summary

        values = [Summary.Value(tag=name, simple_value=float(value)) for name, value in row.items()
                  if name != "env_steps" and isinstance(value, (int, float)) and not isinstance(value, bool)]
        self.writer.add_event(Event(wall_time=time.time(), step=row["env_steps"], summary=Summary(value=values)))
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()


def last_row(run_dir: Path) -> dict | None:
    """The newest complete row of ``metrics.jsonl`` (what a watcher of a running run reads), or None."""
    path = Path(run_dir) / "metrics.jsonl"
    if not path.exists():
        return None
    lines = path.read_text().splitlines()
    for line in reversed(lines):
        try:
            return json.loads(line)
        except json.JSONDecodeError:  # a row being written
            continue
    return None


def peak_rss_mb() -> float | None:
    """Peak resident memory of this process in MiB (for a resumed run, of the last process); None where the
    platform has no ``resource`` module (Windows)."""
    try:
        import resource
    except ImportError:
        return None
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux, bytes on macOS
    return round(peak / (2**20 if sys.platform == "darwin" else 2**10), 1)
