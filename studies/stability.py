"""Stability on stiff and extreme cases (issue 6): stiff EOS, tall dam breaks, the waterfall at H = 0.9 m,
viscosity extremes, time step at 0.5/1/2 x its limit (automatic and forced), and the DEM cases (restitution
0.01 ... 0.99, stiffness x1000, mass ratio 1:1000, overlapping start, dt at 0.5/1/2 x t_c/20).

Writes studies/results/stability.json: {"cases": [{name, settings, completed, nan_step, max_density_error,
energy_drift, wall_crossings, dt, outcome, ...}]}.

    .venv/bin/python studies/stability.py           # the full study
    .venv/bin/python studies/stability.py --quick   # the reduced set of `jaxsph study stability --quick`
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from jaxsph import studies  # noqa: E402
from jaxsph.io.atomic import to_jsonable  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="reduced set (a few minutes)")
    ap.add_argument("--out", default=str(ROOT / "studies" / "results"), help="output directory")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    res = studies.stability(quick=a.quick, out_dir=Path(a.out), log=lambda m: print(m, file=sys.stderr, flush=True))
    res["study_wall_time_s"] = time.perf_counter() - t0
    print(json.dumps(to_jsonable(res))[:2000])


if __name__ == "__main__":
    main()
