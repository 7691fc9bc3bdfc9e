"""Error against run time (issue 6): hydrostatic, Poiseuille, dam break (Martin and Moyce), DEM impact;
4 spacings sqrt(2) apart x CFL 0.1/0.2/0.3/0.4 (DEM: dt/t_c 0.04 ... 0.005) x float32/float64.

Writes studies/results/error_vs_runtime.json (rows, Pareto front, convergence order, best error x time) and
studies/results/error_vs_runtime_<case>.png (log-log error against wall time without compilation).

    .venv/bin/python studies/error_vs_runtime.py           # the full study
    .venv/bin/python studies/error_vs_runtime.py --quick   # the reduced set of `jaxsph study error-vs-runtime --quick`
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from jaxsph.apps import studies  # noqa: E402

if __name__ == "__main__":
    studies.script_main(studies.error_vs_runtime, __doc__, ROOT / "studies" / "results")
