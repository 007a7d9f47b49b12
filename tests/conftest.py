"""Helpers shared by the tests that run the command line in a subprocess, and one compilation cache for all.

The tests start many processes that compile the same small programs. JAX's persistent compilation cache,
shared by the test session and every process it starts (they inherit the environment), compiles each program
once: on the 2-core CI machine a tiny training run in a fresh process spends most of its time compiling. The
cache is keyed by the program, so a change to the code compiles anew; set JAX_COMPILATION_CACHE_DIR to move it.
"""

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).parents[1]

os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(Path(tempfile.gettempdir()) / "sgcrl-mini-tests-jax-cache"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")
JAX_CACHE = {k: v for k, v in os.environ.items() if k.startswith("JAX_")}


def train_cli(*args, wait=True):
    """``sgcrl-mini train open ARGS`` in a subprocess: its CompletedProcess, or with ``wait=False`` the running
    Popen, in a session of its own so that a test can signal the whole process tree."""
    command = [sys.executable, "-m", "cli", "train", "open", *args]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "200"}
    if wait:
        return subprocess.run(command, capture_output=True, text=True, env=env, cwd=ROOT, timeout=900)
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT,
                            start_new_session=True)


def rows_without_time(run_dir):
    """The rows of a run's metrics.jsonl without their wall time, the part that must repeat exactly."""
    lines = (Path(run_dir) / "metrics.jsonl").read_text().splitlines()
    return [{k: v for k, v in json.loads(line).items() if k != "wall_s"} for line in lines]
