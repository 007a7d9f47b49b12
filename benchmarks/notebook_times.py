"""Wall time of each notebook run top to bottom: python benchmarks/notebook_times.py [ci] (BENCHMARKS.md §8)."""

import os
import sys
import tempfile
import time
from pathlib import Path

import nbformat
from nbclient import NotebookClient

budget = sys.argv[1] if len(sys.argv) > 1 else None
if budget:
    os.environ["SGCRL_NOTEBOOK_BUDGET"] = budget
else:
    os.environ.pop("SGCRL_NOTEBOOK_BUDGET", None)
for path in sorted((Path(__file__).parents[1] / "notebooks").glob("[0-9][0-9]_*.ipynb")):
    notebook = nbformat.read(path, as_version=4)
    start = time.perf_counter()
    NotebookClient(notebook, timeout=3600, kernel_name="python3",
                   resources={"metadata": {"path": tempfile.mkdtemp()}}).execute()
    print(f"{path.stem}: {time.perf_counter() - start:.1f} s ({budget or 'full size'})", flush=True)
