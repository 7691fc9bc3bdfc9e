"""Cost of the rigid-body coupling: ``dam_break_debris`` against the same scene with the blocks removed (fluid and
walls only), the same steps, timed interleaved in one process (A, B, A, B, ...): ``jaxsph.apps.bench.bench_coupled``
(the ``coupled`` row of ``jaxsph bench --json``).  Writes studies/results/bodies_cost.json.

    PYTHONPATH=. python studies/bodies_cost.py [--dp 0.01] [--steps 1000] [--repeats 3] [--blocks 2]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
from pathlib import Path

import jax

from jaxsph.apps.bench import bench_coupled

OUT = Path(__file__).resolve().parent / "results"


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--dp", type=float, default=0.01)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--blocks", type=int, default=2, help="blocks (2 at dp 1 cm: 3.5 %% of the particles)")
    a = ap.parse_args(argv)
    data = bench_coupled(a.dp, a.steps, a.repeats, a.blocks)
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    data.update(command="PYTHONPATH=. python studies/bodies_cost.py " + " ".join(sys.argv[1:] if argv is None else argv),
                date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"), commit=commit,
                machine=f"AMD EPYC, 2 cores, shared (load average {os.getloadavg()[0]:.1f} at the end)", jax_backend=jax.default_backend())
    (OUT / "bodies_cost.json").write_text(json.dumps(data, indent=1))
    print(json.dumps(data, indent=1))


if __name__ == "__main__":
    main()
