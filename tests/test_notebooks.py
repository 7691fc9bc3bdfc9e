"""Every notebook runs top to bottom at a small size and its last cell shows a plot (an inline PNG)."""

import base64
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).parents[1] / "notebooks").glob("*.ipynb"))
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
MIN_PNG_BYTES = 5000  # an empty or blank figure is smaller


def shown_pngs(cell) -> list:
    """The decoded image/png payloads of the ``display_data`` outputs of ``cell``."""
    out = []
    for o in cell.get("outputs", []):
        if o.get("output_type") == "display_data" and "image/png" in o.get("data", {}):
            data = o["data"]["image/png"]
            out.append(base64.b64decode("".join(data) if isinstance(data, list) else data))
    return out


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path, monkeypatch):
    monkeypatch.setenv("JAXSPH_NB_SMALL", "1")
    monkeypatch.chdir(tmp_path)
    nb = nbformat.read(path, as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), "stored with outputs"
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    last = [c for c in nb.cells if c.cell_type == "code"][-1]
    assert not [o for o in last.outputs if o.get("output_type") == "error"], last.outputs
    pngs = shown_pngs(last)
    assert pngs, f"the last cell should display its figure (display_data image/png), got {last.outputs}"
    assert all(p.startswith(PNG_MAGIC) for p in pngs), "image/png payload is not a PNG"
    assert max(len(p) for p in pngs) > MIN_PNG_BYTES, f"the figure looks empty ({[len(p) for p in pngs]} bytes)"


def test_there_are_four_notebooks():
    assert {p.name for p in NOTEBOOKS} >= {"waterfall_height_sweep.ipynb", "eos_calibration.ipynb",
                                           "dem_restitution_sweep.ipynb", "error_vs_runtime.ipynb"}
