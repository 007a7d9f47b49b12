"""The teaching notebooks: each .ipynb matches its percent script, and runs top to bottom on a small budget."""

import os
from pathlib import Path

import jupytext
import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = Path(__file__).parents[1] / "notebooks"
SCRIPTS = sorted(NOTEBOOKS.glob("[0-9][0-9]_*.py"))


def cells(notebook):
    return [(cell.cell_type, cell.source.strip()) for cell in notebook.cells]


def test_there_are_seven_notebooks_each_with_its_script():
    assert [p.stem for p in SCRIPTS] == [p.stem for p in sorted(NOTEBOOKS.glob("[0-9][0-9]_*.ipynb"))]
    assert len(SCRIPTS) == 7


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.stem)
def test_notebook_is_in_sync_with_its_script(script):
    committed = nbformat.read(script.with_suffix(".ipynb"), as_version=4)
    assert cells(committed) == cells(jupytext.read(script)), (
        f"{script.name} and its notebook differ: run  jupytext --to ipynb {script.relative_to(NOTEBOOKS.parent)}")


@pytest.mark.parametrize("budget", ["ci", pytest.param("full", marks=pytest.mark.slow)])
@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.stem)
def test_notebook_runs_top_to_bottom(script, budget, tmp_path, monkeypatch):
    """At the CI budget in the default suite; at the size a reader runs (minutes each) with ``pytest -m slow``."""
    if budget == "ci":
        monkeypatch.setenv("SGCRL_NOTEBOOK_BUDGET", "ci")
    else:
        monkeypatch.delenv("SGCRL_NOTEBOOK_BUDGET", raising=False)
    monkeypatch.setenv("PYTHONPATH", str(NOTEBOOKS.parent) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    notebook = nbformat.read(script.with_suffix(".ipynb"), as_version=4)
    NotebookClient(notebook, timeout=1800, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()
    errors = [out for cell in notebook.cells for out in cell.get("outputs", []) if out.output_type == "error"]
    assert not errors
