"""Helpers shared by the tests that run the command line in a subprocess."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).parents[1]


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
