"""The notebooks are stored with their outputs (figures visible on GitHub and in the docs).  Each is executed
again here, top to bottom at its stored size, and must reproduce the numbers it printed when it was stored
(every number in its printed lines, within ``RTOL``) and end with a figure (an inline PNG)."""

import base64
import re
from pathlib import Path

import nbformat
import numpy as np
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).parents[1] / "notebooks").glob("*.ipynb"))
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
MIN_PNG_BYTES = 5000  # an empty or blank figure is smaller
# float32 runs on another CPU or with other XLA flags round differently; the printed figures have 4-5 digits
RTOL = 2e-3
NUMBER = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")


def shown_pngs(cell) -> list:
    """The decoded image/png payloads of the ``display_data`` outputs of ``cell``."""
    out = []
    for o in cell.get("outputs", []):
        if o.get("output_type") == "display_data" and "image/png" in o.get("data", {}):
            data = o["data"]["image/png"]
            out.append(base64.b64decode("".join(data) if isinstance(data, list) else data))
    return out


def printed_numbers(nb) -> list:
    """Every number in the printed (stdout) lines of the notebook's code cells, in order."""
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
                   if o.get("output_type") == "stream" and o.get("name") == "stdout")
    return [float(x) for x in NUMBER.findall(text)]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_reproduces_its_stored_outputs(path, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    stored = nbformat.read(path, as_version=4)
    code = [c for c in stored.cells if c.cell_type == "code"]
    assert all(c.get("outputs") for c in code[1:]), f"{path.name} is stored without its outputs"
    assert not [o for c in code for o in c.outputs if o.get("output_type") == "error"], "stored with an error"
    expected = printed_numbers(stored)
    assert expected, f"{path.name} prints no key numbers"
    nb = nbformat.read(path, as_version=4)
    for c in nb.cells:
        if c.cell_type == "code":
            c.outputs = []
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    last = [c for c in nb.cells if c.cell_type == "code"][-1]
    pngs = shown_pngs(last)
    assert pngs, f"the last cell should display its figure (display_data image/png), got {last.outputs}"
    assert all(p.startswith(PNG_MAGIC) for p in pngs) and max(len(p) for p in pngs) > MIN_PNG_BYTES
    got = printed_numbers(nb)
    assert len(got) == len(expected), (got, expected)
    np.testing.assert_allclose(got, expected, rtol=RTOL, atol=1e-9)


def test_the_notebooks():
    assert {p.name for p in NOTEBOOKS} == {"waterfall_height_sweep.ipynb", "eos_calibration.ipynb",
                                           "dem_restitution_sweep.ipynb", "error_vs_runtime.ipynb",
                                           "your_own_scene.ipynb"}
    assert not (NOTEBOOKS[0].parent / "make_notebooks.py").exists()  # the .ipynb files are the only source
