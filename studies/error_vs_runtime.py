"""Error against run time (issue 6): hydrostatic, Poiseuille, dam break (Martin and Moyce), DEM impact;
4 spacings sqrt(2) apart x CFL 0.1/0.2/0.3/0.4 (DEM: dt/t_c 0.04 ... 0.005) x float32/float64.

Writes studies/results/error_vs_runtime.json (rows, Pareto front, convergence order, best error x time) and
studies/results/error_vs_runtime_<case>.png (log-log error against wall time without compilation).

    .venv/bin/python studies/error_vs_runtime.py           # the full study
    .venv/bin/python studies/error_vs_runtime.py --quick   # the reduced set of `jaxsph study error-vs-runtime --quick`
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
    res = studies.error_vs_runtime(quick=a.quick, out_dir=Path(a.out), log=lambda m: print(m, file=sys.stderr, flush=True))
    res["study_wall_time_s"] = time.perf_counter() - t0
    print(json.dumps(to_jsonable(res))[:2000])


if __name__ == "__main__":
    main()
