"""Stability on stiff and extreme cases (issue 6): stiff EOS, tall dam breaks, the waterfall at H = 0.9 m,
viscosity extremes, time step at 0.5/1/2 x its limit (automatic and forced), and the DEM cases (restitution
0.01 ... 0.99, stiffness x1000, mass ratio 1:1000, overlapping start, dt at 0.5/1/2 x t_c/20).

Writes studies/results/stability.json: {"cases": [{name, settings, completed, nan_step, max_density_error,
energy_drift, wall_crossings, dt, outcome, ...}]}.

    .venv/bin/python studies/stability.py           # the full study
    .venv/bin/python studies/stability.py --quick   # the reduced set of `jaxsph study stability --quick`
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from jaxsph.apps import studies  # noqa: E402

if __name__ == "__main__":
    studies.script_main(studies.stability, __doc__, ROOT / "studies" / "results")
