"""The notebooks run top to bottom in FAST mode and each ends with a figure."""

import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NB = Path(__file__).resolve().parents[1] / "notebooks"
BOOKS = sorted(NB.glob("*.ipynb"))


def test_there_are_the_four_notebooks():
    assert [b.name for b in BOOKS] == ["01_air.ipynb", "02_timing.ipynb",
                                       "03_sensitivity.ipynb", "04_fit_and_predict.ipynb"]


@pytest.mark.slow
@pytest.mark.parametrize("book", BOOKS, ids=[b.stem for b in BOOKS])
def test_notebook_runs_in_fast_mode_and_ends_with_a_figure(book, monkeypatch):
    monkeypatch.setenv("PZH_FAST", "0" if os.environ.get("PZH_FULL") == "1" else "1")
    nb = nbformat.read(book, as_version=4)
    NotebookClient(nb, timeout=1200, kernel_name="python3",
                   resources={"metadata": {"path": str(NB)}}).execute()
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert not any(o.get("output_type") == "error" for c in code for o in c.outputs)
    last = code[-1].outputs
    assert any("image/png" in o.get("data", {}) for o in last), f"{book.name}: no figure at the end"
