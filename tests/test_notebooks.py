"""Every notebook runs top to bottom at a small size and ends in a plot."""

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).parents[1] / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path, monkeypatch):
    monkeypatch.setenv("JAXSPH_NB_SMALL", "1")
    monkeypatch.chdir(tmp_path)
    nb = nbformat.read(path, as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), "stored with outputs"
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    last = [c for c in nb.cells if c.cell_type == "code"][-1]
    assert any("matplotlib" in str(o) or "image/png" in o.get("data", {}) or "Text" in str(o) or "Line2D" in str(o)
               for o in last.outputs), "the last cell should draw a plot"


def test_there_are_four_notebooks():
    assert {p.name for p in NOTEBOOKS} >= {"waterfall_height_sweep.ipynb", "eos_calibration.ipynb",
                                           "dem_restitution_sweep.ipynb", "error_vs_runtime.ipynb"}
