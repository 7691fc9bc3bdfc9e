"""Writes the notebooks (stored without outputs).  Each reads JAXSPH_NB_SMALL=1 to run at test size, and its last
cell shows its figure inline (``plt.show()`` under ``%matplotlib inline``: a ``display_data`` image/png output)."""

import nbformat as nbf

HEAD = """import os
SMALL = os.environ.get("JAXSPH_NB_SMALL") == "1"   # the test suite runs every notebook at a small size
%matplotlib inline
import matplotlib.pyplot as plt
import numpy as np"""

NOTEBOOKS = {
    "waterfall_height_sweep.ipynb": [
        ("md", "# Waterfall: mean zone energy against height\nAll heights (and the finite-difference "
               "members) run in ONE vmapped batch; dE/dH comes from autodiff through the whole run."),
        ("code", HEAD),
        ("code", """from jaxsph.apps.waterfall_study import sweep_waterfall
heights = [0.35, 0.55] if SMALL else [0.35, 0.45, 0.55]
sets = {"dp": "0.05", "t_end": "0.1"} if SMALL else {"dp": "0.0125"}
res = sweep_waterfall(heights, sets, out_dir=None, progress=not SMALL)
{k: res[k] for k in ("heights", "E_mean", "slope_J_per_m", "dE_dH_autodiff", "dE_dH_fd")}"""),
        ("code", """fig, ax = plt.subplots()
ax.plot(res["heights"], res["E_mean"], "o-", label="jaxsph")
ax.plot(res["paper"]["heights"], res["paper"]["E_mean"], "s", mfc="none", label="paper (001)")
ax.set_xlabel("waterfall height H (m)"); ax.set_ylabel("mean zone energy (J/m)"); ax.legend()
plt.show()"""),
    ],
    "eos_calibration.ipynb": [
        ("md", "# Calibrating EOS constants by gradient descent (optax)\nA twin experiment: observations made "
               "with known c0 and alpha, the fit starts 50 % off."),
        ("code", HEAD),
        ("code", """import jaxsph
from jaxsph.apps.calibrate import calibrate_eos
sets = {"iterations": "3", "t_end": "0.02", "dtype": "float32"} if SMALL else {}
if not SMALL:
    jaxsph.enable_x64()   # the full run uses the calibration's default dtype, float64
res = calibrate_eos(sets, progress=not SMALL)
res["true"], res["initial"], res["recovered"], res["rel_error"]"""),
        ("code", """fig, ax = plt.subplots()
ax.semilogy(res["loss_history"]); ax.set_xlabel("iteration"); ax.set_ylabel("loss")
plt.show()"""),
    ],
    "dem_restitution_sweep.ipynb": [
        ("md", "# DEM: rebound height against restitution, one vmapped batch, with d(rebound)/de"),
        ("code", HEAD),
        ("code", """from jaxsph.apps.dem_validate import sweep_dem_bounce
es = [0.3, 0.7] if SMALL else [0.1, 0.3, 0.5, 0.7, 0.9]
res = sweep_dem_bounce(es, {})
{k: res[k] for k in ("restitution", "rebound_ratio", "expected", "d_rebound_d_e_autodiff", "d_rebound_d_e_exact")}"""),
        ("code", """fig, ax = plt.subplots()
ax.plot(res["restitution"], res["rebound_ratio"], "o", label="jaxsph")
e = np.linspace(0, 1, 50); ax.plot(e, e**2, label="e^2")
ax.set_xlabel("input restitution e"); ax.set_ylabel("rebound height / drop height"); ax.legend()
plt.show()"""),
    ],
    "error_vs_runtime.ipynb": [
        ("md", "# Error against run time\nThe hydrostatic tank at several spacings and time-step factors."),
        ("code", HEAD),
        ("code", """from jaxsph.apps.validate import validate_hydrostatic
rows = []
for dp in ([0.05, 0.035] if SMALL else [0.04, 0.028, 0.02, 0.014]):
    for cfl in ([0.25] if SMALL else [0.1, 0.25, 0.4]):
        r = validate_hydrostatic({"dp": repr(dp), "cfl": repr(cfl), "t_end": "0.1" if SMALL else "1.0"})
        rows.append((dp, cfl, r["error"], r["wall_time_s"]))
rows"""),
        ("code", """fig, ax = plt.subplots()
for dp, cfl, err, t in rows:
    ax.loglog(t, max(err, 1e-6), "o")
    ax.annotate(f"dp={dp:.3g}, cfl={cfl}", (t, max(err, 1e-6)), fontsize=7)
ax.set_xlabel("wall time without compilation (s)"); ax.set_ylabel("max pressure error / (rho g H)")
plt.show()"""),
    ],
}

if __name__ == "__main__":
    import pathlib
    here = pathlib.Path(__file__).parent
    for name, cells in NOTEBOOKS.items():
        nb = nbf.v4.new_notebook()
        nb.cells = [nbf.v4.new_markdown_cell(src) if kind == "md" else nbf.v4.new_code_cell(src)
                    for kind, src in cells]
        for i, cell in enumerate(nb.cells):  # stable ids: regenerating an unchanged notebook changes nothing
            cell["id"] = f"cell-{i}"
        nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
        nbf.write(nb, here / name)
        print("wrote", name)
