"""The full benchmark suite of issue 8 (`jaxsph bench --json` is the same without writing a file): SPH 2-D dam
break at ~2.5/10/40/160 k particles, DEM 2-D at the same sizes (+ friction at 10 k), vmap batches of 1/4/16
sound speeds at 10 k, gradient / forward time of a 500-step run (reverse and forward mode), 3-D SPH at ~30 k and
3-D DEM at 10 k; each with compile time and peak RSS.  Writes studies/results/bench_full.json (or --out).

    .venv/bin/python studies/benchmarks.py            # about 10 minutes on 2 cores
    .venv/bin/python studies/benchmarks.py --quick    # 10 k only (studies/results/bench_quick.json)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from jaxsph.apps.bench import bench  # noqa: E402
from jaxsph.io.atomic import write_json  # noqa: E402

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    res = bench(quick=a.quick)
    out = Path(a.out) if a.out else ROOT / "studies" / "results" / ("bench_quick.json" if a.quick else "bench_full.json")
    write_json(out, res)
    print("wrote", out)
